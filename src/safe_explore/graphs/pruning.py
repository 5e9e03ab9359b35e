"""Pruning a hypergraph against an operational envelope (METHODS.md §6).

Sweep semantics (the definition that :attr:`PrunedGraph.level` follows): let
``alive_0 = E`` (the envelope cells). Sweep ``k ≥ 1`` keeps edge ``(v, a)`` iff ``v`` and
every cell of its image are in ``alive_{k-1}`` and the image stays in the grid;
``alive_k`` = the vertices of ``alive_{k-1}`` with a kept edge. A vertex of
``alive_{k-1} \\ alive_k`` has level ``k``; cells outside ``E`` have level ``0``; vertices
surviving the fixed point have level :data:`LEVEL_ALIVE` ``= -1``. A vertex of level
``k ≥ 1`` lies in ``E`` and has a policy keeping the state in ``E`` at times
``0, …, k-1``: the level is a lower bound on the number of steps it can stay inside ``E``.
Equivalently ``level(v) = max_a (1 + min_{u ∈ img(v,a)} level(u))`` (out-of-grid edges
count ``1``, survivors ``∞``), whose solution is unique.

Algorithm (linear in the graph size, no repeated full sweeps):

1. edges whose image touches a cell outside ``E`` (or leaves the grid) die at sweep 1:
   found with one ``O(2^d)`` summed-area-table query per edge;
2. the remaining edges are indexed by the lowest corner of their image (a counting sort:
   one ``int32`` per edge plus one offset per cell); a pruned cell ``u`` finds every edge
   whose image contains it by scanning the corner buckets in ``[u - W + 1, u]`` (``W`` the
   largest image extent per dimension), so no explicit reverse-edge lists are stored;
3. a FIFO worklist processes pruned vertices in level order; an edge dies when the first
   (lowest-level) cell of its image is processed, a vertex when its last edge dies, and it
   gets level ``1 +`` the level being processed: exactly the sweep levels.

Memory beyond the look-up matrices (scratch and outputs, all allocated by NumPy so that
``tracemalloc`` sees it): the index (4 + d bytes per surviving-after-sweep-1 edge), one
byte per edge for ``alive_edge`` and ~20 bytes per vertex; measured 5.4–8.9 bytes per
hyperedge for 10^4–10^7 vertices × 9 actions (``docs/graphs.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from safe_explore.boxes import Box
from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import cell_bounds_1d, cell_centers, strides

from .hypergraph import Hypergraph

#: level of a vertex that survives pruning (METHODS §6 records levels of pruned vertices)
LEVEL_ALIVE = -1


# --- envelopes ------------------------------------------------------------------------------
def envelope_from_boxes(grid: Grid, boxes: Box) -> np.ndarray:
    """Cells wholly inside at least one of ``boxes`` (``(d,)`` or ``(K, d)``): bool ``(V,)``.

    Containment is tested exactly on the cells' float bounds (:func:`cell_bounds_1d`, the
    boxes graph generation uses). Inner version of "inside the union": a cell covered only
    jointly by several boxes is left out (conservative).
    """
    if not isinstance(boxes, Box):
        raise ValueError(f"boxes must be a Box, got {type(boxes).__name__}")
    if boxes.dim != grid.ndim:
        raise ValueError(f"boxes have dimension {boxes.dim}, grid has {grid.ndim}")
    bounds = [cell_bounds_1d(grid, k, np.arange(n)) for k, n in enumerate(grid.shape)]
    mask = np.zeros(grid.shape, dtype=bool)
    for blo, bhi in zip(boxes.lo.reshape(-1, grid.ndim), boxes.hi.reshape(-1, grid.ndim),
                        strict=True):
        sl = []
        for k, (clo, chi) in enumerate(bounds):
            ok = np.flatnonzero((blo[k] <= clo) & (chi <= bhi[k]))
            sl.append(slice(int(ok[0]), int(ok[-1]) + 1) if ok.size else slice(0, 0))
        mask[tuple(sl)] = True
    return mask.reshape(-1)


def envelope_from_predicate(grid: Grid, fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Cells whose centre satisfies ``fn(centers (V, d)) -> bool (V,)``: bool ``(V,)``.

    A predicate on centres is the designer's definition of ``E`` on the tiling (§6): it is
    not an inner approximation of a continuous set unless ``fn`` is written as one.
    """
    res = np.asarray(fn(cell_centers(grid)))
    if res.shape != (grid.n_cells,):
        raise ValueError(f"envelope predicate must return shape ({grid.n_cells},), got "
                         f"{res.shape}")
    if res.dtype != np.bool_:
        raise ValueError(f"envelope predicate must return booleans, got dtype {res.dtype}")
    return res


