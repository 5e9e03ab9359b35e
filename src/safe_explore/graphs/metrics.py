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
  Incremental updates wrap :class:`~safe_explore.graphs.repruning.OnlinePruner` (perceived
  fatal vertices shrink its envelope), so values stay exactly equal to a from-scratch prune.
* **Proximity metric** ``proximity(v)``: graph distance from ``v`` to ``B``: ``0`` on ``B``;
  otherwise ``1 + min_a min_{w ∈ img(v, a)} proximity(w)``, where an image leaving the grid
  counts as a target at distance ``0`` (such a ``v ∉ B`` gets ``1``). It is the
  shortest-path distance on the union of all successor relations (the most pessimistic
  action *and* outcome). Vertices that cannot reach ``B`` get the same cap ``V + 1``
  (a reachable distance is at most ``V``). Computed by a multi-source FIFO BFS on the
  reverse graph, the predecessors of a cell ``u`` being found in the corner-bucket index of
  :mod:`~safe_explore.graphs.pruning` (edges whose image box contains ``u``; built once per
  metric object). Incremental update when ``B`` grows by ``S``: distances only decrease and
  ``d'(v) = min(d(v), dist(v, S))``; a BFS from ``S`` that pushes a vertex only when its
  value strictly decreases computes exactly that (along a shortest path to ``S`` every
  vertex strictly improves), touching only the vertices whose value changes (and scanning
  their predecessors).
* ``edge_safety(v)``: for each action, the least metric over the cells of its image box
  (an image leaving the grid gives ``0``); ``(A,)`` for one vertex, ``(K, A)`` for ``K``.
  Images are small index boxes, so a direct min over the box (Numba) is used.
* ``update(fatal)`` takes the *cumulative* fatal mask (bool ``(V,)`` or grid-shaped) or an
  integer array of *newly* fatal vertex ids, and returns the number of vertices whose
  value changed. Fatal sets normally only grow in an episode (knowledge maps never turn a
  fatal cell back); if a mask drops a fatal vertex, the proximity metric recomputes from
  its cached envelope-only values (still exact), the operative metric just passes the new
  envelope on to the pruner. ``reset()`` restores the envelope-only values (episode start)
  from a cached copy.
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
from .pruning import (
    LEVEL_ALIVE,
    _scan_next,
    _scan_start,
    as_envelope,
    build_corner_index,
    init_edges,
    prune,
)
from .repruning import OnlinePruner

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


def _as_fatal(graph: Hypergraph, fatal) -> tuple[np.ndarray, bool]:
    """``(mask, is_cumulative)`` from a bool mask or an integer array of vertex ids."""
    f = np.asarray(fatal)
    if f.dtype == np.bool_:
        return _as_mask(graph, f, "fatal mask"), True
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"fatal must be a boolean mask or integer vertex ids, got dtype "
                         f"{f.dtype}")
    ids = f.reshape(-1).astype(np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= graph.n_vertices):
        raise ValueError(f"fatal vertex ids outside 0..{graph.n_vertices - 1}")
    m = np.zeros(graph.n_vertices, dtype=bool)
    m[ids] = True
    return m, False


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
    if isinstance(graph, Hypergraph):
        grid = graph.grid
    elif isinstance(graph, Grid):
        grid = graph
    else:
        raise ValueError(f"fatal_vertices needs a Hypergraph (or Grid), got "
                         f"{type(graph).__name__}")
    if not isinstance(knowledge_map, KnowledgeMap):
        raise ValueError(f"fatal_vertices needs a KnowledgeMap, got "
                         f"{type(knowledge_map).__name__}")
    mgrid = knowledge_map.grid
    dims = [int(k) for k in dims]
    if len(dims) != mgrid.ndim:
        raise ValueError(f"dims must name one graph axis per map axis ({mgrid.ndim}), got "
                         f"{len(dims)}")
    if len(set(dims)) != len(dims) or any(k < 0 or k >= grid.ndim for k in dims):
        raise ValueError(f"dims must be distinct graph axes in 0..{grid.ndim - 1}, got {dims}")
    # per map axis j: range of map cells touched by each graph cell along axis dims[j]
    ranges = []
    for j, k in enumerate(dims):
        clo, chi = cell_bounds_1d(grid, k, np.arange(grid.shape[k]))
        o, h, n = mgrid.origin[j], mgrid.cell_size[j], mgrid.shape[j]
        i0 = np.ceil((clo - o) / h - 1.0 - INDEX_TOL).astype(np.int64)
        i1 = np.floor((chi - o) / h + INDEX_TOL).astype(np.int64)
        ok = (i1 >= 0) & (i0 <= n - 1)
        ranges.append((np.clip(i0, 0, n - 1), np.clip(i1, 0, n - 1), ok))
    fat = (knowledge_map.status == FATAL).astype(np.int64)
    sat = fat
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
    order = np.argsort(dims)
    proj = proj.transpose(order)
    full = [1] * grid.ndim
    for k in dims:
        full[k] = grid.shape[k]
    return np.broadcast_to(proj.reshape(full), grid.shape).reshape(-1).copy()


