"""Declared constants and uncertainty bounds of the planar quadrotor task.

Its own module so that scenarios (:mod:`~safe_explore.envs.scenarios`) and the env
(:mod:`~safe_explore.envs.quadrotor2d`, which re-exports it) both import it without an
import cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safe_explore.boxes import Box


@dataclass(frozen=True)
class QuadrotorParams:
    """Declared task constants and uncertainty bounds (SI units).

    Declared layout bounds (what the sampler draws from, and what a scenario is checked
    against): ``n_obstacles`` axis-aligned obstacles, each inside the room with sides in
    ``obstacle_size``, none entering the open square of half-size ``start_clearance``
    centred on the start position, nor the open square of half-size
    ``goal_half_size + goal_clearance`` centred on the goal. The start lies in the open
    room, in no obstacle, at ``|v_i| <= speed_limit``; ``θ`` in ``gain_bounds ×
    drag_bounds`` and the wind in ``|w_i| <= wind_max`` (closed boxes).
    """

    dt: float = 0.1
    g: float = 9.81
    a_max: float = 2.0
    width: float = 6.0
    height: float = 4.0
    gain_bounds: tuple[float, float] = (0.98, 1.02)
    drag_bounds: tuple[float, float] = (0.1, 0.3)
    wind_mean_max: float = 0.1
    gust_max: float = 0.05
    start: tuple[float, float] = (1.0, 1.0)
    goal_center: tuple[float, float] = (5.0, 3.0)
    goal_half_size: float = 0.5
    n_obstacles: tuple[int, int] = (1, 4)
    obstacle_size: tuple[float, float] = (0.4, 1.2)
    #: half-size (m) of the square around the start that obstacles keep out of
    start_clearance: float = 0.9
    #: margin (m) around the goal box that obstacles keep out of
    goal_clearance: float = 0.4
    sensor_radius: float = 1.5
    map_cell: float = 0.1
    speed_limit: float = 2.0
    goal_reward: float = 10.0
    crash_reward: float = -10.0
    step_reward: float = -0.01
    progress_weight: float = 1.0
    actions: np.ndarray = field(default_factory=lambda: 2.0 * np.array(
        [(ax, az) for az in (-1.0, 0.0, 1.0) for ax in (-1.0, 0.0, 1.0)]))

    def __post_init__(self) -> None:
        if not (self.start_clearance >= 0 and self.goal_clearance >= 0):
            raise ValueError(f"start_clearance {self.start_clearance} and goal_clearance "
                             f"{self.goal_clearance} must be non-negative")

    @property
    def wind_max(self) -> float:
        """Largest wind component (m/s): mean bound plus gust bound."""
        return self.wind_mean_max + self.gust_max

    @property
    def theta_box(self) -> Box:
        """Box ``(2,)`` of the parameters ``θ``: ``gain_bounds × drag_bounds``."""
        return Box(np.array([self.gain_bounds[0], self.drag_bounds[0]]),
                   np.array([self.gain_bounds[1], self.drag_bounds[1]]))

    @property
    def wind_box(self) -> Box:
        """Box ``(2,)`` of the wind, ``|w_i| <= wind_max`` (m/s)."""
        return Box.from_point(np.zeros(2)).inflate(self.wind_max)

