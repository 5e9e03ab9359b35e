"""Adapters between this library's Gymnasium convention and Safety-Gymnasium's.

Every env of this library (and :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper`
around it) follows Gymnasium: ``step`` returns the 5-tuple ``(obs, reward, terminated,
truncated, info)`` and the step's safety cost is ``info["cost"]`` (1.0 on a fatal
transition, else 0.0). Safety-Gymnasium (and safe-control-gym's constrained setting,
and OmniSafe, which takes Safety-Gymnasium's envs) returns the 6-tuple ``(obs, reward,
cost, terminated, truncated, info)``.

* :class:`SafetyGymnasiumAdapter` (5 -> 6): ``step`` returns the 6-tuple with
  ``cost = info["cost"]``; use it to hand a (filtered) env of this library to a
  Safe-RL learner written for Safety-Gymnasium.
* :class:`FromSafetyGymnasium` (6 -> 5): turns a 6-tuple env into a Gymnasium env whose
  ``info["cost"]`` is the step's cost, so that the filters' wrapper, the experiments'
  loops and any Gymnasium learner run on it (``safety_spec()`` still comes from the
  wrapped env's ``unwrapped``).

``reset`` is unchanged in both (``(obs, info)`` in both conventions). The two are
inverses: ``FromSafetyGymnasium(SafetyGymnasiumAdapter(env))`` steps exactly as ``env``.
Safety-Gymnasium ships the same pair as ``safety_gymnasium.wrappers.SafetyGymnasium2Gymnasium``
and ``Gymnasium2SafetyGymnasium`` with the same ``info["cost"]`` key; these need no
extra dependency.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

__all__ = ["COST_KEY", "FromSafetyGymnasium", "SafetyGymnasiumAdapter"]

#: the ``info`` key holding a step's cost (the Safety-Gymnasium / Gymnasium-conversion name)
COST_KEY = "cost"


def _name(env: gym.Env) -> str:
    spec = getattr(env.unwrapped, "spec", None)
    return getattr(spec, "id", None) or type(env.unwrapped).__name__


class SafetyGymnasiumAdapter(gym.Wrapper):
    """A Gymnasium env (5-tuple, ``info["cost"]``) seen through Safety-Gymnasium's 6-tuple.

    ``step(action) -> (obs, reward, cost, terminated, truncated, info)`` with
    ``cost = float(info["cost"])``; ``info`` is passed on unchanged (it keeps ``"cost"``).
    A step whose ``info`` has no ``"cost"`` is an error naming the env (a missing cost is
    never read as 0).
    """

    # Safety-Gymnasium's 6-tuple is this adapter's purpose, so it cannot match Wrapper.step's
    # 5-tuple return type.
    def step(  # type: ignore[override]
            self, action: Any) -> tuple[Any, SupportsFloat, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        if len(out) != 5:
            raise ValueError(f"{_name(self.env)}: step returned {len(out)} values, expected "
                             "Gymnasium's 5 (obs, reward, terminated, truncated, info)")
        obs, reward, terminated, truncated, info = out
        if COST_KEY not in info:
            raise KeyError(f"{_name(self.env)}: step's info has no {COST_KEY!r} "
                           "(SafetyGymnasiumAdapter needs the step's cost in info['cost'])")
        return obs, reward, float(info[COST_KEY]), terminated, truncated, info


class FromSafetyGymnasium(gym.Wrapper):
    """A Safety-Gymnasium env (6-tuple) as a Gymnasium env with ``info["cost"]``.

    ``step(action) -> (obs, reward, terminated, truncated, info)``; ``info`` is a copy of
    the env's with ``info["cost"] = float(cost)`` (an ``info["cost"]`` the env set itself
    is replaced by the tuple's cost, which is the one Safety-Gymnasium defines).
    """

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        if len(out) != 6:
            raise ValueError(f"{_name(self.env)}: step returned {len(out)} values, expected "
                             "Safety-Gymnasium's 6 (obs, reward, cost, terminated, "
                             "truncated, info)")
        obs, reward, cost, terminated, truncated, info = out
        info = dict(info)
        info[COST_KEY] = float(cost)
        return obs, reward, terminated, truncated, info
