"""Vertex classification (dissertation Ch. 6): violation types, levels, coefficients and
edge safety on a :class:`~safe_explore.graphs.hypergraph.Hypergraph`.

**Violation types.** A *type* ``j`` is a named set of vertices ``V_j`` (the cells where the
violation happens) of one *kind* (:data:`VIOLATION_KINDS`): ``"collision"`` (one per
obstacle), ``"map"`` (leaving the map) or ``"speed"`` (exceeding a speed limit). Kinds are
ordered by *undesirability* (:data:`UNDESIRABILITY`, rank 0 the worst): collision, then
map, then speed. A hyperedge ``(v, a)`` *violates* ``j`` in one step when its image touches
``V_j``; an image leaving the grid violates every type (nothing is known beyond the grid;
:meth:`VertexClassifier.edge_types` reports it as :data:`OUTSIDE`, ranked with ``"map"``).

**Levels.** ``level_j(v)`` is the pruning level of ``v`` against ``E_j = not V_j`` alone
(:mod:`~safe_explore.graphs.pruning` sweep semantics: ``0`` on ``V_j``; ``k ≥ 1`` = the
number of steps for which a policy surely keeps the state out of ``V_j``; survivors, which
can avoid ``V_j`` forever, get the metric cap ``V + 1``). Equivalently
``level_j(v) = max_a (1 + min_{u ∈ img(v,a)} level_j(u))`` with an image leaving the grid
counting ``0``. The scores use the level capped at the *horizon* ``L``:
``ℓ_j = min(level_j, L)`` (survivors and every level ``≥ L`` read ``L``); ``ℓ_j`` solves the
same equation capped, ``ℓ_j(v) = min(L, max_a (1 + e_j(v, a)))`` with
``e_j(v, a) = min_{u ∈ img(v,a)} ℓ_j(u)`` (``0`` for an image leaving the grid).

**Coefficients.** ``c_j(v) = #{a : min(L, 1 + e_j(v, a)) = ℓ_j(v)} / A`` for ``ℓ_j(v) ≥ 1``
(the share of ``v``'s actions that keep the level maximal), ``c_j(v) = 0`` on ``V_j``. At a
level ``≥ 1`` some action attains the level, so ``c_j ∈ [1/A, 1]`` there.

**Edge safety.** With an intensity ``I_j ≥ 0`` per type (the filter derives it from
perception: undesirability and distance, :mod:`safe_explore.filters.shields.vertex_class`),

    ``g(ℓ, c) = (ℓ + c) / (L + 1)``,
    ``σ(v, a) = min_{u ∈ img(v, a)} Σ_j I_j g(ℓ_j(u), c_j(u))``

(the worst target; ``σ = 0`` for an image leaving the grid). ``g`` is increasing in both
arguments and lexicographic in ``(ℓ, c)``: since ``c ≥ 1/A`` wherever ``ℓ ≥ 1`` and
``c = 0`` at ``ℓ = 0``, ``g(ℓ, c) < g(ℓ', c')`` whenever ``ℓ < ℓ'``; ``g ∈ [0, 1]``.

**Truncation at the horizon.** Only ``ℓ_j = min(level_j, L)`` is used, so every sweep of
the level engine stops before level ``L`` (``run_levels(..., kmax=L)``): stored values are
exact below ``L`` and upper bounds from ``L`` on (:meth:`VertexClassifier.levels` says
so), and the work of an update is confined to the vertices within ``L`` levels of the new
cells instead of every vertex that loses its survivor status.

**Algorithms.** All types share the graph's
:class:`~safe_explore.graphs.pruning.ReverseIndex` and one level-engine scratch
(:func:`~safe_explore.graphs.pruning.run_levels`). The *base* state (no violation cell:
only images leaving the grid count) is swept once; a type starts as a copy of it and its
cells are added with the engine's decremental re-sweep (``MODE_RESWEEP``, as
:class:`~safe_explore.graphs.metrics.OperativeMetric` does): exact, and proportional to the
vertices whose level changes. Growing a type (an obstacle perceived further) is the same
re-sweep; a type whose cells shrink (a belief withdrawn) is rebuilt from the base; merging
two types adds the cells of one to the other. Coefficients: from scratch by one pass over
the edges (vertices at level ``L`` whose images stay clear of cells below ``L - 1`` are
settled with one look-up per edge, forward dilation + summed-area table as in
:func:`~safe_explore.graphs.pruning.init_edges`), and after an update only for the vertices
whose capped level changed and their predecessors (found with one engine pass in
``MODE_DISTANCE`` on a scratch marker array). :func:`levels_reference`,
:func:`coefficients_reference` and :func:`edge_scores_reference` are the plain NumPy
definitions the kernels are tested against.

**Obstacle individuation** (:class:`ObstacleTracker`): the perceived FATAL map cells are
split into connected components (full ``3^d - 1`` neighbourhood: touching obstacles are
one); each component is one collision type, whose cells are its *belief*: the bounding box
of its FATAL cells grown by ``margin`` map cells on every side, minus the cells seen FREE
at that time (obstacles are axis-aligned boxes: the box of the seen part is inside the
obstacle, and its unseen continuation lies in unknown cells next to it). Components only
grow or merge (FATAL cells stay FATAL), so each old component lies in exactly one new one.
With ``monotone=True`` (the default) a belief never loses cells within an episode (the
union of the successive beliefs, merged beliefs united): a believed cell later seen FREE
stays believed. Conservative, and every update is an extension (a withdrawal would
rebuild the type from the base: ~0.3 s per large obstacle on the MAV's 1.3·10^6-vertex
graph); ``monotone=False`` gives the exact current belief.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import strides
from safe_explore.perception.knowledge_map import FATAL, FREE

from .hypergraph import Hypergraph
from .index_box import box_next, box_start
from .metrics import _NO_ALIVE, _NO_WIT, _index_for, _zero_sources, metric_cap
from .pruning import (
    MODE_DISTANCE,
    MODE_RESWEEP,
    MODE_SWEEP,
    LevelScratch,
    ReverseIndex,
    _box_count,
    _forward_dilation,
    _init_sweep,
    _padded_sat,
    _padded_strides,
    alive_dtype,
    run_levels,
    witness_dtype,
)
from .structured_levels import (
    MAX_PLANE_BYTES_PER_VERTEX,
    ProductStructure,
    StructuredSweeper,
    TypePlanes,
    _extract_boxes_slots,
    box_off_grid,
)

#: violation kinds, most undesirable first
VIOLATION_KINDS: tuple[str, ...] = ("collision", "map", "speed")
#: undesirability rank of each kind (0 = the most undesirable)
UNDESIRABILITY: dict[str, int] = {k: i for i, k in enumerate(VIOLATION_KINDS)}
#: the label :meth:`VertexClassifier.edge_types` gives an image leaving the grid
OUTSIDE = "outside-grid"
#: default horizon ``L`` (steps)
DEFAULT_HORIZON = 10


def check_kind(kind: str) -> str:
    """``kind`` if it is a known violation kind, else a ValueError naming them."""
    if kind not in UNDESIRABILITY:
        raise ValueError(f"unknown violation type kind {kind!r}; choose one of "
                         f"{', '.join(VIOLATION_KINDS)}")
    return kind


@dataclass(frozen=True)
class ViolationType:
    """A violation type: ``name`` (unique in a classifier), ``kind``
    (:data:`VIOLATION_KINDS`) and whether it is ``static`` (kept by
    :meth:`VertexClassifier.reset`: the map and speed limits) or perceived (obstacles)."""

    name: str
    kind: str
    static: bool = False

    def __post_init__(self) -> None:
        check_kind(self.kind)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a violation type needs a non-empty name, got {self.name!r}")

    @property
    def rank(self) -> int:
        """Undesirability rank (0 = the most undesirable kind)."""
        return UNDESIRABILITY[self.kind]


def _check_horizon(horizon) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) \
            or not 1 <= int(horizon) <= 1 << 20:
        raise ValueError(f"horizon must be an integer in 1..2^20, got {horizon!r}")
    return int(horizon)


def _as_cells(graph: Hypergraph, cells, name: str) -> np.ndarray:
    """Sorted unique int64 vertex ids from a bool ``(V,)`` / grid-shaped mask or ids."""
    c = np.asarray(cells)
    if c.dtype == np.bool_:
        if c.shape == tuple(graph.grid.shape):
            c = c.reshape(-1)
        if c.shape != (graph.n_vertices,):
            raise ValueError(f"cells of {name!r} must be a mask of shape ({graph.n_vertices},) "
                             f"or {graph.grid.shape}, got {c.shape}")
        return np.flatnonzero(c).astype(np.int64)
    if c.size and not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"cells of {name!r} must be a boolean mask or integer vertex ids, "
                         f"got dtype {c.dtype}")
    ids = c.reshape(-1).astype(np.int64, copy=False)
    if ids.size > 1 and not (ids[1:] > ids[:-1]).all():
        ids = np.unique(ids)
    if ids.size and (ids[0] < 0 or ids[-1] >= graph.n_vertices):
        raise ValueError(f"cells of {name!r}: vertex ids outside 0..{graph.n_vertices - 1}")
    return ids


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


def edge_scores_reference(graph: Hypergraph, cells: Sequence[int], levels: Sequence[np.ndarray],
                          coefficients: Sequence[np.ndarray], intensities, horizon: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """``(σ (A,), e (A, J))`` for the state in ``cells`` (min over them), by the definition."""
    n_a, lcap, surv = graph.n_actions, int(horizon), graph.n_vertices + 1
    inten = np.asarray(intensities, dtype=float)
    n_t = len(levels)
    sigma = np.full(n_a, np.inf)
    emin = np.full((n_a, n_t), lcap, dtype=np.int64)
    for v in cells:
        for a in range(n_a):
            if graph.out[v, a]:
                sigma[a] = 0.0
                emin[a] = 0
                continue
            for u in _image_cells(graph, int(v), a):
                s = 0.0
                for j in range(n_t):
                    x = int(levels[j][u])
                    lam = lcap if x == surv else min(x, lcap)
                    s += inten[j] * (lam + coefficients[j][u]) / (lcap + 1)
                    emin[a, j] = min(emin[a, j], lam)
                sigma[a] = min(sigma[a], s)
    return sigma, emin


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
    lv = lo[v, a]
    hv = hi[v, a]
    f = box_start(lv, strd, cur, d)
    while True:
        x = np.int64(values[f])
        if x < need and x != capv:
            return False
        f = box_next(lv, hv, strd, cur, d, f)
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


@nb.njit(cache=True)
def _edge_scores(cells, lo, hi, out, strd, values, coef, slots, inten, lcap, sigma, emin):
    """``σ`` per action and the least capped level per action and type over the images of
    the edges of ``cells`` (min over the cells too); ``values``/``coef``: ``(slots, V)``."""
    n_a = out.shape[1]
    d = lo.shape[2]
    n_t = slots.shape[0]
    cur = np.empty(d, dtype=np.int64)
    capv = np.int64(values.shape[1] + 1)
    scale = 1.0 / (lcap + 1.0)
    inv_a = 1.0 / n_a
    for a in range(n_a):
        sigma[a] = np.inf
        for t in range(n_t):
            emin[a, t] = lcap
    for i in range(cells.shape[0]):
        v = cells[i]
        for a in range(n_a):
            if out[v, a]:
                sigma[a] = 0.0
                for t in range(n_t):
                    emin[a, t] = 0
                continue
            lv = lo[v, a]
            hv = hi[v, a]
            f = box_start(lv, strd, cur, d)
            while True:
                s = 0.0
                for t in range(n_t):
                    j = slots[t]
                    lam = _capped(values[j, f], lcap, capv)
                    s += inten[t] * (lam + coef[j, f] * inv_a) * scale
                    if lam < emin[a, t]:
                        emin[a, t] = lam
                if s < sigma[a]:
                    sigma[a] = s
                f = box_next(lv, hv, strd, cur, d, f)
                if f < 0:
                    break


@nb.njit(cache=True)
def _box_scores(i0, i1, shape, strd, values, coef, slots, inten, lcap, n_a, sigma, emin):
    """As :func:`_edge_scores` for explicit inclusive index boxes ``i0[b]..i1[b]`` (``(B,
    d)``, unclipped: a box leaving the grid scores 0); ``sigma (B,)``, ``emin (B, J)``."""
    n_b, d = i0.shape
    n_t = slots.shape[0]
    cur = np.empty(d, dtype=np.int64)
    capv = np.int64(values.shape[1] + 1)
    scale = 1.0 / (lcap + 1.0)
    inv_a = 1.0 / n_a
    for b in range(n_b):
        if box_off_grid(i0, i1, shape, b):
            sigma[b] = 0.0
            for t in range(n_t):
                emin[b, t] = 0
            continue
        sigma[b] = np.inf
        for t in range(n_t):
            emin[b, t] = lcap
        lv = i0[b]
        hv = i1[b]
        f = box_start(lv, strd, cur, d)
        while True:
            s = 0.0
            for t in range(n_t):
                j = slots[t]
                lam = _capped(values[j, f], lcap, capv)
                s += inten[t] * (lam + coef[j, f] * inv_a) * scale
                if lam < emin[b, t]:
                    emin[b, t] = lam
            if s < sigma[b]:
                sigma[b] = s
            f = box_next(lv, hv, strd, cur, d, f)
            if f < 0:
                break


@nb.njit(cache=True)
def _touch(x, o, h, lower, tol):
    """:meth:`Grid.touching` of one bound (the same float expressions; ``tol``:
    :data:`~safe_explore.geometry.grid.INDEX_TOL`, passed in since Numba freezes a global
    into the cached code, keyed on this file only)."""
    t = (x - o) / h
    if lower:
        return np.int64(np.ceil(t - 1.0 - tol))
    return np.int64(np.floor(t + tol))


@nb.njit(cache=True)
def _touch_boxes(lo, hi, dims, origin, h, i0, i1, tol):
    """The cells each image box ``lo[b]..hi[b]`` (model coordinates; graph axis ``k`` is
    model component ``dims[k]``) touches (:meth:`Grid.touching`): ``i0[b]..i1[b]``."""
    for b in range(lo.shape[0]):
        for k in range(dims.shape[0]):
            i0[b, k] = _touch(lo[b, dims[k]], origin[k], h[k], True, tol)
            i1[b, k] = _touch(hi[b, dims[k]], origin[k], h[k], False, tol)


@nb.njit(cache=True)
def _image_materialize(lo, hi, dims, origin, h, i0, i1, m, shape, dn_all, hn_all, pend_all,
                       bufs, slots, lcap, cap, values, alive, wit, coef, tol):
    """The pending states (lazy fast path) of the cells :func:`_image_scores` reads for
    the image boxes ``lo[b]..hi[b]``, written into the types' arrays (one call)."""
    _touch_boxes(lo, hi, dims, origin, h, i0, i1, tol)
    _extract_boxes_slots(i0, i1, m, shape, dn_all, hn_all, pend_all, bufs, slots, lcap, cap,
                         values, alive, wit, coef)


