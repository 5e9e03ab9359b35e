"""Declared constants, bounds and scenarios of ``safe_explore/PlanarQuadrotor-v0``
(docs/planar_quadrotor.md, docs/methods.md §12).

:class:`PlanarQuadrotorParams` holds the Crazyflie constants of safe-control-gym's 2-D
quadrotor (``cf2x.urdf``: mass 0.027 kg, ``I_yy`` 1.4e-5 kg m², arm 0.0397 m, the rotor
thrust range from its ``kf`` and PWM limits; gravity 9.8 m/s² as the peer's
``GRAVITY_ACC``), the declared uncertainty (mass, inertia, a wind force), the figure-8 task
of ``quadrotor_2D_track.yaml`` and the room task's layout bounds.
:class:`PlanarQuadrotorScenario` fixes an episode's ``(m, I_yy)``, wind, start and
obstacles, checked against the declared bounds; :func:`planar_quadrotor_vertex_scenarios`
lists the vertices of the declared ``(m, I_yy, F)`` box.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from safe_explore.boxes import Box
from safe_explore.envs.planar_params import PlanarParams
from safe_explore.envs.scenarios import PlanarScenario, _split_options, _vector

__all__ = ["PLANAR_QUADROTOR_SCENARIO_KEYS", "TASKS", "PlanarQuadrotorParams",
           "PlanarQuadrotorScenario", "Task", "peer_max_thrust",
           "planar_quadrotor_vertex_scenarios"]

Task = Literal["figure8", "room"]
TASKS: tuple[Task, ...] = ("figure8", "room")
#: scenario fields that ``PlanarQuadrotorEnv.reset`` also accepts directly as options
PLANAR_QUADROTOR_SCENARIO_KEYS: tuple[str, ...] = ("obstacles", "start", "theta", "wind")
STATE_NAMES = ("x", "x_dot", "z", "z_dot", "theta", "theta_dot")


def peer_max_thrust(kf: float = 3.16e-10, pwm2rpm_scale: float = 0.2685,
                    pwm2rpm_const: float = 4070.3, pwm_max: float = 65535.0) -> float:
    """The largest thrust (N) of one side of the peer's 2-D quadrotor: two motors at the
    largest PWM, ``2 kf (scale pwm_max + const)²`` (safe-control-gym ``quadrotor.py``,
    ``_set_action_space``; constants of ``cf2x.urdf``): 0.2967 N."""
    return 2.0 * kf * (pwm2rpm_scale * pwm_max + pwm2rpm_const) ** 2


@dataclass(frozen=True, eq=False)
class PlanarQuadrotorParams:
    """Declared constants and uncertainty bounds (SI units) of the planar quadrotor.

    Dynamics (docs/methods.md §12): ``ẍ = sin θ (T1+T2)/m + F_x/m``, ``z̈ = cos θ
    (T1+T2)/m − g + F_z/m``, ``θ̈ = L (T2 − T1)/(√2 I_yy)``; thrusts ``T_i ∈ [0, t_max]``
    held over the control period ``dt``, integrated by RK4 at ``physics_dt``. Declared
    uncertainty: ``m ∈ mass_bounds``, ``I_yy ∈ inertia_bounds`` (per episode), the wind
    force ``F`` a per-episode mean (``|F_i| <= wind_mean_max``) plus a per-period gust
    (``|·| <= wind_gust_max``), so ``|F_i| <= wind_max`` (N).

    Normalised input ``a ∈ [-1, 1]²``: ``T = t_max (1 + a)/2``. The action table (the
    finite set backups are made of) is the 9 pairs ``T_i = k T_hover ∓ d`` for ``k`` in
    ``sum_factors`` and ``d ∈ {-diff_thrust, 0, diff_thrust}`` (nominal hover thrust
    ``T_hover = m g / 2``), in normalised units. The *full* backup table
    (:attr:`full_actions`, the continuous env with ``backup_table="full"``) appends the
    pairs of ``full_sum_factors`` (thrusts clipped to ``[0, t_max]``): its hull spans the
    collective range ``0 .. 2 T_hover`` of the thrust box instead of ``±0.2 T_hover``.

    Figure-8 (safe-control-gym ``quadrotor_2D_track.yaml``): the closed constraint box
    ``constraint_lo <= s <= constraint_hi``; the reference ``x = s sin(ωt)``, ``z = z0 +
    s sin(ωt) cos(ωt)``, ``ω = 2π / episode_s``; reward ``exp(−Σ w_s e² − w_a Σ (T −
    T_hover)²)``; start drawn uniformly in ``init_lo .. init_hi``.

    Room: ``[0, width] × [0, height]`` with obstacles inside the layout bounds of
    :class:`~safe_explore.envs.planar_params.PlanarParams` (:meth:`room_layout`), start at
    rest, hover attitude, state limits ``room_lo .. room_hi``.
    Inadmissible values raise ``ValueError`` naming the field.
    """

    dt: float = 0.02
    physics_dt: float = 0.001
    mass: float = 0.027
    mass_bounds: tuple[float, float] = (0.025, 0.029)
    inertia: float = 1.4e-5
    inertia_bounds: tuple[float, float] = (1.2e-5, 1.6e-5)
    arm: float = 0.0397
    g: float = 9.8
    t_max: float = peer_max_thrust()
    wind_mean_max: float = 0.003
    wind_gust_max: float = 0.002
    sum_factors: tuple[float, float, float] = (0.8, 1.0, 1.2)
    diff_thrust: float = 0.005
    full_sum_factors: tuple[float, ...] = (0.0, 0.4, 1.6, 2.0)
    # figure-8 (the peer's constraints, reference and reward)
    constraint_lo: tuple[float, ...] = (-2.0, -2.0, 0.0, -2.0, -0.2, -1.0)
    constraint_hi: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0, 0.2, 1.0)
    episode_s: float = 6.0
    reference_offset: tuple[float, float] = (0.0, 1.0)
    reference_scale: float = 1.0
    reward_state_weight: tuple[float, ...] = (1.0, 0.01, 1.0, 0.01, 0.01, 0.01)
    reward_action_weight: float = 0.01
    init_lo: tuple[float, ...] = (-1.0, -0.1, 1.0, -0.1, -0.2, -0.1)
    init_hi: tuple[float, ...] = (1.0, 0.1, 2.0, 0.1, 0.2, 0.1)
    # room (walls and box obstacles, found by the range sensor)
    width: float = 6.0
    height: float = 4.0
    start: tuple[float, float] = (1.0, 1.0)
    goal_center: tuple[float, float] = (5.0, 3.0)
    goal_half_size: float = 0.4
    n_obstacles: tuple[int, int] = (1, 4)
    obstacle_size: tuple[float, float] = (0.4, 1.2)
    start_clearance: float = 0.9
    goal_clearance: float = 0.4
    room_lo: tuple[float, ...] = (-math.inf, -2.0, -math.inf, -2.0, -0.5, -3.0)
    room_hi: tuple[float, ...] = (math.inf, 2.0, math.inf, 2.0, 0.5, 3.0)
    room_episode_s: float = 15.0
    goal_reward: float = 10.0
    crash_reward: float = -10.0
    step_reward: float = -0.01
    progress_weight: float = 1.0
    # perception (both tasks)
    sensor_radius: float = 1.0
    map_cell: float = 0.1

    def __post_init__(self) -> None:
        ratio = self.dt / self.physics_dt if self.physics_dt > 0 else 0.0
        six = all(len(v) == 6 for v in (self.constraint_lo, self.constraint_hi, self.init_lo,
                                        self.init_hi, self.room_lo, self.room_hi,
                                        self.reward_state_weight))
        checks = [
            ("dt", self.dt > 0), ("physics_dt", self.physics_dt > 0
                                  and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1),
            ("mass_bounds", 0 < self.mass_bounds[0] <= self.mass <= self.mass_bounds[1]),
            ("inertia_bounds",
             0 < self.inertia_bounds[0] <= self.inertia <= self.inertia_bounds[1]),
            ("arm", self.arm > 0), ("g", self.g > 0),
            ("t_max", self.t_max > self.mass_bounds[1] * self.g / 2),
            ("wind_mean_max", self.wind_mean_max >= 0),
            ("wind_gust_max", self.wind_gust_max >= 0),
            ("sum_factors", len(self.sum_factors) == 3 and min(self.sum_factors) > 0),
            ("full_sum_factors", all(k >= 0 for k in self.full_sum_factors)
             and not set(self.full_sum_factors) & set(self.sum_factors)),
            ("diff_thrust", self.diff_thrust >= 0),
            ("constraint_lo", six and all(a < b for a, b in zip(self.constraint_lo,
                                                               self.constraint_hi,
                                                               strict=True))),
            ("init_lo", six and all(lo <= a <= b <= hi for lo, a, b, hi in zip(
                self.constraint_lo, self.init_lo, self.init_hi, self.constraint_hi,
                strict=True))),
            ("room_lo", six and all(a < 0 < b for a, b in zip(self.room_lo, self.room_hi,
                                                              strict=True))),
            ("episode_s", self.episode_s >= self.dt),
            ("room_episode_s", self.room_episode_s >= self.dt),
            ("reward_action_weight", self.reward_action_weight >= 0),
            ("reward_state_weight", six and min(self.reward_state_weight) >= 0),
        ]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"PlanarQuadrotorParams.{name} = {getattr(self, name)!r} is "
                                 "not admissible (see the class docstring)")
        tab = self._thrust_table()
        if (tab < 0).any() or (tab > self.t_max).any():
            raise ValueError(f"PlanarQuadrotorParams: the action table's thrusts "
                             f"{tab.tolist()} leave [0, t_max = {self.t_max}] (sum_factors, "
                             "diff_thrust)")
        self.room_layout()  # its checks name the room's fields

    # --- derived ----------------------------------------------------------------------------
    @property
    def substeps(self) -> int:
        """RK4 sub-steps per control period (``dt / physics_dt``)."""
        return int(round(self.dt / self.physics_dt))

    @property
    def hover_thrust(self) -> float:
        """Nominal hover thrust of one side ``m g / 2`` (N)."""
        return self.mass * self.g / 2

    @property
    def wind_max(self) -> float:
        """Bound (N) of each wind-force component: mean plus gust."""
        return self.wind_mean_max + self.wind_gust_max

    @property
    def theta_box(self) -> Box:
        """The declared ``(m, I_yy)`` box (kg, kg m²)."""
        return Box(np.array([self.mass_bounds[0], self.inertia_bounds[0]]),
                   np.array([self.mass_bounds[1], self.inertia_bounds[1]]))

    @property
    def wind_box(self) -> Box:
        """W = ``[-wind_max, wind_max]²`` (N)."""
        return Box.from_point(np.zeros(2)).inflate(self.wind_max)

    def thrust(self, a: np.ndarray) -> np.ndarray:
        """Rotor thrusts (N) of normalised inputs ``a`` (..., 2): ``t_max (1 + a)/2``."""
        return 0.5 * self.t_max * (1.0 + np.asarray(a, dtype=np.float64))

    def normalise(self, thrust: np.ndarray) -> np.ndarray:
        """Normalised inputs of thrusts (N): ``2 T / t_max − 1``."""
        return 2.0 * np.asarray(thrust, dtype=np.float64) / self.t_max - 1.0

    def _thrust_table(self, factors: tuple[float, ...] | None = None) -> np.ndarray:
        th = self.hover_thrust
        ks = self.sum_factors if factors is None else factors
        return np.array([(k * th - d, k * th + d) for k in ks
                         for d in (-self.diff_thrust, 0.0, self.diff_thrust)]).reshape(-1, 2)

    @property
    def actions(self) -> np.ndarray:
        """The action table ``(9, 2)`` in normalised units (read-only; index ``3 i + j``:
        sum factor ``i``, differential ``j`` of ``(−d, 0, d)``; index 4 is hover)."""
        a = self.normalise(self._thrust_table())
        a.setflags(write=False)
        return a

    @property
    def full_actions(self) -> np.ndarray:
        """The full backup table ``(9 + 3 k, 2)`` in normalised units (read-only): the 9
        rows of :attr:`actions` (same indices), then the pairs of the ``k``
        ``full_sum_factors`` (thrusts clipped to ``[0, t_max]``, repeats dropped)."""
        extra = np.clip(self._thrust_table(self.full_sum_factors), 0.0, self.t_max)
        rows = [r for i, r in enumerate(extra.tolist()) if r not in extra[:i].tolist()]
        a = np.concatenate([self.actions, self.normalise(np.array(rows).reshape(-1, 2))])
        a.setflags(write=False)
        return a

    def backup_actions(self, backup_table: str) -> np.ndarray:
        """:attr:`actions` (``"table"``) or :attr:`full_actions` (``"full"``); ValueError
        naming the choices otherwise."""
        if backup_table == "table":
            return self.actions
        if backup_table == "full":
            return self.full_actions
        raise ValueError(f"unknown backup_table {backup_table!r}; choose 'table' or 'full'")

    def room_layout(self) -> PlanarParams:
        """The room's layout bounds as :class:`PlanarParams` (for the shared layout
        sampler and the obstacle checks of the planar scenarios)."""
        return PlanarParams(dt=self.dt, width=self.width, height=self.height,
                            start=self.start, goal_center=self.goal_center,
                            goal_half_size=self.goal_half_size, n_obstacles=self.n_obstacles,
                            obstacle_size=self.obstacle_size,
                            start_clearance=self.start_clearance,
                            goal_clearance=self.goal_clearance,
                            sensor_radius=self.sensor_radius, map_cell=self.map_cell,
                            speed_limit=float(min(-self.room_lo[1], self.room_hi[1],
                                                  -self.room_lo[3], self.room_hi[3])))

    def figure8_area(self) -> Box:
        """The closed position constraint box over ``(x, z)`` of the figure-8."""
        return Box(np.array([self.constraint_lo[0], self.constraint_lo[2]]),
                   np.array([self.constraint_hi[0], self.constraint_hi[2]]))

    def reference(self, t: np.ndarray | float) -> np.ndarray:
        """The figure-8 reference state(s) ``(..., 6)`` at time ``t`` (s): positions and
        velocities of the peer's ``_figure8`` in the ``xz`` plane, zero attitude."""
        t = np.asarray(t, dtype=np.float64)
        w = 2.0 * np.pi / self.episode_s
        s = self.reference_scale
        sn, cs = np.sin(w * t), np.cos(w * t)
        zero = np.zeros_like(t)
        return np.stack([s * sn + self.reference_offset[0], s * w * cs,
                         s * sn * cs + self.reference_offset[1], s * w * (cs * cs - sn * sn),
                         zero, zero], axis=-1)


