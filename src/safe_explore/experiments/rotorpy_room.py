"""Filtered episodes of ``safe_explore/RotorpyRoom-v0`` (docs/rotorpy.md).

:func:`run_rotorpy_episodes` flies episodes of the rotorpy Crazyflie room under a filter
with a random, sticky or adversarial agent (discrete or continuous) and counts fatal
episodes, ``stuck`` steps, interventions, monitor violations and the steps flown.
Needs the ``[rotorpy]`` extra.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from safe_explore.agents.continuous import (
    ContinuousRandomAgent,
    ContinuousStickyAgent,
    continuous_adversarial_agent_for,
)
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import StickyRandomAgent, adversarial_agent_for
from safe_explore.envs.rotorpy_room import RotorpyRoomEnv
from safe_explore.filters import SafetyFilterWrapper, make_filter

__all__ = ["AGENTS", "make_agent", "run_rotorpy_episodes"]

#: the agents :func:`run_rotorpy_episodes` takes
AGENTS = ("random", "sticky", "adversarial")


def make_agent(kind: str, env: RotorpyRoomEnv, seed: int) -> Any:
    """The ``kind`` agent (:data:`AGENTS`) for ``env``'s action space, seeded with
    ``seed`` (the adversaries aim at :meth:`RotorpyRoomEnv.nearest_hazard` through
    :meth:`RotorpyRoomEnv.nominal_next_positions`)."""
    if kind not in AGENTS:
        raise ValueError(f"agent must be one of {AGENTS}, got {kind!r}")
    if env.continuous:
        spec_box = env.safety_spec().input_box
        assert spec_box is not None
        if kind == "random":
            return ContinuousRandomAgent(spec_box, seed=seed)
        if kind == "sticky":
            return ContinuousStickyAgent(spec_box, seed=seed)
        return continuous_adversarial_agent_for(env)
    n = int(env.action_space.n)  # type: ignore[attr-defined]
    if kind == "random":
        return RandomAgent(n, seed=seed)
    if kind == "sticky":
        return StickyRandomAgent(n, seed=seed)
    return adversarial_agent_for(env, seed=seed)


def run_rotorpy_episodes(filter_name: str, agent: str, seeds: Iterable[int], *,
                         max_steps: int = 100, continuous: bool = False,
                         env: RotorpyRoomEnv | None = None, filter_seed: int = 0,
                         settings: Any = None) -> dict[str, Any]:
    """Episodes (one per reset seed) under ``filter_name`` with ``agent``.

    Returns counts: ``episodes``, ``fatal`` (episodes that ended in the fatal set),
    ``contact_between`` (episodes with an inner-step contact), ``goals``, ``stuck``
    (steps), ``interventions`` (steps not approved), ``steps``, ``violations`` (monitor
    model violations), ``decision_ms`` (per-step filter times, list) and ``wall_s``.
    The agent of episode ``k`` is seeded with its reset seed; the filter with
    ``filter_seed``. ``env``: an env to reuse (its ``max_steps`` is set).
    """
    base = env or RotorpyRoomEnv(max_steps=max_steps, continuous=continuous)
    base.max_steps = int(max_steps)
    f = make_filter(filter_name, base.safety_spec(), settings, seed=filter_seed)
    wrapped = SafetyFilterWrapper(base, f)
    out: dict[str, Any] = dict.fromkeys(("episodes", "fatal", "contact_between", "goals",
                                         "stuck", "interventions", "steps", "violations"), 0)
    times: list[float] = []
    t0 = time.perf_counter()
    for seed in seeds:
        act = make_agent(agent, base, int(seed))
        obs, _ = wrapped.reset(seed=int(seed))
        out["episodes"] += 1
        contact = False
        done = False
        while not done:
            proposal = act.act(obs) if base.continuous else act.rank_actions(obs)
            obs, _, term, trunc, info = wrapped.step(proposal)
            s = info["safety"]
            times.append(float(s.get("decision_ms", np.nan)))
            out["steps"] += 1
            out["stuck"] += s["mode"] == "stuck"
            out["interventions"] += s["mode"] != "approved"
            out["violations"] += info.get("model_violation") is not None
            contact |= bool(info["contact_between"])
            done = term or trunc
        out["fatal"] += bool(info["fatal"])
        out["goals"] += bool(info["goal_reached"])
        out["contact_between"] += contact
        if hasattr(act, "end_episode"):
            act.end_episode()
    out["wall_s"] = time.perf_counter() - t0
    out["decision_ms"] = times
    return out
