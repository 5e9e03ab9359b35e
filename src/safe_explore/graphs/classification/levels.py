"""Levels and coefficients of the vertex classification: the NumPy definitions
(:func:`levels_reference`, :func:`coefficients_reference`, small graphs) and the kernels
tested against them (the coefficient counts, ``uint8`` per vertex: ``c_j = count / A``),
and the base state (no violation cell) every type starts from."""

from __future__ import annotations

import numba as nb
import numpy as np

from safe_explore.geometry.tiling import strides

from ..hypergraph import Hypergraph
from ..index_box import box_next, box_start
from ..pruning import (
    MODE_SWEEP,
    LevelScratch,
    LevelSettings,
    ReverseIndex,
    _box_count,
    _forward_dilation,
    _init_sweep,
    _padded_sat,
    _padded_strides,
    run_levels,
)
from .kinds import _as_cells


# --- NumPy references (the definitions) ------------------------------------------------------
def _image_cells(graph: Hypergraph, v: int, a: int) -> np.ndarray:
    rng = [np.arange(int(graph.lo[v, a, k]), int(graph.hi[v, a, k]) + 1)
           for k in range(graph.ndim)]
    mesh = np.meshgrid(*rng, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1) @ strides(graph.grid)


def levels_reference(graph: Hypergraph, violation) -> np.ndarray:
    """Levels against ``not violation`` by the naive sweeps of the definition (NumPy; small
    graphs): ``alive_0 = not V_j``; sweep ``k`` keeps an edge whose image stays in the grid
    and in ``alive_{k-1}``; vertices of ``alive_{k-1}`` without a kept edge get level ``k``;
    survivors ``V + 1``; ``V_j`` gets 0."""
    n_v, n_a = graph.n_vertices, graph.n_actions
    bad = np.zeros(n_v, dtype=bool)
    bad[_as_cells(graph, violation, "violation")] = True
    images = [[_image_cells(graph, v, a) for a in range(n_a)] for v in range(n_v)]
    alive = ~bad
    level = np.where(bad, 0, -1).astype(np.int64)
    k = 0
    while True:
        k += 1
        keep = np.array([[(not graph.out[v, a]) and bool(alive[images[v][a]].all())
                          for a in range(n_a)] for v in range(n_v)]).reshape(n_v, n_a)
        nxt = alive & keep.any(axis=1)
        fell = alive & ~nxt
        if not fell.any():
            break
        level[fell] = k
        alive = nxt
    level[alive] = n_v + 1
    return level.astype(np.int32)


def coefficients_reference(graph: Hypergraph, levels: np.ndarray, horizon: int) -> np.ndarray:
    """``c_j`` of every vertex from raw levels (NumPy, the module docstring's definition)."""
    n_v, n_a, lcap = graph.n_vertices, graph.n_actions, int(horizon)
    raw = np.asarray(levels, dtype=np.int64)
    lam = np.where(raw == n_v + 1, lcap, np.minimum(raw, lcap))
    out = np.zeros(n_v)
    for v in range(n_v):
        if lam[v] == 0:
            continue
        e = np.array([0 if graph.out[v, a] else int(lam[_image_cells(graph, v, a)].min())
                      for a in range(n_a)])
        out[v] = np.count_nonzero(np.minimum(lcap, 1 + e) == lam[v]) / n_a
    return out


# --- kernels ---------------------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def _capped(x, lcap, capv):
    """``ℓ = min(level, L)``, survivors (raw ``capv = V + 1``) read ``L``."""
    x = np.int64(x)
    if x == capv or x >= lcap:
        return lcap
    return x


@nb.njit(cache=True, inline="always")
def _box_all_ge(v, a, lo, hi, strd, values, need, capv, cur):
    """Every cell of the image of ``(v, a)`` has a capped level ``>= need`` (``need < L``;
    early exit)."""
    d = lo.shape[2]
    f = box_start(lo, v, a, strd, cur, d)
    while True:
        x = np.int64(values[f])
        if x < need and x != capv:
            return False
        f = box_next(lo, hi, v, a, strd, cur, d, f)
        if f < 0:
            return True


