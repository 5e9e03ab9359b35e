"""The planar quadrotor under the inner attitude loop: the law, the sound closed-loop model
(sampled against the env's own physics and a tight ODE solve), mutants that must escape,
and the setpoint env (safe_explore.envs.planar_quadrotor_setpoint)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.envs.planar_quadrotor import PlanarQuadrotorParams, planar_quadrotor_model
from safe_explore.envs.planar_quadrotor_params import planar_quadrotor_vertex_scenarios
from safe_explore.envs.planar_quadrotor_setpoint import (
    SETPOINT_TABLE,
    PlanarQuadrotorSetpointEnv,
    setpoint_law,
    setpoint_physics,
)
from safe_explore.models.planar_quadrotor_setpoint import (
    SetpointClosedLoopModel,
    SetpointLaw,
    attitude_matrices,
)

P = PlanarQuadrotorParams()
LAW = setpoint_law(P)
K = 5
#: the figure-8's constraint box, slightly inside, where boxes are sampled
CENTRE_LO = np.array([-1.8, -1.8, 0.2, -1.8, -0.18, -0.9])
CENTRE_HI = np.array([1.8, 1.8, 1.8, 1.8, 0.18, 0.9])
RADIUS = np.array([0.05, 0.05, 0.05, 0.05, 0.01, 0.05])


def _model(**kw) -> SetpointClosedLoopModel:
    return SetpointClosedLoopModel(planar_quadrotor_model(P), LAW, K, SETPOINT_TABLE, **kw)


def _boxes(rng: np.random.Generator, n: int, wide: bool = False):
    c = rng.uniform(CENTRE_LO, CENTRE_HI, (n, 6))
    r = rng.uniform(0.0, 1.0, (n, 6)) * RADIUS * (4.0 if wide else 1.0)
    r[rng.random(n) < 0.1] = 0.0  # some point states
    uc = rng.uniform(-1, 1, (n, 2))
    ur = rng.uniform(0.0, 0.1, (n, 2)) * (rng.random((n, 1)) < 0.5)
    return c - r, c + r, np.clip(uc - ur, -1, 1), np.clip(uc + ur, -1, 1)


def _plants(rng: np.random.Generator, n: int, vertices: bool):
    """``(m, I_yy)`` and per-period wind: at the declared box's vertices or inside."""
    if vertices:
        m = rng.choice(P.mass_bounds, n)
        inertia = rng.choice(P.inertia_bounds, n)
        w = rng.choice([-P.wind_max, P.wind_max], (n, 1, 2)).repeat(K, axis=1)
    else:
        m = rng.uniform(*P.mass_bounds, n)
        inertia = rng.uniform(*P.inertia_bounds, n)
        w = rng.uniform(-P.wind_max, P.wind_max, (n, K, 2))
    return m, inertia, w


def escapes(model: SetpointClosedLoopModel, seed: int, n: int, reps: int = 4,
            wide: bool = False) -> int:
    """Sampled transitions (``n`` boxes × ``reps`` draws, half at the vertices) of the
    env's physics that leave some box of the model's tube."""
    rng = np.random.default_rng(seed)
    lo, hi, ulo, uhi = _boxes(rng, n, wide)
    tlo, thi = model.tube_inputs(lo, hi, ulo, uhi)
    out = 0
    for rep in range(reps):
        x, u = rng.uniform(lo, hi), rng.uniform(ulo, uhi)
        corner = rng.random((n, 6)) < 0.3  # some at the box's corners
        x = np.where(corner, np.where(rng.random((n, 6)) < 0.5, lo, hi), x)
        m, inertia, w = _plants(rng, n, vertices=rep % 2 == 0)
        traj, _ = setpoint_physics(x, u, m, inertia, w, P, LAW, K)
        out += int(((traj < tlo) | (traj > thi)).any(axis=(1, 2)).sum())
    return out


