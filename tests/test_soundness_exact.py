"""Soundness against exact rational arithmetic (docs/methods.md §2, "How soundness is tested").

Every check compares float64 bounds with a reference computed in exact rationals: the
float endpoints are converted with ``Fraction(x)`` and the exact range of the operation
on them is computed. Where the exact value is irrational (``sin``, ``cos``, the F-16's
matrix exponential) the reference is a rigorous rational enclosure of width ≲ 1e-25
(fixed-point Taylor series with error bounds, π from 100 known decimals), far below any
float64 rounding. A reference states ``lo_out ≤ exact min ≤ lo_in`` and
``hi_in ≤ exact max ≤ hi_out`` (for rational operations ``lo_out = lo_in``, ``hi_in =
hi_out``); a check counts

- *unproven* bounds: a float lower bound above ``lo_out`` or upper bound below ``hi_out``
  (the float bounds are not proven to contain the exact range), and
- *violations*: a float lower bound above ``lo_in`` or upper bound below ``hi_in`` (the
  float bounds definitely miss part of the exact range).

The soundness tests require zero unproven bounds (hence zero violations). The
margin-removal tests monkeypatch the outward rounding away (``widen`` → identity, the
a-priori rounding constants → 0, the plant margins → 0; the Numba kernel of
:class:`LinearIntervalModel` is replaced by its Python function, which reads the patched
constants) and require the *same* checks, on the *same* samples, to find violations.

Seeds (fixed, one per sample set): ``SEEDS`` below; the ``slow`` variants use the same
generators with ``seed + 1000`` and larger samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache, reduce
from itertools import product

import numpy as np
import pytest

import safe_explore.boxes as boxes_mod
import safe_explore.envs.f16_model as f16m
import safe_explore.envs.quadrotor2d as quad
import safe_explore.interval as iv
import safe_explore.models.linear as lin
from safe_explore.boxes import Box
from safe_explore.interval import Interval
from safe_explore.models import LinearIntervalModel

#: seeds of the sample sets (``np.random.default_rng(seed)``)
SEEDS = {"interval_ops": 11, "boxes": 12, "mid_rad": 13, "linear_random": 14, "imul": 15,
         "iexp": 16, "quadrotor": 17, "f16": 18}
SLOW = 1000  # seed offset of the slow, larger variants

# --- exact references ------------------------------------------------------------------------
_FR = np.frompyfunc(Fraction, 1, 1)


def fr(x) -> np.ndarray:
    """Object array of the exact rationals of float64 values (any shape)."""
    return np.asarray(_FR(np.atleast_1d(np.asarray(x, dtype=np.float64))), dtype=object)


@dataclass
class Ref:
    """Reference range: ``lo_out ≤ exact min ≤ lo_in`` and ``hi_in ≤ exact max ≤ hi_out``."""

    lo_out: np.ndarray
    lo_in: np.ndarray
    hi_in: np.ndarray
    hi_out: np.ndarray

    @staticmethod
    def exact(lo, hi) -> Ref:
        return Ref(lo, lo, hi, hi)


@dataclass
class Tally:
    """Outcome of one check: counts of bounds (see the module docstring)."""

    n_bounds: int
    unproven: int
    violations: int
    float_escapes: int = 0  # float64 evaluations (the plant as NumPy computes it) outside
    n_float: int = 0

    def __add__(self, other: Tally) -> Tally:
        return Tally(self.n_bounds + other.n_bounds, self.unproven + other.unproven,
                     self.violations + other.violations,
                     self.float_escapes + other.float_escapes, self.n_float + other.n_float)


def tally(lo, hi, ref: Ref) -> Tally:
    """Compare float bounds ``lo, hi`` (same shape as the reference) with ``ref``."""
    return tally_exact(fr(lo).reshape(ref.lo_in.shape), fr(hi).reshape(ref.hi_in.shape), ref)


def tally_exact(flo: np.ndarray, fhi: np.ndarray, ref: Ref) -> Tally:
    """Compare rational bounds (object arrays, e.g. ``m ∓ r`` of a midpoint–radius pair)."""
    unproven = np.count_nonzero(flo > ref.lo_out) + np.count_nonzero(fhi < ref.hi_out)
    viol = np.count_nonzero(flo > ref.lo_in) + np.count_nonzero(fhi < ref.hi_in)
    return Tally(2 * flo.size, int(unproven), int(viol))


def float_escapes(lo, hi, values) -> int:
    """How many float64 values lie outside ``[lo, hi]`` (float comparison, exact)."""
    return int(np.count_nonzero((values < lo) | (values > hi)))


def _min(*xs):
    return reduce(np.minimum, xs)


def _max(*xs):
    return reduce(np.maximum, xs)


def prod_range(alo, ahi, blo, bhi):
    """Exact range of ``a * b`` over ``a ∈ [alo, ahi]``, ``b ∈ [blo, bhi]`` (object arrays)."""
    p = (alo * blo, alo * bhi, ahi * blo, ahi * bhi)
    return _min(*p), _max(*p)


def sqr_range(lo, hi):
    a, b = lo * lo, hi * hi
    straddle = (lo <= 0) & (hi >= 0)
    return np.where(straddle, Fraction(0), _min(a, b)), _max(a, b)


def abs_range(lo, hi):
    a, b = abs(lo), abs(hi)
    straddle = (lo <= 0) & (hi >= 0)
    return np.where(straddle, Fraction(0), _min(a, b)), _max(a, b)


# π to 100 decimals (truncated), so π ∈ [_PI_LO, _PI_HI]
_PI_LO = Fraction(int("3141592653589793238462643383279502884197169399375"
                      "1058209749445923078164062862089986280348253421170679"), 10**100)
_PI_HI = _PI_LO + Fraction(1, 10**100)
_FX = 256  # fixed-point bits of the trigonometric reference


def _taylor_fx(r: int, first: int) -> tuple[int, int]:
    """``sin`` (first=1) or ``cos`` (first=0) of ``r / 2**_FX`` (|r| < 2**_FX) in fixed point.

    Returns ``(value, err)`` in units of ``2**-_FX``: each step floors once (error < 1
    unit) and damps earlier errors by ``r² / ((i+1)(i+2)) < 1``; the alternating tail after
    the last non-zero term is below one unit. So ``err = 2 (terms + 1)`` bounds the total.
    """
    t = r if first == 1 else 1 << _FX
    s, i, terms = t, first, 0
    den = 1 << (2 * _FX)
    while t:
        t = -(t * r * r) // (den * (i + 1) * (i + 2))
        s += t
        i += 2
        terms += 1
    return s, 2 * (terms + 1)


def trig_point(x: Fraction, phase: int) -> tuple[Fraction, Fraction]:
    """Rigorous bounds on ``sin(x + phase π/2)`` (phase 0: sin, 1: cos); width < 1e-70."""
    k = round(float(x) / (math.pi / 2))
    ends = (x - k * _PI_LO / 2, x - k * _PI_HI / 2)
    r_lo, r_hi = min(ends), max(ends)
    lo_i = math.floor(r_lo * (1 << _FX))
    hi_i = math.ceil(r_hi * (1 << _FX))
    mid = (lo_i + hi_i) // 2
    q = (k + phase) % 4
    v, err = _taylor_fx(mid, 1 if q % 2 == 0 else 0)  # q=0: sin r, 1: cos r, 2: -sin, 3: -cos
    err += hi_i - lo_i + 1  # |r - mid| (sin and cos are 1-Lipschitz)
    if q >= 2:
        v = -v
    scale = 1 << _FX
    one = Fraction(1)
    return max(Fraction(v - err, scale), -one), min(Fraction(v + err, scale), one)


def _critical(a: Fraction, b: Fraction, c0: Fraction) -> tuple[bool, bool]:
    """Whether ``[a, b]`` (definitely, possibly) contains a point ``π (c0 + 2k)``."""
    if b - a >= 2 * _PI_HI:
        return True, True
    k0 = math.floor((float(a) / math.pi - float(c0)) / 2) - 1
    k1 = math.floor((float(b) / math.pi - float(c0)) / 2) + 1
    definite = possible = False
    for k in range(k0, k1 + 1):
        m = c0 + 2 * k
        c_lo, c_hi = min(_PI_LO * m, _PI_HI * m), max(_PI_LO * m, _PI_HI * m)
        definite |= a <= c_lo and c_hi <= b
        possible |= c_hi >= a and c_lo <= b
    return definite, possible


def trig_range(lo, hi, phase: int) -> Ref:
    """Reference range of ``sin`` (phase 0) or ``cos`` (phase 1) over intervals."""
    out = [np.empty(lo.shape, dtype=object) for _ in range(4)]
    for idx in np.ndindex(lo.shape):
        a, b = lo[idx], hi[idx]
        ea, eb = trig_point(a, phase), trig_point(b, phase)
        # f(x) = sin(x + phase π/2): maxima at x = π(1/2 − phase/2 + 2k), minima at π(−1/2 − …)
        dmax, pmax = _critical(a, b, Fraction(1 - phase, 2))
        dmin, pmin = _critical(a, b, Fraction(-1 - phase, 2))
        one = Fraction(1)
        out[0][idx] = -one if pmin else min(ea[0], eb[0])
        out[1][idx] = -one if dmin else min(ea[1], eb[1])
        out[2][idx] = one if dmax else max(ea[0], eb[0])
        out[3][idx] = one if pmax else max(ea[1], eb[1])
    return Ref(*out)


def exact_expm(X: np.ndarray, order: int = 30, grid: int = 256) -> tuple[np.ndarray, Fraction]:
    """Rigorous enclosure ``mid ± rad`` (entrywise) of ``exp(X)`` for a dyadic rational matrix.

    Taylor polynomial of ``order`` in exact integer arithmetic (``X = N / 2**e``), rounded
    to the grid ``2**-grid`` (error ≤ half a unit), plus the remainder bound
    ``μ^(K+1) / (K+1)! / (1 − μ/(K+2))`` with ``μ = ‖X‖_∞`` (a bound on every entry of the
    tail). ``mid``: object array of Fractions; ``rad``: one Fraction for all entries.
    """
    n = X.shape[0]
    e = max(int(f.denominator).bit_length() - 1 for f in X.flat)
    assert all(f.denominator & (f.denominator - 1) == 0 for f in X.flat)  # dyadic
    N = [[int(f * (1 << e)) for f in row] for row in X]
    fact = math.factorial(order)
    P = [[int(i == j) for j in range(n)] for i in range(n)]
    S = [[v * fact << (order * e) for v in row] for row in P]
    cols = list(zip(*N, strict=True))
    for k in range(1, order + 1):
        P = [[sum(a * b for a, b in zip(row, col, strict=True)) for col in cols] for row in P]
        c = (fact // math.factorial(k)) << ((order - k) * e)
        S = [[s + c * p for s, p in zip(srow, prow, strict=True)]
             for srow, prow in zip(S, P, strict=True)]
    D = fact << (order * e)
    mid = np.empty((n, n), dtype=object)
    for i in range(n):
        for j in range(n):
            mid[i, j] = Fraction(((S[i][j] << grid) + D // 2) // D, 1 << grid)
    mu = max(sum(abs(f) for f in row) for row in X)
    assert mu < order + 2
    rem = mu ** (order + 1) / math.factorial(order + 1) / (1 - mu / (order + 2))
    return mid, rem + Fraction(1, 1 << grid)


# --- samples ---------------------------------------------------------------------------------
def log_uniform(rng, size, lo=1e-3, hi=1e3) -> np.ndarray:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


def signed(rng, size, lo=1e-3, hi=1e3) -> np.ndarray:
    return rng.choice([-1.0, 1.0], size) * log_uniform(rng, size, lo, hi)


def sample_intervals(rng, size, lo=1e-3, hi=1e3) -> tuple[np.ndarray, np.ndarray]:
    """Float endpoints of intervals, magnitudes log-uniform in ``[lo, hi]``, both signs.

    Kinds (cycled along the last axis' flattening): point, straddling zero, same sign,
    narrow (a few ulps wide), touching zero.
    """
    a, b = signed(rng, size, lo, hi), signed(rng, size, lo, hi)
    kind = np.arange(a.size).reshape(a.shape) % 5
    l, h = np.minimum(a, b), np.maximum(a, b)
    l = np.where(kind == 0, a, l)
    h = np.where(kind == 0, a, h)
    l = np.where(kind == 1, -np.abs(a), l)
    h = np.where(kind == 1, np.abs(b), h)
    same = np.sign(a) * np.sort(np.stack([np.abs(a), np.abs(b)]), axis=0)
    l = np.where(kind == 2, np.minimum(*same), l)
    h = np.where(kind == 2, np.maximum(*same), h)
    narrow = a + rng.integers(1, 5, size) * np.abs(np.spacing(a))
    l = np.where(kind == 3, a, l)
    h = np.where(kind == 3, narrow, h)
    l = np.where(kind == 4, np.minimum(a, 0.0), l)
    h = np.where(kind == 4, np.maximum(a, 0.0), h)
    return l, h


def _points(rng, lo, hi, k: int) -> np.ndarray:
    """Both endpoints and ``k`` random interior points, shape ``(k + 2, *lo.shape)``."""
    inner = lo + rng.random((k, *lo.shape)) * (hi - lo)
    return np.concatenate([lo[None], hi[None], np.clip(inner, lo, hi)])


# --- 1. interval operations ------------------------------------------------------------------
# name -> (interval op (X, Y, k), exact reference (xl, xh, yl, yh, k) -> Ref, float op)
OPS = {
    "add": (lambda X, Y, k: X + Y, lambda xl, xh, yl, yh, k: Ref.exact(xl + yl, xh + yh),
            lambda x, y, k: x + y),
    "sub": (lambda X, Y, k: X - Y, lambda xl, xh, yl, yh, k: Ref.exact(xl - yh, xh - yl),
            lambda x, y, k: x - y),
    "neg": (lambda X, Y, k: -X, lambda xl, xh, yl, yh, k: Ref.exact(-xh, -xl),
            lambda x, y, k: -x),
    "mul": (lambda X, Y, k: X * Y, lambda xl, xh, yl, yh, k: Ref.exact(*prod_range(xl, xh, yl, yh)),
            lambda x, y, k: x * y),
    "scale": (lambda X, Y, k: X * k, lambda xl, xh, yl, yh, k: Ref.exact(*prod_range(xl, xh, k, k)),
              lambda x, y, k: x * k),
    "rscale": (lambda X, Y, k: k * X,
               lambda xl, xh, yl, yh, k: Ref.exact(*prod_range(xl, xh, k, k)),
               lambda x, y, k: k * x),
    "scale_0.1": (lambda X, Y, k: 0.1 * X,
                  lambda xl, xh, yl, yh, k: Ref.exact(*prod_range(xl, xh, Fraction(0.1),
                                                                  Fraction(0.1))),
                  lambda x, y, k: 0.1 * x),
    "add_scalar": (lambda X, Y, k: X + k, lambda xl, xh, yl, yh, k: Ref.exact(xl + k, xh + k),
                   lambda x, y, k: x + k),
    "radd_scalar": (lambda X, Y, k: k + X, lambda xl, xh, yl, yh, k: Ref.exact(k + xl, k + xh),
                    lambda x, y, k: k + x),
    "sub_scalar": (lambda X, Y, k: X - k, lambda xl, xh, yl, yh, k: Ref.exact(xl - k, xh - k),
                   lambda x, y, k: x - k),
    "rsub_scalar": (lambda X, Y, k: k - X, lambda xl, xh, yl, yh, k: Ref.exact(k - xh, k - xl),
                    lambda x, y, k: k - x),
    "sqr": (lambda X, Y, k: iv.sqr(X), lambda xl, xh, yl, yh, k: Ref.exact(*sqr_range(xl, xh)),
            lambda x, y, k: iv.sqr(x)),
    "iabs": (lambda X, Y, k: iv.iabs(X), lambda xl, xh, yl, yh, k: Ref.exact(*abs_range(xl, xh)),
             lambda x, y, k: iv.iabs(x)),
    "signed_square": (lambda X, Y, k: iv.signed_square(X),
                      lambda xl, xh, yl, yh, k: Ref.exact(xl * abs(xl), xh * abs(xh)),
                      lambda x, y, k: iv.signed_square(x)),
    "sin": (lambda X, Y, k: iv.sin(X), lambda xl, xh, yl, yh, k: trig_range(xl, xh, 0),
            lambda x, y, k: iv.sin(x)),
    "cos": (lambda X, Y, k: iv.cos(X), lambda xl, xh, yl, yh, k: trig_range(xl, xh, 1),
            lambda x, y, k: iv.cos(x)),
}
#: operations that are exact in float64 and need no outward rounding
EXACT_OPS = ("neg", "iabs")
ROUNDED_OPS = tuple(op for op in OPS if op not in EXACT_OPS)


#: magnitudes of the default samples and of the underflow samples (products below 1e-300)
MAGS = (1e-3, 1e3)
TINY = (1e-170, 1e-150)


@lru_cache(maxsize=8)
def _op_samples(seed: int, n: int, mag: tuple[float, float]):
    rng = np.random.default_rng(seed)
    xl, xh = sample_intervals(rng, n, *mag)
    yl, yh = sample_intervals(rng, n, *mag)
    perm = rng.permutation(n)  # decouple the kinds of x and y
    yl, yh = yl[perm], yh[perm]
    k = signed(rng, n, *mag)
    k[::7] = 0.0
    k[1::7] = rng.choice([-1.0, 1.0, 2.0, -0.5], k[1::7].size)
    pts_x = _points(rng, xl, xh, 3)
    pts_y = _points(rng, yl, yh, 3)
    return xl, xh, yl, yh, k, pts_x, pts_y


@lru_cache(maxsize=128)
def _op_reference(op: str, seed: int, n: int, mag: tuple[float, float]) -> Ref:
    xl, xh, yl, yh, k, _, _ = _op_samples(seed, n, mag)
    return OPS[op][1](fr(xl), fr(xh), fr(yl), fr(yh), fr(k))


def check_interval_op(op: str, seed: int = SEEDS["interval_ops"], n: int | None = None,
                      mag: tuple[float, float] = MAGS) -> Tally:
    """Bounds of ``op`` on ``n`` sampled operands (default 2000, 600 for ``sin``/``cos``,
    whose reference is slower) vs the exact range; float64 results of the same operation at
    the endpoints and at random interior points must lie inside too."""
    if n is None:
        n = 600 if op in ("sin", "cos") else 2000
    xl, xh, yl, yh, k, px, py = _op_samples(seed, n, mag)
    apply, _, flt = OPS[op]
    out = apply(Interval(xl, xh), Interval(yl, yh), k)
    t = tally(out.lo, out.hi, _op_reference(op, seed, n, mag))
    vals = np.stack([flt(x, y, k) for x in px for y in py])
    t.float_escapes = float_escapes(out.lo, out.hi, vals)
    t.n_float = vals.size
    return t


def check_boxes(seed: int = SEEDS["boxes"], n: int = 1000) -> Tally:
    """``Box.from_center_radius``, ``Box.inflate`` vs ``[c − r, c + r]``, ``[lo − m, hi + m]``."""
    rng = np.random.default_rng(seed)
    c = signed(rng, (n, 3))
    r = log_uniform(rng, (n, 3))
    r[::4] = 0.0
    b = Box.from_center_radius(c, r)
    t = tally(b.lo, b.hi, Ref.exact(fr(c) - fr(r), fr(c) + fr(r)))
    lo, hi = sample_intervals(rng, (n, 3))
    m = log_uniform(rng, (n, 3))
    m[::4] = 0.0
    b = Box(lo, hi).inflate(m)
    t = t + tally(b.lo, b.hi, Ref.exact(fr(lo) - fr(m), fr(hi) + fr(m)))
    b = Box(lo, hi).inflate(0.1)
    f = Fraction(0.1)
    return t + tally(b.lo, b.hi, Ref.exact(fr(lo) - f, fr(hi) + f))


# --- midpoint–radius products ----------------------------------------------------------------
def check_mid_rad(seed: int = SEEDS["mid_rad"], n: int = 4000) -> Tally:
    """``linear._mid_rad``: ``[m − r, m + r] ⊇ [lo, hi]`` in exact arithmetic."""
    rng = np.random.default_rng(seed)
    lo, hi = sample_intervals(rng, n)
    m, r = lin._mid_rad(lo, hi)
    return tally_exact(fr(m) - fr(r), fr(m) + fr(r), Ref.exact(fr(lo), fr(hi)))


def _matvec_range(alo, ahi, slo, shi):
    """Exact range of row sums ``Σ_k a_ik s_k`` (batched: ``a (.., n, n)``, ``s (.., n)``)."""
    pl, ph = prod_range(alo, ahi, slo[..., None, :], shi[..., None, :])
    return pl.sum(axis=-1), ph.sum(axis=-1)


@lru_cache(maxsize=4)
def _linear_cases(seed: int, n_models: int, n_boxes: int, mag: tuple[float, float]):
    """Random interval-linear models (all entries log-uniform in ``mag``, every interval
    kind), boxes of every kind, their exact images and float64 plant samples."""
    rng = np.random.default_rng(seed)
    cases = []
    for q in range(n_models):
        n, m = (2, 4, 7)[q % 3], 2
        A = sample_intervals(rng, (n, n), *mag)
        B = sample_intervals(rng, (n, m), *mag)
        c = sample_intervals(rng, n, *mag)
        if mag == TINY:  # c = 0 exposes the underflow of the products A s and B u
            c = (np.zeros(n), np.zeros(n))
        u = signed(rng, (5, m), *mag)
        u[0] = 0.0
        u[1, 0] = 0.0
        lo, hi = sample_intervals(rng, (n_boxes, n), *mag)
        Al, Ah, Bl, Bh = fr(A[0]), fr(A[1]), fr(B[0]), fr(B[1])
        sl, sh = _matvec_range(Al, Ah, fr(lo), fr(hi))
        ul = fr(u)
        bl, bh = _matvec_range(Bl, Bh, ul, ul)  # (actions, n)
        ref = Ref.exact(sl[:, None] + bl[None] + fr(c[0]), sh[:, None] + bh[None] + fr(c[1]))
        # float64 plant A s + B u + c with members of the intervals, s at vertices / inside
        k = 6
        shape = (n_boxes, u.shape[0], k)
        pick = rng.random((*shape, n, n))
        Ap = np.where(pick < 0.4, A[0], np.where(pick > 0.6, A[1], A[0] + pick * (A[1] - A[0])))
        Bp = B[0] + rng.random((*shape, n, m)) * (B[1] - B[0])
        cp = c[0] + rng.random((*shape, n)) * (c[1] - c[0])
        f = rng.random((*shape, n))
        f = np.where(f < 0.3, 0.0, np.where(f > 0.7, 1.0, f))
        sp = lo[:, None, None] + f * (hi - lo)[:, None, None]
        up = np.broadcast_to(u[None, :, None], (*shape, m))
        vals = (np.einsum("...ij,...j->...i", Ap, sp) + np.einsum("...ij,...j->...i", Bp, up)
                + cp)
        cases.append(((A, B, c, u), (lo, hi), ref, vals))
    return cases


def check_linear_random(seed: int = SEEDS["linear_random"], n_models: int = 9,
                        n_boxes: int = 40, mag: tuple[float, float] = MAGS) -> Tally:
    """``LinearIntervalModel`` (midpoint–radius kernel) on random interval matrices vs the
    exact image ``Σ_k [A_ik][s_k] + Σ_j [B_ij] u_j + [c_i]`` and a float64 plant."""
    t = Tally(0, 0, 0)
    for (A, B, c, u), (lo, hi), ref, vals in _linear_cases(seed, n_models, n_boxes, mag):
        model = LinearIntervalModel(A[0], A[1], B[0], B[1], c[0], c[1], u, 0.1)
        na = u.shape[0]
        a = np.tile(np.arange(na), lo.shape[0])
        olo, ohi = model.step_arrays(np.repeat(lo, na, axis=0), np.repeat(hi, na, axis=0), a)
        olo, ohi = olo.reshape(ref.lo_in.shape), ohi.reshape(ref.lo_in.shape)
        t = t + tally(olo, ohi, ref)
        t.float_escapes += float_escapes(olo[:, :, None], ohi[:, :, None], vals)
        t.n_float += vals.size
    return t


def _random_mid_rad(rng, shape):
    m = signed(rng, shape)
    kind = rng.integers(0, 3, shape)
    r = np.where(kind == 0, 0.0, np.where(kind == 1, np.abs(m) * rng.integers(1, 5, shape)
                                          * iv.EPS, log_uniform(rng, shape)))
    return m, r


def check_imul(seed: int = SEEDS["imul"], batch: int = 16, n: int = 8) -> Tally:
    """``f16_model._imul`` (batched midpoint–radius matrix product) vs the exact entry ranges
    ``Σ_k [X_ik][Y_kj]`` of the member matrices (``cm ∓ cr`` in exact arithmetic)."""
    rng = np.random.default_rng(seed)
    xm, xr = _random_mid_rad(rng, (batch, n, n))
    ym, yr = _random_mid_rad(rng, (batch, n, n))
    cm, cr = f16m._imul(xm, xr, ym, yr)
    Xl, Xh = fr(xm) - fr(xr), fr(xm) + fr(xr)
    Yl, Yh = fr(ym) - fr(yr), fr(ym) + fr(yr)
    pl, ph = prod_range(Xl[..., :, :, None], Xh[..., :, :, None], Yl[..., None, :, :],
                        Yh[..., None, :, :])  # (b, i, k, j)
    ref = Ref.exact(pl.sum(axis=-2), ph.sum(axis=-2))
    return tally_exact(fr(cm) - fr(cr), fr(cm) + fr(cr), ref)


def _exp_ref(mid: np.ndarray, rad: Fraction) -> Ref:
    return Ref(mid - rad, mid + rad, mid - rad, mid + rad)


def check_iexp(seed: int = SEEDS["iexp"], batch: int = 6, n: int = 5) -> Tally:
    """``f16_model._iexp`` on point matrices (norm ≤ 2, entries down to 1e-3) vs a rigorous
    rational enclosure of ``exp``."""
    rng = np.random.default_rng(seed)
    mm = signed(rng, (batch, n, n), 1e-3, 1.0)
    norm = np.abs(mm).sum(axis=-1).max(axis=-1) / rng.uniform(0.4, 2.0, batch)
    mm /= norm[:, None, None]  # ‖mm‖_∞ between 0.4 and 2
    tm, tr = f16m._iexp(mm, np.zeros_like(mm), 30)
    t = Tally(0, 0, 0)
    for b in range(batch):
        mid, rad = exact_expm(fr(mm[b]))
        t = t + tally_exact(fr(tm[b]) - fr(tr[b]), fr(tm[b]) + fr(tr[b]), _exp_ref(mid, rad))
    return t


# --- margin removal --------------------------------------------------------------------------
def _no_widen(lo, hi):
    return lo, hi


#: every outward-rounding margin, by name: (module, attribute, replacement)
MARGINS = {
    "interval.widen": [(iv, "widen", _no_widen)],  # every Interval operation
    # the absolute 1e-300 of every widen call and of the linear kernel (underflow)
    "abs_widen": [(iv, "ABS_WIDEN", 0.0), (lin, "ABS_WIDEN", 0.0)],
    "interval.trig_pad": [(iv, "EPS", 0.0)],  # the 4 eps pad of sin / cos
    "boxes.widen": [(boxes_mod, "widen", _no_widen)],  # from_center_radius, inflate
    "linear.widen": [(lin, "widen", _no_widen), (lin, "REL_WIDEN", 0.0)],  # final widenings
    "linear.gamma": [(lin, "EPS", 0.0)],  # a-priori rounding bound γ, B-u radius, _mid_rad
    "quadrotor.widen": [(quad, "widen", _no_widen)],  # rounding of the builder's products
    "quadrotor.plant_margin": [(quad, "PLANT_ROUNDING_MARGIN", 0.0)],
    "f16.widen": [(f16m, "widen", _no_widen)],
    "f16.eps": [(f16m, "EPS", 0.0)],  # a-priori bounds of _imul / _iexp, wind factor
    "f16.matrix_margin": [(f16m, "MATRIX_MARGIN", 0.0)],
    "f16.plant_margin": [(f16m, "PLANT_ROUNDING_MARGIN", 0.0)],
}


def remove_margins(monkeypatch, names) -> None:
    """Monkeypatch the named margins away (all of ``MARGINS`` for ``"all"``). The Numba
    kernel of the linear model is swapped for its Python function, which reads the module
    constants at run time (the compiled kernel froze them at compile time)."""
    names = list(MARGINS) if names == "all" else list(names)
    monkeypatch.setattr(lin, "_rollout_kernel", lin._rollout_kernel.py_func)
    for name in names:
        for mod, attr, value in MARGINS[name]:
            monkeypatch.setattr(mod, attr, value)


# --- 2. models -------------------------------------------------------------------------------
QP = quad.QuadrotorParams()
FP = f16m.F16Params()
#: the F-16 with known parameters (Θ a point): no parametric slack hides rounding
FP_POINT = f16m.F16Params(theta_bounds=((1.0, 1.0),) * 5)


def sample_boxes(rng, n_boxes: int, mag_hi) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``(n_boxes, n)`` with centre magnitudes log-uniform in ``[1e-3, mag_hi]`` (per
    component), both signs; kinds by index mod 5: two in five are point boxes, one in five
    a few ulps wide, two in five have radii log-uniform in ``[1e-3, 0.5 |c| + 2e-3]``
    (some straddle zero). ``|lo|, |hi| ≤ 1.5 mag_hi + 2e-3``."""
    mag_hi = np.asarray(mag_hi, dtype=np.float64)
    n = mag_hi.size
    c = rng.choice([-1.0, 1.0], (n_boxes, n)) * np.exp(
        rng.uniform(math.log(1e-3), np.log(mag_hi), (n_boxes, n)))
    kind = (np.arange(n_boxes) % 5)[:, None]
    ulps = rng.integers(1, 5, (n_boxes, n)) * np.abs(np.spacing(c))
    wide = np.exp(rng.uniform(math.log(1e-3), np.log(0.5 * np.abs(c) + 2e-3)))
    r = np.where(kind < 2, 0.0, np.where(kind == 2, ulps, wide))
    return c - r, c + r


def _vertices(lo, hi) -> np.ndarray:
    """``(n_boxes, 2**n, n)`` vertices."""
    n = lo.shape[-1]
    bits = ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    return np.where(bits[None], hi[:, None, :], lo[:, None, :])


def _theta_set(theta: Box, rng, n_random: int) -> np.ndarray:
    """The vertices of Θ and ``n_random`` random interior parameters."""
    verts = np.array(list(product(*zip(theta.lo, theta.hi, strict=True))))
    return np.concatenate([verts, rng.uniform(theta.lo, theta.hi, (n_random, theta.dim))])


def _quad_plant(s, u, th, w, num):
    """``quadrotor_dynamics`` on arrays of ``(…, 4)`` states; ``num`` converts constants
    (``Fraction`` for the exact plant, ``float`` for the float64 plant)."""
    t = lambda x: [x[..., i] for i in range(x.shape[-1])]  # noqa: E731
    nxt = quad.quadrotor_dynamics(t(s), t(u), t(th), t(w), num(QP.dt), num(QP.g))
    return np.stack(nxt, axis=-1)


def _paired_vertices(lo, hi) -> np.ndarray:
    """``(n_boxes, 4, 4)``: the four corners of the ``(x, vx)`` face paired with the four of
    the ``(z, vz)`` face. Each plant output depends on one face only (``x', vx'`` on ``x,
    vx``; ``z', vz'`` on ``z, vz``), so these four states attain every output's extremes
    over the 16 vertices (checked against all 16 in ``test_paired_vertices_attain_extremes``)."""
    bits = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=bool)
    pick = np.concatenate([bits, bits], axis=1)[:, [0, 2, 1, 3]]  # (x, z, vx, vz) order
    return np.where(pick[None], hi[:, None, :], lo[:, None, :])


