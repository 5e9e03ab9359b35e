"""The ``penalty`` baseline: no filtering; the learner is told about fatal transitions only
through a large negative reward (the "optimisation criterion" family of safe RL). It
changes the reward the agent learns from via :meth:`PenaltyFilter.shape_reward`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_explore.boxes import Box
from safe_explore.filters.base import NoFilter
from safe_explore.spec import SafetySpec


@dataclass(frozen=True)
class PenaltyConfig:
    """``penalty`` settings: ``crash_penalty`` added to the reward of a fatal transition."""

    crash_penalty: float = -100.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.crash_penalty):
            raise ValueError("crash_penalty must be finite")


class PenaltyFilter(NoFilter):
    """Pass-through with a crash penalty added to the learner's reward."""

    name = "penalty"

    def __init__(self, n_actions: int, state_dim: int, config: PenaltyConfig | None = None,
                 input_box: Box | None = None) -> None:
        super().__init__(n_actions, state_dim, input_box)
        self.config = config if config is not None else PenaltyConfig()
        self.crash_penalty = float(self.config.crash_penalty)

    @classmethod
    def from_spec(cls, spec: SafetySpec, config: PenaltyConfig | None = None
                  ) -> PenaltyFilter:
        """The penalty baseline for a task's spec (default: the spec's ``penalty`` preset)."""
        dim = spec.observation_dim if spec.observation_dim is not None else spec.model.state_dim
        return cls(spec.n_actions, dim,
                   config if config is not None else PenaltyConfig(**spec.preset(cls.name)),
                   spec.input_box)

    def shape_reward(self, reward: float, info: dict[str, Any]) -> float:
        return reward + (self.crash_penalty if info.get("cost", 0.0) > 0 else 0.0)
