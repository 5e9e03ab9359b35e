"""The compact graph path (graphs/compact.py): implicit edges, the residual reverse index and
its sweep give exactly what the look-up matrices and ``prune`` give."""

from dataclasses import replace

import numpy as np
import pytest

from safe_explore.envs import QuadrotorParams, quadrotor_interval_model, quadrotor_linear_model
from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import cell_centers
from safe_explore.graphs import (
    check_pruned_graph,
    double_integrator_model,
    envelope_from_predicate,
    generate_hypergraph,
    prune,
)
from safe_explore.graphs.compact import (
    build_compact_index,
    compact_hypergraph,
    prune_compact,
)
from safe_explore.models.linear import LinearIntervalModel


def random_system(rng: np.random.Generator, d: int) -> LinearIntervalModel:
    """A stable interval system of dimension ``d`` with 1-5 actions."""
    m = rng.normal(size=(d, d))
    m *= rng.uniform(0.5, 1.0) / max(abs(np.linalg.eigvals(m)))
    r = 0.02 * np.abs(m) + 1e-3
    n_u = int(rng.integers(1, 3))
    b = rng.normal(size=(d, n_u))
    acts = rng.uniform(-1, 1, size=(int(rng.integers(1, 6)), n_u))
    return LinearIntervalModel(m - r, m + r, b - 0.01, b + 0.01, -0.02 * np.ones(d),
                               0.01 * np.ones(d), acts, 0.1)


def random_case(seed: int):
    """(model, grid, envelope): 1-4-D grids with negative and positive coordinates."""
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 5))
    shape = tuple(int(x) for x in rng.integers(3, 9 if d < 4 else 6, size=d))
    h = rng.uniform(0.15, 0.4, size=d)
    grid = Grid(-0.5 * h * np.asarray(shape) + rng.uniform(-0.2, 0.2, size=d), h, shape)
    env = rng.random(grid.n_cells) < rng.uniform(0.6, 1.0)
    return random_system(rng, d), grid, env


def quad_grid() -> Grid:
    return Grid(np.array([-0.75, -0.8, -2.5, -2.5]), np.array([0.75, 0.8, 0.5, 0.5]),
                (10, 7, 10, 10))


def room_grid(n: int = 10) -> Grid:
    """The benchmark's room: 6 m x 4 m, speeds in [-2, 2] m/s, ``n`` cells per axis."""
    return Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.array([6.0, 4.0, 4.0, 4.0]) / n, (n,) * 4)


def assert_same(cp, p) -> None:
    assert np.array_equal(cp.level, p.level)
    assert np.array_equal(cp.alive_vertex, p.alive_vertex)
    assert np.array_equal(cp.alive_edge, p.alive_edge)
    assert cp.n_alive == p.n_alive and cp.max_level == p.max_level


@pytest.mark.parametrize("system", ["quadrotor", "double_integrator", "random"])
def test_compact_edges_equal_the_lookup_matrices(system):
    if system == "quadrotor":
        model, grid = quadrotor_linear_model(QuadrotorParams(dt=0.3)), quad_grid()
    elif system == "double_integrator":
        model = double_integrator_model(0.137, u_max=1.3, n_actions=7, disturbance=1e-3)
        grid = Grid(np.array([-1.1, -1.7]), np.array([2.2 / 37, 3.4 / 41]), (37, 41))
    else:
        model = random_system(np.random.default_rng(3), 3)
        grid = Grid(np.array([-1.3, -0.9, -1.05]), np.array([0.31, 0.23, 0.27]), (9, 8, 8))
    g = generate_hypergraph(model, grid)
    cg = compact_hypergraph(model, grid)
    assert cg.nbytes < 64 * max(grid.shape) * grid.ndim ** 2  # tables only
    m = cg.materialize()
    for name in ("lo", "hi", "out"):
        assert np.array_equal(getattr(m, name), getattr(g, name)), name
    cells = np.array([0, 5, grid.n_cells - 1])
    lo, hi, out = cg.edges(cells)
    assert np.array_equal(lo, g.lo[cells]) and np.array_equal(hi, g.hi[cells])
    assert np.array_equal(out, g.out[cells])
    assert g.out.any() and not g.out.all()


