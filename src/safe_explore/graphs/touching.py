"""``Grid.touching`` for one axis of one image box, inside the graph kernels (inlined).

:func:`touching_range` widens ``[x, y]`` outward (``interval.REL_WIDEN``, ``ABS_WIDEN``:
``rel``, ``absw``) and returns the inclusive, unclipped range of cell indices it touches
along an axis of origin ``o`` and cell width ``h`` (``grid.INDEX_TOL``: ``tol``);
:func:`clip_range` clips a range to ``0..top`` and says whether the box left the grid.
The float operations are ``Grid.touching``'s, in its order, so every kernel that uses them
(accelerated and compact generation, the certified filter's rebuild template) gives the
same indices bit for bit. The constants are arguments, not globals: Numba freezes a global
into the cached code, keyed on the calling file only.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def touching_range(x, y, o, h, rel, absw, tol):
    """``(i0, i1)`` (``int64``, inclusive, unclipped) of the cells touching ``[x, y]``
    widened outward by ``|·|·rel + absw``."""
    x = x - (abs(x) * rel + absw)
    y = y + (abs(y) * rel + absw)
    return (np.int64(np.ceil((x - o) / h - 1.0 - tol)),
            np.int64(np.floor((y - o) / h + tol)))


@nb.njit(cache=True, inline="always")
def clip_range(i0, i1, top):
    """``(i0, i1, out)``: the range clipped to ``0..top``; ``out`` when it reached past
    either end (an image leaving the grid)."""
    out = False
    if i0 < 0:
        out = True
        i0 = 0
    elif i0 > top:
        i0 = top
    if i1 > top:
        out = True
        i1 = top
    elif i1 < 0:
        i1 = 0
    return i0, i1, out


@nb.njit(cache=True, inline="always")
def action_ranges(blo, bhi, dlo, dhi, a, origin, h, rel, absw, tol, top, e0, e1):
    """Clipped ranges ``e0, e1`` ``(d,)`` of the image box ``[blo + dlo[a], bhi + dhi[a]]``
    (a cell box plus action ``a``'s input term) along every axis (:func:`touching_range`,
    :func:`clip_range`); returns whether the image left the grid."""
    o = False
    for i in range(blo.shape[0]):
        i0, i1 = touching_range(blo[i] + dlo[a, i], bhi[i] + dhi[a, i], origin[i], h[i],
                                rel, absw, tol)
        i0, i1, oi = clip_range(i0, i1, top[i])
        o = o or oi
        e0[i] = i0
        e1[i] = i1
    return o
