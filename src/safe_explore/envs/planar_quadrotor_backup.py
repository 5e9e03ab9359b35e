"""A brake-and-level backup controller of ``safe_explore/PlanarQuadrotor-v0`` on its action
table (``SafetySpec.backup_controller``; docs/planar_quadrotor.md, "This library's filters").

The law (:class:`PlanarQuadrotorBrake`) is backup-CBF's brake-and-level controller
(:mod:`safe_explore.filters.baselines.backup_cbf`, gains chosen a priori there, not tuned
here) quantised to the rows of the action table: a velocity PD through the attitude,

    θ_d = clip(atan(−k_v ẋ / g), ±θ_max),   T_sum = m (g − k_vz ż) / max(cos θ, 0.5),
    θ̈_d = −k_θ (θ − θ_d) − k_ω θ̇,

then the row whose collective ``T1 + T2`` (N) and angular acceleration ``L (T2 − T1) /
(√2 I_yy)`` (rad/s²) are nearest to ``(T_sum, θ̈_d)``, each error in units of the table's
own step on that axis (nominal ``m, I_yy``: the midpoints of the declared intervals). A
brake tilts against the velocity, then levels: a closed-loop manoeuvre that constant or
random piecewise-constant row sequences rarely are.

:meth:`PlanarQuadrotorBrake.rollout_rows` gives the rows the law produces along its own
nominal closed loop (no wind, RK4 with 2 sub-steps a period), compiled, for a batch of
start states: SHERPA seeds a backup candidate with it
(:mod:`safe_explore.filters.sherpa.backups`) and validates it with the sound box test like
every other candidate — nothing here is trusted unverified.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safe_explore.envs.planar_quadrotor_params import PlanarQuadrotorParams
from safe_explore.filters.baselines.backup_cbf import brake_targets, nominal_period

__all__ = ["BRAKE_GAINS", "PlanarQuadrotorBrake"]

#: the law's gains ``k_v``, ``k_vz`` (1/s), ``k_θ`` (1/s²), ``k_ω`` (1/s) and tilt limit
#: ``θ_max`` (rad): backup-CBF's a-priori defaults (``BackupCbfConfig``), not tuned here
BRAKE_GAINS: tuple[float, float, float, float, float] = (2.0, 3.0, 100.0, 20.0, 0.15)


@nb.njit(cache=True)
def _brake_row(s, m, g, sums, alphas, sum_step, alpha_step, kv, kvz, kth, kom, th_max):
    """Row index of the quantised law at state ``s`` (6,) (module docstring)."""
    th_d, t_sum = brake_targets(s, m, g, kv, kvz, th_max)
    a_d = -kth * (s[4] - th_d) - kom * s[5]
    return _nearest_row(t_sum, a_d, sums, alphas, sum_step, alpha_step)


@nb.njit(cache=True)
def _nearest_row(t_sum, a_d, sums, alphas, sum_step, alpha_step):
    """The row nearest to the collective ``t_sum`` (N) and angular acceleration ``a_d``
    (rad/s²), each error in units of the table's step on that axis."""
    best, best_c = 0, np.inf
    for r in range(sums.shape[0]):
        e1 = (sums[r] - t_sum) / sum_step
        e2 = (alphas[r] - a_d) / alpha_step
        c = e1 * e1 + e2 * e2
        if c < best_c:
            best, best_c = r, c
    return best


@nb.njit(cache=True)
def _rollout_rows(s0, horizon, dt, m, g, sums, alphas, sum_step, alpha_step, kv, kvz, kth,
                  kom, th_max, out):
    """``out[i, j]``: the law's row at the ``j``-th state of its nominal closed loop from
    ``s0[i]`` (RK4, 2 sub-steps a period, no wind)."""
    k = np.empty((4, 6))
    y = np.empty(6)
    for i in range(s0.shape[0]):
        s = s0[i].copy()
        for t in range(horizon):
            r = _brake_row(s, m, g, sums, alphas, sum_step, alpha_step, kv, kvz, kth, kom,
                           th_max)
            out[i, t] = r
            nominal_period(s, sums[r] / m, alphas[r], g, dt, k, y)


def _axis_step(values: np.ndarray) -> float:
    """Smallest positive gap between the distinct values of one axis of the table (1.0 if
    the axis has a single value)."""
    u = np.unique(np.round(values, 12))
    gaps = np.diff(u)
    return float(gaps.min()) if gaps.size else 1.0


