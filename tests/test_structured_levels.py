"""The bitplane fast path of the vertex classification (graphs.structured_levels) against
the general engine and the naive sweep: same capped levels, coefficients and decisions."""

from __future__ import annotations

import numpy as np
import pytest

from graph_cases import random_graph
from safe_explore.envs.cluttered_mav import ClutteredMAVEnv
from safe_explore.filters.shields.vertex_class import VertexClassConfig, VertexClassFilter
from safe_explore.geometry.grid import Grid
from safe_explore.graphs import Hypergraph
from safe_explore.graphs import structured_levels as sl
from safe_explore.graphs.classification import (
    VertexClassifier,
    coefficients_reference,
    levels_reference,
)
from safe_explore.graphs.structured_levels import ProductStructure


def structured_graph(rng: np.random.Generator, m: int, max_span: int = 3) -> Hypergraph:
    """A random graph translation invariant along its first ``m`` axes: a random profile
    (row and bit offsets spanning 1..``max_span`` cells, a velocity box, always-out edges)
    per inner cell and action."""
    nr = int(rng.integers(2, 7)) if m == 2 else 1
    nb = int(rng.integers(2, 9))
    vs = tuple(int(x) for x in rng.integers(1, 4, size=int(rng.integers(0, 3))))
    shape = ((nr,) if m == 2 else ()) + (nb,) + vs
    n_w = int(np.prod(vs)) if vs else 1
    n_a = int(rng.integers(1, 4))
    d = len(shape)
    grid = Grid(np.zeros(d), 1.0, shape)
    dr0 = rng.integers(-2, 1, size=(n_w, n_a))
    dr1 = dr0 + rng.integers(0, max_span, size=(n_w, n_a))
    db0 = rng.integers(-2, 1, size=(n_w, n_a))
    db1 = db0 + rng.integers(0, max_span, size=(n_w, n_a))
    vlo = np.zeros((n_w, n_a, len(vs)), dtype=np.int64)
    vhi = np.zeros_like(vlo)
    vout = rng.random((n_w, n_a)) < 0.1
    for k, n in enumerate(vs):
        c = rng.integers(0, n, size=(n_w, n_a))
        wd = rng.integers(0, 3, size=(n_w, n_a))
        vlo[..., k] = np.clip(c - wd // 2, 0, n - 1)
        vhi[..., k] = np.clip(c + (wd + 1) // 2, 0, n - 1)
    v_n = grid.n_cells
    top = np.asarray(shape) - 1
    lo = np.zeros((v_n, n_a, d), dtype=np.uint8)
    hi = np.zeros_like(lo)
    out = np.zeros((v_n, n_a), dtype=bool)
    for v in range(v_n):
        idx = np.unravel_index(v, shape)
        r, b = (idx[0] if m == 2 else 0), idx[m - 1]
        w = int(np.ravel_multi_index(idx[m:], vs)) if vs else 0
        for a in range(n_a):
            p0, p1 = r + dr0[w, a], r + dr1[w, a]
            q0, q1 = b + db0[w, a], b + db1[w, a]
            out[v, a] = vout[w, a] or p0 < 0 or p1 >= nr or q0 < 0 or q1 >= nb
            pl = ([p0] if m == 2 else []) + [q0] + list(vlo[w, a])
            ph = ([p1] if m == 2 else []) + [q1] + list(vhi[w, a])
            lo[v, a] = np.clip(pl, 0, top)
            hi[v, a] = np.clip(ph, 0, top)
    return Hypergraph(grid, n_a, lo, hi, out, 0.1, {})


def _capped(raw: np.ndarray, n_v: int, horizon: int) -> np.ndarray:
    return np.where(raw == n_v + 1, horizon, np.minimum(raw, horizon))


def _same_state(fast: VertexClassifier, slow: VertexClassifier, masks=None) -> None:
    g, L = fast.graph, fast.horizon
    assert fast.type_names == slow.type_names
    for name in fast.type_names:
        np.testing.assert_array_equal(fast.capped_levels(name), slow.capped_levels(name),
                                      err_msg=name)
        np.testing.assert_array_equal(fast.coefficients(name), slow.coefficients(name),
                                      err_msg=name)
        np.testing.assert_array_equal(fast.cells(name), slow.cells(name))
        if masks is not None:
            ref = levels_reference(g, masks[name])
            np.testing.assert_array_equal(fast.capped_levels(name), _capped(ref, g.n_vertices, L))
            np.testing.assert_allclose(fast.coefficients(name),
                                       coefficients_reference(g, ref, L))



def _seeds(total: int, default: int) -> list:
    """Seeds ``0..total-1``: the first ``default`` in the default suite, the rest slow
    (the suite's time budget; ``pytest -m slow`` runs them all)."""
    return [s if s < default else pytest.param(s, marks=pytest.mark.slow)
            for s in range(total)]

@pytest.mark.parametrize("seed", _seeds(40, 12))
def test_fast_path_equals_the_engine_and_the_naive_sweep(seed):
    """Random structured graphs, horizons 1-6: types added (fast path), grown, shrunk
    (rebuilt), merged (re-sweep from the fast path's state) and re-added: the capped levels
    and coefficients equal the general engine's and the naive sweep's at every step."""
    rng = np.random.default_rng(seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    assert ProductStructure.detect(g) is not None
    fast = VertexClassifier(g, L, capacity=1)
    slow = VertexClassifier(g, L, capacity=1, structured=False)
    assert fast._sweeper is not None and slow._sweeper is None
    np.testing.assert_array_equal(_capped(fast._base_values, g.n_vertices, L),
                                  _capped(slow._base_values, g.n_vertices, L))
    np.testing.assert_array_equal(fast._base_coef, slow._base_coef)
    masks = {}
    for j, kind in enumerate(("collision", "map", "speed", "collision")):
        masks[f"t{j}"] = rng.random(g.n_vertices) < rng.choice([0.02, 0.1, 0.3])
        for vc in (fast, slow):
            vc.add_type(f"t{j}", kind, masks[f"t{j}"])
    _same_state(fast, slow, masks)
    grown = masks["t0"] | (rng.random(g.n_vertices) < 0.1)
    masks["t1"] = masks["t1"] & (rng.random(g.n_vertices) < 0.5)
    masks["t0"] = grown | masks.pop("t2")
    for vc in (fast, slow):
        vc.extend_type("t0", grown)
        vc.set_type("t1", np.flatnonzero(masks["t1"]))
        vc.merge_types("t0", ["t2"])
        vc.add_type("t4", "collision")  # empty, then its cells: the filter's first sighting
        vc.set_type("t4", masks["t3"])
    masks["t4"] = masks["t3"]
    _same_state(fast, slow, masks)
    # the state the fast path leaves is a valid start for the re-sweep (growth after it)
    extra = rng.random(g.n_vertices) < 0.05
    for vc in (fast, slow):
        vc.extend_type("t4", extra)
    masks["t4"] = masks["t4"] | extra
    _same_state(fast, slow, masks)


def _kernel_sweepers(g: Hypergraph, L: int):
    st = ProductStructure.detect(g)
    fused = sl.StructuredSweeper(st, L, g.n_vertices)
    loop = sl.StructuredSweeper(st, L, g.n_vertices)
    loop.fused = None
    return fused, loop


def _state(g: Hypergraph, L: int):
    vc = VertexClassifier(g, L, capacity=1, structured=False)
    return [np.zeros_like(a) for a in (vc._base_values, vc._base_alive, vc._base_wit,
                                       vc._base_coef)]


@pytest.mark.parametrize("seed", _seeds(12, 6))
def test_fused_kernel_equals_the_loop_kernel(seed):
    """The fused sweep kernel (every span <= 3) leaves the same planes, the same extracted
    state and the same change counts as the general loop kernel: for the base and for
    random violation sets added to it."""
    rng = np.random.default_rng(100 + seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    fused, loop = _kernel_sweepers(g, L)
    assert fused.fused is not None
    out = []
    for sw in (fused, loop):
        base = _state(g, L)
        sw.build_base(*base)
        res = [base]
        for p in (0.02, 0.1, 0.3):
            ids = np.flatnonzero(np.random.default_rng(seed).random(g.n_vertices) < p)
            st = [a.copy() for a in base]
            n = sw.add_to_base(ids, *st)
            res.append(st + [np.array(n), sw.diff.copy()])
        out.append((res, sw.bd, sw.bh))
    (ra, bda, bha), (rb, bdb, bhb) = out
    np.testing.assert_array_equal(bda, bdb)
    np.testing.assert_array_equal(bha, bhb)
    for xa, xb in zip(ra, rb, strict=True):
        for a, b in zip(xa, xb, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("seed", _seeds(8, 4))
def test_wide_spans_use_the_loop_kernel_and_equal_the_naive_sweep(seed):
    """Offsets spanning up to 5 rows or bits: no fused terms; the loop kernel's capped
    levels and coefficients equal the general engine's and the naive sweep's."""
    rng = np.random.default_rng(200 + seed)
    g = structured_graph(rng, m=1 + seed % 2, max_span=5)
    while sl._fused_terms(ProductStructure.detect(g)) is not None:
        g = structured_graph(rng, m=1 + seed % 2, max_span=5)
    L = int(rng.integers(1, 6))
    fast = VertexClassifier(g, L, capacity=1)
    slow = VertexClassifier(g, L, capacity=1, structured=False)
    assert fast._sweeper is not None and fast._sweeper.fused is None
    masks = {}
    for j, kind in enumerate(("collision", "map")):
        masks[f"t{j}"] = rng.random(g.n_vertices) < 0.1
        for vc in (fast, slow):
            vc.add_type(f"t{j}", kind, masks[f"t{j}"])
    _same_state(fast, slow, masks)


@pytest.mark.parametrize("rebuild", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_growth_and_merge_on_either_path_equal_the_engine(monkeypatch, seed, rebuild):
    """Growths and merges after the fast path, forced through the rebuild from the base
    (the row extent of ``V_j ∪ new`` read from the member mask) or through the re-sweep:
    capped levels, coefficients and cells equal the general engine's and the naive
    sweep's after every step."""
    rng = np.random.default_rng(300 + seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    fast = VertexClassifier(g, L, capacity=1)
    slow = VertexClassifier(g, L, capacity=1, structured=False)
    seen = []
    orig = fast._sweeper.rebuild_pays

    def pays(n_new, rows):
        seen.append((int(np.min(rows)), int(np.max(rows))))
        orig(n_new, rows)
        return rebuild

    monkeypatch.setattr(fast._sweeper, "rebuild_pays", pays)
    masks = {"a": rng.random(g.n_vertices) < 0.05, "b": rng.random(g.n_vertices) < 0.05}
    for vc in (fast, slow):
        for n in ("a", "b"):
            vc.add_type(n, "collision")
            vc.set_type(n, masks[n])
    _same_state(fast, slow, masks)
    for _step in range(3):
        grow = rng.random(g.n_vertices) < 0.08
        masks["a"] = masks["a"] | grow
        for vc in (fast, slow):
            vc.set_type("a", np.flatnonzero(masks["a"]))
        _same_state(fast, slow, masks)
    masks["a"] = masks["a"] | masks.pop("b")
    for vc in (fast, slow):
        vc.merge_types("a", ["b"])
    _same_state(fast, slow, masks)
    rows = fast._sweeper.rows_of(np.flatnonzero(masks["a"]))
    if seen:  # the extent passed to the cost model is that of the cells after the step
        assert seen[-1] == (int(rows.min()), int(rows.max()))


def test_detection_needs_every_edge_to_fit_the_profile():
    rng = np.random.default_rng(5)
    g = structured_graph(rng, m=2)
    while ProductStructure.detect(g) is None or g.out.all():
        g = structured_graph(rng, m=2)
    s = ProductStructure.detect(g)
    assert s.m in (1, 2)
    v, a = map(int, np.argwhere(~g.out)[-1])
    bad_hi = g.hi.copy()
    k = g.ndim - 1
    bad_hi[v, a, k] = bad_hi[v, a, k] - 1 if bad_hi[v, a, k] > g.lo[v, a, k] else \
        bad_hi[v, a, k] + 1 if bad_hi[v, a, k] < g.grid.shape[k] - 1 else bad_hi[v, a, k]
    if not np.array_equal(bad_hi, g.hi):
        h = Hypergraph(g.grid, g.n_actions, g.lo, bad_hi, g.out, 0.1, {})
        assert ProductStructure._try(h, tuple(g.grid.shape), s.m) is None
    bad_out = g.out.copy()
    bad_out[v, a] = True
    h = Hypergraph(g.grid, g.n_actions, g.lo, g.hi, bad_out, 0.1, {})
    assert ProductStructure._try(h, tuple(g.grid.shape), s.m) is None
    # the classifier falls back to the general engine on graphs without the structure
    g2 = random_graph(np.random.default_rng(1), max_dim=3, p_out=0.1)
    if ProductStructure.detect(g2) is None:
        assert VertexClassifier(g2, 3)._sweeper is None


#: a coarse grid of the MAV (fast to build)
COARSE = dict(map_bounds=(0.0, 10.0, 0.0, 10.0), position_cell=0.5, velocity_cell=0.25,
              speed_limit=1.0, horizon=6)


@pytest.fixture(scope="module")
def env():
    return ClutteredMAVEnv(max_steps=120)


def _slow_filter(spec, cfg, graph, monkeypatch):
    with monkeypatch.context() as mp:
        mp.setattr(sl.ProductStructure, "detect", classmethod(lambda cls, g: None))
        f = VertexClassFilter(spec, cfg, graph=graph)
    assert f.classifier._sweeper is None
    return f


def test_the_mav_graph_is_structured(env):
    spec = env.safety_spec()
    f = VertexClassFilter(spec, VertexClassConfig(**COARSE))
    assert f.classifier._sweeper is not None and f.classifier._sweeper.s.m == 2


def _decide_alike(a, b, obs, rng, t: int) -> int:
    """One step of two filters on the same random ranking (the goal, safest and filter
    policies in turn): same action and mode, same ``σ`` and one-step levels; the action."""
    ranking = rng.permutation(a.n_actions)
    mode = ("goal", "safest", "filter")[t % 3]
    res = [f.decide(obs, ranking) if mode == "filter" else f.control(obs, mode)
           for f in (a, b)]
    assert res[0][0] == res[1][0]
    assert res[0][1].mode == res[1][1].mode
    np.testing.assert_array_equal(a.last_scores["sigma"], b.last_scores["sigma"])
    np.testing.assert_array_equal(a.last_scores["levels"], b.last_scores["levels"])
    return res[0][0]


@pytest.mark.parametrize("layout", [3, 7])
def test_filter_decisions_and_updates_equal_the_general_engine(env, monkeypatch, layout):
    """Along an episode with perception events (first sightings, growth, merges), the
    fast-path filter and the general-engine filter hold the same capped levels and
    coefficients after every update and take the same decisions."""
    spec = env.safety_spec()
    cfg = VertexClassConfig(**COARSE)
    fast = VertexClassFilter(spec, cfg)
    slow = _slow_filter(spec, cfg, fast.graph, monkeypatch)
    rng = np.random.default_rng(layout)
    obs, info = env.reset(seed=layout, options={"layout_seed": layout})
    for f in (fast, slow):
        f.reset(obs)
        f.set_goal(env.goal.center)
    n_updates = 0
    for t in range(120):
        for f in (fast, slow):
            f.observe(info["sensor_reading"])
        if len(fast.update_ms) > n_updates:
            n_updates = len(fast.update_ms)
            _same_state(fast.classifier, slow.classifier)
        obs, _, term, trunc, info = env.step(_decide_alike(fast, slow, obs, rng, t))
        if term or trunc:
            break
    assert n_updates >= 2, "the episode should have perception events"
    assert len(slow.update_ms) == n_updates


@pytest.mark.parametrize("seed", _seeds(10, 4))
def test_type_planes_growth_equals_the_rebuild_from_the_base(seed):
    """Growths swept on from a type's own planes (``sweep_type``, new cells' windows only,
    changed vertices written) leave, at every vertex, the same values, alive masks,
    witnesses and coefficients as the rebuild from the base (``add_to_base`` of all the
    cells), and capped levels equal to the naive sweep's: both kernels."""
    rng = np.random.default_rng(400 + seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    st = ProductStructure.detect(g)
    n_rows = st.n_rows
    for sw in _kernel_sweepers(g, L):
        base = _state(g, L)
        sw.build_base(*base)
        planes = sw.new_planes()
        cur = [a.copy() for a in base]
        mask = np.zeros(g.n_vertices, dtype=bool)
        for _step in range(5):
            new = rng.random(g.n_vertices) < rng.choice([0.005, 0.03, 0.1])
            if rng.random() < 0.5 and n_rows > 1:  # clustered in a few rows
                r0 = int(rng.integers(0, n_rows))
                rows = sw.rows_of(np.arange(g.n_vertices))
                new &= np.abs(rows - r0) <= int(rng.integers(0, 2))
            new &= ~mask
            sw.sweep_type(planes, np.flatnonzero(new), *cur)
            mask |= new
            ref = [a.copy() for a in base]
            sw.add_to_base(np.flatnonzero(mask), *ref)
            for a, b in zip(cur, ref, strict=True):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(_capped(cur[0], g.n_vertices, L),
                                          _capped(levels_reference(g, mask), g.n_vertices, L))


@pytest.mark.parametrize("seed", _seeds(10, 4))
def test_random_event_sequences_equal_the_engine_and_the_naive_sweep(monkeypatch, seed):
    """Random sequences of first sightings, growths (through the type's planes or the
    re-sweep, chosen at random; 1-3 plane buffers), shrinks, merges and removals: capped levels,
    coefficients and cells equal the general engine's and the naive sweep's after every
    event."""
    rng = np.random.default_rng(500 + seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    fast = VertexClassifier(g, L, capacity=1)
    fast.PLANE_BUFFERS = 1 + seed % 3  # types give up their planes to others
    slow = VertexClassifier(g, L, capacity=1, structured=False)
    monkeypatch.setattr(fast._sweeper, "rebuild_pays", lambda n, rows: bool(rng.random() < 0.7))
    masks: dict[str, np.ndarray] = {}
    k = 0
    for _event in range(20):
        op = rng.choice(["add", "grow", "grow", "grow", "shrink", "merge", "remove"])
        names = list(masks)
        if op == "add" or not names:
            name, k = f"o{k}", k + 1
            masks[name] = rng.random(g.n_vertices) < rng.choice([0.01, 0.05, 0.2])
            for vc in (fast, slow):
                vc.add_type(name, "collision")
                vc.set_type(name, masks[name])
        elif op == "grow":
            name = names[int(rng.integers(len(names)))]
            masks[name] = masks[name] | (rng.random(g.n_vertices) < rng.choice([0.002, 0.05]))
            for vc in (fast, slow):
                vc.set_type(name, np.flatnonzero(masks[name]))
        elif op == "shrink":
            name = names[int(rng.integers(len(names)))]
            masks[name] = masks[name] & (rng.random(g.n_vertices) < 0.7)
            for vc in (fast, slow):
                vc.set_type(name, np.flatnonzero(masks[name]))
        elif op == "merge" and len(names) > 1:
            keep, other = names[0], names[-1]
            masks[keep] = masks[keep] | masks.pop(other)
            for vc in (fast, slow):
                vc.merge_types(keep, [other])
        elif op == "remove":
            name = names[int(rng.integers(len(names)))]
            del masks[name]
            for vc in (fast, slow):
                vc.remove_type(name)
        _same_state(fast, slow, masks)


def _random_boxes(rng: np.random.Generator, shape, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random inclusive index boxes (some leave the grid)."""
    shape = np.asarray(shape)
    i0 = rng.integers(-1, shape, size=(n, shape.size))
    i1 = i0 + rng.integers(0, 3, size=(n, shape.size))
    return i0.astype(np.int64), i1.astype(np.int64)


@pytest.mark.parametrize("seed", _seeds(12, 4))
def test_lazy_states_equal_the_eager_ones_along_random_events(seed):
    """The lazy fast path (``LAZY``: a sweep leaves the changed vertices' states in the
    type's planes, readers write the cells they read) against the eager one (every state
    written at once), along random first sightings, growths (planes or re-sweep), shrinks,
    merges and removals: after every event, box and edge scores of random cells are equal
    (read before anything else is materialized), and at the end every stored value, alive
    mask, witness and coefficient is equal (with enough plane buffers that both take the
    same paths; with 1-3 buffers the capped levels and coefficients, which do not depend on
    the path, equal the naive sweep's)."""
    rng = np.random.default_rng(700 + seed)
    g = structured_graph(rng, m=1 + seed % 2)
    L = int(rng.integers(1, 7))
    few = seed % 2 == 1
    n_buf = 1 + seed % 3 if few else 64
    vcs = []
    for lazy in (True, False):
        vc = VertexClassifier(g, L, capacity=1)
        vc.PLANE_BUFFERS = n_buf
        vc.LAZY = lazy
        vcs.append(vc)
    lazy_vc, eager = vcs

    def pays(n, rows):  # the same path choice in both (a function of the event)
        return (7 * int(n) + int(rows[0]) + int(rows[-1])) % 10 < 7

    for vc in vcs:
        vc._sweeper.rebuild_pays = pays
    masks: dict[str, np.ndarray] = {}
    k = 0
    pending_reads = 0
    shape = tuple(g.grid.shape)
    for _event in range(20):
        op = rng.choice(["add", "add", "grow", "grow", "grow", "shrink", "merge", "remove"])
        names = list(masks)
        if op == "add" or not names:
            name, k = f"o{k}", k + 1
            masks[name] = rng.random(g.n_vertices) < rng.choice([0.01, 0.05, 0.2])
            for vc in vcs:
                vc.add_type(name, "collision")
                vc.set_type(name, masks[name])
        elif op == "grow":
            name = names[int(rng.integers(len(names)))]
            masks[name] = masks[name] | (rng.random(g.n_vertices) < rng.choice([0.002, 0.05]))
            for vc in vcs:
                vc.set_type(name, np.flatnonzero(masks[name]))
        elif op == "shrink":
            name = names[int(rng.integers(len(names)))]
            masks[name] = masks[name] & (rng.random(g.n_vertices) < 0.7)
            for vc in vcs:
                vc.set_type(name, np.flatnonzero(masks[name]))
        elif op == "merge" and len(names) > 1:
            keep, other = names[0], names[-1]
            masks[keep] = masks[keep] | masks.pop(other)
            for vc in vcs:
                vc.merge_types(keep, [other])
        elif op == "remove":
            name = names[int(rng.integers(len(names)))]
            del masks[name]
            for vc in vcs:
                vc.remove_type(name)
        assert not eager._lazy
        if not masks:
            continue
        pending_reads += bool(lazy_vc._lazy)
        inten = rng.random(len(masks)) + 0.1
        i0, i1 = _random_boxes(rng, shape, 6)
        for a, b in zip(lazy_vc.box_scores(i0, i1, inten), eager.box_scores(i0, i1, inten),
                        strict=True):
            np.testing.assert_array_equal(a, b)
        v = rng.integers(0, g.n_vertices, size=2)
        for a, b in zip(lazy_vc.edge_scores(v, inten), eager.edge_scores(v, inten),
                        strict=True):
            np.testing.assert_array_equal(a, b)
    assert pending_reads > 0, "the lazy classifier should have read pending states"
    lazy_vc.materialize()
    assert not lazy_vc._lazy
    for name in masks:
        ref = _capped(levels_reference(g, masks[name]), g.n_vertices, L)
        for vc in vcs:
            np.testing.assert_array_equal(vc.capped_levels(name), ref)
            np.testing.assert_allclose(vc.coefficients(name),
                                       coefficients_reference(g, levels_reference(
                                           g, masks[name]), L))
        if not few:  # the same paths: the same raw state
            s, t = lazy_vc._slot[name], eager._slot[name]
            for arr in ("_values", "_alive", "_wit", "_coef"):
                np.testing.assert_array_equal(getattr(lazy_vc, arr)[s],
                                              getattr(eager, arr)[t], err_msg=arr)


@pytest.mark.parametrize("layout", [3, 7])
def test_lazy_filter_decides_as_the_eager_one(env, layout):
    """Along an episode, a filter on the lazy fast path and one that writes every state at
    once take the same decisions with the same ``σ`` and one-step levels at every step, a
    decision right after a perception event included (nothing but the decision reads the
    classifier in between), and hold equal capped levels and coefficients at the end; also
    after ``action_mask``, which restores a deep copy of each filter (the copy's plane
    buffers must stay the ones its kernels read)."""
    spec = env.safety_spec()
    cfg = VertexClassConfig(**COARSE)
    lazy = VertexClassFilter(spec, cfg)
    eager = VertexClassFilter(spec, cfg, graph=lazy.graph)
    eager.classifier.LAZY = False
    assert lazy.classifier.LAZY
    rng = np.random.default_rng(layout)
    obs, info = env.reset(seed=layout, options={"layout_seed": layout})
    for f in (lazy, eager):
        f.reset(obs)
        f.set_goal(env.goal.center)
    pending = 0
    for t in range(120):
        for f in (lazy, eager):
            f.observe(info["sensor_reading"])
        pending += bool(lazy.classifier._lazy)
        if t % 7 == 3:  # probes every action, then restores a deep copy of the filter
            np.testing.assert_array_equal(lazy.action_mask(obs), eager.action_mask(obs))
        obs, _, term, trunc, info = env.step(_decide_alike(lazy, eager, obs, rng, t))
        if term or trunc:
            break
    assert pending > 0, "the lazy filter should have decided with pending states"
    assert lazy.classifier.type_names == eager.classifier.type_names
    for name in lazy.classifier.type_names:
        np.testing.assert_array_equal(lazy.classifier.capped_levels(name),
                                      eager.classifier.capped_levels(name))
        np.testing.assert_array_equal(lazy.classifier.coefficients(name),
                                      eager.classifier.coefficients(name))


def test_a_reused_slot_equals_a_fresh_one(env):
    """A slot reset to the base only where it may differ from it (``_dirty``: the rows a
    sweep wrote, the rows of the engine's changed vertices and their predecessors, the
    coefficients it refreshed) holds, for its next type, exactly the raw state a fresh
    classifier gives that type: after plane sweeps, engine re-sweeps and a removal."""
    spec = env.safety_spec()
    g = VertexClassFilter(spec, VertexClassConfig(**COARSE)).graph
    rng = np.random.default_rng(11)
    shape = g.grid.shape
    inner = int(np.prod(shape[2:]))
    per_row = shape[1] * inner

    def block(r0, r1, b0, b1):  # every velocity of the position cells of a block
        pos = (np.arange(r0, r1)[:, None] * shape[1] + np.arange(b0, b1)).reshape(-1)
        return (pos[:, None] * inner + np.arange(inner)).reshape(-1)

    used = VertexClassifier(g, 2, capacity=1)
    used.add_type("a", "collision", block(16, 18, 4, 6))
    for _ in range(6):  # small growths: the engine's re-sweep, few changed vertices
        used.extend_type("a", rng.integers(4 * per_row, 6 * per_row, size=3))
    assert not used._planes_ok[used._slot["a"]]
    lo, hi = used._dirty[used._slot["a"]]
    assert 0 < hi - lo < g.n_vertices  # (a partial reset is exercised)
    used.add_type("c", "collision", block(8, 10, 2, 5))  # a second slot, kept
    used.remove_type("a")
    cells = block(10, 13, 12, 16)
    used.add_type("b", "collision", cells)
    fresh = VertexClassifier(g, 2, capacity=1)
    fresh.add_type("b", "collision", cells)
    used.materialize()
    fresh.materialize()
    s, t = used._slot["b"], fresh._slot["b"]
    for arr in ("_values", "_alive", "_wit", "_coef"):
        np.testing.assert_array_equal(getattr(used, arr)[s], getattr(fresh, arr)[t],
                                      err_msg=arr)
