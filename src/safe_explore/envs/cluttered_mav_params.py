"""Declared constants and uncertainty bounds of the cluttered-field MAV task.

Its own module so that scenarios (:mod:`~safe_explore.envs.scenarios`) and the env
(:mod:`~safe_explore.envs.cluttered_mav`, which re-exports it) both import it without an
import cycle. The layout fields carry the same names as those of
:class:`~safe_explore.envs.quadrotor_params.QuadrotorParams` (``width``, ``height``,
``n_obstacles``, ``obstacle_size``, the clearances, …), so the planar scenario machinery
of :mod:`~safe_explore.envs.scenarios` serves both tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_explore.boxes import Box


def _actions(a_max: float) -> np.ndarray:
    return a_max * np.array([(ax, ay) for ay in (-1.0, 0.0, 1.0) for ax in (-1.0, 0.0, 1.0)])


@dataclass(frozen=True, eq=False)
class ClutteredMAVParams:
    """Declared task constants and uncertainty bounds (SI units) of
    ``safe_explore/ClutteredMAV-v0``.

    Dynamics: ``θ = (k, d)`` with gain ``k`` in ``gain_bounds`` and linear drag ``d``
    (1/s) in ``drag_bounds``; the wind (m/s²) is a per-episode mean with
    ``|mean_i| <= wind_mean_max`` plus a per-step gust with ``|gust_i| <= gust_max``, so
    ``W = {|w_i| <= wind_max}``, ``wind_max = wind_mean_max + gust_max`` (closed boxes).

    Declared layout bounds (what the sampler draws from, and what a scenario is checked
    against): ``n_obstacles`` axis-aligned obstacles, each inside the field
    ``[0, width] × [0, height]`` with sides in ``obstacle_size``, none entering the open
    square of half-size ``start_clearance`` centred on the start position, nor the open
    square of half-size ``goal_half_size + goal_clearance`` centred on the goal. The start
    lies in the open field, in no obstacle, at ``|v_i| <= speed_limit``.

    ``actions``: the 9 acceleration commands ``a_max·{−1, 0, 1}²`` (m/s², shape (9, 2),
    index ``3·iy + ix`` for ``ax = (ix − 1) a_max``, ``ay = (iy − 1) a_max``; action 4 is
    zero); derived from ``a_max`` unless given. Compared by identity (it holds an array).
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
            object.__setattr__(self, "actions", _actions(float(self.a_max)))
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
                raise ValueError(f"ClutteredMAVParams.{name} = {getattr(self, name)!r} is "
                                 "not admissible (see the class docstring)")

    @property
    def wind_max(self) -> float:
        """Bound (m/s²) of each wind component: mean plus gust."""
        return self.wind_mean_max + self.gust_max

    @property
    def theta_box(self) -> Box:
        """Θ = ``gain_bounds × drag_bounds`` (2,)."""
        return Box(np.array([self.gain_bounds[0], self.drag_bounds[0]]),
                   np.array([self.gain_bounds[1], self.drag_bounds[1]]))

    @property
    def wind_box(self) -> Box:
        """W = ``[-wind_max, wind_max]²``."""
        return Box.from_point(np.zeros(2)).inflate(self.wind_max)

    @property
    def field(self) -> Box:
        """The field ``[0, width] × [0, height]`` (its open interior is flyable)."""
        return Box(np.zeros(2), np.array([self.width, self.height]))
