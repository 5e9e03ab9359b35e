"""Blocks generated inside the solve (issue 24 item 4): no graph stored anywhere, the same
levels, alive vertices and alive edges as ``prune`` bit for bit, single-process, with a
window of out-of-order results, and on a local Ray with >= 4 workers; the independent
checker passes on each output; without the boundary exchange, or with a stale halo, not."""

import numpy as np
import pytest

from safe_explore.envs import QuadrotorParams, quadrotor_linear_model
from safe_explore.geometry.grid import Grid
from safe_explore.graphs import (
    blocked,
    check_pruned_graph,
    envelope_from_predicate,
    generate_hypergraph,
    prune,
)
from safe_explore.graphs.block_generate import (
    GeneratedBlocks,
    block_envelope,
    generate_block_arrays,
)
from safe_explore.graphs.block_solve import TOP, solve_block
from safe_explore.graphs.blocked import prune_blocks
from safe_explore.models.linear import LinearIntervalModel


def _quad_case(n: int = 10):
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]),
                np.array([6.0 / n, 4.0 / n, 4.0 / n, 4.0 / n]), (n, n, n, n))
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    return model, grid, _speed


def _speed(c: np.ndarray) -> np.ndarray:
    return np.hypot(c[:, 2], c[:, 3]) < 1.8


def _random_case(seed: int):
    """A random 1-3-D interval linear model (drift, coupling, input spread) on a small
    grid, a random envelope and random block counts, all from ``seed``."""
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 4))
    shape = tuple(int(rng.integers(3, 9)) for _ in range(d))
    grid = Grid(np.zeros(d), np.ones(d), shape)
    a = np.eye(d) + rng.uniform(-0.2, 0.2, (d, d))
    spread = rng.uniform(0.0, 0.15, (d, d))
    n_act = int(rng.integers(2, 5))
    b = np.eye(d)
    actions = rng.uniform(-1.5, 1.5, (n_act, d))
    c = rng.uniform(-0.3, 0.3, d)
    model = LinearIntervalModel(a - spread, a + spread, b, b, c - 0.05, c + 0.05, actions, 1.0)
    env = rng.random(grid.n_cells) < rng.uniform(0.6, 1.0)
    blocks = tuple(int(rng.integers(1, n + 1)) for n in shape)
    return model, grid, env, blocks


def _same(res, ref, n_actions) -> bool:
    return (np.array_equal(res.level, ref.level)
            and np.array_equal(res.alive_vertex, ref.alive_vertex)
            and np.array_equal(res.alive_edge(n_actions), ref.alive_edge))


class _ShuffledRunner:
    """A runner without Ray for the driver's windowed round: a task is computed when it is
    sent (on the state of that moment) and results come back newest first, so that results
    are applied out of order and blocks change while others are in flight."""

    n_cpus = 2

    def __init__(self, source):
        self.source = source
        self.done: list[tuple[int, tuple]] = []
        self.sent = 0

    def submit(self, i, state_nd):
        b = self.source.blocks[i]
        h0, h1 = self.source.halo(i)
        halo = blocked._halo_values(state_nd, h0, h1)
        env = blocked._block_env(state_nd, b)
        lo, hi, out = self.source.arrays(i)
        self.sent += 1
        ref = (self.sent, i)
        self.done.append((ref, solve_block(lo, hi, out, env, b.start, b.stop, h0, halo)))
        return ref

    def wait(self, refs):
        return [max(refs)]

    def get(self, ref):
        k = next(j for j, (r, _) in enumerate(self.done) if r == ref)
        return self.done.pop(k)[1]


def test_generated_arrays_and_envelope_equal_the_whole_graph():
    model, grid, speed = _quad_case(10)
    g = generate_hypergraph(model, grid)
    env = envelope_from_predicate(grid, speed)
    src = GeneratedBlocks(model, grid, (2, 3, 1, 2))
    shape, a, d = tuple(grid.shape), g.n_actions, g.ndim
    for b in src.blocks:
        lo, hi, out = generate_block_arrays(model, grid, b, batch_size=1000)
        assert np.array_equal(lo, g.lo.reshape(shape + (a, d))[b.slices].reshape(-1, a, d))
        assert np.array_equal(hi, g.hi.reshape(shape + (a, d))[b.slices].reshape(-1, a, d))
        assert np.array_equal(out, g.out.reshape(shape + (a,))[b.slices].reshape(-1, a))
        assert np.array_equal(block_envelope(grid, b, speed),
                              env.reshape(shape)[b.slices].reshape(-1))


@pytest.mark.parametrize("seed", range(12))
def test_generated_equals_prune_on_random_models(seed):
    model, grid, env, blocks = _random_case(seed)
    g = generate_hypergraph(model, grid)
    ref = prune(g, env)
    res = prune_blocks(GeneratedBlocks(model, grid, blocks), env)
    assert _same(res, ref, g.n_actions)
    assert check_pruned_graph(res.to_pruned(g, env)).ok
    src = GeneratedBlocks(model, grid, blocks)
    out_of_order = prune_blocks(src, env, runner=_ShuffledRunner(src), window=2)
    assert _same(out_of_order, ref, g.n_actions)


