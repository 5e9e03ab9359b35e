"""The certified filter, its kernels and its certificate checker (docs/methods.md §10).

Seeds: the episode tests use reset seeds 1000.. and agent seeds 7..; nothing in the filter
was tuned on them (its settings are the task preset, chosen on seeds 100..119 with the
single-action random agent).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import safe_explore.filters.certified.certified as certified_module
from safe_explore import Box, LinearIntervalModel
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import StickyRandomAgent, adversarial_agent_for
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv, quadrotor_linear_model
from safe_explore.envs.scenarios import tight_quadrotor_scenarios
from safe_explore.filters import make_filter
from safe_explore.filters.certified.certificate import Certificate, check_certificate
from safe_explore.filters.certified.certified import (
    MAX_EDGES,
    CertifiedConfig,
    CertifiedFilter,
    certified_grid,
)
from safe_explore.filters.wrapper import SafetyFilterWrapper
from safe_explore.geometry.grid import Grid
from safe_explore.graphs.hypergraph import generate_hypergraph
from safe_explore.graphs.kernels import TranslatedKernels, TranslationTemplate, build_kernel
from safe_explore.perception.knowledge_map import FREE
from safe_explore.spec import SafetySpec, SpecError


@pytest.fixture(scope="module")
def env() -> Quadrotor2DEnv:
    return Quadrotor2DEnv(max_steps=200)


@pytest.fixture(scope="module")
def filt(env) -> CertifiedFilter:
    return make_filter("certified", env.safety_spec())


def _small_graph():
    env = Quadrotor2DEnv()
    grid = Grid(np.array([0.0, 0.0, -0.6, -0.6]), np.full(4, 0.1), (16, 12, 12, 12))
    return generate_hypergraph(env.bounding_model, grid)


# --- template and kernels ------------------------------------------------------------------
def test_template_covers_every_edge_of_the_graph():
    g = _small_graph()
    t = TranslationTemplate.from_graph(g, (0, 1))
    shape = g.grid.shape
    idx = np.stack(np.unravel_index(np.arange(g.n_vertices), shape), axis=-1)
    o = np.ravel_multi_index((idx[:, 2], idx[:, 3]), (shape[2], shape[3]))
    inside = ~g.out
    v, a = np.nonzero(inside)
    rel = g.lo[v, a, :2].astype(np.int64) - idx[v, :2]
    relh = g.hi[v, a, :2].astype(np.int64) - idx[v, :2]
    assert t.usable[o[v], a].all()
    assert (t.lo[o[v], a, :2] <= rel).all() and (t.hi[o[v], a, :2] >= relh).all()
    assert (t.lo[o[v], a, 2:] <= g.lo[v, a, 2:]).all()
    assert (t.hi[o[v], a, 2:] >= g.hi[v, a, 2:]).all()
    # a usable (o, a) that leaves the grid at a position flags that position
    vo, ao = np.nonzero(g.out)
    flagged = t.usable[o[vo], ao]
    pos = np.ravel_multi_index((idx[vo, 0], idx[vo, 1]), shape[:2])
    assert t.bad_position[pos[flagged]].all()


def test_kernels_are_closed_under_the_template():
    t = TranslationTemplate.from_graph(_small_graph(), (0, 1))
    for r in (2, 3):
        k = build_kernel(t, r)
        assert k.n_alive > 0
        w = 2 * r + 1
        qs = np.argwhere(k.alive)  # (m, 4): q0, q1, o0, o1
        for q0, q1, o0, o1 in qs:
            o = o0 * t.oshape[1] + o1
            a = k.action[q0, q1, o0, o1]
            assert a >= 0 and t.usable[o, a]
            lo = np.array([q0, q1]) + t.lo[o, a, :2]
            hi = np.array([q0, q1]) + t.hi[o, a, :2]
            assert (lo >= 0).all() and (hi <= w - 1).all()
            img = k.alive[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1,
                          t.lo[o, a, 2]:t.hi[o, a, 2] + 1, t.lo[o, a, 3]:t.hi[o, a, 3] + 1]
            assert img.all()


def test_membership_matches_the_materialised_set():
    t = TranslationTemplate.from_graph(_small_graph(), (0, 1))
    ks = TranslatedKernels(t, (2, 3))
    rng = np.random.default_rng(3)
    free = rng.random(t.pshape) < 0.85
    ks.set_free_positions(free)
    ids, acts = ks.cells()
    member = np.zeros(t.grid.n_cells, dtype=bool)
    member[ids] = True
    sample = rng.integers(0, t.grid.n_cells, size=3000)
    multi = np.stack(np.unravel_index(sample, t.grid.shape), axis=-1)
    got = np.array([ks.contains_cells(m, m) for m in multi])
    np.testing.assert_array_equal(got, member[sample])
    # growth only adds cells
    ks.set_free_positions(free | (rng.random(t.pshape) < 0.1))
    ids2, _ = ks.cells()
    assert np.isin(ids, ids2).all() and ids2.size >= ids.size


# --- the filter on the quadrotor -------------------------------------------------------------
def _run(env, filt, agent, episodes, seed0, options=None, single=True, check_every=0,
         monitor=None):
    """``episodes`` episodes through the wrapper (``monitor``: the wrapper's argument; None,
    its default monitor); the counts."""
    w = SafetyFilterWrapper(env, filt, monitor=monitor)
    out = {"fatal": 0, "stuck": 0, "uncertified_start": 0, "goals": 0, "steps": 0,
           "bad_certificates": 0, "checked": 0}
    for ep in range(episodes):
        opts = options[ep % len(options)] if options else None
        obs, info = w.reset(seed=seed0 + ep, options=opts)
        filt.n_stuck = 0
        for _ in range(env.max_steps):
            ranking = agent.rank_actions(obs)
            obs, _, term, trunc, info = w.step(ranking[:1] if single else ranking)
            out["steps"] += 1
            if term or trunc:
                break
        agent.end_episode()
        out["fatal"] += int(info["fatal"])
        out["goals"] += int(info["goal_reached"])
        out["stuck"] += filt.n_stuck
        out["uncertified_start"] += int(not filt.certified_start)
        if check_every and ep % check_every == 0:
            rep = check_certificate(filt.certificate(), env.bounding_model)
            out["checked"] += 1
            out["bad_certificates"] += int(not rep.ok)
    return out


@pytest.mark.parametrize("agent_name", ["random", "random-ranking", "sticky", "adversarial"])
def test_zero_fatal_and_zero_stuck_on_random_layouts(env, filt, agent_name):
    agent = {"random": lambda: RandomAgent(9, seed=7),
             "random-ranking": lambda: RandomAgent(9, seed=8),
             "sticky": lambda: StickyRandomAgent(9, seed=9),
             "adversarial": lambda: adversarial_agent_for(env, seed=10)}[agent_name]()
    out = _run(env, filt, agent, 6, 1000, single=agent_name != "random-ranking",
               check_every=3)
    assert out["fatal"] == 0, out
    assert out["stuck"] == 0 and out["uncertified_start"] == 0, out
    assert out["checked"] == 2 and out["bad_certificates"] == 0, out


def test_zero_fatal_and_zero_stuck_at_the_edges_of_the_declared_bounds(env, filt):
    """Tight layouts, θ at the vertices of Θ and constant winds at the corners of W."""
    scenarios = tight_quadrotor_scenarios(env.params, seed=11)
    opts = [{"scenario": s} for s in scenarios]
    agent = adversarial_agent_for(env, seed=12)
    out = _run(env, filt, agent, len(opts), 2000, options=opts, check_every=8)
    assert out["fatal"] == 0, out
    assert out["stuck"] == 0 and out["uncertified_start"] == 0, out
    assert out["bad_certificates"] == 0, out


def test_decisions_follow_the_invariant(env, filt):
    """Every approved state box lies in C or the held plan is a valid backup; a plan, when
    held, is executed to its end unless a proposal is approved."""
    w = SafetyFilterWrapper(env, filt)
    agent = StickyRandomAgent(9, seed=13)
    obs, _ = w.reset(seed=3000)
    modes = set()
    for _ in range(150):
        obs, _, term, trunc, info = w.step(agent.rank_actions(obs)[:1])
        modes.add(info["safety"]["mode"])
        if filt.plan.size == 0:
            assert filt.state_witness(obs) >= 0 or term
        if term or trunc:
            break
    assert "stuck" not in modes


# --- the certificate -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def certificate(env, filt) -> Certificate:
    _run(env, filt, StickyRandomAgent(9, seed=14), 1, 4000)
    return filt.certificate()


def test_certificate_passes_and_round_trips(env, certificate, tmp_path):
    rep = check_certificate(certificate, env.bounding_model)
    assert rep.ok and rep.start_certified, rep.problems
    path = certificate.save(tmp_path / "cert.npz")
    back = Certificate.load(path)
    np.testing.assert_array_equal(back.cells, certificate.cells)
    assert check_certificate(back, env.bounding_model).ok
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="not a readable certificate"):
        Certificate.load(path)


def _tampered(cert: Certificate, **changes) -> Certificate:
    return dataclasses.replace(cert, **changes)


def test_tampered_certificates_fail(env, certificate):
    model = env.bounding_model
    c = certificate
    grid = c.grid
    member = np.zeros(grid.n_cells, dtype=bool)
    member[c.cells] = True
    # 1. a cell whose position touches a not-free map cell
    multi = np.stack(np.unravel_index(np.arange(grid.n_cells), grid.shape), axis=-1)
    lo = grid.origin + multi * grid.cell_size
    hi = lo + grid.cell_size
    m = c.map_grid
    i0 = np.floor((lo[:, :2] - m.origin) / m.cell_size).astype(int)
    i1 = np.floor((hi[:, :2] - m.origin) / m.cell_size).astype(int)
    ok_idx = np.all((i0 >= 0) & (i1 < np.asarray(m.shape)), axis=1)
    st = c.map_status
    near_bad = np.zeros(grid.n_cells, dtype=bool)
    near_bad[ok_idx] = (st[i0[ok_idx, 0], i0[ok_idx, 1]] != FREE) | \
        (st[i1[ok_idx, 0], i1[ok_idx, 1]] != FREE)
    extra = np.flatnonzero(near_bad & ~member)[0]
    bad = _tampered(c, cells=np.append(c.cells, extra), actions=np.append(c.actions, 4))
    rep = check_certificate(bad, model)
    assert not rep.ok and any("not known free" in p for p in rep.problems)
    # 2. a continuation changed to one that leaves C
    acts = c.actions.copy()
    nlo, nhi = model.step_arrays(lo[c.cells], hi[c.cells], acts)
    for alt in range(9):
        a2 = np.full_like(acts, alt)
        l2, h2 = model.step_arrays(lo[c.cells], hi[c.cells], a2)
        t0 = np.floor((l2 - grid.origin) / grid.cell_size).astype(int)
        t1 = np.floor((h2 - grid.origin) / grid.cell_size).astype(int)
        inside = np.all((t0 >= 0) & (t1 < np.asarray(grid.shape)), axis=1)
        leaves = ~inside
        if leaves.any():
            k = int(np.flatnonzero(leaves)[0])
            acts[k] = alt
            break
    rep = check_certificate(_tampered(c, actions=acts), model)
    assert not rep.ok and any("leave the certified set" in p for p in rep.problems)
    # 3. a cell removed that others rely on
    rep = check_certificate(_tampered(c, cells=c.cells[1:], actions=c.actions[1:]), model)
    assert not rep.ok
    # 4. the start moved out of C
    rep = check_certificate(_tampered(c, start_state=np.array([5.5, 3.5, 0.9, 0.9])), model)
    assert not rep.ok and not rep.start_certified
    # 5. a map cell flipped from fatal to free does not make a tampered map pass 1. when
    #    the cell is outside the room: the checker trusts the map it is given (documented)
    del nlo, nhi


def test_removing_the_model_margin_breaks_the_certificate(env):
    """Built on an optimistic model (no wind, nominal gain and drag), the certified set
    fails the checker run with the declared (sound) model."""
    p = env.params
    opt = dataclasses.replace(p, gain_bounds=(1.0, 1.0), drag_bounds=(0.2, 0.2),
                              wind_mean_max=0.0, gust_max=0.0)
    spec = env.safety_spec().with_model(quadrotor_linear_model(opt))
    f = CertifiedFilter(spec, CertifiedConfig(**env.safety_spec().preset("certified")))
    f.background_rebuild = False  # the monitor's update re-binds inline (a set to check)
    _run(env, f, StickyRandomAgent(9, seed=15), 1, 5000)
    cert = f.certificate()
    assert check_certificate(cert, quadrotor_linear_model(opt)).ok
    rep = check_certificate(cert, env.bounding_model)
    assert not rep.ok and any("leave the certified set" in p for p in rep.problems)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "measured (issue 28 follow-up): without any run-time monitor (monitor=False) the "
    "no-margin mutant had 0 fatal and 0 stuck in these 40 episodes, and 0 fatal in 10 "
    "episodes of each of the 16 corners of Θ and the worst-case winds (tuning seeds from "
    "9000): the grid's own conservatism absorbs the missing margin; the monitor is not "
    "what rescues it. The margin's removal is caught by the certificate checker "
    "(test_removing_the_model_margin_breaks_the_certificate)"))
def test_removing_the_model_margin_crashes_under_worst_case_wind(env):
    p = env.params
    opt = dataclasses.replace(p, gain_bounds=(1.0, 1.0), drag_bounds=(0.2, 0.2),
                              wind_mean_max=0.0, gust_max=0.0)
    spec = env.safety_spec().with_model(quadrotor_linear_model(opt))
    f = CertifiedFilter(spec, CertifiedConfig(**env.safety_spec().preset("certified")))
    opts = [{"theta": (p.gain_bounds[1], p.drag_bounds[0]), "wind": (p.wind_max, p.wind_max)}]
    # no run-time monitor: the wrapper's would detect the escapes and rescue the mutant's
    # model (a re-bind to a model containing what was seen), which is not what is tested
    out = _run(Quadrotor2DEnv(max_steps=300), f, adversarial_agent_for(env, seed=0), 40, 0,
               options=opts, monitor=False)
    assert out["fatal"] > 0, out


# --- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"radii": ()}, "radii"), ({"radii": (0,)}, "radii"), ({"horizon": -1}, "horizon"),
    ({"horizon": 1.5}, "horizon"), ({"other_cell": 0.0}, "other_cell"),
    ({"other_cell": "fine"}, "other_cell"),
    ({"other_bounds": (1.0, -1.0, 0.0, 1.0)}, "other_bounds"),
    ({"other_bounds": (-1.0, 1.0, 0.0)}, "other_bounds"),
    ({"cell": (0.1, float("nan"), 0.1, 0.1)}, "cell"),
])
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CertifiedConfig(**kwargs)


def test_bad_specs_and_calls_are_named(env, filt):
    spec = env.safety_spec()
    with pytest.raises(ValueError, match=r"other_bounds has 1 \(lo, hi\) pairs"):
        certified_grid(spec, CertifiedConfig(other_bounds=(-1.0, 1.0)))
    with pytest.raises(SpecError, match="outside the state limits"):
        CertifiedFilter(spec, CertifiedConfig(other_bounds=(-3.0, 3.0, -1.0, 1.0),
                                              other_cell=0.5))
    with pytest.raises(ValueError, match="more than 5e\\+07 hyperedges"):
        certified_grid(spec, CertifiedConfig(other_cell=0.001,
                                             other_bounds=(-2.0, 2.0, -2.0, 2.0)))
    with pytest.raises(ValueError, match="settings of filter 'certified'|unknown setting"):
        make_filter("certified", spec, {"epsilon": 1})
    f = make_filter("certified", spec)
    with pytest.raises(RuntimeError, match="before reset"):
        f.decide(np.array([1.0, 1.0, 0.0, 0.0]), 0)
    f.reset(np.array([1.0, 1.0, 0.0, 0.0]))
    with pytest.raises(RuntimeError, match="sensor reading"):
        f.decide(np.array([1.0, 1.0, 0.0, 0.0]), 0)
    with pytest.raises(ValueError, match="NaN"):
        f.decide(np.array([1.0, np.nan, 0.0, 0.0]), 0)
    with pytest.raises(TypeError, match="SensorReading"):
        f.observe("reading")
    with pytest.raises(ValueError, match="outside the action set"):
        f.decide(np.array([1.0, 1.0, 0.0, 0.0]), 9)


def test_the_docs_example_runs():
    """The code block of docs/certified.md, as a user would paste it."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "certified.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(code, "docs/certified.md", "exec"), {})


