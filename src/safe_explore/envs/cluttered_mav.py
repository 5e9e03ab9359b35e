"""Planar micro air vehicle finding a goal in a field of random obstacles.

``safe_explore/ClutteredMAV-v0``. The MAV flies horizontally (no gravity) as a point mass.
State ``s = (x, y, vx, vy)`` in m and m/s. Actions are 9 acceleration commands
``u ∈ a_max·{−1, 0, 1}²`` (m/s², :attr:`ClutteredMAVParams.actions`) applied through an
uncertain gain. With ``dt`` the control period, per-episode parameters ``θ = (k, d)``
(gain, linear drag 1/s) and per-step wind ``w`` (m/s², a per-episode mean plus a per-step
gust, both bounded):

    v' = v + dt (k u − d v + w),    p' = p + dt v'          (semi-implicit Euler)

which is the planar quadrotor's point mass with ``g = 0``, float for float
(:func:`mav_dynamics` calls :func:`~safe_explore.envs.quadrotor2d.quadrotor_dynamics`), so
its exact linear interval model is the quadrotor's construction with ``g = 0``
(:func:`mav_linear_model`, rounded outward in float64, plus
:data:`~safe_explore.envs.quadrotor2d.PLANT_ROUNDING_MARGIN`).

Fatal set: everything outside the open field ``(0, width) × (0, height)`` plus the closed
obstacle rectangles, checked at the control instants. Entering it ends the episode with
``info["cost"] = 1`` and ``info["fatal"] = True``; entering the goal box ends it with
``info["goal_reached"] = True``. Every ``info`` carries the range sensor's reading at the
new state (``"sensor_reading"``), ``"theta"`` and the step count ``"t"``.

Obstacles are drawn from the reset seed (:func:`sample_layout`), or fixed by a
:class:`~safe_explore.envs.scenarios.ClutteredMAVScenario` (``obstacles``, or
``layout_seed`` for a reproducible disposition independent of the reset seed), which also
fixes the start, θ and/or a constant wind (checked against the declared bounds).

Projected model (for hierarchical methods): in the frame of an anchor point ``q``
(``project``: ``(x − qx, y − qy, vx, vy)``) the dynamics are the same, because they do not
depend on the position (translation invariance): ``p' − q = (p − q) + dt v'``. So
:meth:`ClutteredMAVEnv.projected_model` is the same linear interval model, sound in every
anchor's frame. The frame change itself is rounded in float64 (a few ulps of ``|p|``,
``|q|``); the model's affine margin ``PLANT_ROUNDING_MARGIN = 1e-11`` covers it for
positions and anchors up to ~1e3 m.

See docs/cluttered_mav.md for the declared bounds, the reward and the choices made.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from safe_explore.boxes import Box
from safe_explore.envs.cluttered_mav_params import ClutteredMAVParams
from safe_explore.envs.planar_base import PlanarRoomEnv
from safe_explore.envs.quadrotor2d import (
    quadrotor_dynamics,
    quadrotor_linear_model,
    quadrotor_true_step,
)
from safe_explore.envs.scenarios import ClutteredMAVScenario, sample_planar_layout
from safe_explore.models import LinearIntervalModel
from safe_explore.models.check import TrueStep

__all__ = ["MAV_CONTINUOUS_ENV_ID", "MAV_ENV_ID", "MAV_FILTER_PRESETS", "ClutteredMAVEnv",
           "ClutteredMAVParams", "cell_anchor", "mav_dynamics", "mav_linear_model",
           "mav_true_step", "project", "sample_layout", "unproject"]

MAV_ENV_ID = "safe_explore/ClutteredMAV-v0"
MAV_CONTINUOUS_ENV_ID = "safe_explore/ClutteredMAVContinuous-v0"

#: filter settings for the task: closeness radii 0.3 m (3 map cells) and 0.5 m/s (SHERPA,
#: OptiSHERPA; with 0.3 m/s the wind's growth of the velocity boxes over a 6-step backup,
#: ±0.18 m/s, leaves too little room and SHERPA is often stuck: 960 stuck steps in 10
#: episodes on seeds 100..109, 0 with 0.5 m/s); the certified set on 0.1 m × 0.1 m/s
#: cells over |v_i| <= 1 m/s (one step of full command changes v by 0.16..0.24 m/s, so
#: coarser velocity cells leave no viable cell)
MAV_FILTER_PRESETS: dict[str, dict[str, Any]] = {
    "sherpa": {"epsilon": (0.3, 0.3, 0.5, 0.5)},
    "optisherpa": {"epsilon": (0.3, 0.3, 0.5, 0.5)},
    "certified": {"other_cell": 0.1, "other_bounds": (-1.0, 1.0, -1.0, 1.0)},
}


def mav_dynamics(state, u, theta, w, dt: float):
    """One step ``[x, y, vx, vy] -> [x', y', vx', vy']`` (lists of floats, arrays or
    Intervals): the quadrotor's point mass with ``g = 0``."""
    return quadrotor_dynamics(state, u, theta, w, dt, 0.0)