def as_envelope(grid: Grid, envelope) -> np.ndarray:
    """Validate an envelope mask: bool of shape ``(V,)`` or ``grid.shape`` → ``(V,)`` copy."""
    e = np.asarray(envelope)
    if e.dtype != np.bool_:
        raise ValueError(f"envelope must be a boolean mask, got dtype {e.dtype}")
    if e.shape == tuple(grid.shape):
        e = e.reshape(-1)
    if e.shape != (grid.n_cells,):
        raise ValueError(f"envelope must have shape ({grid.n_cells},) or {grid.shape}, got "
                         f"{e.shape}")
    return np.ascontiguousarray(e).copy()


# --- result ---------------------------------------------------------------------------------
@dataclass
class PrunedGraph:
    """A hypergraph pruned against an envelope (METHODS §6).

    Attributes:
        graph: the :class:`Hypergraph`.
        envelope: bool ``(V,)``, cells inside ``E``.
        alive_vertex: bool ``(V,)``, surviving vertices.
        alive_edge: bool ``(V, A)``, surviving edges (only of surviving vertices).
        level: int32 ``(V,)``: :data:`LEVEL_ALIVE` (-1) for survivors, else the sweep at
            which the vertex fell (0 outside ``E``); see the module docstring.
    """

    graph: Hypergraph
    envelope: np.ndarray
    alive_vertex: np.ndarray
    alive_edge: np.ndarray
    level: np.ndarray

    def __post_init__(self) -> None:
        v, a = self.graph.n_vertices, self.graph.n_actions
        for name, shape, dtype in (("envelope", (v,), np.bool_), ("alive_vertex", (v,), np.bool_),
                                   ("alive_edge", (v, a), np.bool_), ("level", (v,), np.int32)):
            arr = getattr(self, name)
            if arr.shape != shape or arr.dtype != dtype:
                raise ValueError(f"{name} must be {np.dtype(dtype).name} of shape {shape}, got "
                                 f"{arr.dtype} {arr.shape}")

    @property
    def n_alive(self) -> int:
        return int(self.alive_vertex.sum())

    @property
    def max_level(self) -> int:
        return int(self.level.max(initial=-1))

    def summary(self) -> dict[str, int]:
        return {"vertices": self.graph.n_vertices, "edges": self.graph.n_edges,
                "envelope": int(self.envelope.sum()), "alive_vertices": self.n_alive,
                "alive_edges": int(self.alive_edge.sum()), "max_level": self.max_level}


# --- kernels --------------------------------------------------------------------------------
def _padded_sat(grid: Grid, bad: np.ndarray) -> np.ndarray:
    """Summed-area table of a ``(V,)`` mask, padded with a leading zero on every axis."""
    sat = np.zeros(tuple(n + 1 for n in grid.shape), dtype=np.int32)
    sat[tuple(slice(1, None) for _ in grid.shape)] = bad.reshape(grid.shape)
    for k in range(grid.ndim):
        np.cumsum(sat, axis=k, out=sat)
    return sat.reshape(-1)


def _padded_strides(grid: Grid) -> np.ndarray:
    return strides(Grid(np.zeros(grid.ndim), 1.0, tuple(n + 1 for n in grid.shape)))


def _forward_dilation(grid: Grid, bad: np.ndarray, width: np.ndarray) -> np.ndarray:
    """``out[c]`` = the box ``[c, c + width - 1]`` (clipped) holds a flagged cell; ``(V,)``."""
    m = bad.reshape(grid.shape).copy()
    for k, w in enumerate(width):
        span = 1
        while span < w:  # doubling: OR of windows of length span -> 2 span (capped at w)
            step = min(span, int(w) - span)
            src = [slice(None)] * grid.ndim
            dst = [slice(None)] * grid.ndim
            src[k] = slice(step, None)
            dst[k] = slice(None, -step if step else None)
            m[tuple(dst)] |= m[tuple(src)]
            span += step
    return m.reshape(-1)


@nb.njit(cache=True, inline="always")
def _box_count(sat, pstr, lo, hi, d):
    """Number of flagged cells in the inclusive index box ``lo..hi`` (padded SAT)."""
    total = 0
    for mask in range(1 << d):
        idx = 0
        neg = d
        for k in range(d):
            if (mask >> k) & 1:
                idx += (np.int64(hi[k]) + 1) * pstr[k]
                neg -= 1
            else:
                idx += np.int64(lo[k]) * pstr[k]
        total += -sat[idx] if neg & 1 else sat[idx]
    return total


