"""Gymnasium wrapper running any :class:`SafetyFilter` between an agent and an env.

The one path from an agent to a filtered env (the experiments take it too).
``step(action)`` accepts an action index or a best-first ranking (1-D integer array) of
actions; the filter picks the action to execute and the env steps with it. After every
``reset`` and ``step`` the wrapper hands the filter the env's events
(:meth:`SafetyFilter.handle_info`: sensor reading, model update, envelope), so a filter
never reads the env.

``info["safety"]`` is the decision (:meth:`Decision.as_dict`: ``proposed``, ``action``,
``mode``, …) plus ``executed``, the action actually sent to the env: an off-policy
learner must store *that* action with the transition. The reward returned is the one the
learner should see (:meth:`SafetyFilter.shape_reward`; the env's own reward is
``info["env_reward"]``).

:meth:`SafetyFilterWrapper.action_masks` is the hook of sb3-contrib's ``MaskablePPO``
(and any masking learner): the actions the filter would approve now
(:meth:`SafetyFilter.action_mask`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_explore.filters.base import SafetyFilter


class SafetyFilterWrapper(gym.Wrapper):
    """Wrap ``env`` with ``safety_filter`` (built from ``env.unwrapped.safety_spec()``)."""

    def __init__(self, env: gym.Env, safety_filter: SafetyFilter) -> None:
        super().__init__(env)
        if not isinstance(safety_filter, SafetyFilter):
            raise TypeError(f"safety_filter must be a SafetyFilter, got "
                            f"{type(safety_filter).__name__}")
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError("SafetyFilterWrapper needs a Discrete action space")
        if safety_filter.n_actions != env.action_space.n:
            raise ValueError(f"filter has {safety_filter.n_actions} actions, env has "
                             f"{env.action_space.n}")
        self.safety_filter = safety_filter
        self._obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.safety_filter.reset(obs)
        self.safety_filter.handle_info(info)
        self._obs = np.asarray(obs, dtype=np.float64)
        return obs, info

    def step(self, action: Any):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        executed, decision = self.safety_filter.decide(self._obs, action)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self.safety_filter.handle_info(info)
        self._obs = np.asarray(obs, dtype=np.float64)
        info = dict(info)
        info["safety"] = decision.as_dict() | {"executed": executed}
        info["env_reward"] = float(reward)
        shaped = self.safety_filter.shape_reward(float(reward), info)
        return obs, shaped, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """Bool ``(n_actions,)``: the actions the filter would approve at the current state,
        each proposed alone (:meth:`SafetyFilter.action_mask`; exact: stepping with one of
        them executes it). When it would approve none (it is about to execute its backup),
        every action is allowed: any proposal then leads to the filter's own choice, and a
        masking policy needs at least one allowed action."""
        if self._obs is None:
            raise RuntimeError("call reset() before action_masks()")
        mask = np.asarray(self.safety_filter.action_mask(self._obs), dtype=bool)
        return mask if mask.any() else np.ones_like(mask)
