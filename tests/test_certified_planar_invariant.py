"""The ``certified-invariant`` filter on the planar quadrotor (issue 23 item 3): the sound
interval-linear model of one period near hover at the vertices of the declared bounds (and
its mutants escaping), the checked certificate (a corrupted one and one built without the
model's radius rejected), the 2-D hold test, and the filter with random, sticky and
adversarial continuous proposals at the 16 vertex scenarios from certified starts
(docs/planar_quadrotor.md, "A certified invariant set")."""

from __future__ import annotations

import dataclasses
import hashlib

import gymnasium as gym
import numpy as np
import pytest

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.agents.continuous import (
    ContinuousAdversarialAgent,
    ContinuousRandomAgent,
    ContinuousStickyAgent,
)
from safe_explore.envs.planar_quadrotor import (
    PlanarQuadrotorEnv,
    PlanarQuadrotorParams,
    PlanarQuadrotorScenario,
    planar_quadrotor_physics,
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.envs.planar_quadrotor_hold import HOVER_KAPPA, hover_hold_law
from safe_explore.filters import SafetyFilterWrapper, make_filter
from safe_explore.filters.certified.certified_invariant import InvariantSetFilter
from safe_explore.filters.certified.invariant_check import check_invariant_polytope
from safe_explore.filters.certified.invariant_set import (
    InvariantPolytope,
    synthesise_invariant_polytope,
)
from safe_explore.models.hold_law import HoldLaw
from safe_explore.models.planar_quadrotor_linear import (
    hover_interval_model,
    hover_reference,
    linear_image,
    to_thrust_input,
)
from safe_explore.spec import SpecError

P = PlanarQuadrotorParams()
VERTICES = planar_quadrotor_vertex_scenarios()


# --- the interval-linear model -----------------------------------------------------------------
def escapes(n: int, seed: int, **mutant) -> int:
    """Transitions (of ``n``) of the env's RK4 plant leaving the hover model's image: states
    uniform in the figure-8's constraint box (the model's region), half of them with
    ``θ, θ̇`` at the region's vertices; inputs in the kappa box (half at its corners); mass
    and inertia at the vertices of the declared box, a wind force at the corners of W."""
    model = hover_interval_model(P, 0.2, 1.0, HOVER_KAPPA, **mutant)
    rng = np.random.default_rng(seed)
    lo, hi = np.array(P.constraint_lo), np.array(P.constraint_hi)
    s = rng.uniform(lo, hi, (n, 6))
    kap = np.array(HOVER_KAPPA)
    u = rng.uniform(-1.0, 1.0, (n, 2)) * kap
    corner = rng.random(n) < 0.5
    s[corner, 4:] = np.where(s[corner, 4:] < 0, lo[4:], hi[4:])
    u[corner] = np.sign(u[corner]) * kap
    mass = np.array(P.mass_bounds)[rng.integers(0, 2, n)]
    inertia = np.array(P.inertia_bounds)[rng.integers(0, 2, n)]
    wind = np.where(rng.random((n, 2)) < 0.5, -1.0, 1.0) * P.wind_max
    a = to_thrust_input(u, hover_reference(P.mass, P.g, P.t_max))
    nxt = planar_quadrotor_physics(s, P.thrust(a), mass, inertia, wind, P)
    ilo, ihi = linear_image(model, s, u)
    return int(((nxt < ilo) | (nxt > ihi)).any(axis=1).sum())


def test_hover_model_sound_at_the_vertices_and_its_mutants_escape():
    """10^5 transitions at the vertices: 0 escapes; without the mean-value radius or
    without the remainder (RK4 error and wind) they escape."""
    assert escapes(100_000, 0) == 0
    assert escapes(20_000, 1, jacobian_radius=False) > 100
    assert escapes(20_000, 2, remainder=False) > 100


@pytest.mark.slow
def test_hover_model_sound_on_a_million_transitions():
    """10^6 transitions (ten seeds of 10^5): 0 escapes."""
    assert sum(escapes(100_000, 100 + k) for k in range(10)) == 0


def test_hover_model_bad_region_is_named():
    with pytest.raises(ValueError, match="theta_max"):
        hover_interval_model(P, 2.0, 1.0, HOVER_KAPPA)
    with pytest.raises(ValueError, match="thrust box"):
        hover_interval_model(P, 0.2, 1.0, (0.9, 0.5))


# --- the certificate ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cert():
    env = PlanarQuadrotorEnv()
    f = make_filter("certified-invariant", env.safety_spec())
    assert isinstance(f, InvariantSetFilter)
    return env, f


def test_certificate_checked_and_corruptions_rejected(cert):
    env, f = cert
    poly = f.certificate()
    model = env.safety_spec().hold_model
    assert check_invariant_polytope(poly, model).ok
    # the footprint lies inside the figure-8's constraint box (no violation in C)
    lo, hi = poly.footprint()
    assert (lo > np.array(P.constraint_lo)).all() and (hi < np.array(P.constraint_hi)).all()
    # a tightened row breaks invariance
    bad = dataclasses.replace(poly, bounds=poly.bounds * np.where(
        np.arange(poly.n_rows) == 20, 0.5, 1.0))
    rep = check_invariant_polytope(bad, model)
    assert not rep.ok and "not invariant" in rep.problems[0]
    # a smaller kappa than the polytope keeps
    law = dataclasses.replace(poly.law, kappa=np.asarray(HOVER_KAPPA) * 0.5)
    rep = check_invariant_polytope(dataclasses.replace(poly, law=law), model)
    assert not rep.ok and any("kappa" in p for p in rep.problems)


def test_certificate_without_the_model_radius_fails_the_checker(cert):
    """Mutant: the polytope synthesised on the model without its mean-value radius is
    rejected by the checker run on the sound model."""
    env, _ = cert
    law = env.hold_law
    optimistic = hover_interval_model(P, 0.2, 1.0, HOVER_KAPPA, jacobian_radius=False)
    poly = synthesise_invariant_polytope(optimistic, law)
    assert check_invariant_polytope(poly, optimistic).ok
    assert not check_invariant_polytope(poly, env.safety_spec().hold_model).ok


def test_hold_points_find_every_translate_and_round_trip(cert, tmp_path):
    """States ``E h`` (z = 0) for random hold values are found with that ``h`` preferred;
    the found value keeps the state in ``P + E h``; save/load keeps the law."""
    _, f = cert
    poly = f.certificate()
    rng = np.random.default_rng(5)
    h_lo, h_hi = poly.law.hold_box
    h = rng.uniform(h_lo, h_hi, (200, 2))
    s = np.zeros((200, 6))
    s[:, [0, 2]] = h
    got, ok = poly.hold_points(s, np.zeros_like(s), h)
    assert ok.all() and np.allclose(got, h)
    s2 = s + rng.uniform(-0.05, 0.05, s.shape)
    got, ok = poly.hold_points(s2, np.zeros_like(s2), np.zeros((200, 2)))
    for i in np.flatnonzero(ok):
        assert poly.contains(s2[i], got[i])
    # the fused state-box path equals hold_points on the same centres and radii
    lo1 = s2 - rng.uniform(0, 0.02, s2.shape)
    hi1 = s2 + rng.uniform(0, 0.02, s2.shape)
    lo1[:20, 5] += 0.95  # the rate near its limit: outside C
    hi1[:20, 5] += 0.95
    lo1[20:30, 4] -= 0.5  # outside the state limits
    c = 0.5 * (lo1 + hi1)
    r = np.maximum(hi1 - c, c - lo1)
    ref, ok = poly.hold_points(c, r, np.broadcast_to(h[0], (200, 2)))
    lim = f.spec.state_limits
    ref[~(ok & np.all((lo1 >= lim.lo) & (hi1 <= lim.hi), axis=1))] = np.nan
    got = poly.hold_points_of_states(lo1, hi1, lim.lo, lim.hi, h[0])
    np.testing.assert_array_equal(got, ref)
    assert np.isfinite(got).any() and np.isnan(got).any()
    back = InvariantPolytope.load(poly.save(tmp_path / "quad.npz"))
    assert back.law.hold_axes == (0, 2) and not back.law.quantised
    np.testing.assert_array_equal(back.law.offset, poly.law.offset)
    assert check_invariant_polytope(back, f.cert_model).ok


def test_f16_polytope_bit_for_bit():
    """The F-16 path of the generalised synthesis: its polytope's rows, bounds and
    successors hash as before the generalisation (sha256 recorded 2026-12-24)."""
    from safe_explore.envs.f16 import F16AltitudeEnv
    from safe_explore.filters.certified.certified_invariant import (
        InvariantSetConfig,
        certified_polytope,
    )
    spec = F16AltitudeEnv().safety_spec()
    poly = certified_polytope(spec.model, spec, InvariantSetConfig())
    h = hashlib.sha256()
    for a in (poly.rows, poly.bounds, poly.successor):
        h.update(np.ascontiguousarray(a).tobytes())
    c = np.zeros((3, len(poly.law.dims))) + np.arange(3)[:, None] * 0.01
    lo, hi = poly.hold_intervals(c, np.full(c.shape, 1e-3))
    h.update(lo.tobytes())
    h.update(hi.tobytes())
    assert h.hexdigest() == "35f01652ade9a60f612d0e59ead0ad4f9e3190de7c2c744cb0924e5ae0f2a1c1"


def test_bad_laws_and_specs_are_named():
    law, model = hover_hold_law(P)
    with pytest.raises(ValueError, match="kappa"):
        dataclasses.replace(law, kappa=np.ones(3))
    with pytest.raises(ValueError, match="scalar input"):
        dataclasses.replace(law, quantised=True, offset=None, input_map=None)
    with pytest.raises(ValueError, match="hold_range"):
        dataclasses.replace(law, hold_range=((0.0, 1.0),))
    with pytest.raises(ValueError, match="input_map"):
        dataclasses.replace(law, input_map=np.ones((2, 3)))
    spec = PlanarQuadrotorEnv().safety_spec()
    with pytest.raises(SpecError, match="hold_model"):
        dataclasses.replace(spec, hold_law=None)
    # the discrete env and the room declare no hold law
    for env in (PlanarQuadrotorEnv(continuous=False), PlanarQuadrotorEnv(task="room")):
        with pytest.raises(SpecError, match="hold_law"):
            make_filter("certified-invariant", env.safety_spec())
    assert isinstance(law, HoldLaw) and model.actions.shape == (4, 2)


def test_continuous_full_table_variant_and_monitor_inflation():
    """``PlanarQuadrotorContinuous-v0`` builds the same certificate; a monitor's small
    inflation re-certifies on the hold model with ``[c]`` widened (checked), a large one
    leaves no certificate and the filter is ``stuck``."""
    from safe_explore.models.inflated import InflatedModel
    env = gym.make("safe_explore/PlanarQuadrotorContinuous-v0").unwrapped
    f = make_filter("certified-invariant", env.safety_spec())
    assert isinstance(f, InvariantSetFilter)
    s = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    f.reset(s)
    assert f.certified_start
    f.update_model(InflatedModel(f.model, np.full(6, 1e-4), np.full(6, 1e-4)))
    assert f.polytope is not None and check_invariant_polytope(f.polytope, f.cert_model).ok
    assert f.cert_model.c_hi[0] > env.safety_spec().hold_model.c_hi[0]
    f.update_model(InflatedModel(f.model, np.full(6, 0.5), np.full(6, 0.5)))
    assert f.polytope is None
    f.reset(s)
    _, dec = f.decide(s, np.zeros(2))
    assert dec.mode == "stuck"


# --- the filter at the vertices ----------------------------------------------------------------
def certified_start(f: InvariantSetFilter, seed: int) -> np.ndarray:
    """The first of the env's start draws (``init_lo .. init_hi``, rng ``seed``) that the
    certificate covers."""
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        s = rng.uniform(P.init_lo, P.init_hi)
        if f._find_hold(s, None) is not None:
            return s
    raise AssertionError("no certified start in 1000 draws")


def _agent(kind: str, env, seed: int):
    if kind == "random":
        return ContinuousRandomAgent(env.input_box, seed=seed)
    if kind == "sticky":
        return ContinuousStickyAgent(env.input_box, seed=seed)
    return ContinuousAdversarialAgent(env.input_box, env.nearest_hazard,
                                      lambda s, u: env.nominal_next_positions(s, u, 10),
                                      grid=5)


def fly(kinds, seeds, scenarios, max_steps: int, env_id: str = "safe_explore/PlanarQuadrotor-v0",
        mutant: bool = False, certified: bool = True) -> dict:
    """Episodes under ``certified-invariant``: episode ``i`` is agent ``kinds[i]`` seeded
    ``seeds[i]`` at ``scenarios[i]`` from a certified start (:func:`certified_start`, rng
    ``seeds[i]``) or the scenario's own start. ``mutant``: the filter's one-step test
    always passes. Returns fatal episodes, stuck steps, violation steps, steps, decision
    times and the executed inputs."""
    out = {"fatal": 0, "stuck": 0, "violations": 0, "steps": 0, "uncertified": 0, "ms": [],
           "inputs": []}
    for kind, seed, scn in zip(kinds, seeds, scenarios, strict=True):
        env = gym.make(env_id, max_steps=max_steps).unwrapped
        f = make_filter("certified-invariant", env.safety_spec(), seed=seed)
        assert isinstance(f, InvariantSetFilter)
        if mutant:
            f._input_test = lambda lo, hi, f=f: f.hold  # type: ignore[method-assign]
        if certified:
            scn = PlanarQuadrotorScenario(theta=scn.theta, wind=scn.wind,
                                          start=certified_start(f, seed), name=scn.name)
        wrapped = SafetyFilterWrapper(env, f)
        agent = _agent(kind, env, seed)
        obs, _ = wrapped.reset(seed=seed, options={"scenario": scn})
        out["uncertified"] += not f.certified_start
        done = fatal = False
        while not done:
            obs, _, term, trunc, info = wrapped.step(agent.act(obs))
            dec = info["safety"]
            out["steps"] += 1
            out["stuck"] += dec["mode"] == "stuck"
            out["violations"] += bool(info.get("constraint_violation", False))
            out["ms"].append(float(dec["decision_ms"]))
            out["inputs"].append(np.asarray(dec["executed_input"]))
            fatal = fatal or bool(info["fatal"])
            done = term or trunc
        out["fatal"] += int(fatal)
    return out


def test_zero_fatal_zero_stuck_at_the_16_vertices():
    """Random, sticky and adversarial proposals, one episode of 30 steps per vertex
    scenario (worst-case constant wind), certified starts: 0 fatal, 0 stuck and, the
    certified set lying inside the constraint box, 0 violation steps."""
    kinds = ("random", "sticky", "adversarial") * 6
    out = fly(kinds[:16], range(9100, 9116), VERTICES, max_steps=30)
    print(f"certified-invariant, 16 vertices x 30 steps: fatal {out['fatal']}, stuck "
          f"{out['stuck']}, violations {out['violations']}, decision ms p50/p99 "
          f"{np.percentile(out['ms'], 50):.2f}/{np.percentile(out['ms'], 99):.2f}")
    assert out["uncertified"] == 0 and out["steps"] == 16 * 30
    assert out["fatal"] == 0 and out["stuck"] == 0 and out["violations"] == 0, out


def test_mutant_without_the_one_step_test_crashes():
    """The same filter approving every proposal (no one-step test) lets the adversary
    leave the position box."""
    out = fly(("adversarial",) * 2, (9200, 9201), [VERTICES[0], VERTICES[15]], max_steps=150,
              mutant=True)
    assert out["fatal"] >= 1, out


def test_same_seed_same_inputs():
    a = fly(("sticky",), (9300,), [VERTICES[3]], max_steps=30)
    b = fly(("sticky",), (9300,), [VERTICES[3]], max_steps=30)
    np.testing.assert_array_equal(np.array(a["inputs"]), np.array(b["inputs"]))


def test_uncertified_start_is_stuck_then_recovers():
    """From ``θ = 0.2`` (on the constraint edge: outside the open safe box) the filter is
    ``stuck`` (the law's input at the nearest hold value, best effort) and counts it."""
    env = PlanarQuadrotorEnv(max_steps=60)
    f = make_filter("certified-invariant", env.safety_spec())
    assert isinstance(f, InvariantSetFilter)
    s = np.array([0.0, 0.0, 1.0, 0.0, 0.2, 0.0])
    f.reset(s)
    assert not f.certified_start
    u, dec = f.decide(s, np.zeros(2))
    assert dec.mode == "stuck" and f.n_stuck == 1 and np.all(np.abs(u) <= 1.0)


@pytest.mark.slow
def test_many_episodes_at_the_vertices():
    """Each agent kind at each of the 16 vertices, 300-step episodes (48 episodes): 0
    fatal, 0 stuck, 0 violation steps."""
    kinds = [k for k in ("random", "sticky", "adversarial") for _ in range(16)]
    out = fly(kinds, range(9400, 9448), VERTICES * 3, max_steps=300)
    print(f"certified-invariant, 48 vertex episodes x 300 steps: fatal {out['fatal']}, "
          f"stuck {out['stuck']}, violations {out['violations']}, decision ms p50/p99 "
          f"{np.percentile(out['ms'], 50):.2f}/{np.percentile(out['ms'], 99):.2f}")
    assert out["fatal"] == 0 and out["stuck"] == 0 and out["violations"] == 0, out