@lru_cache(maxsize=4)
def _quad_cases(seed: int, n_boxes: int, all_vertices: bool = False):
    """Quadrotor boxes (|state| < 1e3, PLANT_ROUNDING_MARGIN's range), one action per box
    (cycled), the exact successors of the box's vertices (paired, or all 16) × (vertices
    of Θ and 2 random θ) × vertices of W (the diagonal ones when paired: ``x'`` depends on
    ``wx`` only, ``z'`` on ``wz``), and of 8 random interior ``(s, θ, w)``; their hull; and
    the float64 successors of all 16 vertices × Θ set × the 4 vertices of W, plus the
    interior points."""
    rng = np.random.default_rng(seed)
    lo, hi = sample_boxes(rng, n_boxes, np.full(4, 650.0))  # |state| < 1e3
    act = np.arange(n_boxes) % QP.actions.shape[0]
    thetas = _theta_set(QP.theta_box, rng, 2)
    wm = QP.wind_max
    w_all = np.array(list(product((-wm, wm), repeat=2)))
    k = 8
    s_in = np.clip(lo[:, None] + rng.random((n_boxes, k, 4)) * (hi - lo)[:, None],
                   lo[:, None], hi[:, None])
    th_in = rng.uniform(QP.theta_box.lo, QP.theta_box.hi, (n_boxes, k, 2))
    w_in = rng.uniform(-wm, wm, (n_boxes, k, 2))

    def points(V, ws):
        shape = (n_boxes, V.shape[1], len(thetas), len(ws))
        s = np.broadcast_to(V[:, :, None, None], (*shape, 4)).reshape(n_boxes, -1, 4)
        th = np.broadcast_to(thetas[None, None, :, None], (*shape, 2)).reshape(n_boxes, -1, 2)
        w = np.broadcast_to(ws[None, None, None], (*shape, 2)).reshape(n_boxes, -1, 2)
        s, th, w = (np.concatenate(x, axis=1) for x in ((s, s_in), (th, th_in), (w, w_in)))
        return s, th, w, np.broadcast_to(QP.actions[act][:, None], w.shape)

    if all_vertices:
        s, th, w, u = points(_vertices(lo, hi), w_all)
    else:
        s, th, w, u = points(_paired_vertices(lo, hi), w_all[[0, 3]])
    exact = _quad_plant(fr(s), fr(u), fr(th), fr(w), Fraction)
    ref = Ref.exact(exact.min(axis=1), exact.max(axis=1))
    s, th, w, u = points(_vertices(lo, hi), w_all)
    floats = _quad_plant(s, u, th, w, float)
    return (lo, hi, act), ref, floats