@dataclass(frozen=True, eq=False)
class PlanarQuadrotorScenario:
    """What an episode uses instead of drawing it (``None``: draw as usual).

    Args:
        obstacles: (room task only) a :class:`~safe_explore.boxes.Box` ``(k, 2)`` in
            ``(x, z)`` (m); ``None`` samples the layout.
        start: initial state ``(x, ẋ, z, ż, θ, θ̇)`` (6,); ``None``: drawn (figure-8) or
            the room's start at rest.
        theta: ``(m, I_yy)`` (kg, kg m²) (2,); ``None`` samples it in the declared box.
        wind: constant wind force ``(F_x, F_z)`` (N) (2,), no gust; ``None`` samples the
            mean and the gusts.
        name: a label.
    """

    obstacles: Box | None = None
    start: np.ndarray | None = None
    theta: np.ndarray | None = None
    wind: np.ndarray | None = None
    name: str = ""

    KEYS: ClassVar[tuple[str, ...]] = PLANAR_QUADROTOR_SCENARIO_KEYS

    def __post_init__(self) -> None:
        if self.obstacles is not None and not isinstance(self.obstacles, Box):
            raise ValueError(f"obstacles must be a safe_explore.boxes.Box of shape (k, 2), "
                             f"got {type(self.obstacles).__name__}")
        object.__setattr__(self, "start", _vector("start", self.start, 6))
        object.__setattr__(self, "theta", _vector("theta", self.theta, 2))
        object.__setattr__(self, "wind", _vector("wind", self.wind, 2))
        if not isinstance(self.name, str):
            raise ValueError(f"name must be a str, got {type(self.name).__name__}")

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None) -> PlanarQuadrotorScenario:
        """The scenario of ``reset`` options (``{"scenario": ...}`` or the fields)."""
        fields = _split_options(options, cls.KEYS, cls)
        return fields["scenario"] if "scenario" in fields else cls(**fields)

    def problems(self, params: PlanarQuadrotorParams, task: Task) -> list[str]:
        """Every way the fixed fields break the declared bounds (empty if none): θ in the
        ``(m, I_yy)`` box, the wind in W, the start inside the task's constraints (room:
        inside the open room, in no obstacle), obstacles only in the room task and inside
        its layout bounds (the planar scenarios' checks)."""
        p = params
        out: list[str] = []
        if self.theta is not None:
            for i, (what, (lo, hi)) in enumerate((("mass m", p.mass_bounds),
                                                  ("inertia I_yy", p.inertia_bounds))):
                v = float(self.theta[i])
                if not lo <= v <= hi:
                    out.append(f"theta[{i}] ({what}) = {v!r} outside the declared "
                               f"[{lo}, {hi}]")
        if self.wind is not None:
            for i in range(2):
                v = float(self.wind[i])
                if not -p.wind_max <= v <= p.wind_max:
                    out.append(f"wind[{i}] = {v!r} N outside W: |F_i| <= wind_max = "
                               f"{p.wind_max!r}")
        lims = (p.constraint_lo, p.constraint_hi) if task == "figure8" else \
            (p.room_lo, p.room_hi)
        if self.start is not None:
            for i, name in enumerate(STATE_NAMES):
                v = float(self.start[i])
                if not lims[0][i] <= v <= lims[1][i]:
                    out.append(f"start {name} = {v!r} outside the {task} limits "
                               f"[{lims[0][i]}, {lims[1][i]}]")
        if task == "figure8":
            if self.obstacles is not None:
                out.append("obstacles are a room-task field (the figure-8 has none)")
            return out
        s = self.start if self.start is not None else np.array(
            [p.start[0], 0.0, p.start[1], 0.0, 0.0, 0.0])
        planar = PlanarScenario(obstacles=self.obstacles, start=np.array([s[0], s[2], 0.0, 0.0]))
        return out + planar.problems(p.room_layout())

    def validate(self, params: PlanarQuadrotorParams, task: Task) -> PlanarQuadrotorScenario:
        """``self`` if :meth:`problems` is empty, else ValueError listing them all."""
        probs = self.problems(params, task)
        if probs:
            raise ValueError(f"scenario {self.name!r} is outside the declared bounds: "
                             + "; ".join(probs))
        return self


def planar_quadrotor_vertex_scenarios(params: PlanarQuadrotorParams | None = None
                                      ) -> list[PlanarQuadrotorScenario]:
    """The 16 vertices of the declared ``(m, I_yy) × W`` box: ``θ`` at the 4 corners of
    the mass-inertia box, a constant wind at the 4 corners of ``W`` (start and layout
    drawn as usual)."""
    p = params or PlanarQuadrotorParams()
    out = []
    w = p.wind_max
    for (mn, m), (i_n, inertia), (sx, sz) in itertools.product(
            (("m-lo", p.mass_bounds[0]), ("m-hi", p.mass_bounds[1])),
            (("I-lo", p.inertia_bounds[0]), ("I-hi", p.inertia_bounds[1])),
            ((1, 1), (1, -1), (-1, 1), (-1, -1))):
        label = ",".join({1: "+W", -1: "-W"}[s] for s in (sx, sz))
        out.append(PlanarQuadrotorScenario(theta=np.array([m, inertia]),
                                           wind=np.array([sx * w, sz * w]),
                                           name=f"{mn},{i_n},{label}"))
    return out