# --- the law ---------------------------------------------------------------------------------
def test_law_is_affine_attitude_map():
    """Unclipped, θ̈ = (I_nom/I_yy) θ̈_cmd exactly: one period of the plant moves (θ, θ̇)
    by the affine map M(a) z + b(a) θ_ref."""
    rng = np.random.default_rng(1)
    n = 50
    s = rng.uniform(CENTRE_LO, CENTRE_HI, (n, 6))
    u = rng.uniform(-1, 1, (n, 2))
    inertia = rng.uniform(*P.inertia_bounds, n)
    out, thrust = setpoint_physics(s, u, np.full(n, P.mass), inertia, np.zeros((n, 2)), P,
                                   LAW, 1)
    assert (thrust > 0).all() and (thrust < P.t_max).all()
    a = LAW.inertia_nom / inertia
    d, kt, kw = P.dt, LAW.k_theta, LAW.k_omega
    th_ref = u[:, 0] * LAW.theta_ref_max
    acc = a * (kt * (th_ref - s[:, 4]) - kw * s[:, 5])
    np.testing.assert_allclose(out[:, 0, 4], s[:, 4] + d * s[:, 5] + d * d / 2 * acc,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:, 0, 5], s[:, 5] + d * acc, rtol=0, atol=1e-10)
    # the collective: T1 + T2 = m_nom (g + a_z) / cos θ
    np.testing.assert_allclose(thrust[:, 0].sum(-1),
                               P.mass * (P.g + u[:, 1] * LAW.a_z_max) / np.cos(s[:, 4]),
                               rtol=1e-12)


def test_law_closed_loop_contracts():
    """The chosen gains: ‖S M(a)^5 S⁻¹‖_∞ < 1 at a's ends and nominal (S scales θ by the
    0.2 rad and θ̇ by the 1 rad/s limits), the enclosures' upper bound included."""
    p_lo, p_hi, *_ = attitude_matrices(LAW, P.dt, _model().a_bounds, K, 8)
    s = np.array([1 / 0.2, 1.0])
    mag = np.maximum(np.abs(p_lo[K]), np.abs(p_hi[K])) * s[:, None] / s[None, :]
    assert mag.sum(axis=-1).max() < 0.95


def test_law_rejects_bad_settings():
    with pytest.raises(ValueError, match="a_z_max"):
        SetpointLaw(mass_nom=0.027, inertia_nom=1.4e-5, arm=0.04, g=9.8, t_max=0.3,
                    a_z_max=12.0)
    with pytest.raises(ValueError, match="k_theta"):
        setpoint_law(P, k_theta=-1.0)
    with pytest.raises(ValueError, match="periods"):
        SetpointClosedLoopModel(planar_quadrotor_model(P), LAW, 0, SETPOINT_TABLE)
    with pytest.raises(ValueError, match="attitude"):
        _model(attitude="bogus")
    with pytest.raises(ValueError, match="normalised setpoints"):
        SetpointClosedLoopModel(planar_quadrotor_model(P), LAW, K, SETPOINT_TABLE * 2)


# --- soundness -------------------------------------------------------------------------------
def test_model_sound_sampled():
    """10^5 sampled transitions (2.5e4 boxes × 4 draws, vertices and inside) of the env's
    own physics: none leaves its tube box."""
    assert escapes(_model(), seed=11, n=25_000) == 0


def test_model_sound_under_saturation():
    """Wide boxes at steep setpoints and tilted starts: where the law's thrusts may clip
    the model takes the generic path; still no escape, and those boxes are coarser."""
    rng = np.random.default_rng(12)
    n = 4000
    lo = np.tile([0.0, 0.0, 1.0, 0.0, 1.2, -6.0], (n, 1)) + rng.uniform(-0.05, 0, (n, 6))
    hi = lo + rng.uniform(0, 0.1, (n, 6))
    u = np.tile([-1.0, 1.0], (n, 1))
    model = _model()
    tlo, thi = model.tube_inputs(lo, hi, u, u)
    x = rng.uniform(lo, hi)
    m, inertia, w = _plants(rng, n, vertices=True)
    traj, thrust = setpoint_physics(x, u, m, inertia, w, P, LAW, K)
    assert ((thrust == 0.0) | (thrust == P.t_max)).any()  # the clip acts
    assert not ((traj < tlo) | (traj > thi)).any()


