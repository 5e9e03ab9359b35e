"""Graph safety metrics (dissertation Ch. 5) as algorithms on a :class:`Hypergraph`.

Inputs: a hypergraph over a grid, the operational envelope ``E`` (bool ``(V,)``) and the
vertices known to be fatal, ``fatal`` (bool ``(V,)``; :func:`fatal_vertices` derives them
from a :class:`~safe_explore.perception.knowledge_map.KnowledgeMap`). The *bad set* is
``B = (not E) ∪ fatal``. Project choices:

* **Unknown cells are not fatal.** The metrics *rank* risk for exploration; they do not
  certify anything (a vertex next to unperceived space can score high). Certification is
  the pruning / shield machinery's job.
* **Operative metric** ``operative(v)``: the pruning level of ``v`` against ``E \\ fatal``
  (:func:`~safe_explore.graphs.pruning.prune` sweep semantics: ``0`` on ``B``, ``k ≥ 1`` =
  the sweep at which ``v`` fell, a lower bound on the steps it can be kept in ``E \\ fatal``),
  with survivors (``LEVEL_ALIVE``) mapped to the constant :func:`metric_cap`
  ``= V + 1``. A level never exceeds ``|E| ≤ V`` (every sweep removes a vertex), so the cap
  is strictly above every finite level: higher is safer and comparisons are total.
  Equivalently ``level(v) = max_a (1 + min_{u ∈ img(v,a)} level(u))`` (an image leaving the
  grid counts ``0``), survivors = the greatest set whose vertices keep an edge with its
  whole image among them.
* **Proximity metric** ``proximity(v)``: graph distance from ``v`` to ``B``: ``0`` on ``B``;
  otherwise ``1 + min_a min_{w ∈ img(v, a)} proximity(w)``, where an image leaving the grid
  counts as a target at distance ``0`` (such a ``v ∉ B`` gets ``1``). It is the
  shortest-path distance on the union of all successor relations (the most pessimistic
  action *and* outcome). Vertices that cannot reach ``B`` get the same cap ``V + 1``
  (a reachable distance is at most ``V``).
* **Algorithms.** Both metrics run the level engine of
  :mod:`~safe_explore.graphs.pruning` (``_levels``) on the packed reverse index of the
  graph (:class:`~safe_explore.graphs.pruning.ReverseIndex`: every in-grid edge bucketed
  by its image corner; built once per metric object, it depends on the graph only). Level
  ``k``'s vertices are marked in a bitset; each corner bucket that may hold an image
  containing one of them is scanned once; an edge whose image meets the level is acted on.
  Proximity: a multi-source BFS from ``B`` (and the vertices with an image leaving the
  grid, at 1). Operative from scratch: the pruning sweep from "every vertex of ``E`` with
  an in-grid edge survives with all of them": popping level ``k`` kills the edges whose
  image meets it, a survivor whose last edge dies gets level ``k + 1``.
* **Incremental update** when ``B`` grows by ``S`` (only the vertices of ``S`` and those
  whose value changes are touched; no pass over the whole graph):

  - proximity: distances only decrease and ``d'(v) = min(d(v), dist(v, S))``; the BFS from
    ``S`` that sets a vertex only when its value strictly decreases computes exactly that
    (along a shortest path to ``S`` every vertex strictly improves);
  - operative: levels only decrease. ``S`` gets 0; levels are processed in increasing
    order (the next level plus a heap of later tentative values): popping level ``k``
    kills the survivors' edges whose image meets it, and a survivor that lost its last
    edge, or a pruned vertex above ``k + 1`` whose *witness* edge (an action attaining its
    level, kept per vertex) has an image meeting level ``k``, is re-evaluated exactly,
    ``max_a (1 + least image value)`` (at least ``k + 1``, early exit as soon as its old
    value is reached; a new witness is recorded). A hit on any other edge cannot lower the
    max, so it is skipped. Values only decrease from an upper bound and a value popped at
    the least pending level is final (every image cell below it is), so the result is the
    unique fixed point: the from-scratch levels, survivors that lose their status
    included.

* ``edge_safety(v)``: for each action, the least metric over the cells of its image box
  (an image leaving the grid gives ``0``); ``(A,)`` for one vertex, ``(K, A)`` for ``K``.
  Images are small index boxes, so a direct min over the box (Numba) is used.
* ``update(fatal)`` takes the *cumulative* fatal mask (bool ``(V,)`` or grid-shaped) or an
  integer array of *newly* fatal vertex ids, and returns the number of vertices whose
  value changed. Fatal sets normally only grow in an episode (knowledge maps never turn a
  fatal cell back); if a mask drops a fatal vertex, both metrics restart from their cached
  envelope-only state and add the whole fatal set (still exact). ``reset()`` restores the
  envelope-only state (episode start) from a compact cached copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import cell_bounds_1d, strides
from safe_explore.perception.knowledge_map import FATAL, KnowledgeMap

from .hypergraph import Hypergraph
from .index_box import box_next, box_start
from .pruning import (
    DISTANCE,
    RESWEEP,
    SWEEP,
    LevelScratch,
    ReverseIndex,
    _init_sweep,
    alive_dtype,
    as_envelope,
    build_reverse_index,
    run_levels,
    witness_dtype,
)

MetricKind = Literal["operative", "proximity"]
METRIC_KINDS: tuple[MetricKind, ...] = ("operative", "proximity")


def metric_cap(graph: Hypergraph) -> int:
    """The value of survivors (operative) and of vertices that cannot reach ``B``
    (proximity): ``V + 1``, strictly above every finite value."""
    return int(graph.n_vertices) + 1


def _check_graph(graph, who: str) -> Hypergraph:
    if not isinstance(graph, Hypergraph):
        raise ValueError(f"{who} needs a Hypergraph, got {type(graph).__name__}")
    return graph


def _as_mask(graph: Hypergraph, mask, name: str) -> np.ndarray:
    """Bool ``(V,)`` copy of a ``(V,)`` or grid-shaped mask (ValueError naming ``name``)."""
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise ValueError(f"{name} must be a boolean mask, got dtype {m.dtype}")
    if m.shape == tuple(graph.grid.shape):
        m = m.reshape(-1)
    if m.shape != (graph.n_vertices,):
        raise ValueError(f"{name} must have shape ({graph.n_vertices},) or {graph.grid.shape}, "
                         f"got {m.shape}")
    return np.ascontiguousarray(m).copy()


def _as_ids(graph: Hypergraph, fatal) -> np.ndarray:
    """int64 vertex ids from an integer array (ValueError for other dtypes or bad ids)."""
    f = np.asarray(fatal)
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"fatal must be a boolean mask or integer vertex ids, got dtype "
                         f"{f.dtype}")
    ids = f.reshape(-1).astype(np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= graph.n_vertices):
        raise ValueError(f"fatal vertex ids outside 0..{graph.n_vertices - 1}")
    return ids


# --- perception -> graph vertices -----------------------------------------------------------
def fatal_vertices(graph, knowledge_map: KnowledgeMap, dims: Sequence[int]) -> np.ndarray:
    """Vertices whose cell's projection on the perceived axes touches a FATAL map cell.

    ``dims[j]`` is the graph grid axis that map axis ``j`` measures. Sound: cells are closed
    boxes, the index ranges of map cells a projected graph cell touches are rounded outward
    (as :meth:`Grid.touching`), so every vertex whose closed cell intersects a closed FATAL
    cell is marked (a few more may be, at the rounding tolerance). Map cells are matched by
    geometry, so the two grids may have different cell sizes and origins; the parts of a
    graph cell outside the map are not fatal (unknown). Returns bool ``(V,)``.
    """
    grid = _grid_of(graph, "fatal_vertices")
    if not isinstance(knowledge_map, KnowledgeMap):
        raise ValueError(f"fatal_vertices needs a KnowledgeMap, got "
                         f"{type(knowledge_map).__name__}")
    proj = projected_touch(grid, knowledge_map.grid, knowledge_map.status == FATAL, dims)
    full = [1] * grid.ndim
    for k in dims:
        full[int(k)] = grid.shape[int(k)]
    return np.broadcast_to(proj.reshape(full), grid.shape).reshape(-1).copy()


def _grid_of(graph, who: str) -> Grid:
    if isinstance(graph, Hypergraph):
        return graph.grid
    if isinstance(graph, Grid):
        return graph
    raise ValueError(f"{who} needs a Hypergraph (or Grid), got {type(graph).__name__}")


def projected_touch(graph, map_grid: Grid, mask: np.ndarray, dims: Sequence[int]
                    ) -> np.ndarray:
    """Which projected graph cells touch a flagged map cell (the core of
    :func:`fatal_vertices`, for any flagged set, e.g. one obstacle's cells).

    ``mask``: bool of ``map_grid.shape``; ``dims[j]``: the graph axis map axis ``j``
    measures. Returns bool of shape ``(grid.shape[k] for k in sorted(dims))`` (graph axes in
    increasing order): entry ``i`` is True when the closed cell ``i`` of the projected
    graph grid intersects a closed flagged map cell (index ranges rounded outward)."""
    grid = _grid_of(graph, "projected_touch")
    mgrid = map_grid
    dims = [int(k) for k in dims]
    if len(dims) != mgrid.ndim:
        raise ValueError(f"dims must name one graph axis per map axis ({mgrid.ndim}), got "
                         f"{len(dims)}")
    if len(set(dims)) != len(dims) or any(k < 0 or k >= grid.ndim for k in dims):
        raise ValueError(f"dims must be distinct graph axes in 0..{grid.ndim - 1}, got {dims}")
    mask = np.asarray(mask)
    if mask.shape != tuple(mgrid.shape) or mask.dtype != np.bool_:
        raise ValueError(f"map mask must be bool of shape {mgrid.shape}, got {mask.dtype} "
                         f"{mask.shape}")
    # per map axis j: range of map cells touched by each graph cell along axis dims[j]
    ranges = []
    for j, k in enumerate(dims):
        clo, chi = cell_bounds_1d(grid, k, np.arange(grid.shape[k]))
        o, h, n = mgrid.origin[j], mgrid.cell_size[j], mgrid.shape[j]
        i0 = np.ceil((clo - o) / h - 1.0 - INDEX_TOL).astype(np.int64)
        i1 = np.floor((chi - o) / h + INDEX_TOL).astype(np.int64)
        ok = (i1 >= 0) & (i0 <= n - 1)
        ranges.append((np.clip(i0, 0, n - 1), np.clip(i1, 0, n - 1), ok))
    sat = mask.astype(np.int64)
    for ax in range(sat.ndim):
        sat = np.cumsum(sat, axis=ax)
    sat = np.pad(sat, [(1, 0)] * sat.ndim)
    m = len(dims)
    mesh0 = np.meshgrid(*[r[0] for r in ranges], indexing="ij")
    mesh1 = np.meshgrid(*[r[1] for r in ranges], indexing="ij")
    valid = np.ones(tuple(grid.shape[k] for k in dims), dtype=bool)
    for j, r in enumerate(ranges):
        sh = [1] * m
        sh[j] = -1
        valid &= r[2].reshape(sh)
    total = np.zeros(valid.shape, dtype=np.int64)
    for corner in range(1 << m):
        idx, neg = [], m
        for j in range(m):
            if (corner >> j) & 1:
                idx.append(mesh1[j] + 1)
                neg -= 1
            else:
                idx.append(mesh0[j])
        total += -sat[tuple(idx)] if neg & 1 else sat[tuple(idx)]
    proj = valid & (total > 0)  # axes in the order of dims
    return np.ascontiguousarray(proj.transpose(np.argsort(dims)))




# --- kernels --------------------------------------------------------------------------------
@nb.njit(cache=True)
def _edge_min(vertices, lo, hi, out, values, strd, res):
    """``res[i, a]`` = least ``values`` over the image of edge ``(vertices[i], a)``.

    Returns ``-1`` (nothing written for that row and after) at the first id outside the
    graph, else 0."""
    n_v, n_a, d = lo.shape
    c = np.empty(d, dtype=np.int64)
    for i in range(vertices.shape[0]):
        v = vertices[i]
        if v < 0 or v >= n_v:
            return -1
        for a in range(n_a):
            if out[v, a]:
                res[i, a] = 0
                continue
            f = box_start(lo, v, a, strd, c, d)
            m = values[f]
            while m > 0:
                f = box_next(lo, hi, v, a, strd, c, d, f)
                if f < 0:
                    break
                x = values[f]
                if x < m:
                    m = x
            res[i, a] = m
    return 0


@nb.njit(cache=True)
def _mask_diff(new, old, nw, ow, ids):
    """New ``True`` entries of ``new`` (bool) against ``old`` into ``ids``; returns
    ``(count, whether an entry of old was dropped)``. Compares 8 bytes at a time (``nw``,
    ``ow``: the first ``8 * (n // 8)`` bytes of both as ``uint64``)."""
    n = new.shape[0]
    n8 = nw.shape[0]
    cnt = 0
    dropped = False
    for i in range(n8):
        if nw[i] != ow[i]:
            for b in range(i * 8, i * 8 + 8):
                if new[b] and not old[b]:
                    ids[cnt] = b
                    cnt += 1
                elif old[b] and not new[b]:
                    dropped = True
    for b in range(n8 * 8, n):
        if new[b] and not old[b]:
            ids[cnt] = b
            cnt += 1
        elif old[b] and not new[b]:
            dropped = True
    return cnt, dropped


@nb.njit(cache=True)
def _init_distance(out, bad, value, seeds, cap):
    """Proximity start: ``B`` at 0, the other vertices with an image leaving the grid at 1
    (seeds in that order), the rest at ``cap``; returns the number of seeds."""
    n_v, n_a = out.shape
    n = 0
    for v in range(n_v):
        if bad[v]:
            value[v] = 0
            seeds[n] = v
            n += 1
        else:
            value[v] = cap
    for v in range(n_v):
        if bad[v]:
            continue
        for a in range(n_a):
            if out[v, a]:
                value[v] = 1
                seeds[n] = v
                n += 1
                break
    return n


@nb.njit(cache=True)
def _zero_sources(new, value, alive, seeds):
    """Cells of ``new`` with a nonzero value get 0 and no alive edge; they are the seeds."""
    n = 0
    for i in range(new.shape[0]):
        v = new[i]
        if value[v] != 0:
            value[v] = 0
            for j in range(alive.shape[1]):
                alive[v, j] = 0
            seeds[n] = v
            n += 1
    return n


@nb.njit(cache=True)
def _restore(initial, sentinel, cap, value):
    """``value`` = the compact copy ``initial`` (``sentinel`` standing for ``cap``)."""
    for v in range(value.shape[0]):
        x = initial[v]
        value[v] = cap if x == sentinel else x


def _compact(values: np.ndarray, cap: int) -> tuple[np.ndarray, int]:
    """Copy of ``values`` in the smallest unsigned dtype holding its finite values and a
    sentinel (the dtype's largest value) for ``cap``; ``(copy, sentinel)``."""
    finite = values[values != cap]
    top = int(finite.max(initial=0))
    for dt in (np.uint8, np.uint16):
        if top < np.iinfo(dt).max:
            s = int(np.iinfo(dt).max)
            return np.where(values == cap, s, values).astype(dt), s
    return values.astype(np.int32), cap


def _index_for(graph: Hypergraph, index: ReverseIndex | None) -> ReverseIndex:
    if index is None:
        return build_reverse_index(graph)
    if not isinstance(index, ReverseIndex) or index.offsets.shape != (graph.n_vertices + 1,) \
            or index.strd.shape != (graph.ndim,) \
            or int(index.offsets[-1]) != graph.n_edges - int(np.count_nonzero(graph.out)):
        raise ValueError("index must be the ReverseIndex of this graph "
                         "(build_reverse_index(graph))")
    return index


_NO_ALIVE = np.zeros((0, 0), dtype=np.uint8)  # the distance mode keeps no edge state
_NO_WIT = np.zeros(0, dtype=np.uint8)


# --- from scratch ---------------------------------------------------------------------------
def _sweep(graph: Hypergraph, env: np.ndarray, index: ReverseIndex, scratch: LevelScratch,
           value: np.ndarray, alive: np.ndarray, wit: np.ndarray) -> None:
    n = _init_sweep(graph.lo, graph.out, env, value, alive, metric_cap(graph), scratch.queue)
    run_levels(SWEEP, index, scratch, graph, n, value, alive, wit)


def _distances(graph: Hypergraph, bad: np.ndarray, index: ReverseIndex,
               scratch: LevelScratch, value: np.ndarray) -> None:
    n = _init_distance(graph.out, bad, value, scratch.queue, metric_cap(graph))
    run_levels(DISTANCE, index, scratch, graph, n, value, _NO_ALIVE, _NO_WIT)


def operative_from_scratch(graph: Hypergraph, envelope, fatal=None,
                           index: ReverseIndex | None = None) -> np.ndarray:
    """Operative metric ``(V,)`` int32: the levels of :func:`prune` against ``E \\ fatal``
    (survivors = :func:`metric_cap`), by the pruning sweep of the level engine.

    ``index``: the graph's :class:`~safe_explore.graphs.pruning.ReverseIndex`, to reuse one
    across calls (it depends on the graph only); None builds it (included in the cost)."""
    _check_graph(graph, "operative_from_scratch")
    env = as_envelope(graph.grid, envelope)
    if fatal is not None:
        env &= ~_as_mask(graph, fatal, "fatal mask")
    index = _index_for(graph, index)
    value = np.empty(graph.n_vertices, dtype=np.int32)
    dt, nw = alive_dtype(graph.n_actions)
    alive = np.empty((graph.n_vertices, nw), dtype=dt)
    wit = np.zeros(graph.n_vertices, dtype=witness_dtype(graph.n_actions))
    _sweep(graph, env, index, LevelScratch(graph, index), value, alive, wit)
    return value


def proximity_from_scratch(graph: Hypergraph, envelope, fatal=None,
                           index: ReverseIndex | None = None) -> np.ndarray:
    """Proximity metric ``(V,)`` int32 by a multi-source BFS of the level engine.

    ``index`` as in :func:`operative_from_scratch` (None builds it, included in the cost)."""
    _check_graph(graph, "proximity_from_scratch")
    bad = ~as_envelope(graph.grid, envelope)
    if fatal is not None:
        bad |= _as_mask(graph, fatal, "fatal mask")
    index = _index_for(graph, index)
    value = np.empty(graph.n_vertices, dtype=np.int32)
    _distances(graph, bad, index, LevelScratch(graph, index), value)
    return value


# --- incremental metric objects ---------------------------------------------------------------
@nb.njit(cache=True)
def _box_min(values, shape, strd, i0, i1, res):
    """``res[a]`` = least ``values`` over the inclusive index box ``i0[a] .. i1[a]`` of the
    grid (flat C order, ``strd`` strides); 0 when the box leaves the grid."""
    n_a, d = i0.shape
    idx = np.empty(d, dtype=np.int64)
    for a in range(n_a):
        off = False
        for k in range(d):
            if i0[a, k] < 0 or i1[a, k] >= shape[k]:
                off = True
        if off:
            res[a] = 0
            continue
        best = np.iinfo(np.int64).max
        for k in range(d):
            idx[k] = i0[a, k]
        while True:
            flat = 0
            for k in range(d):
                flat += idx[k] * strd[k]
            v = values[flat]
            if v < best:
                best = v
                if best == 0:
                    break
            k = d - 1
            while k >= 0:
                idx[k] += 1
                if idx[k] <= i1[a, k]:
                    break
                idx[k] = i0[a, k]
                k -= 1
            if k < 0:
                break
        res[a] = best


class GraphMetric:
    """Common interface: ``values``, ``update(fatal)``, ``reset()``, ``edge_safety(v)``.

    Keeps the graph's :class:`~safe_explore.graphs.pruning.ReverseIndex` (``index``), the
    values, a compact copy of the envelope-only values and the level engine's scratch."""

    kind: MetricKind

    def __init__(self, graph: Hypergraph, envelope, index: ReverseIndex | None = None) -> None:
        self.graph = _check_graph(graph, type(self).__name__)
        self.envelope = as_envelope(graph.grid, envelope)
        self.cap = metric_cap(graph)
        self.fatal = np.zeros(graph.n_vertices, dtype=bool)
        self._strd = strides(graph.grid)
        self._shape = np.asarray(graph.grid.shape, dtype=np.int64)
        self._values = np.empty(graph.n_vertices, dtype=np.int32)
        self.index = _index_for(graph, index)
        self.last_changed = 0

    @property
    def values(self) -> np.ndarray:
        """Read-only view ``(V,)`` int32 of the metric (higher is safer)."""
        v = self._values.view()
        v.flags.writeable = False
        return v

    def update(self, fatal) -> int:
        """Take the cumulative fatal mask or new fatal vertex ids; vertices changed."""
        f = np.asarray(fatal)
        if f.dtype == np.bool_:
            if f.shape == tuple(self.graph.grid.shape):
                f = f.reshape(-1)
            if f.shape != (self.graph.n_vertices,):
                raise ValueError(f"fatal mask must have shape ({self.graph.n_vertices},) or "
                                 f"{self.graph.grid.shape}, got {f.shape}")
            f = np.ascontiguousarray(f)
            n8 = (f.shape[0] // 8) * 8
            ids = np.empty(self.graph.n_vertices, dtype=np.int64)
            cnt, dropped = _mask_diff(f, self.fatal, f[:n8].view(np.uint64),
                                      self.fatal[:n8].view(np.uint64), ids)
            if dropped:
                n = self._rebuild(f)
                np.copyto(self.fatal, f)
            else:
                new = ids[:cnt]
                n = self._add(new)
                self.fatal[new] = True
        else:
            ids = _as_ids(self.graph, f)
            new = np.unique(ids[~self.fatal[ids]])
            n = self._add(new)
            self.fatal[new] = True
        self.last_changed = n
        return n

    def reset(self) -> None:
        """Back to the envelope-only metric (no fatal vertices)."""
        self._reset()
        self.fatal[:] = False
        self.last_changed = 0

    def edge_safety(self, vertices) -> np.ndarray:
        """Least metric over each hyperedge's targets: ``(A,)`` for one vertex, ``(K, A)``
        for an array of ``K`` vertex ids (an image leaving the grid gives ``0``)."""
        if isinstance(vertices, np.ndarray) and vertices.dtype == np.int64 \
                and vertices.ndim == 1:
            ids, scalar = vertices, False
        elif isinstance(vertices, int | np.integer) and not isinstance(vertices, bool) \
                and 0 <= vertices < self.graph.n_vertices:
            ids, scalar = np.full(1, vertices, dtype=np.int64), True
        else:
            arr = np.asarray(vertices)
            if arr.size and not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"vertices must be integer ids, got dtype {arr.dtype}")
            if arr.ndim > 1:
                raise ValueError(f"vertices must be a scalar or 1-D array, got shape "
                                 f"{arr.shape}")
            ids, scalar = arr.reshape(-1).astype(np.int64), arr.ndim == 0
        g = self.graph
        res = np.empty((ids.shape[0], g.n_actions), dtype=np.int32)
        if _edge_min(ids, g.lo, g.hi, g.out, self._values, self._strd, res) < 0:
            raise ValueError(f"vertex ids outside 0..{g.n_vertices - 1}")
        return res[0] if scalar else res

    def box_safety(self, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
        """Least metric over each inclusive cell-index box ``i0[n] .. i1[n]`` (``(N, d)``
        int64, e.g. :meth:`Grid.touching` of an image box); ``0`` for a box leaving the
        grid. Returns ``(N,)`` int64."""
        i0 = np.ascontiguousarray(i0, dtype=np.int64)
        i1 = np.ascontiguousarray(i1, dtype=np.int64)
        if i0.ndim != 2 or i0.shape != i1.shape or i0.shape[1] != self.graph.grid.ndim:
            raise ValueError(f"boxes must be two (N, {self.graph.grid.ndim}) index arrays, "
                             f"got {i0.shape} and {i1.shape}")
        res = np.empty(i0.shape[0], dtype=np.int64)
        _box_min(self._values, self._shape, self._strd, i0, i1, res)
        return res

    def array_bytes(self) -> int:
        """Bytes of the NumPy arrays this metric holds (its own attributes and theirs, one
        level deep; the graph's look-up matrices excluded, shared arrays counted once)."""
        g = self.graph
        seen: set[int] = {id(g.lo), id(g.hi), id(g.out)}
        total = 0
        for v in vars(self).values():
            inner = [v] if isinstance(v, np.ndarray) else (
                list(vars(v).values()) if hasattr(v, "__dict__") and v is not g else [])
            for a in inner:
                if isinstance(a, np.ndarray) and id(a) not in seen:
                    seen.add(id(a))
                    total += a.nbytes
        return total

    def _rebuild(self, fatal: np.ndarray) -> int:
        """A fatal vertex was dropped: the envelope-only state plus the whole fatal set."""
        old = self._values.copy()
        self._reset()
        self._add(np.flatnonzero(fatal))
        return int(np.count_nonzero(old != self._values))

    def _add(self, new: np.ndarray) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reset(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class OperativeMetric(GraphMetric):
    """Pruning level against ``E \\ fatal`` (survivors = ``cap``), decremental re-sweeps.

    State: the levels, a bitmask of alive actions per vertex (the surviving edges of the
    survivors) and a witness action per pruned vertex (one attaining its level), plus
    compact copies of the three for :meth:`reset`."""

    kind: MetricKind = "operative"

    def __init__(self, graph: Hypergraph, envelope, index: ReverseIndex | None = None) -> None:
        super().__init__(graph, envelope, index)
        dt, nw = alive_dtype(graph.n_actions)
        self._alive = np.empty((graph.n_vertices, nw), dtype=dt)
        self._wit = np.zeros(graph.n_vertices, dtype=witness_dtype(graph.n_actions))
        self._scratch = LevelScratch(graph, self.index, resweep=True)
        _sweep(graph, self.envelope, self.index, self._scratch, self._values, self._alive,
               self._wit)
        self._initial, self._sentinel = _compact(self._values, self.cap)
        self._initial_alive = self._alive.copy()
        self._initial_wit = self._wit.copy()

    def _add(self, new: np.ndarray) -> int:
        s = self._scratch
        n = _zero_sources(new, self._values, self._alive, s.queue)
        if n == 0:
            return 0
        return n + run_levels(RESWEEP, self.index, s, self.graph, n, self._values,
                              self._alive, self._wit)

    def _reset(self) -> None:
        _restore(self._initial, self._sentinel, self.cap, self._values)
        np.copyto(self._alive, self._initial_alive)
        np.copyto(self._wit, self._initial_wit)


class ProximityMetric(GraphMetric):
    """Graph distance to ``B = (not E) ∪ fatal`` (unreachable = ``cap``), incremental BFS."""

    kind: MetricKind = "proximity"

    def __init__(self, graph: Hypergraph, envelope, index: ReverseIndex | None = None) -> None:
        super().__init__(graph, envelope, index)
        self._scratch = LevelScratch(graph, self.index)
        _distances(graph, ~self.envelope, self.index, self._scratch, self._values)
        self._initial, self._sentinel = _compact(self._values, self.cap)

    def _add(self, new: np.ndarray) -> int:
        s = self._scratch
        n = _zero_sources(new, self._values, _NO_ALIVE, s.queue)
        if n == 0:
            return 0
        return n + run_levels(DISTANCE, self.index, s, self.graph, n, self._values,
                              _NO_ALIVE, _NO_WIT)

    def _reset(self) -> None:
        _restore(self._initial, self._sentinel, self.cap, self._values)


def graph_metric(graph: Hypergraph, envelope, kind: MetricKind = "operative",
                 index: ReverseIndex | None = None) -> GraphMetric:
    """:class:`OperativeMetric` or :class:`ProximityMetric` by ``kind`` (``index``: the
    graph's reverse index to share between metric objects; None builds one)."""
    if kind == "operative":
        return OperativeMetric(graph, envelope, index)
    if kind == "proximity":
        return ProximityMetric(graph, envelope, index)
    raise ValueError(f"unknown metric kind {kind!r}; choose one of {', '.join(METRIC_KINDS)}")
