"""Nonlinear bounding model by interval arithmetic (docs/methods.md §2b).

The natural inclusion function of a dynamics function written against the duck-typed
API of :mod:`safe_explore.interval`: the same Python function, called with float arrays,
is the true plant; called with :class:`~safe_explore.interval.Interval` components it
returns boxes that contain every successor (each operation is outward rounded).

Dynamics signature (components are float arrays or Intervals of shape ``(N,)``)::

    fn(state: list, action: list[np.ndarray], theta: list, w: list) -> list  # next state
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from safe_explore.boxes import Box
from safe_explore.interval import Interval
from safe_explore.models.base import BoundingModel

DynamicsFn = Callable[[Sequence[Any], Sequence[np.ndarray], Sequence[Any], Sequence[Any]],
                      Sequence[Any]]


class IntervalArithmeticModel(BoundingModel):
    """Bounding model from a dynamics function and parameter / disturbance boxes.

    Args:
        dynamics: the dynamics function (see module docstring).
        state_dim: ``n``.
        actions: ``(n_actions, m)`` action vectors.
        theta: box ``(p,)`` of admissible parameters ``Θ``.
        w: box ``(q,)`` of admissible disturbances ``W``.
        dt: time step (s), for metadata.
        name: label for reports.
    """

    def __init__(self, dynamics: DynamicsFn, state_dim: int, actions, theta: Box, w: Box,
                 dt: float, name: str = "interval-arithmetic") -> None:
        super().__init__(state_dim, actions, dt)
        if theta.batch_shape or w.batch_shape:
            raise ValueError("theta and w must be unbatched boxes")
        self.dynamics = dynamics
        self.theta = theta.read_only()
        self.w = w.read_only()
        self.name = name

    def step_inputs(self, lo, hi, u_lo, u_hi):
        """Natural inclusion under input boxes: an input component whose boxes are all
        degenerate is passed as floats (as a row of the action table), otherwise as an
        :class:`~safe_explore.interval.Interval`."""
        u_lo = np.asarray(u_lo, dtype=np.float64)
        u_hi = np.asarray(u_hi, dtype=np.float64)
        u = [u_lo[:, j] if np.array_equal(u_lo[:, j], u_hi[:, j])
             else Interval(u_lo[:, j], u_hi[:, j]) for j in range(u_lo.shape[1])]
        return self._apply(lo, hi, u)

    def step_arrays(self, lo, hi, action_idx):
        a = np.asarray(action_idx, dtype=np.int64)
        return self._apply(lo, hi, [self.actions[a, j] for j in range(self.actions.shape[1])])

    def _apply(self, lo, hi, u):
        state = [Interval(lo[:, i], hi[:, i]) for i in range(self.state_dim)]
        theta = self.theta.components()
        w = self.w.components()
        nxt = self.dynamics(state, u, theta, w)
        shape = (lo.shape[0],)
        out_lo = np.stack([np.broadcast_to(_lo(c), shape) for c in nxt], axis=-1)
        out_hi = np.stack([np.broadcast_to(_hi(c), shape) for c in nxt], axis=-1)
        return out_lo, out_hi

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(name=self.name, theta_lo=self.theta.lo.tolist(), theta_hi=self.theta.hi.tolist(),
                 w_lo=self.w.lo.tolist(), w_hi=self.w.hi.tolist())
        return d


def _lo(c):
    return c.lo if isinstance(c, Interval) else np.asarray(c, dtype=np.float64)


def _hi(c):
    return c.hi if isinstance(c, Interval) else np.asarray(c, dtype=np.float64)