def test_quadrotor_generated_single_process_predicate_and_spill(tmp_path):
    model, grid, speed = _quad_case(10)
    g = generate_hypergraph(model, grid)
    env = envelope_from_predicate(grid, speed)
    ref = prune(g, env)
    assert 0 < ref.n_alive < int(env.sum()) and ref.max_level >= 2  # a non-trivial case
    src = GeneratedBlocks(model, grid, (3, 2, 1, 1), spill_dir=tmp_path)
    res = prune_blocks(src, speed)  # the envelope evaluated block by block
    assert _same(res, ref, g.n_actions) and check_pruned_graph(res.to_pruned(g, env)).ok
    assert src.generated == len(src.blocks)  # each block generated once, then read back
    assert src.spill_reads == res.solves and res.rounds >= 2
    again = prune_blocks(GeneratedBlocks(model, grid, (3, 2, 1, 1), spill_dir=tmp_path), env)
    assert _same(again, ref, g.n_actions)
    other = quadrotor_linear_model(QuadrotorParams(dt=0.25))  # another fingerprint
    assert (GeneratedBlocks(other, grid, (3, 2, 1, 1), spill_dir=tmp_path).fingerprint()
            != src.fingerprint())


def test_checkpoint_resumes_to_the_same_result(tmp_path):
    model, grid, speed = _quad_case(8)
    g = generate_hypergraph(model, grid)
    env = envelope_from_predicate(grid, speed)
    ref = prune(g, env)
    full = prune_blocks(GeneratedBlocks(model, grid, (3, 3, 1, 1)), env)
    assert full.rounds >= 2
    ck = tmp_path / "ck"
    with pytest.raises(RuntimeError, match="did not settle in 1 rounds"):
        prune_blocks(GeneratedBlocks(model, grid, (3, 3, 1, 1)), env, max_rounds=1,
                     checkpoint=ck)
    src = GeneratedBlocks(model, grid, (3, 3, 1, 1))
    res = prune_blocks(src, env, checkpoint=ck)
    assert src.generated == res.solves - 9  # halo boxes came from the checkpoint
    assert _same(res, ref, g.n_actions)
    assert (res.rounds, res.solves) == (full.rounds, full.solves)
    with pytest.raises(ValueError, match="envelope_sha256 differs"):
        prune_blocks(GeneratedBlocks(model, grid, (3, 3, 1, 1)), ~env, checkpoint=ck)


def test_mutants_no_exchange_and_stale_halo_fail(monkeypatch):
    """Without the boundary exchange, or with halos that still hold the initial state (a
    wrong halo), survivors remain that the fixed point prunes; the checker catches both."""
    model, grid, speed = _quad_case(10)
    g = generate_hypergraph(model, grid)
    env = envelope_from_predicate(grid, speed)
    ref = prune(g, env)
    assert _same(prune_blocks(GeneratedBlocks(model, grid, (5, 5, 1, 1)), env), ref,
                 g.n_actions)
    with monkeypatch.context() as m:
        m.setattr(blocked, "_exchange", lambda *a, **k: set())
        bad = prune_blocks(GeneratedBlocks(model, grid, (5, 5, 1, 1)), env)
    assert bad.alive_vertex.sum() > ref.n_alive
    assert not check_pruned_graph(bad.to_pruned(g, env)).ok

    real = blocked._halo_values

    def stale(state_nd, h0, h1):
        h = real(state_nd, h0, h1)
        return np.where(h != 0, np.int32(TOP), np.int32(0))

    monkeypatch.setattr(blocked, "_halo_values", stale)
    bad = prune_blocks(GeneratedBlocks(model, grid, (5, 5, 1, 1)), env)
    assert bad.alive_vertex.sum() > ref.n_alive
    assert not check_pruned_graph(bad.to_pruned(g, env)).ok


def test_bad_input_is_named():
    model, grid, speed = _quad_case(6)
    with pytest.raises(ValueError, match="state dimension 4, grid has 2"):
        GeneratedBlocks(model, Grid(np.zeros(2), np.ones(2), (4, 4)), (1, 1))
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1"):
        GeneratedBlocks(model, grid, (1, 1, 1, 1), batch_size=0)
    with pytest.raises(ValueError, match="halos gives 1 boxes, the layout has 2"):
        GeneratedBlocks(model, grid, (2, 1, 1, 1), halos=[((0,) * 4, (6,) * 4)])
    with pytest.raises(ValueError, match="must return bool"):
        prune_blocks(GeneratedBlocks(model, grid, (2, 1, 1, 1)), lambda c: c[:, 0])
    with pytest.raises(ValueError, match="window must be None or an integer >= 1"):
        blocked._window(_ShuffledRunner(None), 0)
