"""Tiling helpers on :class:`~safe_explore.geometry.grid.Grid` (docs/methods.md §6).

A vertex of the graph is a cell of an evenly spaced grid. Cells are numbered by their
*flat index* in C order (the last grid axis varies fastest), so ``flat = Σ_k i_k ·
stride_k`` with ``stride_{d-1} = 1``. Cell ``i`` is the closed box
``[origin + i·h, origin + (i + 1)·h]``, computed exactly by :func:`cell_bounds_1d`
(every module that needs a cell's float bounds uses these expressions, which is what lets
accelerated graph generation reproduce standard generation bit for bit).
"""

from __future__ import annotations

import numpy as np

from safe_explore.boxes import Box
from safe_explore.geometry.grid import Grid


def strides(grid: Grid) -> np.ndarray:
    """C-order strides ``(d,)`` int64 of the flat cell index."""
    shape = np.asarray(grid.shape, dtype=np.int64)
    out = np.ones(grid.ndim, dtype=np.int64)
    for k in range(grid.ndim - 2, -1, -1):
        out[k] = out[k + 1] * shape[k + 1]
    return out


def _check_multi(grid: Grid, multi_idx) -> np.ndarray:
    m = np.asarray(multi_idx)
    if m.ndim == 0 or m.shape[-1] != grid.ndim:
        raise ValueError(f"multi-index must have last axis {grid.ndim}, got shape {m.shape}")
    if m.size and not np.issubdtype(m.dtype, np.integer):
        raise ValueError(f"multi-index must be integer, got dtype {m.dtype}")
    m = m.astype(np.int64, copy=False)
    if m.size and ((m < 0).any() or (m >= np.asarray(grid.shape)).any()):
        raise ValueError(f"multi-index outside the grid of shape {grid.shape}")
    return m


def _check_flat(grid: Grid, flat) -> np.ndarray:
    f = np.asarray(flat)
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"flat cell index must be integer, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= grid.n_cells):
        raise ValueError(f"flat cell index outside 0..{grid.n_cells - 1}")
    return f


def flat_index(grid: Grid, multi_idx) -> np.ndarray | np.int64:
    """Flat C-order index ``(…,)`` int64 of multi-indices ``(…, d)`` (ValueError if outside)."""
    m = _check_multi(grid, multi_idx)
    return m @ strides(grid) if m.ndim > 1 else np.int64(m @ strides(grid))


def multi_index(grid: Grid, flat) -> np.ndarray:
    """Multi-indices ``(…, d)`` int64 of flat indices ``(…,)`` (ValueError if outside)."""
    f = _check_flat(grid, flat)
    return np.stack(np.unravel_index(f, grid.shape), axis=-1).astype(np.int64)


def cell_bounds_1d(grid: Grid, axis: int, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float bounds ``(lo, hi)`` of cells ``idx`` along one axis: ``o + i·h``, ``o + (i+1)·h``.

    The single definition of a cell's float bounds used by graph generation (docs/methods.md §6).
    """
    i = np.asarray(idx, dtype=np.int64).astype(np.float64)
    o, h = grid.origin[axis], grid.cell_size[axis]
    return o + i * h, o + (i + 1.0) * h


def multi_cell_bounds(grid: Grid, multi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float bounds ``(lo, hi)`` ``(…, d)`` of the cells with multi-indices ``multi``."""
    i = np.asarray(multi, dtype=np.int64).astype(np.float64)
    return grid.origin + i * grid.cell_size, grid.origin + (i + 1.0) * grid.cell_size


def cell_boxes(grid: Grid, flat) -> Box:
    """Closed boxes of the cells with flat indices ``flat`` ``(…,)``: batch shape ``(…,)``."""
    lo, hi = multi_cell_bounds(grid, multi_index(grid, flat))
    return Box.unchecked(lo, hi)


def cell_centers(grid: Grid) -> np.ndarray:
    """Centres ``(V, d)`` of all cells in flat order: ``origin + (i + 1/2)·h``."""
    axes = [grid.origin[k] + (np.arange(n, dtype=np.float64) + 0.5) * grid.cell_size[k]
            for k, n in enumerate(grid.shape)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


def locate(grid: Grid, point: np.ndarray) -> np.ndarray:
    """Flat indices of every cell whose closed float box contains ``point`` ``(d,)``.

    Usually one cell; up to ``2^d`` on shared faces; empty when the point is outside the
    grid. Membership is tested on the same float bounds as :func:`cell_bounds_1d`.
    """
    p = np.asarray(point, dtype=np.float64).reshape(-1)
    if p.shape != (grid.ndim,):
        raise ValueError(f"point has shape {p.shape}, grid has {grid.ndim} dimensions")
    per_axis: list[list[int]] = []
    for k, n in enumerate(grid.shape):
        guess = int(np.floor((p[k] - grid.origin[k]) / grid.cell_size[k]))
        cand = [i for i in (guess - 1, guess, guess + 1) if 0 <= i < n]
        if not cand:
            return np.empty(0, dtype=np.int64)
        lo, hi = cell_bounds_1d(grid, k, np.asarray(cand))
        ok = [c for c, a, b in zip(cand, lo, hi, strict=True) if a <= p[k] <= b]
        if not ok:
            return np.empty(0, dtype=np.int64)
        per_axis.append(ok)
    mesh = np.meshgrid(*[np.asarray(a, dtype=np.int64) for a in per_axis], indexing="ij")
    multi = np.stack([m.reshape(-1) for m in mesh], axis=-1)
    return multi @ strides(grid)