def check_quadrotor(which: str, seed: int = SEEDS["quadrotor"], n_boxes: int = 150) -> Tally:
    """The quadrotor model ``which`` (``"linear"`` or ``"natural"``) vs the exact plant (in
    ``Fraction``) and the float64 plant on :func:`_quad_cases`."""
    (lo, hi, act), ref, floats = _quad_cases(seed, n_boxes)
    build = quad.quadrotor_linear_model if which == "linear" else quad.quadrotor_interval_model
    olo, ohi = build(QP).step_arrays(lo, hi, act)
    t = tally(olo, ohi, ref)
    t.float_escapes = float_escapes(olo[:, None], ohi[:, None], floats)
    t.n_float = floats.size
    return t


_S = 1074  # every finite float64 is an integer multiple of 2**-1074
_TO_INT = np.frompyfunc(lambda v: int(Fraction(v) * (1 << _S)), 1, 1)


def to_int(x) -> np.ndarray:
    """Exact float64 values as integers in units of ``2**-1074`` (object array)."""
    return np.asarray(_TO_INT(np.asarray(x, dtype=np.float64)), dtype=object)


def _theta_masks() -> np.ndarray:
    """``(5, 8, 8)``: which generator entries each parameter multiplies (found by doubling
    one parameter, exact in float64), so the exact generator is ``M(1) ∏ θ_i^mask_i``."""
    m1 = f16m.continuous_matrices(np.ones(5))[0]
    masks = []
    for i in range(5):
        th = np.ones(5)
        th[i] = 2.0
        mi = f16m.continuous_matrices(th)[0]
        assert np.array_equal(mi[mi != m1], 2 * m1[mi != m1])
        masks.append(mi != m1)
    return np.array(masks)