# --- kernels --------------------------------------------------------------------------------
@nb.njit(cache=True)
def _relax(queue, tail, dist, shape, strd, width, offsets, entries, ext, n_a):
    """FIFO BFS on the reverse graph from ``queue[:tail]`` (values already set).

    Popping ``u`` visits every in-grid edge whose image contains ``u`` (corner buckets
    ``[u - W + 1, u]``); its source ``v`` is set to ``dist[u] + 1`` and pushed when that is
    a strict decrease. Returns the number of vertices pushed here (each changed value).
    """
    d = shape.shape[0]
    mu = np.empty(d, dtype=np.int64)
    c = np.empty(d, dtype=np.int64)
    cmin = np.empty(d, dtype=np.int64)
    head = 0
    n_set = 0
    while head < tail:
        u = queue[head]
        head += 1
        nxt = dist[u] + 1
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
                    v = entries[p] // n_a
                    if dist[v] > nxt:
                        dist[v] = nxt
                        queue[tail] = v
                        tail += 1
                        n_set += 1
            if not _scan_next(mu, cmin, c):
                break
    return n_set


@nb.njit(cache=True)
def _edge_min(vertices, lo, hi, out, values, strd, res):
    """``res[i, a]`` = least ``values`` over the image of edge ``(vertices[i], a)``."""
    n_a = out.shape[1]
    d = lo.shape[2]
    c = np.empty(d, dtype=np.int64)
    for i in range(vertices.shape[0]):
        v = vertices[i]
        for a in range(n_a):
            if out[v, a]:
                res[i, a] = 0
                continue
            for k in range(d):
                c[k] = lo[v, a, k]
            m = values[0]
            first = True
            while True:
                f = 0
                for k in range(d):
                    f += c[k] * strd[k]
                x = values[f]
                if first or x < m:
                    m = x
                    first = False
                k = d - 1
                while k >= 0:
                    c[k] += 1
                    if c[k] <= hi[v, a, k]:
                        break
                    c[k] = lo[v, a, k]
                    k -= 1
                if k < 0:
                    break
            res[i, a] = m


# --- from scratch ---------------------------------------------------------------------------
def operative_from_scratch(graph: Hypergraph, envelope, fatal=None) -> np.ndarray:
    """Operative metric ``(V,)`` int32: the levels of :func:`prune` against ``E \\ fatal``
    (same sweep BFS, run on the packed index of this module; :func:`prune` itself when the
    packing does not apply)."""
    _check_graph(graph, "operative_from_scratch")
    env = as_envelope(graph.grid, envelope)
    if fatal is not None:
        env &= ~_as_mask(graph, fatal, "fatal mask")
    v, n_a = graph.n_vertices, graph.n_actions
    alive_edge = np.zeros((v, n_a), dtype=bool)
    count = np.zeros(v, dtype=np.int32)
    init_edges(graph, env, env, alive_edge, count)
    packed = _packed_index(graph, ~alive_edge)
    if packed is None:
        level = prune(graph, env).level
    else:
        del alive_edge
        level = np.where(env, np.int32(LEVEL_ALIVE), np.int32(0)).astype(np.int32)
        first = np.flatnonzero(env & (count == 0))
        level[first] = 1
        queue = np.empty(v, dtype=np.int64)
        queue[:first.size] = first
        offsets, src, ext, width = packed
        _prune_packed(queue, first.size, level, count, np.asarray(graph.grid.shape,
                      dtype=np.int64), strides(graph.grid), width, offsets, src, ext)
    return np.where(level == LEVEL_ALIVE, np.int32(metric_cap(graph)), level).astype(np.int32)


