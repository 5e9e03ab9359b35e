"""A rotorpy Crazyflie in a cluttered 3-D room: ``safe_explore/RotorpyRoom-v0``.

The plant is rotorpy's ``Multirotor`` with its Crazyflie parameters
(``rotorpy.vehicles.crazyflie_params.quad_params``: rotor drag ``k_d``, induced inflow
``k_z``, first-order motor lag ``tau_m`` = 0.072 s; ``aero=True``) under its
``SE3Control`` as the inner loop at ``inner_dt`` (100 Hz). The agent commands a 3-D
velocity setpoint held for one control period ``dt`` (0.5 s): at every inner step the
controller gets the flat output ``x`` = the current position, ``x_dot`` = the setpoint,
zero higher derivatives and yaw, so it acts as a velocity loop (no position memory: the
closed loop is translation-invariant). rotorpy is imported lazily, only when an env is
built, so the core installs and imports without it (``pip install 'safe-explore[rotorpy]'``).

Observation ``s = (x, y, z, vx, vy, vz, ax, ay, az)`` (m, m/s, m/s²), the model's state:
position, velocity and the thrust acceleration (world frame, 0 in hover; it carries the
tilt, without which a model of the loop is uninformative, docs/rotorpy.md); body rates
and rotor speeds are hidden (the identified model's margins absorb them).
Actions: the discrete env takes an index into the 27 setpoints ``{-1, 0, 1}³ ·
v_cmd`` (:attr:`RotorpyRoomParams.actions`, normalised rows), ``continuous=True``
(``safe_explore/RotorpyRoomContinuous-v0``) a ``Box(-1, 1, (3,))`` normalised setpoint
``v_sp = a · v_cmd`` (its hull).

Fatal set (checked at the control instants, the instants the model predicts): the
centre of the vehicle within ``body_radius`` of a wall, the floor, the ceiling or an
obstacle, i.e. outside the open room shrunk by ``body_radius`` or in a closed obstacle
box grown by it. ``info["contact_between"]`` reports whether any inner step (10 ms) was
in that set (not part of the fatal set; measured and reported in docs/rotorpy.md).

Perception: the project's box-neighbourhood :class:`~safe_explore.perception.RangeSensor`
on a 3-D grid over ``(x, y, z)`` (0.1 m cells over the room plus 0.5 m); it sees through
obstacles, as the planar tasks' sensor does (no occlusion).

The safety spec's model is the piecewise identified model of the closed loop stored in
``safe_explore/data/rotorpy_crazyflie_piecewise.json`` (:func:`identify_rotorpy_model`
regenerates it: fitted on tuning seeds 9000–9059, validated on 9060–9079).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.linalg import solve_discrete_are

from safe_explore.boxes import Box
from safe_explore.geometry import Grid
from safe_explore.models.hold_law import HoldLaw
from safe_explore.models.identification import Transitions
from safe_explore.models.piecewise import (
    PiecewiseIdentificationResult,
    PiecewiseIntervalModel,
    identify_piecewise,
    read_piecewise_model,
)
from safe_explore.perception import RangeSensor, fatal_cells_of
from safe_explore.spec import INFO_READING, SafetySpec

__all__ = ["INSTALL_HINT", "MODEL_FILE", "ROTORPY_CONTINUOUS_ENV_ID", "ROTORPY_ENV_ID",
           "ROTORPY_FILTER_PRESETS", "CrazyflieLoop", "RotorpyRoomEnv", "RotorpyRoomParams",
           "collect_rotorpy_transitions", "identify_rotorpy_model", "room_fatal_cells",
           "room_goal", "room_map_grid", "room_sensor", "rotorpy_model", "rotorpy_safety_spec",
           "sample_room_layout", "HOLD_KAPPA", "HOLD_REACH", "HOLD_WEIGHTS",
           "rotorpy_hold_gain", "rotorpy_hold_law"]

ROTORPY_ENV_ID = "safe_explore/RotorpyRoom-v0"
ROTORPY_CONTINUOUS_ENV_ID = "safe_explore/RotorpyRoomContinuous-v0"
INSTALL_HINT = "pip install 'safe-explore[rotorpy]'"
#: the stored piecewise model of the closed loop (package data)
MODEL_FILE = "rotorpy_crazyflie_piecewise.json"

#: SHERPA / OptiSHERPA settings: closeness radii (m, m/s, m/s²) of 0.6 m (a 0.5 s step at
#: the setpoint limit plus the growth of a hover backup's box), 0.3 / 0.2 m/s, 5 m/s², and
#: backups of at least 3 steps (1.5 s); compared on tuning seeds 9000-9001 (docs/rotorpy.md:
#: with 0.3 m every proposal was refused)
ROTORPY_FILTER_PRESETS: dict[str, dict[str, Any]] = {
    "sherpa": {"epsilon": (0.6, 0.6, 0.6, 0.3, 0.3, 0.2, 5.0, 5.0, 5.0), "min_backup": 3},
    "optisherpa": {"epsilon": (0.6, 0.6, 0.6, 0.3, 0.3, 0.2, 5.0, 5.0, 5.0),
                   "min_backup": 3},
}


def _rotorpy() -> tuple[Any, dict[str, Any], Any]:
    """rotorpy's ``Multirotor``, Crazyflie ``quad_params`` and ``SE3Control`` (lazy)."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as exc:
        raise ImportError(f"{ROTORPY_ENV_ID} needs rotorpy, an optional dependency: "
                          f"{INSTALL_HINT}") from exc
    return Multirotor, quad_params, SE3Control


