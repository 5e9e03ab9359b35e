"""Knowledge map of the perceived sub-space (docs/methods.md §1).

Every grid cell is ``UNKNOWN``, ``FREE`` (seen wholly inside some ``N(s)`` and not fatal)
or ``FATAL``. A box is *known-safe* when every cell it touches is ``FREE``. Queries use a
summed-area table of the not-free mask, so each box costs ``2^d`` look-ups whatever its
size, and a batch of boxes is one vectorised gather.

Invariant (given a correct sensor and a time-invariant ``FSS``): no known-safe box touches
``FSS``; cells only ever go ``UNKNOWN → FREE`` or ``UNKNOWN → FATAL``.

A reading that contradicts the map (a cell recorded free now read fatal: only a faulty
sensor does that, docs/reliability.md) is resolved towards safety: the cell becomes fatal
and the contradiction is counted in :attr:`KnowledgeMap.n_conflicts`. A fatal cell never
becomes free again.

The summed-area table is kept up to date incrementally in 2-D and 3-D: a change of cell
``c`` only changes the entries above ``c`` on every axis, so after readings the table is
recomputed (in place, by the same recurrence as a full build) only over the planes from
the smallest changed index on the first axis (and rows from it on the second); the result
equals a from-scratch build exactly (integers; tested on random maps and readings).
"""

from __future__ import annotations

import itertools

import numba as nb
import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.perception.sensor import SensorReading

UNKNOWN, FREE, FATAL = 0, 1, 2


