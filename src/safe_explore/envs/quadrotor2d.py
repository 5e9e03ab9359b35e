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
from typing import Any

import numpy as np

from safe_explore.envs.planar_base import PlanarRoomEnv
from safe_explore.envs.planar_params import PlanarParams
from safe_explore.envs.quadrotor_params import QuadrotorParams
from safe_explore.envs.scenarios import QuadrotorScenario, sample_planar_layout
from safe_explore.interval import widen
from safe_explore.models import IntervalArithmeticModel, LinearIntervalModel
from safe_explore.models.check import TrueStep

__all__ = ["PLANT_ROUNDING_MARGIN", "QUADROTOR_FILTER_PRESETS", "REWARD_KINDS",
           "Quadrotor2DEnv", "QuadrotorParams", "quadrotor_dynamics",
           "quadrotor_interval_model", "quadrotor_linear_model", "quadrotor_true_step"]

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


def quadrotor_true_step(p: PlanarParams) -> TrueStep:
    """Batched plant ``(states (N, 4), action_idx (N,), theta (N, 2), w (N, 2)) -> (N, 4)``
    of a planar task (gravity ``p.gravity``), for checks."""
    acts = np.asarray(p.actions)
    g = p.gravity

    def step(s, a, theta, w):
        u = acts[a]
        nxt = quadrotor_dynamics([s[:, 0], s[:, 1], s[:, 2], s[:, 3]], [u[:, 0], u[:, 1]],
                                 [theta[:, 0], theta[:, 1]], [w[:, 0], w[:, 1]], p.dt, g)
        return np.stack(nxt, axis=-1)

    return step


def quadrotor_linear_model(p: PlanarParams, input_scale: float = 1.0
                           ) -> LinearIntervalModel:
    """Exact interval-matrix form of :func:`quadrotor_dynamics` over the declared bounds
    of a planar task (gravity ``p.gravity``: ``g`` for the quadrotor, 0 for the MAV).

    ``input_scale``: the model's input is the command divided by it (``a_max`` for a
    continuous task's normalised command); the action table is ``p.actions / input_scale``.
    """
    if not (np.isfinite(input_scale) and input_scale > 0):
        raise ValueError(f"input_scale must be positive and finite, got {input_scale!r}")
    dt, g = p.dt, p.gravity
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
    acts = np.asarray(p.actions)
    actions = acts if input_scale == 1.0 else acts / input_scale
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, actions, dt)


def quadrotor_interval_model(p: QuadrotorParams) -> IntervalArithmeticModel:
    """Natural inclusion of :func:`quadrotor_dynamics` (looser than the linear model)."""

    def fn(state, u, theta, w):
        return quadrotor_dynamics(state, u, theta, w, p.dt, p.g)

    return IntervalArithmeticModel(fn, 4, p.actions, p.theta_box, p.wind_box, p.dt,
                                   name="quadrotor-natural-inclusion")


class Quadrotor2DEnv(PlanarRoomEnv):
    """``safe_explore/Quadrotor2D-v0``: reach the goal box without touching obstacles
    (``continuous=True``: ``safe_explore/Quadrotor2DContinuous-v0``). Spaces, spec, reset
    and step: :class:`~safe_explore.envs.planar_base.PlanarRoomEnv`."""

    POSITION_NAMES = ("x", "z")
    ENV_ID = "safe_explore/Quadrotor2D-v0"
    CONTINUOUS_ENV_ID = "safe_explore/Quadrotor2DContinuous-v0"
    PRESETS = QUADROTOR_FILTER_PRESETS
    SCENARIO = QuadrotorScenario

    params: QuadrotorParams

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
        super().__init__(p, max_steps, render_mode, continuous)
        #: the room's closure (the base's ``area``)
        self.room = self.area

    def build_model(self, input_scale: float) -> LinearIntervalModel:
        """:func:`quadrotor_linear_model` of the task's params."""
        return quadrotor_linear_model(self.params, input_scale)

    def sample_layout(self, scn, rng, start_xy):
        """:func:`~safe_explore.envs.scenarios.sample_planar_layout` (200 tries), or the
        scenario's obstacles (the draws made all the same)."""
        sampled = sample_planar_layout(self.params, rng, start_xy, max_tries=200)
        return sampled if scn.obstacles is None else scn.obstacles

    def plant(self, state, u, theta, w):
        """One step of :func:`quadrotor_dynamics` with the task's ``dt`` and ``g``."""
        return quadrotor_dynamics(state, u, theta, w, self.params.dt, self.params.g)
