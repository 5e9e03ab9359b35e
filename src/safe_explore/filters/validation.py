"""Fused Numba kernel validating predicted box tubes (METHODS.md §1, §3).

For each candidate's predicted boxes ``(L, n)`` it checks, step by step, the state
limits, known-safety (summed-area table over the not-free cells, ``2^d`` look-ups per
box, same conservative index rounding as :meth:`Grid.touching`) and ε-closeness to the
visited set, stopping at the shortest valid backup. With ``stop_first`` the scan ends at
the first candidate that has one (SHERPA); otherwise every candidate is scanned
(OptiSHERPA).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safe_explore.filters.closeness import box_close as _box_close
from safe_explore.perception.grid import INDEX_TOL


@nb.njit(cache=True, inline="always")
def _box_safe(lo, hi, dims, origin, cell, shape, sat, strides, lim_lo, lim_hi):
    n = lo.shape[0]
    for k in range(n):
        if lo[k] < lim_lo[k] or hi[k] > lim_hi[k]:
            return False
    d = dims.shape[0]
    i0 = np.empty(d, np.int64)
    i1 = np.empty(d, np.int64)
    for k in range(d):
        t_lo = (lo[dims[k]] - origin[k]) / cell[k]
        t_hi = (hi[dims[k]] - origin[k]) / cell[k]
        a = math.ceil(t_lo - 1.0 - INDEX_TOL)
        b = math.floor(t_hi + INDEX_TOL)
        if a < 0 or b >= shape[k]:
            return False
        i0[k] = a
        i1[k] = b
    total = 0
    for corner in range(1 << d):
        idx = 0
        ones = 0
        for k in range(d):
            if (corner >> k) & 1:
                idx += (i1[k] + 1) * strides[k]
                ones += 1
            else:
                idx += i0[k] * strides[k]
        if (d - ones) % 2 == 0:
            total += sat[idx]
        else:
            total -= sat[idx]
    return total == 0


@nb.njit(cache=True)
def validate_tubes(lo, hi, dims, origin, cell, shape, sat, strides, lim_lo, lim_hi, pts, vdims,
                   eps, min_len, stop_first, out_len, out_safe):
    """Fill ``out_len[c]`` (shortest valid backup length, 0 = none, -1 = not scanned) and
    ``out_safe[c]`` (number of leading safe boxes) for tubes ``lo, hi`` ``(C, L, n)``."""
    n_c, horizon, _ = lo.shape
    found = False
    for c in range(n_c):
        if found:
            out_len[c] = -1
            out_safe[c] = -1
            continue
        out_len[c] = 0
        n_safe = 0
        for j in range(horizon):
            if not _box_safe(lo[c, j], hi[c, j], dims, origin, cell, shape, sat, strides,
                             lim_lo, lim_hi):
                break
            n_safe = j + 1
            if j + 1 >= min_len and _box_close(lo[c, j], hi[c, j], pts, vdims, eps):
                out_len[c] = j + 1
                break
        out_safe[c] = n_safe
        if stop_first and out_len[c] > 0:
            found = True