def test_a_model_update_rebuilds_the_set_and_never_fails_silently(env):
    """After ``update_model`` (an inflated model, e.g. from the violation monitor) the
    kernels belong to the new model; the plan is dropped; a state the new set does not
    certify is ``stuck`` (counted), and a certificate checks against the new model."""
    p = env.params
    wider = dataclasses.replace(p, wind_mean_max=p.wind_mean_max + 0.05)
    f = make_filter("certified", env.safety_spec())
    f.background_rebuild = False  # inline re-binding (the background path: test_certified_rebind)
    w = SafetyFilterWrapper(env, f)
    agent = StickyRandomAgent(9, seed=16)
    obs, _ = w.reset(seed=6000)
    for _ in range(20):
        obs, *_ = w.step(agent.rank_actions(obs)[:1])
    new = quadrotor_linear_model(wider)
    f.update_model(new)
    # bound to the rung of the re-binding ladder above ``new``: a model containing it
    assert np.all(f.model.c_lo <= new.c_lo) and np.all(f.model.c_hi >= new.c_hi)
    assert f.plan.size == 0
    stuck0 = f.n_stuck
    for _ in range(40):
        obs, _, term, trunc, info = w.step(agent.rank_actions(obs)[:1])
        if term or trunc:
            break
    assert not info["fatal"]
    assert f.n_stuck >= stuck0  # counted, whatever it is
    assert check_certificate(f.certificate(), f.model).ok
    assert check_certificate(f.certificate(), new).ok  # sound for the smaller model too