def test_model_matches_tight_ode_solution():
    """A subset against scipy's solve_ivp (DOP853, rtol 1e-12) of the exact flow with the
    law's thrusts held per period: inside the tube."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(13)
    n = 60
    lo, hi, ulo, uhi = _boxes(rng, n)
    tlo, thi = _model().tube_inputs(lo, hi, ulo, uhi)
    x0, u = rng.uniform(lo, hi), rng.uniform(ulo, uhi)
    m, inertia, w = _plants(rng, n, vertices=True)
    for i in range(n):
        s = x0[i].copy()
        r = LAW.setpoint(u[i][None])
        for j in range(K):
            t = LAW.thrusts(s[None], r)[0]
            acc, alpha = t.sum() / m[i], P.arm * (t[1] - t[0]) / (np.sqrt(2) * inertia[i])
            fx, fz = w[i, j] / m[i]

            def rhs(_t, y, acc=acc, alpha=alpha, fx=fx, fz=fz):
                return [y[1], np.sin(y[4]) * acc + fx, y[3], np.cos(y[4]) * acc - P.g + fz,
                        y[5], alpha]

            s = solve_ivp(rhs, (0.0, P.dt), s, method="DOP853", rtol=1e-12,
                          atol=1e-13).y[:, -1]
            assert (s >= tlo[i, j]).all() and (s <= thi[i, j]).all(), (i, j)


def test_mutant_nominal_inertia_escapes():
    """Mutant: the attitude matrices at the nominal a = 1 instead of the interval: the
    same sampler finds escapes (so the soundness test can fail)."""
    model = _model()
    model._p_lo, model._p_hi, model._c_lo, model._c_hi, model._margin = attitude_matrices(
        LAW, P.dt, (1.0, 1.0), K, 1)
    assert escapes(model, seed=11, n=5000, reps=2) > 100


def test_mutant_no_wind_escapes():
    """Mutant: the inner model without the declared wind (the re-boxed translation
    without one of its margins): the sampler, whose wind is at W's vertices on half the
    draws, finds escapes."""
    from dataclasses import replace

    inner = planar_quadrotor_model(replace(P, wind_mean_max=0.0, wind_gust_max=0.0))
    model = SetpointClosedLoopModel(inner, LAW, K, SETPOINT_TABLE)
    assert escapes(model, seed=14, n=5000, reps=2) > 10


def test_exact_composition_beats_reboxing():
    """Composing the attitude maps exactly keeps (θ, θ̇) narrower than re-boxing every
    period (the contraction the kernel needs)."""
    rng = np.random.default_rng(15)
    lo, hi, ulo, uhi = _boxes(rng, 500)
    e = _model().step_inputs(lo, hi, ulo, uhi)
    r = _model(attitude="rebox").step_inputs(lo, hi, ulo, uhi)
    we, wr = (e[1] - e[0])[:, 4:], (r[1] - r[0])[:, 4:]
    assert (np.median(wr, axis=0) > 1.5 * np.median(we, axis=0)).all()


@pytest.mark.slow
def test_model_sound_sampled_million():
    """10^6 sampled transitions (2.5e5 boxes × 4 draws, wider boxes on half): 0 escapes."""
    assert escapes(_model(), seed=21, n=125_000) == 0
    assert escapes(_model(), seed=22, n=125_000, wide=True) == 0


# --- the env ---------------------------------------------------------------------------------
def test_env_check_env_and_spec():
    from gymnasium.utils.env_checker import check_env

    env = PlanarQuadrotorSetpointEnv()
    check_env(env, skip_render_check=True)
    spec = env.safety_spec()
    assert spec.dt == pytest.approx(0.1) and spec.model is env.tube_model
    assert env.tube_model.held is env.bounding_model
    assert env.max_steps == 60 and spec.input_box is not None
    assert len(planar_quadrotor_vertex_scenarios(P)) == 16


def test_env_gym_make_registered_id():
    """The package registers the env under its id (envs/__init__.py): ``gym.make``
    builds it and steps."""
    import gymnasium as gym

    import safe_explore.envs  # noqa: F401  (registers the ids)

    env_id = PlanarQuadrotorSetpointEnv.ENV_ID
    assert env_id == "safe_explore/PlanarQuadrotorSetpoint-v0" and env_id in gym.registry
    env = gym.make(env_id)
    env.reset(seed=0)
    _, _, term, trunc, info = env.step(env.action_space.sample())
    assert info["t"] == 1 and not term and not trunc
    env.close()


def test_env_step_matches_physics_and_seeds():
    """A step is ``periods`` control periods of setpoint_physics (no gusts under a
    scenario's wind); same seed, same numbers."""
    vx = planar_quadrotor_vertex_scenarios(P)[5]
    runs = []
    for _ in range(2):
        env = PlanarQuadrotorSetpointEnv()
        s0, _ = env.reset(seed=3, options={"scenario": vx})
        s1, *_ = env.step(np.array([0.5, -0.5], dtype=np.float32))
        runs.append((s0, s1))
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    traj, _ = setpoint_physics(runs[0][0][None], np.array([[0.5, -0.5]]), vx.theta[:1],
                               vx.theta[1:], vx.wind[None], P, LAW, K)
    np.testing.assert_allclose(traj[0, -1], runs[0][1], rtol=0, atol=1e-12)


def test_env_rejects_bad_actions():
    env = PlanarQuadrotorSetpointEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="normalised setpoint"):
        env.step(np.array([2.0, 0.0]))
    with pytest.raises(ValueError, match="periods"):
        PlanarQuadrotorSetpointEnv(periods=0)
