"""Linear bounding model with interval matrices (METHODS.md §2a).

``s' = A s + B u(a) + c`` with ``A ∈ [A]``, ``B ∈ [B]``, ``c ∈ [c]`` (``c`` carries the
bounded disturbance). The image of a box is computed in midpoint–radius form
(Rump 1999): with ``[A] = Am ± Ar`` and ``[s] = sm ± sr``,

    [A][s] ⊆ Am sm ± (|Am| sr + Ar (|sm| + sr)),

plus an a-priori bound on the float64 rounding error of these sums, ``γ·(|Am||sm| + rad)``
with ``γ = 2 (n + 3) eps`` (twice the standard ``γ_{n+3}``, so it also covers the rounding
of a plant that evaluates ``A s + B u + c`` in float64), and a final outward widening.
The hot loops are Numba kernels: one step for a batch and a whole rollout.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from safe_explore.interval import ABS_WIDEN, EPS, REL_WIDEN, widen
from safe_explore.models.base import BoundingModel


def _as_interval_matrix(lo, hi, shape, name):
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != shape or hi.shape != shape:
        raise ValueError(f"{name} bounds must have shape {shape}, got {lo.shape} and {hi.shape}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"{name} bounds must be finite")
    if (lo > hi).any():
        raise ValueError(f"{name} has lower bound above upper bound")
    return lo, hi


def _mid_rad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint and radius with ``[m - r, m + r] ⊇ [lo, hi]`` in float64."""
    m = 0.5 * (lo + hi)
    r = np.maximum(hi - m, m - lo)
    return m, r * (1.0 + 4.0 * EPS) + ABS_WIDEN


@nb.njit(cache=True, inline="always")
def _affine_box(slo, shi, am, ar, dlo, dhi, gamma, olo, ohi):
    n = am.shape[0]
    for i in range(n):
        c = 0.0
        r = 0.0
        mag = 0.0
        for j in range(n):
            sm = 0.5 * (slo[j] + shi[j])
            sr = max(shi[j] - sm, sm - slo[j])
            asm = abs(sm)
            aam = abs(am[i, j])
            c += am[i, j] * sm
            r += aam * sr + ar[i, j] * (asm + sr)
            mag += aam * asm
        err = gamma * (mag + r) + ABS_WIDEN
        lo = c - r - err + dlo[i]
        hi = c + r + err + dhi[i]
        olo[i] = lo - (abs(lo) * REL_WIDEN + ABS_WIDEN)
        ohi[i] = hi + (abs(hi) * REL_WIDEN + ABS_WIDEN)


@nb.njit(cache=True)
def _step_kernel(lo, hi, act, am, ar, dlo, dhi, gamma, out_lo, out_hi):
    for k in range(lo.shape[0]):
        a = act[k]
        _affine_box(lo[k], hi[k], am, ar, dlo[a], dhi[a], gamma, out_lo[k], out_hi[k])


@nb.njit(cache=True)
def _rollout_kernel(lo0, hi0, seqs, am, ar, dlo, dhi, gamma, out_lo, out_hi):
    n_seq, horizon = seqs.shape
    for k in range(n_seq):
        a = seqs[k, 0]
        _affine_box(lo0[k], hi0[k], am, ar, dlo[a], dhi[a], gamma, out_lo[k, 0], out_hi[k, 0])
        for j in range(1, horizon):
            a = seqs[k, j]
            _affine_box(out_lo[k, j - 1], out_hi[k, j - 1], am, ar, dlo[a], dhi[a], gamma,
                        out_lo[k, j], out_hi[k, j])


class LinearIntervalModel(BoundingModel):
    """``s' ∈ [A] s + [B] u(a) + [c]`` for a finite action set.

    Args:
        A_lo, A_hi: ``(n, n)`` bounds of the state matrix.
        B_lo, B_hi: ``(n, m)`` bounds of the input matrix.
        c_lo, c_hi: ``(n,)`` bounds of the affine term (disturbances, gravity offsets).
        actions: ``(n_actions, m)`` action vectors.
        dt: time step (s), for metadata.
    """

    def __init__(self, A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, actions, dt: float) -> None:
        A_lo = np.asarray(A_lo, dtype=np.float64)
        n = A_lo.shape[0] if A_lo.ndim == 2 else -1
        if A_lo.ndim != 2 or A_lo.shape[1] != n:
            raise ValueError(f"A must be square, got shape {A_lo.shape}")
        actions = np.asarray(actions, dtype=np.float64)
        super().__init__(n, actions, dt)
        m = self.actions.shape[1]
        self.A_lo, self.A_hi = _as_interval_matrix(A_lo, A_hi, (n, n), "A")
        self.B_lo, self.B_hi = _as_interval_matrix(B_lo, B_hi, (n, m), "B")
        self.c_lo, self.c_hi = _as_interval_matrix(c_lo, c_hi, (n,), "c")
        self._am, self._ar = _mid_rad(self.A_lo, self.A_hi)
        # per-action interval of B u + c, computed once with outward rounding
        bm, br = _mid_rad(self.B_lo, self.B_hi)
        u = self.actions
        centre = u @ bm.T
        rad = np.abs(u) @ br.T + (2 * (m + 3) * EPS) * (np.abs(u) @ (np.abs(bm) + br).T)
        dlo, dhi = widen(centre - rad + self.c_lo, centre + rad + self.c_hi)
        self._dlo, self._dhi = widen(dlo, dhi)
        self._gamma = 2.0 * (n + 3) * EPS

    def step_arrays(self, lo, hi, action_idx):
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        out_lo = np.empty_like(lo)
        out_hi = np.empty_like(hi)
        _step_kernel(lo, hi, np.ascontiguousarray(action_idx, dtype=np.int64), self._am,
                     self._ar, self._dlo, self._dhi, self._gamma, out_lo, out_hi)
        return out_lo, out_hi

    def rollout_arrays(self, lo0, hi0, sequences):
        n_seq, horizon = sequences.shape
        out_lo = np.empty((n_seq, horizon, self.state_dim))
        out_hi = np.empty_like(out_lo)
        if horizon:
            _rollout_kernel(np.ascontiguousarray(lo0, dtype=np.float64),
                            np.ascontiguousarray(hi0, dtype=np.float64),
                            np.ascontiguousarray(sequences, dtype=np.int64), self._am, self._ar,
                            self._dlo, self._dhi, self._gamma, out_lo, out_hi)
        return out_lo, out_hi

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(A_lo=self.A_lo.tolist(), A_hi=self.A_hi.tolist(), B_lo=self.B_lo.tolist(),
                 B_hi=self.B_hi.tolist(), c_lo=self.c_lo.tolist(), c_hi=self.c_hi.tolist(),
                 actions=self.actions.tolist())
        return d