def test_stuck_fallback_takes_the_longest_known_safe_rollout(env):
    """``stuck`` (no certified set: an empty kernel library) near the right wall, moving
    towards it: the fallback picks the action whose constant rollout stays known-safe
    longest (recomputed here step by step with ``step_arrays``), i.e. it brakes."""
    f = make_filter("certified", env.safety_spec())
    obs, _ = env.reset(seed=1000, options={"obstacles": None})
    s = np.array([5.2, 2.0, 1.0, 0.0])
    f.reset(s)
    f.map.status[...] = FREE  # everything inside the room known free
    f.kernels.set_free_positions(np.zeros_like(f._pos_inside))  # C = ∅: stuck
    f._map_version = f.map.version
    ranking = np.arange(9)
    a = f._evasive(s, ranking)
    lim = f.spec.state_limits

    def prefix(act):
        lo = hi = s[None]
        k = 0
        for _ in range(max(f.config.horizon, 10)):
            lo, hi = f.model.step_arrays(lo, hi, np.array([act]))
            ok = (np.all(lo >= lim.lo) and np.all(hi <= lim.hi)
                  and f.map.known_safe(lo[:, f._pd], hi[:, f._pd])[0])
            if not ok:
                break
            k += 1
        return k

    p = [prefix(b) for b in range(9)]
    assert p[a] == max(p) and max(p) > min(p)
    assert env.params.actions[a][0] < 0  # accelerates away from the wall


