"""Abstract base class for the exploration agents of the dissertation's experiments.

Agents are tabular and ε-greedy. Because a safety filter (SHERPA / OptiSHERPA) may reject
the agent's proposal, an agent exposes a full best-first ranking of actions
(`rank_actions`) rather than a single action, and it learns from the action that was
actually executed (`update`), which may differ from its first proposal.

All randomness comes from the agent's own `self.rng`; global numpy seeding is never used.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Agent"]


class Agent(abc.ABC):
    """Base exploration agent over a finite action set {0, ..., n_actions - 1}.

    Args:
        n_actions: number of discrete actions (>= 1).
        seed: seed for the agent's private generator `self.rng` (None = fresh entropy).
        obs_dim: expected observation dimension d; observations must have shape (d,).
            If None, any one-dimensional observation is accepted.

    Subclasses set `self.epsilon` (exploration probability in [0, 1]) and implement
    `preferences` and `update`.
    """

    epsilon: float

    def __init__(self, *, n_actions: int, seed: int | None = None, obs_dim: int | None = None):
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer):
            raise ValueError(f"n_actions must be an integer, got {type(n_actions).__name__}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        if obs_dim is not None and (
            isinstance(obs_dim, bool) or not isinstance(obs_dim, int | np.integer) or obs_dim < 1
        ):
            raise ValueError(f"obs_dim must be a positive integer or None, got {obs_dim!r}")
        self.n_actions = int(n_actions)
        self.obs_dim = None if obs_dim is None else int(obs_dim)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.epsilon = 0.0

    # ------------------------------------------------------------------ validation
    def validate_obs(self, obs: ArrayLike) -> NDArray[np.float64]:
        """Return `obs` as a float64 array of shape (obs_dim,); ValueError if malformed."""
        try:
            x = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"observation is not numeric: {exc}") from exc
        if self.obs_dim is not None and x.shape != (self.obs_dim,):
            raise ValueError(f"observation has shape {x.shape}, expected ({self.obs_dim},)")
        if self.obs_dim is None and x.ndim != 1:
            raise ValueError(f"observation has shape {x.shape}, expected a 1-D array")
        if np.any(np.isnan(x)):
            raise ValueError("observation contains NaN")
        if np.any(np.isinf(x)):
            raise ValueError("observation contains inf")
        return x

    def validate_action(self, action: Any, name: str = "action") -> int:
        """Return `action` as a Python int; ValueError unless an integer in [0, n_actions)."""
        if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
            raise ValueError(f"{name} must be an integer, got {type(action).__name__}")
        if not 0 <= action < self.n_actions:
            raise ValueError(f"{name} {action} outside the action set 0..{self.n_actions - 1}")
        return int(action)

    # ------------------------------------------------------------------ policy
    @abc.abstractmethod
    def preferences(self, obs: ArrayLike) -> NDArray[np.float64]:
        """Action preferences, float64 shape (n_actions,); higher = preferred."""

    def rank_actions(self, obs: ArrayLike) -> NDArray[np.int64]:
        """All action indices, best-first, as proposals to a safety filter.

        With probability `epsilon` the order is a uniformly random permutation; otherwise
        it is descending by `preferences(obs)` with ties broken uniformly at random.
        Exactly one uniform draw decides the branch, then the branch consumes its own draws.
        Returns an int64 permutation of 0..n_actions-1.
        """
        x = self.validate_obs(obs)
        if self.rng.random() < self.epsilon:
            return self.rng.permutation(self.n_actions).astype(np.int64)
        prefs = np.asarray(self.preferences(x), dtype=np.float64)
        tie_keys = self.rng.random(self.n_actions)
        # lexsort: last key is primary -> sort by -prefs, then by random tie key.
        return np.lexsort((tie_keys, -prefs)).astype(np.int64)

    def act(self, obs: ArrayLike) -> int:
        """Exploration-policy action; defined as `rank_actions(obs)[0]`."""
        return int(self.rank_actions(obs)[0])

    def greedy_action(self, obs: ArrayLike) -> int:
        """Lowest-index action of maximal preference (no randomness, no rng draw)."""
        return int(np.argmax(self.preferences(self.validate_obs(obs))))

    # ------------------------------------------------------------------ learning
    @abc.abstractmethod
    def update(
        self,
        obs: ArrayLike,
        action: int,
        reward: float,
        next_obs: ArrayLike,
        terminated: bool,
        next_action: int | None = None,
    ) -> None:
        """One learning step from the EXECUTED transition (obs, action, reward, next_obs).

        `terminated` means a true terminal state (no bootstrap); for a time-limit
        truncation pass False. `next_action` is the action that will be executed in
        `next_obs` (used by on-policy learners).
        """

    def end_episode(self) -> None:  # noqa: B027 - optional hook, deliberately not abstract
        """Hook called once at the end of each episode (e.g. to decay ε)."""

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Learned state as a plain dict of numpy arrays and floats."""
        return {"epsilon": float(self.epsilon)}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore state produced by `state_dict`; ValueError if keys/values are invalid."""
        if "epsilon" not in d:
            raise ValueError("state dict is missing key 'epsilon'")
        eps = float(d["epsilon"])
        if not 0.0 <= eps <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {eps}")
        self.epsilon = eps


class NonLearningAgent(Agent):
    """An agent that never learns: :meth:`update` only validates its inputs (the random
    and stress agents)."""

    def update(
        self,
        obs: ArrayLike,
        action: int,
        reward: float,
        next_obs: ArrayLike,
        terminated: bool,
        next_action: int | None = None,
    ) -> None:
        """No learning; inputs are still validated."""
        self.validate_obs(obs)
        self.validate_obs(next_obs)
        self.validate_action(action)
        if next_action is not None:
            self.validate_action(next_action, name="next_action")
