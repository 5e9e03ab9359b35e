"""Stress-test agents: proposals that push a safety filter harder than a uniform one.

- :class:`StickyRandomAgent` holds a random action for several steps (long constant
  pushes build up speed, where a uniform random agent mostly jitters in place);
- :class:`AdversarialAgent` proposes first the action whose nominal next position is
  nearest the nearest hazard (it heads for the fatal set on purpose);
  :func:`adversarial_agent_for` wires it to the quadrotor and the F-16 envs.

Neither learns; both draw all randomness from their own seeded ``rng``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_explore.agents.base import NonLearningAgent

__all__ = ["AdversarialAgent", "StickyRandomAgent", "adversarial_agent_for"]


def _is_int(v: Any) -> bool:
    return not isinstance(v, bool | np.bool_) and isinstance(v, int | np.integer)


class StickyRandomAgent(NonLearningAgent):
    """Holds a uniformly random action for a uniformly random number of steps.

    Args:
        n_actions: number of discrete actions.
        seed: seed of the agent's private generator (same seed, same sequence).
        hold: inclusive range ``(lo, hi)`` of the hold length in steps, ``1 <= lo <= hi``.
        obs_dim: expected observation dimension, or None to accept any 1-D observation.

    Every :meth:`rank_actions` call is one step of the hold: when the hold is used up it
    draws a new action and a new length in ``hold``; the ranking is the held action, then
    the others in a random order. :meth:`end_episode` restarts the hold. ε is fixed at 1
    (it never exploits anything learned).
    """

    def __init__(self, n_actions: int, seed: int | None = None,
                 hold: tuple[int, int] = (5, 20), *, obs_dim: int | None = None):
        super().__init__(n_actions=n_actions, seed=seed, obs_dim=obs_dim)
        try:
            lo, hi = hold
        except (TypeError, ValueError) as exc:
            raise ValueError(f"hold must be a pair (lo, hi) of integers, got {hold!r}") from exc
        if not (_is_int(lo) and _is_int(hi)):
            raise ValueError(f"hold must be a pair (lo, hi) of integers, got {hold!r}")
        if not 1 <= lo <= hi:
            raise ValueError(f"hold = ({lo}, {hi}) must satisfy 1 <= lo <= hi")
        self.hold = (int(lo), int(hi))
        self.epsilon = 1.0
        self.held: int | None = None
        self.remaining = 0

    def _advance(self) -> int:
        if self.remaining <= 0 or self.held is None:
            self.held = int(self.rng.integers(self.n_actions))
            self.remaining = int(self.rng.integers(self.hold[0], self.hold[1] + 1))
        self.remaining -= 1
        return self.held

    def preferences(self, obs: ArrayLike) -> NDArray[np.float64]:
        """1 for the held action, 0 elsewhere (all 0 before the first step); no draw."""
        self.validate_obs(obs)
        prefs = np.zeros(self.n_actions, dtype=np.float64)
        if self.held is not None:
            prefs[self.held] = 1.0
        return prefs

    def rank_actions(self, obs: ArrayLike) -> NDArray[np.int64]:
        """The held action first, then the others in a uniformly random order (int64)."""
        self.validate_obs(obs)
        a = self._advance()
        rest = np.delete(np.arange(self.n_actions, dtype=np.int64), a)
        return np.concatenate([[a], self.rng.permutation(rest)]).astype(np.int64)

    def end_episode(self) -> None:
        """Restart the hold: the next step draws a new action and length."""
        self.held = None
        self.remaining = 0

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Accepts a dict from `state_dict`; ε stays 1."""
        super().load_state_dict(d)
        self.epsilon = 1.0


