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
        self.version += 1

    def update(self, reading: SensorReading) -> None:
        """Record a sensor reading; fatal cells stay fatal, free cells stay free unless a
        reading says fatal (a contradiction, counted in :attr:`n_conflicts`: fatal wins)."""
        if reading.fatal.size == 0:
            return
        block = self.status[reading.slices]
        new = np.where(reading.fatal, FATAL, FREE).astype(np.int8)
        changed = block == UNKNOWN
        conflict = (block == FREE) & reading.fatal
        if conflict.any():
            self.n_conflicts += int(conflict.sum())
            changed |= conflict
        if changed.any():
            block[changed] = new[changed]
            self._sat = None
            self.version += 1

    @property
    def summed_area(self) -> np.ndarray:
        """``S[i+1, …] = #not-free cells in [0..i, …]`` (shape ``grid.shape + 1``, ``int32``),
        cached; rebuilt after every change of the map (one compiled pass in 2-D and 3-D)."""
        if self._sat is None:
            self._sat = summed_area_table(self.status)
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
    if status.ndim == 3:
        return _sat3(np.ascontiguousarray(status))
    if status.ndim == 2:
        return _sat2(np.ascontiguousarray(status))
    s = (status != FREE).astype(np.int32)
    for ax in range(s.ndim):
        s = np.cumsum(s, axis=ax, dtype=np.int32)
    return np.pad(s, [(1, 0)] * s.ndim)


@nb.njit(cache=True)
def _sat2(status):
    n0, n1 = status.shape
    out = np.zeros((n0 + 1, n1 + 1), dtype=np.int32)
    for i in range(n0):
        row = np.int32(0)
        for j in range(n1):
            if status[i, j] != FREE:
                row += 1
            out[i + 1, j + 1] = out[i, j + 1] + row
    return out


@nb.njit(cache=True)
def _sat3(status):
    n0, n1, n2 = status.shape
    out = np.zeros((n0 + 1, n1 + 1, n2 + 1), dtype=np.int32)
    for i in range(n0):
        for j in range(n1):
            row = np.int32(0)
            for k in range(n2):
                if status[i, j, k] != FREE:
                    row += 1
                # the plane sum of (i, 0..j, 0..k), then the slab below adds (0..i-1)
                out[i + 1, j + 1, k + 1] = (row + out[i + 1, j, k + 1]
                                            + out[i, j + 1, k + 1] - out[i, j, k + 1])
    return out
