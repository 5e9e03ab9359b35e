"""Pruning in blocks, out of core and on Ray (issue 24, items 3, 4 and 7): every route gives
``prune()``'s levels, alive vertices and alive edges bit for bit, and the independent
checker passes on each output; without the boundary exchange it does not."""

import json
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graph_cases import random_graph
from safe_explore.envs import QuadrotorParams, quadrotor_linear_model
from safe_explore.geometry.grid import Grid
from safe_explore.graphs import (
    blocked,
    check_pruned_graph,
    double_integrator_grid,
    double_integrator_model,
    envelope_from_predicate,
    generate_hypergraph,
    prune,
)
from safe_explore.graphs.block_generate import GeneratedBlocks
from safe_explore.graphs.block_store import BlockStore, generate_block_store, write_block_store
from safe_explore.graphs.blocked import GraphBlocks, block_layout, prune_blocked, prune_blocks
from safe_explore.io import CorruptFileError
from test_blocked_generated import _random_case as _random_model_case


def _case(seed: int):
    """A random graph (1-3-D), envelope and block counts, all from ``seed``."""
    rng = np.random.default_rng(seed)
    g = random_graph(rng, max_dim=3, p_out=float(rng.uniform(0.0, 0.15)))
    env = rng.random(g.n_vertices) < rng.uniform(0.6, 1.0)
    blocks = tuple(int(rng.integers(1, n + 1)) for n in g.grid.shape)
    return g, env, blocks


def _same(a, b) -> bool:
    return (np.array_equal(a.level, b.level) and np.array_equal(a.alive_vertex, b.alive_vertex)
            and np.array_equal(a.alive_edge, b.alive_edge))


def _speed(c: np.ndarray) -> np.ndarray:
    return np.hypot(c[:, 2], c[:, 3]) < 1.8


def _quad_case(n: int = 10):
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]),
                np.array([6.0 / n, 4.0 / n, 4.0 / n, 4.0 / n]), (n, n, n, n))
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    env = envelope_from_predicate(grid, lambda c: np.hypot(c[:, 2], c[:, 3]) < 1.8)
    return model, grid, env


def _di_case():
    grid = double_integrator_grid(60)
    model = double_integrator_model(1.5 * float(np.sqrt(grid.cell_size[0])), n_actions=9)
    return generate_hypergraph(model, grid), np.ones(grid.n_cells, dtype=bool)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_blocked_equals_in_memory_on_random_graphs(seed):
    g, env, blocks = _case(seed)
    ref = prune(g, env)
    got = prune_blocked(g, env, blocks)
    assert _same(got, ref)
    assert check_pruned_graph(got).ok


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1))
def test_out_of_core_equals_in_memory_on_random_graphs(seed):
    g, env, blocks = _case(seed)
    ref = prune(g, env)
    with tempfile.TemporaryDirectory() as d:
        write_block_store(d, g, blocks)
        store = BlockStore(d, verify="always")
        res = prune_blocks(store, env)
        got = res.to_pruned(store.to_hypergraph(), env)
    assert _same(got, ref)
    assert check_pruned_graph(got).ok


def test_quadrotor_4d_blocked_and_generated_out_of_core(tmp_path):
    model, grid, env = _quad_case(10)
    g = generate_hypergraph(model, grid)
    ref = prune(g, env)
    assert 0 < ref.n_alive < int(env.sum()) and ref.max_level >= 2  # a non-trivial case
    for blocks in ((3, 1, 1, 1), (2, 2, 2, 2)):
        assert _same(prune_blocked(g, env, blocks), ref)
    store = generate_block_store(tmp_path / "s", model, grid, (2, 3, 1, 1))
    h = store.to_hypergraph()  # generated block by block == generated whole
    assert np.array_equal(h.lo, g.lo) and np.array_equal(h.hi, g.hi)
    assert np.array_equal(h.out, g.out)
    got = prune_blocks(store, env).to_pruned(h, env)
    assert _same(got, ref) and check_pruned_graph(got).ok


def test_without_the_boundary_exchange_the_result_is_wrong(monkeypatch):
    """Mutant: blocks never re-solved when a neighbour changes -> stale halos, survivors
    that are not in the fixed point; the checker catches it."""
    g, env = _di_case()
    ref = prune(g, env)
    assert _same(prune_blocked(g, env, (4, 4)), ref)
    monkeypatch.setattr(blocked, "_exchange", lambda *a, **k: set())
    bad = prune_blocked(g, env, (4, 4))
    assert not _same(bad, ref)
    assert bad.n_alive > ref.n_alive
    assert not check_pruned_graph(bad).ok