def mav_linear_model(p: ClutteredMAVParams, input_scale: float = 1.0) -> LinearIntervalModel:
    """Exact interval-matrix form of :func:`mav_dynamics` over the declared bounds Θ × W
    (float64, rounded outward; affine term widened by ``PLANT_ROUNDING_MARGIN``): the
    quadrotor's construction with ``g = 0``. ``input_scale``: as in
    :func:`~safe_explore.envs.quadrotor2d.quadrotor_linear_model` (``a_max`` for the
    continuous task's normalised command)."""
    return quadrotor_linear_model(p, input_scale)


def mav_true_step(p: ClutteredMAVParams) -> TrueStep:
    """Batched plant ``(states (N, 4), action_idx (N,), theta (N, 2), w (N, 2)) -> (N, 4)``
    (for :func:`~safe_explore.models.check_bounding_model`)."""
    return quadrotor_true_step(p)


def _to_frame(what: str, state: Any, anchor: Any, sign: float) -> np.ndarray:
    """``state + sign · (anchor, 0, 0)`` broadcast, shapes checked (``what`` names the
    state argument in the message)."""
    s = np.array(state, dtype=np.float64)
    q = np.asarray(anchor, dtype=np.float64)
    if s.shape[-1:] != (4,) or q.shape[-1:] != (2,):
        raise ValueError(f"{what} must have shape (..., 4) and anchor (..., 2), got "
                         f"{s.shape} and {q.shape}")
    s, q = np.broadcast_arrays(s, np.concatenate([q, np.zeros_like(q)], axis=-1))
    return s - q if sign < 0 else s + q


def project(state: np.ndarray, anchor: np.ndarray | Sequence[float]) -> np.ndarray:
    """State(s) ``(..., 4)`` in the frame of ``anchor`` ``(..., 2)`` (broadcast): position
    minus the anchor, velocity unchanged. Inverse: :func:`unproject`."""
    return _to_frame("state", state, anchor, -1.0)


def unproject(relative: np.ndarray, anchor: np.ndarray | Sequence[float]) -> np.ndarray:
    """Inverse of :func:`project`: ``(..., 4)`` relative states back to the field frame."""
    return _to_frame("relative", relative, anchor, 1.0)