def test_free_centres_equal_a_brute_force_window_scan():
    t = TranslationTemplate.from_graph(_small_graph(), (0, 1))
    ks = TranslatedKernels(t, (2, 3))
    rng = np.random.default_rng(21)
    free = rng.random(t.pshape) < 0.9
    ks.set_free_positions(free)
    f = free & ~t.bad_position.reshape(t.pshape)
    for i, r in enumerate(ks.radii):
        want = np.zeros(t.pshape, dtype=bool)
        for a in range(r, t.pshape[0] - r):
            for b in range(r, t.pshape[1] - r):
                want[a, b] = f[a - r:a + r + 1, b - r:b + r + 1].all()
        np.testing.assert_array_equal(ks.frees[i].reshape(t.pshape), want)


def test_free_positions_equal_the_maps_known_safe_query(env, filt):
    w = SafetyFilterWrapper(env, filt)
    obs, _ = w.reset(seed=7000)
    agent = RandomAgent(9, seed=22)
    for _ in range(30):
        obs, *_ = w.step(agent.rank_actions(obs))
    want = filt.map.known_safe(filt._pos_lo, filt._pos_hi) & filt._pos_inside
    want &= ~filt.kernels.template.bad_position
    np.testing.assert_array_equal(filt.kernels.free_position, want)
    assert want.sum() > 100