def test_compact_prune_equals_prune_on_random_systems():
    """Property test: 40 seeded random systems, grids and envelopes (1-4-D, 1-5 actions)."""
    words = set()
    for seed in range(40):
        model, grid, env = random_case(seed)
        g = generate_hypergraph(model, grid)
        p = prune(g, env)
        cg = compact_hypergraph(model, grid)
        index = build_compact_index(cg)
        words.add(index.words.dtype.name)
        cp = prune_compact(cg, env, index=index)
        assert_same(cp, p)
        rep = check_pruned_graph(cp.to_pruned())
        assert rep.ok, (seed, rep)
        assert_same(prune_compact(cg, env, index=index), p)  # an index is reusable
        # the extents stored in the words are the ones the model gives: recomputing them
        # at scan time (xcode = 0) prunes the same
        assert index.xcode > 0
        assert_same(prune_compact(cg, env, index=replace(index, xcode=0)), p)
    assert "uint16" in words


@pytest.mark.parametrize("system", ["quadrotor", "random"])
def test_compact_index_buckets_every_in_grid_edge_by_its_lowest_corner(system):
    """The row-wise build against the look-up matrices: every in-grid edge ``(v, a)`` is
    one word in the bucket of its lowest image corner, its source decoded from the residual
    and its stored extents ``hi - lo``; in-grid masks = not ``out``."""
    if system == "quadrotor":
        model, grid = quadrotor_linear_model(QuadrotorParams(dt=0.3)), quad_grid()
    else:
        model = random_system(np.random.default_rng(5), 3)
        grid = Grid(np.array([-1.3, -0.9, -1.05]), np.array([0.31, 0.23, 0.27]), (9, 8, 7))
    g = generate_hypergraph(model, grid)
    index = build_compact_index(compact_hypergraph(model, grid))
    inside = ~g.out
    corner = np.ravel_multi_index(tuple(g.lo[inside].astype(np.int64).T), grid.shape)
    assert np.array_equal(np.diff(index.offsets.astype(np.int64)),
                          np.bincount(corner, minlength=grid.n_cells))
    bits = (inside * (1 << np.arange(g.n_actions))).sum(axis=1)
    assert np.array_equal(index.inmask[:, 0], bits)
    ext = (g.hi[inside].astype(np.int64) - g.lo[inside]).astype(np.int64)
    src, act = np.nonzero(inside)
    assert index.xcode > 0
    d = grid.ndim
    w = index.words.astype(np.int64)

    def digit(w, place, code, q):
        return (w // place[q]) % ((code // place[q]) if q == 0 else place[q - 1] // place[q])

    stored = np.stack([digit(w, index.xrad, index.xcode, q) + index.xmin[q]
                       for q in range(d)], axis=1)
    # the source from its residual, with the sweep's predictor (same float operations)
    bucket = np.repeat(np.arange(grid.n_cells), np.diff(index.offsets.astype(np.int64)))
    cmu = np.stack(np.unravel_index(bucket, grid.shape), axis=1)
    a = w // index.rcode
    vmu = np.empty_like(cmu)
    for q in range(d):
        t = np.zeros(w.size)
        for j in range(d):
            if index.minv[q, j] != 0.0:
                t = t + index.minv[q, j] * cmu[:, j].astype(float)
        vmu[:, q] = (np.floor(t + index.bpred[a, q] + 0.5).astype(np.int64)
                     + digit(w, index.rad, index.rcode, q) + index.rmin[q])
    v = np.ravel_multi_index(tuple(vmu.T), grid.shape)
    # the same (corner, source, action, extents) tuples, whatever the order inside a bucket
    mine = np.column_stack([bucket, v, a, stored])
    theirs = np.column_stack([corner, src, act, ext])
    assert np.array_equal(mine[np.lexsort(mine.T[::-1])], theirs[np.lexsort(theirs.T[::-1])])


def test_compact_prune_quadrotor_graph_and_levels_beyond_uint8():
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = room_grid()
    env = envelope_from_predicate(grid, lambda c: np.hypot(c[:, 2], c[:, 3]) < 1.8)
    p = prune(generate_hypergraph(model, grid), env)
    cp = prune_compact(compact_hypergraph(model, grid), env)
    assert_same(cp, p)
    assert cp.codes.dtype == np.uint8 and 0 < p.n_alive < env.sum()
    assert cp.nbytes == grid.n_cells * (1 + 1 + 2)  # envelope, uint8 levels, 9-bit mask
    # a drift of one cell per step: a chain of ~600 levels, beyond uint8's 254
    n = 700
    h = 0.01
    drift = LinearIntervalModel(np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)),
                                np.zeros((1, 1)), np.array([h]), np.array([h]),
                                np.zeros((1, 1)), 1.0)
    grid1 = Grid(np.zeros(1), np.array([h]), (n,))
    env1 = np.ones(n, dtype=bool)
    p1 = prune(generate_hypergraph(drift, grid1), env1)
    cp1 = prune_compact(compact_hypergraph(drift, grid1), env1)
    assert p1.max_level > 300
    assert cp1.codes.dtype == np.uint16  # uint8 overflowed and the sweep was repeated
    assert_same(cp1, p1)
    assert_same(prune_compact(compact_hypergraph(drift, grid1), env1, level_dtype=np.int32), p1)


