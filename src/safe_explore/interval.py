"""Elementwise interval arithmetic with outward rounding (docs/methods.md §0, §2b).

An :class:`Interval` holds two float64 arrays ``lo <= hi`` of any (broadcastable)
shape; every operation returns an interval that contains the exact real result of the
operation applied to any real numbers inside the operands, *and* the float64 result of
the same operation computed by ordinary NumPy code on float inputs inside the operands.

Soundness under floating point is obtained by widening every result outward by
``REL_WIDEN * |bound| + ABS_WIDEN`` (at least two units in the last place), which
dominates the half-ulp rounding error of each IEEE-754 operation. Functions written
against this duck-typed API (``+ - *``, :func:`sqr`, :func:`signed_square`, :func:`sin`,
:func:`cos`, :func:`iabs`) run unchanged on NumPy arrays, which is how one dynamics
function serves both as the true plant and as a natural inclusion function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPS = float(np.finfo(np.float64).eps)
#: relative outward widening applied after each interval operation (4 ulp-sized steps)
REL_WIDEN = 4.0 * EPS
#: absolute widening (covers underflow to subnormals and results that round to zero)
ABS_WIDEN = 1e-300

Scalar = float | int | np.ndarray


def widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Round an interval outward: returns ``(lo', hi')`` with ``lo' < lo`` and ``hi' > hi``
    (an end within a few ulps of the largest float goes to ∓inf: still outward, no warning;
    an infinite end stays as it is, where ``inf - inf`` would make it NaN)."""
    with np.errstate(over="ignore", invalid="ignore"):
        lo2 = lo - (np.abs(lo) * REL_WIDEN + ABS_WIDEN)
        hi2 = hi + (np.abs(hi) * REL_WIDEN + ABS_WIDEN)
    if np.isinf(lo).any():
        lo2 = np.where(np.isinf(lo), lo, lo2)
    if np.isinf(hi).any():
        hi2 = np.where(np.isinf(hi), hi, hi2)
    return lo2, hi2


@dataclass(frozen=True)
class Interval:
    """Elementwise closed intervals ``[lo, hi]`` (float64 arrays of equal shape)."""

    lo: np.ndarray
    hi: np.ndarray

    # make ``ndarray * Interval`` defer to Interval.__rmul__ instead of broadcasting
    __array_ufunc__ = None

    @staticmethod
    def point(x: Scalar) -> Interval:
        """Degenerate interval ``[x, x]``."""
        x = np.asarray(x, dtype=np.float64)
        return Interval(x, x)

    @staticmethod
    def _coerce(other: Interval | Scalar) -> Interval:
        return other if isinstance(other, Interval) else Interval.point(other)

    @property
    def mid(self) -> np.ndarray:
        """Midpoints ``(lo + hi) / 2``."""
        return 0.5 * (self.lo + self.hi)

    @property
    def width(self) -> np.ndarray:
        """Widths ``hi - lo``."""
        return self.hi - self.lo

    def contains(self, x: Scalar) -> np.ndarray:
        """Whether ``x`` lies in the (closed) intervals, element-wise."""
        return (self.lo <= x) & (x <= self.hi)

    def __add__(self, other: Interval | Scalar) -> Interval:
        o = Interval._coerce(other)
        return Interval(*widen(self.lo + o.lo, self.hi + o.hi))

    __radd__ = __add__

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __sub__(self, other: Interval | Scalar) -> Interval:
        o = Interval._coerce(other)
        return Interval(*widen(self.lo - o.hi, self.hi - o.lo))

    def __rsub__(self, other: Scalar) -> Interval:
        return Interval._coerce(other) - self

    def __mul__(self, other: Interval | Scalar) -> Interval:
        if not isinstance(other, Interval):
            k = np.asarray(other, dtype=np.float64)
            a, b = self.lo * k, self.hi * k
            return Interval(*widen(np.minimum(a, b), np.maximum(a, b)))
        p = (self.lo * other.lo, self.lo * other.hi, self.hi * other.lo, self.hi * other.hi)
        lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
        hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
        return Interval(*widen(lo, hi))

    __rmul__ = __mul__


def sqr(x: Interval | np.ndarray) -> Interval | np.ndarray:
    """``x**2`` (tighter than ``x * x`` for intervals straddling zero)."""
    if not isinstance(x, Interval):
        return x * x
    a, b = x.lo * x.lo, x.hi * x.hi
    hi = np.maximum(a, b)
    lo = np.where((x.lo <= 0) & (x.hi >= 0), 0.0, np.minimum(a, b))
    lo, hi = widen(lo, hi)
    return Interval(np.maximum(lo, 0.0), hi)


def iabs(x: Interval | np.ndarray) -> Interval | np.ndarray:
    """``|x|``."""
    if not isinstance(x, Interval):
        return np.abs(x)
    a, b = np.abs(x.lo), np.abs(x.hi)
    lo = np.where((x.lo <= 0) & (x.hi >= 0), 0.0, np.minimum(a, b))
    return Interval(lo, np.maximum(a, b))


def signed_square(x: Interval | np.ndarray) -> Interval | np.ndarray:
    """``x * |x|`` (monotone increasing; e.g. quadratic drag)."""
    if not isinstance(x, Interval):
        return x * np.abs(x)
    return Interval(*widen(x.lo * np.abs(x.lo), x.hi * np.abs(x.hi)))


def _trig(x: Interval, fn, shift: float) -> Interval:
    # sin(x) = cos(x - pi/2); evaluate cos on [lo, hi] via its extrema at multiples of pi.
    lo, hi = x.lo - shift, x.hi - shift
    flo, fhi = fn(x.lo), fn(x.hi)
    out_lo = np.minimum(flo, fhi)
    out_hi = np.maximum(flo, fhi)
    # cos has maxima at 2k*pi and minima at (2k+1)*pi
    k_max = np.ceil(lo / (2 * np.pi))
    has_max = k_max * 2 * np.pi <= hi
    k_min = np.ceil((lo - np.pi) / (2 * np.pi))
    has_min = k_min * 2 * np.pi + np.pi <= hi
    wide = (hi - lo) >= 2 * np.pi
    out_hi = np.where(has_max | wide, 1.0, out_hi)
    out_lo = np.where(has_min | wide, -1.0, out_lo)
    # libm sin/cos are accurate to ~1 ulp; pad by an absolute 4 eps (values lie in [-1, 1]),
    # and pad the extremum test by the same margin by construction of the clip below.
    pad = 4.0 * EPS
    return Interval(np.maximum(out_lo - pad, -1.0), np.minimum(out_hi + pad, 1.0))


def sin(x: Interval | np.ndarray) -> Interval | np.ndarray:
    """``sin(x)``."""
    if not isinstance(x, Interval):
        return np.sin(x)
    return _trig(x, np.sin, np.pi / 2)


def cos(x: Interval | np.ndarray) -> Interval | np.ndarray:
    """``cos(x)``."""
    if not isinstance(x, Interval):
        return np.cos(x)
    return _trig(x, np.cos, 0.0)
