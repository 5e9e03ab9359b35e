"""A-priori altitude-tracking controller for the F-16 task (LQR on the nominal model).

Not part of the safety machinery: it is the "good pilot" used to generate identification
data on the JSBSim plant (:mod:`~.f16_identification`) and a candidate for the
``fixed-backup`` baseline (a level-off law needs exactly this kind of a-priori design
knowledge, which SHERPA does not). The gain is a discrete LQR on the nominal (``θ = 1``)
ZOH model with state ``y = (e, Δα, ΔV, Δθ, q, Δδe)`` and input the elevator rate; the
continuous command ``-K y`` is quantised to the nearest rate of the action set.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from safe_explore.envs.f16_model import ALPHA, DE, ERR, THETA, F16Params, Q, V, discrete_matrices

_Y = (ERR, ALPHA, V, THETA, Q, DE)


class F16TrackingController:
    """``action(obs) -> action index``: quantised LQR tracking of the altitude command.

    Args:
        params: task parameters (dt, action set).
        weights: diagonal state weights on ``(e ft, Δα deg, ΔV ft/s, Δθ deg, q deg/s,
            Δδe deg)``; ``rate_weight``: weight on the rate command (deg/s)².
        error_clip_ft: the error fed to the gain is clipped to ±this (limits the climb
            demanded by large steps).
    """

    def __init__(self, params: F16Params | None = None,
                 weights: tuple[float, ...] = (1 / 60.0**2, 1 / 2.0**2, 1 / 100.0**2,
                                               1 / 10.0**2, 1 / 10.0**2, 1 / 10.0**2),
                 rate_weight: float = 1 / 30.0**2, error_clip_ft: float = 150.0) -> None:
        self.params = p = params or F16Params()
        if len(weights) != 6 or min(weights) < 0 or rate_weight <= 0:
            raise ValueError("need 6 non-negative state weights and a positive rate weight")
        phi, gr, _ = discrete_matrices(np.ones(5), p.dt)
        A = phi[0]  # the h column (density gradient, ~1e-7) acts on e: negligible bias
        B = gr[0][:, None]
        Qm = np.diag(weights)
        R = np.array([[rate_weight]])
        P = solve_discrete_are(A, B, Qm, R)
        self.K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)[0]
        self.rates = p.actions[:, 0]
        self.error_clip_ft = float(error_clip_ft)

    def rate(self, obs: np.ndarray) -> float:
        """Unquantised rate command (deg/s) for a 7-D observation."""
        y = np.asarray(obs, dtype=np.float64)[list(_Y)].copy()
        y[0] = np.clip(y[0], -self.error_clip_ft, self.error_clip_ft)
        return float(-self.K @ y)

    def action(self, obs: np.ndarray) -> int:
        """Index of the action-set rate nearest to the LQR command."""
        return int(np.argmin(np.abs(self.rates - self.rate(obs))))