@nb.njit(cache=True)
def _image_scores(lo, hi, dims, origin, h, shape, strd, values, coef, slots, inten, lcap,
                  n_a, ranks, n_ranks, i0, i1, sigma, emin, adm, tol):
    """State-image decision kernel: the cells each image box ``lo[a]..hi[a]`` touches
    (:func:`_touch_boxes`), their scores (:func:`_box_scores`) and the lexicographic
    one-step screen: per rank ``r = 0..n_ranks-1`` keep the admissible actions avoiding the
    most types of rank ``r`` (``ranks[t] < 0``: a type left out of the screen)."""
    n_b = lo.shape[0]
    _touch_boxes(lo, hi, dims, origin, h, i0, i1, tol)
    _box_scores(i0, i1, shape, strd, values, coef, slots, inten, lcap, n_a, sigma, emin)
    n_t = slots.shape[0]
    for b in range(n_b):
        adm[b] = True
    for r in range(n_ranks):
        best = -1
        for b in range(n_b):
            if adm[b]:
                c = 0
                for t in range(n_t):
                    if ranks[t] == r and emin[b, t] >= 1:
                        c += 1
                if c > best:
                    best = c
        for b in range(n_b):
            if adm[b]:
                c = 0
                for t in range(n_t):
                    if ranks[t] == r and emin[b, t] >= 1:
                        c += 1
                if c < best:
                    adm[b] = False


