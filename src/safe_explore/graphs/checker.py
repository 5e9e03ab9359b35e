"""Independent checker of a pruned graph's invariant (docs/methods.md §6).

Written without the pruning code (plain NumPy, summed-area tables), so that it can certify
what :func:`~safe_explore.graphs.pruning.prune` or the online pruner produced, or a file
saved by :func:`~safe_explore.graphs.io.save_graph` (re-read and hash-verified).

Checks (each failure adds a problem string to the report):

1. consistency: array shapes; index ranges ``0 ≤ lo ≤ hi < shape``; survivors lie in
   ``E``; ``level == -1`` exactly for survivors, ``0`` exactly outside ``E``, ``≥ 1``
   for pruned cells of ``E``; surviving edges belong to surviving vertices and stay in
   the grid;
2. the §6 invariant: every surviving vertex has a surviving edge, and every surviving
   edge's whole image consists of surviving cells (hence lies inside the grid and ``E``);
3. levels (``check_levels``): for a pruned vertex of level ``k ≥ 1`` in ``E``, some edge
   has an in-grid image whose cells all have level ``≥ k-1`` or survive (so ``k`` is a
   valid lower bound on the steps it can stay in ``E``; vacuous for ``k = 1``), and every
   in-grid edge's image holds a cell of level ``≤ k-1`` (so it was rightly pruned at sweep
   ``k``). Together with 2 this certifies ``level = max_a (1 + min_img level)``, whose
   solution is unique: the survivors are exactly the fixed point of §6, not a subset.
   Cost: one summed-area table per distinct level.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .io import load_graph
from .pruning import PrunedGraph


@dataclass(frozen=True)
class CheckReport:
    """Outcome of :func:`check_pruned_graph`; ``ok`` iff no problem was found."""

    ok: bool
    problems: tuple[str, ...]
    n_vertices: int = 0
    n_alive: int = 0
    n_alive_edges: int = 0
    checked_levels: bool = False
    source: str = ""
    counts: dict[str, int] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.ok


def _sat(mask: np.ndarray) -> np.ndarray:
    """Padded summed-area table (leading zero on each axis) of a grid-shaped mask."""
    s = np.zeros(tuple(n + 1 for n in mask.shape), dtype=np.int64)
    s[tuple(slice(1, None) for _ in mask.shape)] = mask
    for k in range(mask.ndim):
        np.cumsum(s, axis=k, out=s)
    return s


def _box_counts(sat: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Flagged cells in each inclusive index box ``lo..hi`` ``(N, d)``: ``(N,)`` int64."""
    d = lo.shape[1]
    total = np.zeros(lo.shape[0], dtype=np.int64)
    for mask in range(1 << d):
        idx = tuple(hi[:, k] + 1 if (mask >> k) & 1 else lo[:, k] for k in range(d))
        sign = -1 if (d - bin(mask).count("1")) % 2 else 1
        total += sign * sat[idx]
    return total


