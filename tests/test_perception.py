import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs import Quadrotor2DEnv
from safe_explore.geometry import Grid
from safe_explore.perception import FATAL, FREE, KnowledgeMap, RangeSensor, fatal_cells_of


def _brute_not_free(status, i0, i1):
    return np.array([(status[a[0]:b[0] + 1, a[1]:b[1] + 1] != FREE).sum()
                     for a, b in zip(i0, i1, strict=True)])


def test_summed_area_counts_match_brute_force(rng):
    km = KnowledgeMap(Grid(np.zeros(2), 0.1, (30, 20)))
    km.status[...] = rng.integers(0, 3, size=(30, 20))
    i0 = np.stack([rng.integers(0, 30, 200), rng.integers(0, 20, 200)], axis=1)
    i1 = np.minimum(i0 + rng.integers(0, 10, (200, 2)), [29, 19])
    np.testing.assert_array_equal(km.count_not_free(i0, i1), _brute_not_free(km.status, i0, i1))


def test_grid_touching_is_conservative_on_faces():
    g = Grid(np.zeros(1), 1.0, (10,))
    i0, i1 = g.touching(np.array([2.0]), np.array([3.0]))
    assert i0[0] == 1 and i1[0] == 3  # closed box [2, 3] touches cells 1, 2 and 3
    i0, i1 = g.inside(np.array([1.95]), np.array([5.05]))
    assert i0[0] == 2 and i1[0] == 4


@pytest.mark.parametrize("layout_seed", range(12))
def test_known_safe_boxes_never_touch_the_fatal_set(layout_seed):
    """Property: along random walks, no known-safe box touches a fatal cell or point."""
    env = Quadrotor2DEnv()
    env.reset(seed=layout_seed)
    rng = np.random.default_rng(layout_seed)
    km = KnowledgeMap(env.map_grid)
    pos = np.array([1.0, 1.0])
    for _ in range(40):
        pos = np.clip(pos + rng.normal(0, 0.4, 2), 0.2, [5.8, 3.8])
        km.update(env.sensor.read(np.array([*pos, 0.0, 0.0])))
    assert (km.status == FREE).any() and not (km.status[env.sensor.fatal_cells] == FREE).any()
    lo = rng.uniform([-0.5, -0.5], [6.5, 4.5], size=(4000, 2))
    hi = lo + rng.uniform(0, 0.8, size=(4000, 2))
    safe = km.known_safe(lo, hi)
    assert safe.any()
    g = env.map_grid
    i0, i1 = g.touching(lo[safe], hi[safe])
    fatal = env.sensor.fatal_cells
    for a, b in zip(i0, i1, strict=True):
        assert not fatal[a[0]:b[0] + 1, a[1]:b[1] + 1].any()
    # sampled points of every known-safe box are not fatal
    pts = lo[safe][:, None] + rng.random((safe.sum(), 20, 2)) * (hi[safe] - lo[safe])[:, None]
    assert not any(env.is_fatal(p) for p in pts.reshape(-1, 2))


def test_fatal_cells_cover_walls_and_obstacles():
    g = Grid(np.array([-0.5, -0.5]), 0.1, (70, 50))
    room = Box(np.zeros(2), np.array([6.0, 4.0]))
    obst = Box(np.array([[2.0, 1.0]]), np.array([[2.5, 1.5]]))
    fatal = fatal_cells_of(g, room, obst)
    c = g.cell_of(np.array([[2.25, 1.25], [0.05, 2.0], [3.0, 2.0], [1.95, 1.25]]))
    assert fatal[tuple(c[0])] and fatal[tuple(c[1])] and not fatal[tuple(c[2])]
    assert fatal[tuple(c[3])]  # the cell [1.9, 2.0] touches the obstacle face x = 2


def test_sensor_reads_only_cells_wholly_inside_and_map_never_downgrades():
    g = Grid(np.zeros(2), 1.0, (10, 10))
    fatal = np.zeros((10, 10), dtype=bool)
    fatal[5, 5] = True
    s = RangeSensor(g, fatal, 1.6, dims=(0, 1))
    r = s.read(np.array([5.5, 5.5]))
    assert tuple(r.i0) == (4, 4) and tuple(r.i1) == (6, 6) and r.risk_perceived
    km = KnowledgeMap(g)
    km.update(r)
    assert km.status[5, 5] == FATAL and km.status[4, 4] == FREE
    with pytest.raises(ValueError, match="fatal_cells has shape"):
        RangeSensor(g, np.zeros((3, 3), bool), 1.0, (0, 1))


def test_reading_is_cut_on_first_access_from_its_own_episode_and_compares_by_value():
    env = Quadrotor2DEnv()
    _, info = env.reset(seed=3)
    deferred = info["sensor_reading"]
    eager = env.sensor.read(env.state)
    _ = eager.fatal  # resolve now
    env.reset(seed=4)  # a new layout (and a new sensor) before the first reading is read
    assert deferred == eager  # still the reading of the episode it was taken in
    assert deferred != env.sensor.read(np.array([3.0, 2.0, 0.0, 0.0]))
    explicit = type(eager)(eager.i0, eager.i1, eager.fatal)
    assert explicit == eager and explicit.risk_perceived == eager.risk_perceived


@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (50, 40), (1, 1, 1), (4, 5, 6),
                                   (20, 20, 14), (7,), (3, 4, 5, 2)])
def test_summed_area_table_equals_the_cumulative_sums(shape):
    """The compiled 2-D / 3-D passes give NumPy's padded cumulative sums exactly (all-free,
    mixed and all-unknown maps); a mutant that counts FATAL only (UNKNOWN as free) differs."""
    from safe_explore.perception.knowledge_map import summed_area_table

    def reference(status, not_free=lambda s: s != FREE):
        s = not_free(status).astype(np.int32)
        for ax in range(s.ndim):
            s = np.cumsum(s, axis=ax, dtype=np.int32)
        return np.pad(s, [(1, 0)] * s.ndim)

    rng = np.random.default_rng(len(shape) * 100 + sum(shape))
    for p_free in (1.0, 0.3, 0.0):
        status = np.where(rng.random(shape) < p_free, FREE,
                          rng.choice([0, FATAL], size=shape)).astype(np.int8)
        got = summed_area_table(status)
        assert got.dtype == np.int32 and np.array_equal(got, reference(status))
        if p_free == 0.3:
            assert not np.array_equal(got, reference(status, lambda s: s == FATAL))
