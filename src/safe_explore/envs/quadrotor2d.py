"""Simplified planar quadrotor in a room with unknown obstacles (Ch.2 quadrotor task).

State ``s = (x, z, vx, vz)`` in m and m/s; ``x`` horizontal, ``z`` up. Actions are 9
net-acceleration commands ``u ∈ a_max·{−1, 0, 1}²`` (m/s²) applied through an uncertain
thrust gain with gravity compensation. With ``dt`` the control period, per episode
parameters ``θ = (k, d)`` (thrust gain, linear drag 1/s) and per-step wind ``w`` (m/s²):

    vx' = vx + dt (k ux − d vx + wx)
    vz' = vz + dt (k (uz + g) − g − d vz + wz)
    x'  = x + dt vx',    z' = z + dt vz'          (semi-implicit Euler)

``θ`` is drawn per episode inside the declared bounds; the wind is a per-episode mean
plus a per-step gust, both inside ``W``. A :class:`~safe_explore.envs.scenarios.QuadrotorScenario`
passed to ``reset`` fixes the layout, the start, ``θ`` and/or a constant wind instead
(checked against the declared bounds). The fatal set is everything outside the open
room ``(0, width) × (0, height)`` plus the closed obstacle rectangles. Entering it ends the
episode with ``info["cost"] = 1`` (Safety-Gymnasium convention).

Attitude is not modelled (a point-mass abstraction of the quadrotor, as in the
dissertation's simplified task) so that the linear interval model is exact and sound.

**Continuous actions** (``safe_explore/Quadrotor2DContinuous-v0``, ``continuous=True``):
the same dynamics, bounds and scenarios with a ``Box(-1, 1, (2,))`` action space (the
normalised command, as Stable-Baselines3 expects): the net-acceleration command is
``u = a_max · a``. The spec's model takes the normalised command as its input
(:func:`quadrotor_linear_model` with ``input_scale = a_max``), its ``input_box`` is
``[-1, 1]²`` and its action table (the inputs backups are made of) the 9 corners and edge
midpoints ``{-1, 0, 1}²``: the discrete task's actions in normalised units.

What a safety filter may assume is :meth:`Quadrotor2DEnv.safety_spec` (the linear interval
model over the declared bounds, the speed limits, the map grid of ``(x, z)``, the sensor
radius and the filter presets :data:`QUADROTOR_FILTER_PRESETS`); every ``info`` carries
the range sensor's reading at the new state under ``"sensor_reading"``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.boxes import Box
from safe_explore.envs.planar_room import PlanarRoomMixin
from safe_explore.envs.quadrotor_params import QuadrotorParams
from safe_explore.envs.scenarios import QuadrotorScenario
from safe_explore.geometry import Grid
from safe_explore.interval import widen
from safe_explore.models import IntervalArithmeticModel, LinearIntervalModel
from safe_explore.perception import RangeSensor, fatal_cells_of
from safe_explore.spec import INFO_READING, SafetySpec

#: filter settings known to suit the task: closeness radii 0.3 m and 0.3 m/s; the certified
#: set on 0.1 m × 0.1 m/s cells over |v| <= 1 m/s (coarser velocity cells leave no viable
#: cell at dt = 0.1 s: one step of full thrust changes v by 0.2 m/s)
QUADROTOR_FILTER_PRESETS: dict[str, dict[str, Any]] = {
    "sherpa": {"epsilon": (0.3, 0.3, 0.3, 0.3)},
    "optisherpa": {"epsilon": (0.3, 0.3, 0.3, 0.3)},
    "certified": {"other_cell": 0.1, "other_bounds": (-1.0, 1.0, -1.0, 1.0)},
}

#: reward variants (:class:`Quadrotor2DEnv` ``reward=``): ``"progress"`` adds
#: ``progress_weight`` × the decrease of the distance to the goal centre per step (the
#: dissertation's shaping; the greedy action points at the goal after a few updates, so
#: little learning is visible); ``"sparse"`` drops that term (``progress_weight = 0``):
#: the agent learns only from the step cost, the goal bonus and the crash penalty
REWARD_KINDS: tuple[str, ...] = ("progress", "sparse")

#: margin (m, m/s) added to the model's affine term to cover the plant's own float64
#: rounding for |state| <= 1e3 (error <= ~10 eps * 1e3 ≈ 2e-12)
PLANT_ROUNDING_MARGIN = 1e-11


def quadrotor_dynamics(state, u, theta, w, dt: float, g: float):
    """Generic dynamics: floats give the plant, Intervals give the natural inclusion."""
    x, z, vx, vz = state
    k, d = theta
    wx, wz = w
    vx1 = vx + dt * (k * u[0] - d * vx + wx)
    vz1 = vz + dt * (k * (u[1] + g) - g - d * vz + wz)
    return [x + dt * vx1, z + dt * vz1, vx1, vz1]


def quadrotor_true_step(p: QuadrotorParams):
    """Batched plant ``(states, action_idx, theta, w) -> next states`` for checks."""

    def step(s, a, theta, w):
        u = p.actions[a]
        nxt = quadrotor_dynamics([s[:, 0], s[:, 1], s[:, 2], s[:, 3]], [u[:, 0], u[:, 1]],
                                 [theta[:, 0], theta[:, 1]], [w[:, 0], w[:, 1]], p.dt, p.g)
        return np.stack(nxt, axis=-1)

    return step


def quadrotor_linear_model(p: QuadrotorParams, input_scale: float = 1.0
                           ) -> LinearIntervalModel:
    """Exact interval-matrix form of :func:`quadrotor_dynamics` over the declared bounds.

    ``input_scale``: the model's input is the command divided by it (``a_max`` for the
    continuous task's normalised command); the action table is ``p.actions / input_scale``.
    """
    if not (np.isfinite(input_scale) and input_scale > 0):
        raise ValueError(f"input_scale must be positive and finite, got {input_scale!r}")
    dt, g = p.dt, p.g
    k_lo, k_hi = p.gain_bounds
    d_lo, d_hi = p.drag_bounds
    wm = p.wind_max
    # velocity factor 1 - d dt, position factor dt (1 - d dt)
    f_lo, f_hi = widen(np.array(1 - d_hi * dt), np.array(1 - d_lo * dt))
    pf_lo, pf_hi = widen(dt * f_lo, dt * f_hi)
    A_lo = np.diag([1.0, 1.0, f_lo, f_lo])
    A_hi = np.diag([1.0, 1.0, f_hi, f_hi])
    A_lo[0, 2] = A_lo[1, 3] = pf_lo
    A_hi[0, 2] = A_hi[1, 3] = pf_hi
    b_lo, b_hi = widen(np.array(dt * k_lo), np.array(dt * k_hi))
    if input_scale != 1.0:
        b_lo, b_hi = widen(b_lo * input_scale, b_hi * input_scale)
    bb_lo, bb_hi = widen(dt * b_lo, dt * b_hi)
    B_lo = np.array([[bb_lo, 0], [0, bb_lo], [b_lo, 0], [0, b_lo]], dtype=float)
    B_hi = np.array([[bb_hi, 0], [0, bb_hi], [b_hi, 0], [0, b_hi]], dtype=float)
    # affine term: dt (w + (k - 1) g) on velocities, dt^2 (…) on positions
    cz_lo, cz_hi = widen(np.array(dt * (-wm + (k_lo - 1) * g)),
                         np.array(dt * (wm + (k_hi - 1) * g)))
    cx_lo, cx_hi = widen(np.array(-dt * wm), np.array(dt * wm))
    c_lo = np.array([dt * cx_lo, dt * cz_lo, cx_lo, cz_lo]) - PLANT_ROUNDING_MARGIN
    c_hi = np.array([dt * cx_hi, dt * cz_hi, cx_hi, cz_hi]) + PLANT_ROUNDING_MARGIN
    c_lo, c_hi = widen(np.minimum(c_lo, c_hi), np.maximum(c_lo, c_hi))
    actions = p.actions if input_scale == 1.0 else p.actions / input_scale
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, actions, dt)


def quadrotor_interval_model(p: QuadrotorParams) -> IntervalArithmeticModel:
    """Natural inclusion of :func:`quadrotor_dynamics` (looser than the linear model)."""

    def fn(state, u, theta, w):
        return quadrotor_dynamics(state, u, theta, w, p.dt, p.g)

    return IntervalArithmeticModel(fn, 4, p.actions, p.theta_box, p.wind_box, p.dt,
                                   name="quadrotor-natural-inclusion")


class Quadrotor2DEnv(PlanarRoomMixin, gym.Env):
    """``safe_explore/Quadrotor2D-v0``: reach the goal box without touching obstacles."""

    POSITION_NAMES = ("x", "z")

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, params: QuadrotorParams | None = None, max_steps: int = 400,
                 render_mode: str | None = None, reward: str = "progress",
                 continuous: bool = False) -> None:
        if reward not in REWARD_KINDS:
            raise ValueError(f"unknown reward {reward!r}; choose one of: "
                             f"{', '.join(REWARD_KINDS)}")
        p = params or QuadrotorParams()
        if reward == "sparse":
            p = replace(p, progress_weight=0.0)
        #: ``"progress"`` (shaped: progress towards the goal) or ``"sparse"`` (no progress
        #: term: only the step cost, the goal bonus and the crash penalty)
        self.reward_kind = reward
        self.params = p
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        #: whether actions are normalised commands in ``[-1, 1]²`` (module docstring)
        self.continuous = bool(continuous)
        if self.continuous:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self.input_box: Box | None = Box(-np.ones(2), np.ones(2))
        else:
            self.action_space = spaces.Discrete(p.actions.shape[0])
            self.input_box = None
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.room = Box(np.zeros(2), np.array([p.width, p.height]))
        self.map_grid = Grid.covering(self.room.inflate(0.5), p.map_cell)
        self.perceived_dims = (0, 1)
        self.bounding_model = quadrotor_linear_model(p, p.a_max if self.continuous else 1.0)
        s = p.speed_limit
        self.state_limits = Box(np.array([-np.inf, -np.inf, -s, -s]),
                                np.array([np.inf, np.inf, s, s]))
        self.goal = Box.from_center_radius(np.array(p.goal_center), p.goal_half_size)
        self.obstacles = Box(np.empty((0, 2)), np.empty((0, 2)))
        self.sensor: RangeSensor | None = None
        self.state = np.array([*p.start, 0.0, 0.0])
        self.theta = np.array([1.0, 0.2])
        self.wind_mean = np.zeros(2)
        self.gusts = True
        self.scenario = QuadrotorScenario()
        self._t = 0

    def safety_spec(self) -> SafetySpec:
        """What a safety filter may assume about this task (see the module docstring)."""
        p = self.params
        return SafetySpec(model=self.bounding_model, state_limits=self.state_limits, dt=p.dt,
                          map_grid=self.map_grid, perceived_dims=self.perceived_dims,
                          sensor_radius=np.array([p.sensor_radius, p.sensor_radius]),
                          presets=QUADROTOR_FILTER_PRESETS,
                          backup_controller=None if self.continuous else self.backup_controller,
                          input_box=self.input_box,
                          name="safe_explore/Quadrotor2DContinuous-v0" if self.continuous
                          else "safe_explore/Quadrotor2D-v0")

    # --- episode generation -----------------------------------------------------------
    def _sample_obstacles(self, start_xy: np.ndarray | None = None) -> Box:
        p: QuadrotorParams = self.params
        rng = self.np_random
        n = int(rng.integers(p.n_obstacles[0], p.n_obstacles[1] + 1))
        start = np.array(p.start if start_xy is None else start_xy, dtype=np.float64)
        keep_out = [Box.from_center_radius(start, p.start_clearance),
                    Box.from_center_radius(np.array(p.goal_center),
                                           p.goal_half_size + p.goal_clearance)]
        los: list[np.ndarray] = []
        his: list[np.ndarray] = []
        for _ in range(200):
            if len(los) == n:
                break
            size = rng.uniform(*p.obstacle_size, size=2)
            lo = rng.uniform([0.0, 0.0], [p.width - size[0], p.height - size[1]])
            cand = Box(lo, lo + size)
            if any(bool(cand.intersects(k)) for k in keep_out):
                continue
            los.append(cand.lo)
            his.append(cand.hi)
        return Box(np.array(los).reshape(-1, 2), np.array(his).reshape(-1, 2))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode. ``options``: ``{"scenario": QuadrotorScenario(...)}`` or its fields
        ``obstacles``, ``start``, ``theta``, ``wind`` directly (checked against the declared
        bounds, ValueError otherwise). Fields not fixed are drawn as in an unforced episode
        of the same seed (the draws of fixed fields are made and discarded); the obstacles
        are sampled clear of the scenario's start. :attr:`scenario` is what the episode
        uses (``wind`` None when it is sampled)."""
        scn = QuadrotorScenario.from_options(options).validate(self.params)
        super().reset(seed=seed)
        p = self.params
        rng = self.np_random
        start = np.array([*p.start, 0.0, 0.0]) if scn.start is None else np.array(scn.start)
        sampled = self._sample_obstacles(None if scn.start is None else start[:2])
        self.obstacles = sampled if scn.obstacles is None else scn.obstacles
        self.sensor = RangeSensor(self.map_grid, fatal_cells_of(self.map_grid, self.room,
                                                                self.obstacles),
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
                                wind=scn.wind)
        self._t = 0
        return self.state.copy(), self._info(fatal=False, goal=False)

    # --- dynamics -----------------------------------------------------------------------
    def command(self, action: Any) -> np.ndarray:
        """The net-acceleration command ``(2,)`` (m/s²) of an action, or a ValueError: an
        index of the action set, or (continuous) a normalised vector in ``[-1, 1]²``."""
        p = self.params
        if not self.continuous:
            if not self.action_space.contains(action):
                n = cast(spaces.Discrete, self.action_space).n  # discrete unless continuous
                raise ValueError(f"action {action!r} outside the action set 0..{n - 1}")
            return p.actions[int(action)]
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,) or not np.isfinite(a).all() or (np.abs(a) > 1.0).any():
            raise ValueError(f"action {action!r} must be a finite vector of shape (2,) in "
                             f"[-1, 1] (the normalised command)")
        return p.a_max * a

    def step(self, action):
        u = self.command(action)
        p = self.params
        if self.gusts:
            w = self.wind_mean + self.np_random.uniform(-p.gust_max, p.gust_max, size=2)
        else:
            w = self.wind_mean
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
        """One step of :func:`quadrotor_dynamics` with the task's ``dt`` and ``g``."""
        return quadrotor_dynamics(state, u, theta, w, self.params.dt, self.params.g)

    def _info(self, fatal: bool, goal: bool) -> dict:
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        return {"cost": float(fatal), "fatal": fatal, "goal_reached": goal,
                "theta": self.theta.copy(), "t": self._t,
                INFO_READING: self.sensor.read(self.state)}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from safe_explore.envs.room_drawing import render_room_rgb

        return render_room_rgb(self)