@nb.njit(cache=True)
def _reset_marks(ids, n, mark, value):
    for i in range(n):
        mark[ids[i]] = value


# --- the classifier --------------------------------------------------------------------------
class VertexClassifier:
    """Levels and coefficients of every vertex for every violation type, kept up to date as
    types are added, grown, merged or removed (module docstring).

    Args:
        graph: the hypergraph.
        horizon: ``L``, the cap of the levels in the scores (steps, ``>= 1``).
        index: the graph's :class:`~safe_explore.graphs.pruning.ReverseIndex` to share
            (None builds one).
        capacity: type slots allocated at first (grown by doubling).
        structured: use the bitplane fast path (:mod:`~safe_explore.graphs.structured_levels`)
            when the graph is translation invariant along its first axes (checked exactly
            on every edge): None (default) when detected, False never. The results are the
            same either way (tested).

    State per type slot: raw levels (``int32``), the engine's alive-action bitmask and
    witness per vertex, and a coefficient count (``uint8``): 8 bytes per vertex for 9
    actions. Shared: the reverse index, the engine scratch, the base state.
    """

    def __init__(self, graph: Hypergraph, horizon: int = DEFAULT_HORIZON,
                 index: ReverseIndex | None = None, capacity: int = 4,
                 structured: bool | None = None) -> None:
        if not isinstance(graph, Hypergraph):
            raise ValueError(f"VertexClassifier needs a Hypergraph, got {type(graph).__name__}")
        if graph.n_actions > 255:
            raise ValueError("VertexClassifier supports at most 255 actions (uint8 counts)")
        self.graph = graph
        self.horizon = _check_horizon(horizon)
        self.index = _index_for(graph, index)
        self.cap = metric_cap(graph)
        self._strd = strides(graph.grid)
        self._shape = np.asarray(graph.grid.shape, dtype=np.int64)
        self._scratch = LevelScratch(graph, self.index, resweep=True)
        n_v = graph.n_vertices
        self._adt, self._nw = alive_dtype(graph.n_actions)
        self._wdt = witness_dtype(graph.n_actions)
        # base state: no violation cell (only images leaving the grid count)
        self._base_values = np.empty(n_v, dtype=np.int32)
        self._base_alive = np.empty((n_v, self._nw), dtype=self._adt)
        self._base_wit = np.zeros(n_v, dtype=self._wdt)
        self._base_coef = np.empty(n_v, dtype=np.uint8)
        self._sweeper: StructuredSweeper | None = None
        if structured is not False:
            st = ProductStructure.detect(graph)
            if st is not None and st.plane_bytes(self.horizon) <= max(
                    1 << 26, MAX_PLANE_BYTES_PER_VERTEX * n_v):
                self._sweeper = StructuredSweeper(st, self.horizon, n_v)
        if self._sweeper is not None:
            self._sweeper.build_base(self._base_values, self._base_alive, self._base_wit,
                                     self._base_coef)
        else:
            sc = self._scratch
            n = _init_sweep(graph.lo, graph.out, np.ones(n_v, dtype=bool), self._base_values,
                            self._base_alive, self.cap, sc.queue)
            run_levels(MODE_SWEEP, self.index, sc, graph, n, self._base_values,
                       self._base_alive, self._base_wit, kmax=self.horizon)
            self._full_coefficients(self._base_values, self._base_coef)
        self._mark = np.full(n_v, 2, dtype=np.int32)  # predecessor marker (MODE_DISTANCE)
        cap = max(1, int(capacity))
        # every slot starts as the base state: the slots' pages are touched here, at
        # construction, not at a type's first sighting (page faults: 20-37 ms per slot of
        # the MAV graph), and a slot is reset only where it may differ from the base
        # (``_dirty``: a vertex id range per slot)
        self._values = np.empty((cap, n_v), dtype=np.int32)
        self._alive = np.empty((cap, n_v, self._nw), dtype=self._adt)
        self._wit = np.empty((cap, n_v), dtype=self._wdt)
        self._coef = np.empty((cap, n_v), dtype=np.uint8)
        self._fill_base(0, cap)
        self._member = np.zeros((cap, n_v), dtype=bool)  # V_j of each slot
        self._member.fill(False)
        self._count = np.zeros(cap, dtype=np.int64)
        self._dirty = np.zeros((cap, 2), dtype=np.int64)  # [lo, hi): may differ from base
        # per slot (fast path): the type's bitplanes (None: not held; at most
        # PLANE_BUFFERS types hold them, the least recently swept gives them up) and
        # whether they hold its current cells (False after a re-sweep of the engine)
        self._planes: list[TypePlanes | None] = [None] * cap
        self._planes_ok = np.ones(cap, dtype=bool)
        self._plane_free: list[TypePlanes] = []
        self._plane_lru: list[int] = []  # slots holding planes, least recently swept first
        self._lazy: set[int] = set()  # slots whose planes hold pending vertex states
        if self._sweeper is not None:  # allocated and touched here (first touch: 30-50 ms)
            for p in self._sweeper.new_buffers(self.PLANE_BUFFERS):
                p.touch()
                self._sweeper.clean(p)
                self._plane_free.append(p)
            self._stack = self._sweeper.stack
        else:
            self._stack = (np.zeros((1, 1, 1, 1), np.uint64),
                           np.zeros((1, 1, 1, 1, 1), np.uint64), np.zeros((1, 1, 1), np.uint64))
        self._types: dict[str, ViolationType] = {}
        self._slot: dict[str, int] = {}
        self._free = list(range(cap - 1, -1, -1))
        self.last_changed = 0
        self.last_touched = 0

    # --- introspection ------------------------------------------------------------------
    @property
    def types(self) -> tuple[ViolationType, ...]:
        """The types in insertion order (the order of :meth:`edge_scores`' intensities)."""
        return tuple(self._types.values())

    @property
    def type_names(self) -> tuple[str, ...]:
        """Names of the current violation types, in the order they were added."""
        return tuple(self._types)

    def ordered_types(self) -> tuple[ViolationType, ...]:
        """The types by undesirability (most undesirable first; ties by name)."""
        return tuple(sorted(self._types.values(), key=lambda t: (t.rank, t.name)))

    def type(self, name: str) -> ViolationType:
        """The violation type ``name`` (ValueError naming the known ones)."""
        if name not in self._types:
            known = ", ".join(self._types) or "none"
            raise ValueError(f"unknown violation type {name!r}; known types: {known}")
        return self._types[name]

    def __contains__(self, name: str) -> bool:
        return name in self._types

    def _s(self, name: str) -> int:
        self.type(name)
        return self._slot[name]

    def levels(self, name: str) -> np.ndarray:
        """Stored levels ``(V,)`` int32 of type ``name`` (read-only): exact below the
        horizon ``L``, upper bounds from ``L`` on (survivors of the truncated sweep
        ``V + 1``); use :meth:`capped_levels` for ``ℓ_j``."""
        s = self._s(name)
        self._materialize(s)
        v = self._values[s].view()
        v.flags.writeable = False
        return v

    def capped_levels(self, name: str) -> np.ndarray:
        """``ℓ_j = min(level_j, L)`` (survivors ``L``), ``(V,)`` int32."""
        s = self._s(name)
        self._materialize(s)
        raw = self._values[s]
        return np.where(raw == self.cap, self.horizon, np.minimum(raw, self.horizon)
                        ).astype(np.int32)

    def coefficients(self, name: str) -> np.ndarray:
        """``c_j``, ``(V,)`` float64 in ``[0, 1]``."""
        s = self._s(name)
        self._materialize(s)
        return self._coef[s] / float(self.graph.n_actions)

    def materialize(self) -> None:
        """Write every vertex state still held only by a type's bitplanes into the type's
        arrays (lazy fast path, :attr:`LAZY`); the readers of this class do it themselves
        for the vertices they read."""
        for s in list(self._lazy):
            self._materialize(s)

    def cells(self, name: str) -> np.ndarray:
        """Sorted vertex ids of ``V_j``."""
        return np.flatnonzero(self._member[self._s(name)])

    def array_bytes(self) -> int:
        """Bytes of the arrays held (type slots, base state, scratch, index)."""
        total = sum(a.nbytes for a in (self._values, self._alive, self._wit, self._coef,
                                       self._member, self._base_values, self._base_alive,
                                       self._base_wit, self._base_coef, self._mark))
        total += sum(a.nbytes for a in vars(self._scratch).values()
                     if isinstance(a, np.ndarray))
        if self._sweeper is not None:
            total += self._sweeper.nbytes
            total += sum(p.nbytes for p in self._planes if p is not None)
            total += sum(p.nbytes for p in self._plane_free)
        return total + self.index.nbytes

    # --- type management ---------------------------------------------------------------
    def add_type(self, name: str, kind: str, cells=None, static: bool = False) -> int:
        """A new type with violation cells ``cells`` (bool mask or vertex ids; None: none
        yet); returns the number of vertices whose level differs from the base."""
        t = ViolationType(name, kind, static)
        if name in self._types:
            raise ValueError(f"violation type {name!r} exists already")
        ids = _as_cells(self.graph, np.zeros(0, np.int64) if cells is None else cells, name)
        s = self._take_slot()
        self._types[name] = t
        self._slot[name] = s
        self._load_base(s)
        n = self._add(s, ids)
        if static:  # written now (the classification), not at a later event
            self._materialize(s)
        return n

    def extend_type(self, name: str, cells) -> int:
        """Add violation cells to ``name`` (levels only decrease: incremental re-sweep)."""
        s = self._s(name)
        return self._add(s, _as_cells(self.graph, cells, name))

    def set_type(self, name: str, cells) -> int:
        """Make ``V_j`` exactly ``cells``: an extension when it is a superset of the current
        cells, else a rebuild from the base state."""
        s = self._s(name)
        ids = _as_cells(self.graph, cells, name)
        if int(np.count_nonzero(self._member[s, ids])) == self._count[s]:
            return self._add(s, ids)
        self._load_base(s)
        return self._add(s, ids)

    def merge_types(self, keep: str, others: Sequence[str]) -> int:
        """``V_keep ∪= V_o`` for each of ``others``, which are removed."""
        s = self._s(keep)
        extra = [self.cells(o) for o in others if o != keep]
        for o in others:
            if o != keep:
                self.remove_type(o)
        return self._add(s, np.unique(np.concatenate([np.zeros(0, np.int64), *extra])))

    def remove_type(self, name: str) -> None:
        """Drop the violation type ``name`` and free its slot."""
        s = self._s(name)
        del self._types[name]
        del self._slot[name]
        self._release_planes(s)
        self._free.append(s)

    def reset(self) -> None:
        """Remove every non-static type (an episode's perceived obstacles). The free plane
        buffers get the base's planes back here, so that the episode's first sightings
        skip those copies."""
        for t in list(self._types.values()):
            if not t.static:
                self.remove_type(t.name)
        for p in self._plane_free:
            assert self._sweeper is not None  # free plane buffers exist only with a sweeper
            self._sweeper.clean(p)

    # --- internals ---------------------------------------------------------------------------
    def _take_slot(self) -> int:
        if not self._free:
            old = self._values.shape[0]
            new = 2 * old
            for attr in ("_values", "_alive", "_wit", "_coef", "_member", "_count",
                         "_dirty"):
                a = getattr(self, attr)
                b = np.zeros((new, *a.shape[1:]), dtype=a.dtype)
                b[:old] = a
                setattr(self, attr, b)
            self._fill_base(old, new)
            self._planes = self._planes + [None] * (new - old)
            self._planes_ok = np.concatenate([self._planes_ok, np.ones(new - old, bool)])
            self._free = list(range(new - 1, old - 1, -1))
        return self._free.pop()

    #: at most this many types hold bitplanes of their own (about 19 MB each on the MAV
    #: graph); a type without them is rebuilt from the base when it grows
    PLANE_BUFFERS = 4
    #: a sweep on the bitplanes leaves the changed vertices' states in the type's planes
    #: (``TypePlanes.pending``) and writes them into the arrays only when something reads
    #: them (:meth:`_materialize`: a decision's cells, the engine's re-sweep, the accessors,
    #: a type giving up its planes); False: written at once. Same values either way
    LAZY = True

    def _materialize(self, s: int, boxes: tuple | None = None) -> None:
        """Write slot ``s``'s pending vertex states (only those of ``boxes = (i0, i1,
        shape)`` when given) into its arrays."""
        if s not in self._lazy:
            return
        p = self._lazy_planes(s)
        assert self._sweeper is not None  # pending states come from the sweeper's sweeps
        self._sweeper.materialize(p, self._values[s], self._alive[s], self._wit[s],
                                  self._coef[s], boxes)
        if not p.has_pending:
            self._lazy.discard(s)

    def _lazy_planes(self, s: int) -> TypePlanes:
        """The planes of slot ``s``, which has pending states (so it holds planes)."""
        p = self._planes[s]
        assert p is not None  # a slot in _lazy holds its planes until _release_planes
        return p

    def _lazy_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(bufs, slots)`` of the slots with pending states whose planes are in the
        sweeper's stack (for :func:`_extract_boxes_slots`)."""
        ss = [s for s in self._lazy if self._lazy_planes(s).stack is self._stack]
        return (np.asarray([self._lazy_planes(s).index for s in ss], dtype=np.int64),
                np.asarray(ss, dtype=np.int64))

    def _materialize_boxes(self, i0: np.ndarray, i1: np.ndarray) -> None:
        """Write the pending states of the cells of the index boxes ``i0[b]..i1[b]``."""
        for s in [s for s in self._lazy if self._lazy_planes(s).stack is not self._stack]:
            self._materialize(s, (i0, i1, self._shape))
        bufs, slots = self._lazy_buffers()
        if bufs.size:
            assert self._sweeper is not None  # pending states come from the sweeper's sweeps
            _extract_boxes_slots(i0, i1, self._sweeper.s.m, self._shape, *self._stack, bufs,
                                 slots, self.horizon, self.cap, self._values, self._alive,
                                 self._wit, self._coef)

    def _release_planes(self, s: int) -> None:
        """Slot ``s`` gives up its planes (its pending states are dropped: the caller
        writes them first, or resets the slot)."""
        p = self._planes[s]
        if p is not None:
            p.clear()
            self._planes[s] = None
            self._plane_lru.remove(s)
            self._plane_free.append(p)
        self._lazy.discard(s)

    def _take_planes(self, s: int) -> TypePlanes:
        """The planes of slot ``s``: its own (now the most recently swept), else free ones,
        else those of the least recently swept type without pending states (else of the
        least recently swept type), which then has none."""
        p = self._planes[s]
        if p is not None:
            self._plane_lru.remove(s)
        else:
            if len(self._plane_lru) < self.PLANE_BUFFERS:
                assert self._sweeper is not None  # planes are taken only with a sweeper
                p = self._plane_free.pop() if self._plane_free else self._sweeper.new_planes()
            else:
                # the least recently swept type whose arrays hold its state, else the
                # least recently swept one (its pending states are written first)
                old = next((o for o in self._plane_lru if o not in self._lazy),
                           self._plane_lru[0])
                p = self._planes[old]
                assert p is not None  # a slot in _plane_lru holds its planes
                self._materialize(old)
                self._release_planes(old)
                self._plane_free.pop()
            self._planes[s] = p
        self._plane_lru.append(s)
        return p

    def _fill_base(self, s0: int, s1: int) -> None:
        """Slots ``s0..s1-1`` hold the base state (every page written)."""
        for s in range(s0, s1):
            np.copyto(self._values[s], self._base_values)
            np.copyto(self._alive[s], self._base_alive)
            np.copyto(self._wit[s], self._base_wit)
            np.copyto(self._coef[s], self._base_coef)

    def _mark_dirty(self, s: int, lo: int, hi: int) -> None:
        """Slot ``s`` may differ from the base on the vertex ids ``lo..hi-1`` (too)."""
        d = self._dirty[s]
        if d[0] >= d[1]:
            d[0], d[1] = lo, hi
        else:
            d[0], d[1] = min(d[0], lo), max(d[1], hi)

    def _pred_range(self, lo: int, hi: int) -> tuple[int, int]:
        """A vertex id range ``[a, b)`` holding the vertices ``lo..hi`` and all their
        predecessors (the fast path's row offsets bound them; else every vertex)."""
        sw = self._sweeper
        if sw is None:
            return 0, self.graph.n_vertices
        st = sw.s
        per_row = st.nbit * st.inner
        r0 = max(0, lo // per_row - st.reach_hi)
        r1 = min(st.n_rows - 1, hi // per_row - st.reach_lo)
        return r0 * per_row, (r1 + 1) * per_row

    def _load_base(self, s: int) -> None:
        lo, hi = int(self._dirty[s, 0]), int(self._dirty[s, 1])
        if lo < hi:  # only where the slot may differ from the base
            np.copyto(self._values[s, lo:hi], self._base_values[lo:hi])
            np.copyto(self._alive[s, lo:hi], self._base_alive[lo:hi])
            np.copyto(self._wit[s, lo:hi], self._base_wit[lo:hi])
            np.copyto(self._coef[s, lo:hi], self._base_coef[lo:hi])
            self._dirty[s] = 0
        self._member[s] = False
        self._count[s] = 0
        p = self._planes[s]
        if p is not None:
            p.clear()
        self._lazy.discard(s)
        self._planes_ok[s] = True

    def _full_coefficients(self, values: np.ndarray, coef: np.ndarray) -> None:
        g = self.graph
        low = (values < self.horizon - 1) & (values != self.cap)
        if low.any():
            near = _forward_dilation(g.grid, low, self.index.width)
            sat = _padded_sat(g.grid, low)
        else:
            near = np.zeros(g.n_vertices, dtype=bool)
            sat = np.zeros(1, dtype=np.int32)
        _coef_all(g.lo, g.hi, g.out, self._strd, values, self.horizon, near, sat,
                  _padded_strides(g.grid), coef)

    def _add(self, s: int, ids: np.ndarray) -> int:
        """Add violation cells ``ids`` to slot ``s``: levels (re-sweep), then the
        coefficients of the vertices whose capped level changed and of their predecessors
        (all of them by one full pass when more than ``V / 8`` levels changed)."""
        new = ids[~self._member[s, ids]]
        self.last_changed = self.last_touched = 0
        if new.size == 0:
            return 0
        sw = self._sweeper
        if sw is not None and self._count[s] > 0:
            # the rows of V_j ∪ new (their extent is all the cost model needs; a sorted
            # union of the ids cost 10-30 ms on the MAV graph)
            rows = np.flatnonzero(self._member[s].reshape(sw.s.n_rows, -1).any(axis=1))
            nr = sw.rows_of(new)
            span = np.array([min(int(rows[0]), int(nr.min())),
                             max(int(rows[-1]), int(nr.max()))], dtype=np.int64)
            planes = sw.rebuild_pays(new.size, span)
            if planes and (self._planes[s] is None or not self._planes_ok[s]):
                # a large growth (or merge) after a re-sweep of the engine (the type's
                # planes are stale) or without planes: rebuild from the base on them
                mask = self._member[s].copy()
                mask[new] = True
                self._load_base(s)
                new = np.flatnonzero(mask)
        else:
            planes = sw is not None  # the slot holds the base state
        self._member[s, new] = True
        if planes:
            # the bitplane sweep over the new cells' window, on from the type's own planes
            # (the base's for a slot in the base state); only changed vertices are written
            assert sw is not None  # planes is True only with a sweeper
            pl = self._take_planes(s)
            self._count[s] += new.size
            n = sw.sweep_type(pl, new, self._values[s], self._alive[s],
                              self._wit[s], self._coef[s], lazy=self.LAZY)
            self._mark_dirty(s, *sw.written)
            if pl.has_pending:
                self._lazy.add(s)
            self.last_changed = self.last_touched = n
            return n
        self._materialize(s)  # the engine reads and writes the arrays
        self._planes_ok[s] = False  # the engine's re-sweep does not update the planes
        self._count[s] += new.size
        g, sc = self.graph, self._scratch
        values, alive, wit = self._values[s], self._alive[s], self._wit[s]
        n = _zero_sources(new, values, alive, sc.queue)
        if n:
            n += run_levels(MODE_RESWEEP, self.index, sc, g, n, values, alive, wit,
                            kmax=self.horizon)
        changed = sc.queue[:n]
        if n:  # written: the changed vertices and their predecessors (alive, witness)
            self._mark_dirty(s, *self._pred_range(int(changed.min()), int(changed.max())))
        # the capped level changed (a changed value decreased, so it is not a survivor's)
        low = changed[values[changed] < self.horizon]
        self.last_changed = int(n)
        if low.size > g.n_vertices // 8:  # most of the graph: one full pass is cheaper
            self._full_coefficients(values, self._coef[s])
            self._mark_dirty(s, 0, g.n_vertices)
            self.last_touched = g.n_vertices
        elif low.size:
            k = low.size
            self._mark[low] = 0
            sc.queue[:k] = low
            m = k + run_levels(MODE_DISTANCE, self.index, sc, g, k, self._mark, _NO_ALIVE,
                               _NO_WIT)
            touched = sc.queue
            _coef_some(touched, m, g.lo, g.hi, g.out, self._strd, values, self.horizon,
                       self._coef[s])
            self._mark_dirty(s, int(touched[:m].min()), int(touched[:m].max()) + 1)
            _reset_marks(touched, m, self._mark, np.int32(2))
            self.last_touched = int(m)
        return int(n)

    # --- edges -------------------------------------------------------------------------------
    def _check_intensities(self, intensities) -> np.ndarray:
        n_t = len(self._types)
        try:
            inten = np.asarray(intensities, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"intensities must be numbers, got {intensities!r}") from None
        if inten.shape != (n_t,):
            raise ValueError(f"intensities must have shape ({n_t},) (one per violation type: "
                             f"{', '.join(self._types) or 'none'}), got {inten.shape}")
        if np.isnan(inten).any():
            raise ValueError("intensities contain NaN")
        if not np.isfinite(inten).all() or (inten < 0).any():
            raise ValueError(f"intensities must be finite and >= 0, got {inten.tolist()}")
        return inten

    def _check_vertices(self, vertices) -> np.ndarray:
        v = np.atleast_1d(np.asarray(vertices))
        if v.ndim != 1 or (v.size and not np.issubdtype(v.dtype, np.integer)):
            raise ValueError(f"vertices must be integer ids, got {vertices!r}")
        v = v.astype(np.int64)
        if v.size == 0:
            raise ValueError("need at least one vertex")
        if v.min() < 0 or v.max() >= self.graph.n_vertices:
            raise ValueError(f"vertex ids outside 0..{self.graph.n_vertices - 1}")
        return v

    def edge_scores(self, vertices, intensities) -> tuple[np.ndarray, np.ndarray]:
        """``(σ, e)`` for a state held by the cells ``vertices`` (pessimistic: min over
        them): ``σ`` ``(A,)`` the edge safety (module docstring), ``e`` ``(A, J)`` int64 the
        least capped level of each type over each action's targets (``0``: the action can
        violate that type in one step). ``intensities``: ``(J,)`` in :attr:`types` order."""
        inten = self._check_intensities(intensities)
        cells = self._check_vertices(vertices)
        g = self.graph
        if self._lazy:  # the images of the cells' edges (those leaving the grid: empty)
            i0 = g.lo[cells].reshape(-1, g.ndim).astype(np.int64)
            i1 = g.hi[cells].reshape(-1, g.ndim).astype(np.int64)
            i1[g.out[cells].reshape(-1)] = -1
            self._materialize_boxes(i0, i1)
        slots = np.asarray([self._slot[n] for n in self._types], dtype=np.int64)
        sigma = np.empty(g.n_actions)
        emin = np.empty((g.n_actions, slots.size), dtype=np.int64)
        _edge_scores(cells, g.lo, g.hi, g.out, self._strd, self._values, self._coef, slots,
                     inten, np.int64(self.horizon), sigma, emin)
        return sigma, emin

    def box_scores(self, i0, i1, intensities) -> tuple[np.ndarray, np.ndarray]:
        """``(σ, e)`` as :meth:`edge_scores` for explicit image boxes: inclusive cell-index
        ranges ``i0[b]..i1[b]`` ``(B, d)`` (e.g. :meth:`Grid.touching` of the model's image
        of the state itself, tighter than the cell's edge by a cell width); a box leaving
        the grid scores ``σ = 0``, ``e = 0``. Returns ``(B,)`` and ``(B, J)``."""
        inten = self._check_intensities(intensities)
        i0 = np.ascontiguousarray(i0, dtype=np.int64)
        i1 = np.ascontiguousarray(i1, dtype=np.int64)
        d = self.graph.ndim
        if i0.ndim != 2 or i0.shape != i1.shape or i0.shape[1] != d:
            raise ValueError(f"boxes must be two (B, {d}) index arrays, got {i0.shape} and "
                             f"{i1.shape}")
        if self._lazy:
            self._materialize_boxes(i0, i1)
        slots = np.asarray([self._slot[n] for n in self._types], dtype=np.int64)
        sigma = np.empty(i0.shape[0])
        emin = np.empty((i0.shape[0], slots.size), dtype=np.int64)
        _box_scores(i0, i1, np.asarray(self.graph.grid.shape, dtype=np.int64), self._strd,
                    self._values, self._coef, slots, inten, np.int64(self.horizon),
                    self.graph.n_actions, sigma, emin)
        return sigma, emin

    def image_scores(self, lo: np.ndarray, hi: np.ndarray, dims: np.ndarray, intensities,
                     screen_ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fused decision path for state images: ``(σ, e, admissible)`` of the image boxes
        ``lo[b]..hi[b]`` (``(B, n)`` in model coordinates; graph axis ``k`` is component
        ``dims[k]``), i.e. :meth:`box_scores` of their :meth:`Grid.touching` cells, and the
        lexicographic one-step screen (``screen_ranks[j]``: the rank type ``j`` is screened
        at, ``-1`` to leave it out). No validation beyond the intensities (the filter's
        inner loop)."""
        inten = self._check_intensities(intensities)
        g = self.graph.grid
        n_b = lo.shape[0]
        slots = np.fromiter((self._slot[n] for n in self._types), dtype=np.int64,
                            count=len(self._types))
        i0 = np.empty((n_b, g.ndim), dtype=np.int64)
        i1 = np.empty((n_b, g.ndim), dtype=np.int64)
        sigma = np.empty(n_b)
        emin = np.empty((n_b, slots.size), dtype=np.int64)
        adm = np.empty(n_b, dtype=np.bool_)
        if self._lazy:  # the cells the kernel reads: the same boxes
            bufs, lslots = self._lazy_buffers()
            if bufs.size < len(self._lazy):
                _touch_boxes(lo, hi, dims, g.origin, g.cell_size, i0, i1, INDEX_TOL)
                self._materialize_boxes(i0, i1)
            else:
                assert self._sweeper is not None  # pending states come from its sweeps
                _image_materialize(lo, hi, dims, g.origin, g.cell_size, i0, i1,
                                   self._sweeper.s.m, self._shape, *self._stack, bufs,
                                   lslots, np.int64(self.horizon), self.cap, self._values,
                                   self._alive, self._wit, self._coef, INDEX_TOL)
        _image_scores(lo, hi, dims, g.origin, g.cell_size, self._shape, self._strd,
                      self._values, self._coef, slots, inten, np.int64(self.horizon),
                      self.graph.n_actions, screen_ranks, len(VIOLATION_KINDS), i0, i1, sigma,
                      emin, adm, INDEX_TOL)
        return sigma, emin, adm

    def edge_violations(self, vertices) -> np.ndarray:
        """``(K, A, J)`` bool: edge ``(v, a)`` can violate type ``j`` in one step (its image
        touches ``V_j`` or leaves the grid)."""
        cells = self._check_vertices(vertices)
        n_t = len(self._types)
        res = np.empty((cells.size, self.graph.n_actions, n_t), dtype=bool)
        ones = np.zeros(n_t)
        for i, v in enumerate(cells):
            res[i] = self.edge_scores([int(v)], ones)[1] == 0
        return res

    def edge_types(self, vertex: int, action: int) -> tuple[str, ...]:
        """Names of the types edge ``(vertex, action)`` violates in one step (its image
        touches their cells), most undesirable first (then by name); ``(OUTSIDE,)`` when
        the image leaves the grid (it then counts as violating every type in the levels
        and scores: nothing is known beyond the grid)."""
        if not 0 <= int(action) < self.graph.n_actions:
            raise ValueError(f"action {action} outside 0..{self.graph.n_actions - 1}")
        viol = self.edge_violations([vertex])[0, int(action)]
        if self.graph.out[int(vertex), int(action)]:
            return (OUTSIDE,)
        names = [n for n, hit in zip(self._types, viol, strict=True) if hit]
        return tuple(sorted(names, key=lambda n: (self._types[n].rank, n)))


def classify(graph: Hypergraph, violations: Mapping[str, tuple[str, object]],
             horizon: int = DEFAULT_HORIZON, index: ReverseIndex | None = None
             ) -> VertexClassifier:
    """A :class:`VertexClassifier` with the static types ``{name: (kind, cells)}``."""
    vc = VertexClassifier(graph, horizon, index, capacity=max(1, len(violations)))
    for name, (kind, cells) in violations.items():
        vc.add_type(name, kind, cells, static=True)
    return vc


# --- obstacle individuation ------------------------------------------------------------------
@nb.njit(cache=True)
def _label(fatal, shape, labels):
    """Connected components of ``fatal`` (flat, C order over ``shape``) with the full
    ``3^d - 1`` neighbourhood; ``labels`` -1 off ``fatal``, else 0..n-1 by first cell."""
    n = fatal.shape[0]
    d = shape.shape[0]
    strd = np.ones(d, dtype=np.int64)
    for k in range(d - 2, -1, -1):
        strd[k] = strd[k + 1] * shape[k + 1]
    for i in range(n):
        labels[i] = -1
    stack = np.empty(n, dtype=np.int64)
    idx = np.empty(d, dtype=np.int64)
    off = np.empty(d, dtype=np.int64)
    n_lab = 0
    for start in range(n):
        if not fatal[start] or labels[start] >= 0:
            continue
        labels[start] = n_lab
        top = 0
        stack[top] = start
        top += 1
        while top > 0:
            top -= 1
            u = stack[top]
            for k in range(d):
                idx[k] = (u // strd[k]) % shape[k]
                off[k] = -1
            while True:
                w = 0
                ok = True
                zero = True
                for k in range(d):
                    x = idx[k] + off[k]
                    if x < 0 or x >= shape[k]:
                        ok = False
                        break
                    if off[k] != 0:
                        zero = False
                    w += x * strd[k]
                if ok and not zero and fatal[w] and labels[w] < 0:
                    labels[w] = n_lab
                    stack[top] = w
                    top += 1
                k = d - 1
                while k >= 0:
                    if off[k] < 1:
                        off[k] += 1
                        break
                    off[k] = -1
                    k -= 1
                if k < 0:
                    break
        n_lab += 1
    return n_lab


def label_components(fatal: np.ndarray) -> tuple[np.ndarray, int]:
    """``(labels, n)``: connected components of a bool array (full neighbourhood); labels
    ``-1`` off the mask, ``0..n-1`` numbered by their first cell in C order."""
    f = np.ascontiguousarray(np.asarray(fatal, dtype=bool))
    labels = np.empty(f.size, dtype=np.int64)
    n = _label(f.reshape(-1), np.asarray(f.shape, dtype=np.int64), labels)
    return labels.reshape(f.shape), int(n)


def belief_cells(status: np.ndarray, component: np.ndarray, margin: int) -> np.ndarray:
    """The believed cells of one obstacle: the bounding box of ``component`` (bool, map
    shape) grown by ``margin`` cells per side (clipped to the map), minus FREE cells."""
    idx = np.nonzero(component)
    out = np.zeros(status.shape, dtype=bool)
    if not idx[0].size:
        return out
    sl = tuple(slice(max(0, int(i.min()) - margin), min(n, int(i.max()) + 1 + margin))
               for i, n in zip(idx, status.shape, strict=True))
    out[sl] = status[sl] != FREE
    return out


@dataclass
class ObstacleChange:
    """What one :meth:`ObstacleTracker.update` changed: obstacle ids that are ``new``,
    ``grown`` (belief a superset), ``rebuilt`` (belief lost cells seen free) and
    ``merged`` (``keep -> absorbed ids``)."""

    new: list[int]
    grown: list[int]
    rebuilt: list[int]
    merged: dict[int, list[int]]

    @property
    def any(self) -> bool:
        """Whether anything changed."""
        return bool(self.new or self.grown or self.rebuilt or self.merged)


class ObstacleTracker:
    """Individuates obstacles in a knowledge map's status (module docstring).

    :attr:`beliefs` maps a stable obstacle id to its believed map cells (bool, map shape);
    :attr:`components` to its perceived FATAL cells. Ids are never reused in an episode; a
    merge keeps the id of the component with the most FATAL cells (then the lowest id).
    """

    def __init__(self, map_grid: Grid, margin: int = 1, monotone: bool = True) -> None:
        if isinstance(margin, bool) or not isinstance(margin, int | np.integer) or margin < 0:
            raise ValueError(f"belief margin must be an integer >= 0, got {margin!r}")
        self.grid = map_grid
        self.margin = int(margin)
        self.monotone = bool(monotone)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: no obstacles, ids from 0."""
        self.beliefs: dict[int, np.ndarray] = {}
        self.components: dict[int, np.ndarray] = {}
        self._next = 0
        self._n_fatal = 0

    def update(self, status: np.ndarray) -> ObstacleChange:
        """Re-individuate from the map ``status`` (UNKNOWN/FREE/FATAL codes)."""
        st = np.asarray(status)
        if st.shape != tuple(self.grid.shape):
            raise ValueError(f"status must have the map shape {self.grid.shape}, got {st.shape}")
        fatal = st == FATAL
        change = ObstacleChange([], [], [], {})
        n_fatal = int(np.count_nonzero(fatal))
        if n_fatal == self._n_fatal:
            return change
        self._n_fatal = n_fatal
        labels, n = label_components(fatal)
        owners: dict[int, list[int]] = {}
        for oid, comp in self.components.items():
            lab = int(labels[comp][0])  # an old component lies in one new component
            owners.setdefault(lab, []).append(oid)
        comps: dict[int, np.ndarray] = {}
        beliefs: dict[int, np.ndarray] = {}
        for lab in range(n):
            comp = labels == lab
            olds = owners.get(lab, [])
            if not olds:
                oid = self._next
                self._next += 1
                change.new.append(oid)
            else:
                oid = max(olds, key=lambda o: (int(self.components[o].sum()), -o))
                others = sorted(o for o in olds if o != oid)
                if others:
                    change.merged[oid] = others
            b = belief_cells(st, comp, self.margin)
            if olds and oid not in change.new:
                prev = self.beliefs[oid]
                for o in change.merged.get(oid, []):
                    prev = prev | self.beliefs[o]
                if self.monotone:
                    b = b | prev
                if not np.array_equal(prev, b):
                    (change.grown if not (prev & ~b).any() else change.rebuilt).append(oid)
            comps[oid] = comp
            beliefs[oid] = b
        self.components = comps
        self.beliefs = beliefs
        return change
