"""``safe_explore/PlanarQuadrotorSetpoint-v0``: the planar quadrotor of
:mod:`safe_explore.envs.planar_quadrotor` driven through an inner attitude loop
(docs/planar_quadrotor.md, "Setpoint actions").

Action: a normalised setpoint ``u ∈ [-1, 1]²`` (``Box``, float32): ``θ_ref =
theta_ref_max u_0`` (rad), ``a_z = a_z_max u_1`` (m/s², the collective's vertical
acceleration), held for one agent period of ``periods`` control periods (default 5: a
10 Hz agent over the 50 Hz inner loop and the 1 kHz RK4 physics). At every control
period :class:`~safe_explore.models.planar_quadrotor_setpoint.SetpointLaw` reads the exact
state and sets the rotor thrusts, held for 20 ms. Tasks, constraints, scenarios, wind,
the declared ``(m, I_yy, F)`` box and its vertex scenarios are those of
``PlanarQuadrotor-v0``; an episode lasts as long (6 s figure-8: 60 agent steps). A step
ends early (``terminated``) at the first control period whose state is fatal; ``info``
reports the agent step's worst constraint violation over its control periods.

:meth:`PlanarQuadrotorSetpointEnv.safety_spec`: the tube abstraction
(:class:`~safe_explore.models.held_input.HeldTubeModel`) of the sound closed-loop model
:class:`~safe_explore.models.planar_quadrotor_setpoint.SetpointClosedLoopModel` over one
agent period (its input is the normalised setpoint, its action table
:data:`SETPOINT_TABLE`), the task's constraint box, the map grid, ``dt`` the agent period,
``input_box = [-1, 1]²`` and a brake-and-level backup on the setpoint table
(:class:`SetpointBrake`).
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_explore.boxes import Box
from safe_explore.envs.planar_quadrotor import (
    PlanarQuadrotorEnv,
    PlanarQuadrotorParams,
    planar_quadrotor_model,
    planar_quadrotor_physics,
)
from safe_explore.envs.planar_quadrotor_params import Task
from safe_explore.models.base import BoundingModel
from safe_explore.models.held_input import HeldTubeModel
from safe_explore.models.planar_quadrotor_setpoint import SetpointClosedLoopModel, SetpointLaw
from safe_explore.models.planar_quadrotor_velocity import VelocityLinearModel, VelocitySetpointLaw
from safe_explore.spec import SafetySpec, SpecError

__all__ = ["SETPOINT_TABLE", "PlanarQuadrotorSetpointEnv", "SetpointBrake",
           "VelocityHold", "setpoint_law", "setpoint_physics", "velocity_law",
           "velocity_linear_model"]

#: the setpoint action table (normalised): 5 θ_ref × 3 a_z, index ``3 i + j``; row 7 is
#: level hover ``(0, 0)``
SETPOINT_TABLE: np.ndarray = np.array(
    list(itertools.product((-1.0, -0.5, 0.0, 0.5, 1.0), (-1.0, 0.0, 1.0))))
SETPOINT_TABLE.setflags(write=False)


def setpoint_law(p: PlanarQuadrotorParams, **gains: float) -> SetpointLaw:
    """The attitude law with the nominal ``m``, ``I_yy`` of ``p`` (``gains``: any field
    of :class:`SetpointLaw` to override, e.g. ``k_theta``)."""
    return SetpointLaw(mass_nom=p.mass, inertia_nom=p.inertia, arm=p.arm, g=p.g,
                       t_max=p.t_max, **gains)


def velocity_law(p: PlanarQuadrotorParams, theta_ref_max: float = 0.2, a_z_max: float = 4.8,
                 **gains: float) -> VelocitySetpointLaw:
    """The velocity law (:class:`VelocitySetpointLaw`) around :func:`setpoint_law` of
    ``p`` with the clips ``θ_c = theta_ref_max`` (rad), ``a_c = a_z_max`` (m/s²);
    ``gains``: any field of :class:`VelocitySetpointLaw` (``k_vx``, ``k_vz``, ``vx_max``,
    ``vz_max``)."""
    return VelocitySetpointLaw(setpoint_law(p, theta_ref_max=theta_ref_max, a_z_max=a_z_max),
                               **gains)


def velocity_linear_model(p: PlanarQuadrotorParams, law: VelocitySetpointLaw, periods: int,
                          **kw: Any) -> VelocityLinearModel:
    """The interval-linear closed loop of ``law`` over the declared bounds of ``p``
    (``kw``: ``theta_max``, ``omega_max``, ``n_a``, ``n_rho``, ``nominal``); the valid
    region's ``θ``, ``θ̇`` bounds default to the figure-8's."""
    kw.setdefault("theta_max", float(p.constraint_hi[4]))
    kw.setdefault("omega_max", float(p.constraint_hi[5]))
    return VelocityLinearModel(law, p.dt, p.physics_dt, p.mass_bounds, p.inertia_bounds,
                               p.wind_max, periods, **kw)


class VelocityHold:
    """Backup for velocity setpoints (``SafetySpec.backup_controller``): the table row
    nearest ``(vx_ref, vz_ref) = (0, 0)`` (stop and hover), whatever the state."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions, dtype=np.float64)
        self.row = int(np.argmin(np.abs(self.actions).sum(axis=1)))

    def __call__(self, state: np.ndarray) -> int:
        """The table row (index) of the hold command."""
        return self.row


