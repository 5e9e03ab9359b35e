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
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.boxes import Box
from safe_explore.envs.cluttered_mav_params import ClutteredMAVParams
from safe_explore.envs.planar_room import PlanarRoomMixin
from safe_explore.envs.quadrotor2d import quadrotor_dynamics, quadrotor_linear_model
from safe_explore.envs.quadrotor_params import QuadrotorParams
from safe_explore.envs.scenarios import ClutteredMAVScenario, sample_planar_layout
from safe_explore.geometry import Grid
from safe_explore.models import LinearIntervalModel
from safe_explore.models.check import TrueStep
from safe_explore.perception import RangeSensor, fatal_cells_of
from safe_explore.spec import INFO_READING, SafetySpec

__all__ = ["MAV_ENV_ID", "MAV_FILTER_PRESETS", "ClutteredMAVEnv", "ClutteredMAVParams",
           "cell_anchor", "mav_dynamics", "mav_linear_model", "mav_true_step", "project",
           "sample_layout", "unproject"]

MAV_ENV_ID = "safe_explore/ClutteredMAV-v0"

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


def _as_quadrotor(p: ClutteredMAVParams) -> QuadrotorParams:
    """The quadrotor params with the MAV's dynamics (``g = 0``), for the model builder."""
    return QuadrotorParams(dt=p.dt, g=0.0, a_max=p.a_max, gain_bounds=p.gain_bounds,
                           drag_bounds=p.drag_bounds, wind_mean_max=p.wind_mean_max,
                           gust_max=p.gust_max, actions=np.array(p.actions))


def mav_linear_model(p: ClutteredMAVParams) -> LinearIntervalModel:
    """Exact interval-matrix form of :func:`mav_dynamics` over the declared bounds Θ × W
    (float64, rounded outward; affine term widened by ``PLANT_ROUNDING_MARGIN``)."""
    return quadrotor_linear_model(_as_quadrotor(p))


def mav_true_step(p: ClutteredMAVParams) -> TrueStep:
    """Batched plant ``(states (N, 4), action_idx (N,), theta (N, 2), w (N, 2)) -> (N, 4)``
    (for :func:`~safe_explore.models.check_bounding_model`)."""

    def step(s, a, theta, w):
        u = p.actions[a]
        nxt = mav_dynamics([s[:, 0], s[:, 1], s[:, 2], s[:, 3]], [u[:, 0], u[:, 1]],
                           [theta[:, 0], theta[:, 1]], [w[:, 0], w[:, 1]], p.dt)
        return np.stack(nxt, axis=-1)

    return step


def project(state: np.ndarray, anchor: np.ndarray | Sequence[float]) -> np.ndarray:
    """State(s) ``(..., 4)`` in the frame of ``anchor`` ``(..., 2)`` (broadcast): position
    minus the anchor, velocity unchanged. Inverse: :func:`unproject`."""
    s = np.array(state, dtype=np.float64)
    q = np.asarray(anchor, dtype=np.float64)
    if s.shape[-1:] != (4,) or q.shape[-1:] != (2,):
        raise ValueError(f"state must have shape (..., 4) and anchor (..., 2), got "
                         f"{s.shape} and {q.shape}")
    s, q = np.broadcast_arrays(s, np.concatenate([q, np.zeros_like(q)], axis=-1))
    return s - q


def unproject(relative: np.ndarray, anchor: np.ndarray | Sequence[float]) -> np.ndarray:
    """Inverse of :func:`project`: ``(..., 4)`` relative states back to the field frame."""
    r = np.array(relative, dtype=np.float64)
    q = np.asarray(anchor, dtype=np.float64)
    if r.shape[-1:] != (4,) or q.shape[-1:] != (2,):
        raise ValueError(f"relative must have shape (..., 4) and anchor (..., 2), got "
                         f"{r.shape} and {q.shape}")
    r, q = np.broadcast_arrays(r, np.concatenate([q, np.zeros_like(q)], axis=-1))
    return r + q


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