class AdversarialAgent(NonLearningAgent):
    """Ranks actions by how close their nominal next position comes to the nearest hazard.

    Args:
        n_actions: number of discrete actions.
        hazard: ``hazard(obs) -> (d,)``, the nearest hazard point (e.g. the nearest point
            of an obstacle or a wall to the vehicle's position).
        predict: ``predict(obs) -> (n_actions, d)``, the nominal next position per action.
        seed: seed of the generator that breaks ties.
        obs_dim: expected observation dimension, or None to accept any 1-D observation.

    ``preferences(obs)`` is minus the Euclidean distance from each predicted position to
    the hazard point; :meth:`rank_actions` is best-first (ε = 0) with ties broken by the
    seeded ``rng``. ValueError when a callable returns a non-finite value or a wrong shape.
    """

    def __init__(self, n_actions: int, hazard: Callable[[np.ndarray], ArrayLike],
                 predict: Callable[[np.ndarray], ArrayLike], seed: int | None = None, *,
                 obs_dim: int | None = None):
        super().__init__(n_actions=n_actions, seed=seed, obs_dim=obs_dim)
        if not callable(hazard):
            raise ValueError(f"hazard must be callable, got {type(hazard).__name__}")
        if not callable(predict):
            raise ValueError(f"predict must be callable, got {type(predict).__name__}")
        self.hazard = hazard
        self.predict = predict
        self.epsilon = 0.0

    def preferences(self, obs: ArrayLike) -> NDArray[np.float64]:
        """``-|predict(obs)[a] - hazard(obs)|`` per action, float64 ``(n_actions,)``."""
        x = self.validate_obs(obs)
        h = np.asarray(self.hazard(x), dtype=np.float64)
        if h.ndim != 1 or h.shape[0] < 1:
            raise ValueError(f"hazard(obs) must return a point of shape (d,), got {h.shape}")
        pred = np.asarray(self.predict(x), dtype=np.float64)
        if pred.shape != (self.n_actions, h.shape[0]):
            raise ValueError(f"predict(obs) must return shape ({self.n_actions}, "
                             f"{h.shape[0]}) (n_actions, d of the hazard point), "
                             f"got {pred.shape}")
        if not (np.isfinite(h).all() and np.isfinite(pred).all()):
            raise ValueError("hazard(obs) and predict(obs) must be finite")
        return -np.linalg.norm(pred - h, axis=1)


def adversarial_agent_for(env: Any, seed: int | None = None) -> AdversarialAgent:
    """An :class:`AdversarialAgent` wired to a task env (wrappers are looked through).

    - ``Quadrotor2DEnv``: the nearest wall or obstacle point (``nearest_hazard``) against
      the nominal next positions (``nominal_next_positions``: θ at the centre of Θ, no
      wind);
    - ``F16AltitudeEnv``: the nearest bound of the altitude band (``nearest_hazard``,
      ft) against the nominal next ``Δh`` per elevator rate (``nominal_next_states``);
      the α envelope is not targeted.

    Any env whose unwrapped object has ``nearest_hazard`` and one of those predictions is
    wired the same way (duck typing: this module imports no env). Other envs: ValueError
    (build an :class:`AdversarialAgent` directly).
    """
    base = getattr(env, "unwrapped", env)
    hazard = getattr(base, "nearest_hazard", None)
    if hazard is None or not hasattr(base, "action_space"):
        raise ValueError(f"no adversarial wiring for {type(base).__name__}: it has no "
                         "nearest_hazard(state); build AdversarialAgent(n_actions, hazard, "
                         "predict) directly")
    obs_dim = int(base.observation_space.shape[0])
    if hasattr(base, "nominal_next_positions"):
        predict = base.nominal_next_positions
    elif hasattr(base, "nominal_next_states"):
        def predict(obs: np.ndarray) -> np.ndarray:
            k = int(np.size(hazard(obs)))  # the hazard's components lead the state
            return base.nominal_next_states(obs)[:, :k]
    else:
        raise ValueError(f"no adversarial wiring for {type(base).__name__}: it has neither "
                         "nominal_next_positions nor nominal_next_states")
    return AdversarialAgent(int(base.action_space.n), hazard, predict, seed, obs_dim=obs_dim)
