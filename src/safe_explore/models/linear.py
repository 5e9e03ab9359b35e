"""Linear bounding model with interval matrices (docs/methods.md §2a).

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


@nb.njit(cache=True)
def _rollout_kernel(lo0, hi0, seqs, am, ar, dlo, dhi, gamma, out_lo, out_hi):
    """Boxes after each action of ``seqs`` ``(N, L)`` from ``lo0, hi0`` ``(N, n)``.

    Written as one loop nest (a per-box helper function was ~3x slower in Numba).
    """
    n_seq, horizon = seqs.shape
    n = am.shape[0]
    sm = np.empty(n)
    sr = np.empty(n)
    for q in range(n_seq):
        for j in range(horizon):
            for k in range(n):
                slo = lo0[q, k] if j == 0 else out_lo[q, j - 1, k]
                shi = hi0[q, k] if j == 0 else out_hi[q, j - 1, k]
                m = 0.5 * (slo + shi)
                sm[k] = m
                sr[k] = max(shi - m, m - slo)
            act = seqs[q, j]
            for i in range(n):
                c = 0.0
                r = 0.0
                mag = 0.0
                for k in range(n):
                    asm = abs(sm[k])
                    aam = abs(am[i, k])
                    c += am[i, k] * sm[k]
                    r += aam * sr[k] + ar[i, k] * (asm + sr[k])
                    mag += aam * asm
                err = gamma * (mag + r) + ABS_WIDEN
                lo = c - r - err + dlo[act, i]
                hi = c + r + err + dhi[act, i]
                out_lo[q, j, i] = lo - (abs(lo) * REL_WIDEN + ABS_WIDEN)
                out_hi[q, j, i] = hi + (abs(hi) * REL_WIDEN + ABS_WIDEN)


class LinearIntervalModel(BoundingModel):
    """``s' ∈ [A] s + [B] u(a) + [c]`` for a finite action set.

    Args:
        A_lo: ``(n, n)`` lower bound of the state matrix.
        A_hi: ``(n, n)`` upper bound of the state matrix.
        B_lo: ``(n, m)`` lower bound of the input matrix.
        B_hi: ``(n, m)`` upper bound of the input matrix.
        c_lo: ``(n,)`` lower bound of the affine term (disturbances, gravity offsets).
        c_hi: ``(n,)`` upper bound of the affine term.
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
        a = np.ascontiguousarray(action_idx, dtype=np.int64).reshape(-1, 1)
        out_lo, out_hi = self.rollout_arrays(lo, hi, a)
        return out_lo[:, 0], out_hi[:, 0]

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
