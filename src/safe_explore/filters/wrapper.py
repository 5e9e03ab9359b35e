"""Gymnasium wrapper running any :class:`SafetyFilter` between an agent and an env.

``step(action)`` accepts an action index or a best-first ranking (1-D integer array) of
actions; the filter picks the action to execute from it and the decision is reported in
``info["safety"]`` (a :meth:`Decision.as_dict`), with ``info["safety"]["executed"]``
the action actually sent to the env. The filter is reset with the env on ``reset()``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_explore.filters.base import SafetyFilter


class SafetyFilterWrapper(gym.Wrapper):
    """Wrap ``env`` (which must expose what the filter needs) with ``safety_filter``."""

    def __init__(self, env: gym.Env, safety_filter: SafetyFilter) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError("SafetyFilterWrapper needs a Discrete action space")
        if safety_filter.n_actions != env.action_space.n:
            raise ValueError(f"filter has {safety_filter.n_actions} actions, env has "
                             f"{env.action_space.n}")
        self.safety_filter = safety_filter
        self._obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.safety_filter.reset(obs, self.env)
        self._obs = np.asarray(obs, dtype=np.float64)
        return obs, info

    def step(self, action: Any):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        executed, decision = self.safety_filter.decide(self._obs, action)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self._obs = np.asarray(obs, dtype=np.float64)
        info = dict(info)
        info["safety"] = decision.as_dict() | {"executed": executed}
        return obs, reward, terminated, truncated, info
