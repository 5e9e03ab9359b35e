"""The planar quadrotor under an inner attitude loop: the setpoint law and a sound model of
the closed loop over one agent period (docs/planar_quadrotor.md, "Setpoint actions").

**The law** (:class:`SetpointLaw`). A setpoint ``r = (θ_ref, a_z)`` (rad, m/s²) is held
over an agent period of ``k`` control periods ``Δ`` (20 ms). At the start of each control
period the law reads the exact state and sets the rotor thrusts, held for ``Δ``:

    T1 + T2 = m_nom (g + a_z) / max(cos θ, cos_min)
    θ̈_cmd = kθ (θ_ref − θ) − kω θ̇,     T2 − T1 = √2 I_nom θ̈_cmd / L

then clips each ``T_i`` to ``[0, t_max]``. Unclipped, the plant's ``θ̈ = L (T2 − T1)/(√2
I_yy) = a θ̈_cmd`` with ``a = I_nom / I_yy`` (one uncertain scalar, constant per episode),
constant over the period, so the attitude pair ``z = (θ, θ̇)`` follows the exact affine map

    z' = M(a) z + b(a) θ_ref,   M(a) = [[1 − a kθ Δ²/2, Δ − a kω Δ²/2], [−a kθ Δ, 1 − a kω Δ]],
    b(a) = (a kθ Δ²/2, a kθ Δ)

per period (RK4 integrates it exactly), independent of ``x, z`` and of the wind.

**The model** (:class:`SetpointClosedLoopModel`), a sound box model over ``k`` periods:

1. Attitude: ``z_j = P_j(a) z_0 + c_j(a) θ_ref`` with ``P_j = M^j``, ``c_j = M c_{j−1} +
   b``, composed exactly (no re-boxing between periods, which would lose the contraction).
   ``[a_lo, a_hi]`` is split into ``n_sub`` pieces; on each, ``P_j`` and ``c_j`` are
   interval matrices (outward-rounded interval products contain ``M(a)^j`` for every ``a``
   of the piece); the box of ``z_j`` is the hull over the pieces of ``[P_j] [z_0] + [c_j]
   [θ_ref]``, widened by the plant's float64 rounding (``PLANT_ROUNDING_MARGIN`` per
   period, propagated by an upper bound of ``‖P_i‖_∞``).
2. Thrusts: the law evaluated in interval arithmetic over ``[z_j]`` and the setpoint box
   (outward-rounded cos; ``1/max(cos, cos_min)`` is monotone).
3. Translation: one period of
   :class:`~safe_explore.models.planar_quadrotor_model.PlanarQuadrotorModel` (Taylor form
   with Lagrange remainder, outward-rounded trig, the RK4-vs-exact margin, ``m``,
   ``I_yy`` and wind in their declared bounds) on ``(x, ẋ, z, ż)`` of the previous box,
   ``[z_j]`` and the thrust box; its attitude components are replaced by step 1's.
4. Saturation: a box whose thrust box leaves ``[0, t_max]`` in some period (the affine
   law may not hold there) is recomputed wholly by the generic path: every period, the
   law's thrust box clipped to ``[0, t_max]`` (clip is monotone, so it contains the
   plant's clipped thrusts) and one period of the one-period model on all 6 components.
   Sound, coarse: never the linear law where it may not hold.

Invariant: entry ``j`` of :meth:`SetpointClosedLoopModel.tube_inputs` contains every state
the plant (RK4 at ``physics_dt``, any ``m``, ``I_yy``, wind in the declared bounds) reaches
after ``j + 1`` control periods under the law, from every state of the start box and every
setpoint of the input box (normalised: ``θ_ref = theta_ref_max u_0``, ``a_z = a_z_max u_1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from safe_explore.interval import Interval, widen
from safe_explore.models.base import BoundingModel
from safe_explore.models.held_input import HeldInputModel
from safe_explore.models.planar_quadrotor_model import (
    PLANT_ROUNDING_MARGIN,
    PlanarQuadrotorModel,
    _add,
    _mul,
    _mulk,
    _sub,
    _trig_k,
    _whi,
    _wlo,
)

__all__ = ["SetpointClosedLoopModel", "SetpointLaw", "attitude_matrices"]


@dataclass(frozen=True)
class SetpointLaw:
    """The inner attitude loop (module docstring), SI units.

    Args:
        mass_nom: ``m_nom`` (kg), the controller's mass.
        inertia_nom: ``I_nom`` (kg m²), the controller's inertia.
        arm: ``L`` (m).
        g: gravity (m/s²).
        t_max: largest rotor thrust (N).
        k_theta: ``kθ`` (1/s²).
        k_omega: ``kω`` (1/s).
        theta_ref_max: ``|θ_ref|`` bound (rad) of the normalised setpoint.
        a_z_max: ``|a_z|`` bound (m/s²) of the normalised setpoint, below ``g``.
        cos_min: the collective's ``cos θ`` floor (no division by ~0 when tilted).
    Inadmissible values raise ``ValueError`` naming the field.
    """

    mass_nom: float
    inertia_nom: float
    arm: float
    g: float
    t_max: float
    k_theta: float = 100.0
    k_omega: float = 20.0
    theta_ref_max: float = 0.15
    a_z_max: float = 3.0
    cos_min: float = 0.1

    def __post_init__(self) -> None:
        checks = [("mass_nom", self.mass_nom > 0), ("inertia_nom", self.inertia_nom > 0),
                  ("arm", self.arm > 0), ("g", self.g > 0), ("t_max", self.t_max > 0),
                  ("k_theta", self.k_theta > 0), ("k_omega", self.k_omega > 0),
                  ("theta_ref_max", 0 < self.theta_ref_max < math.pi / 2),
                  ("a_z_max", 0 <= self.a_z_max < self.g),
                  ("cos_min", 0 < self.cos_min <= 1)]
        for name, ok in checks:
            if not (ok and math.isfinite(float(getattr(self, name)))):
                raise ValueError(f"SetpointLaw.{name} = {getattr(self, name)!r} is not "
                                 "admissible (see the class docstring)")

    @property
    def diff_gain(self) -> float:
        """``√2 I_nom / L`` (N per rad/s²): ``T2 − T1 = diff_gain θ̈_cmd``."""
        return math.sqrt(2.0) * self.inertia_nom / self.arm

    def setpoint(self, u: np.ndarray) -> np.ndarray:
        """Physical setpoints ``(..., 2)`` ``(θ_ref, a_z)`` of normalised ones in
        ``[-1, 1]²``."""
        u = np.asarray(u, dtype=np.float64)
        return u * np.array([self.theta_ref_max, self.a_z_max])

    def thrusts(self, states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """The clipped rotor thrusts ``(N, 2)`` (N) of the law at exact states ``(N, 6)``
        under physical setpoints ``(N, 2)``."""
        s = np.asarray(states, dtype=np.float64)
        r = np.asarray(setpoints, dtype=np.float64)
        th, w = s[:, 4], s[:, 5]
        total = self.mass_nom * (self.g + r[:, 1]) / np.maximum(np.cos(th), self.cos_min)
        acc_cmd = self.k_theta * (r[:, 0] - th) - self.k_omega * w
        diff = self.diff_gain * acc_cmd
        t = np.stack([(total - diff) * 0.5, (total + diff) * 0.5], axis=-1)
        return np.clip(t, 0.0, self.t_max)

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable gains and bounds."""
        return {k: float(getattr(self, k)) for k in (
            "mass_nom", "inertia_nom", "arm", "g", "t_max", "k_theta", "k_omega",
            "theta_ref_max", "a_z_max", "cos_min")}


