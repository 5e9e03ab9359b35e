"""Graph safety metrics (dissertation Ch. 5): safe_explore.graphs.metrics."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from graph_cases import random_graph
from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import cell_bounds_1d, multi_index
from safe_explore.graphs import LEVEL_ALIVE, Hypergraph, prune
from safe_explore.graphs.metrics import (
    OperativeMetric,
    ProximityMetric,
    fatal_vertices,
    graph_metric,
    metric_cap,
    operative_from_scratch,
    proximity_from_scratch,
)
from safe_explore.graphs.pruning import build_reverse_index
from safe_explore.perception.knowledge_map import FATAL, FREE, KnowledgeMap

SCRATCH = {"operative": operative_from_scratch, "proximity": proximity_from_scratch}


def targets(g: Hypergraph, v: int, a: int) -> list[int]:
    """Explicit flat targets of hyperedge ``(v, a)`` (the cells of its index box)."""
    axes = [range(int(g.lo[v, a, k]), int(g.hi[v, a, k]) + 1) for k in range(g.ndim)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, g.ndim)
    return [int(np.ravel_multi_index(tuple(c), g.grid.shape)) for c in cells]


def brute_preds(g: Hypergraph) -> dict[int, set[int]]:
    """Explicit reverse successor lists; virtual node -1 = outside the grid."""
    preds: dict[int, set[int]] = {u: set() for u in range(-1, g.n_vertices)}
    for v in range(g.n_vertices):
        for a in range(g.n_actions):
            for w in ([-1] if g.out[v, a] else targets(g, v, a)):
                preds[w].add(v)
    return preds


def brute_proximity(g: Hypergraph, bad: np.ndarray, preds=None) -> np.ndarray:
    """Plain Python BFS on explicit reverse successor lists (:func:`brute_preds`)."""
    n = g.n_vertices
    if preds is None:
        preds = brute_preds(g)
    dist = {u: None for u in range(-1, n)}
    q = deque()
    dist[-1] = 0
    q.append(-1)
    for u in np.flatnonzero(bad):
        dist[int(u)] = 0
        q.append(int(u))
    while q:
        u = q.popleft()
        for v in preds[u]:
            if dist[v] is None:
                dist[v] = dist[u] + 1
                q.append(v)
    return np.array([metric_cap(g) if dist[v] is None else dist[v] for v in range(n)])


def brute_targets(g: Hypergraph) -> list[list[np.ndarray | None]]:
    """Explicit target arrays per edge (None: the image leaves the grid)."""
    return [[None if g.out[v, a] else np.array(targets(g, v, a)) for a in range(g.n_actions)]
            for v in range(g.n_vertices)]


def brute_operative(g: Hypergraph, ok: np.ndarray, tg) -> np.ndarray:
    """Synchronous sweeps of the definition (``prune`` semantics) on explicit targets;
    survivors get the cap. Independent of the level engine."""
    alive = ok.copy()
    level = np.where(ok, metric_cap(g), 0)
    k = 0
    while True:
        k += 1
        new = alive.copy()
        for v in np.flatnonzero(alive):
            if not any(t is not None and alive[t].all() for t in tg[v]):
                new[v] = False
        fell = alive & ~new
        if not fell.any():
            return level
        level[fell] = k
        alive = new


def brute_edge_safety(g: Hypergraph, values: np.ndarray, v: int) -> np.ndarray:
    return np.array([0 if g.out[v, a] else min(values[w] for w in targets(g, v, a))
                     for a in range(g.n_actions)])


def fatal_batches(rng, v: int, n: int = 4):
    """A perception sequence: batches of newly fatal vertex ids."""
    order = rng.permutation(v)
    cuts = np.sort(rng.integers(0, max(1, v // 2), size=n))
    start = 0
    for c in cuts:
        yield order[start:max(start, c)]
        start = max(start, c)


# --- (1) incremental == from scratch ------------------------------------------------------------
@pytest.mark.parametrize("kind", ["operative", "proximity"])
def test_incremental_equals_scratch_on_random_perception(kind):
    for seed in range(80):
        rng = np.random.default_rng(seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        m = graph_metric(g, env, kind)
        assert m.kind == kind
        for rnd in range(2):  # two episodes: the second one after reset()
            fatal = np.zeros(g.n_vertices, dtype=bool)
            for i, batch in enumerate(fatal_batches(rng, g.n_vertices)):
                old = m.values.copy()
                fatal[batch] = True
                # alternate the two update forms: new ids (some repeated) / cumulative mask
                n = (m.update(np.concatenate([batch, batch[:2]])) if (i + rnd) % 2 == 0
                     else m.update(fatal.copy()))
                want = SCRATCH[kind](g, env, fatal)
                np.testing.assert_array_equal(m.values, want, err_msg=f"seed {seed} batch {i}")
                assert n == int(np.count_nonzero(old != want))
                np.testing.assert_array_equal(m.fatal, fatal)
            m.reset()


# --- (1b) the layouts of the reverse index and the level engine --------------------------------
def layout_graph(rng, case: str) -> Hypergraph:
    """Random hypergraphs that exercise one layout each (see ``LAYOUT_CASES``)."""
    d = int(rng.integers(1, 5)) if case in ("a16", "plain") else int(rng.integers(1, 3))
    shape = [int(x) for x in rng.integers(2, 6, size=d)]
    n_a, max_w, local = int(rng.integers(1, 5)), 3, True
    if case == "a16":  # alive masks of 16 bits (the quadrotor's 9 actions)
        n_a = int(rng.integers(9, 17))
    elif case == "a70":  # two 64-bit words of alive actions
        n_a, d, shape = 70, 1, [int(rng.integers(3, 9))]
    elif case == "long":  # bitset rows of several words (last axis > 64 cells)
        shape[-1] = int(rng.integers(65, 140))
    elif case == "wide":  # images wider than 64 cells along the last axis: a word per cell
        shape[-1] = int(rng.integers(70, 120))
        max_w = 80
    elif case == "u16":  # uint16 index matrices
        d, shape, max_w = 1, [int(rng.integers(257, 400))], 6
    elif case in ("src", "wide64"):  # images anywhere (large source offsets)
        local = False
    grid = Grid(np.zeros(len(shape)), 1.0, tuple(shape))
    v, top = grid.n_cells, np.asarray(shape) - 1
    mi = np.stack(np.unravel_index(np.arange(v), shape), -1)[:, None, :]
    if local:
        c = mi + rng.integers(-2, 3, size=(v, n_a, len(shape)))
    else:
        c = rng.integers(0, np.asarray(shape), size=(v, n_a, len(shape)))
    w = rng.integers(0, max_w, size=(v, n_a, len(shape)))
    dt = np.uint16 if max(shape) > 256 else np.uint8
    lo = np.clip(c - w // 2, 0, top).astype(dt)
    hi = np.clip(c + (w + 1) // 2, 0, top).astype(dt)
    return Hypergraph(grid, n_a, lo, hi, rng.random((v, n_a)) < 0.05, 0.1, {})


LAYOUT_CASES = ("plain", "a16", "a70", "long", "wide", "u16", "src", "wide64")


def layout_index(g: Hypergraph, case: str):
    return build_reverse_index(g, pack_source=case != "src", word_bits=64 if case == "wide64"
                               else 32)


@pytest.mark.parametrize("case", LAYOUT_CASES)
def test_reverse_index_layouts_decode_every_in_grid_edge(case):
    rng = np.random.default_rng(7)
    g = layout_graph(rng, case)
    ix = layout_index(g, case)
    lay, d, strd = ix.layout, g.ndim, ix.strd
    got = []
    for c in range(g.n_vertices):
        for q in range(int(ix.offsets[c]), int(ix.offsets[c + 1])):
            w = int(ix.words[q])
            a = (w >> int(lay[5, 0])) & int(lay[5, 1])
            ext = tuple((w >> int(lay[0, k])) & int(lay[1, k]) for k in range(d))
            if lay[5, 2]:
                v = c + int(lay[4, 0]) + ((w >> int(lay[2, 0])) & int(lay[3, 0]))
            else:
                v = int(ix.src[q])
            got.append((v, a, c, ext))
    want = [(v, a, int(np.dot(g.lo[v, a].astype(np.int64), strd)),
             tuple(int(x) for x in g.hi[v, a].astype(np.int64) - g.lo[v, a]))
            for v in range(g.n_vertices) for a in range(g.n_actions) if not g.out[v, a]]
    assert sorted(got) == sorted(want)
    assert ix.words.dtype == (np.uint64 if case == "wide64" else np.uint32)
    assert (ix.src.size > 0) == (case == "src")
    if case == "long":
        assert ix.geom[3] > 1  # several words per bitset row
    if case == "wide":
        assert ix.geom[0] == g.ndim and ix.geom[1] == 1  # one word per cell


def _layout_seeds(case: str) -> int:
    return 6 if case in ("a70", "wide", "u16") else 12


@pytest.mark.parametrize("case", LAYOUT_CASES)
@pytest.mark.parametrize("kind", ["operative", "proximity"])
def test_incremental_equals_prune_and_bfs_on_every_layout(kind, case):
    """Every layout, against independent oracles (synchronous sweeps on explicit targets for
    the operative metric, a brute-force BFS for the proximity), after each batch of a
    perception sequence, a reset, a dropped fatal vertex and with one index shared by the
    metric and the from-scratch functions. The first half of the seeds; the slow twin
    below runs the other half."""
    _check_incremental(kind, case, range(_layout_seeds(case) // 2))


@pytest.mark.slow
@pytest.mark.parametrize("case", LAYOUT_CASES)
@pytest.mark.parametrize("kind", ["operative", "proximity"])
def test_incremental_equals_prune_and_bfs_on_every_layout_more_seeds(kind, case):
    """The other half of the seeds of the test above."""
    n = _layout_seeds(case)
    _check_incremental(kind, case, range(n // 2, n))


def _check_incremental(kind: str, case: str, seeds) -> None:
    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        g = layout_graph(rng, case)
        env = rng.random(g.n_vertices) < 0.9
        ix = layout_index(g, case)
        preds = brute_preds(g) if kind == "proximity" else None
        tg = brute_targets(g) if kind == "operative" else None

        def oracle(fatal, g=g, env=env, preds=preds, tg=tg):
            if kind == "operative":
                return brute_operative(g, env & ~fatal, tg)
            return brute_proximity(g, ~env | fatal, preds)

        m = graph_metric(g, env, kind, index=ix)
        np.testing.assert_array_equal(m.values, oracle(np.zeros(g.n_vertices, bool)))
        for rnd in range(2):
            fatal = np.zeros(g.n_vertices, dtype=bool)
            for i, batch in enumerate(fatal_batches(rng, g.n_vertices, n=5)):
                old = m.values.copy()
                fatal[batch] = True
                n = m.update(batch) if (i + rnd) % 2 == 0 else m.update(fatal.copy())
                want = oracle(fatal)
                np.testing.assert_array_equal(m.values, want, err_msg=f"{case} seed {seed} {i}")
                assert n == int(np.count_nonzero(old != want))
                np.testing.assert_array_equal(SCRATCH[kind](g, env, fatal, index=ix), want)
            if fatal.any():  # drop some fatal vertices: exact again
                fatal &= rng.random(g.n_vertices) < 0.5
                m.update(fatal.copy())
                np.testing.assert_array_equal(m.values, oracle(fatal))
            m.reset()
            np.testing.assert_array_equal(m.values, oracle(np.zeros(g.n_vertices, bool)))


def test_operative_survivors_lose_status_incrementally():
    """A ring of survivors (each vertex's only edge is the next one) falls apart when one
    ring vertex turns fatal; the levels count down the broken chain."""
    n = 12
    grid = Grid(np.zeros(1), 1.0, (n,))
    nxt = ((np.arange(n) + 1) % n).reshape(n, 1, 1).astype(np.uint8)
    g = Hypergraph(grid, 1, nxt, nxt.copy(), np.zeros((n, 1), bool), 0.1, {})
    m = OperativeMetric(g, np.ones(n, bool))
    assert (m.values == metric_cap(g)).all()
    assert m.update(np.array([5])) == n
    # 4 -> 5 (fatal): level 1; 3 -> 4: 2; ...; 6 -> 7 -> ... -> 4: the longest chain
    want = [(5 - v) % n for v in range(n)]
    np.testing.assert_array_equal(m.values, want)
    np.testing.assert_array_equal(m.values, operative_from_scratch(g, np.ones(n, bool),
                                                                   np.arange(n) == 5))


def test_metric_rejects_an_index_of_another_graph():
    rng = np.random.default_rng(3)
    g = random_graph(rng)
    g2 = random_graph(np.random.default_rng(4))
    while g2.n_vertices == g.n_vertices:
        g2 = random_graph(rng)
    env = np.ones(g.n_vertices, bool)
    with pytest.raises(ValueError, match="ReverseIndex of this graph"):
        graph_metric(g, env, "proximity", index=build_reverse_index(g2))
    with pytest.raises(ValueError, match="ReverseIndex of this graph"):
        operative_from_scratch(g, env, index="index")
    with pytest.raises(ValueError, match="word_bits"):
        build_reverse_index(g, word_bits=16)


def test_property_test_detects_a_missing_relaxation():
    """The comparison of test (1) has power: a proximity update that only zeroes the new
    fatal vertices (no BFS relaxation) differs from recomputation on some seed."""
    differs = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        broken = proximity_from_scratch(g, env)
        fatal = np.zeros(g.n_vertices, dtype=bool)
        for batch in fatal_batches(rng, g.n_vertices):
            fatal[batch] = True
            broken[batch] = 0
            differs += not np.array_equal(broken, proximity_from_scratch(g, env, fatal))
    assert differs > 0


def test_property_test_detects_a_missing_operative_resweep():
    """Same for the operative metric: zeroing the new fatal vertices without re-sweeping
    their predecessors differs from recomputation on some seed."""
    differs = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        broken = operative_from_scratch(g, env)
        fatal = np.zeros(g.n_vertices, dtype=bool)
        for batch in fatal_batches(rng, g.n_vertices):
            fatal[batch] = True
            broken[batch] = 0
            differs += not np.array_equal(broken, operative_from_scratch(g, env, fatal))
    assert differs > 0


def test_proximity_dropped_fatal_vertex_recomputes():
    rng = np.random.default_rng(7)
    g = random_graph(rng)
    env = np.ones(g.n_vertices, dtype=bool)
    m = ProximityMetric(g, env)
    f = rng.random(g.n_vertices) < 0.3
    m.update(f)
    f2 = f & (rng.random(g.n_vertices) < 0.5)
    m.update(f2)
    np.testing.assert_array_equal(m.values, proximity_from_scratch(g, env, f2))


# --- (2) from scratch == brute force / prune ---------------------------------------------------
def test_proximity_equals_brute_force_bfs():
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.8
        fatal = rng.random(g.n_vertices) < 0.1
        got = proximity_from_scratch(g, env, fatal)
        np.testing.assert_array_equal(got, brute_proximity(g, ~env | fatal))
        assert (got[~env | fatal] == 0).all()
        np.testing.assert_array_equal(ProximityMetric(g, env).values, brute_proximity(g, ~env))


def test_proximity_hand_example():
    # 1-D chain 0..4, action 0 moves right by one, the last cell's image leaves the grid
    grid = Grid(np.zeros(1), 1.0, (5,))
    lo = np.minimum(np.arange(5) + 1, 4).reshape(5, 1, 1).astype(np.uint8)
    out = (np.arange(5) == 4).reshape(5, 1)
    g = Hypergraph(grid, 1, lo, lo.copy(), out, 0.1, {})
    env = np.ones(5, dtype=bool)
    np.testing.assert_array_equal(proximity_from_scratch(g, env), [5, 4, 3, 2, 1])
    env[2] = False
    np.testing.assert_array_equal(proximity_from_scratch(g, env), [2, 1, 0, 2, 1])
    # a self-loop that never reaches B gets the cap V + 1
    g2 = Hypergraph(grid, 1, np.arange(5).reshape(5, 1, 1).astype(np.uint8),
                    np.arange(5).reshape(5, 1, 1).astype(np.uint8), np.zeros((5, 1), bool),
                    0.1, {})
    np.testing.assert_array_equal(proximity_from_scratch(g2, np.ones(5, bool)), [6] * 5)


def test_operative_equals_prune_levels():
    for seed in range(30):
        rng = np.random.default_rng(200 + seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.9
        fatal = rng.random(g.n_vertices) < 0.1
        level = prune(g, env & ~fatal).level
        got = operative_from_scratch(g, env, fatal)
        cap = metric_cap(g)
        np.testing.assert_array_equal(got, np.where(level == LEVEL_ALIVE, cap, level))
        np.testing.assert_array_equal(got, brute_operative(g, env & ~fatal, brute_targets(g)))
        assert level.max() < cap
        np.testing.assert_array_equal(OperativeMetric(g, env).values,
                                      operative_from_scratch(g, env))


# --- (3) edge safety ------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["operative", "proximity"])
def test_edge_safety_equals_brute_min(kind):
    for seed in range(20):
        rng = np.random.default_rng(300 + seed)
        g = random_graph(rng)
        env = rng.random(g.n_vertices) < 0.85
        m = graph_metric(g, env, kind)
        m.update(rng.random(g.n_vertices) < 0.1)
        vals = m.values
        want = np.stack([brute_edge_safety(g, vals, v) for v in range(g.n_vertices)])
        np.testing.assert_array_equal(m.edge_safety(np.arange(g.n_vertices)), want)
        v = int(rng.integers(g.n_vertices))
        one = m.edge_safety(v)
        assert one.shape == (g.n_actions,)
        np.testing.assert_array_equal(one, want[v])
        assert m.edge_safety(np.array([], dtype=np.int64)).shape == (0, g.n_actions)


# --- (4) reset ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["operative", "proximity"])
def test_reset_restores_initial_values(kind):
    rng = np.random.default_rng(11)
    g = random_graph(rng)
    while g.n_vertices < 20:
        g = random_graph(rng)
    env = rng.random(g.n_vertices) < 0.9
    m = graph_metric(g, env, kind)
    init = m.values.copy()
    m.update(rng.random(g.n_vertices) < 0.3)
    m.reset()
    np.testing.assert_array_equal(m.values, init)
    assert not m.fatal.any()
    f = rng.random(g.n_vertices) < 0.2
    m.update(f)  # the incremental state after reset is consistent too
    np.testing.assert_array_equal(m.values, SCRATCH[kind](g, env, f))
    with pytest.raises(ValueError):
        m.values[0] = 3  # read-only view


# --- (5) bad inputs -------------------------------------------------------------------------------
def test_bad_inputs_are_named():
    rng = np.random.default_rng(1)
    g = random_graph(rng)
    env = np.ones(g.n_vertices, dtype=bool)
    with pytest.raises(ValueError, match="Hypergraph"):
        OperativeMetric("graph", env)
    with pytest.raises(ValueError, match="Hypergraph"):
        graph_metric(object(), env, "proximity")
    with pytest.raises(ValueError, match="unknown metric kind 'margin'"):
        graph_metric(g, env, "margin")
    with pytest.raises(ValueError, match="envelope must have shape"):
        ProximityMetric(g, np.ones(g.n_vertices + 1, dtype=bool))
    with pytest.raises(ValueError, match="envelope must be a boolean"):
        ProximityMetric(g, np.ones(g.n_vertices))
    m = ProximityMetric(g, env)
    with pytest.raises(ValueError, match="fatal mask must have shape"):
        m.update(np.zeros(g.n_vertices + 2, dtype=bool))
    with pytest.raises(ValueError, match="fatal vertex ids outside"):
        m.update(np.array([g.n_vertices]))
    with pytest.raises(ValueError, match="fatal must be a boolean mask or integer"):
        m.update(np.array([0.5]))
    with pytest.raises(ValueError, match="vertex ids outside"):
        m.edge_safety(-1)
    with pytest.raises(ValueError, match="vertices must be integer"):
        m.edge_safety(np.array([1.0]))
    km = KnowledgeMap(Grid(np.zeros(1), 1.0, (3,)))
    with pytest.raises(ValueError, match="Hypergraph"):
        fatal_vertices(3, km, (0,))
    with pytest.raises(ValueError, match="KnowledgeMap"):
        fatal_vertices(g, np.zeros(3), (0,))
    with pytest.raises(ValueError, match="one graph axis per map axis"):
        fatal_vertices(g, km, (0, 0))
    with pytest.raises(ValueError, match="distinct graph axes"):
        fatal_vertices(g, km, (g.ndim,))
    # a grid-shaped mask is accepted
    m.update(np.zeros(g.grid.shape, dtype=bool))


# --- (6) fatal_vertices ---------------------------------------------------------------------------
def _brute_fatal(grid: Grid, km: KnowledgeMap, dims) -> np.ndarray:
    """Closed-box intersection of each vertex cell's projection with each FATAL map cell."""
    mg = km.grid
    fat = np.argwhere(km.status == FATAL)
    out = np.zeros(grid.n_cells, dtype=bool)
    for v in range(grid.n_cells):
        mi = multi_index(grid, v)
        for cell in fat:
            hit = True
            for j, k in enumerate(dims):
                a, b = cell_bounds_1d(grid, k, mi[k])
                c, e = cell_bounds_1d(mg, j, cell[j])
                if b < c or e < a:
                    hit = False
                    break
            if hit:
                out[v] = True
                break
    return out


def test_fatal_vertices_sound_with_different_cell_sizes():
    # graph: 3-D (x, vx, z) with 0.5 m cells; map: (z, x) with 0.3 m cells, shifted origin
    grid = Grid(np.array([0.0, -1.0, 0.0]), np.array([0.5, 0.25, 0.5]), (6, 3, 5))
    km = KnowledgeMap(Grid(np.array([-0.2, 0.1]), 0.3, (9, 12)))
    rng = np.random.default_rng(5)
    km.status[...] = rng.choice([0, FREE, FATAL], size=km.grid.shape, p=[0.3, 0.6, 0.1])
    dims = (2, 0)  # map axis 0 = graph axis 2 (z), map axis 1 = graph axis 0 (x)
    g = Hypergraph(grid, 1, np.zeros((grid.n_cells, 1, 3), np.uint8),
                   np.zeros((grid.n_cells, 1, 3), np.uint8), np.zeros((grid.n_cells, 1), bool),
                   0.1, {})
    got = fatal_vertices(g, km, dims)
    want = _brute_fatal(grid, km, dims)
    assert want.any() and not want.all()
    assert (got >= want).all()  # sound: every touching vertex is marked
    np.testing.assert_array_equal(got, want)  # and nothing else on this generic example
    # constant along the unperceived axis (vx)
    g3 = got.reshape(grid.shape)
    assert (g3 == g3[:, :1, :]).all()
    np.testing.assert_array_equal(fatal_vertices(grid, km, dims), got)


def test_fatal_vertices_shared_face_and_outside_map():
    # 1-D: graph cells [0,1],[1,2],[2,3],[3,4]; map cells of 0.5 over [1.0, 2.0]
    grid = Grid(np.zeros(1), 1.0, (4,))
    km = KnowledgeMap(Grid(np.array([1.0]), 0.5, (2,)))
    km.status[1] = FATAL  # [1.5, 2.0]: touches graph cells 1 and (by its face at 2.0) 2
    np.testing.assert_array_equal(fatal_vertices(grid, km, (0,)), [False, True, True, False])
    km.status[:] = FREE  # unknown/free map cells and space outside the map are not fatal
    assert not fatal_vertices(grid, km, (0,)).any()