def cell_anchor(position: np.ndarray | Sequence[float], cell: float | Sequence[float],
                origin: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Centre ``(..., 2)`` of the cell of a grid (``cell`` m per axis, corner at
    ``origin``) that holds ``position`` ``(..., 2)``: an anchor for :func:`project`."""
    pos = np.asarray(position, dtype=np.float64)
    c = np.broadcast_to(np.asarray(cell, dtype=np.float64), (2,))
    o = np.asarray(origin, dtype=np.float64)
    if pos.shape[-1:] != (2,) or not (c > 0).all():
        raise ValueError(f"position must have shape (..., 2) and cell be positive, got "
                         f"{pos.shape} and {cell!r}")
    return o + (np.floor((pos - o) / c) + 0.5) * c


def sample_layout(params: ClutteredMAVParams, rng: np.random.Generator,
                  start_xy: np.ndarray | Sequence[float] | None = None) -> Box:
    """An obstacle disposition ``(k, 2)`` drawn from ``rng`` inside the declared layout
    bounds of ``params`` (:func:`~safe_explore.envs.scenarios.sample_planar_layout`, up to
    2000 candidates), clear of the start clearance around ``start_xy`` (default
    ``params.start``) and of the goal clearance. Reproducible: the same generator state
    gives the same layout (``sample_layout(p, np.random.default_rng(j))`` for
    disposition ``j``). RuntimeError if fewer than ``n_obstacles[0]`` fit."""
    box = sample_planar_layout(params, rng, start_xy, max_tries=2000)
    if len(box) < params.n_obstacles[0]:
        raise RuntimeError(f"only {len(box)} obstacles fit the declared layout bounds, "
                           f"n_obstacles is {params.n_obstacles}")
    return box


class ClutteredMAVEnv(PlanarRoomEnv):
    """``safe_explore/ClutteredMAV-v0``: reach the goal box through random obstacles
    (``continuous=True``: ``safe_explore/ClutteredMAVContinuous-v0``). Spaces, spec,
    reset and step: :class:`~safe_explore.envs.planar_base.PlanarRoomEnv`.

    Args:
        params: declared constants and bounds (default ``ClutteredMAVParams()``).
        max_steps: truncation (steps of ``dt``).
        render_mode: None or ``"rgb_array"``.
        continuous: ``Box(-1, 1, (2,))`` actions, the normalised acceleration command
            ``u = a_max · a`` (the discrete action set's hull).
    """

    ENV_ID = MAV_ENV_ID
    CONTINUOUS_ENV_ID = MAV_CONTINUOUS_ENV_ID
    PRESETS = MAV_FILTER_PRESETS
    SCENARIO = ClutteredMAVScenario

    params: ClutteredMAVParams

    #: helpers of the anchor frame (see the module docstring)
    project = staticmethod(project)
    unproject = staticmethod(unproject)

    def __init__(self, params: ClutteredMAVParams | None = None, max_steps: int = 600,
                 render_mode: str | None = None, continuous: bool = False) -> None:
        super().__init__(params or ClutteredMAVParams(), max_steps, render_mode, continuous)
        #: the field's closure (the base's ``area``)
        self.field = self.area

    def build_model(self, input_scale: float) -> LinearIntervalModel:
        """:func:`mav_linear_model` of the task's params."""
        return mav_linear_model(self.params, input_scale)

    def projected_model(self) -> LinearIntervalModel:
        """Bounding model of the dynamics in the frame of any fixed anchor (state
        ``project(s, q)``): the same linear model as :attr:`bounding_model`, since the
        dynamics are translation-invariant (a fresh instance)."""
        return self.build_model(self.params.a_max if self.continuous else 1.0)

    def sample_layout(self, scn, rng, start_xy):
        """:func:`sample_layout` from the reset seed's generator (always drawn), replaced
        by the scenario's ``layout_seed`` disposition or its ``obstacles``."""
        p = self.params
        sampled = sample_layout(p, rng, start_xy)
        if scn.layout_seed is not None:
            return sample_layout(p, np.random.default_rng(scn.layout_seed), start_xy)
        return sampled if scn.obstacles is None else scn.obstacles

    def resolved_scenario(self, scn, **more):
        """The base's, with ``layout_seed`` resolved into ``obstacles``."""
        return super().resolved_scenario(scn, layout_seed=None, **more)

    def plant(self, state, u, theta, w):
        """One step of :func:`mav_dynamics` with the task's ``dt``."""
        return mav_dynamics(state, u, theta, w, self.params.dt)
