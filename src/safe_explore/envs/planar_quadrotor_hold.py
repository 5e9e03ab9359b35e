"""The planar quadrotor's hover hold law for the ``certified-invariant`` filter
(docs/planar_quadrotor.md, "A certified invariant set").

:func:`hover_hold_law` returns the a-priori law and the interval-linear model
(:func:`~safe_explore.models.planar_quadrotor_linear.hover_interval_model`) its certificate
is built on; :meth:`~safe_explore.envs.planar_quadrotor.PlanarQuadrotorEnv.safety_spec`
declares both (``hold_law``, ``hold_model``) on the continuous figure-8.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm
from scipy.signal import place_poles

from safe_explore.envs.planar_quadrotor_params import PlanarQuadrotorParams
from safe_explore.models.hold_law import HoldLaw
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.planar_quadrotor_linear import hover_interval_model, hover_reference

__all__ = ["HOLD_X", "HOLD_Z", "HOVER_KAPPA", "HOVER_POLES_X", "HOVER_POLES_Z", "hover_gain",
           "hover_hold_law"]

#: continuous-time poles (1/s) of the hover law: the collective on ``(z, ż)``, the
#: differential on ``(x, ẋ, θ, θ̇)``; real (the synthesis bounds slow real modes by
#: eigen-rows), the attitude pair faster than the position pair. Chosen among a 2 × 3 × 3
#: grid of (collective poles, differential poles, kappa), with the hold box
#: ``[-1, 1] × [0.5, 1.5]``, by the share of the env's starts (tuning seed 9000, 5000
#: draws) the checked certificate covers (70 %; 9 of the 18 choices synthesise no
#: certificate); no test seed was used (docs/planar_quadrotor.md, "A certified invariant
#: set").
HOVER_POLES_Z: tuple[float, float] = (-2.0, -3.0)
HOVER_POLES_X: tuple[float, float, float, float] = (-1.5, -2.0, -6.0, -9.0)
#: ``(k_c, k_d)``: bounds of the law's collective and differential input (normalised)
HOVER_KAPPA: tuple[float, float] = (0.2, 0.03)
#: the hold box: ``x`` over the env's start range; ``z`` the widest range symmetric about
#: the reference's centre ``z = 1`` among ``±0.5, ±0.7, ±0.8`` that synthesises (``±0.8``
#: leaves the position box), on tuning seed 9000: 87 % of the starts covered (``±0.5``:
#: 70 %)
HOLD_X: tuple[float, float] = (-1.0, 1.0)
HOLD_Z: tuple[float, float] = (0.3, 1.7)

def _nominal_discrete(params: PlanarQuadrotorParams) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation ``(A (6, 6), B (6, 2))`` of the hover linearisation at the
    nominal mass and inertia, input ``(u_c, u_d)``."""
    p = params
    G = p.arm * p.t_max / (math.sqrt(2.0) * p.inertia)
    Ac = np.zeros((6, 6))
    Ac[0, 1] = Ac[2, 3] = Ac[4, 5] = 1.0
    Ac[1, 4] = p.g
    Bc = np.zeros((6, 2))
    Bc[3, 0] = p.t_max / p.mass
    Bc[5, 1] = G
    Mx = np.zeros((8, 8))
    Mx[:6, :6] = Ac * p.dt
    Mx[:6, 6:] = Bc * p.dt
    E = expm(Mx)
    return E[:6, :6], E[:6, 6:]


def hover_gain(params: PlanarQuadrotorParams, poles_z: tuple[float, ...] = HOVER_POLES_Z,
               poles_x: tuple[float, ...] = HOVER_POLES_X) -> np.ndarray:
    """``K`` ``(2, 6)``: pole placement on the nominal discretised hover model, the
    collective ``u_c`` on ``(z, ż)`` with the poles ``exp(poles_z Δ)``, the differential
    ``u_d`` on ``(x, ẋ, θ, θ̇)`` with ``exp(poles_x Δ)`` (the two chains are decoupled at
    hover)."""
    A, B = _nominal_discrete(params)
    iz, ix = [2, 3], [0, 1, 4, 5]
    dt = params.dt
    kz = place_poles(A[np.ix_(iz, iz)], B[iz][:, [0]], np.exp(np.asarray(poles_z) * dt))
    kx = place_poles(A[np.ix_(ix, ix)], B[ix][:, [1]], np.exp(np.asarray(poles_x) * dt))
    K = np.zeros((2, 6))
    K[0, iz] = kz.gain_matrix[0]
    K[1, ix] = kx.gain_matrix[0]
    return K


def hover_hold_law(params: PlanarQuadrotorParams) -> tuple[HoldLaw, LinearIntervalModel]:
    """The planar quadrotor's hover hold law and the interval-linear model its certificate
    is built on (docs/planar_quadrotor.md, "A certified invariant set").

    The law ``a = a_ref + (u_c − u_d, u_c + u_d)``, ``u = −K (s − E h₀)`` (:func:`hover_gain`)
    over the hold box ``h₀ = (x₀, z₀) ∈ HOLD_X × HOLD_Z``; ``|u_c| ≤ k_c``, ``|u_d| ≤ k_d``
    (:data:`HOVER_KAPPA`); safe box: the figure-8's constraint box (so the certified set
    meets every constraint); the model: :func:`hover_interval_model` on the region
    ``|θ| ≤ θ_max``, ``|θ̇| ≤ θ̇_max`` of that box.
    """
    p = params
    lo = np.asarray(p.constraint_lo, dtype=np.float64)
    hi = np.asarray(p.constraint_hi, dtype=np.float64)
    theta_max = float(min(-lo[4], hi[4]))
    rate_max = float(min(-lo[5], hi[5]))
    model = hover_interval_model(p, theta_max, rate_max, HOVER_KAPPA)
    ref = hover_reference(p.mass, p.g, p.t_max)
    law = HoldLaw(hover_gain(p), tuple(range(6)), (0, 2), (HOLD_X, HOLD_Z), lo, hi,
                  np.asarray(HOVER_KAPPA), quantised=False, offset=np.full(2, ref),
                  input_map=np.array([[1.0, -1.0], [1.0, 1.0]]))
    return law, model
