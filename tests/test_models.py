import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs import (
    QuadrotorParams,
    quadrotor_interval_model,
    quadrotor_linear_model,
    quadrotor_true_step,
)
from safe_explore.interval import sin
from safe_explore.models import IntervalArithmeticModel, LinearIntervalModel, check_bounding_model

P = QuadrotorParams()
REGION = Box(np.array([0.0, 0.0, -2.0, -2.0]), np.array([6.0, 4.0, 2.0, 2.0]))


@pytest.mark.parametrize("factory", [quadrotor_linear_model, quadrotor_interval_model])
@pytest.mark.parametrize("steps", [1, 20])
def test_quadrotor_models_have_zero_escapes(factory, steps):
    report = check_bounding_model(factory(P), quadrotor_true_step(P), REGION, P.theta_box,
                                  P.wind_box, n_boxes=1000, states_per_box=100, steps=steps,
                                  max_width=0.3, seed=steps)
    assert report.n_samples >= 100_000
    assert report.n_escapes == 0, report


def test_checker_detects_an_unsound_model():
    good = quadrotor_linear_model(P)
    bad = LinearIntervalModel(good.A_lo, good.A_hi, good.B_lo, good.B_hi, 0.5 * good.c_lo,
                              0.5 * good.c_hi, P.actions, P.dt)  # wind bound halved
    report = check_bounding_model(bad, quadrotor_true_step(P), REGION, P.theta_box, P.wind_box,
                                  n_boxes=300, states_per_box=50, seed=1)
    assert report.n_escapes > 0 and report.max_violation > 0


def _pendulum(state, u, theta, w):
    th, om = state
    (g_over_l,) = theta
    dt = 0.05
    om1 = om + dt * (-g_over_l * sin(th) + u[0] + w[0])
    return [th + dt * om1, om1]


def test_nonlinear_pendulum_model_is_sound():
    actions = np.array([[-1.0], [0.0], [1.0]])
    theta, w = Box(np.array([9.0]), np.array([11.0])), Box(np.array([-0.1]), np.array([0.1]))
    model = IntervalArithmeticModel(_pendulum, 2, actions, theta, w, 0.05)

    def true_step(s, a, th, wd):
        return np.stack(_pendulum([s[:, 0], s[:, 1]], [actions[a, 0]], [th[:, 0]], [wd[:, 0]]),
                        axis=-1)

    region = Box(np.array([-np.pi, -3.0]), np.array([np.pi, 3.0]))
    report = check_bounding_model(model, true_step, region, theta, w, n_boxes=1000,
                                  states_per_box=100, steps=5, max_width=0.5)
    assert report.n_samples >= 100_000 and report.n_escapes == 0


def test_rollout_matches_iterated_steps(rng):
    for model in (quadrotor_linear_model(P), quadrotor_interval_model(P)):
        lo = rng.uniform(0, 1, (7, 4))
        box = Box(lo, lo + 0.1)
        seqs = rng.integers(0, 9, (7, 5))
        tube = model.rollout(box, seqs)
        b = box
        for j in range(5):
            b = model.step(b, seqs[:, j])
            np.testing.assert_allclose(tube.lo[:, j], b.lo, rtol=0, atol=1e-12)
            np.testing.assert_allclose(tube.hi[:, j], b.hi, rtol=0, atol=1e-12)
        k3 = model.iterate(box[0], 4, 3)
        np.testing.assert_allclose(k3.lo, model.rollout(box[0], np.full((1, 3), 4)).lo[0, -1])


def test_linear_model_is_tighter_than_natural_inclusion():
    box = Box.from_point(np.array([1.0, 1.0, 0.5, 0.0]))
    seq = np.full((1, 20), 4)
    lin = quadrotor_linear_model(P).rollout(box, seq)
    nat = quadrotor_interval_model(P).rollout(box, seq)
    assert np.all(lin.width[0, -1] <= nat.width[0, -1] + 1e-12)


def test_bad_inputs_are_named():
    model = quadrotor_linear_model(P)
    box = Box.from_point(np.zeros(4))
    with pytest.raises(ValueError, match="action 9 outside the action set 0..8"):
        model.step(box, 9)
    with pytest.raises(ValueError, match="dimension 3"):
        model.step(Box.from_point(np.zeros(3)), 0)
    with pytest.raises(ValueError, match="A must be square"):
        LinearIntervalModel(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 1)),
                            np.zeros((2, 1)), np.zeros(2), np.zeros(2), np.zeros((1, 1)), 0.1)
    with pytest.raises(ValueError, match="lower bound above upper"):
        LinearIntervalModel(np.eye(2), np.eye(2), np.ones((2, 1)), np.zeros((2, 1)),
                            np.zeros(2), np.zeros(2), np.zeros((1, 1)), 0.1)