@nb.njit(cache=True)
def _rev_count(lo, hi, out, strd, offsets, width):
    """Counting sort, pass 1: ``offsets[c + 1]`` = edges not in ``out`` (bool ``(V, A)``)
    whose image corner is ``c``."""
    n_v, n_a, d = lo.shape
    offsets[:] = 0
    for k in range(d):
        width[k] = 1
    for v in range(n_v):
        for a in range(n_a):
            if out[v, a]:
                continue
            c = 0
            for k in range(d):
                c += np.int64(lo[v, a, k]) * strd[k]
                w = np.int64(hi[v, a, k]) - np.int64(lo[v, a, k]) + 1
                if w > width[k]:
                    width[k] = w
            offsets[c + 1] += 1
    for i in range(1, offsets.shape[0]):
        offsets[i] += offsets[i - 1]


@nb.njit(cache=True)
def _rev_fill(lo, hi, out, strd, offsets, src, ext):
    """Pass 2: source vertex and packed image extents minus one (8 bits per axis, axis
    ``k`` at bits ``8k``) of each edge not in ``out``, by corner."""
    n_v, n_a, d = lo.shape
    for v in range(n_v):
        for a in range(n_a):
            if out[v, a]:
                continue
            c = 0
            x = np.uint64(0)
            for k in range(d):
                c += np.int64(lo[v, a, k]) * strd[k]
                x |= np.uint64(np.int64(hi[v, a, k]) - np.int64(lo[v, a, k])) << np.uint64(8 * k)
            q = offsets[c]
            src[q] = v
            ext[q] = x
            offsets[c] += 1
    for i in range(offsets.shape[0] - 1, 0, -1):
        offsets[i] = offsets[i - 1]
    offsets[0] = 0


@nb.njit(cache=True)
def _relax_packed(queue, tail, dist, shape, strd, width, offsets, src, ext):
    """:func:`_relax` on the packed index: containment of ``u`` in an image box is one SWAR
    test (every 8-bit field of ``ext | H`` minus the needed offsets keeps its high bit)."""
    d = shape.shape[0]
    mu = np.empty(d, dtype=np.int64)
    c = np.empty(d, dtype=np.int64)
    cmin = np.empty(d, dtype=np.int64)
    hbits = np.uint64(0)
    for k in range(d):
        hbits |= np.uint64(0x80) << np.uint64(8 * k)
    last = np.uint64(8 * (d - 1))
    head = 0
    n_set = 0
    while head < tail:
        u = queue[head]
        head += 1
        nxt = dist[u] + 1
        _scan_start(u, shape, strd, width, mu, cmin, c)
        while True:
            base = 0
            need = np.uint64(0)
            for k in range(d - 1):
                base += c[k] * strd[k]
                need |= np.uint64(mu[k] - c[k]) << np.uint64(8 * k)
            for ci in range(cmin[d - 1], mu[d - 1] + 1):
                nd = need | (np.uint64(mu[d - 1] - ci) << last)
                for p in range(offsets[base + ci], offsets[base + ci + 1]):
                    if ((np.uint64(ext[p]) | hbits) - nd) & hbits != hbits:
                        continue
                    v = src[p]
                    if dist[v] > nxt:
                        dist[v] = nxt
                        queue[tail] = v
                        tail += 1
                        n_set += 1
            if not _scan_next(mu, cmin, c):
                break
    return n_set


@nb.njit(cache=True)
def _prune_packed(queue, tail, level, count, shape, strd, width, offsets, src, ext):
    """The sweep BFS of :func:`~safe_explore.graphs.pruning.prune` on the packed index of
    the initially alive edges: popping ``u`` kills every alive edge whose image contains
    ``u``; a vertex whose last edge dies gets ``level(u) + 1`` and is pushed."""
    d = shape.shape[0]
    mu = np.empty(d, dtype=np.int64)
    c = np.empty(d, dtype=np.int64)
    cmin = np.empty(d, dtype=np.int64)
    alive = np.ones(src.shape[0], dtype=np.bool_)
    hbits = np.uint64(0)
    for k in range(d):
        hbits |= np.uint64(0x80) << np.uint64(8 * k)
    last = np.uint64(8 * (d - 1))
    head = 0
    while head < tail:
        u = queue[head]
        head += 1
        nxt = level[u] + 1
        _scan_start(u, shape, strd, width, mu, cmin, c)
        while True:
            base = 0
            need = np.uint64(0)
            for k in range(d - 1):
                base += c[k] * strd[k]
                need |= np.uint64(mu[k] - c[k]) << np.uint64(8 * k)
            for ci in range(cmin[d - 1], mu[d - 1] + 1):
                nd = need | (np.uint64(mu[d - 1] - ci) << last)
                for p in range(offsets[base + ci], offsets[base + ci + 1]):
                    if not alive[p]:
                        continue
                    if ((np.uint64(ext[p]) | hbits) - nd) & hbits != hbits:
                        continue
                    alive[p] = False
                    v = src[p]
                    count[v] -= 1
                    if count[v] == 0:
                        level[v] = nxt
                        queue[tail] = v
                        tail += 1
            if not _scan_next(mu, cmin, c):
                break
    return tail