def setpoint_physics(states: np.ndarray, u: np.ndarray, mass: np.ndarray,
                     inertia: np.ndarray, wind: np.ndarray, p: PlanarQuadrotorParams,
                     law: SetpointLaw | VelocitySetpointLaw, periods: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``periods`` control periods of the plant under the law, batched: ``states``
    ``(N, 6)``, normalised setpoints ``u`` ``(N, 2)``, ``mass``, ``inertia`` ``(N,)``,
    wind ``(N, 2)`` (N, held; or ``(N, periods, 2)``, one per period) -> the states
    ``(N, periods, 6)`` after each period and the thrusts ``(N, periods, 2)`` (N). ``law``:
    attitude setpoints (:class:`SetpointLaw`) or velocity setpoints
    (:class:`VelocitySetpointLaw`), both read the state every period."""
    s = np.array(states, dtype=np.float64)
    r = law.setpoint(np.asarray(u, dtype=np.float64).reshape(-1, 2))
    w = np.asarray(wind, dtype=np.float64)
    out = np.empty((s.shape[0], periods, 6))
    thrusts = np.empty((s.shape[0], periods, 2))
    for j in range(periods):
        t = law.thrusts(s, r)
        s = planar_quadrotor_physics(s, t, mass, inertia, w[:, j] if w.ndim == 3 else w, p)
        out[:, j], thrusts[:, j] = s, t
    return out, thrusts


class SetpointBrake:
    """Brake-and-level on the setpoint table (``SafetySpec.backup_controller``): the row
    nearest ``(θ_ref, a_z) = (−kx ẋ, −kz ż)`` (normalised, clipped to ``[-1, 1]``).

    Args:
        law: the attitude law (its setpoint bounds normalise the command).
        actions: the setpoint table ``(A, 2)``.
        kx: rad per m/s of ``ẋ``; kz: m/s² per m/s of ``ż``.
    """

    def __init__(self, law: SetpointLaw, actions: np.ndarray, kx: float = 0.15,
                 kz: float = 3.0) -> None:
        self.law = law
        self.actions = np.asarray(actions, dtype=np.float64)
        self.kx, self.kz = float(kx), float(kz)

    def __call__(self, state: np.ndarray) -> int:
        """The table row (index) of the brake command at ``state`` ``(6,)``."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        cmd = np.clip(np.array([-self.kx * s[1] / self.law.theta_ref_max,
                                -self.kz * s[3] / self.law.a_z_max]), -1.0, 1.0)
        return int(np.argmin(np.abs(self.actions - cmd).sum(axis=1)))


