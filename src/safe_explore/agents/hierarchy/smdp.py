"""SMDP Q-learning over options (the high level of a hierarchy, docs/methods.md §8).

An option chosen in high-level state ``s`` runs ``τ`` primitive steps and collects the
discounted return ``R = Σ_{i<τ} γ^i r_i``; the update is

    Q(s, o) ← Q(s, o) + α (R + γ^τ max_{o' available in s'} Q(s', o') − Q(s, o)),

without the bootstrap term when the episode terminated during the option. Exploration is
ε-greedy over the options available in ``s``, ties broken at random.
"""

from __future__ import annotations

import numpy as np


class SMDPQLearner:
    """Tabular SMDP Q-learning over ``n_options`` options in ``n_states`` states."""

    def __init__(self, n_states: int, n_options: int, alpha: float = 0.2, gamma: float = 0.99,
                 epsilon: float = 0.1, seed: int | None = None) -> None:
        if int(n_states) < 1 or int(n_options) < 1:
            raise ValueError(f"need n_states, n_options >= 1, got {n_states}, {n_options}")
        for name, v, lo, hi in (("alpha", alpha, 0.0, 1.0), ("gamma", gamma, 0.0, 1.0),
                                ("epsilon", epsilon, 0.0, 1.0)):
            if not lo <= float(v) <= hi or (name == "alpha" and float(v) == 0.0):
                raise ValueError(f"{name} must lie in {'(' if name == 'alpha' else '['}{lo}, "
                                 f"{hi}], got {v!r}")
        self.q = np.zeros((int(n_states), int(n_options)))
        self.alpha, self.gamma, self.epsilon = float(alpha), float(gamma), float(epsilon)
        self.rng = np.random.default_rng(seed)

    def choose(self, state: int, available: np.ndarray) -> int:
        """ε-greedy option among the ``available`` ones (bool ``(n_options,)``; all when
        none is available)."""
        avail = np.flatnonzero(available)
        if avail.size == 0:
            avail = np.arange(self.q.shape[1])
        if self.rng.random() < self.epsilon:
            return int(avail[self.rng.integers(avail.size)])
        vals = self.q[state, avail]
        best = avail[vals == vals.max()]
        return int(best[self.rng.integers(best.size)])

    def greedy(self, state: int, available: np.ndarray) -> int:
        """Lowest-index best available option (no randomness)."""
        avail = np.flatnonzero(available)
        if avail.size == 0:
            avail = np.arange(self.q.shape[1])
        return int(avail[np.argmax(self.q[state, avail])])

    def update(self, state: int, option: int, ret: float, tau: int, next_state: int,
               next_available: np.ndarray | None, terminated: bool) -> None:
        """One SMDP update (see the module docstring); ``next_available`` None = all."""
        if tau < 1:
            raise ValueError(f"an option runs at least one step, got tau={tau}")
        target = float(ret)
        if not terminated:
            row = self.q[next_state]
            if next_available is not None and np.any(next_available):
                row = row[np.asarray(next_available, dtype=bool)]
            target += self.gamma ** tau * float(row.max())
        self.q[state, option] += self.alpha * (target - self.q[state, option])