def check_pruned_graph(path_or_obj: PrunedGraph | str | os.PathLike,
                       check_levels: bool = True, max_problems: int = 20) -> CheckReport:
    """Check a :class:`PrunedGraph` or a saved file; never raises on a bad graph or file."""
    source = "object"
    if not isinstance(path_or_obj, PrunedGraph):
        source = os.fspath(path_or_obj)
        try:
            obj = load_graph(source)
        except (ValueError, OSError, KeyError) as exc:
            return CheckReport(False, (f"load failed: {exc}",), source=source)
        if not isinstance(obj, PrunedGraph):
            return CheckReport(False, ("file holds an unpruned hypergraph",), source=source)
    else:
        obj = path_or_obj
    problems: list[str] = []

    def fail(msg: str, n: int = 1) -> None:
        if len(problems) < max_problems:
            problems.append(msg if n == 1 else f"{msg} ({n} cases)")

    g = obj.graph
    shape = np.asarray(g.grid.shape, dtype=np.int64)
    v, a, d = g.lo.shape
    lo = g.lo.astype(np.int64).reshape(-1, d)
    hi = g.hi.astype(np.int64).reshape(-1, d)
    out = np.asarray(g.out).reshape(-1)
    env = np.asarray(obj.envelope, dtype=bool)
    alive = np.asarray(obj.alive_vertex, dtype=bool)
    edge = np.asarray(obj.alive_edge, dtype=bool)
    level = np.asarray(obj.level).astype(np.int64)
    if v != int(np.prod(shape)) or edge.shape != (v, a) or level.shape != (v,):
        return CheckReport(False, ("array shapes are inconsistent with the grid",), v,
                           source=source)
    # 1. consistency
    bad = ((lo < 0) | (hi >= shape) | (lo > hi)).any(axis=1)
    if bad.any():
        fail("index ranges outside the grid or with lo > hi", int(bad.sum()))
    if (alive & ~env).any():
        fail("surviving vertex outside the envelope", int((alive & ~env).sum()))
    if ((level == -1) != alive).any():
        fail("level -1 does not mark exactly the survivors", int(((level == -1) != alive).sum()))
    if ((level == 0) != ~env).any():
        fail("level 0 does not mark exactly the cells outside the envelope",
             int(((level == 0) != ~env).sum()))
    if (level < -1).any():
        fail("negative level other than -1", int((level < -1).sum()))
    e_flat = edge.reshape(-1)
    src = np.repeat(np.arange(v), a)
    orphan = e_flat & ~alive[src]
    if orphan.any():
        fail("surviving edge of a pruned vertex", int(orphan.sum()))
    if (e_flat & out).any():
        fail("surviving edge leaves the grid", int((e_flat & out).sum()))
    # 2. the invariant
    no_edge = alive & ~edge.any(axis=1)
    if no_edge.any():
        fail("surviving vertex without a surviving edge", int(no_edge.sum()))
    ok_rng = ~bad
    sel = np.flatnonzero(e_flat & ok_rng)
    dead_sat = _sat((~alive).reshape(g.grid.shape))
    n_bad_img = _box_counts(dead_sat, lo[sel], hi[sel])
    if (n_bad_img > 0).any():
        k = int((n_bad_img > 0).sum())
        e0 = int(sel[np.flatnonzero(n_bad_img > 0)[0]])
        fail(f"surviving edge whose image holds a pruned or outside cell, first (v={e0 // a}, "
             f"a={e0 % a})", k)
    # 3. levels
    if check_levels and not bad.any():
        pruned_in = np.flatnonzero(env & ~alive)
        lv = level[pruned_in]
        finite = np.where(level >= 0, level, np.iinfo(np.int64).max)
        for k in np.unique(lv):
            verts = pruned_in[lv == k]
            eids = (verts[:, None] * a + np.arange(a)).reshape(-1)
            inside = ~out[eids]
            below_k = _sat((finite <= k - 1).reshape(g.grid.shape))
            has_low = _box_counts(below_k, lo[eids], hi[eids]) > 0
            if (inside & ~has_low).any():
                fail(f"vertex of level {k} has an edge that survives sweep {k}",
                     int((inside & ~has_low).reshape(-1, a).any(axis=1).sum()))
            if k >= 2:
                below = _sat((finite <= k - 2).reshape(g.grid.shape))
                good = inside & (_box_counts(below, lo[eids], hi[eids]) == 0)
                lacking = ~good.reshape(-1, a).any(axis=1)
                if lacking.any():
                    fail(f"vertex of level {k} has no edge into levels >= {k - 1}",
                         int(lacking.sum()))
    counts = {"envelope": int(env.sum()), "pruned_in_envelope": int((env & ~alive).sum()),
              "max_level": int(level.max(initial=-1))}
    return CheckReport(not problems, tuple(problems), v, int(alive.sum()), int(e_flat.sum()),
                       bool(check_levels), source, counts)
