"""Velocity setpoints for the planar quadrotor: the law and an interval-linear model of the
closed loop over one agent period (docs/planar_quadrotor.md, "Velocity setpoints").

**The law** (:class:`VelocitySetpointLaw`). The agent holds a velocity setpoint
``(vx_ref, vz_ref)`` (m/s; normalised ``u ∈ [-1, 1]²``, ``vx_ref = vx_max u_0``, ``vz_ref =
vz_max u_1``) over ``k`` control periods ``Δ``. At the start of each control period the
law reads the exact state and closes the velocity loops inside the attitude law of
:class:`~safe_explore.models.planar_quadrotor_setpoint.SetpointLaw`:

    θ_ref = clip(kv (vx_ref − ẋ), ±θ_c),     a_z = clip(kvz (vz_ref − ż), ±a_c)

then ``T1 + T2 = m_nom (g + a_z)/cos θ``, ``T2 − T1 = √2 I_nom (kθ (θ_ref − θ) − kω θ̇)/L``.

**The model** (:class:`VelocityLinearModel`). In the *valid region* (a start state of a
control period with ``|θ| ≤ θ_max``, ``|θ̇| ≤ ω_max``, ``|ẋ| ≤ θ_c/kv − vx_max``, ``|ż| ≤
a_c/kvz − vz_max``) no clip acts for any setpoint and, over the period (thrusts held),

    θ̈ = α = a (kθ (θ_ref − θ) − kω θ̇)                 (a = I_nom/I_yy, constant)
    ẍ = K sin θ(t) + F_x/m,   K = ρ (g + a_z)/cos θ_0   (ρ = m_nom/m; K constant per period)
    z̈ = ρ r(t) (g + a_z) − g + F_z/m,   r = cos θ(t)/cos θ_0

With ``sin θ = θ − e``, ``|e| ≤ θ_B³/6`` (``θ_B`` bounds ``|θ|`` over the period and the RK4
stages), the chain ``x ← ẋ ← θ ← θ̇ ← α`` is linear and nilpotent (``F⁵ = 0``), so the
plant's RK4 integrates its linear part *exactly*: per period

    θ' = θ + Δ θ̇ + Δ²/2 α,   θ̇' = θ̇ + Δ α
    ẋ' = ẋ + K (Δ θ + Δ²/2 θ̇ + Δ³/6 α) + Δ f_x ± E Δ
    x' = x + Δ ẋ + K (Δ²/2 θ + Δ³/6 θ̇ + Δ⁴/24 α) + Δ²/2 f_x ± E (Δ²/2 + h Δ)
    ż' = ż + Δ [q] a_z + Δ ([q] − 1) g + Δ f_z,   z' = z + Δ ż + Δ²/2 (same terms)

with ``E = K_hi θ_B³/6``, ``h`` the RK4 step, ``[q] ⊇ ρ r`` (the RK4 stage accelerations are
combined with positive weights summing to ``Δ`` for ``ż`` and ``Δ²/2`` for ``z``), ``K ∈
[ρ_lo (g − a_c), ρ_hi (g + a_c)/cos θ_max]``, ``a``, ``ρ`` in their declared intervals, ``f``
within ``±F_max/m_lo``, plus the plant's float64 rounding (``PLANT_ROUNDING_MARGIN``).
As an affine map of ``y = (s, u, 1)`` each period is a 9×9 interval matrix; the ``k``
periods are composed as outward-rounded interval matrix products (sound for any
per-period realisation of ``K``, ``q``, the disturbance), on each piece of an
``n_a × n_rho`` split of ``[a] × [ρ]`` (constant per episode), hulled.

Invariant: for a start state ``s`` and setpoint ``u``, if the state at the start of each of
the ``k`` periods lies in the valid region, then the state after ``j`` periods lies in
``[A_j] s + [B_j] u + [c_j]`` (:meth:`VelocityLinearModel.period_model` ``(j)``) for the
plant (RK4 at ``physics_dt``, any ``m``, ``I_yy`` and wind in the declared bounds).
:meth:`VelocityLinearModel.valid_boxes` checks the premise for boxes (every period-start
box inside the valid region, by the same maps, by induction on ``j``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safe_explore.interval import Interval, widen
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.planar_quadrotor_model import PLANT_ROUNDING_MARGIN
from safe_explore.models.planar_quadrotor_setpoint import SetpointLaw

__all__ = ["VelocityLinearModel", "VelocitySetpointLaw", "interval_matmul"]

#: indices of ``y = (x, ẋ, z, ż, θ, θ̇, u0, u1, 1)``
_X, _VX, _Z, _VZ, _TH, _W, _U0, _U1, _ONE = range(9)
#: horizontal and vertical sub-systems (state components, input component)
HORIZONTAL = ((0, 1, 4, 5), 0)
VERTICAL = ((2, 3), 1)


@dataclass(frozen=True)
class VelocitySetpointLaw:
    """The velocity loops around the attitude law (module docstring), SI units.

    Args:
        attitude: the inner :class:`SetpointLaw` (its ``theta_ref_max`` is the clip ``θ_c``
            of ``θ_ref`` (rad), its ``a_z_max`` the clip ``a_c`` of ``a_z`` (m/s²)).
        k_vx: ``kv`` (rad per m/s).
        k_vz: ``kvz`` (1/s).
        vx_max: ``|vx_ref|`` bound (m/s) of the normalised setpoint.
        vz_max: ``|vz_ref|`` bound (m/s).
    Inadmissible values raise ``ValueError`` naming the field.
    """

    attitude: SetpointLaw
    k_vx: float = 0.1
    k_vz: float = 4.0
    vx_max: float = 0.3
    vz_max: float = 0.5
    kind: str = field(default="velocity", init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.attitude, SetpointLaw):
            raise ValueError(f"VelocitySetpointLaw.attitude must be a SetpointLaw, got "
                             f"{type(self.attitude).__name__}")
        for name in ("k_vx", "k_vz", "vx_max", "vz_max"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"VelocitySetpointLaw.{name} = {v!r} must be finite and > 0")
        if self.vx_ok <= 0 or self.vz_ok <= 0:
            raise ValueError(f"VelocitySetpointLaw: the clips leave no unclipped velocity "
                             f"range (|ẋ| <= {self.vx_ok:.3g}, |ż| <= {self.vz_ok:.3g}); raise "
                             "theta_ref_max / a_z_max or lower the gains or setpoint bounds")

    @property
    def vx_ok(self) -> float:
        """``|ẋ|`` (m/s) below which no setpoint clips ``θ_ref``: ``θ_c/kv − vx_max``."""
        return self.attitude.theta_ref_max / self.k_vx - self.vx_max

    @property
    def vz_ok(self) -> float:
        """``|ż|`` (m/s) below which no setpoint clips ``a_z``: ``a_c/kvz − vz_max``."""
        return self.attitude.a_z_max / self.k_vz - self.vz_max

    def setpoint(self, u: np.ndarray) -> np.ndarray:
        """Physical velocity setpoints ``(..., 2)`` (m/s) of normalised ones."""
        return np.asarray(u, dtype=np.float64) * np.array([self.vx_max, self.vz_max])

    def attitude_setpoints(self, states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """The clipped ``(θ_ref, a_z)`` ``(N, 2)`` at exact states ``(N, 6)`` under
        physical velocity setpoints ``(N, 2)``."""
        s = np.asarray(states, dtype=np.float64)
        r = np.asarray(setpoints, dtype=np.float64)
        at = self.attitude
        th = np.clip(self.k_vx * (r[:, 0] - s[:, 1]), -at.theta_ref_max, at.theta_ref_max)
        az = np.clip(self.k_vz * (r[:, 1] - s[:, 3]), -at.a_z_max, at.a_z_max)
        return np.stack([th, az], axis=-1)

    def thrusts(self, states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """The clipped rotor thrusts ``(N, 2)`` (N) of the law at exact states ``(N, 6)``
        under physical velocity setpoints ``(N, 2)``."""
        return self.attitude.thrusts(states, self.attitude_setpoints(states, setpoints))

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable gains and bounds."""
        return {"kind": "velocity", "attitude": self.attitude.describe(),
                **{k: float(getattr(self, k)) for k in ("k_vx", "k_vz", "vx_max", "vz_max")}}