class PlanarQuadrotorBrake:
    """Brake-and-level law ``state (6,) -> row of the action table`` (module docstring).

    Args:
        params: the task's :class:`PlanarQuadrotorParams` (its action table, nominal
            midpoints of the declared mass and inertia, gravity, arm, ``t_max``, ``dt``).
        gains: ``(k_v, k_vz, k_θ, k_ω, θ_max)`` (default :data:`BRAKE_GAINS`).
        actions: the rows ``(A, 2)`` (normalised) the law picks from: default
            ``params.actions`` (the 9-row table); the continuous env's ``"full"`` backup
            table (:attr:`PlanarQuadrotorParams.full_actions`) gives it the collective
            range ``0 .. 2 T_hover``.
    """

    def __init__(self, params: PlanarQuadrotorParams,
                 gains: tuple[float, float, float, float, float] = BRAKE_GAINS,
                 actions: np.ndarray | None = None) -> None:
        g = tuple(float(v) for v in gains)
        if len(g) != 5 or not all(np.isfinite(v) and v > 0 for v in g):
            raise ValueError(f"gains must be 5 positive numbers (k_v, k_vz, k_theta, "
                             f"k_omega, theta_max), got {gains!r}")
        p = params
        rows = p.actions if actions is None else np.asarray(actions, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != 2 or not rows.shape[0] or \
                not np.isfinite(rows).all() or (np.abs(rows) > 1.0).any():
            raise ValueError(f"actions must be (A, 2) finite normalised thrust pairs in "
                             f"[-1, 1], got shape {rows.shape}")
        self.params = p
        self.gains = g
        #: the rows the law picks from (normalised thrust pairs)
        self.actions = rows
        self.mass = 0.5 * (p.mass_bounds[0] + p.mass_bounds[1])
        inertia = 0.5 * (p.inertia_bounds[0] + p.inertia_bounds[1])
        thrust = p.thrust(rows)  # (A, 2) N
        #: per row: collective T1 + T2 (N) and nominal angular acceleration (rad/s²)
        self.sums = np.ascontiguousarray(thrust.sum(axis=1))
        self.alphas = np.ascontiguousarray(p.arm * (thrust[:, 1] - thrust[:, 0])
                                           / (math.sqrt(2.0) * inertia))
        #: nominal angular acceleration (rad/s²) per unit of ``a2 − a1`` (normalised)
        self._alpha_per_input = p.arm * p.t_max / (2.0 * math.sqrt(2.0) * inertia)
        self._args = (self.mass, p.g, self.sums, self.alphas, _axis_step(self.sums),
                      _axis_step(self.alphas), *g)

    @property
    def n_actions(self) -> int:
        """Rows of the action table the law picks from."""
        return int(self.sums.size)

    def __call__(self, state: np.ndarray) -> int:
        """The row (an index of :attr:`actions`) at ``state`` ``(x, ẋ, z, ż, θ, θ̇)``."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (6,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (6,) array (x, ẋ, z, ż, θ, θ̇), got {s}")
        return int(_brake_row(s, *self._args))

    def input(self, state: np.ndarray) -> np.ndarray:
        """The unquantised law at ``state`` (6,): the normalised thrust pair ``(2,)`` whose
        collective and nominal angular acceleration are the law's targets, clipped onto
        ``[-1, 1]²`` (backup-CBF's ``π_b`` with this law's nominal ``m, I_yy``)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (6,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite (6,) array (x, ẋ, z, ż, θ, θ̇), got {s}")
        kv, kvz, kth, kom, th_max = self.gains
        th_d, t_sum = brake_targets(s, self.mass, self.params.g, kv, kvz, th_max)
        a_d = -kth * (s[4] - th_d) - kom * s[5]
        sigma = t_sum / self.params.t_max - 1.0
        d = a_d / self._alpha_per_input
        return np.clip(np.array([sigma - 0.5 * d, sigma + 0.5 * d]), -1.0, 1.0)

    def rollout_rows(self, states: np.ndarray, horizon: int) -> np.ndarray:
        """Rows ``(K, horizon)`` the law produces along its nominal closed loop from each
        of ``states`` ``(K, 6)`` (or one ``(6,)``): column ``j`` is the law at the
        ``j``-th predicted state (column 0 at the start)."""
        s0 = np.ascontiguousarray(states, dtype=np.float64).reshape(-1, 6)
        if not np.isfinite(s0).all():
            raise ValueError("states must be finite")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon!r}")
        out = np.empty((s0.shape[0], int(horizon)), dtype=np.int64)
        _rollout_rows(s0, int(horizon), float(self.params.dt), *self._args, out)
        return out