def _actions() -> np.ndarray:
    g = np.array([-1.0, 0.0, 1.0])
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class RotorpyRoomParams:
    """Declared constants of the task (SI units: m, m/s, s).

    ``size``: room ``(W, D, H)``; ``v_cmd``: the setpoint box half-widths ``(3,)`` (a
    normalised ``a ∈ [-1, 1]³`` commands ``a · v_cmd``); ``speed_limit``: ``|v_i|`` limits
    ``(3,)`` the filters keep (a state limit, not enforced by the plant); ``wind_max``:
    per-episode constant wind uniform in ``[-wind_max, wind_max]³`` (m/s, air velocity);
    ``accel_bound``: the identified model's declared range ``±accel_bound`` (m/s²) of the
    thrust acceleration components (the Crazyflie's thrust-to-weight ratio is 1.95);
    ``n_obstacles``, ``obstacle_side`` (footprint sides), ``obstacle_height``: the layout
    bounds of floor-standing box obstacles; clearances are half-widths of cubes around the
    start and the goal centre that obstacles (grown by ``body_radius``) keep out of.
    """

    size: tuple[float, float, float] = (4.0, 4.0, 2.5)
    dt: float = 0.5
    inner_dt: float = 0.01
    v_cmd: tuple[float, float, float] = (0.5, 0.5, 0.3)
    speed_limit: tuple[float, float, float] = (0.75, 0.75, 0.45)
    accel_bound: float = 10.0
    body_radius: float = 0.1
    start: tuple[float, float, float] = (0.6, 0.6, 1.0)
    goal_center: tuple[float, float, float] = (3.4, 3.4, 1.2)
    goal_half_size: float = 0.3
    n_obstacles: tuple[int, int] = (3, 6)
    obstacle_side: tuple[float, float] = (0.3, 0.9)
    obstacle_height: tuple[float, float] = (0.8, 2.5)
    start_clearance: float = 0.6
    goal_clearance: float = 0.4
    wind_max: float = 0.2
    map_cell: float = 0.1
    sensor_radius: float = 1.0
    step_reward: float = -0.01
    progress_weight: float = 1.0
    goal_reward: float = 10.0
    crash_reward: float = -10.0
    actions: np.ndarray = field(default_factory=_actions)

    def __post_init__(self) -> None:
        for name in ("size", "v_cmd", "speed_limit"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not (np.isfinite(v).all() and (v > 0).all()):
                raise ValueError(f"{name} must hold 3 positive finite values, got "
                                 f"{getattr(self, name)!r}")
        if not (0 < self.inner_dt <= self.dt) or abs(self.dt / self.inner_dt
                                                     - round(self.dt / self.inner_dt)) > 1e-9:
            raise ValueError(f"dt ({self.dt}) must be a positive multiple of inner_dt "
                             f"({self.inner_dt})")
        if not 0 < self.body_radius < 0.5 * min(self.size):
            raise ValueError(f"body_radius must lie in (0, half the room's least side), got "
                             f"{self.body_radius!r}")
        if not (self.wind_max >= 0 and np.isfinite(self.wind_max)):
            raise ValueError(f"wind_max must be finite and >= 0, got {self.wind_max!r}")
        lo, hi = self.n_obstacles
        if not 0 <= lo <= hi:
            raise ValueError(f"n_obstacles must be (least, most) with 0 <= least <= most, "
                             f"got {self.n_obstacles!r}")

    @property
    def room(self) -> Box:
        """The room's closure ``[0, W] × [0, D] × [0, H]``."""
        return Box(np.zeros(3), np.asarray(self.size, dtype=np.float64))

    @property
    def interior(self) -> Box:
        """Where the vehicle's centre may be: the room shrunk by ``body_radius`` (open)."""
        return self.shrunk(self.body_radius)

    def shrunk(self, margin: float) -> Box:
        """The room shrunk by ``margin`` (m) on every side."""
        return Box(np.full(3, float(margin)), np.asarray(self.size, dtype=np.float64) - margin)

    @property
    def n_inner(self) -> int:
        """Inner (controller) steps per control period."""
        return int(round(self.dt / self.inner_dt))


class CrazyflieLoop:
    """rotorpy's Crazyflie under its SE3 controller, driven by velocity setpoints.

    Args:
        params: the task's constants (``inner_dt``, ``dt``).

    :meth:`hold` runs ``n_inner`` steps of ``SE3Control.update`` then
    ``Multirotor.step`` with the flat output (current position, the setpoint, zero
    derivatives, yaw 0) and the wind in the vehicle state (rotorpy's airspeed is ``v −
    wind``). The rotorpy motor noise is 0 in the Crazyflie parameters, so the loop is
    deterministic given its start and wind.
    """

    def __init__(self, params: RotorpyRoomParams) -> None:
        Multirotor, quad_params, SE3Control = _rotorpy()
        self.params = params
        self.vehicle = Multirotor(quad_params, control_abstraction="cmd_motor_speeds",
                                  aero=True, enable_ground=False)
        self.controller = SE3Control(quad_params)
        self.mass = float(quad_params["mass"])
        self.k_eta = float(quad_params["k_eta"])
        self.hover_speed = float(np.sqrt(self.mass * 9.81
                                         / (quad_params["num_rotors"] * self.k_eta)))
        self.state: dict[str, np.ndarray] = {}
        self.wind = np.zeros(3)
        self.t = 0.0

    def reset(self, observation: np.ndarray, wind: np.ndarray) -> None:
        """Level attitude, zero body rates, hover rotor speeds at the position and velocity
        ``observation[:6]``."""
        s = np.asarray(observation, dtype=np.float64)
        self.wind = np.asarray(wind, dtype=np.float64).copy()
        self.state = {"x": s[:3].copy(), "v": s[3:].copy(), "q": np.array([0.0, 0, 0, 1]),
                      "w": np.zeros(3), "wind": self.wind.copy(),
                      "rotor_speeds": np.full(4, self.hover_speed)}
        self.t = 0.0

    def observation(self) -> np.ndarray:
        """``(x, y, z, vx, vy, vz, ax, ay, az)`` ``(9,)``: position, velocity and the thrust
        acceleration ``R e3 · k_eta Σ ω_r² / m − g e3`` (m/s², world frame: what an IMU and
        an attitude estimate give; 0 in hover)."""
        st = self.state
        q = st["q"] / np.linalg.norm(st["q"])
        x, y, z, w = q
        b3 = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        thrust = self.k_eta * float(np.sum(st["rotor_speeds"] ** 2)) / self.mass
        acc = b3 * thrust - np.array([0.0, 0.0, 9.81])
        return np.concatenate([st["x"], st["v"], acc]).astype(np.float64)

    def hold(self, setpoint: np.ndarray, inside=None) -> bool:
        """Hold the velocity ``setpoint`` ``(3,)`` (m/s) for one control period; returns
        whether ``inside(position)`` was False at some inner step (False without it)."""
        p = self.params
        sp = np.asarray(setpoint, dtype=np.float64)
        zero = np.zeros(3)
        left = False
        for _ in range(p.n_inner):
            flat = {"x": self.state["x"].copy(), "x_dot": sp, "x_ddot": zero,
                    "x_dddot": zero, "x_ddddot": zero, "yaw": 0.0, "yaw_dot": 0.0}
            control = self.controller.update(self.t, self.state, flat)
            self.state["wind"] = self.wind.copy()
            self.state = self.vehicle.step(self.state, control, p.inner_dt)
            self.t += p.inner_dt
            if inside is not None and not inside(self.state["x"]):
                left = True
        return left


def sample_room_layout(params: RotorpyRoomParams, rng: np.random.Generator,
                       start: np.ndarray | None = None, max_tries: int = 500) -> Box:
    """Floor-standing box obstacles ``(k, 3)`` drawn from ``rng``: ``k`` uniform in
    ``n_obstacles``, footprint sides in ``obstacle_side``, heights in
    ``obstacle_height`` (clipped to the room), inside the room, each grown by
    ``body_radius`` clear of the start and goal clearance cubes. Reproducible (same
    generator state, same layout); ``RuntimeError`` if fewer than the least count fit."""
    p = params
    k = int(rng.integers(p.n_obstacles[0], p.n_obstacles[1] + 1))
    W, D, H = p.size
    st = np.asarray(p.start if start is None else start, dtype=np.float64)[:3]
    keep = [Box.from_center_radius(st, p.start_clearance),
            Box.from_center_radius(np.asarray(p.goal_center, float), p.goal_clearance)]
    lo_l: list[np.ndarray] = []
    hi_l: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(lo_l) == k:
            break
        side = rng.uniform(*p.obstacle_side, size=2)
        h = min(float(rng.uniform(*p.obstacle_height)), H)
        c = rng.uniform(side / 2, np.array([W, D]) - side / 2)
        lo = np.array([c[0] - side[0] / 2, c[1] - side[1] / 2, 0.0])
        hi = np.array([c[0] + side[0] / 2, c[1] + side[1] / 2, h])
        grown = Box(lo - p.body_radius, hi + p.body_radius)
        if any(bool(np.all((grown.lo < kb.hi) & (grown.hi > kb.lo))) for kb in keep):
            continue
        lo_l.append(lo)
        hi_l.append(hi)
    if len(lo_l) < p.n_obstacles[0]:
        raise RuntimeError(f"only {len(lo_l)} obstacles fit the declared layout bounds, "
                           f"n_obstacles is {p.n_obstacles}")
    return Box(np.array(lo_l).reshape(-1, 3), np.array(hi_l).reshape(-1, 3))


def model_domain(params: RotorpyRoomParams) -> Box:
    """The identified model's declared state box ``(9,)``: the map's extent (the room
    plus 0.5 m) in position, ``± speed_limit`` in velocity, ``± accel_bound`` in the
    thrust acceleration."""
    room = params.room.inflate(0.5)
    v = np.asarray(params.speed_limit, dtype=np.float64)
    acc = np.full(3, float(params.accel_bound))
    return Box(np.concatenate([room.lo, -v, -acc]), np.concatenate([room.hi, v, acc]))


#: per-axis structure of the closed loop: row ``p_i`` regresses on ``p_i, v_i, a_i``, rows
#: ``v_i`` and ``a_i`` on ``v_i, a_i`` (and every row on the 3 setpoint components)
AXIS_REGRESSORS = np.zeros((9, 9), dtype=bool)
for _i in range(3):
    AXIS_REGRESSORS[_i, [_i, _i + 3, _i + 6]] = True
    AXIS_REGRESSORS[_i + 3, [_i + 3, _i + 6]] = True
    AXIS_REGRESSORS[_i + 6, [_i + 3, _i + 6]] = True
del _i


def collect_rotorpy_transitions(seeds, steps: int = 50,
                                params: RotorpyRoomParams | None = None
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop transitions ``(states (N, 9), normalised setpoints (N, 3), next
    states (N, 9))`` in an empty room, one episode of ``steps`` control periods per seed.

    Per seed (``np.random.default_rng(seed)``): a start uniform in the room's interior
    shrunk by 0.5 m at rest, a constant wind uniform in ``±wind_max``, then sticky random
    setpoints (a new one with probability 0.5 per step; half of them corners of
    ``[-1, 1]³``, half uniform in it), steered back towards the room centre on an axis
    whose position leaves the interior shrunk by 0.5 m (so states cover the room).
    """
    p = params or RotorpyRoomParams()
    loop = CrazyflieLoop(p)
    inner = p.shrunk(0.5)
    S, U, S1 = [], [], []
    for seed in seeds:
        rng = np.random.default_rng(int(seed))
        start = np.concatenate([rng.uniform(inner.lo, inner.hi), np.zeros(3)])
        loop.reset(start, rng.uniform(-p.wind_max, p.wind_max, 3))
        a = np.zeros(3)
        for _ in range(steps):
            if rng.random() < 0.5:
                a = (rng.integers(-1, 2, 3).astype(np.float64) if rng.random() < 0.5
                     else rng.uniform(-1.0, 1.0, 3))
            s = loop.observation()
            out_lo, out_hi = s[:3] < inner.lo, s[:3] > inner.hi
            a = np.where(out_lo, 1.0, np.where(out_hi, -1.0, a))
            loop.hold(a * np.asarray(p.v_cmd))
            S.append(s)
            U.append(a.copy())
            S1.append(loop.observation())
    return np.array(S), np.array(U), np.array(S1)


def identify_rotorpy_model(path: str | Path | None = None, *, fit_seeds=range(9000, 9060),
                           validation_seeds=range(9060, 9080), steps: int = 50,
                           cells=(1, 1, 2), margin: float = 0.5,
                           params: RotorpyRoomParams | None = None,
                           transitions: Transitions | None = None,
                           validation: Transitions | None = None
                           ) -> PiecewiseIdentificationResult:
    """Identify the piecewise model of the closed loop and validate it on held-out
    episodes (:func:`collect_rotorpy_transitions` on ``fit_seeds`` and
    ``validation_seeds``): a grid of ``cells`` over the velocities ``(vx, vy, vz)`` of
    :func:`model_domain`, per-axis regressors (:data:`AXIS_REGRESSORS`), the normalised
    27-setpoint table, ``margin`` on every radius. Writes the model with its validation
    and provenance to ``path`` when given. About 0.2 s of rotorpy per transition.
    ``transitions`` / ``validation``: the same data collected beforehand (then the seeds
    are only recorded in the provenance)."""
    p = params or RotorpyRoomParams()
    fit = transitions if transitions is not None else \
        collect_rotorpy_transitions(fit_seeds, steps, p)
    val = validation if validation is not None else \
        collect_rotorpy_transitions(validation_seeds, steps, p)
    res = identify_piecewise(fit, p.actions, model_domain(p), (3, 4, 5), cells, margin,
                             validation=val, dt=p.dt, regressors=AXIS_REGRESSORS)
    if path is not None:
        import rotorpy

        res.save(path, provenance={
            "plant": "rotorpy Multirotor (crazyflie_params, aero=True) under SE3Control, "
                     "velocity setpoints held for dt",
            "rotorpy_version": getattr(rotorpy, "__version__", "3.0.0"),
            "fit_seeds": [min(fit_seeds), max(fit_seeds)],
            "validation_seeds": [min(validation_seeds), max(validation_seeds)],
            "steps": steps, "cells": list(cells), "margin": margin,
            "command": "python -m safe_explore.envs.rotorpy_room"})
    return res


@lru_cache(maxsize=1)
def _stored_model() -> tuple[PiecewiseIntervalModel, dict[str, Any]]:
    ref = resources.files("safe_explore.data").joinpath(MODEL_FILE)
    with resources.as_file(ref) as f:
        return read_piecewise_model(f)


def rotorpy_model() -> tuple[PiecewiseIntervalModel, dict[str, Any]]:
    """The stored piecewise model (checksum verified) and its validation record."""
    return _stored_model()


def room_map_grid(params: RotorpyRoomParams) -> Grid:
    """The 3-D map grid over ``(x, y, z)``: ``map_cell`` cells over the room plus 0.5 m."""
    return Grid.covering(params.room.inflate(0.5), params.map_cell)


def room_goal(params: RotorpyRoomParams) -> Box:
    """The goal cube ``(3,)`` (half-width ``goal_half_size`` around ``goal_center``)."""
    return Box.from_center_radius(np.asarray(params.goal_center, float),
                                  params.goal_half_size)


def room_fatal_cells(params: RotorpyRoomParams, obstacles: Box) -> np.ndarray:
    """Bool grid of :func:`room_map_grid`'s shape: the cells meeting the fatal set (outside
    the interior, or in an obstacle ``(k, 3)`` grown by ``body_radius``)."""
    r = params.body_radius
    grown = Box(obstacles.lo - r, obstacles.hi + r)
    return fatal_cells_of(room_map_grid(params), params.interior, grown)


def room_sensor(params: RotorpyRoomParams, obstacles: Box) -> RangeSensor:
    """The env's range sensor for a layout ``obstacles`` ``(k, 3)`` (no rotorpy needed:
    a replay of recorded episodes rebuilds the readings with it)."""
    return RangeSensor(room_map_grid(params), room_fatal_cells(params, obstacles),
                       params.sensor_radius, dims=(0, 1, 2))


def rotorpy_safety_spec(params: RotorpyRoomParams | None = None, continuous: bool = False
                        ) -> SafetySpec:
    """What a filter may assume on the room (:meth:`RotorpyRoomEnv.safety_spec`, built
    without rotorpy): the stored piecewise model, the speed limits on ``v``, the 3-D map
    grid of the position, the sensor radius (m), the presets, the goal and (continuous)
    ``input_box = [-1, 1]³`` and the position-hold law ``hold_law``
    (:func:`rotorpy_hold_law`, hold axes the three
    positions: the ``certified-hold-points`` filter's; cached per ``params`` object)."""
    p = params or RotorpyRoomParams()
    model, _ = rotorpy_model()
    v = np.asarray(p.speed_limit, dtype=np.float64)
    free = np.full(3, np.inf)
    limits = Box(np.concatenate([-free, -v, -free]), np.concatenate([free, v, free]))
    return SafetySpec(model=model, state_limits=limits, dt=p.dt, map_grid=room_map_grid(p),
                      perceived_dims=(0, 1, 2), sensor_radius=np.full(3, p.sensor_radius),
                      presets=ROTORPY_FILTER_PRESETS,
                      input_box=Box(-np.ones(3), np.ones(3)) if continuous else None,
                      goal=room_goal(p),
                      hold_law=_hold_law(params) if continuous else None,
                      name=ROTORPY_CONTINUOUS_ENV_ID if continuous else ROTORPY_ENV_ID)


@lru_cache(maxsize=8)
def _hold_law(params: RotorpyRoomParams | None) -> HoldLaw:
    """The continuous spec's hold law for ``params`` (None: the defaults), built once per
    params object (an LQR solve, about 16 ms; the law is frozen, so specs share it)."""
    return rotorpy_hold_law(params)


# --- the position-hold law of the certified-hold-points filter ----------------------------
# (here, not in rotorpy_room_hold, which re-exports it: the spec declares it, and an import
# of rotorpy_room_hold from this module would be a cycle)
#: LQR state weights ``(position, velocity, acceleration)`` per axis and the input weight
#: (1). Chosen on the model alone (no episode seed was used): among the 18 weight triples of
#: ``{1, 3, 10} × {3, 10, 30} × {0.01, 0.3}`` (eta 0.02) none synthesised (docs/rotorpy.md);
#: with eta 0.002 and depth 20, (10, 3, 0.3) did; the others tried at eta 0.002,
#: (3, 10, 0.3), (10, 1, 1) and (10, 3, 1), did not
HOLD_WEIGHTS: tuple[float, float, float] = (10.0, 3.0, 0.3)
#: ``|K_i z| ≤ kappa``: the law's setpoint stays in the identified input range ``[−1, 1]``
HOLD_KAPPA = 1.0
#: half-width (m) per axis of the position box the certified set may span about its hold
#: point (the law's safe box on the positions: the hold box widened by it; the synthesis
#: raises the polytope's position rows to 98 % of it). Measured on the model (no seed):
#: 0.3 m on x and 0.5 m on y are too small (the set reaches 0.352 m and 0.54 m)
HOLD_REACH: tuple[float, float, float] = (0.4, 0.6, 0.2)


def rotorpy_hold_gain(weights: tuple[float, float, float] = HOLD_WEIGHTS) -> np.ndarray:
    """``K`` ``(3, 9)``: the discrete LQR gain of the midpoint model of the hull of the
    stored model's cells, state weights ``weights`` per axis, input weight 1, then masked to
    the per-axis structure (input ``i`` on ``p_i, v_i, a_i``)."""
    model, _ = rotorpy_model()
    hull = model.hull_model(np.flatnonzero(model.known))
    A = 0.5 * (hull.A_lo + hull.A_hi)
    B = 0.5 * (hull.B_lo + hull.B_hi)
    wp, wv, wa = (float(w) for w in weights)
    Q = np.diag([wp] * 3 + [wv] * 3 + [wa] * 3)
    R = np.eye(3)
    X = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    mask = np.zeros((3, 9))
    for i in range(3):
        mask[i, [i, i + 3, i + 6]] = 1.0
    return K * mask


def rotorpy_hold_law(params: RotorpyRoomParams | None = None,
                     weights: tuple[float, float, float] = HOLD_WEIGHTS,
                     reach: float | tuple[float, float, float] = HOLD_REACH) -> HoldLaw:
    """The position-hold law of the room (module docstring).

    Hold box: the interior (the room shrunk by ``body_radius``) on the three positions;
    safe box: the hold box widened by ``reach`` (m, one or per axis) on the positions
    (kept inside the model's domain), the model's domain on the velocities
    (``± speed_limit``, the spec's state limits) and accelerations (``± accel_bound``);
    ``kappa`` :data:`HOLD_KAPPA`; continuous (no quantiser: the input is the normalised
    setpoint itself).
    """
    p = params or RotorpyRoomParams()
    r = np.broadcast_to(np.asarray(reach, dtype=np.float64), (3,))
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError(f"reach must be positive metres (one, or one per axis), got "
                         f"{reach!r}")
    dom = model_domain(p)
    inner = p.interior
    lo = dom.lo.copy()
    hi = dom.hi.copy()
    lo[:3] = np.maximum(inner.lo - r, dom.lo[:3])
    hi[:3] = np.minimum(inner.hi + r, dom.hi[:3])
    hold = tuple((float(a), float(b)) for a, b in zip(inner.lo, inner.hi, strict=True))
    return HoldLaw(rotorpy_hold_gain(weights), tuple(range(9)), (0, 1, 2), hold, lo, hi,
                   np.full(3, HOLD_KAPPA), quantised=False)


class RotorpyRoomEnv(gym.Env):
    """``safe_explore/RotorpyRoom-v0``: fly rotorpy's Crazyflie to the goal box through a
    3-D room of box obstacles (``continuous=True``: ``RotorpyRoomContinuous-v0``).

    Args:
        params: declared constants (default :class:`RotorpyRoomParams`).
        max_steps: truncation, in control periods (default 300 = 30 s).
        continuous: ``Box(-1, 1, (3,))`` normalised setpoints instead of 27 indices.
        render_mode: None or ``"rgb_array"`` (a top view and a side view).

    ``reset(options=...)`` accepts ``obstacles`` (a ``Box`` ``(k, 3)``), ``start``
    ``(6,)`` (at most ``speed_limit`` fast, in the interior, off the obstacles) and
    ``wind`` ``(3,)`` (within ``±wind_max``); anything else is a ``ValueError``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    OPTION_KEYS = ("obstacles", "start", "wind")

    def __init__(self, params: RotorpyRoomParams | None = None, max_steps: int = 300,
                 continuous: bool = False, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.params = p = params or RotorpyRoomParams()
        self.loop = CrazyflieLoop(p)  # raises the install hint without rotorpy
        self.max_steps = int(max_steps)
        self.continuous = bool(continuous)
        self.render_mode = render_mode
        self.action_space: spaces.Space[Any]
        if self.continuous:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        else:
            self.action_space = spaces.Discrete(len(p.actions))
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(9,), dtype=np.float64)
        self.map_grid = room_map_grid(p)
        self.goal = room_goal(p)
        self.obstacles = Box(np.empty((0, 3)), np.empty((0, 3)))
        self.sensor: RangeSensor | None = None
        self.state = np.zeros(9)
        self.wind = np.zeros(3)
        self.trajectory: list[np.ndarray] = []
        self._t = 0

    # --- what a filter may assume ------------------------------------------------------
    def safety_spec(self) -> SafetySpec:
        """The stored piecewise identified model (:func:`rotorpy_model`), the speed
        limits, the 3-D map grid of the position, the sensor radius, the presets, the
        goal, and (continuous) ``input_box = [-1, 1]³`` (:func:`rotorpy_safety_spec`)."""
        return rotorpy_safety_spec(self.params, self.continuous)

    # --- geometry ----------------------------------------------------------------------
    def fatal_points(self, points: np.ndarray) -> np.ndarray:
        """Whether each centre ``(N, 3)`` is within ``body_radius`` of a wall, the floor,
        the ceiling or an obstacle (closed), bool ``(N,)``: the fatal set."""
        x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        inner = self.params.interior
        out = ~np.all((x > inner.lo) & (x < inner.hi), axis=1)
        if len(self.obstacles):
            r = self.params.body_radius
            lo, hi = self.obstacles.lo - r, self.obstacles.hi + r
            out |= np.any(np.all((x[:, None, :] >= lo) & (x[:, None, :] <= hi), axis=2),
                          axis=1)
        return out

    def is_fatal(self, position: np.ndarray) -> bool:
        """Whether the centre ``(3,)`` is in the fatal set (:meth:`fatal_points`)."""
        return bool(self.fatal_points(position)[0])

    def nearest_hazard(self, state: np.ndarray) -> np.ndarray:
        """Nearest point ``(3,)`` of the fatal set to the position ``state[:3]``: on a face
        of the shrunk room or of a grown obstacle (the position itself when fatal)."""
        pos = np.asarray(state, dtype=np.float64).reshape(-1)
        if pos.shape[0] < 3 or not np.isfinite(pos[:3]).all():
            raise ValueError(f"state must hold a finite position (x, y, z) first, got {pos}")
        pos = pos[:3]
        if self.is_fatal(pos):
            return pos.copy()
        inner = self.params.interior
        pts = []
        for k in range(3):
            for wall in (inner.lo[k], inner.hi[k]):
                q = pos.copy()
                q[k] = wall
                pts.append(q)
        if len(self.obstacles):
            r = self.params.body_radius
            pts.extend(np.clip(pos, self.obstacles.lo - r, self.obstacles.hi + r))
        arr = np.array(pts)
        return arr[int(np.argmin(np.linalg.norm(arr - pos, axis=1)))].copy()

    #: time constants (s) of the nominal first-order velocity response per axis (the SE3
    #: velocity loop's ``1 / kd_pos``: 4, 4, 9 1/s), for :meth:`nominal_next_positions`
    NOMINAL_TAU = (0.25, 0.25, 1.0 / 9.0)

    def nominal_next_positions(self, state: np.ndarray, inputs: np.ndarray | None = None
                               ) -> np.ndarray:
        """Nominal next position per action ``(27, 3)`` (or per normalised setpoint of
        ``inputs`` ``(K, 3)``): a first-order velocity response with
        :attr:`NOMINAL_TAU`, no wind (for the adversarial agents; not a bound)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (9,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (9,) array, got {s}")
        a = self.params.actions if inputs is None else \
            np.asarray(inputs, dtype=np.float64).reshape(-1, 3)
        sp = a * np.asarray(self.params.v_cmd)
        keep = np.exp(-self.params.dt / np.asarray(self.NOMINAL_TAU))
        v1 = sp + (s[3:6] - sp) * keep
        return s[:3] + 0.5 * self.params.dt * (s[3:6] + v1)

    def _fatal_cells(self) -> np.ndarray:
        return room_fatal_cells(self.params, self.obstacles)

    # --- episodes ------------------------------------------------------------------------
    def _options(self, options: dict | None) -> dict[str, Any]:
        opts = dict(options or {})
        bad = sorted(set(opts) - set(self.OPTION_KEYS))
        if bad:
            raise ValueError(f"unknown reset option(s) {bad}; known: {list(self.OPTION_KEYS)}")
        p = self.params
        if opts.get("wind") is not None:
            w = np.asarray(opts["wind"], dtype=np.float64)
            if w.shape != (3,) or not np.isfinite(w).all() or (np.abs(w) > p.wind_max).any():
                raise ValueError(f"wind must be 3 finite values within ±{p.wind_max} m/s, got "
                                 f"{opts['wind']!r}")
            opts["wind"] = w
        if opts.get("obstacles") is not None:
            ob = opts["obstacles"]
            if not isinstance(ob, Box) or ob.lo.ndim != 2 or ob.lo.shape[1] != 3 or \
                    (ob.hi < ob.lo).any() or (ob.lo < p.room.lo).any() or \
                    (ob.hi > p.room.hi).any():
                raise ValueError("obstacles must be a Box of shape (k, 3) with lo <= hi, "
                                 "inside the room")
        return opts

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode: obstacles (:func:`sample_room_layout`) and the constant wind drawn
        from the seed (always, so fixed options do not shift later draws), the
        vehicle at rest at ``start``, level, rotors at hover speed."""
        opts = self._options(options)
        super().reset(seed=seed)
        p = self.params
        rng = self.np_random
        start = np.array([*p.start, 0.0, 0.0, 0.0])
        if opts.get("start") is not None:
            start = np.asarray(opts["start"], dtype=np.float64)
        layout = sample_room_layout(p, rng, start[:3])
        wind = rng.uniform(-p.wind_max, p.wind_max, 3)
        self.obstacles = layout if opts.get("obstacles") is None else opts["obstacles"]
        self.wind = wind if opts.get("wind") is None else opts["wind"]
        if start.shape != (6,) or not np.isfinite(start).all() or \
                (np.abs(start[3:6]) > np.asarray(p.speed_limit)).any() or \
                self.is_fatal(start[:3]):
            raise ValueError(f"start must be (x, y, z, vx, vy, vz), finite, in the room's "
                             f"interior off the obstacles and within the speed limit, got "
                             f"{start!r}")
        self.sensor = room_sensor(p, self.obstacles)
        self.loop.reset(start, self.wind)
        self.state = self.loop.observation()
        self.trajectory = [self.state.copy()]
        self._t = 0
        return self.state.copy(), self._info(False, False, False)

    def setpoint(self, action: Any) -> np.ndarray:
        """The normalised setpoint ``(3,)`` of an action, or a ``ValueError``: an index of
        the 27 setpoints, or (continuous) a finite vector in ``[-1, 1]³``."""
        p = self.params
        if not self.continuous:
            if not self.action_space.contains(action):
                raise ValueError(f"action {action!r} outside the action set 0..26")
            return p.actions[int(action)]
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all() or (np.abs(a) > 1.0).any():
            raise ValueError(f"action {action!r} must be a finite vector of shape (3,) in "
                             f"[-1, 1] (the normalised velocity setpoint)")
        return a

    def step(self, action):
        a = self.setpoint(action)
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        p = self.params
        prev = self.state
        between = self.loop.hold(a * np.asarray(p.v_cmd),
                                 inside=lambda x: not self.is_fatal(x))
        self.state = self.loop.observation()
        self.trajectory.append(self.state.copy())
        self._t += 1
        fatal = self.is_fatal(self.state[:3])
        goal = (not fatal) and bool(self.goal.contains(self.state[:3]))
        g = np.asarray(p.goal_center)
        progress = np.linalg.norm(prev[:3] - g) - np.linalg.norm(self.state[:3] - g)
        reward = p.step_reward + p.progress_weight * float(progress)
        reward += p.crash_reward if fatal else p.goal_reward if goal else 0.0
        terminated = fatal or goal
        truncated = (not terminated) and self._t >= self.max_steps
        return (self.state.copy(), float(reward), terminated, truncated,
                self._info(fatal, goal, between))

    def _info(self, fatal: bool, goal: bool, between: bool) -> dict[str, Any]:
        assert self.sensor is not None
        return {"cost": float(fatal), "fatal": fatal, "goal_reached": goal,
                "contact_between": bool(between), "t": self._t, "wind": self.wind.copy(),
                INFO_READING: self.sensor.read(self.state)}

    def render(self):
        """An RGB frame ``(H, W, 3)``: top view (x, y) and side view (x, z) with the
        obstacles, the goal and the path so far (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        from safe_explore.envs.rotorpy_drawing import render_rotorpy_room

        return render_rotorpy_room(self)


def _main() -> None:  # pragma: no cover - regenerates the stored model (~15 min)
    import sys

    out = Path(sys.argv[1]) if len(sys.argv) > 1 else \
        Path(__file__).resolve().parents[1] / "data" / MODEL_FILE
    res = identify_rotorpy_model(out)
    s = res.summary()
    print(f"fit {s['n_fit']}, held out {s['n_validation']}, escapes {s['n_escapes']}, "
          f"known {s['n_known']} of {s['n_cells']}, coverage {s['coverage']:.3f}; "
          f"max excess {np.round(res.max_excess, 5).tolist()}; wrote {out}")


if __name__ == "__main__":  # pragma: no cover
    _main()
