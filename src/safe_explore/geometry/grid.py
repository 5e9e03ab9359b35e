"""Evenly spaced grids over a box (knowledge maps now, graph tilings later).

A :class:`Grid` of shape ``(n_1, …, n_d)`` tiles the box ``[origin, origin + shape·h]``
into closed cells; cell ``i`` (a multi-index) is ``[origin + i·h, origin + (i + 1)·h]``.
Neighbouring cells share their faces, so a closed box touching a face touches both cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_explore.boxes import Box

#: tolerance (in cells) used to round index ranges conservatively
INDEX_TOL = 1e-9
#: cell indices are clipped to ±INDEX_LIMIT before the cast to int64 (a coordinate of
#: 1e19 cells is as far outside every grid as one of 2^62, and the cast stays defined)
INDEX_LIMIT = float(2**62)


def _as_index(t: np.ndarray) -> np.ndarray:
    """Whole-valued float cell coordinates ``t`` as int64, clipped to ±INDEX_LIMIT."""
    return np.clip(t, -INDEX_LIMIT, INDEX_LIMIT).astype(np.int64)


@dataclass(frozen=True)
class Grid:
    """Evenly spaced grid: ``origin`` ``(d,)``, ``cell_size`` ``(d,)``, integer ``shape``."""

    origin: np.ndarray
    cell_size: np.ndarray
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        h = np.broadcast_to(np.asarray(self.cell_size, dtype=np.float64), origin.shape).copy()
        shape = tuple(int(s) for s in self.shape)
        if len(shape) != origin.size:
            raise ValueError(f"grid shape {shape} does not match origin of length {origin.size}")
        if (h <= 0).any() or not np.isfinite(h).all():
            raise ValueError("grid cell sizes must be positive and finite")
        if any(s < 1 for s in shape):
            raise ValueError(f"grid shape must be positive, got {shape}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "cell_size", h)
        object.__setattr__(self, "shape", shape)

    @classmethod
    def covering(cls, box: Box, cell_size) -> Grid:
        """Smallest grid with the given cell size whose cells cover ``box``, anchored at lo."""
        h = np.broadcast_to(np.asarray(cell_size, dtype=np.float64), box.lo.shape)
        shape = np.maximum(np.ceil((box.hi - box.lo) / h - INDEX_TOL), 1).astype(int)
        return cls(box.lo, h, tuple(shape))

    @property
    def ndim(self) -> int:
        """Number of axes."""
        return len(self.shape)

    @property
    def n_cells(self) -> int:
        """Total number of cells, ``prod(shape)``."""
        return int(np.prod(self.shape))

    @property
    def bounds(self) -> Box:
        """Box covered by the grid, ``origin`` to ``origin + shape · cell_size``."""
        return Box(self.origin, self.origin + np.asarray(self.shape) * self.cell_size)

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Multi-index ``(…, d)`` of the cell containing each point (not clipped)."""
        return _as_index(np.floor((np.asarray(points) - self.origin) / self.cell_size))

    def touching(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive index ranges ``(i0, i1)`` of every cell a closed box touches.

        Rounded outward by :data:`INDEX_TOL` cells (conservative); not clipped to the grid.
        """
        t_lo = (np.asarray(lo) - self.origin) / self.cell_size
        t_hi = (np.asarray(hi) - self.origin) / self.cell_size
        i0 = _as_index(np.ceil(t_lo - 1.0 - INDEX_TOL))
        i1 = _as_index(np.floor(t_hi + INDEX_TOL))
        return i0, i1

    def inside(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive index ranges of the cells lying wholly inside a box (may be empty)."""
        t_lo = (np.asarray(lo) - self.origin) / self.cell_size
        t_hi = (np.asarray(hi) - self.origin) / self.cell_size
        i0 = _as_index(np.ceil(t_lo + INDEX_TOL))
        i1 = _as_index(np.floor(t_hi - INDEX_TOL)) - 1
        return i0, i1

    def boxes_mask(self, boxes: Box) -> np.ndarray:
        """Boolean array of ``shape``: cells touching any of ``boxes`` (``(K, d)``)."""
        mask = np.zeros(self.shape, dtype=bool)
        i0, i1 = self.touching(boxes.lo.reshape(-1, self.ndim), boxes.hi.reshape(-1, self.ndim))
        for a, b in zip(i0, i1, strict=True):
            a = np.clip(a, 0, np.asarray(self.shape))
            b = np.clip(b + 1, 0, np.asarray(self.shape))
            mask[tuple(slice(x, y) for x, y in zip(a, b, strict=True))] = True
        return mask
