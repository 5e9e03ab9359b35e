"""Batched axis-aligned boxes (interval vectors), docs/methods.md §0.

A :class:`Box` holds ``lo`` and ``hi`` arrays of shape ``(*batch, n)``: the last axis is
the state dimension, leading axes are batch axes. Invariant: ``lo <= hi`` component-wise
(checked at construction unless built with :meth:`Box.unchecked` on a hot path).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from safe_explore.interval import Interval, widen


def read_only_array(x: np.ndarray, dtype: type | None = np.float64) -> np.ndarray:
    """A copy of ``x`` (as ``dtype``; None keeps its own) that cannot be written (a write
    raises ``ValueError``): what a model, spec or certificate holds after construction,
    never the caller's array."""
    arr = np.array(x, dtype=dtype)
    arr.setflags(write=False)
    return arr

@dataclass(frozen=True)
class Box:
    """Closed boxes ``[lo, hi]``; arrays of shape ``(*batch, n)``, float64."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=np.float64)
        hi = np.asarray(self.hi, dtype=np.float64)
        if lo.shape != hi.shape:
            raise ValueError(f"box bounds have different shapes: lo {lo.shape}, hi {hi.shape}")
        if lo.ndim == 0:
            raise ValueError("box bounds must have at least one axis (the state dimension)")
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise ValueError("box bounds contain NaN")
        if (lo > hi).any():
            raise ValueError("box has lo > hi in some component")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def unchecked(cls, lo: np.ndarray, hi: np.ndarray) -> Box:
        """Build without validation (hot paths whose inputs are already boxes)."""
        box = object.__new__(cls)
        object.__setattr__(box, "lo", lo)
        object.__setattr__(box, "hi", hi)
        return box

    @classmethod
    def from_point(cls, x: np.ndarray | Sequence[float]) -> Box:
        """Degenerate box ``[x, x]`` of a point (or a batch ``(..., n)`` of points)."""
        x = np.asarray(x, dtype=np.float64)
        return cls(x.copy(), x.copy())

    @classmethod
    def from_center_radius(cls, center, radius) -> Box:
        """Box ``[center - radius, center + radius]``, outward-rounded; ``radius`` (>= 0)
        broadcasts to ``center``'s shape."""
        c = np.asarray(center, dtype=np.float64)
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), c.shape)
        if (r < 0).any():
            raise ValueError("box radius must be non-negative")
        return cls(*widen(c - r, c + r))

    # --- derived quantities -------------------------------------------------------
    @property
    def dim(self) -> int:
        """Dimension ``n`` of the boxes (the last axis)."""
        return self.lo.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the batch axes (all axes of ``lo`` but the last)."""
        return self.lo.shape[:-1]

    @property
    def center(self) -> np.ndarray:
        """Centres ``(lo + hi) / 2``, shape ``(*batch_shape, dim)``."""
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> np.ndarray:
        """Half-widths ``(hi - lo) / 2``, shape ``(*batch_shape, dim)``."""
        return 0.5 * (self.hi - self.lo)

    @property
    def width(self) -> np.ndarray:
        """Widths ``hi - lo``, shape ``(*batch_shape, dim)``."""
        return self.hi - self.lo

    @property
    def volume(self) -> np.ndarray:
        """Volumes ``prod(hi - lo)`` over the last axis, shape ``batch_shape``."""
        return np.prod(self.hi - self.lo, axis=-1)

    def components(self) -> list[Interval]:
        """Per-component intervals, each of shape ``batch_shape``."""
        return [Interval(self.lo[..., i], self.hi[..., i]) for i in range(self.dim)]

    def __getitem__(self, idx) -> Box:
        if not isinstance(idx, tuple):
            idx = (idx,)
        return Box.unchecked(self.lo[idx + (Ellipsis, slice(None))],
                             self.hi[idx + (Ellipsis, slice(None))])

    def __len__(self) -> int:
        if not self.batch_shape:
            raise TypeError("unbatched box has no length")
        return self.batch_shape[0]

    # --- predicates (broadcast over batch axes) ------------------------------------
    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (shape ``(*batch, n)``) lies in the box, ``bool[*batch]``."""
        p = np.asarray(points, dtype=np.float64)
        return np.all((self.lo <= p) & (p <= self.hi), axis=-1)

    def contains_box(self, other: Box) -> np.ndarray:
        """Whether each box contains ``other`` (closed), bool ``batch_shape`` (broadcast)."""
        return np.all((self.lo <= other.lo) & (other.hi <= self.hi), axis=-1)

    def intersects(self, other: Box) -> np.ndarray:
        """Whether each box meets ``other`` (closed: touching faces count), bool ``batch_shape``."""
        return np.all((self.lo <= other.hi) & (other.lo <= self.hi), axis=-1)

    # --- constructions ---------------------------------------------------------------
    def project(self, dims: Sequence[int]) -> Box:
        """The boxes on the components ``dims`` only, shape ``(*batch_shape, len(dims))``."""
        d = list(dims)
        return Box.unchecked(self.lo[..., d], self.hi[..., d])

    def read_only(self) -> Box:
        """A copy whose ``lo`` and ``hi`` arrays cannot be written (``ValueError``)."""
        return Box.unchecked(read_only_array(self.lo), read_only_array(self.hi))

    def hull(self, other: Box) -> Box:
        """Smallest box containing both ``self`` and ``other`` (element-wise, broadcast)."""
        return Box.unchecked(np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi))

    def inflate(self, margin) -> Box:
        """Grow by a non-negative margin (scalar or shape ``(n,)``) on every side."""
        m = np.asarray(margin, dtype=np.float64)
        if (m < 0).any():
            raise ValueError("inflation margin must be non-negative")
        with np.errstate(invalid="ignore"):  # inf - inf: Box names the NaN it makes
            lo, hi = self.lo - m, self.hi + m
        return Box(*widen(lo, hi))
