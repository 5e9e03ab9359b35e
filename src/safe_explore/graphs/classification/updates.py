"""Updates of the vertex classification's types: add, extend, set, merge and remove (module
docstring of :mod:`~safe_explore.graphs.classification`, *Algorithms*): the level engine's
decremental re-sweep (or the bitplane sweep) of the new cells, then the coefficients of the
vertices whose capped level changed and of their predecessors."""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np

from ..metrics import _NO_ALIVE, _NO_WIT, _zero_sources
from ..pruning import DISTANCE, MODE_RESWEEP, LevelSettings, run_levels
from .kinds import ViolationType, _as_cells
from .levels import _coef_some, _full_coefficients
from .planes import TypeSlots


@nb.njit(cache=True)
def _reset_marks(ids, n, mark, value):
    for i in range(n):
        mark[ids[i]] = value


class TypeUpdates(TypeSlots):
    """Type management on :class:`~safe_explore.graphs.classification.planes.TypeSlots`;
    each update returns the number of vertices whose level changed (:attr:`last_changed`;
    :attr:`last_touched` also counts the coefficients recomputed)."""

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
            n += run_levels(LevelSettings(MODE_RESWEEP, kmax=self.horizon), self.index, sc,
                            g, n, values, alive, wit)
        changed = sc.queue[:n]
        if n:  # written: the changed vertices and their predecessors (alive, witness)
            self._mark_dirty(s, *self._pred_range(int(changed.min()), int(changed.max())))
        # the capped level changed (a changed value decreased, so it is not a survivor's)
        low = changed[values[changed] < self.horizon]
        self.last_changed = int(n)
        if low.size > g.n_vertices // 8:  # most of the graph: one full pass is cheaper
            _full_coefficients(g, self.index.width, self.horizon, self.cap, self._strd, values,
                               self._coef[s])
            self._mark_dirty(s, 0, g.n_vertices)
            self.last_touched = g.n_vertices
        elif low.size:
            k = low.size
            self._mark[low] = 0
            sc.queue[:k] = low
            m = k + run_levels(DISTANCE, self.index, sc, g, k, self._mark, _NO_ALIVE,
                               _NO_WIT)
            touched = sc.queue
            _coef_some(touched, m, g.lo, g.hi, g.out, self._strd, values, self.horizon,
                       self._coef[s])
            self._mark_dirty(s, int(touched[:m].min()), int(touched[:m].max()) + 1)
            _reset_marks(touched, m, self._mark, np.int32(2))
            self.last_touched = int(m)
        return int(n)
