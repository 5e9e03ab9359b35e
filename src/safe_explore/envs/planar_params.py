"""Declared constants and bounds shared by the planar point-mass tasks (params base).

:class:`PlanarParams` holds the fields, derived boxes and checks that
:class:`~safe_explore.envs.quadrotor_params.QuadrotorParams` and
:class:`~safe_explore.envs.cluttered_mav_params.ClutteredMAVParams` share; each task's
class only re-declares the defaults it changes (and the quadrotor adds ``g``). Its own
light module (NumPy and boxes only) so that the scenarios, the params modules and the
envs all import it without an import cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_explore.boxes import Box

__all__ = ["PlanarParams", "PointMassBounds", "planar_actions"]


class PointMassBounds:
    """Derived bounds of an uncertain point mass ``v' = v + dt (k u − d v + w)`` (shared by
    the planar tasks and the corridor): the class supplies ``gain_bounds`` (k),
    ``drag_bounds`` (d, 1/s), ``wind_mean_max`` and ``gust_max`` (m/s²)."""

    gain_bounds: tuple[float, float]
    drag_bounds: tuple[float, float]
    wind_mean_max: float
    gust_max: float

    @property
    def wind_max(self) -> float:
        """Bound (m/s²) of each wind component: per-episode mean plus per-step gust."""
        return self.wind_mean_max + self.gust_max

    @property
    def theta_box(self) -> Box:
        """Θ = ``gain_bounds × drag_bounds`` (2,), over ``(k, d)``."""
        return Box(np.array([self.gain_bounds[0], self.drag_bounds[0]]),
                   np.array([self.gain_bounds[1], self.drag_bounds[1]]))


def planar_actions(a_max: float) -> np.ndarray:
    """The 9 commands ``a_max·{−1, 0, 1}²`` (9, 2), index ``3·i1 + i0`` for component
    ``c = (i_c − 1) a_max``; index 4 is zero."""
    return a_max * np.array([(a0, a1) for a1 in (-1.0, 0.0, 1.0) for a0 in (-1.0, 0.0, 1.0)])


@dataclass(frozen=True, eq=False)
class PlanarParams(PointMassBounds):
    """Declared constants and uncertainty bounds of a planar point mass in a rectangular
    area with obstacles (SI units; defaults: the cluttered field's).

    Dynamics: ``θ = (k, d)`` with gain ``k`` in ``gain_bounds`` and linear drag ``d``
    (1/s) in ``drag_bounds``; the wind (m/s²) is a per-episode mean with
    ``|mean_i| <= wind_mean_max`` plus a per-step gust with ``|gust_i| <= gust_max``, so
    ``W = {|w_i| <= wind_max}`` (closed boxes).

    Declared layout bounds (what the sampler draws from, and what a scenario is checked
    against): ``n_obstacles`` axis-aligned obstacles, each inside ``[0, width] ×
    [0, height]`` with sides in ``obstacle_size``, none entering the open square of
    half-size ``start_clearance`` centred on the start position, nor the open square of
    half-size ``goal_half_size + goal_clearance`` centred on the goal. The start lies in
    the open area, in no obstacle, at ``|v_i| <= speed_limit``.

    ``actions``: the commands (m/s², ``(n_actions, 2)``, read-only), by default
    :func:`planar_actions` of ``a_max``. Compared by identity (it holds an array).
    Inadmissible values raise ``ValueError`` naming the field.
    """

    dt: float = 0.1
    a_max: float = 2.0
    width: float = 10.0
    height: float = 10.0
    gain_bounds: tuple[float, float] = (0.8, 1.2)
    drag_bounds: tuple[float, float] = (0.05, 0.3)
    wind_mean_max: float = 0.2
    gust_max: float = 0.1
    start: tuple[float, float] = (1.0, 1.0)
    goal_center: tuple[float, float] = (9.0, 9.0)
    goal_half_size: float = 0.5
    n_obstacles: tuple[int, int] = (6, 12)
    obstacle_size: tuple[float, float] = (0.5, 1.5)
    #: half-size (m) of the square around the start that obstacles keep out of
    start_clearance: float = 1.0
    #: margin (m) around the goal box that obstacles keep out of
    goal_clearance: float = 0.5
    sensor_radius: float = 1.5
    map_cell: float = 0.1
    speed_limit: float = 1.5
    goal_reward: float = 10.0
    crash_reward: float = -10.0
    step_reward: float = -0.01
    progress_weight: float = 1.0
    actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.actions is None:
            object.__setattr__(self, "actions", planar_actions(float(self.a_max)))
        acts = np.array(self.actions, dtype=np.float64)
        if acts.ndim != 2 or acts.shape[1] != 2 or not np.isfinite(acts).all():
            raise ValueError(f"actions must be a finite (n_actions, 2) array, got shape "
                             f"{acts.shape}")
        acts.setflags(write=False)
        object.__setattr__(self, "actions", acts)
        checks = [
            ("dt", self.dt > 0), ("a_max", self.a_max > 0),
            ("width", self.width > 0), ("height", self.height > 0),
            ("gain_bounds", 0 <= self.gain_bounds[0] <= self.gain_bounds[1]),
            ("drag_bounds", 0 <= self.drag_bounds[0] <= self.drag_bounds[1]),
            ("wind_mean_max", self.wind_mean_max >= 0), ("gust_max", self.gust_max >= 0),
            ("goal_half_size", self.goal_half_size > 0),
            ("n_obstacles", 0 <= self.n_obstacles[0] <= self.n_obstacles[1]),
            ("obstacle_size", 0 < self.obstacle_size[0] <= self.obstacle_size[1]),
            ("start_clearance", self.start_clearance >= 0),
            ("goal_clearance", self.goal_clearance >= 0),
            ("sensor_radius", self.sensor_radius > 0), ("map_cell", self.map_cell > 0),
            ("speed_limit", self.speed_limit > 0),
        ]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r} is "
                                 "not admissible (see the class docstring)")

    @property
    def gravity(self) -> float:
        """Gravity (m/s²) compensated through the gain: 0 for a horizontal flyer."""
        return 0.0

    @property
    def wind_box(self) -> Box:
        """W = ``[-wind_max, wind_max]²``."""
        return Box.from_point(np.zeros(2)).inflate(self.wind_max)

    @property
    def area(self) -> Box:
        """The flyable area's closure ``[0, width] × [0, height]`` (its interior is open)."""
        return Box(np.zeros(2), np.array([self.width, self.height]))
