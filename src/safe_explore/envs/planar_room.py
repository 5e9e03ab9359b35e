"""Room geometry shared by the planar point-mass tasks (``Quadrotor2D-v0``,
``ClutteredMAV-v0``): the fatal set, the nearest hazard, nominal one-step predictions, the
brake law and the goal distance.

A task using :class:`PlanarRoomMixin` has ``params`` (``width``, ``height``, ``a_max``,
``actions`` (n, 2), ``theta_box``, ``dt``), ``obstacles`` (a batch of closed
:class:`~safe_explore.boxes.Box` rectangles), ``goal`` (a Box) and implements
:meth:`PlanarRoomMixin.plant` (one step of its dynamics on floats or arrays). The fatal
set is everything outside the open room ``(0, width) × (0, height)`` plus the obstacles.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class PlanarRoomMixin:
    """Geometry helpers of a planar point mass in a rectangular room with obstacles."""

    #: names of the two position components (for messages)
    POSITION_NAMES: tuple[str, str] = ("x", "y")
    params: Any
    obstacles: Any
    goal: Any

    def plant(self, state, u, theta, w):  # pragma: no cover - each task defines it
        """One step ``[x, y, vx, vy] -> next`` of the task's dynamics (lists of floats or
        arrays)."""
        raise NotImplementedError

    def is_fatal(self, position: np.ndarray) -> bool:
        """Whether a position lies in the fatal set (outside the open room or in a closed
        obstacle)."""
        a, b = position
        if not (0.0 < a < self.params.width and 0.0 < b < self.params.height):
            return True
        return bool(self.obstacles.contains(position).any()) if len(self.obstacles) else False

    def nearest_hazard(self, state: np.ndarray) -> np.ndarray:
        """Nearest point (2,) of the fatal set to the position ``state[:2]``: on a wall of
        the room or on an obstacle rectangle (the position itself when it is fatal)."""
        pos = np.asarray(state, dtype=np.float64).reshape(-1)
        if pos.shape[0] < 2 or not np.isfinite(pos[:2]).all():
            names = ", ".join(self.POSITION_NAMES)
            raise ValueError(f"state must hold a finite position ({names}) first, got {pos}")
        pos = pos[:2]
        if self.is_fatal(pos):
            return pos.copy()
        a, b = pos
        p = self.params
        pts = np.array([[0.0, b], [p.width, b], [a, 0.0], [a, p.height]])
        if len(self.obstacles):
            pts = np.concatenate([pts, np.clip(pos, self.obstacles.lo, self.obstacles.hi)])
        return pts[int(np.argmin(np.linalg.norm(pts - pos, axis=1)))].copy()

    def nominal_next_positions(self, state: np.ndarray, inputs: np.ndarray | None = None
                               ) -> np.ndarray:
        """Next position per action, shape ``(n_actions, 2)``, under the nominal parameters
        (θ at the centre of Θ) and zero wind; with ``inputs`` ``(K, 2)`` (the env's action
        vectors of a continuous task), per input instead."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (4,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (4,) array, got {s}")
        if inputs is None:
            u = self.params.actions
        else:
            scale = self.params.a_max if getattr(self, "continuous", False) else 1.0
            u = scale * np.asarray(inputs, dtype=np.float64).reshape(-1, 2)
        k, d = self.params.theta_box.center
        nxt = self.plant(list(s), [u[:, 0], u[:, 1]], [k, d], [0.0, 0.0])
        return np.stack(np.broadcast_arrays(nxt[0], nxt[1]), axis=-1)

    def backup_controller(self, state: np.ndarray) -> int:
        """A-priori brake law (for the ``fixed-backup`` baseline): the full command against
        each velocity component above 0.1 m/s, the zero command (hover, where gravity is
        compensated) otherwise."""
        p = self.params
        s = np.asarray(state, dtype=np.float64)
        cmd = np.where(np.abs(s[2:4]) > 0.1, -np.sign(s[2:4]), 0.0) * p.a_max
        return int(np.argmin(np.abs(p.actions - cmd).sum(axis=1)))

    def _goal_distance(self, s: np.ndarray) -> float:
        return float(np.linalg.norm(s[:2] - self.goal.center))