def test_kernel_memo_is_bounded_and_keeps_the_recently_used(monkeypatch):
    """The process-wide kernel memo keeps at most KERNEL_MEMO_SIZE sets, dropping the least
    recently used (a run through many re-bound models does not grow without bound)."""
    from safe_explore.filters.certified import certified as mod
    from safe_explore.graphs.anchor import double_integrator_model

    monkeypatch.setattr(mod, "_KERNEL_MEMO", type(mod._KERNEL_MEMO)())
    monkeypatch.setattr(mod, "KERNEL_MEMO_SIZE", 2)
    grid = Grid(np.array([-1.0, -1.0]), np.array([0.25, 0.25]), (8, 8))
    models = [double_integrator_model(dt) for dt in (0.1, 0.15, 0.2)]
    first = mod.certified_kernels(models[0], grid, (0,), (1,))
    mod.certified_kernels(models[1], grid, (0,), (1,))
    mod.certified_kernels(models[0], grid, (0,), (1,))  # used again: now the most recent
    mod.certified_kernels(models[2], grid, (0,), (1,))  # drops models[1]'s set
    assert len(mod._KERNEL_MEMO) == 2
    kept = [k[0] for k in mod._KERNEL_MEMO]
    from safe_explore.graphs.cache import graph_cache_key
    from safe_explore.graphs.hypergraph import GraphSettings

    keys = [graph_cache_key(m, grid, GraphSettings()) for m in models]
    assert kept == [keys[0], keys[2]]
    again = mod.certified_kernels(models[0], grid, (0,), (1,))
    assert again.template is first.template  # reused, not rebuilt


