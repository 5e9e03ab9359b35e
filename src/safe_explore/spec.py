"""The seam between tasks and safety filters: :class:`SafetySpec`.

A task (an env, or anything else a user builds) hands a filter one frozen, typed record of
what the filter may assume: the bounding model, the admissible state box, the control
period, and, when the task has risk perception, the map grid of the perceived sub-space,
the perceived state components and the sensor radius. It also names the task's filter
presets (settings known to suit it) and, optionally, an a-priori backup controller and a
graph grid. Filters are built from a spec (``Sherpa(spec, config)``) and never read the
env: what changes during an episode reaches them as explicit calls, which the Gymnasium
wrapper makes from the env's ``info``:

===================== ==============================================================
``info`` key          filter call
===================== ==============================================================
``"sensor_reading"``  ``observe(reading)``: the range sensor's reading at the new state
``"model_update"``    ``update_model(model)``: a replacement bounding model (e.g. inflated
                      after a detected model violation)
``"envelope"``        ``update_envelope(mask)``: a new operational envelope (graph shields
                      with a time-varying envelope)
===================== ==============================================================

A piece a filter needs and the spec lacks is a :class:`SpecError` naming the piece and the
filter (:meth:`SafetySpec.require`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from safe_explore.boxes import Box, read_only_array
from safe_explore.geometry.grid import Grid
from safe_explore.models.base import BoundingModel
from safe_explore.models.hold_law import HoldLaw

#: ``info`` keys through which an env hands the filter what changed (see module docstring)
INFO_READING = "sensor_reading"
INFO_MODEL_UPDATE = "model_update"
INFO_ENVELOPE = "envelope"
#: ``info`` key of the run-time monitor's report of a step (None or the violation)
INFO_MODEL_VIOLATION = "model_violation"


class SpecError(ValueError):
    """A safety specification is inconsistent, or lacks a piece a filter needs."""


class ReadOnlyMapping(Mapping[str, Any]):
    """A mapping that cannot be changed after construction (item assignment raises
    ``TypeError``); pickles and deep-copies like a dict (``types.MappingProxyType`` does
    not)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Any]) -> None:
        self._data = dict(data)

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"ReadOnlyMapping({self._data!r})"

    def __reduce__(self) -> tuple[type[ReadOnlyMapping], tuple[dict[str, Any]]]:
        return (ReadOnlyMapping, (self._data,))


@dataclass(frozen=True, eq=False)
class EnvelopeBounds:
    """What a task declares about the envelopes that lie beyond its preview.

    Args:
        core: bool ``(V,)`` over the graph's cells: cells inside the constraint set at
            *every* step (for the corridor: the rows inside the narrowest corridor the
            generator can produce).
        drift: per graph axis, how far (state units) the boundary of the constraint set
            can move inward in one step: a box inside the constraint set at step ``i``,
            shrunk by ``t·drift`` on every axis, is inside it at step ``i + t``. ``0``
            for an axis the constraint does not depend on; ``None``: unbounded (nothing
            beyond the preview but ``core`` is then known).
    """

    core: np.ndarray
    drift: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        core = np.asarray(self.core)
        if core.dtype != np.bool_ or core.ndim != 1:
            raise ValueError(f"core must be a 1-D bool mask over the graph's cells, got "
                             f"{core.dtype} {core.shape}")
        object.__setattr__(self, "core", read_only_array(core, dtype=None))
        if self.drift is not None:
            drift = tuple(float(x) for x in self.drift)
            if any(not (math.isfinite(x) and x >= 0) for x in drift):
                raise ValueError(f"drift must hold finite values >= 0, got {drift}")
            if not any(x > 0 for x in drift):
                raise ValueError("drift must be positive along at least one axis (None: "
                                 "unbounded)")
            object.__setattr__(self, "drift", drift)



