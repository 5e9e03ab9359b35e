"""Regression tests for two defects: duplicate actions in a ranking, and an unsound
clearance bound in :class:`MarginMetric`.

Both were run against the unfixed code first: ``as_ranking`` accepted ``[3, 1, 3]`` and
OptiSherpa.decide with a full-length ranking holding a duplicate returned a decision
(read from uninitialised ranks). With the old ``MarginMetric`` (``d(centre) − r −
½·diagonal`` on an unpadded grid) the soundness property failed on all 25 seeds, and
both hand-built cases failed. Each half of the fix alone was also run: full diagonal
without the edge ring failed 17 of 25 seeds and the grid-edge case; the edge ring with
half a diagonal failed 18 of 25 seeds and the cell-corner case.
"""

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from safe_explore.boxes import Box
from safe_explore.envs import Quadrotor2DEnv
from safe_explore.filters import MarginMetric, OptiSherpa, OptiSherpaConfig
from safe_explore.filters.base import as_ranking
from safe_explore.geometry import Grid
from safe_explore.perception import FATAL, FREE, UNKNOWN, KnowledgeMap

# ---------------------------------------------------------------- 1. duplicate rankings


def test_as_ranking_rejects_a_repeated_action():
    with pytest.raises(ValueError, match="ranking repeats action 3"):
        as_ranking([3, 1, 3], 5)
    with pytest.raises(ValueError, match="ranking repeats action 0"):
        as_ranking(np.array([0, 1, 2, 0, 4]), 5)  # full length, one action missing
    with pytest.raises(ValueError, match="ranking repeats action 2"):
        as_ranking(np.array([4, 2, 2], dtype=np.int32), 5)
    # floats, whole or not, are never read as indices (issue 29)
    with pytest.raises(ValueError, match="float vector is never read as indices"):
        as_ranking([4.0, 2.0, 2.0], 5)


def test_as_ranking_keeps_single_actions_and_partial_rankings():
    np.testing.assert_array_equal(as_ranking(3, 5), [3])
    np.testing.assert_array_equal(as_ranking(np.int64(0), 5), [0])
    np.testing.assert_array_equal(as_ranking([4, 0], 5), [4, 0])
    np.testing.assert_array_equal(as_ranking([4, 3, 2, 1, 0], 5), [4, 3, 2, 1, 0])
    assert as_ranking([1, 2], 5).dtype == np.int64
    with pytest.raises(ValueError, match="outside the action set"):
        as_ranking([1, 5], 5)


def test_optisherpa_rejects_a_full_length_ranking_with_a_duplicate():
    env = Quadrotor2DEnv()
    env.reset(seed=0)
    # built as tests/test_optisherpa.py does (SafetySpec constructor, reading per decision)
    f = OptiSherpa(env.safety_spec(), OptiSherpaConfig(min_backup=2), seed=0)
    s = np.array([3.0, 2.0, 0.0, 0.0])
    f.reset(s)
    n = f.n_actions
    ranking = np.arange(n)
    ranking[-1] = ranking[0]  # full length, action n-1 missing, action 0 twice
    f.observe(env.sensor.read(s))
    with pytest.raises(ValueError, match="ranking repeats action 0"):
        f.decide(s, ranking)
    f.observe(env.sensor.read(s))
    a, _ = f.decide(s, np.arange(n)[::-1])  # a proper full ranking still works
    assert 0 <= a < n


# ---------------------------------------------------------------- 2. sound clearance bound


def _exact_clearance(km: KnowledgeMap, scale: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray) -> np.ndarray:
    """Brute force: min Euclidean distance (distance units) from each box ``(N, d)`` to every
    not-free cell's closed box and to the outside of the grid (unknown, so not free)."""
    g = km.grid
    idx = np.argwhere(km.status != FREE)
    c_lo = g.origin + idx * g.cell_size
    c_hi = c_lo + g.cell_size
    gap = np.maximum(0.0, np.maximum(c_lo[None] - hi[:, None], lo[:, None] - c_hi[None]))
    to_cells = (np.linalg.norm(gap / scale, axis=-1).min(axis=1) if idx.size
                else np.full(lo.shape[0], np.inf))
    b = g.bounds
    # the outside of the grid is a union of half-spaces: nearest one per axis and side
    to_edge = np.minimum((lo - b.lo) / scale, (b.hi - hi) / scale).min(axis=1)
    return np.minimum(to_cells, np.maximum(to_edge, 0.0))


def _random_case(rng):
    d = int(rng.integers(1, 4))
    shape = tuple(int(s) for s in rng.integers(6, 21 if d < 3 else 10, size=d))
    g = Grid(rng.uniform(-2, 2, d), rng.uniform(0.05, 0.5, d), shape)
    km = KnowledgeMap(g)
    p_free = rng.uniform(0.7, 1.0)
    km.status[...] = np.where(rng.random(shape) < p_free, FREE,
                              rng.choice([UNKNOWN, FATAL], size=shape)).astype(np.int8)
    km.version += 1
    scale = rng.uniform(0.2, 3.0, d) if rng.random() < 0.7 else np.full(d, rng.uniform(0.2, 3))
    # boxes mostly inside the grid, many tiny (the corner-of-a-cell case), some large
    b = g.bounds
    n_box = 400
    centre = rng.uniform(b.lo - 0.1 * (b.hi - b.lo), b.hi + 0.1 * (b.hi - b.lo), (n_box, d))
    half = rng.exponential(0.3, (n_box, d)) * g.cell_size * (rng.random((n_box, 1)) < 0.8)
    return km, scale, centre - half, centre + half


