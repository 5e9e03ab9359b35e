"""``safe_explore/PlanarQuadrotor-v0``: the planar quadrotor with attitude (safe-control-gym's
2-D quadrotor; docs/planar_quadrotor.md, docs/methods.md §12).

State ``s = (x, ẋ, z, ż, θ, θ̇)`` (m, m/s, m, m/s, rad, rad/s; the peer's order), ``z`` up,
``θ`` the pitch (positive tilts the thrust towards +x). Inputs: the two rotor thrusts
``T1, T2 ∈ [0, t_max]`` (N, ``t_max`` = 0.2967 N, the peer's largest thrust per side):

    ẍ = sin θ (T1 + T2)/m + F_x/m,   z̈ = cos θ (T1 + T2)/m − g + F_z/m,
    θ̈ = L (T2 − T1) / (√2 I_yy)

held over the control period ``dt`` = 20 ms (50 Hz) and integrated by classical RK4 at
``physics_dt`` = 1 ms (the peer's physics runs at 1 kHz). Per episode ``(m, I_yy)`` is drawn
in the declared box and the wind force is a per-episode mean plus a per-period gust, both
in the declared ``W`` (:class:`PlanarQuadrotorParams`); a
:class:`PlanarQuadrotorScenario` fixes them (checked against the bounds).

Actions: ``continuous=True`` (default) a normalised ``a ∈ [-1, 1]²`` (``Box``, float32, as
Stable-Baselines3 expects), executed as ``T = t_max (1 + a)/2``; ``continuous=False`` an
index into the action table of 9 thrust pairs (:attr:`PlanarQuadrotorParams.actions`).

Tasks (``task=``):

- ``"figure8"`` (default): track the peer's figure-8 in the ``xz`` plane under its
  constraints ``|x| <= 2, |ẋ| <= 2, 0 <= z <= 2, |ż| <= 2, |θ| <= 0.2, |θ̇| <= 1`` (6 s,
  300 steps, start drawn as the peer's ``randomized_init``); reward ``exp(−Σ w_s e² −
  w_a Σ (T − T_hover)²)`` against the reference of the next step (``info["reference"]``).
  A step that ends outside the constraints has ``info["constraint_violation"]`` and
  ``info["cost"] = 1``; leaving the position box ``[-2, 2] × [0, 2]`` is *fatal* and ends
  the episode (the peer's ``done_on_out_of_bound``), the other violations do not.
- ``"room"``: reach the goal box in a 6 m × 4 m room whose walls and 1–4 box obstacles
  the range sensor reveals (as ``Quadrotor2D-v0``); touching them is fatal (``cost`` 1,
  the episode ends), the state limits bound speed, attitude and rate.

What a safety filter may assume is :meth:`PlanarQuadrotorEnv.safety_spec`: the validated
enclosure :class:`~safe_explore.models.planar_quadrotor_model.PlanarQuadrotorModel` over
the declared bounds (its input is the normalised thrust pair), the task's constraint box
as ``state_limits``, the map grid over ``(x, z)``, the sensor radius, the brake-and-level
``backup_controller`` on the action table
(:class:`~safe_explore.envs.planar_quadrotor_backup.PlanarQuadrotorBrake`) and, continuous,
``input_box = [-1, 1]²``. Every ``info`` carries the sensor's reading at the new state.

``backup_table="full"`` (continuous only; registered as
``safe_explore/PlanarQuadrotorContinuous-v0``): the spec's model, its backups and the brake
law use :attr:`PlanarQuadrotorParams.full_actions` (the 9 rows plus 12 whose collective
spans ``0 .. 2 T_hover``) and the figure-8 presets :data:`FULL_TABLE_PRESETS`; the
dynamics, spaces, scenarios and bounds are the same.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.boxes import Box
from safe_explore.envs.planar_quadrotor_backup import PlanarQuadrotorBrake
from safe_explore.envs.planar_quadrotor_hold import hover_hold_law
from safe_explore.envs.planar_quadrotor_params import (
    TASKS,
    PlanarQuadrotorParams,
    PlanarQuadrotorScenario,
    Task,
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.envs.scenarios import draw_plant, sample_planar_layout
from safe_explore.geometry import Grid
from safe_explore.models.hold_law import HoldLaw
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.planar_quadrotor_model import PlanarQuadrotorModel
from safe_explore.perception import RangeSensor, fatal_cells_of
from safe_explore.spec import INFO_READING, SafetySpec

__all__ = ["FULL_TABLE_PRESETS", "PLANAR_QUADROTOR_FILTER_PRESETS", "PlanarQuadrotorEnv",
           "PlanarQuadrotorParams", "PlanarQuadrotorScenario", "planar_quadrotor_model",
           "planar_quadrotor_physics", "planar_quadrotor_vertex_scenarios"]

#: filter settings known to suit the figure-8 (``SafetySpec.presets``): OptiSHERPA with 3
#: neighbours and 32 backup candidates per search (default 6 and 64), chosen on tuning
#: seeds 9000-9039 (same fatal episodes, stuck steps 17.8 % vs 17.0 %, about 1.7x faster
#: median and 2.6x lower p99 decisions); SHERPA keeps its defaults (no setting tried beat
#: them on stuck steps). docs/planar_quadrotor.md, "This library's filters".
#: SHERPA and OptiSHERPA also seed their backup searches with the spec's brake-and-level
#: controller (``seed_controller``) and get closeness radii of 0.6 m/s on the velocities and none on
#: the attitude (the default 0.03 rad / 0.15 rad/s keep every backup at the attitude already
#: visited, so none can level a tilted start), chosen with the brake-and-level backup
#: controller on tuning seeds 9000-9007 (docs/planar_quadrotor.md, "Backups that brake").
FIGURE8_EPSILON: tuple[float, ...] = (0.3, 0.6, 0.3, 0.6, math.inf, math.inf)
PLANAR_QUADROTOR_FILTER_PRESETS: dict[str, dict[str, Any]] = {
    "sherpa": {"epsilon": FIGURE8_EPSILON, "seed_controller": True},
    "optisherpa": {"n_neighbours": 3, "n_candidates": 32, "epsilon": FIGURE8_EPSILON,
                   "seed_controller": True},
}
#: the figure-8 presets with the full backup table (``backup_table="full"``): those of
#: :data:`PLANAR_QUADROTOR_FILTER_PRESETS` and backups of at least ``FULL_MIN_BACKUP``
#: periods (0.4 s; default 6), so that a held backup must keep its boxes safe long enough
#: to brake; chosen under random continuous proposals at the 16 vertices on tuning seeds
#: 9000-9003 (16 fatal of 64 episodes; 6: 62, 12: 47), also the best for the LQR tracker
#: on seed 9000 (4 of 16; 6: 10, 12: 15; the 9-row table has none there):
#: docs/planar_quadrotor.md, "Continuous backups with the full table".
FULL_MIN_BACKUP = 20
FULL_TABLE_PRESETS: dict[str, dict[str, Any]] = {
    name: {**settings, "min_backup": FULL_MIN_BACKUP}
    for name, settings in PLANAR_QUADROTOR_FILTER_PRESETS.items()}


def _rhs(s: np.ndarray, acc: np.ndarray, alpha: np.ndarray, fx: np.ndarray,
         fz: np.ndarray, g: float) -> np.ndarray:
    th = s[:, 4]
    return np.stack([s[:, 1], np.sin(th) * acc + fx, s[:, 3], np.cos(th) * acc - g + fz,
                     s[:, 5], alpha], axis=-1)


def planar_quadrotor_physics(states: np.ndarray, thrust: np.ndarray, mass: np.ndarray,
                             inertia: np.ndarray, wind: np.ndarray,
                             p: PlanarQuadrotorParams) -> np.ndarray:
    """One control period of the plant, batched: ``states`` ``(N, 6)``, rotor thrusts
    ``(N, 2)`` (N), ``mass``, ``inertia`` ``(N,)``, wind force ``(N, 2)`` (N, held over the
    period) -> ``(N, 6)``, by ``p.substeps`` classical RK4 steps of ``p.physics_dt``."""
    s = np.array(states, dtype=np.float64)
    t = np.asarray(thrust, dtype=np.float64)
    m = np.asarray(mass, dtype=np.float64)
    acc = (t[:, 0] + t[:, 1]) / m
    alpha = p.arm * (t[:, 1] - t[:, 0]) / (np.sqrt(2.0) * np.asarray(inertia))
    w = np.asarray(wind, dtype=np.float64)
    fx, fz = w[:, 0] / m, w[:, 1] / m
    h = p.physics_dt
    for _ in range(p.substeps):
        k1 = _rhs(s, acc, alpha, fx, fz, p.g)
        k2 = _rhs(s + 0.5 * h * k1, acc, alpha, fx, fz, p.g)
        k3 = _rhs(s + 0.5 * h * k2, acc, alpha, fx, fz, p.g)
        k4 = _rhs(s + h * k3, acc, alpha, fx, fz, p.g)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def planar_quadrotor_model(p: PlanarQuadrotorParams, substeps: int | None = None,
                           actions: np.ndarray | None = None) -> PlanarQuadrotorModel:
    """The validated enclosure over the declared bounds of ``p`` (input: the normalised
    thrust pair; action table ``actions``, default ``p.actions``) of the RK4 plant with
    ``substeps`` sub-steps (default ``p.substeps``; 0: of the exact flow)."""
    rows = p.actions if actions is None else actions
    return PlanarQuadrotorModel(rows, p.dt, p.substeps if substeps is None else substeps,
                                p.mass_bounds, p.inertia_bounds, p.arm, p.g, p.t_max,
                                (p.wind_max, p.wind_max))


class PlanarQuadrotorEnv(gym.Env):
    """``safe_explore/PlanarQuadrotor-v0`` (module docstring).

    Args:
        task: ``"figure8"`` or ``"room"``.
        params: :class:`PlanarQuadrotorParams` (declared constants and bounds).
        max_steps: truncation in control periods (default: 6 s figure-8, 15 s room).
        continuous: normalised thrusts ``Box(-1, 1, (2,))`` (default) or an index into the
            action table.
        backup_table: the rows the spec's model, its backups and the brake-and-level law
            use (continuous only; the discrete env's rows are its action set):
            ``"table"`` (default) the 9-row action table, ``"full"``
            (:attr:`PlanarQuadrotorParams.full_actions`, ``safe_explore/
            PlanarQuadrotorContinuous-v0``) those 9 and 12 more whose collective spans
            ``0 .. 2 T_hover`` of the thrust box, with the figure-8 presets of
            :data:`FULL_TABLE_PRESETS`.
        render_mode: None only (no renderer).
    """

    metadata = {"render_modes": [], "render_fps": 50}
    ENV_ID = "safe_explore/PlanarQuadrotor-v0"

    def __init__(self, task: Task = "figure8", params: PlanarQuadrotorParams | None = None,
                 max_steps: int | None = None, continuous: bool = True,
                 backup_table: str = "table", render_mode: str | None = None) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; choose one of: {', '.join(TASKS)}")
        if backup_table != "table" and not continuous:
            raise ValueError(f"backup_table={backup_table!r} needs continuous=True (the "
                             "discrete env's backups are rows of its action set)")
        if render_mode is not None:
            raise ValueError(f"unsupported render_mode {render_mode!r} (this env has no "
                             "renderer)")
        p = params if params is not None else PlanarQuadrotorParams()
        if not isinstance(p, PlanarQuadrotorParams):
            raise ValueError(f"params must be PlanarQuadrotorParams, got {type(p).__name__}")
        self.task: Task = task
        self.params = p
        self.render_mode = render_mode
        default = p.episode_s if task == "figure8" else p.room_episode_s
        steps = int(round(default / p.dt)) if max_steps is None else max_steps
        if isinstance(steps, bool) or int(steps) != steps or steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.max_steps = int(steps)
        self.continuous = bool(continuous)
        backup_rows = p.backup_actions(backup_table)  # ValueError naming the choices
        self.backup_table = backup_table
        self.action_space: spaces.Space[Any]
        if self.continuous:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self.input_box: Box | None = Box(-np.ones(2), np.ones(2))
        else:
            self.action_space = spaces.Discrete(p.actions.shape[0])
            self.input_box = None
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float64)
        if task == "figure8":
            self.area = p.figure8_area()
            lims = (p.constraint_lo, p.constraint_hi)
            self.goal: Box | None = None
        else:
            self.area = Box(np.zeros(2), np.array([p.width, p.height]))
            lims = (p.room_lo, p.room_hi)
            self.goal = Box.from_center_radius(np.array(p.goal_center, dtype=np.float64),
                                               p.goal_half_size)
        #: the task's closed constraint box over the 6 states (``±inf`` where unbounded)
        self.state_limits = Box(np.array(lims[0], dtype=np.float64),
                                np.array(lims[1], dtype=np.float64))
        self.map_grid = Grid.covering(self.area.inflate(0.5), p.map_cell)
        self.perceived_dims = (0, 2)
        self.bounding_model = planar_quadrotor_model(p, actions=backup_rows)
        #: the brake-and-level law on the backup rows (``SafetySpec.backup_controller``)
        self.backup_controller = PlanarQuadrotorBrake(p, actions=backup_rows)
        #: the hover hold law and its certificate's interval-linear model (continuous
        #: figure-8 only: ``SafetySpec.hold_law``, ``hold_model``; docs/planar_quadrotor.md,
        #: "A certified invariant set")
        self.hold_law: HoldLaw | None = None
        self.hold_model: LinearIntervalModel | None = None
        if self.continuous and task == "figure8":
            self.hold_law, self.hold_model = hover_hold_law(p)
        self.obstacles = Box(np.empty((0, 2)), np.empty((0, 2)))
        self.sensor: RangeSensor | None = None
        self.state = self._room_start()
        self.theta = np.array([p.mass, p.inertia])
        self.wind_mean = np.zeros(2)
        self.gusts = True
        self.scenario = PlanarQuadrotorScenario()
        self._t = 0

    # --- what a filter may assume ------------------------------------------------------------
    def safety_spec(self) -> SafetySpec:
        """The validated enclosure over the declared bounds, the task's constraint box,
        the map grid over ``(x, z)`` with the sensor radius, the brake-and-level backup
        controller, the room's goal, (continuous) ``input_box = [-1, 1]²`` and (continuous
        figure-8) the hover hold law with its interval-linear model
        (:func:`~safe_explore.envs.planar_quadrotor_hold.hover_hold_law`)."""
        p = self.params
        name = self.ENV_ID if self.task == "figure8" else f"{self.ENV_ID}[room]"
        return SafetySpec(model=self.bounding_model, state_limits=self.state_limits, dt=p.dt,
                          map_grid=self.map_grid, perceived_dims=self.perceived_dims,
                          sensor_radius=np.array([p.sensor_radius, p.sensor_radius]),
                          input_box=self.input_box, goal=self.goal, name=name,
                          backup_controller=self.backup_controller,
                          presets=self._presets(), hold_law=self.hold_law,
                          hold_model=self.hold_model)

    def _presets(self) -> dict[str, dict[str, Any]]:
        """The figure-8's filter presets (the full backup table's when it is in use)."""
        if self.task != "figure8":
            return {}
        if self.backup_table == "full":
            return FULL_TABLE_PRESETS
        return PLANAR_QUADROTOR_FILTER_PRESETS

    # --- episodes ----------------------------------------------------------------------------
    def _room_start(self) -> np.ndarray:
        sx, sz = self.params.start
        return np.array([sx, 0.0, sz, 0.0, 0.0, 0.0])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode. ``options``: ``{"scenario": PlanarQuadrotorScenario(...)}`` or its
        fields (checked against the declared bounds; ValueError naming the field). Fields
        not fixed are drawn as in an unforced episode of the same seed."""
        scn = PlanarQuadrotorScenario.from_options(options).validate(self.params, self.task)
        super().reset(seed=seed)
        p = self.params
        rng = self.np_random
        if self.task == "room":
            start = self._room_start() if scn.start is None else np.array(scn.start)
            sampled = sample_planar_layout(p.room_layout(), rng, start[[0, 2]], max_tries=200)
            self.obstacles = sampled if scn.obstacles is None else scn.obstacles
        else:
            drawn = rng.uniform(p.init_lo, p.init_hi)
            start = drawn if scn.start is None else np.array(scn.start)
            self.obstacles = Box(np.empty((0, 2)), np.empty((0, 2)))
        self.sensor = RangeSensor(self.map_grid,
                                  fatal_cells_of(self.map_grid, self.area, self.obstacles),
                                  p.sensor_radius, dims=self.perceived_dims)
        self.theta, self.wind_mean, self.gusts = draw_plant(
            scn, rng, (p.mass_bounds, p.inertia_bounds), p.wind_mean_max)
        self.state = start.astype(np.float64)
        self.scenario = replace(scn, obstacles=self.obstacles if self.task == "room" else None,
                                start=self.state, theta=self.theta)
        self._t = 0
        return self.state.copy(), self._info(fatal=False, violation=False, goal=False,
                                             thrust=np.full(2, p.hover_thrust))

    def thrust_of(self, action: Any) -> np.ndarray:
        """The rotor thrusts ``(2,)`` (N) of an action, or a ValueError: an index of the
        action table, or (continuous) a finite normalised vector in ``[-1, 1]²``."""
        p = self.params
        if not self.continuous:
            if not self.action_space.contains(action):
                n = cast(spaces.Discrete, self.action_space).n
                raise ValueError(f"action {action!r} outside the action set 0..{n - 1}")
            return p.thrust(p.actions[int(action)])
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,) or not np.isfinite(a).all() or (np.abs(a) > 1.0).any():
            raise ValueError(f"action {action!r} must be a finite vector of shape (2,) in "
                             "[-1, 1] (the normalised thrusts T = t_max (1 + a)/2)")
        return p.thrust(a)

    def is_fatal(self, state: np.ndarray) -> bool:
        """Figure-8: the position left the closed box ``[-2, 2] × [0, 2]``; room: it is
        not inside the open room or lies in a closed obstacle."""
        pos = np.asarray(state, dtype=np.float64)[[0, 2]]
        if self.task == "figure8":
            return not bool(self.area.contains(pos))
        if not ((pos > self.area.lo).all() and (pos < self.area.hi).all()):
            return True
        return bool(self.obstacles.contains(pos).any()) if len(self.obstacles) else False

    # --- stress-agent wiring (safe_explore.agents.continuous) ------------------------------
    def nearest_hazard(self, state: np.ndarray) -> np.ndarray:
        """Nearest point ``(2,)`` (m) of the fatal set to the position ``(x, z)`` of
        ``state`` ``(6,)``: on a side of the figure-8's position box or of the room, or on
        an obstacle (the position itself when it is fatal)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (6,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (6,) array (x, ẋ, z, ż, θ, θ̇), got {s}")
        pos = s[[0, 2]]
        if self.is_fatal(s):
            return pos.copy()
        (x0, z0), (x1, z1) = self.area.lo, self.area.hi
        a, b = pos
        pts = np.array([[x0, b], [x1, b], [a, z0], [a, z1]])
        if len(self.obstacles):
            pts = np.concatenate([pts, np.clip(pos, self.obstacles.lo, self.obstacles.hi)])
        return pts[int(np.argmin(np.linalg.norm(pts - pos, axis=1)))].copy()

    def nominal_next_positions(self, state: np.ndarray, inputs: np.ndarray | None = None,
                               periods: int = 1) -> np.ndarray:
        """Positions ``(x, z)`` ``(K, 2)`` (m) after ``periods`` control periods holding
        each input: the action table's rows (``inputs`` None) or normalised thrust pairs
        ``(K, 2)``, under the nominal ``(m, I_yy)``, no wind, one RK4 step a period (a
        nominal prediction for stress agents, not the plant)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (6,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (6,) array (x, ẋ, z, ż, θ, θ̇), got {s}")
        if isinstance(periods, bool) or int(periods) != periods or periods < 1:
            raise ValueError(f"periods must be a positive integer, got {periods!r}")
        p = self.params
        u = p.actions if inputs is None else np.asarray(inputs, dtype=np.float64).reshape(-1, 2)
        coarse = replace(p, physics_dt=p.dt)
        k = u.shape[0]
        x = np.repeat(s[None], k, 0)
        for _ in range(int(periods)):
            x = planar_quadrotor_physics(x, p.thrust(u), np.full(k, p.mass),
                                         np.full(k, p.inertia), np.zeros((k, 2)), coarse)
        return x[:, [0, 2]]

    def step(self, action):
        thrust = self.thrust_of(action)
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        p = self.params
        if self.gusts:
            w = self.wind_mean + self.np_random.uniform(-p.wind_gust_max, p.wind_gust_max, 2)
        else:
            w = self.wind_mean
        prev = self.state
        self.state = planar_quadrotor_physics(prev[None], thrust[None], self.theta[:1],
                                              self.theta[1:], w[None], p)[0]
        self._t += 1
        fatal = self.is_fatal(self.state)
        violation = fatal or not bool(self.state_limits.contains(self.state))
        reward, goal = self._reward(prev, fatal, thrust, self._t * p.dt)
        terminated = fatal or goal
        truncated = (not terminated) and self._t >= self.max_steps
        return (self.state.copy(), float(reward), terminated, truncated,
                self._info(fatal, violation, goal, thrust))

    def _reward(self, prev: np.ndarray, fatal: bool, thrust: np.ndarray, t: float
                ) -> tuple[float, bool]:
        """``(reward, goal)`` of a step from ``prev`` to :attr:`state` ending at time ``t``
        (s) with the last thrusts ``thrust`` (N): the figure-8's tracking reward against
        the reference at ``t``, or the room's progress, crash and goal terms."""
        p = self.params
        if self.task == "figure8":
            err = self.state - p.reference(t)
            act = thrust - p.hover_thrust
            cost = float(np.sum(np.asarray(p.reward_state_weight) * err * err)
                         + p.reward_action_weight * np.sum(act * act))
            return float(np.exp(-cost)), False
        assert self.goal is not None  # the room task has one
        goal = (not fatal) and bool(self.goal.contains(self.state[[0, 2]]))
        progress = self._goal_distance(prev) - self._goal_distance(self.state)
        reward = p.step_reward + p.progress_weight * progress
        reward += p.crash_reward if fatal else (p.goal_reward if goal else 0.0)
        return reward, goal

    def _goal_distance(self, s: np.ndarray) -> float:
        assert self.goal is not None
        return float(np.linalg.norm(s[[0, 2]] - self.goal.center))

    def _info(self, fatal: bool, violation: bool, goal: bool, thrust: np.ndarray) -> dict:
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        info = {"cost": float(fatal or violation), "fatal": fatal,
                "constraint_violation": violation, "goal_reached": goal,
                "theta": self.theta.copy(), "t": self._t, "thrust": np.array(thrust),
                INFO_READING: self.sensor.read(self.state)}
        if self.task == "figure8":
            info["reference"] = self.params.reference(
                min(self._t + 1, self.max_steps) * self.params.dt)
        return info
