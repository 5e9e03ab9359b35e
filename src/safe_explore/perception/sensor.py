"""Range sensor over the perceived sub-space (docs/methods.md §1, Ch.2 assumption 1).

At state ``s`` the sensor perceives ``R(s) = FSS ∩ N(s)`` with ``N(s)`` the box of
half-width ``radius`` around the perceived components of ``s`` (usually position). It
reports the grid cells lying wholly inside ``N(s)`` and which of them touch ``FSS``;
cells only partly inside stay unobserved (conservative).

Correct-sensor invariant: ``fatal_cells`` marks every cell that touches ``FSS`` (it may
mark more); so a cell reported free holds no fatal point.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safe_explore.boxes import Box
from safe_explore.geometry.grid import Grid


class SensorReading:
    """Observed block of cells: inclusive index ranges ``i0..i1`` ``(d,)`` and its fatal
    mask ``fatal`` (bool, shape ``i1 - i0 + 1``; empty when no cell is wholly in view).

    Read-only. :meth:`RangeSensor.read` returns a reading whose block is cut from the
    sensor's mask on first access (an env can put a reading in every ``info`` at almost no
    cost when nobody looks at it); the mask it cuts from is the one of the sensor that read
    it, so a reading stays true to the episode it was taken in.
    """

    __slots__ = ("_fatal", "_i0", "_i1", "_position", "_sensor")

    def __init__(self, i0: np.ndarray, i1: np.ndarray, fatal: np.ndarray) -> None:
        # None only in a lazy reading from RangeSensor.read, until _resolve cuts its block
        self._i0: np.ndarray | None = np.asarray(i0, dtype=np.int64)
        self._i1 = np.asarray(i1, dtype=np.int64)
        self._fatal = np.asarray(fatal, dtype=bool)
        self._sensor: RangeSensor | None = None
        self._position: np.ndarray | None = None

    def _resolve(self) -> None:
        if self._sensor is not None:
            assert self._position is not None  # RangeSensor.read sets both together
            self._i0, self._i1, self._fatal = self._sensor._block(self._position)
            self._sensor = self._position = None

    @property
    def i0(self) -> np.ndarray:
        """First cell index of the observed block per axis, ``(d,)``."""
        self._resolve()
        assert self._i0 is not None  # _resolve has cut the block
        return self._i0

    @property
    def i1(self) -> np.ndarray:
        """Last cell index (inclusive) of the observed block per axis, ``(d,)``."""
        self._resolve()
        return self._i1

    @property
    def fatal(self) -> np.ndarray:
        """Fatal mask of the observed block, bool, shape ``i1 - i0 + 1``."""
        self._resolve()
        return self._fatal

    @property
    def slices(self) -> tuple[slice, ...]:
        """Index slices of the observed block into the map (``i0`` to ``i1`` inclusive)."""
        return tuple(slice(a, b + 1) for a, b in zip(self.i0, self.i1, strict=True))

    @property
    def risk_perceived(self) -> bool:
        """``R(s) ≠ ∅``: some fatal cell is in view."""
        return bool(self.fatal.any())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SensorReading):
            return NotImplemented
        return (np.array_equal(self.i0, other.i0) and np.array_equal(self.i1, other.i1)
                and np.array_equal(self.fatal, other.fatal))

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (f"SensorReading(i0={self.i0.tolist()}, i1={self.i1.tolist()}, "
                f"fatal cells={int(self.fatal.sum())})")


class RangeSensor:
    """Box-neighbourhood range sensor.

    Args:
        grid: grid over the perceived sub-space.
        fatal_cells: bool array of ``grid.shape``: the true cells touching ``FSS``.
        radius: half-width of ``N(s)`` (same units as the perceived components).
        dims: indices of the perceived components in the state vector.
    """

    def __init__(self, grid: Grid, fatal_cells: np.ndarray, radius: float | Sequence[float],
                 dims: Sequence[int]) -> None:
        fatal_cells = np.asarray(fatal_cells, dtype=bool)
        if fatal_cells.shape != grid.shape:
            raise ValueError(f"fatal_cells has shape {fatal_cells.shape}, grid is {grid.shape}")
        self.grid = grid
        self.fatal_cells = fatal_cells
        self.radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (grid.ndim,)).copy()
        if (self.radius <= 0).any():
            raise ValueError("sensor radius must be positive")
        self.dims = tuple(int(d) for d in dims)
        self._dims = list(self.dims)
        if len(self.dims) != grid.ndim:
            raise ValueError(f"sensor dims {self.dims} do not match a {grid.ndim}-D grid")

    def read(self, state: np.ndarray) -> SensorReading:
        """The reading at ``state`` (its block is cut on first access)."""
        r = SensorReading.__new__(SensorReading)
        r._sensor = self
        r._position = np.array(state, dtype=np.float64)
        r._i0 = None
        return r

    def _block(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = state[self._dims]
        i0, i1 = self.grid.inside(p - self.radius, p + self.radius)
        i0 = np.maximum(i0, 0)
        i1 = np.minimum(i1, np.asarray(self.grid.shape) - 1)
        i1 = np.maximum(i1, i0 - 1)  # empty block when nothing is wholly inside
        block = self.fatal_cells[tuple(slice(a, b + 1) for a, b in zip(i0, i1, strict=True))]
        return i0, i1, block.copy()


def fatal_cells_of(grid: Grid, interior: Box, obstacles: Box | None) -> np.ndarray:
    """Cells touching the complement of the open ``interior`` or any closed obstacle box.

    The fatal set is ``{p : p ∉ int(interior)} ∪ obstacles``; a cell is marked when it is
    not strictly inside the interior or touches an obstacle (``obstacles``: ``(K, d)``).
    """
    axes = []
    for k in range(grid.ndim):
        lo = grid.origin[k] + np.arange(grid.shape[k]) * grid.cell_size[k]
        hi = lo + grid.cell_size[k]
        tol = 1e-9 * grid.cell_size[k]
        axes.append((lo - tol > interior.lo[k]) & (hi + tol < interior.hi[k]))
    strictly_inside = axes[0]
    for ax in axes[1:]:
        strictly_inside = np.multiply.outer(strictly_inside, ax)
    fatal = ~strictly_inside.astype(bool)
    if obstacles is not None and obstacles.lo.size:
        fatal |= grid.boxes_mask(obstacles)
    return fatal
