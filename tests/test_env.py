import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.envs import Quadrotor2DEnv


def test_registered_env_passes_gymnasium_checker():
    env = gym.make("safe_explore/Quadrotor2D-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.bounding_model.state_dim == 4
    env.reset(seed=0)
    assert env.unwrapped.sensor.fatal_cells.any()  # walls at least


def _rollout(seed, actions):
    env = Quadrotor2DEnv()
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return np.concatenate(out), env.obstacles.lo.copy()


def test_same_seed_same_episode():
    acts = np.random.default_rng(0).integers(0, 9, 100)
    a, oa = _rollout(3, acts)
    b, ob = _rollout(3, acts)
    c, oc = _rollout(4, acts)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(oa, ob)
    assert oa.shape != oc.shape or not np.array_equal(oa, oc)


def test_crash_sets_cost_and_terminates():
    env = Quadrotor2DEnv()
    env.reset(seed=0)
    for _ in range(200):
        _, r, term, trunc, info = env.step(1)  # full thrust down
        if term:
            break
    assert term and info["cost"] == 1.0 and info["fatal"] and r < -5


def test_out_of_range_action_is_named():
    env = Quadrotor2DEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action set 0..8"):
        env.step(9)


def test_render_rgb_array():
    env = Quadrotor2DEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3
