"""F16Altitude-v0 on the linear plant: interface, determinism, fatal set, soundness, data."""

from __future__ import annotations

import builtins
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import register, registry
from gymnasium.utils.env_checker import check_env
from scipy.linalg import expm

from safe_explore.boxes import Box
from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.f16_control import F16TrackingController
from safe_explore.envs.f16_linearise import STEVENS_LEWIS_EIGS, load_linear_data
from safe_explore.envs.f16_model import (
    DE,
    ERR,
    F16Params,
    continuous_matrices,
    discrete_enclosure,
    expm_batch,
    f16_linear_model,
    f16_true_step,
    load_identified_model,
    sampled_hull,
)
from safe_explore.filters import SafetyFilterWrapper, Sherpa
from safe_explore.models import LinearIntervalModel, check_bounding_model
from safe_explore.models.identification import containment_excess, identify_interval_model
from safe_explore.models.monitor import ModelViolationError, ModelViolationMonitor

ENV_ID = "safe_explore/F16Altitude-v0"
if ENV_ID not in registry:  # the package registers it once envs/__init__.py names it
    register(id=ENV_ID, entry_point="safe_explore.envs.f16:F16AltitudeEnv")

P = F16Params()


@pytest.fixture(scope="module")
def env() -> F16AltitudeEnv:
    return F16AltitudeEnv()


def test_gymnasium_checker_and_interface():
    e = gym.make(ENV_ID)
    u = e.unwrapped
    check_env(u, skip_render_check=True)
    obs, info = u.reset(seed=0)
    assert obs.shape == (7,) and u.bounding_model.state_dim == 7
    assert u.bounding_model.n_actions == u.action_space.n == 7
    assert u.perceived_dims == (0, 1) and u.sensor.dims == (0, 1)
    assert u.state_limits.dim == 7 and np.isinf(u.state_limits.lo[[0, 1, 2, 3, 4, 6]]).all()
    np.testing.assert_array_equal(u.filter_state(obs), obs)
    assert obs[ERR] == -info["command_ft"] and 200 <= abs(info["command_ft"]) <= 600


def _rollout(seed: int, actions: np.ndarray) -> np.ndarray:
    e = F16AltitudeEnv()
    obs, info = e.reset(seed=seed)
    rows = [np.append(obs, info["command_ft"])]
    for a in actions:
        obs, r, term, trunc, _ = e.step(int(a))
        rows.append(np.append(obs, r))
        if term or trunc:
            break
    return np.concatenate(rows)


def test_same_seed_same_episode():
    acts = np.random.default_rng(0).integers(0, 7, 300)
    a, b, c = _rollout(3, acts), _rollout(3, acts), _rollout(4, acts)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_fatal_transitions_set_cost(env):
    p = env.params
    # nose-down elevator held: α leaves the envelope (stall side negative)
    env.reset(seed=0)
    for a in [5, 5, 5] + [3] * 600:
        obs, r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert term and info["cost"] == 1.0 and info["fatal_reason"] == "alpha"
    assert r <= p.crash_reward and env.is_fatal(obs)
    # nose-up a little and hold: climbs through the ceiling
    env.reset(seed=0)
    for a in [2] + [3] * 600:
        obs, r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert term and info["cost"] == 1.0 and info["fatal_reason"] == "altitude"
    assert obs[0] >= p.altitude_band_ft


def test_tracking_controller_tracks_without_crash(env):
    c = F16TrackingController()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        while True:
            obs, r, term, trunc, info = env.step(c.action(obs))
            if term or trunc:
                break
        assert not info["fatal"] and abs(obs[ERR]) < 30.0


def test_sensor_sees_the_floor(env):
    env.reset(seed=0)
    s = np.zeros(7)
    assert not env.sensor.read(s).risk_perceived
    s[0] = -env.params.altitude_band_ft + 100.0
    assert env.sensor.read(s).risk_perceived
    # every cell touching the band edge is fatal; the interior's cells are free
    g = env.map_grid
    assert env.sensor.fatal_cells[g.cell_of(np.array([-1000.0, 0.0]))[0]].any()
    assert not env.sensor.fatal_cells[tuple(g.cell_of(np.array([0.0, 0.0])))]