@nb.njit(cache=True, inline="always")
def _coef_one(v, lo, hi, out, strd, values, lcap, capv, cur):
    """``#{a : min(L, 1 + e(v, a)) = ℓ(v)}`` (0 at level 0)."""
    lam = _capped(values[v], lcap, capv)
    if lam <= 0:
        return 0
    need = lam - 1
    n_a = out.shape[1]
    if need <= 0:
        return n_a
    cnt = 0
    for a in range(n_a):
        if not out[v, a] and _box_all_ge(v, a, lo, hi, strd, values, need, capv, cur):
            cnt += 1
    return cnt


@nb.njit(cache=True)
def _coef_some(ids, n_ids, lo, hi, out, strd, values, lcap, coef):
    """Coefficient counts of the vertices ``ids[:n_ids]``."""
    cur = np.empty(lo.shape[2], dtype=np.int64)
    capv = np.int64(values.shape[0] + 1)
    for i in range(n_ids):
        v = ids[i]
        coef[v] = _coef_one(v, lo, hi, out, strd, values, lcap, capv, cur)


@nb.njit(cache=True)
def _coef_all(lo, hi, out, strd, values, lcap, near, sat, pstr, coef):
    """Coefficient counts of every vertex. A vertex at capped level ``L`` keeps its level
    by an action iff the image stays in the grid (``L > 1``) and holds no cell below
    ``L - 1`` (``near``: the widest image at that corner may hold one; then an exact SAT
    count decides)."""
    n_v, n_a, d = lo.shape
    cur = np.empty(d, dtype=np.int64)
    capv = np.int64(n_v + 1)
    for v in range(n_v):
        lam = _capped(values[v], lcap, capv)
        if lam < lcap or lcap <= 1:
            coef[v] = _coef_one(v, lo, hi, out, strd, values, lcap, capv, cur)
            continue
        cnt = 0
        for a in range(n_a):
            if out[v, a]:
                continue
            corner = 0
            for k in range(d):
                corner += np.int64(lo[v, a, k]) * strd[k]
            if not near[corner] or _box_count(sat, pstr, lo[v, a], hi[v, a], d) == 0:
                cnt += 1
        coef[v] = cnt


def _full_coefficients(graph: Hypergraph, width: np.ndarray, horizon: int, cap: int,
                       strd: np.ndarray, values: np.ndarray, coef: np.ndarray) -> None:
    """Coefficient counts ``coef (V,)`` of every vertex from the raw levels ``values``
    (``width``: the reverse index's largest image extent per axis; ``cap``: ``V + 1``)."""
    low = (values < horizon - 1) & (values != cap)
    if low.any():
        near = _forward_dilation(graph.grid, low, width)
        sat = _padded_sat(graph.grid, low)
    else:
        near = np.zeros(graph.n_vertices, dtype=bool)
        sat = np.zeros(1, dtype=np.int32)
    _coef_all(graph.lo, graph.hi, graph.out, strd, values, horizon, near, sat,
              _padded_strides(graph.grid), coef)


def _sweep_base(graph: Hypergraph, index: ReverseIndex, scratch: LevelScratch, horizon: int,
                cap: int, values: np.ndarray, alive: np.ndarray, wit: np.ndarray,
                coef: np.ndarray) -> None:
    """The base state (no violation cell: only images leaving the grid count) by the level
    engine's sweep truncated at ``horizon``, then its coefficients; arrays ``(V, ...)``."""
    n = _init_sweep(graph.lo, graph.out, np.ones(graph.n_vertices, dtype=bool), values,
                    alive, cap, scratch.queue)
    run_levels(LevelSettings(MODE_SWEEP, kmax=horizon), index, scratch, graph, n, values,
               alive, wit)
    _full_coefficients(graph, index.width, horizon, cap, strides(graph.grid), values, coef)
