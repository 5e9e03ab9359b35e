"""Adapters to and from Safety-Gymnasium's 6-tuple (envs/safety_gym.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from safe_explore.envs import Quadrotor2DEnv
from safe_explore.envs.safety_gym import FromSafetyGymnasium, SafetyGymnasiumAdapter
from safe_explore.filters import SafetyFilterWrapper, make_filter


class Counter6(gym.Env):
    """A small Safety-Gymnasium-style env: x += action - 1; cost 0.5 per step at x >= 2
    (not fatal: the episode goes on), ends at x == 4 or after 8 steps."""

    def __init__(self):
        self.action_space = gym.spaces.Discrete(3)
        self.observation_space = gym.spaces.Box(-10, 10, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0, 0
        return np.array([self.x], float), {"t": 0}

    def step(self, action):
        self.x += int(action) - 1
        self.t += 1
        cost = 0.5 if self.x >= 2 else 0.0
        return (np.array([self.x], float), 1.0, cost, self.x == 4, self.t >= 8,
                {"t": self.t, "cost": 99.0})  # a stale info["cost"]: the tuple's wins


class Quadrotor6(gym.Env):
    """The quadrotor task re-written in the 6-tuple convention (cost out of info)."""

    def __init__(self):
        self.inner = Quadrotor2DEnv(max_steps=40)
        self.action_space = self.inner.action_space
        self.observation_space = self.inner.observation_space

    def safety_spec(self):
        return self.inner.safety_spec()

    def reset(self, *, seed=None, options=None):
        return self.inner.reset(seed=seed, options=options)

    def step(self, action):
        obs, r, term, trunc, info = self.inner.step(action)
        info = dict(info)
        cost = info.pop("cost")
        return obs, r, cost, term, trunc, info


def test_from_safety_gymnasium_puts_the_cost_into_info():
    env = FromSafetyGymnasium(Counter6())
    env.reset(seed=0)
    costs, steps = [], 0
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(2)
        costs.append(info["cost"])
        assert info["t"] == steps + 1 and r == 1.0
        steps += 1
        done = term or trunc
    assert costs == [0.0, 0.5, 0.5, 0.5] and term and not trunc


def test_adapter_round_trip_is_the_identity_on_the_fake_env():
    a, b = Counter6(), SafetyGymnasiumAdapter(FromSafetyGymnasium(Counter6()))
    a.reset(seed=1)
    b.reset(seed=1)
    for action in (2, 2, 0, 2, 2, 2, 1, 1):
        ra, rb = a.step(action), b.step(action)
        assert len(rb) == 6
        assert ra[0] == rb[0] and ra[1:5] == rb[1:5]
        if ra[3] or ra[4]:
            break


def test_adapter_on_the_filtered_quadrotor_reports_the_env_cost():
    """SafetyGymnasiumAdapter over SafetyFilterWrapper(quadrotor): 6-tuples whose cost is
    the env's info["cost"]; unfiltered with full thrust up the agent crashes (cost 1)."""
    base = Quadrotor2DEnv(max_steps=200)
    env = SafetyGymnasiumAdapter(SafetyFilterWrapper(base, make_filter("none",
                                                                      base.safety_spec())))
    env.reset(seed=3)
    total = 0.0
    for _ in range(200):
        out = env.step(np.arange(9))  # action 0 first, always
        assert len(out) == 6
        obs, r, cost, term, trunc, info = out
        assert cost == info["cost"] and cost == float(info["fatal"])
        total += cost
        if term or trunc:
            break
    assert total == 1.0 and term


def test_quadrotor_in_6_tuple_form_runs_under_sherpa_like_the_original():
    """FromSafetyGymnasium(6-tuple quadrotor) under SHERPA steps exactly like the
    quadrotor itself under SHERPA (same seeds), and its info carries the cost."""
    def run(env):
        env.reset(seed=5)
        rng = np.random.default_rng(0)
        out = []
        for _ in range(25):
            obs, r, term, trunc, info = env.step(rng.permutation(9))
            out.append((obs.copy(), r, info["cost"], info["safety"]["executed"]))
            if term or trunc:
                break
        return out

    direct = Quadrotor2DEnv(max_steps=40)
    six = FromSafetyGymnasium(Quadrotor6())
    a = run(SafetyFilterWrapper(direct, make_filter("sherpa", direct.safety_spec(), seed=0)))
    b = run(SafetyFilterWrapper(six, make_filter("sherpa", six.unwrapped.safety_spec(),
                                                 seed=0)))
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:] == y[1:]


def test_wrong_tuple_lengths_and_missing_cost_are_named():
    with pytest.raises(ValueError, match="expected Safety-Gymnasium's 6"):
        env = FromSafetyGymnasium(Quadrotor2DEnv())
        env.reset(seed=0)
        env.step(4)
    with pytest.raises(ValueError, match="expected Gymnasium's 5"):
        env = SafetyGymnasiumAdapter(Counter6())
        env.reset(seed=0)
        env.step(1)

    class NoCost(Counter6):
        def step(self, action):
            obs, r, _, term, trunc, info = super().step(action)
            return obs, r, term, trunc, {"t": info["t"]}

    env = SafetyGymnasiumAdapter(NoCost())
    env.reset(seed=0)
    with pytest.raises(KeyError, match="NoCost: step's info has no 'cost'"):
        env.step(1)
