"""Build a safety filter for an environment by name (used by experiments and the CLI)."""

from __future__ import annotations

from typing import Any

from safe_explore.filters.base import NoFilter, SafetyFilter
from safe_explore.filters.sherpa import Sherpa, SherpaConfig

FILTER_NAMES = ("none", "sherpa")


def make_filter(name: str, env: Any, seed: int | None = None, **settings: Any) -> SafetyFilter:
    """``"none"`` (pass-through) or ``"sherpa"`` (``settings`` go to :class:`SherpaConfig`)."""
    u = env.unwrapped
    if name == "none":
        if settings:
            raise ValueError(f"filter 'none' takes no settings, got {sorted(settings)}")
        return NoFilter(u.action_space.n, u.observation_space.shape[0])
    if name == "sherpa":
        return Sherpa.from_env(env, SherpaConfig(seed=seed, **settings))
    raise ValueError(f"unknown filter {name!r}; choose one of: {', '.join(FILTER_NAMES)}")
