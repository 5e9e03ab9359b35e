"""Visited safe set and the closeness condition (docs/methods.md §3).

A box ``[s]`` is *ε-close* when some visited safe state ``v ∈ V`` has
``[s] ⊆ [v − ε, v + ε]`` on the components where ``ε`` is finite; equivalently
``v ∈ [hi − ε, lo + ε]``. ``V`` is kept sorted along its first constrained component, so
a query is a binary search for the slab ``[hi_0 − ε_0, lo_0 + ε_0]`` followed by a scan of
the (few) points in it, in a Numba kernel over the whole batch.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def box_close(lo, hi, pts, vdims, eps):
    """Whether some row of ``pts`` (sorted by column 0) lies in ``[hi − ε, lo + ε]``."""
    n_p = pts.shape[0]
    if n_p == 0:
        return False
    a = hi[vdims[0]] - eps[0]
    b = lo[vdims[0]] + eps[0]
    if a > b:
        return False
    start = np.searchsorted(pts[:, 0], a, side="left")
    for p in range(start, n_p):
        if pts[p, 0] > b:
            break
        ok = True
        for k in range(vdims.shape[0]):
            x = pts[p, k]
            if x < hi[vdims[k]] - eps[k] or x > lo[vdims[k]] + eps[k]:
                ok = False
                break
        if ok:
            return True
    return False



@nb.njit(cache=True)
def _close_kernel(qlo, qhi, mask, pts, vdims, eps, out):
    for q in range(qlo.shape[0]):
        out[q] = mask[q] and box_close(qlo[q], qhi[q], pts, vdims, eps)


class VisitedSet:
    """Growing set ``V`` of visited safe states with batched ε-closeness queries.

    Args:
        epsilon: ``(n,)`` closeness radii; ``np.inf`` leaves a component unconstrained.
        resolution: a state is stored only if no stored state lies within
            ``resolution · ε`` of it (component-wise), so ``V`` is kept as a net of the
            visited states; 0 stores every state. Closeness to the net implies closeness
            to all visited states (conservative), and queries stay fast as ``V`` grows.
    """

    def __init__(self, epsilon: np.ndarray, resolution: float = 0.0) -> None:
        if not 0.0 <= resolution < 1.0:
            raise ValueError("visited-set resolution must lie in [0, 1)")
        self.resolution = float(resolution)
        eps = np.asarray(epsilon, dtype=np.float64).reshape(-1)
        if (eps <= 0).any() or np.isnan(eps).any():
            raise ValueError("closeness epsilon must be positive (use inf to ignore a component)")
        self.dims = np.flatnonzero(np.isfinite(eps))
        if self.dims.size == 0:
            raise ValueError("closeness epsilon must constrain at least one component")
        self.epsilon = eps
        self.eps_constrained = np.ascontiguousarray(eps[self.dims])
        self._points: list[np.ndarray] = []
        self._sorted = np.empty((0, self.dims.size))
        self._dirty = False

    def __len__(self) -> int:
        return len(self._points)

    def clear(self) -> None:
        """Empty the visited set."""
        self._points.clear()
        self._sorted = np.empty((0, self.dims.size))
        self._dirty = False

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` stored states (undo later :meth:`add` calls)."""
        if n < len(self._points):
            del self._points[n:]
            if self._points:
                self._dirty = True
            else:
                self.clear()

    def add(self, state: np.ndarray) -> bool:
        """Store a visited state; returns False when the net already covers it."""
        p = np.asarray(state, dtype=np.float64)
        if self.resolution and self._points:
            q = p[None, :]
            if self.close(q, q, eps_scale=self.resolution)[0]:
                return False
        self._points.append(p[self.dims].copy())
        self._dirty = True
        return True

    @property
    def points(self) -> np.ndarray:
        """Visited states on the constrained components, sorted by the first, ``(|V|, k)``."""
        if self._dirty:
            pts = np.asarray(self._points)
            self._sorted = np.ascontiguousarray(pts[np.argsort(pts[:, 0], kind="stable")])
            self._dirty = False
        return self._sorted

    def close(self, lo: np.ndarray, hi: np.ndarray, mask: np.ndarray | None = None,
              eps_scale: float = 1.0) -> np.ndarray:
        """ε-closeness of boxes ``(N, n)``; rows where ``mask`` is False return False."""
        lo = np.atleast_2d(lo)
        hi = np.atleast_2d(hi)
        n = lo.shape[0]
        out = np.zeros(n, dtype=bool)
        if not self._points or n == 0:
            return out
        m = np.ones(n, dtype=bool) if mask is None else np.ascontiguousarray(mask, dtype=bool)
        _close_kernel(np.ascontiguousarray(lo), np.ascontiguousarray(hi), m, self.points,
                      self.dims, self.eps_constrained * eps_scale, out)
        return out