def _packed_index(graph: Hypergraph, skip: np.ndarray):
    """``(offsets, src, ext, width)`` of the edges not in ``skip`` (bool ``(V, A)``), or
    None when ``d > 8`` or an image extent exceeds 128 (the packing's limits)."""
    d = graph.ndim
    if d > 8:
        return None
    strd = strides(graph.grid)
    n_in = graph.n_edges - int(np.count_nonzero(skip))
    width = np.ones(d, dtype=np.int64)
    offsets = np.empty(graph.n_vertices + 1, dtype=np.int32 if n_in < 2**31 - 1
                       else np.int64)
    _rev_count(graph.lo, graph.hi, skip, strd, offsets, width)
    if width.max() > 128:
        return None
    src = np.empty(n_in, dtype=np.int32 if graph.n_vertices < 2**31 - 1 else np.int64)
    ext = np.empty(n_in, dtype=np.uint32 if d <= 4 else np.uint64)
    _rev_fill(graph.lo, graph.hi, skip, strd, offsets, src, ext)
    return offsets, src, ext, width


class _Reverse:
    """Corner-bucket reverse index of all in-grid edges plus the BFS scratch.

    Like :func:`~safe_explore.graphs.pruning.build_corner_index`, but each entry keeps the
    edge's *source vertex* (no division by ``A`` in the BFS) and its image extents packed in
    one word (8 bits per axis) when ``d <= 8`` and every extent is at most 128; otherwise the
    generic corner index is used.
    """

    def __init__(self, graph: Hypergraph) -> None:
        self.shape = np.asarray(graph.grid.shape, dtype=np.int64)
        self.strd = strides(graph.grid)
        self.queue = np.empty(graph.n_vertices, dtype=np.int64)
        self.n_a = graph.n_actions
        self.index = None
        packed = _packed_index(graph, graph.out)
        if packed is None:
            self.index = build_corner_index(graph, ~graph.out)
        else:
            self.offsets, self.src, self.ext, self.width = packed

    def relax(self, dist: np.ndarray, sources: np.ndarray) -> int:
        """BFS from ``sources`` (sorted by value, ≤ 1 apart); returns vertices changed."""
        self.queue[:sources.size] = sources
        ix = self.index
        if ix is None:
            return int(_relax_packed(self.queue, sources.size, dist, self.shape, self.strd,
                                     self.width, self.offsets, self.src, self.ext))
        return int(_relax(self.queue, sources.size, dist, self.shape, self.strd, ix.width,
                          ix.offsets, ix.entries, ix.ext, self.n_a))


def _proximity(graph: Hypergraph, bad: np.ndarray, rev: _Reverse) -> np.ndarray:
    dist = np.full(graph.n_vertices, metric_cap(graph), dtype=np.int32)
    dist[bad] = 0
    one = ~bad & graph.out.any(axis=1)
    dist[one] = 1
    rev.relax(dist, np.concatenate([np.flatnonzero(bad), np.flatnonzero(one)]))
    return dist


def proximity_from_scratch(graph: Hypergraph, envelope, fatal=None) -> np.ndarray:
    """Proximity metric ``(V,)`` int32 by a multi-source BFS (builds the reverse index)."""
    _check_graph(graph, "proximity_from_scratch")
    bad = ~as_envelope(graph.grid, envelope)
    if fatal is not None:
        bad |= _as_mask(graph, fatal, "fatal mask")
    return _proximity(graph, bad, _Reverse(graph))


