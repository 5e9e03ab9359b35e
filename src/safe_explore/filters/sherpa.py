"""SHERPA: Safety Handling Exploration with Risk Perception Algorithm (METHODS.md §4).

Per step, at measured state ``s_k`` holding a backup ``b^k`` valid from ``s_k``:

1. perceive (update the knowledge map with ``R(s_k)``); add ``s_k`` to ``V`` when the
   held backup is non-empty (or at the episode start);
2. the agent proposes ``a`` (or a ranking, tried in order up to ``max_proposals``; when
   the ranking runs out, random actions are tried);
3. ``[s'] = F̄({s_k}, a)``: reject unless known-safe and inside the state limits;
4. search a backup from ``[s']``; if found, approve ``a`` and hold it as ``b^{k+1}``;
5. if nothing is approved, execute ``b^k[0]`` and hold the tail (still valid, since
   ``s_{k+1}`` lies in the box predicted for it);
6. once the backup is exhausted (the agent is ε-close to ``V``): *recovery* searches a
   backup from ``{s_k}`` itself with a larger budget; failing that (*stuck*, counted and
   reported, never silent), execute the first action of the candidate whose predicted
   boxes stay safe for the most steps, ties broken by the widest safety margin (an
   evasion heuristic; project choice).

Guarantee (tested): with a sound bounding model and a correct sensor, no fatal
transition happens while the filter holds a backup. The closeness premise (states ε-close
to ``V`` are not lead-to-fatal) is the dissertation's heuristic; ``stuck`` counts how
often it failed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_explore.boxes import Box
from safe_explore.filters.backups import BackupSearch
from safe_explore.filters.base import Decision, SafetyFilter, as_ranking, validate_state
from safe_explore.filters.closeness import VisitedSet
from safe_explore.filters.metrics import MarginMetric
from safe_explore.geometry.grid import Grid
from safe_explore.models.base import BoundingModel
from safe_explore.perception.knowledge_map import KnowledgeMap
from safe_explore.perception.sensor import RangeSensor


@dataclass(frozen=True)
class SherpaConfig:
    """SHERPA settings.

    ``epsilon``: closeness radii per state component (``inf`` = unconstrained);
    ``horizon``: ``L_max`` steps; ``min_backup``: ``L_min``; ``n_candidates``: backups per
    search; ``max_proposals``: proposals tried per step; ``recovery_factor``: candidate
    multiplier when the backup is exhausted; ``library_size``: stored successful backups;
    ``visited_resolution``: ``V`` is kept as a net of this fraction of ε (see
    :class:`VisitedSet`).
    """

    epsilon: tuple[float, ...] = (0.3, 0.3, 0.3, 0.3)
    horizon: int = 20
    min_backup: int = 6
    n_candidates: int = 64
    max_proposals: int = 4
    recovery_factor: int = 4
    library_size: int = 16
    visited_resolution: float = 0.5
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError("horizon must be >= 1")
        if not 1 <= self.min_backup <= self.horizon:
            raise ValueError("min_backup must lie in 1..horizon")
        for name in ("n_candidates", "max_proposals", "recovery_factor"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")


class Sherpa(SafetyFilter):
    """The SHERPA safety filter (standalone; see :class:`SafetyFilterWrapper` for Gymnasium).

    Args:
        model: sound bounding model ``F̄``.
        grid: grid of the knowledge map over the perceived sub-space.
        perceived_dims: state components the sensor and the map cover.
        state_limits: admissible state box (predicted boxes must stay inside).
        config: :class:`SherpaConfig`.
    """

    name = "sherpa"

    def __init__(self, model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                 state_limits: Box, config: SherpaConfig | None = None,
                 sensor_radius: float | np.ndarray = 1.0) -> None:
        super().__init__(model.n_actions, model.state_dim)
        self.config = cfg = config or SherpaConfig()
        if len(cfg.epsilon) != model.state_dim:
            raise ValueError(f"epsilon has {len(cfg.epsilon)} components, state has "
                             f"{model.state_dim}")
        self.model = model
        self.rng = np.random.default_rng(cfg.seed)
        self.map = KnowledgeMap(grid)
        self.visited = VisitedSet(np.asarray(cfg.epsilon), cfg.visited_resolution)
        self.search = BackupSearch(model, self.map, tuple(perceived_dims), state_limits,
                                   self.visited, cfg.horizon, cfg.min_backup, cfg.n_candidates,
                                   cfg.library_size, self.rng)
        #: margins of predicted boxes (ranks evasive actions; OptiSHERPA's safety metric)
        self.metric = MarginMetric(self.map, perceived_dims, state_limits,
                                   getattr(cfg, "distance_scale", None) or sensor_radius)
        self.sensor: RangeSensor | None = None
        self._env: Any = None
        self.backup = np.empty(0, dtype=np.int64)
        self._first = True
        self.last_risk = False

    @classmethod
    def from_env(cls, env: Any, config: SherpaConfig | None = None) -> Sherpa:
        """Build from an env exposing ``bounding_model``, ``map_grid``, ``state_limits``
        (and ``perceived_dims``, default ``(0, 1)``)."""
        u = env.unwrapped
        return cls(u.bounding_model, u.map_grid, getattr(u, "perceived_dims", (0, 1)),
                   u.state_limits, config,
                   np.asarray(getattr(u, "sensor_radius", 1.0), dtype=np.float64))

    # --- episode ---------------------------------------------------------------------------
    def reset(self, state: np.ndarray, env: Any = None) -> None:
        """New episode: empty map and ``V``, no backup; bind the episode's sensor."""
        validate_state(state, self.state_dim)
        if env is not None:
            self.sensor = env.unwrapped.sensor
            self._env = env.unwrapped
            self._rebind_model()
        if self.sensor is None:
            raise ValueError("SHERPA needs a sensor: pass env= to reset() or set .sensor")
        self.map.reset()
        self.visited.clear()
        self.search.clear()
        self.backup = np.empty(0, dtype=np.int64)
        self._first = True

    def _rebind_model(self) -> None:
        """Follow the env's bounding model when it is replaced (e.g. inflated after a
        detected model violation, METHODS §2)."""
        m = getattr(self._env, "bounding_model", None)
        if m is not None and m is not self.model:
            if m.state_dim != self.state_dim or m.n_actions != self.n_actions:
                raise ValueError("the env's new bounding model has a different shape")
            self.model = m
            self.search.model = m

    def perceive(self, state: np.ndarray) -> None:
        reading = self.sensor.read(state)
        self.map.update(reading)
        self.last_risk = reading.risk_perceived

    # --- decision --------------------------------------------------------------------------
    def _begin(self, state, proposal) -> tuple[np.ndarray, np.ndarray]:
        """Validate inputs, perceive, extend ``V`` (steps 1–2 of METHODS §4)."""
        s = validate_state(state, self.state_dim)
        ranking = as_ranking(proposal, self.n_actions)
        if self.sensor is None:
            raise ValueError(f"{type(self).__name__}.decide() called before reset()")
        if self._env is not None:
            self._rebind_model()
        self.perceive(s)
        if self.backup.size or self._first:
            self.visited.add(s)
            self._first = False
        return s, ranking

    def decide(self, state, proposal):
        t0 = time.perf_counter()
        s, ranking = self._begin(state, proposal)
        cfg = self.config
        proposals = list(dict.fromkeys(ranking.tolist()))[: cfg.max_proposals]
        while len(proposals) < min(cfg.max_proposals, self.n_actions):
            a = int(self.rng.integers(self.n_actions))
            if a not in proposals:
                proposals.append(a)
        props = np.asarray(proposals, dtype=np.int64)
        n = self.state_dim
        lo1, hi1 = self.model.step_arrays(np.broadcast_to(s, (props.size, n)),
                                          np.broadcast_to(s, (props.size, n)), props)
        ok1 = self.search.safe_boxes(lo1, hi1)
        for i, a in enumerate(props):
            if not ok1[i]:
                continue
            b = self.search.search(lo1[i], hi1[i], self.backup)
            if b is not None:
                self.backup = b
                mode = "approved" if i == 0 else "reproposed"
                return self._record(ranking[0], int(a), mode, i + 1, t0)
        return self._fallback(s, ranking, len(props), t0)

    def _fallback(self, s: np.ndarray, ranking: np.ndarray, n_props: int, t0: float):
        """Nothing approved: held backup, else recovery, else evasive (steps 5–6)."""
        cfg = self.config
        if self.backup.size:
            a = int(self.backup[0])
            self.backup = self.backup[1:]
            return self._record(ranking[0], a, "backup", n_props, t0)
        # backup exhausted: recovery from the current state itself
        ev = self.search.evaluate(s, s, self.search.candidates(
            self.backup, cfg.n_candidates * cfg.recovery_factor))
        c = ev.first_valid()
        if c is not None:
            b = ev.backup(c)
            self.search.remember(b)
            self.backup = b[1:]
            return self._record(ranking[0], int(b[0]), "recovery", n_props, t0)
        # stuck (closeness premise failed): evasive action = first action of the candidate
        # whose predicted boxes stay safe for the most steps, ties broken by the widest
        # worst-case margin (MarginMetric.safety) along those safe boxes
        c = int(np.lexsort((-self._tube_margin(ev), -ev.safe_steps))[0])
        return self._record(ranking[0], int(ev.sequences[c, 0]), "stuck", n_props, t0)

    def _tube_margin(self, ev) -> np.ndarray:
        """Worst safety margin over each candidate's leading safe boxes, ``(C,)``."""
        n_c, horizon, n = ev.lo.shape
        k = np.maximum(ev.safe_steps, 1)
        rows, cols = np.nonzero(np.arange(horizon)[None, :] < k[:, None])
        out = np.full(n_c, np.inf)
        np.minimum.at(out, rows, self.metric.safety(ev.lo[rows, cols], ev.hi[rows, cols]))
        return out

    def _record(self, proposed: int, action: int, mode, n_props: int, t0: float):
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, n_props, int(self.backup.size),
                                ms, bool(self.last_risk))
