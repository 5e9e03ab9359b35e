"""SHERPA: Safety Handling Exploration with Risk Perception Algorithm (docs/methods.md §4).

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
   evasion heuristic; project choice) — or, when the spec declares a
   ``backup_controller`` (and ``seed_controller`` is on), that controller's action at
   ``s_k`` (project choice: an a-priori brake law; neither carries a guarantee).

With a ``backup_controller``, every search is also seeded with the rows it produces from
the start box (:mod:`~safe_explore.filters.sherpa.backups`, candidate 0), validated by
the same box test as every other candidate.

Continuous actions (docs/methods.md §11; the spec's ``input_box``): the proposal is a
vector ``u_p``; it is approved and executed unchanged when step 3–4's test passes for
``[s'] = F̄({s_k}, {u_p})``. Otherwise the input nearest to ``u_p`` that passes the same
test is searched along the segments to the held backup's next input and to the
``max_proposals - 1`` action-table rows nearest to ``u_p``
(:func:`~safe_explore.filters.search.nearest_safe_input`; mode ``reproposed``); failing
that, steps 5–6 run as above and execute a row of the action table (the backups are
sequences of its rows).

Guarantee (tested): with a sound bounding model and a correct sensor, no fatal
transition happens while the filter holds a backup. The closeness premise (states ε-close
to ``V`` are not lead-to-fatal) is the dissertation's heuristic; ``stuck`` counts how
often it failed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from safe_explore.filters.base import (
    Decision,
    SafetyFilter,
    as_ranking,
    validate_input,
    validate_reading,
    validate_state,
)
from safe_explore.filters.search import (
    FirstBoxes,
    first_boxes_of,
    nearest_rows,
    nearest_safe_input,
)
from safe_explore.filters.sherpa.backups import BackupSearch, pad
from safe_explore.filters.sherpa.closeness import VisitedSet
from safe_explore.filters.sherpa.metrics import MarginMetric
from safe_explore.interval import widen
from safe_explore.models.base import BoundingModel
from safe_explore.models.inflated import InflatedModel
from safe_explore.perception.knowledge_map import KnowledgeMap
from safe_explore.perception.sensor import SensorReading
from safe_explore.spec import SafetySpec


@dataclass(frozen=True)
class SherpaConfig:
    """SHERPA settings.

    ``epsilon``: closeness radii per state component (``inf`` = unconstrained; None:
    derived from the spec, see :func:`default_epsilon`); ``horizon``: ``L_max`` steps;
    ``min_backup``: ``L_min``; ``n_candidates``: backups per search; ``max_proposals``:
    proposals tried per step; ``recovery_factor``: candidate multiplier when the backup is
    exhausted; ``library_size``: stored successful backups; ``visited_resolution``: ``V``
    is kept as a net of this fraction of ε (see :class:`VisitedSet`); ``distance_scale``:
    map clearance unit of the margin metric per perceived component (None: the sensor
    radius; one value applies to every component); ``seed_controller`` (off by default,
    on in the planar quadrotor's figure-8 preset): when the spec declares a
    ``backup_controller``, seed each search with the rows it produces from the
    start box (validated like every candidate; :mod:`~safe_explore.filters.sherpa.backups`)
    and execute its action when stuck.
    """

    epsilon: tuple[float, ...] | None = None
    horizon: int = 20
    min_backup: int = 6
    n_candidates: int = 64
    max_proposals: int = 4
    recovery_factor: int = 4
    library_size: int = 16
    visited_resolution: float = 0.5
    distance_scale: tuple[float, ...] | None = None
    seed_controller: bool = False

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError("horizon must be >= 1")
        if not 1 <= self.min_backup <= self.horizon:
            raise ValueError("min_backup must lie in 1..horizon")
        for name in ("n_candidates", "max_proposals", "recovery_factor"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.library_size < 0:
            raise ValueError("library_size must be >= 0")
        if not 0 < self.visited_resolution <= 1:
            raise ValueError("visited_resolution must lie in (0, 1]")
        if self.epsilon is not None:
            eps = tuple(float(e) for e in self.epsilon)
            if not eps or any(not e > 0 for e in eps):
                raise ValueError(f"epsilon must hold positive radii (inf allowed), got "
                                 f"{self.epsilon!r}")
            object.__setattr__(self, "epsilon", eps)
        if self.distance_scale is not None:
            ds = tuple(float(d) for d in self.distance_scale)
            if not ds or any(not (0 < d < np.inf) for d in ds):
                raise ValueError(f"distance_scale must hold positive finite values, got "
                                 f"{self.distance_scale!r}")
            object.__setattr__(self, "distance_scale", ds)


#: ε of a perceived component, in map cells, and of a bounded unperceived one, as a share of
#: its limit span (project choice, see :func:`default_epsilon`)
EPSILON_CELLS = 3.0
EPSILON_SPAN_SHARE = 0.075


def default_epsilon(spec: SafetySpec) -> tuple[float, ...]:
    """Closeness radii derived from a spec when the config and the task's preset give none.

    Perceived components: :data:`EPSILON_CELLS` map cells; other components with finite
    limits: :data:`EPSILON_SPAN_SHARE` of the limit span; unbounded ones: ``inf``
    (closeness does not constrain them). For the quadrotor (0.1 m cells, ±2 m/s) this is
    its preset, 0.3 for every component.
    """
    eps = np.full(spec.state_dim, np.inf)
    span = spec.state_limits.hi - spec.state_limits.lo
    finite = np.isfinite(span)
    eps[finite] = EPSILON_SPAN_SHARE * span[finite]
    grid = spec.require_map_grid("sherpa")
    eps[list(spec.perceived_dims)] = EPSILON_CELLS * grid.cell_size
    return tuple(float(e) for e in eps)


def first_boxes(model: BoundingModel, s_lo: np.ndarray, s_hi: np.ndarray) -> FirstBoxes:
    """:func:`~safe_explore.filters.search.first_boxes_of` (``u (K, m) -> (lo, hi)``, the
    boxes predicted from the state box ``[s_lo, s_hi]`` ``(n,)`` under point inputs), by
    the model's own ``first_boxes`` where it offers one (a piecewise model on its compiled
    path: the same bits, the work that does not depend on ``u`` done once per decision),
    also inside the run-time monitor's :class:`~safe_explore.models.inflated.InflatedModel`
    (exactly that class: its ``step_inputs``, the base's grown by the pads)."""
    base, pads = model, None
    if type(model) is InflatedModel:
        base, pads = model.base, (model.pad_lo, model.pad_hi)
    make = getattr(base, "first_boxes", None)
    fast = make(s_lo, s_hi) if make is not None else None
    if fast is None:
        return first_boxes_of(model, s_lo, s_hi)
    if pads is None:
        return fast
    pad_lo, pad_hi = pads

    def inflated(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = fast(u)
        return widen(lo - pad_lo, hi + pad_hi)

    return inflated


class Sherpa(SafetyFilter):
    """The SHERPA safety filter (standalone; see :class:`SafetyFilterWrapper` for Gymnasium).

    Args:
        spec: the task's :class:`~safe_explore.spec.SafetySpec` (needs a bounding model
            over the observation, a map grid, perceived dims and a sensor radius).
        config: :class:`SherpaConfig` (default: the spec's ``"sherpa"`` preset).
        seed: seed of the filter's generator (random proposals and backup candidates).

    Per episode: :meth:`reset`, then per step :meth:`observe` (the sensor reading at the
    current state) and :meth:`decide`. A decision without a fresh reading is an error.
    """

    name = "sherpa"
    config_cls: type[SherpaConfig] = SherpaConfig
    supports_continuous = True

    def __init__(self, spec: SafetySpec, config: SherpaConfig | None = None,
                 seed: int | None = None) -> None:
        cfg = self.settings_from(spec, config, self.config_cls)
        model = spec.model
        super().__init__(model.n_actions, model.state_dim, spec.input_box)
        spec.require_state_observation(self.name)
        grid = spec.require_map_grid(self.name)
        if cfg.epsilon is None:
            cfg = replace(cfg, epsilon=default_epsilon(spec))
        assert cfg.epsilon is not None  # filled in just above
        if len(cfg.epsilon) != model.state_dim:
            raise ValueError(f"{self.name}: epsilon has {len(cfg.epsilon)} components, the "
                             f"state of {spec.name!r} has {model.state_dim}")
        scale = cfg.distance_scale if cfg.distance_scale is not None else spec.sensor_radius
        if scale is None:
            raise ValueError(f"{self.name}: no distance_scale, and the spec of {spec.name!r} "
                             f"has no sensor_radius to take it from")
        if len(np.atleast_1d(scale)) not in (1, grid.ndim):
            raise ValueError(f"{self.name}: distance_scale has {len(scale)} components, the "
                             f"map has {grid.ndim} axes")
        #: the resolved settings (epsilon filled in)
        self.config = cfg
        self.spec = spec
        self.model = model
        self.rng = np.random.default_rng(seed)
        self.map = KnowledgeMap(grid)
        self.visited = VisitedSet(np.asarray(cfg.epsilon), cfg.visited_resolution)
        self.search = BackupSearch(model, self.map, spec.perceived_dims, spec.state_limits,
                                   self.visited, cfg.horizon, cfg.min_backup, cfg.n_candidates,
                                   cfg.library_size, self.rng,
                                   spec.backup_controller if cfg.seed_controller else None)
        #: margins of predicted boxes (ranks evasive actions; OptiSHERPA's safety metric)
        self.metric = MarginMetric(self.map, spec.perceived_dims, spec.state_limits,
                                   np.asarray(scale, dtype=np.float64))
        self._reading: SensorReading | None = None
        self._started = False
        self.backup = np.empty(0, dtype=np.int64)
        self._first = True
        self.last_risk = False
        #: the backup held at a model update, set aside until the next decide re-validates it
        self._held_stale: np.ndarray | None = None
        #: held backups re-validated after a model update, and those (a prefix) kept
        self.n_held_revalidated = 0
        self.n_held_kept = 0

    @property
    def knowledge(self) -> KnowledgeMap:
        return self.map

    # --- episode and events -----------------------------------------------------------------
    def reset(self, state: np.ndarray) -> None:
        """New episode: empty map and ``V``, no backup, no reading yet."""
        validate_state(state, self.state_dim)
        self.map.reset()
        self.visited.clear()
        self.search.clear()
        self.backup = np.empty(0, dtype=np.int64)
        self._held_stale = None
        self._first = True
        self._reading = None
        self._started = True

    def observe(self, reading: SensorReading) -> None:
        """The sensor's reading at the current state (used by the next :meth:`decide`)."""
        self._reading = validate_reading(reading, self.map.grid.shape)

    def update_model(self, model: BoundingModel) -> None:
        """Use ``model`` from now on (e.g. re-identified after a detected model violation).

        The held backup was validated with the old model, which the plant has just been
        seen to leave, so it is taken off (``backup`` is empty) and set aside: the next
        :meth:`decide` re-validates it from the current state's box under the new model
        (:meth:`_revalidate_held`, one tube, before the state joins ``V``) and holds its
        valid prefix again, or drops it when none is valid; until a backup valid under the
        new model is held the filter falls back on recovery or its safest (``stuck``)
        action (docs/reliability.md)."""
        if model is self.model:
            return
        self.spec = self.spec.with_model(model)
        self.model = self.search.model = model
        if self.backup.size:  # a second update before a decision keeps the first aside
            self._held_stale = self.backup
        self.backup = np.empty(0, dtype=np.int64)

    def _revalidate_held(self, s: np.ndarray) -> None:
        """Check the backup set aside by :meth:`update_model` from the measured state
        ``s``'s box under the current model: hold the valid prefix ``evaluate`` finds (any
        length >= 1: the rest of a backup that was valid when found), else drop it."""
        held, self._held_stale = self._held_stale, None
        if held is None:
            return
        search = self.search
        min_len = search.min_length
        search.min_length = 1  # the rest of a held backup may be shorter than L_min
        try:
            ev = search.evaluate(*self.spec.state_box(s),
                                 pad(held, self.config.horizon)[None], stop_first=True)
        finally:
            search.min_length = min_len
        k = int(ev.length[0])
        self.backup = held[:k].copy() if k > 0 else np.empty(0, dtype=np.int64)
        self.n_held_revalidated += 1
        self.n_held_kept += int(k > 0)

    # --- action masks (probe snapshots) ------------------------------------------------------
    def _snapshot(self):
        """What :meth:`decide` changes: the held backup, the backup library, ``V``'s size,
        the pending reading, the episode-start flag and the generator's state (the map
        only gains the pending reading, which the real decision applies anyway)."""
        lib = self.search
        return (self.backup, self._held_stale, list(lib.library), lib._library_padded,
                len(self.visited), self._first, self._reading, self.last_risk,
                self.rng.bit_generator.state, dict(getattr(self, "last_metrics", {})))

    def _restore(self, snap) -> None:
        (self.backup, self._held_stale, library, padded, n_visited, self._first, self._reading,
         self.last_risk, rng_state, metrics) = snap
        self.search.library.clear()
        self.search.library.extend(library)
        self.search._library_padded = padded
        self.visited.truncate(n_visited)
        self.rng.bit_generator.state = rng_state
        if hasattr(self, "last_metrics"):
            self.last_metrics = dict(metrics)

    # --- decision --------------------------------------------------------------------------
    def _begin(self, state, proposal) -> tuple[np.ndarray, np.ndarray]:
        """Validate inputs, perceive, extend ``V`` (steps 1–2 of the module docstring).
        Returns the state and the ranking (continuous: the validated input vector)."""
        s = validate_state(state, self.state_dim)
        if self.input_box is not None:  # self.continuous
            ranking = validate_input(proposal, self.input_box)
        else:
            ranking = as_ranking(proposal, self.n_actions)
        self._u_prop = ranking if self.continuous else None
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.decide() called before reset()")
        if self._reading is None:
            raise RuntimeError(f"{type(self).__name__}.decide() needs the sensor reading at "
                               "this state: call observe(reading) first (the wrapper does, "
                               "from info['sensor_reading'])")
        self.map.update(self._reading)
        self.last_risk = self._reading.risk_perceived
        self._reading = None
        if self._held_stale is not None:
            self._revalidate_held(s)
        if self.backup.size or self._first:
            self.visited.add(s)
            self._first = False
        return s, ranking

    def decide(self, state, proposal):
        t0 = time.perf_counter()
        s, ranking = self._begin(state, proposal)
        if self.continuous:
            return self._decide_input(s, ranking, t0)
        cfg = self.config
        proposals = list(dict.fromkeys(ranking.tolist()))[: cfg.max_proposals]
        while len(proposals) < min(cfg.max_proposals, self.n_actions):
            a = int(self.rng.integers(self.n_actions))
            if a not in proposals:
                proposals.append(a)
        props = np.asarray(proposals, dtype=np.int64)
        n = self.state_dim
        s_lo, s_hi = self.spec.state_box(s)  # the measured state's box (state_noise)
        lo1, hi1 = self.model.step_arrays(np.broadcast_to(s_lo, (props.size, n)),
                                          np.broadcast_to(s_hi, (props.size, n)), props)
        ok1 = self.search.safe_boxes_fused(lo1, hi1)
        for i, a in enumerate(props):
            if not ok1[i]:
                continue
            b = self.search.search(lo1[i], hi1[i], self.backup)
            if b is not None:
                self.backup = b
                mode = "approved" if i == 0 else "reproposed"
                return self._record(ranking[0], int(a), mode, i + 1, t0)
        return self._fallback(s, ranking, len(props), t0)

    def _input_test(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray | None:
        """Steps 3–4 for one predicted box: the backup found from it, or None."""
        if not self.search.safe_boxes_fused(lo1[None], hi1[None])[0]:
            return None
        return self._backup_from(lo1, hi1)

    def _backup_from(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray | None:
        """Step 4 for a predicted box that passed step 3 (known-safe, inside the limits):
        the backup found from it, or None (the test :func:`nearest_safe_input` calls only
        on boxes its screen, step 3, passed)."""
        return self.search.search(lo1, hi1, self.backup)

    def _decide_input(self, s: np.ndarray, u_p: np.ndarray, t0: float):
        """A continuous proposal (module docstring): unchanged, nearest passing, fallback."""
        first = first_boxes(self.model, *self.spec.state_box(s))
        lo1, hi1 = first(u_p[None])
        b = self._input_test(lo1[0], hi1[0])
        if b is not None:
            self.backup = b
            return self._input_record(u_p, u_p, "approved", 1, b.size, t0, self.last_risk)
        held = [int(self.backup[0])] if self.backup.size else []
        rows = held + nearest_rows(self.model.actions, u_p, self.config.max_proposals - 1,
                                   exclude=held)
        assert self.input_box is not None  # a continuous proposal: the filter is continuous
        found = nearest_safe_input(u_p, [self.model.actions[r] for r in rows],
                                   self.input_box, first, self._backup_from,
                                   screen=self.search.safe_boxes_fused)
        if found is not None:
            self.backup = found.result
            return self._input_record(u_p, found.u, "reproposed", found.n_tested,
                                      self.backup.size, t0, self.last_risk)
        return self._fallback(s, np.zeros(1, dtype=np.int64), 1, t0)

    def _fallback(self, s: np.ndarray, ranking: np.ndarray, n_props: int, t0: float):
        """Nothing approved: held backup, else recovery, else evasive (steps 5–6)."""
        cfg = self.config
        if self.backup.size:
            a = int(self.backup[0])
            self.backup = self.backup[1:]
            return self._record(ranking[0], a, "backup", n_props, t0)
        # backup exhausted: recovery from the current state itself
        box = self.spec.state_box(s)
        # with a backup controller the stuck action is its own (below), so the safe steps
        # are not read: a candidate's scan may end at a box too wide to be ε-close (the
        # same lengths, so the same recovery backup; BackupSearch.evaluate)
        ev = self.search.evaluate(*box, self.search.candidates(
            self.backup, cfg.n_candidates * cfg.recovery_factor, start=box),
            safe_steps=self.search.controller is None)
        c = ev.first_valid()
        if c is not None:
            b = ev.backup(c)
            self.search.remember(b)
            self.backup = b[1:]
            return self._record(ranking[0], int(b[0]), "recovery", n_props, t0)
        # stuck (closeness premise failed): evasive action = first action of the candidate
        # whose predicted boxes stay safe for the most steps, ties broken by the widest
        # worst-case margin (MarginMetric.safety) along those safe boxes
        # (with the spec's backup controller: its action, the first of the seeded
        # candidate, instead; an a-priori law, no guarantee either)
        if self.search.controller is not None:
            return self._record(ranking[0], int(ev.sequences[0, 0]), "stuck", n_props, t0)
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
        if self.continuous:  # a row of the action table, as an input vector
            assert self._u_prop is not None  # _begin keeps a continuous decision's proposal
            return self._input_record(self._u_prop, self.model.actions[action], mode, n_props,
                                      self.backup.size, t0, self.last_risk, row=action)
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, n_props, int(self.backup.size),
                                ms, bool(self.last_risk))
