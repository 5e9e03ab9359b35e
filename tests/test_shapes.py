"""Fatal cells of obstacle shapes (``safe_explore.perception.shapes``): conservative
rasterisation of a disc and a polygon, and the sampling check of a map against the true
geometry, which catches a rasteriser that marks only the cells whose centre is inside."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.geometry import Grid
from safe_explore.perception import (
    RangeSensor,
    check_fatal_cells,
    check_sensor,
    disc_sdf,
    polygon_sdf,
    rasterise_fatal,
    union_sdf,
)

GRID = Grid.covering(Box(np.array([-0.5, -0.5]), np.array([4.5, 4.5])), 0.1)
CENTRE, RADIUS = np.array([2.0, 2.0]), 0.5
# a non-convex "L" with edges off the grid lines
POLY = np.array([[0.53, 0.47], [1.61, 0.52], [1.58, 1.03], [1.02, 1.11], [0.97, 1.92],
                 [0.49, 1.88]])


def _centres_mutant(sdf):
    """A wrong rasteriser: a cell is fatal only when its centre is in the shape."""
    idx = np.stack(np.unravel_index(np.arange(GRID.n_cells), GRID.shape), axis=-1)
    centres = GRID.origin + (idx + 0.5) * GRID.cell_size
    return (sdf(centres) <= 0).reshape(GRID.shape)


def _cell_meets_disc():
    """Exact: the closed cell's nearest point to the centre is within the radius."""
    idx = np.stack(np.unravel_index(np.arange(GRID.n_cells), GRID.shape), axis=-1)
    lo = GRID.origin + idx * GRID.cell_size
    near = np.clip(CENTRE, lo, lo + GRID.cell_size)
    return (np.linalg.norm(near - CENTRE, axis=1) <= RADIUS).reshape(GRID.shape)


def test_polygon_sdf_signs_and_distances():
    sdf = polygon_sdf(POLY)
    inside = np.array([[0.7, 0.7], [0.7, 1.7], [1.4, 0.8]])
    outside = np.array([[1.4, 1.6], [0.0, 0.0], [3.0, 3.0]])
    assert (sdf(inside) < 0).all() and (sdf(outside) > 0).all()
    np.testing.assert_allclose(sdf(np.array([[0.0, 0.47]])), [0.53], atol=0.01)
    # reversed orientation: the same function
    np.testing.assert_allclose(polygon_sdf(POLY[::-1])(outside), sdf(outside))


@pytest.mark.parametrize("subdivisions", [1, 3])
def test_disc_is_rasterised_conservatively(subdivisions):
    sdf = disc_sdf(CENTRE, RADIUS)
    mask = rasterise_fatal(GRID, sdf, subdivisions=subdivisions)
    exact = _cell_meets_disc()
    assert (mask >= exact).all(), "a cell meeting the disc is not marked"
    extra = int((mask & ~exact).sum())
    # the margin costs a ring of at most one cell's half-diagonal; finer sub-cells fewer
    assert extra < exact.sum() * (0.6 if subdivisions == 1 else 0.3)
    check = check_fatal_cells(GRID, mask, lambda p: sdf(p) <= 0, samples_per_cell=32)
    assert check.ok and check.n_fatal_points > 0


def test_polygon_is_rasterised_conservatively():
    sdf = polygon_sdf(POLY)
    mask = rasterise_fatal(GRID, sdf, subdivisions=2)
    check = check_fatal_cells(GRID, mask, lambda p: sdf(p) <= 0, samples_per_cell=64)
    assert check.ok and check.n_fatal_points > 0
    assert mask.sum() < 2.0 * _centres_mutant(sdf).sum()  # not everything


@pytest.mark.parametrize("shape", ["disc", "polygon"])
def test_a_centres_only_mask_fails_the_check(shape):
    sdf = disc_sdf(CENTRE, RADIUS) if shape == "disc" else polygon_sdf(POLY)
    mutant = _centres_mutant(sdf)
    check = check_fatal_cells(GRID, mutant, lambda p: sdf(p) <= 0)
    assert not check.ok and check.n_missed > 0
    cells = check.missed_cells
    assert len(cells) and not mutant[tuple(cells.T)].any()
    assert (sdf(check.missed_points) <= 0).all()


def test_a_too_small_lipschitz_constant_is_caught():
    """rasterise_fatal trusts L; the check against the geometry finds an understated one."""
    sdf = disc_sdf(CENTRE, RADIUS)
    scaled = lambda p: 20.0 * sdf(p)  # noqa: E731 - 20-Lipschitz, declared 1.0
    check = check_fatal_cells(GRID, rasterise_fatal(GRID, scaled, lipschitz=1.0),
                              lambda p: sdf(p) <= 0)
    assert check.ok is False
    assert check_fatal_cells(GRID, rasterise_fatal(GRID, scaled, lipschitz=20.0),
                             lambda p: sdf(p) <= 0).ok


def test_union_and_sensor_check():
    disc, poly = disc_sdf(CENTRE, RADIUS), polygon_sdf(POLY)
    both = union_sdf(disc, poly)
    mask = rasterise_fatal(GRID, both)
    assert (mask == (rasterise_fatal(GRID, disc) | rasterise_fatal(GRID, poly))).all()
    sensor = RangeSensor(GRID, mask, 1.0, dims=(0, 1))
    assert check_sensor(sensor, lambda p: both(p) <= 0).ok
    blind = RangeSensor(GRID, rasterise_fatal(GRID, disc), 1.0, dims=(0, 1))
    bad = check_sensor(blind, lambda p: both(p) <= 0)
    assert not bad.ok and (poly(bad.missed_points) <= 0).all()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="subdivisions"):
        rasterise_fatal(GRID, disc_sdf(CENTRE, RADIUS), subdivisions=0)
    with pytest.raises(ValueError, match="lipschitz"):
        rasterise_fatal(GRID, disc_sdf(CENTRE, RADIUS), lipschitz=0.0)
    with pytest.raises(ValueError, match="shape"):
        check_fatal_cells(GRID, np.zeros((3, 3), bool), lambda p: p[:, 0] > 0)
    with pytest.raises(ValueError, match="polygon"):
        polygon_sdf([[0, 0], [1, 1]])