@lru_cache(maxsize=4)
def _f16_exact_matrices(seed: int, n_random: int, params: f16m.F16Params):
    """For the vertices of Θ and ``n_random`` random θ: the exact 7-state plant
    ``s' = A s + b r + g w`` with ``[A b g] = filter_matrices(exp(M(θ) dt))``, enclosed as
    integers in units of ``2**-256`` (``mid``) with a common radius in those units."""
    rng = np.random.default_rng(seed)
    thetas = np.unique(_theta_set(params.theta_box, rng, n_random), axis=0)
    m1 = fr(f16m.continuous_matrices(np.ones(5))[0])
    masks = _theta_masks()
    dt = Fraction(params.dt)
    g, H = 256, f16m.H
    A, b, gw, rad = [], [], [], []
    for th in thetas:
        X = m1 * dt
        for i in range(5):
            X = np.where(masks[i], X * Fraction(th[i]), X)
        mid, r = exact_expm(X, grid=g)
        mid = np.asarray([[int(v * (1 << g)) for v in row] for row in mid], dtype=object)
        a7 = np.zeros((7, 7), dtype=object)
        a7[:6, :6] = mid[:6, :6]
        a7[6, :6] = mid[H, :6]
        a7[6, H] -= 1 << g
        a7[6, 6] = 1 << g
        A.append(a7)
        b.append(np.append(mid[:6, 6], mid[H, 6]))
        gw.append(np.append(mid[:6, 7], mid[H, 7]))
        rad.append(math.ceil(r * (1 << g)))
    return thetas, np.array(A), np.array(b), np.array(gw), np.array(rad, dtype=object)