def test_rounds_and_solves_reported_and_max_rounds():
    g, env = _di_case()
    res = prune_blocks(GraphBlocks(g, (4, 4)), env)
    assert res.rounds >= 2 and res.solves >= 16
    with pytest.raises(RuntimeError, match="did not settle in 1 rounds"):
        prune_blocks(GraphBlocks(g, (4, 4)), env, max_rounds=1)


def test_bad_input_is_named(tmp_path):
    g, env, _ = _case(1)
    d = g.ndim
    with pytest.raises(ValueError, match="one count per grid axis"):
        block_layout(g.grid.shape, (1,) * (d + 1))
    with pytest.raises(ValueError, match=r"blocks\[0\] must be an integer in 1\.\."):
        block_layout(g.grid.shape, (0,) + (1,) * (d - 1))
    with pytest.raises(ValueError, match="envelope must"):
        prune_blocked(g, np.ones(g.n_vertices + 1, dtype=bool), (1,) * d)
    with pytest.raises(ValueError, match="max_rounds"):
        prune_blocks(GraphBlocks(g, (1,) * d), env, max_rounds=0)
    with pytest.raises(CorruptFileError, match="no manifest"):
        BlockStore(tmp_path)


def test_store_detects_a_modified_chunk_and_manifest(tmp_path):
    g, env = _di_case()
    write_block_store(tmp_path, g, (2, 2))
    chunk = tmp_path / "block1_hi.npy"
    raw = bytearray(chunk.read_bytes())
    raw[-1] ^= 1
    chunk.write_bytes(bytes(raw))
    store = BlockStore(tmp_path)
    store.arrays(0)  # untouched chunks read fine
    with pytest.raises(CorruptFileError, match="block1_hi.npy: chunk does not match"):
        store.arrays(1)
    man = tmp_path / "manifest.json"
    meta = json.loads(man.read_text())
    meta["dt"] = 0.5
    man.write_text(json.dumps(meta))
    with pytest.raises(CorruptFileError, match="manifest sha256 mismatch"):
        BlockStore(tmp_path)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=4, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_ray_equals_single_process(local_ray, tmp_path):
    """>= 4 workers on a local Ray: a store read by the workers and in-memory blocks give
    the single-process result bit for bit (levels, alive vertices, alive edges)."""
    assert local_ray.cluster_resources().get("CPU", 0) >= 4
    model, grid, env = _quad_case(10)
    g = generate_hypergraph(model, grid)
    single = prune_blocks(GraphBlocks(g, (2, 2, 1, 1)), env)
    write_block_store(tmp_path / "q", g, (2, 2, 1, 1))
    ray_disk = prune_blocks(BlockStore(tmp_path / "q"), env, ray=True)
    assert np.array_equal(ray_disk.level, single.level)
    assert np.array_equal(ray_disk.alive, single.alive)
    got = ray_disk.to_pruned(g, env)
    assert _same(got, prune(g, env)) and check_pruned_graph(got).ok
    for seed in (11, 12):  # blocks put in the object store
        rg, renv, blocks = _case(seed)
        got = prune_blocked(rg, renv, blocks, ray=True)
        assert _same(got, prune(rg, renv)) and check_pruned_graph(got).ok
    assert local_ray.is_initialized()  # a Ray the caller started is left running


def test_ray_generated_equals_single_process(local_ray, tmp_path):
    """>= 4 workers: tasks get the spec, the block id and the halo values and generate the
    block themselves; levels and alive bits equal the single-process run and ``prune``."""
    assert local_ray.cluster_resources().get("CPU", 0) >= 4
    model, grid, env = _quad_case(10)
    g = generate_hypergraph(model, grid)
    single = prune_blocks(GeneratedBlocks(model, grid, (3, 3, 1, 1)), env)
    ref = prune(g, env)
    for window, spill in ((None, None), (2, tmp_path)):
        src = GeneratedBlocks(model, grid, (3, 3, 1, 1), spill_dir=spill)
        got = prune_blocks(src, _speed, ray=True, window=window)
        assert src.generated == 0  # every block was generated by a task
        assert np.array_equal(got.level, single.level)
        assert np.array_equal(got.alive, single.alive)
        got = got.to_pruned(g, env)
        assert _same(got, ref) and check_pruned_graph(got).ok
    assert len(list(tmp_path.rglob("block*.npz"))) == 9  # spilled by the workers
    model_r, grid_r, env_r, blocks_r = _random_model_case(3)
    g_r = generate_hypergraph(model_r, grid_r)
    got = prune_blocks(GeneratedBlocks(model_r, grid_r, blocks_r), env_r, ray=True)
    assert _same(got.to_pruned(g_r, env_r), prune(g_r, env_r))
    assert local_ray.is_initialized()