def test_bad_input_is_named(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action set 0..6"):
        env.step(7)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"cmd": 1})
    with pytest.raises(ValueError, match="inside the declared"):
        env.reset(options={"theta": [2.0, 1, 1, 1, 1]})
    with pytest.raises(ValueError, match="unknown plant"):
        F16AltitudeEnv(plant="nonlinear")
    with pytest.raises(ValueError, match="exceed the rate limit"):
        F16Params(rates_deg_s=(-90.0, 0.0, 90.0))


def test_missing_jsbsim_names_the_extra(monkeypatch):
    from safe_explore.envs import f16_jsbsim

    real_import = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "jsbsim":
            raise ImportError("No module named 'jsbsim'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ImportError, match=r"\[jsbsim\]"):
        f16_jsbsim.import_jsbsim()


# --- the linear model and its bounding model -------------------------------------------
def test_linear_data_has_provenance_and_stable_modes():
    rec = load_linear_data()
    prov = rec["provenance"]
    assert "JSBSim" in prov["tool"] and prov["version"].startswith("1.3")
    assert "FGLinearization" in prov["method"] and rec["trim"]["speed_fps"] == pytest.approx(502)
    for re_, im in rec["modes"].values():
        assert re_ < 0 and im > 0
    # the stored model's own eigenvalues
    ev = np.linalg.eigvals(rec["A"][:4, :4])
    assert (ev.real < 0).all()


def _rel(z: tuple[float, float], ref: tuple[float, float]) -> float:
    return abs(complex(*z) - complex(*ref)) / abs(complex(*ref))


def test_eigenvalues_cross_check_stevens_lewis():
    """Task CG (0.30 c̄): both modes within 10 % (complex distance / modulus) of S&L.

    10 % is justified by the remaining, documented differences: weight 20,630 lb vs
    20,500 lb, JSBSim's Mach-dependent turbine thrust vs the textbook's thrust model,
    JSBSim's lift tables (not the textbook's CZ), a vertical offset between CG and the
    aerodynamic reference, and a round rotating Earth; see docs/f16.md. The shipped-CG
    (0.332 c̄) modes are much slower in the short period, and 0.35 c̄ is statically
    unstable: the CG dominates.
    """
    rec = load_linear_data()
    sl = STEVENS_LEWIS_EIGS
    assert rec["trim"]["xcg_fraction"] == pytest.approx(0.30, abs=1e-6)
    assert _rel(rec["modes"]["short_period"], sl["short_period"]) < 0.05
    assert _rel(rec["modes"]["phugoid"], sl["phugoid"]) < 0.10
    sweep = {x["xcg_target"]: x for x in rec["cross_check"]["cg_sweep"]}
    shipped = sweep[None]["modes"]
    assert shipped["short_period"][1] < 0.5 * sl["short_period"][1]
    assert max(v[0] for v in sweep[0.35]["modes"].values()) > 0  # unstable root


def test_expm_matches_scipy():
    th = np.random.default_rng(1).uniform(P.theta_box.lo, P.theta_box.hi, (20, 5))
    M = continuous_matrices(th) * P.dt
    ours = expm_batch(M)
    ref = np.stack([expm(m) for m in M])
    assert np.abs(ours - ref).max() < 1e-13  # well inside MATRIX_MARGIN = 1e-12


def test_enclosure_contains_sampled_hull():
    lo, hi = discrete_enclosure(P)
    slo, shi = sampled_hull(P, n_random=5000)
    assert (lo <= slo).all() and (shi <= hi).all()
    # tightness: the widest entries are overestimated by a few percent only
    w, ws = hi - lo, shi - slo
    big = ws > 0.01
    assert (w[big] / ws[big]).max() < 1.2


def _region() -> tuple[Box, np.ndarray]:
    env = F16AltitudeEnv()
    t0, t1 = env.travel
    step = max(abs(r) for r in P.rates_deg_s) * P.dt
    lo = np.array([-1000, -7, -100, -30, -30, t0 + 3 * step, -1600.0])
    hi = np.array([1000, 18, 100, 30, 30, t1 - 3 * step, 1600.0])
    return Box(lo, hi), np.array([50, 1, 5, 1, 2, 1, 50.0])


def test_bounding_model_sound_100k_one_step():
    region, width = _region()
    rep = check_bounding_model(f16_linear_model(P), f16_true_step(P), region, P.theta_box,
                               P.wind_box, n_boxes=1000, states_per_box=100,
                               max_width=width, steps=1, seed=0)
    assert rep.n_samples >= 100_000 and rep.n_escapes == 0


def test_bounding_model_sound_multi_step():
    region, width = _region()
    rep = check_bounding_model(f16_linear_model(P), f16_true_step(P), region, P.theta_box,
                               P.wind_box, n_boxes=1000, states_per_box=40,
                               max_width=width, steps=3, seed=1)
    assert rep.n_samples >= 100_000 and rep.n_escapes == 0


def test_escapes_only_where_prediction_leaves_servo_travel():
    """Near the stops the servo saturates; every escape has its predicted box outside
    ``state_limits``, which a filter never trusts (docs/methods.md §2, §3)."""
    env = F16AltitudeEnv()
    model, step = f16_linear_model(P), f16_true_step(P)
    rng = np.random.default_rng(2)
    n = 20_000
    s = rng.uniform([-900, -5, -50, -10, -10, env.travel[0], -1500],
                    [900, 15, 50, 10, 10, env.travel[1], 1500], size=(n, 7))
    s[: n // 2, DE] = rng.choice(env.travel, n // 2)  # half of them on a stop
    a = rng.integers(0, 7, n)
    th = rng.uniform(P.theta_box.lo, P.theta_box.hi, (n, 5))
    w = rng.uniform(-P.wind_max, P.wind_max, (n, 1))
    nxt = step(s, a, th, w)
    lo, hi = model.step_arrays(s, s, a)
    escaped = ((nxt < lo) | (nxt > hi)).any(axis=1)
    lim = env.state_limits
    trusted = ((lo >= lim.lo) & (hi <= lim.hi)).all(axis=1)
    assert escaped.any()  # saturation does break the unclipped model…
    assert not (escaped & trusted).any()  # …but never inside the state limits


def test_env_plant_matches_true_step():
    e = F16AltitudeEnv()
    e.reset(seed=5)
    step = f16_true_step(P)
    s = e.state.copy()
    for a in [6, 6, 0, 3, 1]:
        w = e._wind[e._t]
        nxt, *_ = e.step(a)
        ref = step(s[None], np.array([a]), e.theta[None], np.array([[w]]))[0]
        np.testing.assert_allclose(nxt, ref, rtol=1e-12, atol=1e-9)
        s = nxt.copy()


# --- identification and monitoring --------------------------------------------------------
def _linear_transitions(n_episodes: int, seed: int):
    e = F16AltitudeEnv()
    c = F16TrackingController()
    rng = np.random.default_rng(seed)
    S, A, S1 = [], [], []
    for k in range(n_episodes):
        obs, _ = e.reset(seed=seed + k)
        while True:
            a = int(rng.integers(7)) if rng.random() < 0.3 else c.action(obs)
            nxt, _, term, trunc, _ = e.step(a)
            S.append(obs)
            A.append(a)
            S1.append(nxt)
            obs = nxt
            if term or trunc:
                break
    return np.array(S), np.array(A), np.array(S1)


@pytest.mark.parametrize("method", ["interval", "chebyshev"])
def test_identification_contains_its_training_data(method):
    tr = _linear_transitions(3, seed=0)
    model = identify_interval_model(tr, P.actions, margin=0.0, dt=P.dt, method=method)
    assert isinstance(model, LinearIntervalModel)
    assert containment_excess(model, *tr).max() == 0.0
    with pytest.raises(ValueError, match="non-negative"):
        identify_interval_model(tr, P.actions, margin=-1.0)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        identify_interval_model((tr[0], tr[1][:-1], tr[2]), P.actions)


def test_stored_jsbsim_model_loads():
    m = load_identified_model(P)
    assert m.state_dim == 7 and m.n_actions == 7
    with pytest.raises(ValueError, match="regenerate"):
        load_identified_model(F16Params(dt=0.05))


def test_monitor_detects_injected_violation(caplog):
    model = f16_linear_model(P)
    mon = ModelViolationMonitor(model)
    s = np.zeros(7)
    lo, hi = model.step_arrays(s[None], s[None], np.array([3]))
    inside = 0.5 * (lo[0] + hi[0])
    assert mon.observe(s, 3, inside) is None
    bad = inside.copy()
    bad[0] = hi[0, 0] + 5.0  # 5 ft above the predicted altitude
    with caplog.at_level("WARNING"):
        v = mon.observe(s, 3, bad)
    assert v is not None and v.components == (0,) and v.above[0] == pytest.approx(5.0)
    assert mon.n_violations == 1 and mon.n_inflations == 1 and "model violation" in caplog.text
    assert mon.model is not model and mon.check(s, 3, bad) is None  # now contained
    assert mon.model.c_hi[0] >= model.c_hi[0] + 5.0 * 1.5 - 1e-9
    assert mon.summary()["violations"] == 1
    # record-only and raising monitors; off-domain transitions are counted, not checked
    rec = ModelViolationMonitor(model, on_violation="record")
    assert rec.observe(s, 3, bad) is not None and rec.model is model
    with pytest.raises(ModelViolationError):
        ModelViolationMonitor(model, on_violation="raise").observe(s, 3, bad)
    env = F16AltitudeEnv()
    dom = ModelViolationMonitor(model, domain=env.state_limits)
    s_stop = s.copy()
    s_stop[DE] = env.travel[1]
    assert dom.observe(s_stop, 6, bad) is None and dom.n_outside_domain == 1
    with pytest.raises(ModelViolationError, match="non-finite"):
        mon.observe(s, 3, np.full(7, math.nan))


def test_env_monitor_reports_in_info():
    e = F16AltitudeEnv(monitor=True)
    e.reset(seed=0)
    for _ in range(50):
        _, _, term, trunc, info = e.step(3)
        assert info["model_violation"] is False  # the sound model is never violated
        if term or trunc:
            break
    assert e.monitor.n_violations == 0 and e.monitor.n_checked > 0



HOLD_FIRST = np.array([3, 2, 4, 1, 5, 0, 6])  # ranking: hold the elevator, then small rates


def test_model_violation_reaches_the_filter_as_model_update():
    """Monitored linear plant, SHERPA through the wrapper. With the sound model no step says
    ``"model_update"``; with a too-tight model (no room for the gust) the monitor flags and
    inflates it, that step's ``info["model_update"]`` carries the inflated model and the
    wrapper re-binds the filter to it."""

    def filtered(bounding_model=None):
        base = F16AltitudeEnv(monitor=True, bounding_model=bounding_model)
        filt = Sherpa(base.safety_spec(), seed=0)
        return SafetyFilterWrapper(base, filt), filt

    # no violation: no event, the filter keeps the env's (unchanged) model
    env, filt = filtered()
    sound = env.unwrapped.bounding_model
    _, info = env.reset(seed=0)
    assert "model_update" not in info
    for _ in range(100):
        _, _, term, trunc, info = env.step(HOLD_FIRST)
        assert info["model_violation"] is False and "model_update" not in info
        if term or trunc:
            break
    assert env.unwrapped.monitor.n_violations == 0 and env.unwrapped.monitor.n_checked > 0
    assert filt.model is sound and env.unwrapped.bounding_model is sound

    # a deliberately too-tight model: violations reach the filter as model updates
    mid = 0.5 * (sound.c_lo + sound.c_hi)  # the affine term without the gust's width
    tight = LinearIntervalModel(sound.A_lo, sound.A_hi, sound.B_lo, sound.B_hi, mid, mid,
                                sound.actions, sound.dt)
    env, filt = filtered(tight)
    _, info = env.reset(seed=0)
    assert "model_update" not in info and filt.model is tight
    updates = 0
    for _ in range(100):
        _, _, term, trunc, info = env.step(HOLD_FIRST)
        if "model_update" in info:
            updates += 1
            assert info["model_violation"] is True
            assert info["model_update"] is env.unwrapped.bounding_model
        else:
            assert info["model_violation"] is False
        assert filt.model is env.unwrapped.bounding_model  # re-bound at the same step
        if term or trunc:
            break
    assert updates > 0 and updates == env.unwrapped.monitor.n_inflations
    assert filt.model is env.unwrapped.bounding_model and filt.model is not tight
    assert filt.search.model is filt.model
