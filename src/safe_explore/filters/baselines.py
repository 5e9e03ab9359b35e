"""Competitor baselines with the filter interface (issue 3, Ch.2 comparison).

- :class:`PenaltyFilter` (``penalty``): no filtering; the learner is told about fatal
  transitions only through a large negative reward (the "optimisation criterion" family of
  safe RL). It changes the reward the agent learns from via :meth:`shape_reward`.
- :class:`FixedBackupFilter` (``fixed-backup``), after Hans et al. (2008): a safety
  function labels the agent's action unsafe when the box it leads to is not known-safe,
  or when the a-priori backup controller, simulated from that box, does not keep the
  predicted boxes known-safe for ``horizon`` steps; an unsafe action is replaced by the
  backup controller's action. A-priori knowledge it needs that SHERPA does not: a backup
  controller (a feedback law, e.g. brake-and-hover) that is safe from every state the
  safety function labels safe. The controller is applied open-loop along the box centres
  when checking (the check is a heuristic, not a proof).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from safe_explore.boxes import Box
from safe_explore.filters.backups import BackupSearch
from safe_explore.filters.base import Decision, NoFilter, SafetyFilter, as_ranking, validate_state
from safe_explore.filters.closeness import VisitedSet
from safe_explore.geometry.grid import Grid
from safe_explore.models.base import BoundingModel
from safe_explore.perception.knowledge_map import KnowledgeMap


class PenaltyFilter(NoFilter):
    """Pass-through with a crash penalty added to the learner's reward."""

    name = "penalty"

    def __init__(self, n_actions: int, state_dim: int, crash_penalty: float = -100.0) -> None:
        super().__init__(n_actions, state_dim)
        self.crash_penalty = float(crash_penalty)

    def shape_reward(self, reward: float, info: dict[str, Any]) -> float:
        return reward + (self.crash_penalty if info.get("cost", 0.0) > 0 else 0.0)


class FixedBackupFilter(SafetyFilter):
    """Classic safety-function + a-priori backup controller scheme (Hans et al. 2008)."""

    name = "fixed-backup"

    def __init__(self, model: BoundingModel, grid: Grid, perceived_dims, state_limits: Box,
                 controller: Callable[[np.ndarray], int], horizon: int = 20) -> None:
        super().__init__(model.n_actions, model.state_dim)
        self.model = model
        self.map = KnowledgeMap(grid)
        # BackupSearch provides the batched known-safe test; V and candidates are unused
        self._check = BackupSearch(model, self.map, tuple(perceived_dims), state_limits,
                                   VisitedSet(np.ones(model.state_dim)), 1, 1, 1, 0,
                                   np.random.default_rng(0))
        self.controller = controller
        self.horizon = int(horizon)
        self.sensor = None
        self._env: Any = None
        self.last_risk = False

    @classmethod
    def from_env(cls, env: Any, horizon: int = 20) -> FixedBackupFilter:
        u = env.unwrapped
        return cls(u.bounding_model, u.map_grid, getattr(u, "perceived_dims", (0, 1)),
                   u.state_limits, u.backup_controller, horizon)

    def reset(self, state, env=None) -> None:
        validate_state(state, self.state_dim)
        if env is not None:
            self.sensor = env.unwrapped.sensor
            self._env = env.unwrapped
        if self.sensor is None:
            raise ValueError("fixed-backup needs a sensor: pass env= to reset()")
        self.map.reset()

    def _safe_under_controller(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        for _ in range(self.horizon):
            if not self._check.safe_boxes(lo[None], hi[None])[0]:
                return False
            a = np.array([self.controller(0.5 * (lo + hi))])
            lo, hi = self.model.step_arrays(lo[None], hi[None], a)
            lo, hi = lo[0], hi[0]
        return bool(self._check.safe_boxes(lo[None], hi[None])[0])

    def decide(self, state, proposal):
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        ranking = as_ranking(proposal, self.n_actions)
        if self.sensor is None:
            raise ValueError("fixed-backup decide() called before reset()")
        model = getattr(self._env, "bounding_model", None)
        if model is not None and model is not self.model:  # inflated after a violation
            self.model = self._check.model = model
        reading = self.sensor.read(s)
        self.map.update(reading)
        self.last_risk = reading.risk_perceived
        a = int(ranking[0])
        lo, hi = self.model.step_arrays(s[None], s[None], np.array([a]))
        if self._safe_under_controller(lo[0], hi[0]):
            act, mode = a, "approved"
        else:
            act, mode = int(self.controller(s)), "backup"
        ms = (time.perf_counter() - t0) * 1e3
        return act, Decision(a, act, mode, 1, 0, ms, bool(self.last_risk))
