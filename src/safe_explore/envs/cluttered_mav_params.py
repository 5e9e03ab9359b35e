"""Declared constants and uncertainty bounds of the cluttered-field MAV task.

Its own module so that scenarios (:mod:`~safe_explore.envs.scenarios`) and the env
(:mod:`~safe_explore.envs.cluttered_mav`, which re-exports it) both import it without an
import cycle. The fields, checks and defaults are those of
:class:`~safe_explore.envs.planar_params.PlanarParams` (shared with
:class:`~safe_explore.envs.quadrotor_params.QuadrotorParams`), so the planar scenario
machinery of :mod:`~safe_explore.envs.scenarios` serves both tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

from safe_explore.boxes import Box
from safe_explore.envs.planar_params import PlanarParams


@dataclass(frozen=True, eq=False)
class ClutteredMAVParams(PlanarParams):
    """Declared task constants and uncertainty bounds (SI units) of
    ``safe_explore/ClutteredMAV-v0``: :class:`PlanarParams` with its defaults (a
    10 m × 10 m field, 6–12 obstacles). ``actions``: the 9 acceleration commands
    ``a_max·{−1, 0, 1}²`` (m/s², index ``3·iy + ix`` for ``ax = (ix − 1) a_max``,
    ``ay = (iy − 1) a_max``; action 4 is zero), derived from ``a_max`` unless given.
    """

    @property
    def field(self) -> Box:
        """The field ``[0, width] × [0, height]`` (its open interior is flyable)."""
        return self.area