@nb.njit(cache=True)
def _max_width(lo, hi, out, active, width):
    """Largest image extent per axis over the in-grid edges of ``active`` vertices."""
    n_v, n_a, d = lo.shape
    for k in range(d):
        width[k] = 1
    for v in range(n_v):
        if not active[v]:
            continue
        for a in range(n_a):
            if out[v, a]:
                continue
            for k in range(d):
                w = np.int64(hi[v, a, k]) - np.int64(lo[v, a, k]) + 1
                if w > width[k]:
                    width[k] = w


@nb.njit(cache=True)
def _init_edges(lo, hi, out, active, near, sat, pstr, strd, alive_edge, count):
    """Edges of ``active`` vertices that stay in the grid and touch no flagged cell.

    ``near[c]``: the widest image box with corner ``c`` may hold a flagged cell (else the
    edge is accepted with one look-up); otherwise an exact summed-area-table count decides.
    Sets ``alive_edge[v, :]`` and ``count[v]`` for active ``v`` only.
    """
    n_v, n_a, d = lo.shape
    for v in range(n_v):
        if not active[v]:
            continue
        c = 0
        for a in range(n_a):
            ok = not out[v, a]
            if ok:
                corner = 0
                for k in range(d):
                    corner += np.int64(lo[v, a, k]) * strd[k]
                if near[corner]:
                    ok = _box_count(sat, pstr, lo[v, a], hi[v, a], d) == 0
            alive_edge[v, a] = ok
            if ok:
                c += 1
        count[v] = c


@nb.njit(cache=True)
def _count_corners(lo, hi, sel, strd, offsets, width):
    """First pass of the counting sort: ``offsets[c + 1]`` = edges with corner ``c``."""
    n_e, d = lo.shape
    offsets[:] = 0
    for k in range(d):
        width[k] = 1
    for e in range(n_e):
        if sel[e]:
            c = 0
            for k in range(d):
                c += np.int64(lo[e, k]) * strd[k]
                w = np.int64(hi[e, k]) - np.int64(lo[e, k]) + 1
                if w > width[k]:
                    width[k] = w
            offsets[c + 1] += 1
    for i in range(1, offsets.shape[0]):
        offsets[i] += offsets[i - 1]


@nb.njit(cache=True)
def _fill_index(lo, hi, sel, strd, offsets, entries, ext):
    """Second pass: place edge ids ``v·A + a`` and image extents minus one by corner."""
    n_e, d = lo.shape
    for e in range(n_e):
        if sel[e]:
            c = 0
            for k in range(d):
                c += np.int64(lo[e, k]) * strd[k]
            p = offsets[c]
            entries[p] = e
            for k in range(d):
                ext[p, k] = np.int64(hi[e, k]) - np.int64(lo[e, k])
            offsets[c] += 1
    # cursors now hold the end of each bucket = start of the next: shift back
    for i in range(offsets.shape[0] - 1, 0, -1):
        offsets[i] = offsets[i - 1]
    offsets[0] = 0


