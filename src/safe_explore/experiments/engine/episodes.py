"""The filtered learning loop shared by the experiments: one agent on a filtered env.

The env is a :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper` (the path users
take). Per step: the agent ranks its actions, the wrapper's filter chooses what to execute
and the env steps; the agent learns from the *executed* action
(``info["safety"]["executed"]``) and the reward the filter shapes for it, delayed one step
so that SARSA sees the next executed action. Episode ``e`` of job seed ``s`` resets the env
with seed ``10_000 * s + e``, so every filter and agent with the same seed meets the same
obstacle layouts and parameter draws.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safe_explore.agents.base import Agent
from safe_explore.filters.base import MODES
from safe_explore.filters.wrapper import SafetyFilterWrapper
from safe_explore.spec import INFO_MODEL_VIOLATION


@dataclass
class EpisodeLog:
    """Per-episode figures; ``trajectory`` rows are ``(x, z, mode index)`` when recorded.

    ``fatal`` counts the transitions with ``info["cost"] > 0``; ``cost`` is the sum of
    ``info["cost"]`` (Safety-Gymnasium's episodic cost) and ``violation_steps`` the number
    of steps with a positive cost (on this library's tasks, where the only cost is a
    fatal transition that ends the episode, both equal ``fatal``; an env with graded or
    non-terminal costs makes them differ). ``model_violations`` counts the steps where the
    wrapper's run-time monitor saw the measured state leave the box the model predicted
    (``info["model_violation"]``: the plant left the declared bounds)."""

    fatal: int
    goal: int
    ret: float
    steps: int
    interventions: int
    modes: dict[str, int]
    decision_ms: list[float] = field(default_factory=list)
    trajectory: list[list[float]] | None = None
    cost: float = 0.0
    violation_steps: int = 0
    model_violations: int = 0
    #: per step, the filter's whole time: decision plus events (a model update's rebuild)
    filter_ms: list[float] = field(default_factory=list)


def run_episode(env: SafetyFilterWrapper, agent: Agent, seed: int,
                record_trajectory: bool = False, learn: bool = True,
                on_step: Callable[[np.ndarray, dict[str, Any], dict], None] | None = None,
                options: dict[str, Any] | None = None, single_action: bool = False,
                veto_penalty: float | None = None) -> EpisodeLog:
    """Run one episode of ``agent`` on the filtered ``env``; returns its :class:`EpisodeLog`.

    ``on_step(next_obs, decision, info)`` (optional) sees every transition, for
    experiment-specific figures (tracking error, model violations); ``decision`` is
    ``info["safety"]``. ``options`` go to ``env.reset`` (e.g. a scenario);
    ``single_action``: the agent proposes only its first choice instead of its ranking.
    ``veto_penalty``: when the filter does not execute the agent's first choice, the agent
    also learns that choice as a terminal transition with this reward (the shield's
    "punishment" of an unsafe proposal); None (default): the agent learns only from the
    executed action. Without it, a tabular agent whose first choice is always vetoed never
    updates that choice's value, and keeps proposing it.
    """
    if not isinstance(env, SafetyFilterWrapper):
        raise TypeError("run_episode needs a SafetyFilterWrapper (wrap the env with its filter)")
    obs, _ = env.reset(seed=seed, options=options)
    modes: dict[str, int] = dict.fromkeys(MODES, 0)
    log = EpisodeLog(0, 0, 0.0, 0, 0, modes, [], [] if record_trajectory else None)
    pending = None  # (obs, executed action, shaped reward, next_obs)
    done = False
    while not done:
        ranking = agent.rank_actions(obs)
        nxt, shaped, terminated, truncated, info = env.step(
            ranking[:1] if single_action else ranking)
        dec = info["safety"]
        action = int(dec["executed"])
        if pending is not None and learn:
            agent.update(*pending, terminated=False, next_action=action)
        if veto_penalty is not None and learn and int(ranking[0]) != action:
            agent.update(obs, int(ranking[0]), float(veto_penalty), obs, terminated=True)
        if on_step is not None:
            on_step(nxt, dec, info)
        modes[dec["mode"]] += 1
        log.interventions += int(dec["intervened"])
        log.decision_ms.append(dec["decision_ms"])
        log.filter_ms.append(dec.get("filter_ms", dec["decision_ms"]))
        if log.trajectory is not None:
            log.trajectory.append([float(obs[0]), float(obs[1]), MODES.index(dec["mode"])])
        cost = float(info.get("cost", 0.0))
        log.fatal += int(cost > 0)
        log.cost += cost
        log.violation_steps += int(cost > 0)
        log.model_violations += int(info.get(INFO_MODEL_VIOLATION) is not None)
        log.goal += int(bool(info.get("goal_reached", False)))
        log.ret += info["env_reward"]
        log.steps += 1
        pending = (obs, action, float(shaped), nxt)
        obs = nxt
        done = terminated or truncated
        if done and learn:
            agent.update(*pending, terminated=terminated, next_action=None)
    if log.trajectory is not None:
        log.trajectory.append([float(obs[0]), float(obs[1]), -1])
    if learn:
        agent.end_episode()
    return log
