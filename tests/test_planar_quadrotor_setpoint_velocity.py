"""Velocity setpoints for the planar quadrotor: the law, the interval-linear closed-loop
model (sampled against the env's own physics at the vertices of the declared box and
inside), a mutant that must escape, the premise check and the env option
(safe_explore.models.planar_quadrotor_velocity, envs.planar_quadrotor_setpoint)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.envs.planar_quadrotor import PlanarQuadrotorParams
from safe_explore.envs.planar_quadrotor_setpoint import (
    SETPOINT_TABLE,
    PlanarQuadrotorSetpointEnv,
    setpoint_physics,
    velocity_law,
    velocity_linear_model,
)
from safe_explore.models.planar_quadrotor_velocity import (
    HORIZONTAL,
    VERTICAL,
    VelocityLinearModel,
    VelocitySetpointLaw,
)

P = PlanarQuadrotorParams()
LAW = velocity_law(P)
K = 5
MODEL = velocity_linear_model(P, LAW, K)
LIM_LO = np.maximum(np.array(P.constraint_lo), MODEL.valid_lo)
LIM_HI = np.minimum(np.array(P.constraint_hi), MODEL.valid_hi)


def escapes(model: VelocityLinearModel, seed: int, n: int) -> tuple[int, int]:
    """``(escapes, checked)``: of ``n`` sampled transitions of the env's physics (states in
    the valid region ∩ the figure-8 box, 30 % of components at its faces, setpoints in
    ``[-1, 1]²``, half the plants at the vertices of the declared ``(m, I_yy, F)`` box,
    the rest inside with the wind redrawn every period) whose premise holds (every
    period start in the valid region), those that leave some period's box of the model."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(LIM_LO, LIM_HI, (n, 6))
    face = rng.random((n, 6)) < 0.3
    s = np.where(face, np.where(rng.random((n, 6)) < 0.5, LIM_LO, LIM_HI), s)
    u = rng.uniform(-1, 1, (n, 2))
    u = np.where(rng.random((n, 2)) < 0.3, np.sign(u), u)
    half = n // 2
    m = np.concatenate([rng.choice(P.mass_bounds, half), rng.uniform(*P.mass_bounds, n - half)])
    inertia = np.concatenate([rng.choice(P.inertia_bounds, half),
                              rng.uniform(*P.inertia_bounds, n - half)])
    w = np.concatenate([rng.choice([-P.wind_max, P.wind_max], (half, 1, 2)).repeat(K, axis=1),
                        rng.uniform(-P.wind_max, P.wind_max, (n - half, K, 2))])
    traj, _ = setpoint_physics(s, u, m, inertia, w, P, LAW, K)
    starts = np.concatenate([s[:, None], traj[:, :-1]], axis=1)
    premise = ((starts >= model.valid_lo) & (starts <= model.valid_hi)).all(axis=(1, 2))
    bad = np.zeros(n, dtype=bool)
    for j in range(1, K + 1):
        mdl = model.period_model(j, SETPOINT_TABLE)
        lo, hi = mdl.step_inputs(s, s, u, u)
        bad |= ((traj[:, j - 1] < lo) | (traj[:, j - 1] > hi)).any(axis=1)
    return int((bad & premise).sum()), int(premise.sum())


def test_law_tracks_velocity_and_clips():
    """θ_ref = kv (vx_ref − ẋ), a_z = kvz (vz_ref − ż), clipped to the attitude law's
    ranges; held, the velocity converges to the setpoint (nominal plant, no wind)."""
    st = np.zeros((3, 6))
    st[1, 1], st[2, 3] = 5.0, -5.0
    r = LAW.attitude_setpoints(st, LAW.setpoint(np.array([[1.0, 1.0]] * 3)))
    assert np.allclose(r[0], [LAW.k_vx * LAW.vx_max, LAW.k_vz * LAW.vz_max])
    assert r[1, 0] == -LAW.attitude.theta_ref_max and r[2, 1] == LAW.attitude.a_z_max
    s = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    for _ in range(60):
        traj, _ = setpoint_physics(s, np.array([[1.0, -1.0]]), np.array([P.mass]),
                                   np.array([P.inertia]), np.zeros((1, 2)), P, LAW, K)
        s = traj[:, -1]
    assert abs(s[0, 1] - LAW.vx_max) < 0.05 and abs(s[0, 3] + LAW.vz_max) < 0.05