@nb.njit(cache=True, inline="always")
def _unravel(u, shape, strd, mu):
    d = shape.shape[0]
    for k in range(d):
        mu[k] = (u // strd[k]) % shape[k]


@nb.njit(cache=True, inline="always")
def _scan_start(u, shape, strd, width, mu, cmin, c):
    _unravel(u, shape, strd, mu)
    d = shape.shape[0]
    for k in range(d):
        cmin[k] = max(0, mu[k] - width[k] + 1)
        c[k] = cmin[k]


@nb.njit(cache=True, inline="always")
def _scan_next(mu, cmin, c):
    """Advance the odometer over the outer axes ``0..d-2``; False when exhausted."""
    k = mu.shape[0] - 2
    while k >= 0:
        c[k] += 1
        if c[k] <= mu[k]:
            return True
        c[k] = cmin[k]
        k -= 1
    return False


@nb.njit(cache=True)
def _bfs(queue, tail, level, alive_vertex, alive_edge, count, shape, strd, width,
         offsets, entries, ext, n_a):
    """FIFO worklist in level order; ``queue[:tail]`` holds the initial level-1 vertices.

    Processing ``u`` kills every alive edge whose image contains ``u`` (found in the corner
    buckets ``[u - W + 1, u]``); a vertex whose last edge dies gets ``level(u) + 1``.
    """
    d = shape.shape[0]
    mu = np.empty(d, dtype=np.int64)
    c = np.empty(d, dtype=np.int64)
    cmin = np.empty(d, dtype=np.int64)
    head = 0
    while head < tail:
        u = queue[head]
        head += 1
        nxt = level[u] + 1
        _scan_start(u, shape, strd, width, mu, cmin, c)
        while True:
            base = 0
            for k in range(d - 1):
                base += c[k] * strd[k]
            for ci in range(cmin[d - 1], mu[d - 1] + 1):
                need_in = mu[d - 1] - ci
                for p in range(offsets[base + ci], offsets[base + ci + 1]):
                    if ext[p, d - 1] < need_in:
                        continue
                    inside = True
                    for k in range(d - 1):
                        if ext[p, k] < mu[k] - c[k]:
                            inside = False
                            break
                    if not inside:
                        continue
                    e = entries[p]
                    if not alive_edge[e]:
                        continue
                    alive_edge[e] = False
                    v = e // n_a
                    count[v] -= 1
                    if count[v] == 0:
                        level[v] = nxt
                        alive_vertex[v] = False
                        queue[tail] = v
                        tail += 1
            if not _scan_next(mu, cmin, c):
                break
    return tail


def _id_dtype(n: int) -> type:
    return np.int32 if n < np.iinfo(np.int32).max else np.int64


@dataclass
class CornerIndex:
    """Edges bucketed by the lowest corner of their image (module docstring, step 2)."""

    offsets: np.ndarray  # (V + 1,) bucket starts
    entries: np.ndarray  # (n,) flat edge ids v·A + a
    ext: np.ndarray  # (n, d) image extent - 1 per axis
    width: np.ndarray  # (d,) largest extent per axis


def build_corner_index(graph: Hypergraph, select: np.ndarray) -> CornerIndex:
    """Corner-bucket index of the edges ``select`` (bool ``(V, A)``)."""
    d = graph.ndim
    sel = np.ascontiguousarray(select).reshape(-1)
    lo, hi, strd = graph.lo.reshape(-1, d), graph.hi.reshape(-1, d), strides(graph.grid)
    n_sel = int(np.count_nonzero(sel))
    width = np.ones(d, dtype=np.int64)
    offsets = np.empty(graph.n_vertices + 1, dtype=_id_dtype(n_sel + 1))
    _count_corners(lo, hi, sel, strd, offsets, width)
    entries = np.empty(n_sel, dtype=_id_dtype(graph.n_edges))
    ext = np.empty((n_sel, d), dtype=np.uint8 if width.max() <= 256 else np.uint32)
    _fill_index(lo, hi, sel, strd, offsets, entries, ext)
    return CornerIndex(offsets, entries, ext, width)


def init_edges(graph: Hypergraph, envelope: np.ndarray, active: np.ndarray,
               alive_edge: np.ndarray, count: np.ndarray) -> None:
    """Edges of ``active`` vertices alive w.r.t. ``envelope`` alone (sweep 1 of §6).

    Fills ``alive_edge[v]``, ``count[v]`` for active ``v``: in-grid images free of cells
    outside the envelope (forward dilation to skip most queries, exact SAT for the rest).
    """
    grid, d = graph.grid, graph.ndim
    bad = ~envelope
    if not bad.any():
        near = np.zeros(graph.n_vertices, dtype=bool)
        sat = np.zeros(1, dtype=np.int32)
    else:
        width = np.ones(d, dtype=np.int64)
        _max_width(graph.lo, graph.hi, graph.out, active, width)
        near = _forward_dilation(grid, bad, width)
        sat = _padded_sat(grid, bad)
    _init_edges(graph.lo, graph.hi, graph.out, active, near, sat, _padded_strides(grid),
                strides(grid), alive_edge, count)


def prune(graph: Hypergraph, envelope) -> PrunedGraph:
    """Prune ``graph`` against ``envelope`` (bool ``(V,)``) to the fixed point (METHODS §6)."""
    if not isinstance(graph, Hypergraph):
        raise ValueError(f"prune() needs a Hypergraph, got {type(graph).__name__}")
    grid = graph.grid
    env = as_envelope(grid, envelope)
    v, n_a = graph.n_vertices, graph.n_actions
    level = np.where(env, np.int32(LEVEL_ALIVE), np.int32(0)).astype(np.int32)
    alive_edge = np.zeros((v, n_a), dtype=bool)
    count = np.zeros(v, dtype=np.int32)
    init_edges(graph, env, env, alive_edge, count)
    alive_vertex = env & (count > 0)
    first = np.flatnonzero(env & (count == 0))
    level[first] = 1
    index = build_corner_index(graph, alive_edge)
    queue = np.empty(v, dtype=_id_dtype(v))
    queue[:first.size] = first
    _bfs(queue, first.size, level, alive_vertex, alive_edge.reshape(-1), count,
         np.asarray(grid.shape, dtype=np.int64), strides(grid), index.width, index.offsets,
         index.entries, index.ext, n_a)
    return PrunedGraph(graph, env, alive_vertex, alive_edge, level)