def _imat_mul(a: list[list[Interval]], b: list[list[Interval]]) -> list[list[Interval]]:
    n, m, p = len(a), len(b), len(b[0])
    return [[sum((a[i][k] * b[k][j] for k in range(1, m)), a[i][0] * b[0][j])
             for j in range(p)] for i in range(n)]


def attitude_matrices(law: SetpointLaw, dt: float, a_bounds: tuple[float, float],
                      periods: int, n_sub: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interval enclosures of ``P_j = M(a)^j`` and ``c_j`` for ``j = 0..periods`` on each
    of ``n_sub`` equal pieces of ``a_bounds`` (module docstring, item 1).

    Returns ``P_lo, P_hi`` ``(periods + 1, n_sub, 2, 2)``, ``c_lo, c_hi`` ``(periods + 1,
    n_sub, 2)`` and the rounding margins ``(periods + 1,)`` (rad, rad/s) of ``z_j``."""
    a_lo, a_hi = float(a_bounds[0]), float(a_bounds[1])
    edges = np.linspace(a_lo, a_hi, n_sub + 1)
    edges[0], edges[-1] = a_lo, a_hi
    a = Interval(*widen(edges[:-1], edges[1:]))
    d, kt, kw = float(dt), float(law.k_theta), float(law.k_omega)
    one = Interval.point(np.ones(n_sub))
    zero = Interval.point(np.zeros(n_sub))
    m = [[one - a * (kt * d * d / 2), Interval.point(np.full(n_sub, d)) - a * (kw * d * d / 2)],
         [zero - a * (kt * d), one - a * (kw * d)]]
    b = [[a * (kt * d * d / 2)], [a * (kt * d)]]
    p = [[one, zero], [zero, one]]
    c = [[zero], [zero]]
    p_lo = np.empty((periods + 1, n_sub, 2, 2))
    p_hi = np.empty_like(p_lo)
    c_lo = np.empty((periods + 1, n_sub, 2))
    c_hi = np.empty_like(c_lo)
    margin = np.zeros(periods + 1)
    acc = 0.0
    for j in range(periods + 1):
        for r in range(2):
            c_lo[j, :, r], c_hi[j, :, r] = c[r][0].lo, c[r][0].hi
            for q in range(2):
                p_lo[j, :, r, q], p_hi[j, :, r, q] = p[r][q].lo, p[r][q].hi
        margin[j] = acc
        # the rounding of period j + 1 (<= PLANT_ROUNDING_MARGIN per component) carried on
        # by the later periods: bounded by ‖P_i‖_∞ summed, rounded up by a factor
        norm = float(np.max(np.maximum(np.abs(p_lo[j]), np.abs(p_hi[j])).sum(axis=-1)))
        acc = (acc + PLANT_ROUNDING_MARGIN * max(norm, 1.0)) * (1 + 1e-9)
        mc = _imat_mul(m, c)
        c = [[mc[0][0] + b[0][0]], [mc[1][0] + b[1][0]]]
        p = _imat_mul(m, p)
    return p_lo, p_hi, c_lo, c_hi, margin


@nb.njit(cache=True)
def _attitude_kernel(lo, hi, ulo, uhi, p_lo, p_hi, c_lo, c_hi, margin, lc):
    """Attitude tube and thrust boxes (module docstring, items 1-2) for boxes ``lo, hi``
    ``(N, 6)`` under normalised setpoint boxes ``(N, 2)``: returns ``zlo, zhi`` ``(N, k + 1,
    2)`` (entry ``j``: ``z_j``; entry 0 the start box), the normalised thrust boxes ``tlo,
    thi`` ``(N, k, 2)`` of each period, clipped to ``[-1, 1]``, and ``sat`` ``(N,)``: some
    period's unclipped thrust box leaves ``[0, t_max]``."""
    n = lo.shape[0]
    k = p_lo.shape[0] - 1
    n_sub = p_lo.shape[1]
    (th_max, az_max, m_nom, g, dgain, kt, kw, cmin, two_over_tmax, t_max) = (
        lc[0], lc[1], lc[2], lc[3], lc[4], lc[5], lc[6], lc[7], lc[8], lc[9])
    zlo = np.empty((n, k + 1, 2))
    zhi = np.empty((n, k + 1, 2))
    tlo = np.empty((n, k, 2))
    thi = np.empty((n, k, 2))
    sat = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        r0, r1 = _mulk(ulo[i, 0], uhi[i, 0], th_max)
        s0, s1 = _mulk(ulo[i, 1], uhi[i, 1], az_max)
        gz0, gz1 = _add(s0, s1, g, g)
        col0, col1 = _mulk(gz0, gz1, m_nom)  # m_nom (g + a_z)
        th0, th1 = lo[i, 4], hi[i, 4]
        w0, w1 = lo[i, 5], hi[i, 5]
        for j in range(k + 1):
            if j == 0:
                a0, a1, b0, b1 = th0, th1, w0, w1
            else:
                a0, a1, b0, b1 = np.inf, -np.inf, np.inf, -np.inf
                for q in range(n_sub):
                    e0, e1 = _mul(p_lo[j, q, 0, 0], p_hi[j, q, 0, 0], th0, th1)
                    f0, f1 = _mul(p_lo[j, q, 0, 1], p_hi[j, q, 0, 1], w0, w1)
                    e0, e1 = _add(e0, e1, f0, f1)
                    f0, f1 = _mul(c_lo[j, q, 0], c_hi[j, q, 0], r0, r1)
                    e0, e1 = _add(e0, e1, f0, f1)
                    a0, a1 = min(a0, e0), max(a1, e1)
                    e0, e1 = _mul(p_lo[j, q, 1, 0], p_hi[j, q, 1, 0], th0, th1)
                    f0, f1 = _mul(p_lo[j, q, 1, 1], p_hi[j, q, 1, 1], w0, w1)
                    e0, e1 = _add(e0, e1, f0, f1)
                    f0, f1 = _mul(c_lo[j, q, 1], c_hi[j, q, 1], r0, r1)
                    e0, e1 = _add(e0, e1, f0, f1)
                    b0, b1 = min(b0, e0), max(b1, e1)
                mg = margin[j]
                a0, a1 = _wlo(a0 - mg), _whi(a1 + mg)
                b0, b1 = _wlo(b0 - mg), _whi(b1 + mg)
            zlo[i, j, 0], zhi[i, j, 0], zlo[i, j, 1], zhi[i, j, 1] = a0, a1, b0, b1
            if j == k:
                break
            # the law over [θ_j] × [θ̇_j] (item 2)
            c0, c1 = _trig_k(a0, a1, False)
            c0, c1 = max(c0, cmin), max(c1, cmin)
            tot0, tot1 = _mul(col0, col1, _wlo(1.0 / c1), _whi(1.0 / c0))
            e0, e1 = _sub(r0, r1, a0, a1)
            e0, e1 = _mulk(e0, e1, kt)
            f0, f1 = _mulk(b0, b1, kw)
            e0, e1 = _sub(e0, e1, f0, f1)
            df0, df1 = _mulk(e0, e1, dgain)
            e0, e1 = _sub(tot0, tot1, df0, df1)
            t10, t11 = _mulk(e0, e1, 0.5)
            e0, e1 = _add(tot0, tot1, df0, df1)
            t20, t21 = _mulk(e0, e1, 0.5)
            if t10 < 0.0 or t20 < 0.0 or t11 > t_max or t21 > t_max:
                sat[i] = True
            u10, u11 = _mulk(t10, t11, two_over_tmax)
            u20, u21 = _mulk(t20, t21, two_over_tmax)
            tlo[i, j, 0] = min(max(_wlo(u10 - 1.0), -1.0), 1.0)
            thi[i, j, 0] = min(max(_whi(u11 - 1.0), -1.0), 1.0)
            tlo[i, j, 1] = min(max(_wlo(u20 - 1.0), -1.0), 1.0)
            thi[i, j, 1] = min(max(_whi(u21 - 1.0), -1.0), 1.0)
    return zlo, zhi, tlo, thi, sat


class SetpointClosedLoopModel(HeldInputModel):
    """Sound box model of the planar quadrotor under :class:`SetpointLaw` over one agent
    period of ``periods`` control periods (module docstring). Input: the normalised
    setpoint ``u ∈ [-1, 1]²``; ``dt = periods · inner.dt``.

    A :class:`~safe_explore.models.held_input.HeldInputModel` whose ``base`` is the
    one-control-period closed loop (``periods=1``: the model itself) and whose
    :meth:`tube_inputs` composes the attitude exactly instead of stepping ``base``, so
    :class:`~safe_explore.models.held_input.HeldTubeModel` makes its kernel abstraction
    (every intermediate box in the limits).

    Args:
        inner: the one-control-period model of the thrust-driven plant (its declared
            ``m``, ``I_yy``, wind bounds and RK4 sub-steps are the plant's).
        law: the attitude law.
        periods: ``k >= 1`` control periods per agent period.
        actions: the setpoint table ``(A, 2)`` (normalised) the backups are made of.
        n_sub: pieces of ``a = I_nom/I_yy``'s interval (item 1), ``>= 1``.
        attitude: ``"exact"`` (default, item 1) or ``"rebox"`` (each period re-boxed by
            the one-period model: sound, loses the contraction; for comparison).
    """

    def __init__(self, inner: PlanarQuadrotorModel, law: SetpointLaw, periods: int,
                 actions: np.ndarray, n_sub: int = 4, attitude: str = "exact") -> None:
        if not isinstance(inner, PlanarQuadrotorModel):
            raise ValueError(f"inner must be a PlanarQuadrotorModel, got "
                             f"{type(inner).__name__}")
        if not isinstance(law, SetpointLaw):
            raise ValueError(f"law must be a SetpointLaw, got {type(law).__name__}")
        if isinstance(periods, bool) or int(periods) != periods or periods < 1:
            raise ValueError(f"periods must be an integer >= 1, got {periods!r}")
        if isinstance(n_sub, bool) or int(n_sub) != n_sub or n_sub < 1:
            raise ValueError(f"n_sub must be an integer >= 1, got {n_sub!r}")
        if attitude not in ("exact", "rebox"):
            raise ValueError(f"unknown attitude {attitude!r}; choose 'exact' or 'rebox'")
        acts = np.asarray(actions, dtype=np.float64)
        if acts.ndim != 2 or acts.shape[1] != 2 or not np.isfinite(acts).all() \
                or (np.abs(acts) > 1).any():
            raise ValueError(f"actions must be normalised setpoints (A, 2) in [-1, 1], got "
                             f"shape {acts.shape}")
        if abs(law.t_max - inner.t_max) > 0 or abs(law.arm - inner.arm) > 0:
            raise ValueError("law and inner model disagree on t_max or the arm length")
        if int(periods) == 1:
            BoundingModel.__init__(self, 6, acts, inner.dt)
            self.base, self.periods = self, 1
        else:
            super().__init__(SetpointClosedLoopModel(inner, law, 1, acts, n_sub, attitude),
                             int(periods), acts)
        self.inner, self.law = inner, law
        self.periods, self.n_sub, self.attitude = int(periods), int(n_sub), attitude
        i_lo, i_hi = inner.inertia_bounds
        #: ``[a_lo, a_hi]`` of ``a = I_nom / I_yy``, rounded outward
        self.a_bounds = (float(np.nextafter(law.inertia_nom / i_hi, -np.inf)),
                         float(np.nextafter(law.inertia_nom / i_lo, np.inf)))
        self._p_lo, self._p_hi, self._c_lo, self._c_hi, self._margin = attitude_matrices(
            law, inner.dt, self.a_bounds, self.periods, self.n_sub)
        self._lc = np.array([law.theta_ref_max, law.a_z_max, law.mass_nom, law.g,
                             law.diff_gain, law.k_theta, law.k_omega, law.cos_min,
                             2.0 / law.t_max, law.t_max], dtype=np.float64)

    def _law_boxes(self, lo, hi, ulo, uhi):
        return _attitude_kernel(lo, hi, ulo, uhi, self._p_lo, self._p_hi, self._c_lo,
                                self._c_hi, self._margin, self._lc)

    def tube_inputs(self, lo: np.ndarray, hi: np.ndarray, u_lo: np.ndarray,
                    u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tube: boxes ``(N, k, 6)`` after ``1..k`` control periods from boxes
        ``(N, 6)`` under normalised setpoint boxes ``(N, 2)`` (invariant: module
        docstring)."""
        f = np.float64
        lo = np.ascontiguousarray(lo, dtype=f).reshape(-1, 6)
        hi = np.ascontiguousarray(hi, dtype=f).reshape(-1, 6)
        ulo = np.ascontiguousarray(u_lo, dtype=f).reshape(-1, 2)
        uhi = np.ascontiguousarray(u_hi, dtype=f).reshape(-1, 2)
        n, k = lo.shape[0], self.periods
        out_lo = np.empty((n, k, 6))
        out_hi = np.empty_like(out_lo)
        if self.attitude == "rebox":
            self._generic(lo, hi, ulo, uhi, np.ones(n, dtype=bool), out_lo, out_hi)
            return out_lo, out_hi
        zlo, zhi, tlo, thi, sat = self._law_boxes(lo, hi, ulo, uhi)
        slo, shi = lo.copy(), hi.copy()
        for j in range(k):
            slo[:, 4:], shi[:, 4:] = zlo[:, j], zhi[:, j]
            nlo, nhi = self.inner.step_inputs(slo, shi, np.ascontiguousarray(tlo[:, j]),
                                              np.ascontiguousarray(thi[:, j]))
            nlo[:, 4:], nhi[:, 4:] = zlo[:, j + 1], zhi[:, j + 1]
            out_lo[:, j], out_hi[:, j] = nlo, nhi
            slo, shi = nlo, nhi
        if sat.any():
            self._generic(lo, hi, ulo, uhi, sat, out_lo, out_hi)
        return out_lo, out_hi

    def _generic(self, lo, hi, ulo, uhi, sel, out_lo, out_hi) -> None:
        """Item 4 (and ``attitude="rebox"``): per period the law's clipped thrust box and
        one period of the one-period model on all 6 components, for the boxes ``sel``."""
        idx = np.flatnonzero(sel)
        slo, shi = lo[idx].copy(), hi[idx].copy()
        ul, uh = ulo[idx], uhi[idx]
        for j in range(self.periods):
            # the law's thrust box at the period start (entry 0 of a one-period tube)
            _, _, tl, th, _ = _attitude_kernel(slo, shi, ul, uh, self._p_lo[:2],
                                               self._p_hi[:2], self._c_lo[:2],
                                               self._c_hi[:2], self._margin[:2], self._lc)
            slo, shi = self.inner.step_inputs(slo, shi, tl[:, 0].copy(), th[:, 0].copy())
            out_lo[idx, j], out_hi[idx, j] = slo, shi

    def step_inputs(self, lo: np.ndarray, hi: np.ndarray, u_lo: np.ndarray,
                    u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The end box ``(N, 6)`` of :meth:`tube_inputs` (one agent period)."""
        tlo, thi = self.tube_inputs(lo, hi, u_lo, u_hi)
        return np.ascontiguousarray(tlo[:, -1]), np.ascontiguousarray(thi[:, -1])

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description: the law, the inner model, periods, pieces."""
        d = BoundingModel.describe(self)
        d.update(name="planar-quadrotor-setpoint", law=self.law.describe(),
                 inner=self.inner.describe(), periods=self.periods, n_sub=self.n_sub,
                 attitude=self.attitude, a_bounds=list(self.a_bounds),
                 actions=self.actions.tolist())
        return d
