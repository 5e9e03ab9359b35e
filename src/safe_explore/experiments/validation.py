"""Checks and common fields shared by the experiments' config dataclasses."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar


def check_choices(kind: str, values: Sequence[str], known: Iterable[str]) -> None:
    """Every value is known and there is at least one (``ValueError`` naming the culprit)."""
    known = tuple(known)
    if not values:
        raise ValueError(f"need at least one {kind}")
    for v in values:
        if v not in known:
            raise ValueError(f"unknown {kind} {v!r}; choose one of: {', '.join(known)}")


def check_run_size(episodes: int, max_steps: int, seeds: Sequence[int]) -> None:
    """Positive episode count and step limit, at least one seed."""
    if not seeds:
        raise ValueError("need at least one seed")
    if episodes < 1 or max_steps < 1:
        raise ValueError("episodes and max_steps must be >= 1")


@dataclass(frozen=True)
class TabularExperimentConfig:
    """Fields every tabular-agent experiment has; subclasses set ``FILTER_NAMES`` and may
    redeclare fields to change their defaults (``bins`` is the agent's discretisation)."""

    FILTER_NAMES: ClassVar[tuple[str, ...]] = ()

    agents: tuple[str, ...] = ("qlearning",)
    filters: tuple[str, ...] = ("none",)
    episodes: int = 200
    seeds: tuple[int, ...] = (0, 1)
    max_steps: int = 400
    bins: tuple[int, ...] = ()
    alpha: float = 0.2
    gamma: float = 0.98
    epsilon: float = 0.2
    executor: str = "process"
    workers: int | None = None

    def __post_init__(self) -> None:
        from safe_explore.agents import AGENT_NAMES

        check_choices("agent", self.agents, AGENT_NAMES)
        check_choices("filter", self.filters, self.FILTER_NAMES)
        check_run_size(self.episodes, self.max_steps, self.seeds)
