"""The F-16 graph on a projection of the state: structure, soundness, domain, filter."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.f16_model import (
    ERR,
    F16Params,
    V,
    f16_linear_model,
    f16_true_step,
    load_identified_model,
    plant_step,
)
from safe_explore.envs.f16_projection import (
    DEFAULT_DROPPED_BOX,
    DEFAULT_SHAPE,
    DROPPED_DIMS,
    GRAPH_DIMS,
    JSBSIM_DROPPED_BOX,
    F16GraphProjection,
    f16_graph_projection,
    project_interval_model,
)
from safe_explore.filters import MODES, SafetyFilterWrapper
from safe_explore.filters.shields.graph_metric import GraphMetricConfig
from safe_explore.geometry.tiling import multi_cell_bounds, multi_index
from safe_explore.graphs.hypergraph import generate_hypergraph
from safe_explore.models import LinearIntervalModel, check_bounding_model

P = F16Params()
DIMS = list(GRAPH_DIMS)
STEP = max(abs(r) for r in P.rates_deg_s) * P.dt  # largest elevator change per step (deg)


@pytest.fixture(scope="module")
def proj() -> F16GraphProjection:
    return f16_graph_projection(P)


def _theta_vertices() -> np.ndarray:
    tb = P.theta_box
    return np.array(list(product(*zip(tb.lo, tb.hi, strict=True))))


def _region(proj: F16GraphProjection) -> Box:
    """The grid, with the elevator kept inside its travel less three steps (the full
    model's validity domain: the servo must not saturate during the step)."""
    b = proj.grid.bounds
    lo, hi = b.lo.copy(), b.hi.copy()
    lo[-1] += 3 * STEP
    hi[-1] -= 3 * STEP
    return Box(lo, hi)


def lifted_step(proj: F16GraphProjection, seed: int, dropped: Box = DEFAULT_DROPPED_BOX,
                vertex_share: float = 0.5):
    """A ``true_step`` on the projected coordinates: each 5-D state is lifted to a 7-D
    plant state, its ``ΔV`` drawn in ``dropped`` (half of them at its two ends), ``e`` in
    ±1600 ft; half of the ``θ`` are replaced by vertices of the θ box and half of the
    gusts by ``±w_max``. The full plant (servo saturation included) steps the 7-D state
    and the kept components come back."""
    rng = np.random.default_rng(seed)
    verts = _theta_vertices()
    lo, hi = dropped.lo[0], dropped.hi[0]
    step7 = f16_true_step(P)

    def step(x, a, theta, w):
        n = x.shape[0]
        s = np.empty((n, 7))
        s[:, DIMS] = x
        dv = rng.uniform(lo, hi, n)
        ends = rng.random(n) < vertex_share
        dv[ends] = rng.choice([lo, hi], int(ends.sum()))
        s[:, V] = dv
        s[:, ERR] = rng.uniform(-1600.0, 1600.0, n)
        th = theta.copy()
        pick = rng.random(n) < vertex_share
        th[pick] = verts[rng.integers(0, len(verts), int(pick.sum()))]
        ww = w.copy()
        pick = rng.random(n) < vertex_share
        ww[pick, 0] = rng.choice([-P.wind_max, P.wind_max], int(pick.sum()))
        return step7(s, a, th, ww)[:, DIMS]

    return step


# --- structure ---------------------------------------------------------------------------------
def test_projection_structure_and_sizes(proj):
    env = F16AltitudeEnv()
    assert proj.dims == GRAPH_DIMS == (0, 1, 3, 4, 5) and proj.dropped == DROPPED_DIMS == (2, 6)
    assert proj.names == ("dh", "dalpha", "dtheta", "q", "delevator")
    m = proj.model
    assert isinstance(m, LinearIntervalModel) and m.state_dim == 5
    assert m.n_actions == 7 and m.dt == P.dt and np.array_equal(m.actions, P.actions)
    g = proj.grid
    assert g.shape == DEFAULT_SHAPE and g.n_cells <= 1_000_000
    # (Δh, Δα) = the open interior of the fatal set, Δδe = the servo travel
    np.testing.assert_allclose(g.bounds.lo[:2], env.interior.lo)
    np.testing.assert_allclose(g.bounds.hi[:2], env.interior.hi)
    np.testing.assert_allclose([g.bounds.lo[-1], g.bounds.hi[-1]], env.travel)
    # the kept rows and columns are the full model's; the e column contributes exactly 0
    full = proj.full_model
    K = np.ix_(DIMS, DIMS)
    assert np.array_equal(m.A_lo, full.A_lo[K]) and np.array_equal(m.A_hi, full.A_hi[K])
    assert np.array_equal(m.B_lo, full.B_lo[DIMS]) and np.array_equal(m.B_hi, full.B_hi[DIMS])
    assert (full.A_lo[DIMS, ERR] == 0).all() and (full.A_hi[DIMS, ERR] == 0).all()
    # the ΔV term widens [c] by about |A[:, V]| · 120 ft/s, never less
    extra = np.maximum(np.abs(full.A_lo[DIMS, V]), np.abs(full.A_hi[DIMS, V])) * 120.0
    assert (m.c_hi - full.c_hi[DIMS] >= extra).all()
    assert (full.c_lo[DIMS] - m.c_lo >= extra).all()
    assert (m.c_hi - full.c_hi[DIMS] <= extra * 1.01 + 1e-8).all()
    # the env's projection is this one (linear plant, same trim)
    e = env.graph_projection()
    assert np.array_equal(e.model.c_hi, m.c_hi) and np.array_equal(e.grid.origin, g.origin)


def test_projected_graph_is_informative(proj):
    g = generate_hypergraph(proj.model, proj.grid)
    assert g.model_description["generation"] == "accelerated"
    ext = g.hi.astype(np.int64) - g.lo.astype(np.int64) + 1
    size = ext.prod(axis=-1)
    # measured: mean 81 cells of 940,800, largest 432 (docs/f16.md)
    assert size.max() < 0.01 * g.n_vertices and size.mean() < 200
    assert (ext.max(axis=(0, 1)) < np.asarray(proj.grid.shape) / 2).all()


# --- soundness ---------------------------------------------------------------------------------
def test_projected_model_sound_against_full_plant(proj):
    """check_bounding_model of the 5-D model against the 7-D plant, lifted over the
    dropped box, θ vertices and wind bounds (100,000 one-step samples)."""
    rep = check_bounding_model(proj.model, lifted_step(proj, seed=11), _region(proj),
                               P.theta_box, P.wind_box, n_boxes=1000, states_per_box=100,
                               max_width=proj.grid.cell_size, steps=1, seed=3)
    assert rep.n_samples == 100_000 and rep.n_escapes == 0


def test_projected_model_sound_on_cell_corners_and_box_vertices(proj):
    """Grid cells, their corners × the dropped box's ends × θ vertices × ±w_max, all
    actions: every plant successor lies in the projected image of its cell."""
    g, rng = proj.grid, np.random.default_rng(5)
    region = _region(proj)
    cells = rng.integers(0, g.n_cells, 4000)
    clo, chi = multi_cell_bounds(g, multi_index(g, cells))
    keep = ((clo[:, -1] >= region.lo[-1]) & (chi[:, -1] <= region.hi[-1]))
    clo, chi = clo[keep], chi[keep]
    corners = ((np.arange(32)[:, None] >> np.arange(5)[None, :]) & 1).astype(float)
    x = (clo[:, None] + corners[None] * (chi - clo)[:, None]).reshape(-1, 5)
    n = x.shape[0]
    s = np.empty((n, 7))
    s[:, DIMS] = x
    s[:, V] = rng.choice([-120.0, 120.0], n)
    s[:, ERR] = rng.uniform(-1600, 1600, n)
    a = rng.integers(0, 7, n)
    th = _theta_vertices()[rng.integers(0, 32, n)]
    w = rng.choice([-P.wind_max, P.wind_max], n)
    nxt = plant_step(P, s, P.actions[a, 0], th, w)[:, DIMS]
    lo, hi = proj.model.step_arrays(np.repeat(clo, 32, axis=0), np.repeat(chi, 32, axis=0), a)
    assert n > 80_000
    assert ((lo <= nxt) & (nxt <= hi)).all()


def test_projected_rollout_sound_under_constant_worst_wind(proj):
    """Three steps with the gust held at ±w_max, θ at a vertex: the projected rollout
    contains the plant's trajectory while ΔV stays in the box."""
    rng = np.random.default_rng(8)
    n, steps = 20_000, 3
    region = _region(proj)
    x = rng.uniform(region.lo, region.hi, (n, 5))
    s = np.empty((n, 7))
    s[:, DIMS] = x
    s[:, V] = rng.uniform(-100, 100, n)
    s[:, ERR] = 0.0
    seqs = rng.integers(0, 7, (n, steps))
    th = _theta_vertices()[rng.integers(0, 32, n)]
    w = rng.choice([-P.wind_max, P.wind_max], n)
    lo, hi = proj.model.rollout_arrays(x, x, seqs)
    inside = np.ones(n, dtype=bool)
    for j in range(steps):
        inside &= proj.in_domain(s)
        s = plant_step(P, s, P.actions[seqs[:, j], 0], th, w)
        y = s[:, DIMS]
        ok = ((lo[:, j] <= y) & (y <= hi[:, j])).all(axis=1)
        assert ok[inside].all()
    assert inside.mean() > 0.99


@pytest.mark.parametrize("which", ["linear", "identified"])
def test_projected_image_contains_projected_full_image(which):
    """Interval check: for 7-D boxes with the dropped components in the operating box,
    the projected image of the kept box contains the kept part of the full image (the
    linear plant's model, and the identified JSBSim model over the JSBSim box)."""
    if which == "linear":
        full, box = f16_linear_model(P), DEFAULT_DROPPED_BOX
    else:
        full, box = load_identified_model(P), JSBSIM_DROPPED_BOX
    proj = f16_graph_projection(P, full, dropped_box=box)
    rng = np.random.default_rng(13)
    n = 50_000
    g = proj.grid.bounds
    c = rng.uniform(g.lo, g.hi, (n, 5))
    r = rng.uniform(0, 1, (n, 5)) * proj.grid.cell_size
    r[rng.random(n) < 0.1] = 0.0
    lo7, hi7 = np.empty((n, 7)), np.empty((n, 7))
    lo7[:, DIMS], hi7[:, DIMS] = c - r, c + r
    v0, v1 = box.lo[0], box.hi[0]
    v = np.sort(rng.uniform(v0, v1, (n, 2)), axis=1)
    v[: n // 4] = [v0, v1]  # the whole box
    lo7[:, V], hi7[:, V] = v[:, 0], v[:, 1]
    e = rng.uniform(-1600, 1600, n)
    lo7[:, ERR], hi7[:, ERR] = e - 10, e + 10
    a = rng.integers(0, 7, n)
    flo, fhi = full.step_arrays(lo7, hi7, a)
    plo, phi = proj.model.step_arrays(lo7[:, DIMS], hi7[:, DIMS], a)
    assert (plo <= flo[:, DIMS]).all() and (fhi[:, DIMS] <= phi).all()


def test_jsbsim_env_projects_its_identified_model_over_its_box():
    pytest.importorskip("jsbsim")
    env = F16AltitudeEnv(plant="jsbsim")
    pr = env.graph_projection()
    ref = project_interval_model(env.bounding_model, GRAPH_DIMS, DROPPED_DIMS,
                                 JSBSIM_DROPPED_BOX)
    assert pr.dropped_box is JSBSIM_DROPPED_BOX and pr.full_model is env.bounding_model
    assert np.array_equal(pr.model.c_lo, ref.c_lo) and np.array_equal(pr.model.c_hi, ref.c_hi)
    np.testing.assert_allclose(pr.grid.bounds.lo[:2], env.interior.lo)
    np.testing.assert_allclose([pr.grid.bounds.lo[-1], pr.grid.bounds.hi[-1]], env.travel)
    env.close()


def test_without_the_dropped_term_the_check_fails(proj):
    """Built as if ΔV were 0 (operating box {0}), the projected model is escaped by the
    plant: the margin over the dropped component is what makes it sound."""
    naive = project_interval_model(proj.full_model, GRAPH_DIMS, DROPPED_DIMS,
                                   Box(np.array([0.0, -np.inf]), np.array([0.0, np.inf])))
    rep = check_bounding_model(naive, lifted_step(proj, seed=11), _region(proj), P.theta_box,
                               P.wind_box, n_boxes=1000, states_per_box=100,
                               max_width=proj.grid.cell_size, steps=1, seed=3)
    assert rep.n_escapes > 0


# --- domain and bad input ----------------------------------------------------------------------
def test_states_outside_the_dropped_box_are_out_of_domain(proj):
    s = np.zeros(7)
    assert proj.in_domain(s)
    s[ERR] = 1e9  # e contributes nothing: no bound
    assert proj.in_domain(s)
    for dv, inside in [(120.0, True), (-120.0, True), (120.001, False), (-200.0, False),
                       (np.inf, False)]:
        s[V] = dv
        assert proj.in_domain(s) is inside
    batch = np.zeros((3, 7))
    batch[1, V] = 500.0
    np.testing.assert_array_equal(proj.in_domain(batch), [True, False, True])
    x = np.arange(7.0)
    np.testing.assert_array_equal(proj.project(x), [0.0, 1.0, 3.0, 4.0, 5.0])
    assert proj.project(np.zeros((4, 7))).shape == (4, 5)


def test_bad_input_is_named(proj):
    for fn in (proj.project, proj.in_domain):
        with pytest.raises(ValueError, match="shape"):
            fn(np.zeros(5))
        with pytest.raises(ValueError, match="shape"):
            fn(np.zeros((2, 3, 7)))
        with pytest.raises(ValueError, match="NaN"):
            fn(np.array([0, 0, np.nan, 0, 0, 0, 0.0]))
    full = proj.full_model
    with pytest.raises(ValueError, match="unbounded operating interval"):
        project_interval_model(full, GRAPH_DIMS, DROPPED_DIMS,
                               Box(np.array([-np.inf, -np.inf]), np.array([np.inf, np.inf])))
    with pytest.raises(ValueError, match="partition"):
        project_interval_model(full, (0, 1, 3), DROPPED_DIMS, DEFAULT_DROPPED_BOX)
    with pytest.raises(ValueError, match="dropped_box"):
        project_interval_model(full, GRAPH_DIMS, DROPPED_DIMS, Box(np.zeros(1), np.ones(1)))
    with pytest.raises(TypeError, match="LinearIntervalModel"):
        project_interval_model("model", GRAPH_DIMS, DROPPED_DIMS, DEFAULT_DROPPED_BOX)
    with pytest.raises(ValueError, match="7-D"):
        f16_graph_projection(P, proj.model)
    with pytest.raises(ValueError, match="shape"):
        f16_graph_projection(P, shape=(10, 10))
    with pytest.raises(ValueError, match="state dimension"):
        proj.project_model(proj.model)


# --- the graph-metric filter on the projected graph ---------------------------------------------
def test_graph_metric_filter_runs_on_the_projected_graph():
    env = F16AltitudeEnv()
    pr = env.graph_projection()
    spec = env.safety_spec()
    f = pr.metric_filter(spec, GraphMetricConfig("operative"))
    assert f.dims == GRAPH_DIMS and f.map_axes == (0, 1)
    counts = {m: 0 for m in MODES}
    fatal = []
    for seed in range(3):
        w = SafetyFilterWrapper(env, f)
        w.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while True:
            _, _, term, trunc, info = w.step(rng.permutation(7))
            d = info["safety"]
            assert d["mode"] in MODES and 0 <= d["executed"] < 7
            counts[d["mode"]] += 1
            if term or trunc:
                fatal.append(bool(info["fatal"]))
                break
    assert counts["approved"] > 0 and sum(counts.values()) > 30
    assert counts["reproposed"] + counts["backup"] > 0  # it did intervene
    # no safety claim: crashes are not asserted away (unfiltered, every one of these crashes)
    assert len(fatal) == 3
    # outside the operating box of ΔV the filter has no information: stuck
    s = np.zeros(7)
    s[V] = 500.0
    f.reset(s)
    f.observe(env.sensor.read(s))
    a, d = f.decide(s, [4, 3])
    assert (a, d.mode) == (4, "stuck") and f.last_metrics["edge_safety"] is None
    # a model update regenerates the graph of the *projected* new model
    inflated = LinearIntervalModel(spec.model.A_lo, spec.model.A_hi, spec.model.B_lo,
                                   spec.model.B_hi, spec.model.c_lo - 0.5,
                                   spec.model.c_hi + 0.5, spec.model.actions, spec.model.dt)
    f.update_model(inflated)
    ref = generate_hypergraph(pr.project_model(inflated), pr.grid)
    assert f.graph.ndim == 5 and np.array_equal(f.graph.lo, ref.lo)
    assert np.array_equal(f.graph.hi, ref.hi) and f.spec.model is inflated