def _metric(km, scale, extra_dim=True):
    """A MarginMetric whose only finite limits are none (map part only); the state has
    one unperceived component after the perceived ones when ``extra_dim``."""
    d = km.grid.ndim
    n = d + int(extra_dim)
    limits = Box(np.full(n, -np.inf), np.full(n, np.inf))
    return MarginMetric(km, np.arange(d), limits, scale)


def _state(lo, extra_dim=True):
    return np.concatenate([lo, np.zeros((lo.shape[0], 1))], axis=1) if extra_dim else lo


def _legacy_bound(km, scale, lo, hi, diag_factor, pad):
    """The clearance bound with a chosen diagonal factor, with or without an edge ring
    (a reference used to show that the property test detects the old, unsound bound)."""
    g = km.grid
    h = g.cell_size / scale
    free = km.status == FREE
    if pad:
        table = distance_transform_edt(np.pad(free, 1), sampling=h)[
            tuple(slice(1, -1) for _ in range(g.ndim))]
    else:
        table = (distance_transform_edt(free, sampling=h) if not free.all()
                 else np.full(free.shape, np.inf))
    c = 0.5 * (lo + hi)
    r = np.linalg.norm(0.5 * (hi - lo) / scale, axis=1)
    idx = g.cell_of(c)
    shape = np.asarray(g.shape)
    inside = np.all((idx >= 0) & (idx < shape), axis=1)
    idx = np.clip(idx, 0, shape - 1)
    m = table[tuple(idx.T)] - r - diag_factor * np.linalg.norm(h)
    return np.where(inside, m, -np.inf)


TOL = 1e-9


@pytest.mark.parametrize("seed", range(25))
def test_margin_safety_never_exceeds_the_exact_clearance(seed):
    """Property: on random maps and boxes the map part of ``safety`` is a lower bound."""
    rng = np.random.default_rng(seed)
    km, scale, lo, hi = _random_case(rng)
    extra = bool(seed % 2)
    m = _metric(km, scale, extra).safety(_state(lo, extra), _state(hi, extra))
    exact = _exact_clearance(km, scale, lo, hi)
    bad = m > exact + TOL
    assert not bad.any(), (f"{bad.sum()} boxes over-estimated, e.g. metric {m[bad][:3]} "
                           f"vs exact {exact[bad][:3]}")


def test_the_property_cases_are_not_vacuous():
    """Across the property's cases many boxes get a positive margin (the bound is useful)."""
    positive = 0
    for seed in range(25):
        km, scale, lo, hi = _random_case(np.random.default_rng(seed))
        positive += int((_metric(km, scale, False).safety(lo, hi) > 0).sum())
    assert positive > 1000


@pytest.mark.parametrize("diag_factor, pad", [(0.5, True), (1.0, False), (0.5, False)])
def test_the_property_detects_the_old_unsound_bounds(diag_factor, pad):
    """The brute-force check has teeth: half a diagonal, or no edge ring, is caught."""
    caught = 0
    for seed in range(25):
        rng = np.random.default_rng(seed)
        km, scale, lo, hi = _random_case(rng)
        exact = _exact_clearance(km, scale, lo, hi)
        caught += bool((_legacy_bound(km, scale, lo, hi, diag_factor, pad) > exact + TOL).any())
    assert caught > 0


def test_margin_metric_matches_the_sound_reference():
    """MarginMetric computes the full-diagonal, edge-ring bound (no looser)."""
    rng = np.random.default_rng(0)
    km, scale, lo, hi = _random_case(rng)
    np.testing.assert_allclose(_metric(km, scale, False).safety(lo, hi),
                               _legacy_bound(km, scale, lo, hi, 1.0, True))


def test_point_box_at_a_cell_corner_next_to_a_diagonal_obstacle():
    """Half a diagonal is not enough: a point near the corner shared with a not-free cell."""
    km = KnowledgeMap(Grid(np.zeros(2), 1.0, (5, 5)))
    km.status[...] = FREE
    km.status[3, 3] = FATAL
    km.version += 1
    p = np.array([[2.999, 2.999]])  # in cell (2, 2), 0.001·√2 from cell (3, 3)
    m = _metric(km, np.ones(2), False)
    exact = _exact_clearance(km, np.ones(2), p, p)
    assert exact[0] == pytest.approx(0.001 * np.sqrt(2))
    assert m.safety(p, p)[0] <= exact[0] + TOL
    assert m.evasion(p, p)[0] <= exact[0] + TOL


def test_the_grid_edge_counts_for_safety_but_not_for_evasion():
    """Beyond the grid is unknown (not free) but not perceived fatal."""
    km = KnowledgeMap(Grid(np.zeros(2), 1.0, (20, 20)))
    km.status[...] = FREE
    km.status[19, 19] = FATAL  # far corner
    km.version += 1
    m = _metric(km, np.ones(2), False)
    p = np.array([[0.5, 10.5]])  # 0.5 from the left edge, ≈ 20 from the fatal cell
    assert m.safety(p, p)[0] <= 0.5 + TOL
    assert m.evasion(p, p)[0] > 10.0
    km.status[19, 19] = FREE  # an all-free map: safety is still bounded by the edge
    km.version += 1
    assert m.safety(p, p)[0] <= 0.5 + TOL
    assert m.evasion(p, p)[0] == np.inf
