"""Per-type state of the vertex classification: a *slot* per violation type holding its
raw levels (``int32``), the level engine's alive-action bitmask and witness and the
coefficient count (``uint8``) of every vertex, its cells ``V_j``, and the shared base state
every slot starts from. On the bitplane fast path (:mod:`~safe_explore.graphs.structured_levels`)
up to :attr:`TypeSlots.PLANE_BUFFERS` types also hold bitplanes, and a sweep may leave the
changed vertices' states pending in them (:attr:`TypeSlots.LAZY`) until something reads
them (*lazy materialisation*)."""

from __future__ import annotations

import numpy as np

from safe_explore.geometry.tiling import strides

from ..hypergraph import Hypergraph
from ..metrics import _index_for, metric_cap
from ..pruning import LevelScratch, ReverseIndex, alive_dtype, witness_dtype
from ..structured_levels import (
    MAX_PLANE_BYTES_PER_VERTEX,
    ProductStructure,
    StructuredSweeper,
    TypePlanes,
    _extract_boxes_slots,
)
from .kinds import DEFAULT_HORIZON, ViolationType, _check_horizon
from .levels import _sweep_base


def _sweeper_for(graph: Hypergraph, horizon: int, structured: bool | None
                 ) -> StructuredSweeper | None:
    """The bitplane sweeper of ``graph`` when it is translation invariant along its first
    axes and its planes fit (``structured``: None when detected, False never)."""
    if structured is False:
        return None
    st = ProductStructure.detect(graph)
    if st is None or st.plane_bytes(horizon) > max(
            1 << 26, MAX_PLANE_BYTES_PER_VERTEX * graph.n_vertices):
        return None
    return StructuredSweeper(st, horizon, graph.n_vertices)


class TypeSlots:
    """The slots of a classifier's violation types and their bitplane buffers (module
    docstring); the base of :class:`~safe_explore.graphs.classification.VertexClassifier`,
    whose docstring gives the arguments."""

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
        self._sweeper = _sweeper_for(graph, self.horizon, structured)
        if self._sweeper is not None:
            self._sweeper.build_base(self._base_values, self._base_alive, self._base_wit,
                                     self._base_coef)
        else:
            _sweep_base(graph, self.index, self._scratch, self.horizon, self.cap,
                        self._base_values, self._base_alive, self._base_wit, self._base_coef)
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

    #: at most this many types hold bitplanes of their own (about 19 MB each on the MAV
    #: graph); a type without them is rebuilt from the base when it grows
    PLANE_BUFFERS = 4
    #: a sweep on the bitplanes leaves the changed vertices' states in the type's planes
    #: (``TypePlanes.pending``) and writes them into the arrays only when something reads
    #: them (:meth:`_materialize`: a decision's cells, the engine's re-sweep, the accessors,
    #: a type giving up its planes); False: written at once. Same values either way
    LAZY = True

    def type(self, name: str) -> ViolationType:
        """The violation type ``name`` (ValueError naming the known ones)."""
        if name not in self._types:
            known = ", ".join(self._types) or "none"
            raise ValueError(f"unknown violation type {name!r}; known types: {known}")
        return self._types[name]

    def _s(self, name: str) -> int:
        self.type(name)
        return self._slot[name]

    def cells(self, name: str) -> np.ndarray:
        """Sorted vertex ids of ``V_j``."""
        return np.flatnonzero(self._member[self._s(name)])

    def materialize(self) -> None:
        """Write every vertex state still held only by a type's bitplanes into the type's
        arrays (lazy fast path, :attr:`LAZY`); the readers of this class do it themselves
        for the vertices they read."""
        for s in list(self._lazy):
            self._materialize(s)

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
