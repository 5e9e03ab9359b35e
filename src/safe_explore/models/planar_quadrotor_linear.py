"""A sound interval-linear model of one control period of the planar quadrotor near hover
(docs/planar_quadrotor.md, "A certified invariant set"; docs/methods.md §12).

State ``s = (x, ẋ, z, ż, θ, θ̇)`` (m, m/s, m, m/s, rad, rad/s); the model's input is the
*deviation* ``u = (u_c, u_d)`` of the normalised thrusts from a reference ``a_ref``
(normalised, both rotors): the executed input is ``a = a_ref + (u_c − u_d, u_c + u_d)``, so
``u_c`` is the collective and ``u_d`` the differential part. With ``σ₀ = t_max (1 + a_ref)``
(N), ``S = σ₀ + t_max u_c`` and ``T2 − T1 = t_max u_d``:

    ẍ = (S/m) sin θ + F_x/m,   z̈ = (S/m) cos θ − g + F_z/m,   θ̈ = α = G u_d,
    G = L t_max / (√2 I).

:func:`hover_interval_model` returns ``s' ∈ [A] s + [B] u + [c]`` (a
:class:`~safe_explore.models.linear.LinearIntervalModel`), sound for every true successor
under the premise that the state lies in the region ``R = {|θ| ≤ θ_R, |θ̇| ≤ ω_R}`` and
the input in ``|u_c| ≤ k_c, |u_d| ≤ k_d``, for every mass, inertia and wind force of the
declared bounds, for the env's RK4 plant:

1. ``θ, θ̇`` rows are exact up to the interval ``[G]``: ``θ(t) = θ + t θ̇ + t² α / 2``.
2. Over the period ``|θ(t)| ≤ Y = θ_R + Δ ω_R + Δ²/2 · G_max k_d`` (all of R). The
   velocity rows integrate ``(S/m) sin θ(t)``: ``sin y = y · c(y)`` with
   ``c ∈ [sin Y / Y, 1]``, so ``(S/m) sin θ(t) = (σ₀/m) θ(t) + e(t) θ(t)`` with
   ``|e| ≤ ρ = (σ₀/m_min)(1 − sin Y / Y) + t_max k_c / m_min`` (the mean-value term's
   radius, carried by ``[A]`` on ``θ, θ̇`` and by ``[c]`` for the ``α`` part). For ``z``:
   ``cos y = 1 − (1 − cos y)`` with ``0 ≤ 1 − cos y ≤ Y |y| / 2``: radius
   ``S_max Y / 2`` on ``θ, θ̇`` (``S_max = (σ₀ + t_max k_c)/m_min``).
3. The constant ``(σ₀/m − g)`` over the mass box, the wind ``|F_i| ≤ F_max`` (any function
   of time) and the env's RK4-vs-exact error
   (:func:`~safe_explore.models.planar_quadrotor_model.rk4_margins` with the bounds of R)
   plus :data:`~safe_explore.models.planar_quadrotor_model.PLANT_ROUNDING_MARGIN` go into
   ``[c]``; the positions integrate with the weight ``Δ − t``.
4. Every computed (non-exact) bound is widened outward by :data:`REL_PAD` relative (far
   above the rounding of the few float operations behind it); the exact coefficients
   ``1`` and ``Δ`` are kept exact.

``jacobian_radius=False`` / ``remainder=False`` drop item 2's radius / item 3's RK4 and
wind terms: the mutants the soundness tests must catch.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.planar_quadrotor_model import PLANT_ROUNDING_MARGIN, rk4_margins

__all__ = ["REL_PAD", "hover_interval_model", "hover_reference", "linear_image",
           "to_thrust_input"]


#: relative outward padding of every computed coefficient bound
REL_PAD = 1e-9


def _out(lo: float, hi: float) -> tuple[float, float]:
    return lo - abs(lo) * REL_PAD - 1e-300, hi + abs(hi) * REL_PAD + 1e-300


def hover_reference(mass: float, g: float, t_max: float) -> float:
    """The normalised thrust ``a_ref`` of both rotors that hovers the mass ``mass`` (kg):
    ``t_max (1 + a_ref) = m g``."""
    return mass * g / t_max - 1.0


def hover_interval_model(params: Any, theta_max: float, rate_max: float,
                         kappa: tuple[float, float], a_ref: float | None = None,
                         jacobian_radius: bool = True, remainder: bool = True
                         ) -> LinearIntervalModel:
    """``s' ∈ [A] s + [B] u + [c]`` over one period (module docstring).

    Args:
        params: :class:`~safe_explore.envs.planar_quadrotor_params.PlanarQuadrotorParams`
            (constants, declared bounds, RK4 sub-steps).
        theta_max: ``θ_R`` (rad) of the region R, ``0 < θ_R < π/2``.
        rate_max: ``ω_R`` (rad/s).
        kappa: ``(k_c, k_d)`` bounds of the input deviation (normalised units).
        a_ref: reference normalised thrust (default: nominal hover,
            :func:`hover_reference`).
        jacobian_radius: False drops the mean-value radius (a mutant for the tests).
        remainder: False drops the RK4 error and the wind (a mutant for the tests).

    Returns a ``LinearIntervalModel`` with input ``(u_c, u_d)`` and the 4 corner inputs
    of the kappa box as its action table.
    """
    p = params
    kc, kd = (float(k) for k in kappa)
    if not (0 < theta_max < math.pi / 2 and rate_max >= 0 and kc >= 0 and kd >= 0):
        raise ValueError(f"need 0 < theta_max < pi/2, rate_max >= 0, kappa >= 0; got "
                         f"{theta_max!r}, {rate_max!r}, {kappa!r}")
    ref = hover_reference(p.mass, p.g, p.t_max) if a_ref is None else float(a_ref)
    if abs(ref) + kc + kd > 1.0:
        raise ValueError(f"a_ref {ref:.4g} ± (k_c + k_d) leaves the thrust box [-1, 1]")
    d = float(p.dt)
    m_lo, m_hi = p.mass_bounds
    i_lo, i_hi = p.inertia_bounds
    t_max = float(p.t_max)
    sigma0 = t_max * (1.0 + ref)
    g_lo = p.arm * t_max / (math.sqrt(2.0) * i_hi)
    g_hi = p.arm * t_max / (math.sqrt(2.0) * i_lo)
    a_max = g_hi * kd
    y = theta_max + d * rate_max + 0.5 * d * d * a_max
    if y >= math.pi / 2:
        raise ValueError(f"the attitude bound over a period {y:.4g} reaches pi/2")
    sinc_lo = math.sin(y) / y * (1.0 - 1e-15)
    pm_lo, pm_hi = sigma0 / m_hi, sigma0 / m_lo
    rho = pm_hi * (1.0 - sinc_lo) + t_max * kc / m_lo
    s_max = (sigma0 + t_max * kc) / m_lo
    rz = s_max * y / 2.0
    if not jacobian_radius:
        rho = rz = 0.0
    f_max = p.wind_max / m_lo
    e_v = e_p = 0.0
    if remainder:
        ev, ep = rk4_margins(np.array([s_max]), np.array([rate_max]), np.array([a_max]), d,
                             p.substeps)
        e_v, e_p = float(ev[0]), float(ep[0])
    else:
        f_max = 0.0
    pad = PLANT_ROUNDING_MARGIN
    n = 6
    A_lo, A_hi = np.eye(n), np.eye(n)
    B_lo, B_hi = np.zeros((n, 2)), np.zeros((n, 2))
    c_lo, c_hi = np.zeros(n), np.zeros(n)

    def put(M_lo, M_hi, i, j, lo, hi):
        M_lo[i, j], M_hi[i, j] = _out(lo, hi)

    # exact kinematic couplings
    for i, j in ((0, 1), (2, 3), (4, 5)):
        A_lo[i, j] = A_hi[i, j] = d
    # (S/m) sin θ(t): weights 1 (velocity, row 1) and Δ − t (position, row 0)
    w1 = (d, d * d / 2, d ** 3 / 6)         # ∫ 1, t, t²/2
    w0 = (d * d / 2, d ** 3 / 6, d ** 4 / 24)  # ∫ (Δ − t) · (1, t, t²/2)
    for row, w in ((1, w1), (0, w0)):
        put(A_lo, A_hi, row, 4, (pm_lo - rho) * w[0], (pm_hi + rho) * w[0])
        put(A_lo, A_hi, row, 5, (pm_lo - rho) * w[1], (pm_hi + rho) * w[1])
        put(B_lo, B_hi, row, 1, pm_lo * g_lo * w[2], pm_hi * g_hi * w[2])
        e = e_v if row == 1 else e_p
        r = rho * w[2] * a_max + f_max * w[0] + e + pad
        c_lo[row], c_hi[row] = _out(-r, r)
    # (S/m) cos θ(t) − g: rows 3 (velocity) and 2 (position)
    for row, w in ((3, w1), (2, w0)):
        put(A_lo, A_hi, row, 4, -rz * w[0], rz * w[0])
        put(A_lo, A_hi, row, 5, -rz * w[1], rz * w[1])
        put(B_lo, B_hi, row, 0, t_max / m_hi * w[0], t_max / m_lo * w[0])
        e = e_v if row == 3 else e_p
        r = f_max * w[0] + e + pad
        c_lo[row], c_hi[row] = _out((pm_lo - p.g) * w[0] - r - rz * w[2] * a_max,
                                    (pm_hi - p.g) * w[0] + r)
    # attitude: exact up to [G]
    put(B_lo, B_hi, 4, 1, g_lo * d * d / 2, g_hi * d * d / 2)
    put(B_lo, B_hi, 5, 1, g_lo * d, g_hi * d)
    for row in (4, 5):
        c_lo[row], c_hi[row] = _out(-pad, pad)
    corners = np.array([[-kc, -kd], [-kc, kd], [kc, -kd], [kc, kd]], dtype=np.float64)
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, corners, d)


def to_thrust_input(u: np.ndarray, a_ref: float) -> np.ndarray:
    """Normalised thrusts ``a`` ``(..., 2)`` of model inputs ``u = (u_c, u_d)`` ``(..., 2)``:
    ``a = a_ref + (u_c − u_d, u_c + u_d)``."""
    u = np.asarray(u, dtype=np.float64)
    return a_ref + np.stack([u[..., 0] - u[..., 1], u[..., 0] + u[..., 1]], axis=-1)


def linear_image(model: LinearIntervalModel, states: np.ndarray, inputs: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(N, n)`` of ``[A] s + [B] u + [c]`` for point states ``(N, n)`` and point
    inputs ``(N, m)`` (midpoint-radius, widened by :data:`REL_PAD` relative: for the
    soundness tests, not for certificates)."""
    s = np.asarray(states, dtype=np.float64)
    u = np.asarray(inputs, dtype=np.float64)
    am, ar = 0.5 * (model.A_lo + model.A_hi), 0.5 * (model.A_hi - model.A_lo)
    bm, br = 0.5 * (model.B_lo + model.B_hi), 0.5 * (model.B_hi - model.B_lo)
    cm, cr = 0.5 * (model.c_lo + model.c_hi), 0.5 * (model.c_hi - model.c_lo)
    mid = s @ am.T + u @ bm.T + cm
    rad = np.abs(s) @ ar.T + np.abs(u) @ br.T + cr
    rad = rad + (np.abs(s) @ np.abs(am).T + np.abs(u) @ np.abs(bm).T + np.abs(cm)) * REL_PAD
    return mid - rad, mid + rad