def _iv(lo: float, hi: float) -> Interval:
    a, b = widen(np.array(min(lo, hi), dtype=np.float64), np.array(max(lo, hi),
                                                                   dtype=np.float64))
    return Interval(a, b)


def interval_matmul(a: Interval, b: Interval) -> Interval:
    """Outward-rounded ``[a] [b]`` of interval matrices ``(n, m)``, ``(m, p)`` (each entry
    of the result contains ``Σ_k a_ik b_kj`` for every realisation)."""
    m = a.lo.shape[1]
    acc = Interval(a.lo[:, :1], a.hi[:, :1]) * Interval(b.lo[:1], b.hi[:1])
    for k in range(1, m):
        acc = acc + Interval(a.lo[:, k:k + 1], a.hi[:, k:k + 1]) * Interval(b.lo[k:k + 1],
                                                                           b.hi[k:k + 1])
    return acc


class VelocityLinearModel:
    """The closed loop of :class:`VelocitySetpointLaw` over ``k`` control periods as
    interval-linear maps (module docstring), and the premise check.

    Args:
        law: the velocity law.
        dt: the control period ``Δ`` (s).
        physics_dt: the plant's RK4 step ``h`` (s).
        mass_bounds: the declared ``m`` interval (kg).
        inertia_bounds: the declared ``I_yy`` interval (kg m²).
        wind_max: ``|F_i|`` bound (N).
        periods: ``k >= 1``.
        theta_max: ``|θ|`` bound (rad) of the valid region (default 0.2, the figure-8's).
        omega_max: ``|θ̇|`` bound (rad/s) of the valid region (default 1).
        n_a: pieces of ``[a]`` (>= 1).
        n_rho: pieces of ``[ρ]`` (>= 1).
        nominal: mutants only: ``K``, ``q`` and ``a`` at their nominal values, no
            disturbance (unsound; the soundness tests must catch it).
    """

    def __init__(self, law: VelocitySetpointLaw, dt: float, physics_dt: float,
                 mass_bounds: tuple[float, float], inertia_bounds: tuple[float, float],
                 wind_max: float, periods: int = 5, theta_max: float = 0.2,
                 omega_max: float = 1.0, n_a: int = 8, n_rho: int = 2,
                 nominal: bool = False) -> None:
        if not isinstance(law, VelocitySetpointLaw):
            raise ValueError(f"law must be a VelocitySetpointLaw, got {type(law).__name__}")
        for name, v in (("periods", periods), ("n_a", n_a), ("n_rho", n_rho)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (0 < physics_dt <= dt):
            raise ValueError(f"need 0 < physics_dt <= dt, got {physics_dt}, {dt}")
        if not (0 < theta_max < 0.5 and omega_max > 0):
            raise ValueError(f"theta_max must be in (0, 0.5) rad and omega_max > 0, got "
                             f"{theta_max}, {omega_max}")
        at = law.attitude
        self.law, self.dt, self.h, self.periods = law, float(dt), float(physics_dt), int(periods)
        self.theta_max, self.omega_max = float(theta_max), float(omega_max)
        self.nominal = bool(nominal)
        m_lo, m_hi = float(mass_bounds[0]), float(mass_bounds[1])
        i_lo, i_hi = float(inertia_bounds[0]), float(inertia_bounds[1])
        self.a_bounds = (float(np.nextafter(at.inertia_nom / i_hi, -np.inf)),
                         float(np.nextafter(at.inertia_nom / i_lo, np.inf)))
        self.rho_bounds = (float(np.nextafter(at.mass_nom / m_hi, -np.inf)),
                           float(np.nextafter(at.mass_nom / m_lo, np.inf)))
        self.f_max = float(np.nextafter(wind_max / m_lo, np.inf))
        d, g = self.dt, at.g
        # within-period bounds (start state in the valid region)
        alpha_max = self.a_bounds[1] * (at.k_theta * (at.theta_ref_max + theta_max)
                                        + at.k_omega * omega_max)
        self.delta_b = (omega_max + alpha_max * d) * (d + self.h) * (1 + 1e-9)
        self.theta_b = theta_max + self.delta_b
        if self.theta_b >= 0.5:
            raise ValueError(f"the within-period attitude bound {self.theta_b:.3g} rad is too "
                             "large for this model (lower the gains or omega_max)")
        # thrusts never clipped in the valid region
        acc_cmd = at.k_theta * (at.theta_ref_max + theta_max) + at.k_omega * omega_max
        tot_hi = at.mass_nom * (g + at.a_z_max) / math.cos(theta_max)
        tot_lo = at.mass_nom * (g - at.a_z_max)
        diff = at.diff_gain * acc_cmd
        if tot_lo - diff < 0 or tot_hi + diff > 2 * at.t_max or math.cos(theta_max) < at.cos_min:
            raise ValueError(f"the law may clip a thrust in the valid region (collective "
                             f"{tot_lo:.3g}..{tot_hi:.3g} N, differential ±{diff:.3g} N, t_max "
                             f"{at.t_max:.3g} N): lower the gains, a_z_max or theta_max")
        self.valid_lo = np.array([-np.inf, -law.vx_ok, -np.inf, -law.vz_ok, -theta_max,
                                  -omega_max])
        self.valid_hi = -self.valid_lo
        a_e = np.linspace(*self.a_bounds, int(n_a) + 1)
        r_e = np.linspace(*self.rho_bounds, int(n_rho) + 1)
        pieces = [(a_e[i], a_e[i + 1], r_e[j], r_e[j + 1]) for i in range(int(n_a))
                  for j in range(int(n_rho))]
        if self.nominal:
            pieces = [(1.0, 1.0, 1.0, 1.0)]
        # composed maps per piece, hulled: phi[j] (9, 9) for j = 0..k
        lo = np.full((self.periods + 1, 9, 9), np.inf)
        hi = np.full((self.periods + 1, 9, 9), -np.inf)
        for pc in pieces:
            step = self._period_matrix(*pc)
            # structural zeros (the horizontal and vertical blocks do not couple, inputs act
            # on their own block): exactly zero in every realisation, so kept at 0 instead
            # of the ±1e-300 that outward rounding of 0 · x leaves
            # (the symbolic zeros of one period are exactly those below 1e-200: its true
            # coefficients are >= 1e-12 in magnitude)
            mask = np.maximum(np.abs(step.lo), np.abs(step.hi)) > 1e-200
            struct = np.eye(9, dtype=bool)
            cur = Interval(np.eye(9), np.eye(9))
            for j in range(self.periods + 1):
                lo[j] = np.minimum(lo[j], np.where(struct, cur.lo, 0.0))
                hi[j] = np.maximum(hi[j], np.where(struct, cur.hi, 0.0))
                cur = interval_matmul(step, cur)
                struct = (mask.astype(np.int64) @ struct.astype(np.int64)) > 0
        self.phi_lo, self.phi_hi = lo, hi

    def _period_matrix(self, a0: float, a1: float, r0: float, r1: float) -> Interval:
        """One control period as a 9×9 interval matrix of ``y = (s, u, 1)`` on the piece
        ``a ∈ [a0, a1]``, ``ρ ∈ [r0, r1]`` (module docstring)."""
        law, at, d, h = self.law, self.law.attitude, self.dt, self.h
        g = at.g
        z = np.zeros(9)
        a = _iv(a0, a1)
        rho = _iv(r0, r1)
        if self.nominal:
            kk = _iv(g, g)
            q = _iv(1.0, 1.0)
        else:
            kk = rho * _iv(g - at.a_z_max, (g + at.a_z_max) / math.cos(self.theta_max)
                           * (1 + 1e-12))
            sd = math.sin(self.delta_b)
            tn = math.tan(self.theta_max) * (1 + 1e-12)
            q = rho * _iv(math.cos(self.delta_b) - tn * sd - 1e-12, 1 + tn * sd + 1e-12)
        # α as a row over y
        kt, kw = at.k_theta, at.k_omega
        c_alpha = np.array(z)
        c_alpha[_VX] = -kt * law.k_vx
        c_alpha[_TH] = -kt
        c_alpha[_W] = -kw
        c_alpha[_U0] = kt * law.k_vx * law.vx_max
        alpha = a * Interval.point(c_alpha)

        def e(i: int, v: float = 1.0) -> Interval:
            r = np.array(z)
            r[i] = v
            return Interval.point(r)

        rows: list[Interval] = [e(i) for i in range(9)]
        rows[_TH] = e(_TH) + e(_W, d) + alpha * (d * d / 2)
        rows[_W] = e(_W) + alpha * d
        # ẋ, x: K times linear forms in θ, θ̇, α
        lin_v = e(_TH, d) + e(_W, d * d / 2) + alpha * (d ** 3 / 6)
        lin_x = e(_TH, d * d / 2) + e(_W, d ** 3 / 6) + alpha * (d ** 4 / 24)
        rows[_VX] = e(_VX) + kk * lin_v
        rows[_X] = e(_X) + e(_VX, d) + kk * lin_x
        # vertical: a_z = kvz (vz_max u1 − ż)
        az = Interval.point(np.where(np.arange(9) == _U1, law.k_vz * law.vz_max,
                                     np.where(np.arange(9) == _VZ, -law.k_vz, 0.0)))
        vz_acc = q * az + (q - 1.0) * e(_ONE, g)
        rows[_VZ] = e(_VZ) + vz_acc * d
        rows[_Z] = e(_Z) + e(_VZ, d) + vz_acc * (d * d / 2)
        m = Interval(np.stack([r.lo for r in rows]), np.stack([r.hi for r in rows]))
        # disturbances in the constant column: wind, sin θ − θ, the plant's rounding
        if not self.nominal:
            big_e = kk.hi * self.theta_b ** 3 / 6 * (1 + 1e-9)
            f = self.f_max
            add = np.zeros(9)
            add[_VX] = f * d + big_e * d
            add[_X] = f * d * d / 2 + big_e * (d * d / 2 + h * d)
            add[_VZ] = f * d
            add[_Z] = f * d * d / 2
            add[:6] += PLANT_ROUNDING_MARGIN
            add *= 1 + 1e-9
            lo, hi = m.lo.copy(), m.hi.copy()
            lo[:, _ONE] -= add
            hi[:, _ONE] += add
            m = Interval(*widen(lo, hi))
        return m

    def period_arrays(self, j: int) -> tuple[np.ndarray, ...]:
        """``A_lo, A_hi`` ``(6, 6)``, ``B_lo, B_hi`` ``(6, 2)``, ``c_lo, c_hi`` ``(6,)`` of
        the state after ``j`` periods (``0 <= j <= k``)."""
        lo, hi = self.phi_lo[j], self.phi_hi[j]
        return lo[:6, :6], hi[:6, :6], lo[:6, 6:8], hi[:6, 6:8], lo[:6, 8], hi[:6, 8]

    def period_model(self, j: int, actions: np.ndarray, dims: tuple[int, ...] | None = None,
                     inputs: tuple[int, ...] | None = None) -> LinearIntervalModel:
        """The :class:`LinearIntervalModel` of the state after ``j`` periods (``j = k``:
        one agent step), on the table ``actions`` (normalised, ``(A, len(inputs))``);
        ``dims``/``inputs``: a sub-system (:data:`HORIZONTAL` ``(0, 1, 4, 5), (0,)``, or
        :data:`VERTICAL` ``(2, 3), (1,)``), which must be closed (no coupling out: raises
        ValueError otherwise)."""
        if not (0 <= j <= self.periods):
            raise ValueError(f"j must be in 0..{self.periods}, got {j}")
        al, ah, bl, bh, cl, ch = self.period_arrays(j)
        dd = list(range(6)) if dims is None else list(dims)
        ii = [0, 1] if inputs is None else list(inputs)
        rest = [i for i in range(6) if i not in dd]
        if rest and (np.abs(al[np.ix_(dd, rest)]).max() > 0
                     or np.abs(ah[np.ix_(dd, rest)]).max() > 0):
            raise ValueError(f"components {dd} are coupled to {rest}: not a sub-system")
        restu = [i for i in range(2) if i not in ii]
        if restu and (np.abs(bl[np.ix_(dd, restu)]).max() > 0
                      or np.abs(bh[np.ix_(dd, restu)]).max() > 0):
            raise ValueError(f"components {dd} depend on inputs {restu}")
        return LinearIntervalModel(al[np.ix_(dd, dd)], ah[np.ix_(dd, dd)], bl[np.ix_(dd, ii)],
                                   bh[np.ix_(dd, ii)], cl[dd], ch[dd], actions,
                                   self.dt * max(j, 1))

    def agent_model(self, actions: np.ndarray) -> LinearIntervalModel:
        """The 6-D :class:`LinearIntervalModel` of one agent step (``k`` periods)."""
        return self.period_model(self.periods, actions)

    def valid_boxes(self, lo: np.ndarray, hi: np.ndarray, actions: np.ndarray,
                    limits_lo: np.ndarray | None = None, limits_hi: np.ndarray | None = None,
                    dims: tuple[int, ...] | None = None,
                    inputs: tuple[int, ...] | None = None) -> np.ndarray:
        """``(N, A)`` bool: the premise holds from the boxes ``(N, n)`` under each row of
        ``actions``: every period-start box ``j = 0..k−1`` (by :meth:`period_model`)
        inside the valid region intersected with ``limits`` (the task's box, if given).
        ``dims``/``inputs`` as :meth:`period_model`."""
        dd = list(range(6)) if dims is None else list(dims)
        vlo, vhi = self.valid_lo[dd].copy(), self.valid_hi[dd].copy()
        if limits_lo is not None and limits_hi is not None:
            vlo = np.maximum(vlo, np.asarray(limits_lo, dtype=np.float64))
            vhi = np.minimum(vhi, np.asarray(limits_hi, dtype=np.float64))
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, len(dd))
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, len(dd))
        acts = np.asarray(actions, dtype=np.float64)
        n, n_a = lo.shape[0], acts.shape[0]
        inside = np.asarray(((lo >= vlo) & (hi <= vhi)).all(axis=1))
        ok = np.repeat(inside.reshape(n, 1), n_a, axis=1)
        rl, rh = np.repeat(lo, n_a, axis=0), np.repeat(hi, n_a, axis=0)
        idx = np.tile(np.arange(n_a, dtype=np.int64), n)
        for j in range(1, self.periods):
            mdl = self.period_model(j, acts, dims, inputs)
            olo, ohi = mdl.step_arrays(rl, rh, idx)
            ok &= ((olo >= vlo) & (ohi <= vhi)).all(axis=1).reshape(n, n_a)
        return ok

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description."""
        return {"name": "planar-quadrotor-velocity-linear", "law": self.law.describe(),
                "dt": self.dt, "physics_dt": self.h, "periods": self.periods,
                "theta_max": self.theta_max, "omega_max": self.omega_max,
                "a_bounds": list(self.a_bounds), "rho_bounds": list(self.rho_bounds),
                "f_max": self.f_max, "nominal": self.nominal}
