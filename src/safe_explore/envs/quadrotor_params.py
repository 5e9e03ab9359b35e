"""Declared constants and uncertainty bounds of the planar quadrotor task.

Its own module so that scenarios (:mod:`~safe_explore.envs.scenarios`) and the env
(:mod:`~safe_explore.envs.quadrotor2d`, which re-exports it) both import it without an
import cycle. The fields, checks and derived boxes are those of
:class:`~safe_explore.envs.planar_params.PlanarParams`; this class adds gravity and sets
the room's defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

from safe_explore.envs.planar_params import PlanarParams


@dataclass(frozen=True, eq=False)
class QuadrotorParams(PlanarParams):
    """Declared task constants and uncertainty bounds (SI units) of
    ``safe_explore/Quadrotor2D-v0``: :class:`PlanarParams` (fields, layout bounds, checks)
    with gravity ``g`` (m/s², compensated through the uncertain gain) and a 6 m × 4 m
    room. ``actions`` default: the 9 net-acceleration commands ``a_max·{−1, 0, 1}²``.
    """

    # the room and its layout bounds
    width: float = 6.0
    height: float = 4.0
    goal_center: tuple[float, float] = (5.0, 3.0)
    n_obstacles: tuple[int, int] = (1, 4)
    obstacle_size: tuple[float, float] = (0.4, 1.2)
    start_clearance: float = 0.9
    goal_clearance: float = 0.4
    speed_limit: float = 2.0
    # the declared uncertainty
    gain_bounds: tuple[float, float] = (0.98, 1.02)
    drag_bounds: tuple[float, float] = (0.1, 0.3)
    wind_mean_max: float = 0.1
    gust_max: float = 0.05
    g: float = 9.81

    @property
    def gravity(self) -> float:
        """Gravity ``g`` (m/s²), compensated through the uncertain gain."""
        return self.g