def test_mutants_of_the_compact_sweep_fail_the_checker():
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = room_grid()
    env = envelope_from_predicate(grid, lambda c: np.hypot(c[:, 2], c[:, 3]) < 1.8)
    cg = compact_hypergraph(model, grid)
    g = cg.materialize()
    assert check_pruned_graph(prune_compact(cg, env).to_pruned(g)).ok
    # safety check removed: no edge is ever killed, unsafe vertices survive
    unsafe = prune_compact(cg, env, _mutant=2).to_pruned(g)
    rep = check_pruned_graph(unsafe)
    assert not rep.ok
    assert unsafe.n_alive > prune(g, env).n_alive
    # frontier test removed: over-pruned, the fixed-point check fails
    over = prune_compact(cg, env, _mutant=1).to_pruned(g)
    assert not check_pruned_graph(over).ok
    # stored extents dropped (every image its lowest corner): edges into dead cells survive
    small = prune_compact(cg, env, _mutant=3).to_pruned(g)
    assert not check_pruned_graph(small).ok
    assert small.n_alive > prune(g, env).n_alive


def test_compact_bad_input_is_named():
    grid = quad_grid()
    with pytest.raises(ValueError, match="LinearIntervalModel"):
        compact_hypergraph(quadrotor_interval_model(QuadrotorParams()), grid)
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    with pytest.raises(ValueError, match="state dimension"):
        compact_hypergraph(model, Grid(np.zeros(3), 1.0, (2, 2, 2)))
    with pytest.raises(ValueError, match="verify_cells"):
        compact_hypergraph(model, grid, verify_cells=-1)
    cg = compact_hypergraph(model, grid)
    with pytest.raises(ValueError, match="envelope must have shape"):
        prune_compact(cg, np.ones(5, bool))
    with pytest.raises(ValueError, match="boolean"):
        prune_compact(cg, np.ones(grid.n_cells))
    with pytest.raises(ValueError, match="CompactHypergraph"):
        prune_compact(generate_hypergraph(model, grid), np.ones(grid.n_cells, bool))
    other = compact_hypergraph(model, Grid(grid.origin, grid.cell_size, (3, 3, 3, 3)))
    with pytest.raises(ValueError, match="CompactIndex of this graph"):
        prune_compact(cg, np.ones(grid.n_cells, bool), index=build_compact_index(other))
    with pytest.raises(ValueError, match="level_dtype"):
        prune_compact(cg, np.ones(grid.n_cells, bool), level_dtype=np.float32)
    with pytest.raises(ValueError, match="cells must lie"):
        cg.edges([grid.n_cells])
    with pytest.raises(ValueError, match="CompactHypergraph"):
        build_compact_index(generate_hypergraph(model, grid))


