"""Fatal map cells of arbitrary obstacle shapes, and a check of a map against the geometry.

A shape is given by a function ``f(points (N, d)) -> (N,)`` that is ``≤ 0`` on the shape
and ``L``-Lipschitz in the Euclidean norm (a signed distance is 1-Lipschitz:
:func:`disc_sdf`, :func:`polygon_sdf`; :func:`union_sdf` of several keeps the largest
``L``). :func:`rasterise_fatal` marks a cell fatal unless ``f`` proves it free: a cell is
split into ``subdivisions^d`` sub-cells of centre ``c`` and half-diagonal ``r``; every point
``p`` of a sub-cell has ``f(p) ≥ f(c) − L r``, so a sub-cell with ``f(c) > L r`` holds no
point of the shape, and the cell is marked when any sub-cell is not so proved.
Conservative (a cell that may meet the shape is marked) for any valid ``L``; more
subdivisions mark fewer needless cells near the boundary.

:func:`check_fatal_cells` (and :func:`check_sensor`) tests a fatal mask against the true
fatal set: it samples points in every cell and reports each sampled fatal point whose cell
is not marked (a correct sensor reports none; docs/methods.md §1).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import product

import numpy as np

from safe_explore.boxes import Box
from safe_explore.geometry.grid import Grid
from safe_explore.perception.sensor import RangeSensor

#: ``points (N, d) -> (N,)``: ``≤ 0`` on the shape, Lipschitz (a signed distance)
ShapeFunction = Callable[[np.ndarray], np.ndarray]
#: ``points (N, d) -> bool (N,)``: membership of the true fatal set
InsideFunction = Callable[[np.ndarray], np.ndarray]


def disc_sdf(centre: Sequence[float] | np.ndarray, radius: float) -> ShapeFunction:
    """Signed distance (1-Lipschitz) to the closed ball of ``radius`` around ``centre``
    ``(d,)``: ``|p − centre| − radius``."""
    c = np.asarray(centre, dtype=np.float64).reshape(-1)
    r = float(radius)
    if not (np.isfinite(c).all() and np.isfinite(r) and r >= 0):
        raise ValueError(f"disc needs a finite centre and radius >= 0, got {centre!r}, "
                         f"{radius!r}")

    def sdf(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return np.linalg.norm(p - c, axis=-1) - r

    return sdf


def polygon_sdf(vertices: Sequence[Sequence[float]] | np.ndarray) -> ShapeFunction:
    """Signed distance (1-Lipschitz) to a closed simple polygon, vertices ``(K, 2)`` in
    order (either orientation): negative inside (even-odd rule), the distance to the
    nearest edge outside."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.isfinite(v).all():
        raise ValueError(f"polygon needs finite vertices of shape (K >= 3, 2), got {v.shape}")
    a, b = v, np.roll(v, -1, axis=0)
    e = b - a
    ee = np.maximum((e * e).sum(axis=1), np.finfo(float).tiny)

    def sdf(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)[:, None, :]  # (N, 1, 2)
        w = p - a  # (N, K, 2)
        t = np.clip((w * e).sum(axis=-1) / ee, 0.0, 1.0)
        dist = np.linalg.norm(w - t[..., None] * e, axis=-1).min(axis=1)
        py = p[..., 1]
        crosses = (a[:, 1] > py) != (b[:, 1] > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[:, 0] + (py - a[:, 1]) * e[:, 0] / e[:, 1]
        inside = (crosses & (p[..., 0] < x_at)).sum(axis=1) % 2 == 1
        return np.where(inside, -dist, dist)

    return sdf


def union_sdf(*shapes: ShapeFunction) -> ShapeFunction:
    """The union of shapes: the pointwise minimum (Lipschitz with the largest constant)."""
    if not shapes:
        raise ValueError("union_sdf needs at least one shape")

    def sdf(points: np.ndarray) -> np.ndarray:
        return np.min([np.asarray(f(points), dtype=np.float64) for f in shapes], axis=0)

    return sdf


def rasterise_fatal(grid: Grid, shape: ShapeFunction, *, lipschitz: float = 1.0,
                    subdivisions: int = 1) -> np.ndarray:
    """Bool mask of ``grid.shape``: the cells that may meet ``{p : shape(p) ≤ 0}``.

    Args:
        grid: the knowledge map's grid (``d`` axes).
        shape: ``points (N, d) -> (N,)``, ``≤ 0`` on the shape and ``lipschitz``-Lipschitz
            (Euclidean); a signed distance (:func:`disc_sdf`, :func:`polygon_sdf`) is 1.
        lipschitz: the Lipschitz constant ``L`` of ``shape`` (an upper bound is fine).
        subdivisions: sub-cells per axis tested (``subdivisions^d`` evaluations per cell).

    Returns:
        Conservative mask: a cell is unmarked only when every sub-cell has
        ``shape(centre) > L · half-diagonal`` (plus a rounding tolerance), which proves it
        holds no point of the shape. Combine with ``|`` (walls: ``fatal_cells_of``).
    """
    k = int(subdivisions)
    if k < 1:
        raise ValueError(f"subdivisions must be >= 1, got {subdivisions!r}")
    lip = float(lipschitz)
    if not (np.isfinite(lip) and lip > 0):
        raise ValueError(f"lipschitz must be positive and finite, got {lipschitz!r}")
    h = grid.cell_size / k
    radius = 0.5 * float(np.linalg.norm(h))
    tol = 1e-9 * float(grid.cell_size.max())
    axes = [grid.origin[j] + np.arange(n, dtype=np.float64) * grid.cell_size[j]
            for j, n in enumerate(grid.shape)]
    lows = np.stack([m.reshape(-1) for m in np.meshgrid(*axes, indexing="ij")], axis=-1)
    marked = np.zeros(grid.n_cells, dtype=bool)
    for offset in product(range(k), repeat=grid.ndim):
        centres = lows + (np.asarray(offset, dtype=np.float64) + 0.5) * h
        value = np.asarray(shape(centres), dtype=np.float64).reshape(-1)
        if value.shape != (grid.n_cells,):
            raise ValueError(f"shape function returned shape {value.shape} for "
                             f"{grid.n_cells} points")
        # NaN is not a proof of freedom: marked
        marked |= ~(value > lip * radius * (1.0 + 1e-9) + tol)
    return marked.reshape(grid.shape)


@dataclass(frozen=True)
class FatalCellCheck:
    """Outcome of :func:`check_fatal_cells`.

    ``n_samples`` points were drawn, ``n_fatal_points`` of them in the true fatal set;
    ``n_missed`` of those lie in a cell not marked fatal. ``missed_cells`` ``(K, d)``: the
    distinct unmarked cells that hold a sampled fatal point; ``missed_points`` ``(≤ 20, d)``
    examples of such points.
    """

    n_samples: int
    n_fatal_points: int
    n_missed: int
    missed_cells: np.ndarray
    missed_points: np.ndarray

    @property
    def ok(self) -> bool:
        """Whether no sampled fatal point lies in an unmarked cell."""
        return self.n_missed == 0


def check_fatal_cells(grid: Grid, fatal_cells: np.ndarray, inside: InsideFunction, *,
                      samples_per_cell: int = 16, region: Box | None = None,
                      seed: int = 0) -> FatalCellCheck:
    """Sample ``samples_per_cell`` uniform points in every cell of ``grid`` (those meeting
    ``region`` when given) and report the fatal ones (``inside(points) -> bool (N,)``, the
    true fatal set) whose cell ``fatal_cells`` (bool, ``grid.shape``) does not mark.

    A sampling check: it can prove a mask wrong (a missed point is a real defect), never
    right; more samples per cell find thinner misses.
    """
    mask = np.asarray(fatal_cells, dtype=bool)
    if mask.shape != grid.shape:
        raise ValueError(f"fatal_cells has shape {mask.shape}, grid is {grid.shape}")
    k = int(samples_per_cell)
    if k < 1:
        raise ValueError(f"samples_per_cell must be >= 1, got {samples_per_cell!r}")
    idx = np.stack(np.unravel_index(np.arange(grid.n_cells), grid.shape), axis=-1)
    lo = grid.origin + idx * grid.cell_size
    if region is not None:
        keep = np.all((lo <= region.hi) & (lo + grid.cell_size >= region.lo), axis=1)
        idx, lo = idx[keep], lo[keep]
    rng = np.random.default_rng(seed)
    frac = rng.random((idx.shape[0], k, grid.ndim))
    pts = (lo[:, None, :] + frac * grid.cell_size).reshape(-1, grid.ndim)
    cells = np.repeat(idx, k, axis=0)
    fatal = np.asarray(inside(pts), dtype=bool).reshape(-1)
    missed = fatal & ~mask[tuple(cells.T)]
    return FatalCellCheck(
        n_samples=int(pts.shape[0]), n_fatal_points=int(fatal.sum()),
        n_missed=int(missed.sum()),
        missed_cells=np.unique(cells[missed], axis=0).reshape(-1, grid.ndim),
        missed_points=pts[missed][:20])


def check_sensor(sensor: RangeSensor, inside: InsideFunction, **kwargs) -> FatalCellCheck:
    """:func:`check_fatal_cells` of a sensor's true-cell mask (``sensor.fatal_cells``): the
    cells its readings report fatal, against the true fatal set ``inside``."""
    return check_fatal_cells(sensor.grid, sensor.fatal_cells, inside, **kwargs)
