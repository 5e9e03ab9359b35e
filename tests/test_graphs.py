"""Graph methods (docs/methods.md §6): tiling, generation, pruning, checker, save/load, anchor."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import graph_cases
from safe_explore.boxes import Box
from safe_explore.envs import QuadrotorParams, quadrotor_interval_model, quadrotor_linear_model
from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import cell_boxes, cell_centers, flat_index, locate, multi_index
from safe_explore.graphs import (
    LEVEL_ALIVE,
    GraphSettings,
    Hypergraph,
    PrunedGraph,
    check_pruned_graph,
    double_integrator_kernel_study,
    double_integrator_model,
    envelope_from_boxes,
    envelope_from_predicate,
    generate_hypergraph,
    load_graph,
    prune,
    save_graph,
)
from safe_explore.graphs.hypergraph import index_dtype
from safe_explore.graphs.pruning import (
    MODE_SWEEP,
    SWEEP,
    LevelScratch,
    LevelSettings,
    _init_sweep,
    alive_dtype,
    build_reverse_index,
    run_levels,
)
from safe_explore.models import LinearIntervalModel


# --- helpers ----------------------------------------------------------------------------------
def naive_prune(graph: Hypergraph, env: np.ndarray):
    """Reference: synchronous full sweeps (docs/methods.md §6 definition), plain loops."""
    v, n_a, d = graph.lo.shape
    shape = graph.grid.shape
    alive = env.copy()
    level = np.where(env, -1, 0).astype(np.int32)
    k = 0
    while True:
        k += 1
        a3 = alive.reshape(shape)
        edge = np.zeros((v, n_a), bool)
        for u in np.flatnonzero(alive):
            for a in range(n_a):
                if graph.out[u, a]:
                    continue
                sl = tuple(slice(int(graph.lo[u, a, j]), int(graph.hi[u, a, j]) + 1)
                           for j in range(d))
                edge[u, a] = a3[sl].all()
        new = alive & edge.any(axis=1)
        fell = alive & ~new
        if not fell.any():
            return alive, edge, level
        level[fell] = k
        alive = new


def random_graph(rng: np.random.Generator, max_dim: int = 3) -> Hypergraph:
    return graph_cases.random_graph(rng, max_dim, p_out=0.1, settings={"kind": "random"})


def assert_same_graph(a: Hypergraph, b: Hypergraph) -> None:
    assert a.lo.dtype == b.lo.dtype
    np.testing.assert_array_equal(a.lo, b.lo)
    np.testing.assert_array_equal(a.hi, b.hi)
    np.testing.assert_array_equal(a.out, b.out)


def quad_grid() -> Grid:
    # room 6 x 4 m and speeds in [-2, 2], extended by one cell so that some images leave
    return Grid(np.array([-0.75, -0.8, -2.5, -2.5]), np.array([0.75, 0.8, 0.5, 0.5]),
                (10, 7, 10, 10))


def random_interval_system(seed: int) -> LinearIntervalModel:
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(3, 3))
    m *= 0.9 / max(abs(np.linalg.eigvals(m)))
    r = 0.02 * np.abs(m) + 1e-3
    b = rng.normal(size=(3, 2))
    acts = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.5], [0.3, -1.0]])
    return LinearIntervalModel(m - r, m + r, b - 0.01, b + 0.01, -0.02 * np.ones(3),
                               0.01 * np.ones(3), acts, 0.1)


# --- tiling -----------------------------------------------------------------------------------
def test_flat_and_multi_index_round_trip():
    grid = Grid(np.zeros(3), 0.5, (3, 4, 5))
    flat = np.arange(grid.n_cells)
    multi = multi_index(grid, flat)
    assert multi.shape == (60, 3)
    np.testing.assert_array_equal(flat_index(grid, multi), flat)
    np.testing.assert_array_equal(flat, np.ravel_multi_index(tuple(multi.T), grid.shape))
    assert int(flat_index(grid, [2, 3, 4])) == 59
    with pytest.raises(ValueError, match="outside"):
        flat_index(grid, [3, 0, 0])
    with pytest.raises(ValueError, match="outside"):
        multi_index(grid, [60])
    with pytest.raises(ValueError, match="last axis"):
        flat_index(grid, [1, 2])
    with pytest.raises(ValueError, match="integer"):
        multi_index(grid, [1.5])


def test_cell_boxes_centres_and_locate():
    grid = Grid(np.array([-1.0, 2.0]), np.array([0.5, 0.25]), (4, 8))
    boxes = cell_boxes(grid, np.arange(grid.n_cells))
    centres = cell_centers(grid)
    assert boxes.lo.shape == (32, 2) and centres.shape == (32, 2)
    np.testing.assert_allclose(boxes.center, centres)
    assert boxes.contains(centres).all()
    np.testing.assert_allclose(boxes.hi - boxes.lo, np.broadcast_to(grid.cell_size, (32, 2)))
    for f in (0, 7, 13, 31):
        np.testing.assert_array_equal(locate(grid, centres[f]), [f])
    # a point on a shared face lies in both cells; a corner in four; outside in none
    assert set(locate(grid, [-0.5, 2.1]).tolist()) == {0, 8}
    assert len(locate(grid, [-0.5, 2.25])) == 4
    assert locate(grid, [1.01, 2.1]).size == 0
    np.testing.assert_array_equal(locate(grid, [1.0, 4.0]), [31])  # upper corner of the grid


# --- generation -------------------------------------------------------------------------------
def test_graph_settings_validation():
    with pytest.raises(ValueError, match="unknown generation method"):
        GraphSettings(method="fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="batch_size"):
        GraphSettings(batch_size=0)
    model = double_integrator_model(0.1)
    with pytest.raises(ValueError, match="state dimension"):
        generate_hypergraph(model, Grid(np.zeros(3), 1.0, (2, 2, 2)))


@pytest.mark.parametrize("system", ["quadrotor", "double_integrator", "random3d_0",
                                    "random3d_1"])
def test_standard_and_accelerated_generation_agree_exactly(system):
    if system == "quadrotor":
        model, grid = quadrotor_linear_model(QuadrotorParams()), quad_grid()
    elif system == "double_integrator":
        model = double_integrator_model(0.137, u_max=1.3, n_actions=7, disturbance=1e-3)
        grid = Grid(np.array([-1.1, -1.7]), np.array([2.2 / 37, 3.4 / 41]), (37, 41))
    else:
        model = random_interval_system(int(system[-1]))
        grid = Grid(np.array([-1.3, -0.9, -1.05]), np.array([0.31, 0.23, 0.27]), (9, 8, 8))
    std = generate_hypergraph(model, grid, GraphSettings(method="standard", batch_size=1000))
    acc = generate_hypergraph(model, grid, GraphSettings(method="accelerated"))
    assert acc.model_description["generation"] == "accelerated"
    assert std.model_description["generation"] == "standard"
    assert_same_graph(std, acc)
    assert std.out.any() and not std.out.all()  # the test exercises both kinds of edge
    assert std.lo.shape == (grid.n_cells, model.n_actions, grid.ndim)


def test_generation_is_sound_for_sampled_states(rng):
    """Successors of states inside a cell lie in the cells of its hyperedge (or it is out)."""
    model = double_integrator_model(0.2, n_actions=3)
    grid = Grid(np.array([-1.0, -1.5]), np.array([0.1, 0.15]), (20, 20))
    g = generate_hypergraph(model, grid)
    cells = rng.integers(0, grid.n_cells, 400)
    box = cell_boxes(grid, cells)
    x = rng.uniform(box.lo, box.hi)
    for a in range(3):
        u = model.actions[a, 0]
        nxt = np.stack([x[:, 0] + 0.2 * x[:, 1] + 0.02 * u, x[:, 1] + 0.2 * u], axis=1)
        idx = grid.cell_of(nxt)
        inside = ((idx >= 0) & (idx < 20)).all(axis=1)
        ok = ((g.lo[cells, a] <= idx) & (idx <= g.hi[cells, a])).all(axis=1)
        assert (ok | g.out[cells, a]).all()
        assert (g.out[cells, a] | inside).all()


def test_index_dtype_and_fallback_for_nonlinear_model():
    assert index_dtype(Grid(np.zeros(2), 1.0, (256, 3))) == np.uint8
    assert index_dtype(Grid(np.zeros(2), 1.0, (257, 3))) == np.uint16
    model = quadrotor_interval_model(QuadrotorParams())
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.array([1.5, 1.0, 1.0, 1.0]), (4, 4, 4, 4))
    acc = generate_hypergraph(model, grid, GraphSettings(method="accelerated"))
    assert acc.model_description["generation"] == "standard"
    std = generate_hypergraph(model, grid, GraphSettings(method="standard"))
    assert_same_graph(std, acc)


def test_hypergraph_validates_shapes():
    grid = Grid(np.zeros(2), 1.0, (2, 3))
    lo = np.zeros((6, 2, 2), np.uint8)
    with pytest.raises(ValueError, match="shape"):
        Hypergraph(grid, 2, lo[:5], lo[:5], np.zeros((5, 2), bool), 0.1, {})
    with pytest.raises(ValueError, match="out must be bool"):
        Hypergraph(grid, 2, lo, lo, np.zeros((6, 2), np.uint8), 0.1, {})


# --- pruning ----------------------------------------------------------------------------------
def test_prune_matches_naive_sweeps_on_random_graphs():
    rng = np.random.default_rng(7)
    for _ in range(120):
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        p = prune(g, env)
        alive, edge, level = naive_prune(g, env)
        np.testing.assert_array_equal(p.alive_vertex, alive)
        np.testing.assert_array_equal(p.alive_edge, edge)
        np.testing.assert_array_equal(p.level, level)
        assert check_pruned_graph(p).ok


def test_level_settings_validate_and_truncate_the_engine():
    """A :class:`LevelSettings` names a known mode and a truncation ``kmax >= 0`` (else a
    ValueError); the sweep truncated at ``kmax`` agrees with the full one below ``kmax``
    and leaves upper bounds elsewhere."""
    for bad in ({"mode": 3}, {"mode": -1}, {"mode": MODE_SWEEP, "kmax": -1},
                {"mode": MODE_SWEEP, "kmax": 2.5}, {"mode": MODE_SWEEP, "kmax": True}):
        with pytest.raises(ValueError):
            LevelSettings(**bad)
    assert SWEEP == LevelSettings(MODE_SWEEP) and SWEEP.kmax is None
    rng = np.random.default_rng(3)
    for _ in range(20):
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        full = prune(g, env).level.astype(np.int64)
        full[full == -1] = g.n_vertices + 1
        index = build_reverse_index(g)
        for kmax in (0, 1, 2, 4):
            sc = LevelScratch(g, index)
            value = np.empty(g.n_vertices, dtype=np.int32)
            dt, nw = alive_dtype(g.n_actions)
            alive = np.empty((g.n_vertices, nw), dtype=dt)
            n = _init_sweep(g.lo, g.out, env, value, alive, g.n_vertices + 1, sc.queue)
            run_levels(LevelSettings(MODE_SWEEP, kmax=kmax), index, sc, g, n, value, alive,
                       np.zeros(0, np.uint8))
            low = full < kmax
            np.testing.assert_array_equal(value[low], full[low])
            assert (value[~low] >= full[~low]).all()  # upper bounds from kmax on


def test_prune_with_many_actions_and_a_reused_index():
    """16-bit alive masks (9-16 actions, as the quadrotor's 9) and one reverse index reused
    for several envelopes give the naive sweeps' result."""
    rng = np.random.default_rng(17)
    for _ in range(30):
        shape = tuple(int(x) for x in rng.integers(2, 6, size=int(rng.integers(1, 4))))
        grid = Grid(np.zeros(len(shape)), 1.0, shape)
        v, n_a, top = grid.n_cells, int(rng.integers(9, 17)), np.asarray(shape) - 1
        c = rng.integers(0, np.asarray(shape), size=(v, n_a, len(shape)))
        w = rng.integers(0, 3, size=(v, n_a, len(shape)))
        g = Hypergraph(grid, n_a, np.clip(c - w // 2, 0, top).astype(np.uint8),
                       np.clip(c + (w + 1) // 2, 0, top).astype(np.uint8),
                       rng.random((v, n_a)) < 0.1, 0.1, {})
        index = build_reverse_index(g)
        for _ in range(3):
            env = rng.random(g.n_vertices) < 0.9
            p = prune(g, env, index=index)
            alive, edge, level = naive_prune(g, env)
            np.testing.assert_array_equal(p.alive_vertex, alive)
            np.testing.assert_array_equal(p.alive_edge, edge)
            np.testing.assert_array_equal(p.level, level)


def test_prune_levels_on_a_chain():
    """1-D chain drifting right by one cell per step: level = steps to the wall + 1."""
    grid = Grid(np.zeros(1), 1.0, (6,))
    lo = np.array([[[min(i + 1, 5)]] for i in range(6)], dtype=np.uint8)
    out = np.array([[i == 5] for i in range(6)])
    g = Hypergraph(grid, 1, lo, lo.copy(), out, 1.0, {})
    env = np.array([True, True, True, True, True, False])
    p = prune(g, env)
    np.testing.assert_array_equal(p.level, [5, 4, 3, 2, 1, 0])
    assert p.n_alive == 0
    # a self-loop survives
    lo2 = lo.copy()
    lo2[2, 0, 0] = 2
    p2 = prune(Hypergraph(grid, 1, lo2, lo2.copy(), out, 1.0, {}), env)
    np.testing.assert_array_equal(p2.level, [LEVEL_ALIVE] * 3 + [2, 1, 0])
    assert check_pruned_graph(p2).ok


def test_prune_quadrotor_graph_and_checker():
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.array([0.5, 0.5, 0.25, 0.25]),
                (12, 8, 16, 16))
    g = generate_hypergraph(model, grid)
    env = envelope_from_predicate(grid, lambda c: np.hypot(c[:, 2], c[:, 3]) < 1.8)
    p = prune(g, env)
    assert 0 < p.n_alive < env.sum()
    report = check_pruned_graph(p)
    assert report.ok, report.problems
    alive, edge, level = naive_prune(g, env)
    np.testing.assert_array_equal(p.level, level)


def test_envelope_helpers():
    grid = Grid(np.zeros(2), 1.0, (4, 4))
    e = envelope_from_boxes(grid, Box(np.array([[0.0, 0.0], [2.0, 2.0]]),
                                      np.array([[2.0, 1.5], [4.0, 4.0]])))
    m = e.reshape(4, 4)
    assert m[:2, :1].all() and not m[:2, 1:2].any()  # [0,2]x[0,1.5]: only column 0 fits
    assert m[2:, 2:].all() and m.sum() == 2 + 4
    # cells covered only jointly by two boxes are left out (inner approximation)
    e2 = envelope_from_boxes(grid, Box(np.array([[0.0, 0.0], [0.0, 0.5]]),
                                       np.array([[4.0, 0.5], [4.0, 4.0]])))
    assert e2.reshape(4, 4)[:, 0].sum() == 0 and e2.reshape(4, 4)[:, 1:].all()
    assert envelope_from_boxes(grid, Box(np.array([0.2, 0.2]), np.array([0.9, 0.9]))).sum() == 0
    with pytest.raises(ValueError, match="dimension"):
        envelope_from_boxes(grid, Box(np.zeros(3), np.ones(3)))
    p = envelope_from_predicate(grid, lambda c: c[:, 0] < 2)
    assert p.sum() == 8
    with pytest.raises(ValueError, match="booleans"):
        envelope_from_predicate(grid, lambda c: c[:, 0])
    with pytest.raises(ValueError, match="shape"):
        envelope_from_predicate(grid, lambda c: c[:3, 0] > 0)
    g = random_graph(np.random.default_rng(0), max_dim=1)
    with pytest.raises(ValueError, match="envelope"):
        prune(g, np.ones(g.n_vertices + 1, bool))
    with pytest.raises(ValueError, match="boolean"):
        prune(g, np.ones(g.n_vertices))


# --- checker and save/load --------------------------------------------------------------------
@pytest.fixture
def pruned_quad() -> PrunedGraph:
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.array([0.5, 0.5, 0.25, 0.25]),
                (12, 8, 16, 16))
    g = generate_hypergraph(model, grid)
    env = envelope_from_boxes(grid, Box(np.array([0.5, 0.5, -2.0, -2.0]),
                                        np.array([5.5, 3.5, 2.0, 2.0])))
    p = prune(g, env)
    assert p.n_alive > 0
    return p


def test_save_load_round_trip(tmp_path, pruned_quad):
    path = save_graph(tmp_path / "g.npz", pruned_quad)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"][()]))
    assert meta["grid"]["shape"] == [12, 8, 16, 16] and meta["n_actions"] == 9
    assert meta["model_description"]["kind"] == "LinearIntervalModel"
    assert len(meta["sha256"]) == 64 and set(meta["arrays"]) >= {"lo", "alive_edge"}
    q = load_graph(path)
    assert isinstance(q, PrunedGraph)
    assert_same_graph(q.graph, pruned_quad.graph)
    for name in ("envelope", "alive_vertex", "alive_edge", "level"):
        np.testing.assert_array_equal(getattr(q, name), getattr(pruned_quad, name))
    np.testing.assert_array_equal(q.graph.grid.origin, pruned_quad.graph.grid.origin)
    np.testing.assert_array_equal(q.graph.actions, pruned_quad.graph.actions)
    assert q.graph.dt == pruned_quad.graph.dt
    report = check_pruned_graph(path)
    assert report.ok, report.problems
    assert report.n_alive == pruned_quad.n_alive


def _rewrite_npz(src, dst, **replace):
    with np.load(src, allow_pickle=False) as z:
        arrays = {n: z[n] for n in z.files}
    arrays.update(replace)
    np.savez(dst, **arrays)


def test_tampered_file_is_rejected(tmp_path, pruned_quad):
    path = save_graph(tmp_path / "g.npz", pruned_quad)
    hi = pruned_quad.graph.hi.copy()
    v, a = np.argwhere(pruned_quad.alive_edge)[0]
    hi[v, a, 0] = min(int(hi[v, a, 0]) + 1, 11)
    hi[v, a, 1] = 7
    bad = tmp_path / "bad.npz"
    _rewrite_npz(path, bad, hi=hi)
    with pytest.raises(ValueError, match="'hi' does not match its recorded sha256"):
        load_graph(bad)
    report = check_pruned_graph(bad)
    assert not report.ok and "sha256" in report.problems[0]
    # metadata edited
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"][()]))
    meta["dt"] = 0.2
    _rewrite_npz(path, bad, metadata=np.array(json.dumps(meta)))
    with pytest.raises(ValueError, match="metadata sha256"):
        load_graph(bad)
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("junk.txt", "x")
    with pytest.raises(ValueError, match="not a saved graph"):
        load_graph(bad)


def test_checker_fails_on_tampered_edge_with_valid_hash(tmp_path, pruned_quad):
    p = pruned_quad
    v, a = np.argwhere(p.alive_edge)[0]
    dead = np.flatnonzero(~p.alive_vertex)
    target = multi_index(p.graph.grid, dead[0])
    lo, hi = p.graph.lo.copy(), p.graph.hi.copy()
    lo[v, a] = np.minimum(lo[v, a], target)
    hi[v, a] = np.maximum(hi[v, a], target)
    g2 = Hypergraph(p.graph.grid, p.graph.n_actions, lo, hi, p.graph.out, p.graph.dt,
                    p.graph.model_description, p.graph.actions)
    path = save_graph(tmp_path / "tampered.npz", PrunedGraph(g2, p.envelope, p.alive_vertex,
                                                             p.alive_edge, p.level))
    report = check_pruned_graph(path)
    assert not report.ok
    assert any("image holds a pruned or outside cell" in s for s in report.problems)


def test_checker_detects_wrong_levels_and_orphans(pruned_quad):
    p = pruned_quad
    lev = p.level.copy()
    k = np.flatnonzero(lev == 2)[0]
    lev[k] = 7
    r = check_pruned_graph(PrunedGraph(p.graph, p.envelope, p.alive_vertex, p.alive_edge, lev))
    assert not r.ok and any("level 7" in s for s in r.problems)
    edge = p.alive_edge.copy()
    v = np.flatnonzero(p.alive_vertex)[0]
    edge[v] = False
    r = check_pruned_graph(PrunedGraph(p.graph, p.envelope, p.alive_vertex, edge, p.level))
    assert not r.ok and any("without a surviving edge" in s for s in r.problems)
    # an over-pruned graph (a survivor declared pruned) fails the level check
    alive = p.alive_vertex.copy()
    alive[v] = False
    edge = p.alive_edge.copy()
    edge[v] = False
    lev = p.level.copy()
    lev[v] = 1
    r = check_pruned_graph(PrunedGraph(p.graph, p.envelope, alive, edge, lev))
    assert not r.ok


# --- correctness anchor -----------------------------------------------------------------------
def test_double_integrator_kernel_inner_approximation_converges():
    rows = double_integrator_kernel_study(grids=(51, 101))
    assert [r["n"] for r in rows] == [51, 101]
    for r in rows:
        assert r["violations"] == 0
        assert 0.9 < r["fraction"] <= 1.0 + 1e-9
    assert rows[1]["fraction"] > rows[0]["fraction"]
    assert rows[1]["kernel_cells_fraction"] > rows[0]["kernel_cells_fraction"]


@pytest.mark.slow
def test_double_integrator_kernel_study_fine_grids():
    rows = double_integrator_kernel_study(grids=(51, 101, 201, 401))
    assert all(r["violations"] == 0 for r in rows)
    f = [r["fraction"] for r in rows]
    assert f == sorted(f) and f[-1] > 0.98