class ClutteredMAVEnv(PlanarRoomMixin, gym.Env):
    """``safe_explore/ClutteredMAV-v0``: reach the goal box through random obstacles.

    Args:
        params: declared constants and bounds (default ``ClutteredMAVParams()``).
        max_steps: truncation (steps of ``dt``).
        render_mode: None or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    #: helpers of the anchor frame (see the module docstring)
    project = staticmethod(project)
    unproject = staticmethod(unproject)

    def __init__(self, params: ClutteredMAVParams | None = None, max_steps: int = 600,
                 render_mode: str | None = None) -> None:
        self.params = p = params or ClutteredMAVParams()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        assert p.actions is not None  # ClutteredMAVParams.__post_init__ fills it in
        self.action_space = spaces.Discrete(p.actions.shape[0])
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.field = p.field
        self.map_grid = Grid.covering(self.field.inflate(0.5), p.map_cell)
        self.perceived_dims = (0, 1)
        self.bounding_model = mav_linear_model(p)
        s = p.speed_limit
        self.state_limits = Box(np.array([-np.inf, -np.inf, -s, -s]),
                                np.array([np.inf, np.inf, s, s]))
        self.goal = Box.from_center_radius(np.array(p.goal_center, dtype=np.float64),
                                           p.goal_half_size)
        self.obstacles = Box(np.empty((0, 2)), np.empty((0, 2)))
        self.sensor: RangeSensor | None = None
        self.state = np.array([*p.start, 0.0, 0.0])
        self.theta = p.theta_box.center
        self.wind_mean = np.zeros(2)
        self.gusts = True
        self.scenario = ClutteredMAVScenario()
        self._t = 0

    # --- what a filter may assume ----------------------------------------------------------
    def safety_spec(self) -> SafetySpec:
        """The linear interval model over Θ × W, the speed limits, the map grid of
        ``(x, y)``, the sensor radius, :data:`MAV_FILTER_PRESETS` and the brake law."""
        p = self.params
        return SafetySpec(model=self.bounding_model, state_limits=self.state_limits, dt=p.dt,
                          map_grid=self.map_grid, perceived_dims=self.perceived_dims,
                          sensor_radius=np.array([p.sensor_radius, p.sensor_radius]),
                          presets=MAV_FILTER_PRESETS,
                          backup_controller=self.backup_controller, name=MAV_ENV_ID)

    def projected_model(self) -> LinearIntervalModel:
        """Bounding model of the dynamics in the frame of any fixed anchor (state
        ``project(s, q)``): the same linear model as :attr:`bounding_model`, since the
        dynamics are translation-invariant (a fresh instance)."""
        return mav_linear_model(self.params)

    # --- episodes ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode. ``options``: ``{"scenario": ClutteredMAVScenario(...)}`` or its
        fields ``obstacles``, ``start``, ``theta``, ``wind``, ``layout_seed`` directly
        (checked against the declared bounds; ValueError naming the field otherwise).
        Fields not fixed are drawn as in an unforced episode of the same seed (the draws
        of fixed fields are made and discarded); sampled obstacles keep clear of the
        scenario's start. :attr:`scenario` is what the episode uses, replayable
        (``layout_seed`` resolved into ``obstacles``; ``wind`` None when sampled)."""
        scn = ClutteredMAVScenario.from_options(options).validate(self.params)
        super().reset(seed=seed)
        p = self.params
        rng = self.np_random
        start = np.array([*p.start, 0.0, 0.0]) if scn.start is None else np.array(scn.start)
        sampled = sample_layout(p, rng, start[:2])
        if scn.layout_seed is not None:
            self.obstacles = sample_layout(p, np.random.default_rng(scn.layout_seed),
                                           start[:2])
        else:
            self.obstacles = sampled if scn.obstacles is None else scn.obstacles
        self.sensor = RangeSensor(self.map_grid,
                                  fatal_cells_of(self.map_grid, self.field, self.obstacles),
                                  p.sensor_radius, dims=self.perceived_dims)
        self.theta = np.array([rng.uniform(*p.gain_bounds), rng.uniform(*p.drag_bounds)])
        self.wind_mean = rng.uniform(-p.wind_mean_max, p.wind_mean_max, size=2)
        if scn.theta is not None:
            self.theta = np.array(scn.theta)
        self.gusts = scn.wind is None
        if not self.gusts:
            self.wind_mean = np.array(scn.wind)
        self.state = start
        self.scenario = replace(scn, obstacles=self.obstacles, start=start, theta=self.theta,
                                layout_seed=None)
        self._t = 0
        return self.state.copy(), self._info(fatal=False, goal=False)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(
                f"action {action!r} outside the action set 0..{self.action_space.n - 1}")
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        p = self.params
        if self.gusts:
            w = self.wind_mean + self.np_random.uniform(-p.gust_max, p.gust_max, size=2)
        else:
            w = self.wind_mean
        u = p.actions[int(action)]
        prev = self.state
        self.state = np.array(self.plant(list(prev), list(u), list(self.theta), list(w)),
                              dtype=np.float64)
        self._t += 1
        fatal = self.is_fatal(self.state[:2])
        goal = (not fatal) and bool(self.goal.contains(self.state[:2]))
        progress = self._goal_distance(prev) - self._goal_distance(self.state)
        reward = p.step_reward + p.progress_weight * progress
        if fatal:
            reward += p.crash_reward
        elif goal:
            reward += p.goal_reward
        terminated = fatal or goal
        truncated = (not terminated) and self._t >= self.max_steps
        return self.state.copy(), float(reward), terminated, truncated, self._info(fatal, goal)

    def plant(self, state, u, theta, w):
        """One step of :func:`mav_dynamics` with the task's ``dt``."""
        return mav_dynamics(state, u, theta, w, self.params.dt)

    def _info(self, fatal: bool, goal: bool) -> dict:
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        return {"cost": float(fatal), "fatal": fatal, "goal_reached": goal,
                "theta": self.theta.copy(), "t": self._t,
                INFO_READING: self.sensor.read(self.state)}

    def render(self):
        """An RGB frame (H, W, 3) of the field, obstacles, goal and MAV (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        from safe_explore.envs.room_drawing import render_room_rgb

        return render_room_rgb(self)