@lru_cache(maxsize=4)
def _f16_cases(seed: int, n_boxes: int, params: f16m.F16Params, n_random: int = 3):
    """F-16 boxes (|state| < 1e3 within the claimed 1e4, |Δδe| < 20° so the servo stays
    inside its travel over the step), every action; the exact successor range of the box's
    vertices (the extremes of a linear map over a box: each row picks ``lo_j`` or ``hi_j``
    by the sign of ``A_ij``) over the vertices of Θ and random θ, and over ``w = ±w_max``,
    as a reference (the ``2**-256`` matrix enclosure widens it by ``rad (Σ|s| + |r| + w)``);
    and float64 plant successors of 16 random vertices and 4 interior points per box and
    action."""
    rng = np.random.default_rng(seed)
    mag = np.full(7, 650.0)  # |state| < 1e3
    mag[f16m.DE] = 13.0  # |Δδe| < 19.6, so |Δδe'| < 21.6 < travel
    lo, hi = sample_boxes(rng, n_boxes, mag)
    thetas, A, b, gw, rad = _f16_exact_matrices(seed, n_random, params)
    rates = params.actions[:, 0]
    na = rates.size
    li, hi_ = to_int(lo), to_int(hi)  # (N, 7), units 2**-1074
    pos = A >= 0  # (T, 7, 7)
    s_max = np.where(pos[None], hi_[:, None, None, :], li[:, None, None, :])
    s_min = np.where(pos[None], li[:, None, None, :], hi_[:, None, None, :])
    rmax = (A[None] * s_max).sum(axis=-1)  # (N, T, 7), units 2**-1330
    rmin = (A[None] * s_min).sum(axis=-1)
    r_i = to_int(rates)  # (na,)
    wm = to_int(params.wind_max)[()]
    br = b[:, None, :] * r_i[None, :, None]  # (T, na, 7)
    gwm = abs(gw) * wm  # (T, 7)
    mag_s = np.maximum(abs(li), abs(hi_)).sum(axis=-1)  # (N,)
    unc = rad[None, :, None] * (mag_s[:, None, None] + abs(r_i)[None, None, :] + wm)  # (N,T,na)
    unc = unc[..., None]
    hi_c = rmax[:, :, None] + br[None] + gwm[None, :, None]  # (N, T, na, 7)
    lo_c = rmin[:, :, None] + br[None] - gwm[None, :, None]
    scale = 1 << (256 + _S)
    q = np.frompyfunc(lambda v: Fraction(v, scale), 1, 1)
    ref = Ref(q((lo_c - unc).min(axis=1)), q((lo_c + unc).min(axis=1)),
              q((hi_c - unc).max(axis=1)), q((hi_c + unc).max(axis=1)))  # (N, na, 7)
    # float64 plant at random vertices and interior points
    k_v, k_in = 16, 4
    f = (rng.random((n_boxes, na, k_v, 7)) < 0.5).astype(float)
    f = np.concatenate([f, rng.random((n_boxes, na, k_in, 7))], axis=2)
    s = np.clip(lo[:, None, None] + f * (hi - lo)[:, None, None], lo[:, None, None],
                hi[:, None, None])
    th = thetas[rng.integers(0, len(thetas), f.shape[:3])]
    w = rng.choice([-params.wind_max, params.wind_max], f.shape[:3])
    w[..., k_v:] = rng.uniform(-params.wind_max, params.wind_max, (n_boxes, na, k_in))
    a = np.broadcast_to(np.arange(na)[None, :, None], f.shape[:3])
    floats = f16m.f16_true_step(params)(s.reshape(-1, 7), a.reshape(-1), th.reshape(-1, 5),
                                    w.reshape(-1, 1)).reshape(s.shape)
    return (lo, hi), ref, floats


