"""The odometer over an index box of a grid: every multi-index ``cur`` with
``lo[v, a, k] <= cur[k] <= hi[v, a, k]`` (inclusive, as the graph's image boxes; ``lo``,
``hi`` ``(V, A, d)``, or ``(B, 1, d)`` for explicit boxes) for the first ``n`` axes, in C
order, with its flat offset ``f = Σ_k cur[k] · strd[k]`` kept up to date.

Used inside the graph kernels (inlined, so the loops compile as if written out; the box is
named by its indices, not passed as a view: a view per box costs a reference count, 1.6x
the level engine's re-sweep)::

    f = box_start(lo, v, a, strd, cur, n)
    while True:
        ...  # read cell f
        f = box_next(lo, hi, v, a, strd, cur, n, f)
        if f < 0:
            break
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def box_start(lo, v, a, strd, cur, n):
    """``cur[:n] = lo[v, a, :n]``; returns the flat offset of that corner (``int64``)."""
    f = np.int64(0)
    for k in range(n):
        cur[k] = lo[v, a, k]
        f += cur[k] * strd[k]
    return f


@nb.njit(cache=True, inline="always")
def box_next(lo, hi, v, a, strd, cur, n, f):
    """Advance ``cur[:n]`` to the next index of the box ``lo[v, a]..hi[v, a]`` (last axis
    fastest) and return its flat offset, or ``-1`` after the last one (``cur`` back at
    ``lo``)."""
    k = n - 1
    while k >= 0:
        if cur[k] < hi[v, a, k]:
            cur[k] += 1
            return f + strd[k]
        f -= (cur[k] - lo[v, a, k]) * strd[k]
        cur[k] = lo[v, a, k]
        k -= 1
    return np.int64(-1)
