"""Tabular Q-learning and SARSA: the exploration agents of the dissertation's experiments.

Both are ε-greedy over a Q table indexed by a `UniformDiscretiser` state and learn from
the action actually executed (after any safety-filter override).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_explore.agents.base import Agent
from safe_explore.agents.discretisation import UniformDiscretiser

__all__ = ["QLearningAgent", "SarsaAgent", "TabularAgent"]


def _check_range(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    ok = (lo < v if lo_open else lo <= v) and v <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ValueError(f"{name} must be in {bracket}{lo}, {hi}], got {value!r}")
    return v


class TabularAgent(Agent):
    """ε-greedy agent with a Q table of shape (n_states, n_actions), float64.

    Args:
        discretiser: maps observations of shape (d,) to states in [0, n_states).
        n_actions: number of discrete actions.
        alpha: step size, 0 < alpha <= 1.
        gamma: discount factor, 0 <= gamma <= 1.
        epsilon: initial exploration probability, 0 <= epsilon <= 1.
        epsilon_min: floor for ε decay, 0 <= epsilon_min <= 1.
        epsilon_decay: factor applied to ε at each `end_episode`, 0 < decay <= 1.
            ε never increases: if ε is already below `epsilon_min` it is left unchanged.
        epsilon_linear_episodes: if given (an int >= 1), ε instead falls linearly from
            `epsilon` to `epsilon_min` over this many episodes (Stable-Baselines3's DQN
            schedule, counted in episodes) and `epsilon_decay` is not used.
        q_init: initial value of every Q entry (finite; optimistic if > 0).
        seed: seed of the agent's private generator.
    """

    def __init__(
        self,
        *,
        discretiser: UniformDiscretiser,
        n_actions: int,
        alpha: float = 0.2,
        gamma: float = 0.98,
        epsilon: float = 0.2,
        epsilon_min: float = 0.02,
        epsilon_decay: float = 0.995,
        epsilon_linear_episodes: int | None = None,
        q_init: float = 0.0,
        seed: int | None = None,
    ) -> None:
        if not isinstance(discretiser, UniformDiscretiser):
            raise ValueError(
                f"discretiser must be a UniformDiscretiser, got {type(discretiser).__name__}"
            )
        super().__init__(n_actions=n_actions, seed=seed, obs_dim=discretiser.dim)
        self.discretiser = discretiser
        self.alpha = _check_range("alpha", alpha, 0.0, 1.0, lo_open=True)
        self.gamma = _check_range("gamma", gamma, 0.0, 1.0)
        self.epsilon = _check_range("epsilon", epsilon, 0.0, 1.0)
        self.epsilon_min = _check_range("epsilon_min", epsilon_min, 0.0, 1.0)
        self.epsilon_decay = _check_range("epsilon_decay", epsilon_decay, 0.0, 1.0, lo_open=True)
        if epsilon_linear_episodes is not None and (
                isinstance(epsilon_linear_episodes, bool)
                or not isinstance(epsilon_linear_episodes, (int, np.integer))
                or epsilon_linear_episodes < 1):
            raise ValueError("epsilon_linear_episodes must be an int >= 1 or None, got "
                             f"{epsilon_linear_episodes!r}")
        #: ε's decrement per episode under the linear schedule (None: exponential decay)
        self.epsilon_step: float | None = (
            None if epsilon_linear_episodes is None
            else max(0.0, self.epsilon - self.epsilon_min) / int(epsilon_linear_episodes))
        try:
            q0 = float(q_init)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"q_init must be a number, got {q_init!r}") from exc
        if not math.isfinite(q0):
            raise ValueError(f"q_init must be finite, got {q_init!r}")
        self.q_init = q0
        self.q: NDArray[np.float64] = np.full(
            (discretiser.n_states, self.n_actions), q0, dtype=np.float64
        )

    def state_index(self, obs: ArrayLike) -> int:
        """Validated discrete state index of `obs`."""
        return self.discretiser.index(self.validate_obs(obs))

    def preferences(self, obs: ArrayLike) -> NDArray[np.float64]:
        """Copy of Q(s, ·), shape (n_actions,)."""
        return self.q[self.state_index(obs)].copy()

    def _check_transition(
        self, obs: ArrayLike, action: Any, reward: float, next_obs: ArrayLike
    ) -> tuple[int, int, float, int]:
        s = self.state_index(obs)
        a = self.validate_action(action)
        try:
            r = float(reward)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"reward must be a number, got {reward!r}") from exc
        if not math.isfinite(r):
            raise ValueError(f"reward must be finite, got {reward!r}")
        s_next = self.state_index(next_obs)
        return s, a, r, s_next

    def _td_update(self, s: int, a: int, target: float) -> None:
        self.q[s, a] += self.alpha * (target - self.q[s, a])

    def update(
        self,
        obs: ArrayLike,
        action: int,
        reward: float,
        next_obs: ArrayLike,
        terminated: bool,
        next_action: int | None = None,
    ) -> None:
        """TD update of Q(s, action) towards ``r + γ · bootstrap`` (``r`` if terminated)."""
        s, a, r, s_next = self._check_transition(obs, action, reward, next_obs)
        a_next = None if next_action is None else self.validate_action(next_action,
                                                                        name="next_action")
        target = r if terminated else r + self.gamma * self._bootstrap(s_next, a_next)
        self._td_update(s, a, target)

    def _bootstrap(self, s_next: int, next_action: int | None) -> float:
        """Value of the next state used in the TD target (subclass hook)."""
        raise NotImplementedError

    def end_episode(self) -> None:
        """ε ← max(epsilon_min, ε · epsilon_decay) (or ε − the linear schedule's step),
        never increasing ε."""
        if self.epsilon > self.epsilon_min:
            nxt = (self.epsilon * self.epsilon_decay if self.epsilon_step is None
                   else self.epsilon - self.epsilon_step)
            self.epsilon = max(self.epsilon_min, nxt)

    def state_dict(self) -> dict[str, Any]:
        """{'q': copy of the Q table (n_states, n_actions), 'epsilon': float}."""
        d = super().state_dict()
        d["q"] = self.q.copy()
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore Q table and ε; ValueError on missing keys, wrong shape or non-finite Q."""
        if "q" not in d:
            raise ValueError("state dict is missing key 'q'")
        q = np.array(d["q"], dtype=np.float64)
        if q.shape != self.q.shape:
            raise ValueError(f"q has shape {q.shape}, expected {self.q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q contains NaN or inf")
        super().load_state_dict(d)
        self.q = q


class QLearningAgent(TabularAgent):
    """Off-policy Q-learning: target r + γ max_a' Q(s', a'), or r if terminated."""

    def _bootstrap(self, s_next: int, next_action: int | None) -> float:
        return float(np.max(self.q[s_next]))


class SarsaAgent(TabularAgent):
    """On-policy SARSA: target r + γ Q(s', next_action), or r if terminated.

    If `next_action` is None (e.g. the next action is not known yet), the target falls
    back to expected SARSA under the current ε-greedy policy:
    r + γ [(1 - ε) max_a' Q(s', a') + ε mean_a' Q(s', a')].
    """

    def _bootstrap(self, s_next: int, next_action: int | None) -> float:
        q_next = self.q[s_next]
        if next_action is not None:
            return float(q_next[next_action])
        return (1.0 - self.epsilon) * float(np.max(q_next)) + self.epsilon * float(
            np.mean(q_next))
