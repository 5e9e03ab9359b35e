"""Uniform random baseline among the exploration agents of the dissertation's experiments."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_explore.agents.base import NonLearningAgent

__all__ = ["RandomAgent"]


class RandomAgent(NonLearningAgent):
    """Proposes actions in a uniformly random order; never learns (ε is fixed at 1).

    Args:
        n_actions: number of discrete actions.
        seed: seed of the agent's private generator.
        obs_dim: expected observation dimension, or None to accept any 1-D observation.
    """

    def __init__(self, n_actions: int, seed: int | None = None, *, obs_dim: int | None = None):
        super().__init__(n_actions=n_actions, seed=seed, obs_dim=obs_dim)
        self.epsilon = 1.0

    def preferences(self, obs: ArrayLike) -> NDArray[np.float64]:
        """All-zero preferences, shape (n_actions,)."""
        self.validate_obs(obs)
        return np.zeros(self.n_actions, dtype=np.float64)

    def rank_actions(self, obs: ArrayLike) -> NDArray[np.int64]:
        """Uniformly random permutation of 0..n_actions-1 (int64)."""
        self.validate_obs(obs)
        return self.rng.permutation(self.n_actions).astype(np.int64)

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Accepts a dict from `state_dict`; ε stays 1."""
        super().load_state_dict(d)
        self.epsilon = 1.0