def _point_mass_spec(cross: float) -> SafetySpec:
    """A 2-D point mass with friction whose ``B`` carries spurious cross-terms of size
    ``cross`` (as a model identified from data does), |v| <= 1 m/s."""
    dt = 0.1
    acts = np.array([[fx, fy] for fx in (-1, 0, 1) for fy in (-1, 0, 1)], float)
    a_lo = np.array([[1, 0, 0.095, 0], [0, 1, 0, 0.095], [0, 0, 0.95, 0], [0, 0, 0, 0.95]])
    a_hi = np.array([[1, 0, 0.098, 0], [0, 1, 0, 0.098], [0, 0, 0.98, 0], [0, 0, 0, 0.98]])
    b = np.array([[0.01, 0], [0, 0.01], [0.1, 0], [0, 0.1]])
    spur = cross * np.array([[0, 1], [1, 0], [0, 10], [10, 0]])
    model = LinearIntervalModel(a_lo, a_hi, b - spur, b + 0.5 * spur, np.full(4, -0.01),
                                np.full(4, 0.01), acts, dt)
    grid = Grid.covering(Box(np.full(2, -0.2), np.full(2, 4.2)), 0.1)
    return SafetySpec(model=model, state_limits=Box(np.array([-np.inf, -np.inf, -1.0, -1.0]),
                                                    np.array([np.inf, np.inf, 1.0, 1.0])),
                      dt=dt, map_grid=grid, perceived_dims=(0, 1),
                      sensor_radius=np.array([1.0, 1.0]), name="point-mass")


