"""Exploration agents of the dissertation's experiments (tabular, ε-greedy).

Use `make_agent("qlearning" | "sarsa" | "random", ...)` to build one by name.
"""

from __future__ import annotations

from typing import Any

from safe_explore.agents.base import Agent
from safe_explore.agents.continuous import (
    ContinuousAdversarialAgent,
    ContinuousRandomAgent,
    ContinuousStickyAgent,
    continuous_adversarial_agent_for,
)
from safe_explore.agents.discretisation import TileCoder, UniformDiscretiser
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import AdversarialAgent, StickyRandomAgent, adversarial_agent_for
from safe_explore.agents.tabular import QLearningAgent, SarsaAgent, TabularAgent

__all__ = [
    "AGENT_NAMES",
    "AdversarialAgent",
    "Agent",
    "ContinuousAdversarialAgent",
    "ContinuousRandomAgent",
    "ContinuousStickyAgent",
    "QLearningAgent",
    "RandomAgent",
    "SarsaAgent",
    "StickyRandomAgent",
    "TabularAgent",
    "TileCoder",
    "UniformDiscretiser",
    "adversarial_agent_for",
    "continuous_adversarial_agent_for",
    "make_agent",
]

_TABULAR: dict[str, type[TabularAgent]] = {"qlearning": QLearningAgent, "sarsa": SarsaAgent}
AGENT_NAMES: tuple[str, ...] = tuple(sorted([*_TABULAR, "random"]))

# Tabular hyper-parameters that the random agent silently ignores, so one experiment
# config can be shared across agents. Any other keyword is an error.
_TABULAR_HYPER = frozenset({"alpha", "gamma", "epsilon", "epsilon_min", "epsilon_decay",
                            "epsilon_linear_episodes", "q_init"})


def make_agent(
    name: str,
    *,
    n_actions: int,
    discretiser: UniformDiscretiser | None,
    seed: int | None,
    **hyper: Any,
) -> Agent:
    """Build the agent called `name` (one of AGENT_NAMES, case-insensitive).

    `hyper` is forwarded to the tabular constructors (alpha, gamma, epsilon, epsilon_min,
    epsilon_decay, epsilon_linear_episodes, q_init). For "random" the discretiser (may be
    None) only fixes the expected observation dimension and tabular hyper-parameters are
    ignored.
    Raises ValueError for an unknown name, a missing discretiser or an unknown keyword.
    """
    key = name.strip().lower() if isinstance(name, str) else name
    if key == "random":
        unknown = sorted(set(hyper) - _TABULAR_HYPER)
        if unknown:
            raise ValueError(f"unknown hyper-parameter(s) for agent 'random': {', '.join(unknown)}")
        obs_dim = None if discretiser is None else discretiser.dim
        return RandomAgent(n_actions, seed, obs_dim=obs_dim)
    if key in _TABULAR:
        unknown = sorted(set(hyper) - _TABULAR_HYPER)
        if unknown:
            raise ValueError(f"unknown hyper-parameter(s) for agent '{key}': {', '.join(unknown)}")
        if discretiser is None:
            raise ValueError(f"agent '{key}' needs a discretiser, got None")
        return _TABULAR[key](discretiser=discretiser, n_actions=n_actions, seed=seed, **hyper)
    raise ValueError(f"unknown agent {name!r}; choose one of: {', '.join(AGENT_NAMES)}")