@dataclass(frozen=True, eq=False)
class SafetySpec:
    """What a task hands a safety filter (frozen; validated on construction; compared by
    identity, since it holds arrays and a model).

    Args:
        model: sound bounding model ``F̄`` of the task's dynamics (``state_dim``,
            ``n_actions``).
        state_limits: admissible state box ``(state_dim,)`` (``±inf`` where unconstrained);
            filters keep every predicted box inside it.
        dt: control period (s).
        map_grid: grid of the knowledge map over the perceived sub-space (``d`` axes), or
            None for a task without risk perception.
        perceived_dims: the ``d`` state components the sensor and the map cover, in grid
            axis order.
        sensor_radius: half-width of the sensor's neighbourhood per perceived component,
            ``(d,)``, in state units.
        presets: filter name -> settings known to suit this task (keyword arguments of
            that filter's config, e.g. ``{"sherpa": {"epsilon": (...)}}``).
        backup_controller: a-priori feedback law ``state (n,) -> action index`` (needed
            only by the ``fixed-backup`` baseline).
        graph_grid: grid of the hypergraph over the graph components (graph filters).
        graph_dims: the observation components that map to ``graph_grid``'s axes.
        observation_dim: length of the observation the filter decides on (default
            ``model.state_dim``: the observation *is* the model's state). Filters that
            predict boxes from the observation (SHERPA family) need the default; graph
            filters read ``graph_dims`` of a longer observation.
        name: the task's name (for messages).
        hold_law: an a-priori linear hold law (quantised, or continuous with vector
            inputs; :class:`~safe_explore.models.hold_law.HoldLaw`) with the box it must
            keep the state in (needed only by the ``certified-invariant`` filter), or None.
        hold_model: the interval-linear model the hold law's certificate is built on, when
            it is not ``model`` (e.g. the planar quadrotor's
            :func:`~safe_explore.models.planar_quadrotor_linear.hover_interval_model`, sound
            on the law's safe box for the law's own inputs; the run-time one-step test still
            uses ``model``); None: ``model``.
        state_noise: declared bound ``δ`` ``(state_dim,)`` of the error of the measured
            state (the observation is the true state ± δ per component); None: exact.
            SHERPA and OptiSHERPA then predict from the box ``[s̃ ± δ]`` and the run-time
            monitor allows ``± δ`` on the next measurement (docs/reliability.md).
        input_box: the action space ``U`` of a continuous-action task, a box ``(m,)`` in
            the model's input coordinates (the env's ``Box`` action space), or None for a
            finite action set. With it, filters take a vector ``u ∈ U`` as the proposal and
            return the executed vector (docs/methods.md §11); the model must bound input
            boxes (:meth:`BoundingModel.step_inputs`) and its action table (the inputs
            backups are made of) must lie in ``U``.
        goal: the task's goal region on the perceived components, a box ``(d,)`` in
            state units (without a map: on the leading state components), or None
            (filters that steer towards a goal, ``vertex-class``'s goal-directed policy,
            read it here).
        preview_steps: how many control periods ahead the task's envelope events look
            (the corridor's preview: graph shields over a moving envelope), or None.
        envelope_bounds: what the task declares about the envelopes beyond the preview
            (:class:`EnvelopeBounds` over ``graph_grid``'s cells), or None.
    """

    model: BoundingModel
    state_limits: Box
    dt: float
    map_grid: Grid | None = None
    perceived_dims: tuple[int, ...] = ()
    sensor_radius: np.ndarray | None = None
    presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    backup_controller: Callable[[np.ndarray], int] | None = None
    graph_grid: Grid | None = None
    graph_dims: tuple[int, ...] = ()
    observation_dim: int | None = None
    name: str = "task"
    state_noise: np.ndarray | None = None
    hold_law: HoldLaw | None = None
    hold_model: BoundingModel | None = None
    input_box: Box | None = None
    goal: Box | None = None
    preview_steps: int | None = None
    envelope_bounds: EnvelopeBounds | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, BoundingModel):
            raise SpecError(f"{self.name}: model must be a BoundingModel, got "
                            f"{type(self.model).__name__}")
        n = self.model.state_dim
        n_obs = n if self.observation_dim is None else int(self.observation_dim)
        if n_obs < 1:
            raise SpecError(f"{self.name}: observation_dim must be >= 1")
        object.__setattr__(self, "observation_dim", n_obs)
        if (not isinstance(self.state_limits, Box) or self.state_limits.batch_shape != ()
                or self.state_limits.dim != n):
            raise SpecError(f"{self.name}: state_limits must be a Box of shape ({n},) (one "
                            f"interval per state component)")
        object.__setattr__(self, "state_limits", self.state_limits.read_only())
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise SpecError(f"{self.name}: dt must be a positive number of seconds, got "
                            f"{self.dt!r}")
        dims = tuple(int(k) for k in self.perceived_dims)
        object.__setattr__(self, "perceived_dims", dims)
        if any(not 0 <= k < n for k in dims) or len(set(dims)) != len(dims):
            raise SpecError(f"{self.name}: perceived_dims {dims} must be distinct state "
                            f"components in 0..{n - 1}")
        if self.map_grid is not None:
            if len(dims) != self.map_grid.ndim:
                raise SpecError(f"{self.name}: perceived_dims {dims} must name one state "
                                f"component per axis of the {self.map_grid.ndim}-D map_grid")
            if self.sensor_radius is None:
                raise SpecError(f"{self.name}: a spec with a map_grid needs sensor_radius")
        elif dims or self.sensor_radius is not None:
            raise SpecError(f"{self.name}: perceived_dims and sensor_radius need a map_grid")
        if self.sensor_radius is not None:
            r = np.broadcast_to(np.asarray(self.sensor_radius, dtype=np.float64),
                                (len(dims),)).copy()
            if not (np.isfinite(r).all() and (r > 0).all()):
                raise SpecError(f"{self.name}: sensor_radius must be positive and finite, "
                                f"got {self.sensor_radius!r}")
            object.__setattr__(self, "sensor_radius", read_only_array(r))
        gdims = tuple(int(k) for k in self.graph_dims)
        object.__setattr__(self, "graph_dims", gdims)
        if self.graph_grid is not None:
            if len(gdims) != self.graph_grid.ndim or any(not 0 <= k < n_obs for k in gdims):
                raise SpecError(f"{self.name}: graph_dims {gdims} must name one state "
                                f"component per axis of the {self.graph_grid.ndim}-D "
                                f"graph_grid")
        elif gdims:
            raise SpecError(f"{self.name}: graph_dims need a graph_grid")
        if self.state_noise is not None:
            d = np.asarray(self.state_noise, dtype=np.float64)
            if d.ndim > 1 or d.size not in (1, n):
                raise SpecError(f"{self.name}: state_noise must hold one bound per state "
                                f"component ({n}), got shape {d.shape}")
            d = np.broadcast_to(d, (n,)).copy()
            if not (np.isfinite(d).all() and (d >= 0).all()):
                raise SpecError(f"{self.name}: state_noise must be finite and non-negative, "
                                f"got {self.state_noise!r}")
            object.__setattr__(self, "state_noise", read_only_array(d))
        if self.hold_law is not None:
            if not isinstance(self.hold_law, HoldLaw):
                raise SpecError(f"{self.name}: hold_law must be a HoldLaw, got "
                                f"{type(self.hold_law).__name__}")
            if max(self.hold_law.dims) >= n:
                raise SpecError(f"{self.name}: hold_law dims {self.hold_law.dims} outside "
                                f"the model's {n} states")
        if self.hold_model is not None:
            if self.hold_law is None:
                raise SpecError(f"{self.name}: hold_model is the hold law's certificate "
                                "model; it needs a hold_law")
            if not isinstance(self.hold_model, BoundingModel) \
                    or self.hold_model.state_dim != n:
                raise SpecError(f"{self.name}: hold_model must be a BoundingModel over the "
                                f"model's {n} states")
        if self.input_box is not None:
            self._check_input_box()
        if self.goal is not None:
            g = self.goal
            want = len(dims) if dims else (g.dim if isinstance(g, Box) else -1)
            if not isinstance(g, Box) or g.batch_shape != () or g.dim != want or \
                    not 0 < g.dim <= n or \
                    not (np.isfinite(g.lo).all() and np.isfinite(g.hi).all()):
                where = f"the perceived components {dims}" if dims else \
                    "the leading state components"
                raise SpecError(f"{self.name}: goal must be a bounded Box over {where} "
                                f"(shape ({want},)), got {g!r}")
            object.__setattr__(self, "goal", g.read_only())
        if self.envelope_bounds is not None:
            eb = self.envelope_bounds
            if not isinstance(eb, EnvelopeBounds):
                raise SpecError(f"{self.name}: envelope_bounds must be an EnvelopeBounds, got "
                                f"{type(eb).__name__}")
            if self.graph_grid is None or eb.core.size != self.graph_grid.n_cells:
                raise SpecError(f"{self.name}: envelope_bounds.core must have one entry per "
                                f"cell of graph_grid")
        if self.preview_steps is not None:
            k = self.preview_steps
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise SpecError(f"{self.name}: preview_steps must be an integer >= 1, got "
                                f"{k!r}")
            object.__setattr__(self, "preview_steps", int(k))
        if not isinstance(self.presets, Mapping):
            raise SpecError(f"{self.name}: presets must map filter names to settings")
        # read-only: a write raises TypeError (preset() hands out a copy to modify)
        object.__setattr__(self, "presets", ReadOnlyMapping(
            {str(k): ReadOnlyMapping(dict(v)) for k, v in self.presets.items()}))

    def _check_input_box(self) -> None:
        u, m = self.input_box, self.model.input_dim
        if not isinstance(u, Box) or u.batch_shape != () or u.dim != m:
            raise SpecError(f"{self.name}: input_box must be a Box of shape ({m},) (one "
                            f"interval per input of the model)")
        if not (np.isfinite(u.lo).all() and np.isfinite(u.hi).all()):
            raise SpecError(f"{self.name}: input_box must be bounded (finite corners)")
        if not self.model.supports_input_boxes:
            raise SpecError(f"{self.name}: a continuous action space needs a model that "
                            f"bounds input boxes; {type(self.model).__name__} implements "
                            f"only step_arrays (add step_inputs)")
        rows = self.model.actions
        outside = ~np.all((rows >= u.lo) & (rows <= u.hi), axis=1)
        if outside.any():
            raise SpecError(f"{self.name}: action-table row {int(np.argmax(outside))} "
                            f"{rows[np.argmax(outside)].tolist()} lies outside input_box "
                            f"[{u.lo.tolist()}, {u.hi.tolist()}]")

    @property
    def continuous(self) -> bool:
        """Whether the task's actions are vectors of ``input_box`` (not indices)."""
        return self.input_box is not None

    @property
    def state_dim(self) -> int:
        """State dimension ``n`` (the model's)."""
        return self.model.state_dim

    @property
    def n_actions(self) -> int:
        """Number of actions (the model's)."""
        return self.model.n_actions

    @property
    def has_perception(self) -> bool:
        """Whether the task has risk perception (a map grid)."""
        return self.map_grid is not None

    def require_state_observation(self, by: str) -> None:
        """A :class:`SpecError` unless the observation is the model's state."""
        if self.observation_dim != self.state_dim:
            raise SpecError(f"filter {by!r} predicts from the observation, but the spec of "
                            f"{self.name!r} has a {self.observation_dim}-D observation and a "
                            f"{self.state_dim}-D model state")

    def _require(self, piece: str, by: str) -> Any:
        """The spec's ``piece``, or a :class:`SpecError` saying filter ``by`` needs it."""
        value = getattr(self, piece)
        if value is None or (isinstance(value, tuple) and not value):
            raise SpecError(f"filter {by!r} needs SafetySpec.{piece}, which the spec of "
                            f"{self.name!r} does not provide")
        return value

    def require_map_grid(self, by: str) -> Grid:
        """:attr:`map_grid`, or a :class:`SpecError` saying filter ``by`` needs it."""
        grid: Grid = self._require("map_grid", by)
        return grid

    def require_graph_grid(self, by: str) -> Grid:
        """:attr:`graph_grid`, or a :class:`SpecError` saying filter ``by`` needs it."""
        grid: Grid = self._require("graph_grid", by)
        return grid

    def require_perceived_dims(self, by: str) -> tuple[int, ...]:
        """:attr:`perceived_dims` (non-empty), or a :class:`SpecError` naming ``by``."""
        dims: tuple[int, ...] = self._require("perceived_dims", by)
        return dims

    def require_sensor_radius(self, by: str) -> np.ndarray:
        """:attr:`sensor_radius`, or a :class:`SpecError` saying filter ``by`` needs it."""
        radius: np.ndarray = self._require("sensor_radius", by)
        return radius

    def require_backup_controller(self, by: str) -> Callable[[np.ndarray], int]:
        """:attr:`backup_controller`, or a :class:`SpecError` naming filter ``by``."""
        law: Callable[[np.ndarray], int] = self._require("backup_controller", by)
        return law

    def preset(self, filter_name: str) -> dict[str, Any]:
        """The task's settings for ``filter_name`` (empty when it has none)."""
        return dict(self.presets.get(filter_name, {}))

    def with_state_noise(self, bound: ArrayLike | None) -> SafetySpec:
        """The same spec with a declared measurement-noise bound (None: exact states)."""
        return replace(self, state_noise=None if bound is None
                       else np.asarray(bound, dtype=np.float64))

    def state_box(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the true states a measured ``state`` may stand for (``±
        state_noise``, rounded outward; the point itself when the spec declares none)."""
        s = np.asarray(state, dtype=np.float64)
        if self.state_noise is None:
            return s, s
        from safe_explore.interval import widen

        return widen(s - self.state_noise, s + self.state_noise)

    def with_model(self, model: BoundingModel) -> SafetySpec:
        """The same spec with another bounding model of the same shape."""
        if model.state_dim != self.state_dim or model.n_actions != self.n_actions:
            raise SpecError(f"{self.name}: the new bounding model has shape "
                            f"({model.state_dim} states, {model.n_actions} actions), the "
                            f"spec's has ({self.state_dim}, {self.n_actions})")
        return replace(self, model=model)