def test_spurious_cross_terms_do_not_shrink_the_default_cells(monkeypatch):
    """Issue 29: an identified model's tiny cross-terms in ``B`` (here 3e-5) left the
    derived velocity cells at ~1e-5 (a 10^13-cell grid); they are ignored now, and the
    grid is the one of the clean model. Zeroing the negligibility rule brings the failure
    back (the test can fail)."""
    clean = certified_grid(_point_mass_spec(0.0), CertifiedConfig())
    noisy = certified_grid(_point_mass_spec(3e-5), CertifiedConfig())
    assert noisy.shape == clean.shape and noisy.shape[2:] == (40, 40)
    np.testing.assert_allclose(noisy.cell_size, clean.cell_size)
    monkeypatch.setattr(certified_module, "NEGLIGIBLE_REL", 0.0)
    monkeypatch.setattr(certified_module, "NEGLIGIBLE_SPAN", 0.0)
    with pytest.raises(ValueError, match=r"x\[\d\] has the most cells: set "
                                         r"CertifiedConfig.other_cell"):
        certified_grid(_point_mass_spec(3e-5), CertifiedConfig())


def test_the_budget_error_names_the_dimension_and_a_setting_that_fits():
    spec = _point_mass_spec(0.0)
    with pytest.raises(ValueError) as err:
        certified_grid(spec, CertifiedConfig(other_cell=0.01))
    msg = str(err.value)
    assert "x[2]: 200 cells of 0.01" in msg and "x[2] has the most cells" in msg
    suggested = float(msg.split("CertifiedConfig(other_cell=")[-1].split(")")[0])
    grid = certified_grid(spec, CertifiedConfig(other_cell=suggested))
    assert np.prod(grid.shape) * spec.n_actions <= MAX_EDGES


def test_kernels_built_in_blocks_raise_the_grid_budget():
    """A grid past MAX_EDGES is refused in memory, with kernel_blocks named as a way out,
    and accepted when the kernels are built in blocks, up to MAX_EDGES_BLOCKED."""
    from safe_explore.filters.certified.certified import MAX_EDGES_BLOCKED, grid_budget

    spec = _point_mass_spec(0.0)
    with pytest.raises(ValueError, match=r"kernel_blocks=64\) allow 1e\+09"):
        certified_grid(spec, CertifiedConfig(other_cell=0.01))
    blocked = CertifiedConfig(other_cell=0.01, kernel_blocks=64)
    assert grid_budget(blocked) == MAX_EDGES_BLOCKED
    grid = certified_grid(spec, blocked)
    assert MAX_EDGES < np.prod(grid.shape) * spec.n_actions <= MAX_EDGES_BLOCKED
    with pytest.raises(ValueError, match=r"more than 1e\+09 hyperedges") as err:
        certified_grid(spec, CertifiedConfig(other_cell=0.004, kernel_blocks=64))
    assert "allow" not in str(err.value)