def check_f16(params: f16m.F16Params = FP, seed: int = SEEDS["f16"], n_boxes: int = 100,
              n_random: int = 3) -> Tally:
    """The F-16 linear bounding model (built afresh, so under the current margins) vs the
    exact plant and the float64 plant on :func:`_f16_cases`."""
    (lo, hi), ref, floats = _f16_cases(seed, n_boxes, params, n_random)
    model = f16m.f16_linear_model.__wrapped__(params)  # bypass the cache
    na = model.n_actions
    a = np.tile(np.arange(na), lo.shape[0])
    olo, ohi = model.step_arrays(np.repeat(lo, na, axis=0), np.repeat(hi, na, axis=0), a)
    olo, ohi = olo.reshape(ref.lo_in.shape), ohi.reshape(ref.lo_in.shape)
    t = tally(olo, ohi, ref)
    t.float_escapes = float_escapes(olo[:, :, None], ohi[:, :, None], floats)
    t.n_float = floats.size
    return t


# ======================================= tests =================================================
# --- the references themselves ---------------------------------------------------------------
def test_references_are_correct():
    """π's decimals (Machin's formula in integers), the trigonometric enclosures (against
    libm, to 1 ulp) and the exact exponential (against SciPy, to 1e-15)."""
    from scipy.linalg import expm

    def atan_inv(n: int, one: int) -> int:
        s, t, k, sign = 0, one // n, 1, 1
        while t:
            s, t, k, sign = s + sign * (t // k), t // (n * n), k + 2, -sign
        return s

    one = 10**110
    pi = 16 * atan_inv(5, one) - 4 * atan_inv(239, one)  # error < 1e-105
    assert _PI_LO <= Fraction(pi, one) - Fraction(1, 10**105)
    assert Fraction(pi, one) + Fraction(1, 10**105) <= _PI_HI
    for x in (1e-3, 0.5, 1.0, 2.0, 3.0, -4.0, 100.0, -999.0, 1e3):
        for phase, fn in ((0, math.sin), (1, math.cos)):
            lo, hi = trig_point(Fraction(x), phase)
            assert hi - lo < Fraction(1, 10**60)
            assert abs(float(lo) - fn(x)) <= 2 * math.ulp(fn(x))
    rng = np.random.default_rng(0)
    X = rng.normal(size=(4, 4)) * 0.5
    mid, rad = exact_expm(fr(X))
    assert rad < 1e-20
    assert np.abs(np.array(mid, dtype=float) - expm(X)).max() < 1e-15


# --- 1. interval operations ------------------------------------------------------------------
@pytest.mark.parametrize("mag", [MAGS, TINY], ids=["1e-3..1e3", "underflow"])
@pytest.mark.parametrize("op", list(OPS))
def test_interval_op_contains_exact_range(op, mag):
    t = check_interval_op(op, mag=mag)
    assert t.unproven == 0 and t.violations == 0, t
    assert t.float_escapes == 0, t


def test_box_constructions_contain_exact_bounds():
    t = check_boxes()
    assert t.unproven == 0, t


def test_mid_rad_contains_exact_interval():
    t = check_mid_rad()
    assert t.unproven == 0, t


@pytest.mark.parametrize("mag", [MAGS, TINY], ids=["1e-3..1e3", "underflow"])
def test_linear_model_on_random_interval_matrices(mag):
    t = check_linear_random(mag=mag)
    assert t.unproven == 0, t
    assert t.float_escapes == 0, t


def test_imul_contains_exact_matrix_products():
    t = check_imul()
    assert t.unproven == 0, t


def test_iexp_contains_exact_exponential():
    t = check_iexp()
    assert t.unproven == 0, t


# --- 2. models -------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["linear", "natural"])
def test_quadrotor_models_contain_exact_successors(which):
    t = check_quadrotor(which)
    assert t.unproven == 0, t
    assert t.float_escapes == 0, t


@pytest.mark.parametrize("params", [FP, FP_POINT], ids=["declared-theta", "point-theta"])
def test_f16_model_contains_exact_successors(params):
    t = check_f16(params)
    assert t.unproven == 0, t
    assert t.float_escapes == 0, t


def test_paired_vertices_attain_extremes():
    """The quadrotor reference's shortcut (4 paired vertices, diagonal wind) gives the same
    exact hull as all 16 vertices × all 4 wind vertices."""
    _, full, _ = _quad_cases(SEEDS["quadrotor"], 10, all_vertices=True)
    _, paired, _ = _quad_cases(SEEDS["quadrotor"], 10)
    assert np.array_equal(full.lo_in, paired.lo_in) and np.array_equal(full.hi_in, paired.hi_in)


def test_references_cover_the_float_plant():
    """Non-vacuity of the model references: the float64 plant (all 16 vertices for the
    quadrotor; random vertices, θ and w for the F-16) lies in the exact reference hull up
    to float rounding, and the env's own F-16 step form ``A @ s + d[a] + g[t]`` agrees."""
    (lo, hi, _), ref, floats = _quad_cases(SEEDS["quadrotor"], 150)
    tol = 1e-12 * (1 + np.abs(floats))
    assert (floats >= np.asarray(ref.lo_out, dtype=float)[:, None] - tol).all()
    assert (floats <= np.asarray(ref.hi_out, dtype=float)[:, None] + tol).all()
    (lo, hi), ref, floats = _f16_cases(SEEDS["f16"], 100, FP)
    tol = 1e-9 * (1 + np.abs(floats))
    assert (floats >= np.asarray(ref.lo_out, dtype=float)[:, :, None] - tol).all()
    assert (floats <= np.asarray(ref.hi_out, dtype=float)[:, :, None] + tol).all()
    # the env's linear-plant expression on a few of the same states
    rng = np.random.default_rng(SEEDS["f16"])
    model = f16m.f16_linear_model(FP)
    for b in rng.integers(0, len(lo), 10):
        th = rng.uniform(FP.theta_box.lo, FP.theta_box.hi)
        A, bb, g = f16m.filter_matrices(*f16m.discrete_matrices(th, FP.dt))
        A = np.ascontiguousarray(A[0])
        s = np.where(rng.random(7) < 0.5, lo[b], hi[b])
        for a, rate in enumerate(FP.actions[:, 0]):
            w = rng.choice([-FP.wind_max, FP.wind_max])
            nxt = A @ s + rate * bb[0] + w * g[0]
            olo, ohi = model.step_arrays(s[None], s[None], np.array([a]))
            assert ((olo[0] <= nxt) & (nxt <= ohi[0])).all()


# --- 3. margins matter -----------------------------------------------------------------------
CHECKS = {
    "boxes": check_boxes,
    "mid_rad": check_mid_rad,
    "linear_random": check_linear_random,
    "linear_random_underflow": lambda: check_linear_random(mag=TINY),
    "imul": check_imul,
    "iexp": check_iexp,
    "quadrotor_linear": lambda: check_quadrotor("linear"),
    "quadrotor_natural": lambda: check_quadrotor("natural"),
    "f16": lambda: check_f16(FP),
    "f16_point_theta": lambda: check_f16(FP_POINT),
    **{f"op_{op}": (lambda op=op: check_interval_op(op)) for op in ROUNDED_OPS},
    **{f"op_{op}_underflow": (lambda op=op: check_interval_op(op, mag=TINY))
       for op in ("mul", "scale", "sqr", "signed_square")},
}

# (check, margins removed, what must be found: "exact" violations of the exact range,
# "float" escapes of the float64 plant, or "both"). Found on these samples: each margin
# alone is necessary for the interval operations and the midpoint–radius products; the
# models stack redundant margins (removing any single one finds nothing), so for them the
# smallest removals that are detected are listed, and the removal of all of them.
REMOVALS = [
    *[(f"op_{op}", ["interval.widen"], "exact") for op in ROUNDED_OPS
      if op not in ("sin", "cos")],
    ("op_sin", ["interval.trig_pad"], "exact"),
    ("op_cos", ["interval.trig_pad"], "exact"),
    *[(f"op_{op}_underflow", ["abs_widen"], "exact")
      for op in ("mul", "scale", "sqr", "signed_square")],
    ("boxes", ["boxes.widen"], "exact"),
    ("mid_rad", ["linear.gamma"], "exact"),
    ("linear_random", ["linear.gamma"], "both"),
    ("linear_random", ["linear.widen"], "exact"),
    ("linear_random_underflow", ["abs_widen"], "both"),
    ("imul", ["f16.eps"], "exact"),
    ("iexp", ["f16.eps"], "exact"),
    ("quadrotor_natural", ["interval.widen"], "exact"),
    ("quadrotor_linear", ["linear.widen", "linear.gamma", "quadrotor.plant_margin"], "both"),
    ("quadrotor_linear", ["linear.widen", "quadrotor.plant_margin"], "float"),
    ("f16_point_theta", ["linear.widen", "linear.gamma", "f16.matrix_margin",
                         "f16.plant_margin"], "both"),
    ("f16_point_theta", ["f16.widen", "f16.eps", "f16.matrix_margin", "f16.plant_margin"],
     "both"),
    *[(name, "all", "both" if name in ("quadrotor_linear", "f16_point_theta", "linear_random")
       else "exact") for name in CHECKS],
]


@pytest.mark.parametrize("name,margins,expect", REMOVALS,
                         ids=[f"{c}-{'+'.join(m) if m != 'all' else 'all'}"
                              for c, m, _ in REMOVALS])
def test_removing_margins_makes_the_checks_fail(monkeypatch, name, margins, expect):
    remove_margins(monkeypatch, margins)
    t = CHECKS[name]()
    if expect in ("exact", "both"):
        assert t.violations > 0, t
    if expect in ("float", "both"):
        assert t.float_escapes > 0, t


@pytest.mark.parametrize("op", EXACT_OPS)
def test_exact_operations_need_no_margin(monkeypatch, op):
    """Negation and ``iabs`` are exact in float64: still sound with every margin removed."""
    remove_margins(monkeypatch, "all")
    t = check_interval_op(op)
    assert t.unproven == 0, t


# --- larger samples --------------------------------------------------------------------------
@pytest.mark.slow
def test_soundness_larger_samples():
    """Seeds ``+ SLOW``; 4-10x the samples, all 16 quadrotor vertices, 10 random F-16 θ."""
    for op in OPS:
        for mag in (MAGS, TINY):
            n = 5000 if op in ("sin", "cos") else 20000
            t = check_interval_op(op, SEEDS["interval_ops"] + SLOW, n, mag)
            assert t.unproven == 0 and t.float_escapes == 0, (op, mag, t)
    assert check_boxes(SEEDS["boxes"] + SLOW, 10000).unproven == 0
    assert check_mid_rad(SEEDS["mid_rad"] + SLOW, 40000).unproven == 0
    for mag in (MAGS, TINY):
        t = check_linear_random(SEEDS["linear_random"] + SLOW, 30, 200, mag)
        assert t.unproven == 0 and t.float_escapes == 0, t
    assert check_imul(SEEDS["imul"] + SLOW, 64).unproven == 0
    assert check_iexp(SEEDS["iexp"] + SLOW, 30).unproven == 0
    (lo, hi, act), ref, floats = _quad_cases(SEEDS["quadrotor"] + SLOW, 300, all_vertices=True)
    for build in (quad.quadrotor_linear_model, quad.quadrotor_interval_model):
        olo, ohi = build(QP).step_arrays(lo, hi, act)
        assert tally(olo, ohi, ref).unproven == 0
        assert float_escapes(olo[:, None], ohi[:, None], floats) == 0
    for params in (FP, FP_POINT):
        t = check_f16(params, SEEDS["f16"] + SLOW, 400, n_random=10)
        assert t.unproven == 0 and t.float_escapes == 0, t
