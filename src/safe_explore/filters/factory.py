"""Build a safety filter for an environment by name (used by experiments and the CLI)."""

from __future__ import annotations

from typing import Any

from safe_explore.filters.base import NoFilter, SafetyFilter
from safe_explore.filters.baselines import FixedBackupFilter, PenaltyFilter
from safe_explore.filters.optisherpa import OptiSherpa, OptiSherpaConfig
from safe_explore.filters.sherpa import Sherpa, SherpaConfig

FILTER_NAMES = ("none", "penalty", "fixed-backup", "sherpa", "optisherpa")


def make_filter(name: str, env: Any, seed: int | None = None, **settings: Any) -> SafetyFilter:
    """Filter by name; ``settings`` go to the filter's config (unknown keys are errors).

    ``none``: pass-through; ``penalty``: pass-through with ``crash_penalty``;
    ``fixed-backup``: Hans et al. (2008) with the env's ``backup_controller``;
    ``sherpa`` / ``optisherpa``: :class:`SherpaConfig` / :class:`OptiSherpaConfig`.
    """
    try:
        return _make(name, env, seed, settings)
    except TypeError as exc:  # unknown keyword for a filter's config
        raise ValueError(f"bad settings for filter {name!r}: {exc}") from None


def _make(name: str, env: Any, seed: int | None, settings: dict[str, Any]) -> SafetyFilter:
    u = env.unwrapped
    n_actions, state_dim = u.action_space.n, u.bounding_model.state_dim
    if name == "none":
        if settings:
            raise ValueError(f"filter 'none' takes no settings, got {sorted(settings)}")
        return NoFilter(n_actions, state_dim)
    if name == "penalty":
        return PenaltyFilter(n_actions, state_dim, **settings)
    if name == "fixed-backup":
        return FixedBackupFilter.from_env(env, **settings)
    if name == "sherpa":
        return Sherpa.from_env(env, SherpaConfig(seed=seed, **settings))
    if name == "optisherpa":
        return OptiSherpa.from_env(env, OptiSherpaConfig(seed=seed, **settings))
    raise ValueError(f"unknown filter {name!r}; choose one of: {', '.join(FILTER_NAMES)}")
