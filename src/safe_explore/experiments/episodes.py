"""The filtered learning loop shared by the experiments: one agent, one filter, one env.

Per step: the agent ranks its actions, the filter chooses what to execute, the env steps,
and the agent learns from the *executed* action (delayed one step so that SARSA sees the
next executed action). Episode ``e`` of job seed ``s`` resets the env with seed
``10_000 * s + e``, so every filter and agent with the same seed meets the same obstacle
layouts and parameter draws.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from safe_explore.agents.base import Agent
from safe_explore.filters.base import MODES, Decision, SafetyFilter


@dataclass
class EpisodeLog:
    """Per-episode figures; ``trajectory`` rows are ``(x, z, mode index)`` when recorded."""

    fatal: int
    goal: int
    ret: float
    steps: int
    interventions: int
    modes: dict[str, int]
    decision_ms: list[float] = field(default_factory=list)
    trajectory: list[list[float]] | None = None


def run_episode(env, agent: Agent, safety_filter: SafetyFilter, seed: int,
                record_trajectory: bool = False, learn: bool = True,
                on_step: Callable[[np.ndarray, Decision, dict], None] | None = None
                ) -> EpisodeLog:
    """Run one episode; returns its :class:`EpisodeLog`.

    ``on_step(next_obs, decision, info)`` (optional) sees every transition, for
    experiment-specific figures (tracking error, model violations).
    """
    obs, _ = env.reset(seed=seed)
    safety_filter.reset(obs, env)
    modes = dict.fromkeys(MODES, 0)
    log = EpisodeLog(0, 0, 0.0, 0, 0, modes, [], [] if record_trajectory else None)
    pending = None  # (obs, action, reward, next_obs)
    done = False
    while not done:
        action, dec = safety_filter.decide(obs, agent.rank_actions(obs))
        if pending is not None and learn:
            agent.update(*pending, terminated=False, next_action=action)
        nxt, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(nxt, dec, info)
        modes[dec.mode] += 1
        log.interventions += int(dec.intervened)
        log.decision_ms.append(dec.decision_ms)
        if log.trajectory is not None:
            log.trajectory.append([float(obs[0]), float(obs[1]), MODES.index(dec.mode)])
        log.fatal += int(info.get("cost", 0.0) > 0)
        log.goal += int(bool(info.get("goal_reached", False)))
        log.ret += float(reward)
        log.steps += 1
        pending = (obs, action, safety_filter.shape_reward(float(reward), info), nxt)
        obs = nxt
        done = terminated or truncated
        if done and learn:
            agent.update(*pending, terminated=terminated, next_action=None)
    if log.trajectory is not None:
        log.trajectory.append([float(obs[0]), float(obs[1]), -1])
    if learn:
        agent.end_episode()
    return log