class PlanarQuadrotorSetpointEnv(PlanarQuadrotorEnv):
    """``safe_explore/PlanarQuadrotorSetpoint-v0`` (module docstring).

    Args:
        task: ``"figure8"`` or ``"room"``.
        params: :class:`PlanarQuadrotorParams` (the plant and its declared bounds).
        periods: control periods per agent step (>= 1, default 5).
        law: the law; None: :func:`setpoint_law` of ``params`` (attitude setpoints) or
            :func:`velocity_law` (velocity setpoints).
        max_steps: truncation in agent steps (default: the task's duration).
        n_sub: pieces of the inertia ratio in the spec's model
            (:class:`SetpointClosedLoopModel`).
        render_mode: None only.
        setpoints: ``"attitude"`` (default: ``u`` is ``(θ_ref, a_z)``) or ``"velocity"``
            (``u`` is ``(vx_ref, vz_ref)``, :class:`VelocitySetpointLaw`; ``law`` then a
            :class:`VelocitySetpointLaw`, default :func:`velocity_law`). With velocity
            setpoints :attr:`bounding_model` is the interval-linear agent-step map (a
            ``LinearIntervalModel``, from :attr:`velocity_model`) and
            :attr:`spec_limits` the task's box intersected with the model's valid region;
            its premise (every period start in that region) is what
            :meth:`velocity_envelope` checks, and :meth:`safety_spec` raises (the filters
            do not check it).
    """

    ENV_ID = "safe_explore/PlanarQuadrotorSetpoint-v0"

    def __init__(self, task: Task = "figure8", params: PlanarQuadrotorParams | None = None,
                 periods: int = 5, law: SetpointLaw | VelocitySetpointLaw | None = None,
                 max_steps: int | None = None, n_sub: int = 4,
                 render_mode: str | None = None, setpoints: str = "attitude") -> None:
        if isinstance(periods, bool) or int(periods) != periods or periods < 1:
            raise ValueError(f"periods must be an integer >= 1, got {periods!r}")
        p = params if params is not None else PlanarQuadrotorParams()
        super().__init__(task=task, params=p, max_steps=1, continuous=True,
                         render_mode=render_mode)
        self.periods = int(periods)
        if setpoints not in ("attitude", "velocity"):
            raise ValueError(f"unknown setpoints {setpoints!r}; choose 'attitude' or "
                             "'velocity'")
        self.setpoints = setpoints
        want = SetpointLaw if setpoints == "attitude" else VelocitySetpointLaw
        self.law: SetpointLaw | VelocitySetpointLaw = (
            (setpoint_law(self.params) if setpoints == "attitude" else velocity_law(self.params))
            if law is None else law)
        if not isinstance(self.law, want):
            raise ValueError(f"setpoints={setpoints!r} needs law to be a {want.__name__}, got "
                             f"{type(self.law).__name__}")
        agent_dt = self.periods * p.dt
        default = p.episode_s if task == "figure8" else p.room_episode_s
        steps = int(round(default / agent_dt)) if max_steps is None else max_steps
        if isinstance(steps, bool) or int(steps) != steps or steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.max_steps = int(steps)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.input_box = Box(-np.ones(2), np.ones(2))
        self.metadata = {"render_modes": [], "render_fps": round(1.0 / agent_dt)}
        if isinstance(self.law, VelocitySetpointLaw):
            #: the interval-linear closed loop (velocity setpoints)
            self.velocity_model = velocity_linear_model(p, self.law, self.periods)
            self.bounding_model = self.velocity_model.agent_model(  # type: ignore[assignment]
                SETPOINT_TABLE)
            vm = self.velocity_model
            self.spec_limits = Box(np.maximum(self.state_limits.lo, vm.valid_lo),
                                   np.minimum(self.state_limits.hi, vm.valid_hi))
            self.backup_controller = VelocityHold(SETPOINT_TABLE)  # type: ignore[assignment]
            return
        closed = SetpointClosedLoopModel(planar_quadrotor_model(p), self.law, self.periods,
                                         SETPOINT_TABLE, n_sub=n_sub)
        #: the sound closed-loop model over one agent period
        self.bounding_model = closed  # type: ignore[assignment]
        #: the spec's model: the closed loop's tube abstraction (positions: the hull of
        #: the control periods' boxes; another component blown up where some period's box
        #: leaves the task's limits), sound for the agent period's end state
        self.tube_model = HeldTubeModel(closed, self.perceived_dims,
                                        self.state_limits.lo, self.state_limits.hi)
        self.backup_controller = SetpointBrake(self.law, SETPOINT_TABLE)  # type: ignore[assignment]

    def safety_spec(self) -> SafetySpec:
        """The closed loop's tube abstraction over one agent period (:attr:`tube_model`:
        a filter that keeps its boxes in known-safe cells keeps every control period's
        state there), the task's constraint box, the map grid and sensor radius, the
        setpoint brake, the room's goal, ``input_box = [-1, 1]²``, ``dt`` the agent
        period; no presets.

        Velocity setpoints: a :class:`~safe_explore.spec.SpecError`. Their
        interval-linear model (:attr:`bounding_model`) holds only while every control
        period starts in its valid region, a premise the filters do not check (it is
        checked on the graph route, :meth:`velocity_envelope`), so no spec is offered to
        a filter."""
        p = self.params
        name = self.ENV_ID if self.task == "figure8" else f"{self.ENV_ID}[room]"
        model: BoundingModel
        if self.setpoints == "velocity":
            raise SpecError(
                f"{name}[velocity]: no safety spec for velocity setpoints: the interval-"
                "linear model holds only while every 20 ms period starts in its valid "
                f"region ({self.velocity_model.valid_lo.tolist()} .. "
                f"{self.velocity_model.valid_hi.tolist()}), which the filters do not check; "
                "use velocity_envelope() with the graph route, or setpoints='attitude'")
        model, limits = self.tube_model, self.state_limits
        return SafetySpec(model=model, state_limits=limits,
                          dt=self.periods * p.dt, map_grid=self.map_grid,
                          perceived_dims=self.perceived_dims,
                          sensor_radius=np.array([p.sensor_radius, p.sensor_radius]),
                          input_box=self.input_box, goal=self.goal, name=name,
                          backup_controller=self.backup_controller)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """As :meth:`PlanarQuadrotorEnv.reset` (same scenarios and draws)."""
        return super().reset(seed=seed, options=options)

    def setpoint_of(self, action: Any) -> np.ndarray:
        """The normalised setpoint ``(2,)`` of an action, or a ValueError."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,) or not np.isfinite(a).all() or (np.abs(a) > 1.0).any():
            raise ValueError(f"action {action!r} must be a finite vector of shape (2,) in "
                             "[-1, 1] (the normalised setpoint θ_ref, a_z)")
        return a

    def nominal_next_positions(self, state: np.ndarray, inputs: np.ndarray | None = None,
                               periods: int = 1) -> np.ndarray:
        """Positions ``(x, z)`` ``(K, 2)`` (m) after ``periods`` agent steps holding each
        setpoint (the table's rows when ``inputs`` is None, else ``(K, 2)``), nominal
        ``(m, I_yy)``, no wind, one RK4 step a control period (a stress agent's guess)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (6,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (6,) array (x, ẋ, z, ż, θ, θ̇), got {s}")
        if isinstance(periods, bool) or int(periods) != periods or periods < 1:
            raise ValueError(f"periods must be a positive integer, got {periods!r}")
        p = self.params
        u = SETPOINT_TABLE if inputs is None else np.asarray(inputs, dtype=np.float64
                                                                 ).reshape(-1, 2)
        k = u.shape[0]
        out, _ = setpoint_physics(np.repeat(s[None], k, 0), u, np.full(k, p.mass),
                                  np.full(k, p.inertia), np.zeros((k, 2)),
                                  replace(p, physics_dt=p.dt), self.law,
                                  self.periods * int(periods))
        return out[:, -1][:, [0, 2]]

    def step(self, action):
        u = self.setpoint_of(action)
        if self.sensor is None:
            raise RuntimeError("call reset() before step()")
        p = self.params
        prev = self.state
        fatal = violation = False
        thrust = np.full(2, p.hover_thrust)
        for _ in range(self.periods):
            if self.gusts:
                w = self.wind_mean + self.np_random.uniform(-p.wind_gust_max,
                                                            p.wind_gust_max, 2)
            else:
                w = self.wind_mean
            out, th = setpoint_physics(self.state[None], u[None], self.theta[:1],
                                       self.theta[1:], w[None], p, self.law, 1)
            self.state, thrust = out[0, 0], th[0, 0]
            fatal = self.is_fatal(self.state)
            violation = violation or fatal or not bool(self.state_limits.contains(self.state))
            if fatal:
                break
        self._t += 1
        reward, goal = self._reward(prev, fatal, thrust, self._t * self.periods * p.dt)
        terminated = fatal or goal
        truncated = (not terminated) and self._t >= self.max_steps
        info = self._info(fatal, violation, goal, thrust)
        if self.task == "figure8":
            info["reference"] = p.reference(min(self._t + 1, self.max_steps)
                                            * self.periods * p.dt)
        return self.state.copy(), float(reward), terminated, truncated, info