def test_model_is_sound_on_sampled_transitions():
    """10^5 sampled transitions of the env's physics (vertices and inside of the declared
    box): 0 escape any period's box; most samples meet the premise."""
    out, checked = escapes(MODEL, seed=11, n=100_000)
    assert out == 0
    assert checked > 50_000


def test_nominal_model_escapes():
    """Mutant: K, q and a at their nominal values, no disturbance: escapes."""
    nominal = velocity_linear_model(P, LAW, K, nominal=True)
    out, _ = escapes(nominal, seed=12, n=10_000)
    assert out > 100


@pytest.mark.slow
def test_model_is_sound_on_a_million_transitions():
    """10^6 sampled transitions: 0 escapes."""
    total = 0
    for seed in range(100, 110):
        total += escapes(MODEL, seed=seed, n=100_000)[0]
    assert total == 0


def test_valid_boxes_and_subsystems():
    """The premise check: a box at the θ limit under a tilting setpoint fails, hover
    passes; the horizontal and vertical sub-systems are closed (the 6-D map is their
    product), a coupled selection is refused."""
    lo = np.array([[0.0, 0.0, 1.0, 0.0, -0.01, -0.01], [0.0, 1.4, 1.0, 0.0, 0.19, 0.9]])
    hi = lo + 0.01
    ok = MODEL.valid_boxes(lo, hi, SETPOINT_TABLE, LIM_LO, LIM_HI)
    assert ok[0].all() and not ok[1].all()
    h = MODEL.period_model(K, SETPOINT_TABLE[::3, :1], *HORIZONTAL[:1], inputs=(0,))
    v = MODEL.period_model(K, SETPOINT_TABLE[:3, 1:], *VERTICAL[:1], inputs=(1,))
    assert h.state_dim == 4 and v.state_dim == 2
    with pytest.raises(ValueError, match="coupled"):
        MODEL.period_model(K, SETPOINT_TABLE[:, :1], (0, 1, 4), inputs=(0,))


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="k_vx"):
        velocity_law(P, k_vx=-1.0)
    with pytest.raises(ValueError, match="unclipped"):
        velocity_law(P, k_vx=1.0)
    with pytest.raises(ValueError, match="clip a thrust"):
        VelocityLinearModel(velocity_law(P, a_z_max=9.0, k_vz=10.0), P.dt, P.physics_dt,
                            P.mass_bounds, P.inertia_bounds, P.wind_max)
    with pytest.raises(ValueError, match="setpoints"):
        PlanarQuadrotorSetpointEnv(setpoints="speed")
    with pytest.raises(ValueError, match="VelocitySetpointLaw"):
        PlanarQuadrotorSetpointEnv(setpoints="velocity", law=LAW.attitude)
    with pytest.raises(ValueError, match="SetpointLaw"):
        VelocitySetpointLaw(attitude=None)  # type: ignore[arg-type]


def test_velocity_env_checks_and_is_seeded():
    """check_env passes; same seed, same episode; the spec's model is the 6-D linear map
    and its limits the figure-8 box ∩ the valid region."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    env = PlanarQuadrotorSetpointEnv(setpoints="velocity")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the unbounded observation space
        check_env(env, skip_render_check=True)
    from safe_explore.spec import SpecError

    with pytest.raises(SpecError, match="valid region"):
        env.safety_spec()  # the model's premise is not one the filters check
    assert env.bounding_model.state_dim == 6 and env.periods * env.params.dt == \
        pytest.approx(0.1)
    assert np.allclose(env.spec_limits.hi, LIM_HI)

    def run(seed: int) -> np.ndarray:
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        return np.array([env.step(rng.uniform(-1, 1, 2).astype(np.float32))[0]
                         for _ in range(5)])

    assert np.array_equal(run(3), run(3))
