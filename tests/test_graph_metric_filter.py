"""GraphMetricFilter: decision rule on a hand-made graph, errors, quadrotor runs."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.filters import MODES, Decision, GraphMetricFilter, NoFilter, SafetyFilterWrapper
from safe_explore.filters.shields.graph_metric import DEFAULT_THRESHOLDS, GraphMetricConfig
from safe_explore.geometry.grid import Grid
from safe_explore.graphs.hypergraph import Hypergraph, generate_hypergraph
from safe_explore.graphs.metrics import fatal_vertices, graph_metric
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.perception.sensor import SensorReading
from safe_explore.spec import SafetySpec, SpecError

DT = 1.0


# --- a hand-made 1-D graph: 5 cells on [0, 5]; action 0 stays, 1 moves right, 2 moves left ---
def tiny_spec(**kw) -> SafetySpec:
    model = LinearIntervalModel([[1.0]], [[1.0]], [[1.0]], [[1.0]], [0.0], [0.0],
                                [[0.0], [1.0], [-1.0]], DT)
    args = dict(model=model, state_limits=Box(np.array([-np.inf]), np.array([np.inf])), dt=DT,
                map_grid=Grid(np.zeros(1), np.array([0.5]), (10,)), perceived_dims=(0,),
                sensor_radius=np.array([1.0]), name="tiny")
    args.update(kw)
    return SafetySpec(**args)


def tiny_graph(n_actions: int = 3) -> Hypergraph:
    grid = Grid(np.zeros(1), np.array([1.0]), (5,))
    cells = np.arange(5)
    target = np.stack([cells, cells + 1, cells - 1], axis=1)[:, :n_actions]
    out = (target < 0) | (target > 4)
    t = np.clip(target, 0, 4).astype(np.uint8)[..., None]
    return Hypergraph(grid, n_actions, t.copy(), t.copy(), out, DT)


def tiny_filter(threshold: float, metric: str = "proximity") -> GraphMetricFilter:
    f = GraphMetricFilter(tiny_spec(), tiny_graph(), None, GraphMetricConfig(metric, threshold))
    f.reset(np.array([2.5]))
    return f


EMPTY = SensorReading(np.array([0]), np.array([1]), np.zeros(2, dtype=bool))


def decide(f: GraphMetricFilter, x: float, ranking, reading=EMPTY):
    f.observe(reading)
    return f.decide(np.array([x]), ranking)


def test_tiny_graph_metric_values():
    f = tiny_filter(3.0)
    # proximity: out-of-grid edges at both ends -> 1, then graph distance
    np.testing.assert_array_equal(f.metric.values, [1, 2, 3, 2, 1])
    np.testing.assert_array_equal(f.edge_safety(np.array([1.5]))[1], [2, 3, 1])
    cells, es = f.edge_safety(np.array([2.0]))  # shared face of cells 1 and 2: min over both
    np.testing.assert_array_equal(np.sort(cells), [1, 2])
    np.testing.assert_array_equal(es, [2, 2, 1])


def test_decision_rule_threshold_and_ranking_order():
    f = tiny_filter(3.0)
    a, d = decide(f, 1.5, [1])                      # edge safety 3 >= 3
    assert (a, d.mode, d.n_proposals, d.intervened) == (1, "approved", 1, False)
    a, d = decide(f, 1.5, [0, 2, 1])                # 2, 1 fail; 1 passes
    assert (a, d.mode, d.n_proposals, d.proposed) == (1, "reproposed", 3, 0)
    np.testing.assert_array_equal(f.last_metrics["cells"], [1])
    np.testing.assert_array_equal(f.last_metrics["edge_safety"], [2, 3, 1])
    f = tiny_filter(2.0)
    a, d = decide(f, 1.5, [2, 0, 1])                # 0 is the first ranked action passing
    assert (a, d.mode, d.n_proposals) == (0, "reproposed", 2)
    a, d = decide(f, 0.5, [2, 1, 0])                # cell 0: [1, 2, 0]; 1 passes
    assert (a, d.mode) == (1, "reproposed")


def test_decision_rule_best_metric_fallback_and_ties():
    f = tiny_filter(10.0)                           # nothing passes
    a, d = decide(f, 1.5, [2, 0])                   # best overall is 1, unranked
    assert (a, d.mode, d.n_proposals, d.backup_len) == (1, "backup", 2, 0)
    a, d = decide(f, 2.5, [0, 1])                   # best (3) is the proposal itself
    assert (a, d.mode) == (0, "approved")
    # shared face: [2, 2, 1], a tie between 0 and 1 goes to the agent's order
    assert decide(f, 2.0, [1, 0, 2])[1].mode == "approved"
    a, d = decide(f, 2.0, [2, 1, 0])
    assert (a, d.mode) == (1, "backup")
    a, d = decide(f, 2.0, [2])                      # tie among unranked: lowest index
    assert (a, d.mode) == (0, "backup")
    assert f.n_below == 5


def test_outside_grid_is_stuck_with_the_proposal():
    f = tiny_filter(3.0)
    a, d = decide(f, -1.0, [2, 0])
    assert (a, d.mode) == (2, "stuck") and f.n_stuck == 1
    assert f.last_metrics["edge_safety"] is None


def test_domain_outside_is_stuck_and_project_model_feeds_update_model():
    """A graph of a projected model: states outside ``domain`` are treated as outside the
    grid, and a model update regenerates the graph of ``project_model(model)``."""
    seen = []

    def project(model):
        seen.append(model)
        return LinearIntervalModel([[1.0]], [[1.0]], [[1.0]], [[1.0]], [-0.5], [0.5],
                                   model.actions, model.dt)

    f = GraphMetricFilter(tiny_spec(), tiny_graph(), None, GraphMetricConfig("proximity", 1.0),
                          project_model=project, domain=lambda s: bool(s[0] < 4.0))
    f.reset(np.array([2.5]))
    assert decide(f, 1.5, [1])[1].mode == "approved"
    a, d = decide(f, 4.5, [2, 0])                    # inside the grid, outside the domain
    assert (a, d.mode) == (2, "stuck") and f.n_stuck == 1
    assert f.last_metrics["edge_safety"] is None and f.last_metrics["cells"].size == 0
    new = LinearIntervalModel([[1.0]], [[1.0]], [[1.0]], [[1.0]], [0.0], [0.0],
                              [[0.0], [1.0], [-1.0]], DT)
    f.update_model(new)
    assert seen[1:] == [new] and f.spec.model is new  # seen[0]: the construction
    ref = generate_hypergraph(project(new), f.graph.grid)
    assert np.array_equal(f.graph.lo, ref.lo) and np.array_equal(f.graph.hi, ref.hi)
    with pytest.raises(TypeError, match="domain must be callable"):
        GraphMetricFilter(tiny_spec(), tiny_graph(), None, domain=True)


def test_perception_updates_the_metric_incrementally_and_resets():
    for metric in ("operative", "proximity"):
        f = tiny_filter(2.0, metric)
        before = f.metric.values.copy()
        fatal = SensorReading(np.array([8]), np.array([9]), np.array([False, True]))
        f.observe(fatal)                            # map cell [4.5, 5] -> graph cell 4
        assert f.metric.fatal.tolist() == [False] * 4 + [True]
        ref = graph_metric(f.graph, np.ones(5, bool), metric)
        ref.update(f.metric.fatal)
        np.testing.assert_array_equal(f.metric.values, ref.values)
        assert not np.array_equal(f.metric.values, before)
        a, d = f.decide(np.array([3.5]), [1, 0, 2])
        assert d.risk_perceived
        assert decide(f, 3.5, [0])[1].risk_perceived is False  # the last reading's
        f.reset(np.array([1.0]))
        np.testing.assert_array_equal(f.metric.values, before)
        assert not f.metric.fatal.any() and not (f.map.status != 0).any()
    f = tiny_filter(2.0)
    f.observe(SensorReading(np.array([8]), np.array([9]), np.array([False, True])))
    np.testing.assert_array_equal(f.metric.values, [1, 2, 2, 1, 0])


def test_a_fresh_reading_is_required_before_every_decision():
    f = GraphMetricFilter(tiny_spec(), tiny_graph(), None)
    with pytest.raises(RuntimeError, match="before reset"):
        f.decide(np.array([1.5]), 0)
    f.reset(np.array([1.5]))
    with pytest.raises(RuntimeError, match="sensor reading"):
        f.decide(np.array([1.5]), 0)
    decide(f, 1.5, 0)
    with pytest.raises(RuntimeError, match="sensor reading"):
        f.decide(np.array([1.5]), 0)


def test_bad_inputs_are_named():
    spec, graph = tiny_spec(), tiny_graph()
    with pytest.raises(ValueError, match="2 actions"):
        GraphMetricFilter(spec, tiny_graph(2), None)
    with pytest.raises(ValueError, match="envelope must have shape"):
        GraphMetricFilter(spec, graph, np.ones(4, bool))
    with pytest.raises(ValueError, match="unknown metric 'distance'"):
        GraphMetricConfig("distance")
    with pytest.raises(ValueError, match="threshold must be finite"):
        GraphMetricConfig("operative", float("nan"))
    with pytest.raises(ValueError, match="dims"):
        GraphMetricFilter(spec, graph, None, dims=(0, 1))
    with pytest.raises(ValueError, match="not over dims"):
        GraphMetricFilter(tiny_spec(state_limits=Box(np.array([10.0]), np.array([20.0]))),
                          graph, None)
    with pytest.raises(ValueError, match="dt"):
        GraphMetricFilter(spec, Hypergraph(graph.grid, 3, graph.lo, graph.hi, graph.out, 0.5))
    with pytest.raises(ValueError, match="graph_grid"):
        GraphMetricFilter(tiny_spec(graph_grid=Grid(np.zeros(1), np.array([0.5]), (10,)),
                                    graph_dims=(0,)), graph, None)
    with pytest.raises(SpecError, match="map_grid"):
        GraphMetricFilter(tiny_spec(map_grid=None, perceived_dims=(), sensor_radius=None),
                          graph, None)
    with pytest.raises(TypeError, match="Hypergraph"):
        GraphMetricFilter(spec, "graph", None)
    f = tiny_filter(2.0)
    with pytest.raises(ValueError, match="NaN"):
        f.reset(np.array([np.nan]))
    f.observe(EMPTY)
    with pytest.raises(ValueError, match="NaN"):
        f.decide(np.array([np.nan]), 0)
    with pytest.raises(ValueError, match="outside the action set"):
        f.decide(np.array([1.0]), 5)
    with pytest.raises(ValueError, match="outside the filter"):
        f.observe(SensorReading(np.array([9]), np.array([10]), np.zeros(2, bool)))
    assert GraphMetricConfig("proximity").threshold == DEFAULT_THRESHOLDS["proximity"]
    with pytest.raises(ValueError, match="unknown image 'box'"):
        GraphMetricConfig("operative", image="box")


def test_a_graph_of_another_model_or_grid_is_refused():
    spec = Quadrotor2DEnv().safety_spec()
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.full(4, 0.5), (12, 8, 8, 8))
    other = Quadrotor2DEnv().safety_spec().model
    wider = LinearIntervalModel(other.A_lo, other.A_hi, other.B_lo, other.B_hi,
                                other.c_lo - 0.1, other.c_hi + 0.1, other.actions, other.dt)
    with pytest.raises(ValueError, match="another model .* differ in c_hi, c_lo"):
        GraphMetricFilter(spec, generate_hypergraph(wider, grid), None)
    with pytest.raises(ValueError, match="grid has 2 axes, its model .* has 4"):
        GraphMetricFilter(spec, generate_hypergraph(
            LinearIntervalModel(np.eye(2), np.eye(2), np.zeros((2, 2)), np.zeros((2, 2)),
                                np.zeros(2), np.zeros(2), other.actions, other.dt),
            Grid(np.zeros(2), np.ones(2), (6, 4))), None)
    GraphMetricFilter(spec, generate_hypergraph(other, grid), None)  # the same model: fine


def test_state_image_scores_the_cells_the_state_can_reach():
    """``image="state"``: per action, the least metric over the cells the model's image of the
    state itself touches (brute force over the box), 0 when it leaves the grid."""
    spec = Quadrotor2DEnv().safety_spec()
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.full(4, 0.5), (12, 8, 8, 8))
    graph = generate_hypergraph(spec.model, grid)
    f = GraphMetricFilter(spec, graph, None, GraphMetricConfig("proximity", 2.0, "state"))
    fc = GraphMetricFilter(spec, graph, None, GraphMetricConfig("proximity", 2.0, "cell"))
    rng = np.random.default_rng(7)
    vals = f.metric.values.reshape(grid.shape)
    tighter = 0
    for s in rng.uniform([0.0, 0.0, -2.0, -2.0], [6.0, 4.0, 2.0, 2.0], (200, 4)):
        _, got = f.edge_safety(s)
        lo, hi = spec.model.step_arrays(np.tile(s, (9, 1)), np.tile(s, (9, 1)), np.arange(9))
        i0, i1 = grid.touching(lo, hi)
        for a in range(9):
            if (i0[a] < 0).any() or (i1[a] >= np.asarray(grid.shape)).any():
                assert got[a] == 0
            else:
                box = vals[tuple(slice(x, y + 1) for x, y in zip(i0[a], i1[a], strict=True))]
                assert got[a] == box.min()
        _, cell = fc.edge_safety(s)
        assert (got >= cell).all()  # the state's image lies inside its cell's image
        tighter += int((got > cell).any())
    assert tighter > 0
    # horizon 3: the least over the images after 1, 2 and 3 steps of the held action
    f3 = GraphMetricFilter(spec, graph, None, GraphMetricConfig("proximity", 2.0, "state", 3))
    for s in rng.uniform([0.5, 0.5, -1.0, -1.0], [5.5, 3.5, 1.0, 1.0], (50, 4)):
        _, got = f3.edge_safety(s)
        for a in range(9):
            lo = hi = s
            want = np.iinfo(np.int64).max
            for _ in range(3):
                lo, hi = spec.model.step_arrays(lo[None], hi[None], np.array([a]))
                lo, hi = lo[0], hi[0]
                i0, i1 = grid.touching(lo, hi)
                if (i0 < 0).any() or (i1 >= np.asarray(grid.shape)).any():
                    want = 0
                    break
                box = vals[tuple(slice(x, y + 1) for x, y in zip(i0, i1, strict=True))]
                want = min(want, int(box.min()))
            assert got[a] == want
    with pytest.raises(ValueError, match="horizon 3 needs image='state'"):
        GraphMetricConfig("proximity", 2.0, "cell", 3)
    with pytest.raises(ValueError, match="horizon must be an integer >= 1"):
        GraphMetricConfig("proximity", 2.0, "state", 0)


# --- the quadrotor: graph of the spec's model over the room x speed limits --------------------
@pytest.fixture(scope="module")
def quad():
    spec = Quadrotor2DEnv().safety_spec()
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.full(4, 0.5), (12, 8, 8, 8))
    return spec, generate_hypergraph(spec.model, grid)


SEEDS = range(6)
CMP_SEEDS = range(30)


def _run(f, seeds=SEEDS, max_steps=120):
    fatal, decisions = [], []
    for seed in seeds:
        env = SafetyFilterWrapper(Quadrotor2DEnv(max_steps=max_steps), f)
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while True:
            _, _, term, trunc, info = env.step(rng.permutation(9))
            decisions.append(info["safety"])
            if term or trunc:
                fatal.append(bool(info["fatal"]))
                break
    return fatal, decisions


@pytest.mark.parametrize("metric", ["operative", "proximity"])
def test_quadrotor_runs_with_the_wrapper(quad, metric):
    spec, graph = quad
    f = GraphMetricFilter(spec, graph, None, GraphMetricConfig(metric))
    assert f.dims == (0, 1, 2, 3) and f.map_axes == (0, 1)
    initial = f.metric.values.copy()
    fatal, decisions = _run(f)
    fields = set(Decision.__dataclass_fields__)
    for d in decisions:
        rec = Decision(**{k: d[k] for k in fields})
        assert rec.mode in MODES and 0 <= rec.action < 9 and d["executed"] == rec.action
    modes = {d["mode"] for d in decisions}
    assert "approved" in modes
    assert any(d["intervened"] for d in decisions)
    assert any(d["risk_perceived"] for d in decisions)
    # perception reached the metric: values changed, and equal a from-scratch computation
    assert f.metric.fatal.any() and not np.array_equal(f.metric.values, initial)
    ref = graph_metric(graph, np.ones(graph.n_vertices, bool), metric)
    ref.update(fatal_vertices(graph, f.map, f.map_axes))
    np.testing.assert_array_equal(f.metric.values, ref.values)
    # fatal episodes on the same 30 seeds (env and agent seeded alike), filter vs none.
    # Measured: 28 of 30 with either metric vs 29 of 30 unfiltered. No guarantee is claimed:
    # per episode the filter does crash on some seeds where the unfiltered agent did not.
    fatal, decisions = _run(GraphMetricFilter(spec, graph, None, GraphMetricConfig(metric)),
                            CMP_SEEDS)
    fatal_none, _ = _run(NoFilter.from_spec(spec), CMP_SEEDS)
    stuck = sum(d["mode"] == "stuck" for d in decisions)
    print(f"graph-{metric}, 30 episodes: {sum(fatal)} fatal episodes (unfiltered "
          f"{sum(fatal_none)}), {stuck} stuck steps in {len(decisions)} decisions")
    assert sum(fatal) <= sum(fatal_none) < len(CMP_SEEDS)
    # the filter is stuck only outside its graph's grid (here: a speed beyond the grid's
    # ±2 m/s). Measured with these seeds: one stuck step with the operative metric (seed 9,
    # step 27, vx = 2.03 m/s; that episode then reached the goal), none with proximity.
    assert stuck == {"operative": 1, "proximity": 0}[metric], f"{stuck} stuck steps"


def test_box_safety_shapes_are_checked():
    f = tiny_filter(2.0)
    np.testing.assert_array_equal(f.metric.box_safety(np.array([[0], [3], [4]]),
                                                      np.array([[4], [4], [5]])),
                                  [f.metric.values.min(), f.metric.values[3:].min(), 0])
    with pytest.raises(ValueError, match=r"two \(N, 1\) index arrays"):
        f.metric.box_safety(np.zeros((2, 2)), np.zeros((2, 2)))