# --- incremental metric objects ---------------------------------------------------------------
class GraphMetric:
    """Common interface: ``values``, ``update(fatal)``, ``reset()``, ``edge_safety(v)``."""

    kind: MetricKind

    def __init__(self, graph: Hypergraph, envelope) -> None:
        self.graph = _check_graph(graph, type(self).__name__)
        self.envelope = as_envelope(graph.grid, envelope)
        self.cap = metric_cap(graph)
        self.fatal = np.zeros(graph.n_vertices, dtype=bool)
        self._strd = strides(graph.grid)
        self._values = np.empty(graph.n_vertices, dtype=np.int32)
        self.last_changed = 0

    @property
    def values(self) -> np.ndarray:
        """Read-only view ``(V,)`` int32 of the metric (higher is safer)."""
        v = self._values.view()
        v.flags.writeable = False
        return v

    def update(self, fatal) -> int:
        """Take the cumulative fatal mask or new fatal vertex ids; vertices changed."""
        mask, cumulative = _as_fatal(self.graph, fatal)
        if not cumulative:
            mask |= self.fatal
        n = self._update(mask)
        self.fatal = mask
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
        arr = np.asarray(vertices)
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"vertices must be integer ids, got dtype {arr.dtype}")
        if arr.ndim > 1:
            raise ValueError(f"vertices must be a scalar or 1-D array, got shape {arr.shape}")
        ids = arr.reshape(-1).astype(np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.graph.n_vertices):
            raise ValueError(f"vertex ids outside 0..{self.graph.n_vertices - 1}")
        res = np.empty((ids.size, self.graph.n_actions), dtype=np.int32)
        _edge_min(ids, self.graph.lo, self.graph.hi, self.graph.out, self._values, self._strd,
                  res)
        return res[0] if arr.ndim == 0 else res

    def _update(self, fatal: np.ndarray) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reset(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class OperativeMetric(GraphMetric):
    """Pruning level against ``E \\ fatal`` (survivors = ``cap``), kept by an OnlinePruner."""

    kind: MetricKind = "operative"

    def __init__(self, graph: Hypergraph, envelope) -> None:
        super().__init__(graph, envelope)
        self.pruner = OnlinePruner(graph, self.envelope)
        self._map_levels(self._values)
        self._initial = self._values.copy()
        self._snapshot = self._state_copy()

    def _map_levels(self, dst: np.ndarray) -> None:
        lv = self.pruner.pruned.level
        np.copyto(dst, np.where(lv == LEVEL_ALIVE, np.int32(self.cap), lv))

    def _state_copy(self) -> dict[str, np.ndarray]:
        # the mutable state of OnlinePruner (its _flag returns to zero after every update)
        p, q = self.pruner, self.pruner.pruned
        return {"envelope": q.envelope.copy(), "alive_vertex": q.alive_vertex.copy(),
                "alive_edge": q.alive_edge.copy(), "level": q.level.copy(),
                "count": p._count.copy(), "emin": p._emin.copy()}

    def _update(self, fatal: np.ndarray) -> int:
        self.pruner.update(self.envelope & ~fatal)
        new = np.where(self.pruner.pruned.level == LEVEL_ALIVE, np.int32(self.cap),
                       self.pruner.pruned.level)
        n = int(np.count_nonzero(new != self._values))
        np.copyto(self._values, new)
        return n

    def _reset(self) -> None:
        p, s = self.pruner, self._snapshot
        for name in ("envelope", "alive_vertex", "alive_edge", "level"):
            np.copyto(getattr(p.pruned, name), s[name])
        np.copyto(p._count, s["count"])
        np.copyto(p._emin, s["emin"])
        np.copyto(self._values, self._initial)


class ProximityMetric(GraphMetric):
    """Graph distance to ``B = (not E) ∪ fatal`` (unreachable = ``cap``), incremental BFS."""

    kind: MetricKind = "proximity"

    def __init__(self, graph: Hypergraph, envelope) -> None:
        super().__init__(graph, envelope)
        self._rev = _Reverse(graph)
        np.copyto(self._values, _proximity(graph, ~self.envelope, self._rev))
        self._initial = self._values.copy()

    def _update(self, fatal: np.ndarray) -> int:
        if (self.fatal & ~fatal).any():  # a fatal vertex was dropped: recompute exactly
            old = self._values.copy()
            np.copyto(self._values, self._initial)
            self._add(np.flatnonzero(fatal))
            return int(np.count_nonzero(old != self._values))
        return self._add(np.flatnonzero(fatal & ~self.fatal))

    def _add(self, new: np.ndarray) -> int:
        src = new[self._values[new] > 0]
        self._values[src] = 0
        return src.size + self._rev.relax(self._values, src)

    def _reset(self) -> None:
        np.copyto(self._values, self._initial)


def graph_metric(graph: Hypergraph, envelope, kind: MetricKind = "operative") -> GraphMetric:
    """:class:`OperativeMetric` or :class:`ProximityMetric` by ``kind``."""
    if kind == "operative":
        return OperativeMetric(graph, envelope)
    if kind == "proximity":
        return ProximityMetric(graph, envelope)
    raise ValueError(f"unknown metric kind {kind!r}; choose one of {', '.join(METRIC_KINDS)}")