class KnowledgeMap:
    """Unknown / free / fatal cells over a :class:`Grid`, with O(2^d) box queries."""

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self.status = np.zeros(grid.shape, dtype=np.int8)
        self._sat: np.ndarray | None = None
        #: smallest changed index per axis since the table was last brought up to date
        #: (None: nothing changed); only meaningful while ``_sat`` is not None
        self._dirty: np.ndarray | None = None
        #: incremented whenever a cell changes (lets derived tables be cached)
        self.version = 0
        #: cells recorded free and later read fatal (a sensor fault), since construction
        self.n_conflicts = 0
        self._corners = np.array(list(itertools.product((0, 1), repeat=grid.ndim)), dtype=bool)
        self._signs = np.where(self._corners.sum(axis=1) % 2 == grid.ndim % 2, 1, -1)

    def reset(self) -> None:
        """Mark every cell unknown."""
        self.status[...] = UNKNOWN
        self._sat = None
        self._dirty = None
        self.version += 1

    def update(self, reading: SensorReading) -> None:
        """Record a sensor reading; fatal cells stay fatal, free cells stay free unless a
        reading says fatal (a contradiction, counted in :attr:`n_conflicts`: fatal wins)."""
        if reading.fatal.size == 0:
            return
        block = self.status[reading.slices]
        if block.shape != reading.fatal.shape:
            raise ValueError(f"reading block {reading.i0.tolist()}..{reading.i1.tolist()} "
                             f"(fatal mask {reading.fatal.shape}) does not fit the map "
                             f"{self.status.shape}")
        first = reading.i0
        if block.ndim in (2, 3):
            n_changed, n_conflict, at = _apply_reading(block, reading.fatal)
            first = first + at
        else:
            new = np.where(reading.fatal, FATAL, FREE).astype(np.int8)
            changed = block == UNKNOWN
            conflict = (block == FREE) & reading.fatal
            n_conflict = int(conflict.sum())
            changed |= conflict
            n_changed = int(changed.sum())
            block[changed] = new[changed]
        self.n_conflicts += int(n_conflict)
        if n_changed:
            self._mark_changed(first)
            self.version += 1

    def _mark_changed(self, i0: np.ndarray) -> None:
        """Cells at indices ``>= i0`` ``(d,)`` (some of them) changed: the table's entries
        above ``i0`` are stale."""
        if self._sat is None:
            return  # rebuilt whole on the next query anyway
        if self.status.ndim not in (2, 3):
            self._sat = None
            return
        i0 = np.asarray(i0, dtype=np.int64)
        self._dirty = i0.copy() if self._dirty is None else np.minimum(self._dirty, i0)

    @property
    def summed_area(self) -> np.ndarray:
        """``S[i+1, …] = #not-free cells in [0..i, …]`` (shape ``grid.shape + 1``, ``int32``),
        cached; brought up to date after a change of the map: in 2-D and 3-D in place over
        the stale entries only (module docstring; the same array until :meth:`reset`),
        otherwise rebuilt. Read it, do not keep a copy across updates."""
        if self._sat is None:
            self._sat = summed_area_table(self.status)
            self._dirty = None
        elif self._dirty is not None:
            d = self._dirty
            if self.status.ndim == 3:
                _sat3(np.ascontiguousarray(self.status), self._sat, int(d[0]), int(d[1]),
                      int(d[2]))
            else:
                _sat2(np.ascontiguousarray(self.status), self._sat, int(d[0]))
            self._dirty = None
        return self._sat

    def flat_summed_area(self) -> tuple[np.ndarray, np.ndarray]:
        """Flattened summed-area table and its element strides (for Numba kernels)."""
        sat = self.summed_area
        return sat.ravel(), (np.asarray(sat.strides) // sat.itemsize).astype(np.int64)

    def count_not_free(self, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
        """Not-free cells in inclusive index boxes ``i0..i1`` (``(N, d)``, inside the grid)."""
        sat = self.summed_area
        total = np.zeros(i0.shape[0], dtype=np.int64)
        for corner, sign in zip(self._corners, self._signs, strict=True):
            idx = np.where(corner, i1 + 1, i0)
            total += sign * sat[tuple(idx.T)]
        return total

    def known_safe(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Whether each box (``(N, d)`` bounds in the perceived sub-space) is known-safe."""
        lo = np.atleast_2d(lo)
        hi = np.atleast_2d(hi)
        i0, i1 = self.grid.touching(lo, hi)
        shape = np.asarray(self.grid.shape)
        in_grid = np.all((i0 >= 0) & (i1 < shape), axis=1)
        i0c = np.clip(i0, 0, shape - 1)
        i1c = np.clip(i1, 0, shape - 1)
        return in_grid & (self.count_not_free(i0c, i1c) == 0)


def summed_area_table(status: np.ndarray) -> np.ndarray:
    """Padded summed-area table ``(shape + 1)``, ``int32``, of ``status != FREE``: the
    cumulative sums along every axis, exact integers (a 2-D or 3-D map in one compiled
    pass by inclusion–exclusion, other dimensions by NumPy's cumulative sums)."""
    if status.ndim in (2, 3):
        out = np.zeros(tuple(n + 1 for n in status.shape), dtype=np.int32)
        if status.ndim == 3:
            _sat3(np.ascontiguousarray(status), out, 0, 0, 0)
        else:
            _sat2(np.ascontiguousarray(status), out, 0)
        return out
    s = (status != FREE).astype(np.int32)
    for ax in range(s.ndim):
        s = np.cumsum(s, axis=ax, dtype=np.int32)
    return np.pad(s, [(1, 0)] * s.ndim)


@nb.njit(cache=True)
def _apply_reading(block, fatal):
    """Record a reading's ``fatal`` mask into the map's ``block`` (a view, same shape, 2-D
    or 3-D): unknown cells become free or fatal, a free cell read fatal becomes fatal (a
    conflict). Returns ``(changed cells, conflicts, first)``, ``first`` ``(ndim,)``: the
    smallest block index of a changed cell per axis (the block's shape where none)."""
    n_changed = 0
    n_conflict = 0
    first = np.array(block.shape, dtype=np.int64)
    if block.ndim == 3:
        for i in range(block.shape[0]):
            for j in range(block.shape[1]):
                for k in range(block.shape[2]):
                    st = block[i, j, k]
                    f = fatal[i, j, k]
                    if st == UNKNOWN or (st == FREE and f):
                        n_conflict += st == FREE
                        block[i, j, k] = FATAL if f else FREE
                        n_changed += 1
                        first[0] = min(first[0], i)
                        first[1] = min(first[1], j)
                        first[2] = min(first[2], k)
    else:
        for i in range(block.shape[0]):
            for j in range(block.shape[1]):
                st = block[i, j]
                f = fatal[i, j]
                if st == UNKNOWN or (st == FREE and f):
                    n_conflict += st == FREE
                    block[i, j] = FATAL if f else FREE
                    n_changed += 1
                    first[0] = min(first[0], i)
                    first[1] = min(first[1], j)
    return n_changed, n_conflict, first


@nb.njit(cache=True)
def _sat2(status, out, i_from):
    """Fill the padded table ``out`` ``(n0 + 1, n1 + 1)`` from row ``i_from`` of
    ``status`` on (rows before it, and ``out``'s zero border, must already be right)."""
    n0, n1 = status.shape
    for i in range(i_from, n0):
        row = np.int32(0)
        for j in range(n1):
            if status[i, j] != FREE:
                row += 1
            out[i + 1, j + 1] = out[i, j + 1] + row


@nb.njit(cache=True)
def _sat3(status, out, i_from, j_from, k_from):
    """Fill the padded table ``out`` ``(n0 + 1, n1 + 1, n2 + 1)`` at the cells ``(i, j, k)``
    from ``(i_from, j_from, k_from)`` on (every entry outside, and ``out``'s zero border,
    must already be right: a change at ``(a, b, c)`` leaves the entries of the cells with
    ``i < a``, ``j < b`` or ``k < c`` as they are). A row's count of the cells before
    ``k_from`` is read off the table by inclusion-exclusion."""
    n0, n1, n2 = status.shape
    kf = k_from
    for i in range(i_from, n0):
        for j in range(j_from, n1):
            # not-free cells of (i, j, 0..k_from-1): entries at k_from, all up to date
            row = np.int32(out[i + 1, j + 1, kf] - out[i + 1, j, kf] - out[i, j + 1, kf]
                           + out[i, j, kf])
            for k in range(kf, n2):
                if status[i, j, k] != FREE:
                    row += 1
                # the plane sum of (i, 0..j, 0..k), then the slab below adds (0..i-1)
                out[i + 1, j + 1, k + 1] = (row + out[i + 1, j, k + 1]
                                            + out[i, j + 1, k + 1] - out[i, j, k + 1])