def test_chunked_envelope_predicate_is_the_same_mask():
    grid = Grid(np.array([-0.3, 0.1, -2.0]), np.array([0.13, 0.07, 0.4]), (7, 5, 9))
    seen = []

    def fn(c):
        seen.append(c)
        return np.sin(c[:, 0] * c[:, 1] * 37 + c[:, 2]) > 0

    whole = envelope_from_predicate(grid, fn)
    seen.clear()
    chunked = envelope_from_predicate(grid, fn, chunk=17)
    assert np.array_equal(whole, chunked) and 0 < whole.sum() < grid.n_cells
    assert len(seen) == -(-grid.n_cells // 17) and max(len(c) for c in seen) == 17
    assert np.array_equal(np.concatenate(seen), cell_centers(grid))  # the same floats
    with pytest.raises(ValueError, match="chunk"):
        envelope_from_predicate(grid, fn, chunk=0)
    with pytest.raises(ValueError, match=r"shape \(17,\)"):
        envelope_from_predicate(grid, lambda c: np.ones(3, bool), chunk=17)


def decoupled_6d(dt: float = 0.3) -> LinearIntervalModel:
    """Three decoupled double integrators (the benchmark's 6-D case, 7 actions)."""
    a_lo, a_hi = np.eye(6), np.eye(6)
    for k in range(3):
        a_lo[k, 3 + k], a_hi[k, 3 + k] = dt * (1 - 0.1 * dt), dt
        a_lo[3 + k, 3 + k], a_hi[3 + k, 3 + k] = 1 - 0.1 * dt, 1.0
    b = np.zeros((6, 3))
    for k in range(3):
        b[k, k], b[3 + k, k] = 0.5 * dt * dt, dt
    w = 0.05 * np.array([0.5 * dt * dt] * 3 + [dt] * 3)
    return LinearIntervalModel(a_lo, a_hi, b, b, -w, w,
                               np.vstack([np.zeros(3), np.eye(3), -np.eye(3)]), dt)


def block_system(seed: int, coupling: float = 0.0) -> LinearIntervalModel:
    """A random 4-D system of two 2-D blocks (axes 0, 2 and 1, 3), coupled by
    ``coupling`` in ``A[2, 1]``."""
    rng = np.random.default_rng(seed)
    m = np.zeros((4, 4))
    for ax in ((0, 2), (1, 3)):
        blk = rng.normal(size=(2, 2))
        m[np.ix_(ax, ax)] = blk * rng.uniform(0.5, 1.0) / max(abs(np.linalg.eigvals(blk)))
    m[2, 1] = coupling
    r = 0.02 * np.abs(m)
    b = rng.normal(size=(4, 2))
    acts = rng.uniform(-1, 1, size=(int(rng.integers(2, 6)), 2))
    return LinearIntervalModel(m - r, m + r, b - 0.01, b + 0.01, -0.02 * np.ones(4),
                               0.01 * np.ones(4), acts, 0.1)


def assert_same_index(a, b) -> None:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        else:
            assert x == y, name


@pytest.mark.parametrize("system", ["6d", "quadrotor", "blocks"])
def test_block_build_is_the_row_build_byte_for_byte(system):
    """A block-separable model's index from the per-block tables equals the row build's
    (offsets, words, masks and layout), and prunes as ``prune``."""
    if system == "6d":
        model = decoupled_6d()
        grid = Grid(np.array([0.0, 0.0, 0.0, -2.0, -2.0, -2.0]),
                    np.array([1.0, 0.75, 1.2, 0.5, 0.8, 0.6]), (6, 8, 5, 8, 5, 7))
    elif system == "quadrotor":
        model, grid = quadrotor_linear_model(QuadrotorParams(dt=0.3)), room_grid(13)
    else:
        model = block_system(11)
        grid = Grid(np.array([-1.1, -0.9, -1.3, -1.0]), np.array([0.17, 0.15, 0.2, 0.16]),
                    (13, 12, 13, 12))
    cg = compact_hypergraph(model, grid)
    blocks = build_compact_index(cg, _path="blocks")
    rows = build_compact_index(cg, _path="rows")
    assert_same_index(blocks, rows)
    assert_same_index(build_compact_index(cg), rows)
    env = np.random.default_rng(7).random(grid.n_cells) < 0.9
    assert_same(prune_compact(cg, env, index=blocks), prune(generate_hypergraph(model, grid), env))


def test_coupled_axes_are_not_taken_for_separable():
    """A coupling that changes the sums (1e-9, or a dense system) keeps the row build."""
    grid = Grid(np.array([-1.1, -0.9, -1.3, -1.0]), np.array([0.17, 0.15, 0.2, 0.16]),
                (13, 12, 13, 12))
    build_compact_index(compact_hypergraph(block_system(11), grid), _path="blocks")
    for model in (block_system(11, coupling=1e-9), random_system(np.random.default_rng(3), 4)):
        cg = compact_hypergraph(model, grid)
        with pytest.raises(ValueError, match="not block-separable"):
            build_compact_index(cg, _path="blocks")
        assert_same_index(build_compact_index(cg), build_compact_index(cg, _path="rows"))
    with pytest.raises(ValueError, match="_path"):
        build_compact_index(cg, _path="fast")


def test_mutant_block_split_of_a_coupled_model_gives_a_wrong_index(monkeypatch):
    """Mutant: the dependence test removed (a model coupled by 0.05 split into its blocks
    anyway): the tables miss the coupling and the index is not the model's, so the
    separability test is what keeps the block build exact."""
    import safe_explore.graphs.compact as compact

    grid = Grid(np.array([-1.1, -0.9, -1.3, -1.0]), np.array([0.17, 0.15, 0.2, 0.16]),
                (13, 12, 13, 12))
    cg = compact_hypergraph(block_system(11, coupling=0.05), grid)
    rows = build_compact_index(cg, _path="rows")
    assert compact._axis_blocks(cg, rows.minv) is None
    monkeypatch.setattr(compact, "_axis_blocks",
                        lambda g, minv: [np.array([0, 2]), np.array([1, 3])])
    bad = build_compact_index(cg, _path="blocks")
    assert not (np.array_equal(bad.offsets, rows.offsets)
                and np.array_equal(bad.words, rows.words))
