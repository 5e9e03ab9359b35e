"""Fused Numba kernel validating predicted box tubes (docs/methods.md §1, §3).

For each candidate's predicted boxes ``(L, n)`` it checks, step by step, the state
limits, known-safety (summed-area table over the not-free cells, ``2^d`` look-ups per
box, same conservative index rounding as :meth:`Grid.touching`) and ε-closeness to the
visited set (same test as :func:`~safe_explore.filters.sherpa.closeness.box_close`), stopping at
the shortest valid backup. With ``stop_first`` the scan ends at the first candidate that
has one (SHERPA); otherwise every candidate is scanned (OptiSHERPA).

The tubes are either given (any bounding model: ``roll`` :data:`ROLL_NONE`) or rolled out
*while* they are checked, each box from the previous one by the model's own compiled step,
so the boxes are bit-identical to ``rollout_arrays``: for an interval-linear model
(:data:`ROLL_LINEAR`) by :func:`~safe_explore.models.linear.box_step`, for the planar
quadrotor's validated enclosure (:data:`ROLL_QUADROTOR`) by its kernel
``_enclose_kernel`` on the one box (each box of that kernel is computed on its own, so a
one-box call gives the same bits as the batched ``step_arrays``), for a piecewise
interval-linear model (:data:`ROLL_PIECEWISE`, with the run-time monitor's pads when it is
inflated) by the step of its compiled rollout, written out in the loop. A candidate's boxes are
then computed only up to its verdict, about 30 % of a full rollout's boxes on the
continuous quadrotor (measured: 0.80 ms instead of 2.0 ms for 512 tubes × 20 boxes, and
0.06 ms instead of 1.6 ms with ``stop_first`` when the first candidate is valid).

Everything is written inline in one function on purpose: calling per-box helper
functions made the kernel about 8x slower in Numba (measured: 1.3 ms vs 0.17 ms for
512 tubes × 20 boxes; an inlined per-box check, ``inline="always"``, still 1.7x).
``test_fused_validation_matches_numpy_reference`` checks it against the NumPy path
(:meth:`KnowledgeMap.known_safe`, :meth:`VisitedSet.close`).
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from safe_explore.boxes import read_only_array
from safe_explore.models.linear import box_mid_rad, box_step
from safe_explore.models.piecewise import _cells_along
from safe_explore.models.planar_quadrotor_model import _enclose_kernel

#: ``roll`` of :func:`validate_tubes`: the tubes are given
ROLL_NONE = 0
#: ``roll``: rolled out by the interval-linear model's :func:`box_step`
ROLL_LINEAR = 1
#: ``roll``: rolled out by the planar quadrotor enclosure's compiled kernel
ROLL_QUADROTOR = 2
#: ``roll``: rolled out by a piecewise interval-linear model's compiled step (with the
#: monitor's pads when it is inflated)
ROLL_PIECEWISE = 3


@nb.njit(cache=True)
def validate_tubes(lo, hi, roll, lo0, hi0, seqs, am, ar, dlo, dhi, gamma, rel, absw, acts, qc,
                   qsub, pdims, edges, n_edges, known, pam, par, pdlo, pdhi, unk, pads, dims,
                   origin, cell, shape, sat, strides, lim_lo, lim_hi, pts, vdims, eps, min_len,
                   stop_first, out_len, out_safe, tol, wide):
    """Fill ``out_len[c]`` (shortest valid backup length, 0 = none, -1 = not scanned) and
    ``out_safe[c]`` (number of leading safe boxes) for tubes ``lo, hi`` ``(C, L, n)``.

    ``roll`` :data:`ROLL_NONE`: ``lo, hi`` hold the tubes; the rollout arguments are unused
    (pass :data:`NO_ROLLOUT`). Otherwise ``lo, hi`` (uninitialised) receive the boxes of the
    rollouts of ``seqs`` ``(C, L)`` from the start boxes ``lo0, hi0`` ``(K, n)``, ``C`` a
    multiple of ``K`` (each start box serves ``C / K`` consecutive candidates: ``K = C``
    one each, ``K = 1`` one for all), each up to its verdict: a candidate's leading safe
    boxes and the box that ends its scan; later boxes, and those of candidates not
    scanned, are set to the whole space ``[-inf, inf]`` (not computed).
    :data:`ROLL_LINEAR` steps with ``am, ar, dlo, dhi, gamma, rel, absw`` (with ``K = C``
    and ``seqs``, the arguments of ``models.linear._rollout_kernel``);
    :data:`ROLL_QUADROTOR` with the action table ``acts`` ``(n_actions, 2)``, the
    enclosure's constants ``qc`` and its RK4 sub-steps ``qsub``; :data:`ROLL_PIECEWISE`
    with a piecewise model's arrays ``pdims .. unk`` and ``gamma, rel, absw``
    (:meth:`~safe_explore.models.piecewise.PiecewiseIntervalModel.kernel_arrays`) and the
    monitor's ``pads`` ``(2, n)`` (empty: none), the step of
    ``models.piecewise._piecewise_rollout_kernel`` written out here (the same operations
    in the same order: the same bits, tested; edit both together). ``wide`` ``(len(vdims),)``
    or empty: a candidate's scan also ends (no backup) at a safe box wider than
    ``wide[k]`` on closeness component ``vdims[k]``, a box no later box can be ε-close
    after when the model's box widths never shrink along a rollout and ``wide[k]`` exceeds
    ``2 eps[k]`` by more than the rounding of the closeness test inside the state limits
    (:func:`cut_widths`); the lengths are unchanged, the safe steps of such candidates end
    there. ``tol``:
    :data:`~safe_explore.geometry.grid.INDEX_TOL`, passed in (Numba freezes a global into
    the cached code, keyed on this file only)."""
    n_c, horizon, n = lo.shape
    d = dims.shape[0]
    n_v = vdims.shape[0]
    n_p = pts.shape[0]
    i0 = np.empty(d, np.int64)  # scratch index ranges, reused for every box
    i1 = np.empty(d, np.int64)
    sm = np.empty(n)  # scratch midpoint and radius of the box a rollout step starts from
    sr = np.empty(n)
    m_in = acts.shape[1]
    b_lo = np.empty((1, n))  # scratch one-box batch of the quadrotor kernel
    b_hi = np.empty((1, n))
    b_u = np.empty((1, m_in))
    pd = pdims.shape[0]  # piecewise scratch: cell ranges, the clipped box, a cell's image
    p_first = np.empty(pd, np.int64)
    p_count = np.empty(pd, np.int64)
    p_clo = np.empty((1, n))
    p_chi = np.empty((1, n))
    p_tlo = np.empty((1, 1, n))
    p_thi = np.empty((1, 1, n))
    padded = pads.shape[0] > 0
    n_start = lo0.shape[0]
    done = np.zeros(n_c, np.int64)  # boxes computed per candidate (roll)
    g_first = 0  # the first candidate of the current start box's group
    found = False
    for c in range(n_c):
        n_done = 0  # boxes computed (roll)
        q0 = (c * n_start) // n_c if roll != ROLL_NONE else 0
        if c > 0 and q0 != ((c - 1) * n_start) // n_c:
            g_first = c
        if found:
            out_len[c] = -1
            out_safe[c] = -1
        else:
            out_len[c] = 0
            n_safe = 0
            j0 = 0
            if roll != ROLL_NONE:
                # shared prefix: an earlier candidate of this start box with the same first
                # actions has the same boxes there (the same operations on the same
                # operands), and the same verdicts on them; take the longest shared run of
                # its computed boxes
                p_best = 0
                c_best = -1
                for c2 in range(g_first, c):
                    p = 0
                    while p < done[c2] and seqs[c, p] == seqs[c2, p]:
                        p += 1
                    if p > p_best:
                        p_best = p
                        c_best = c2
                        if p == horizon:
                            break
                if c_best >= 0:
                    for j in range(p_best):
                        for k in range(n):
                            lo[c, j, k] = lo[c_best, j, k]
                            hi[c, j, k] = hi[c_best, j, k]
                    n_done = p_best
                    if p_best == done[c_best]:  # its verdict box too: the same verdict
                        j0 = horizon
                        out_len[c] = out_len[c_best]
                        n_safe = out_safe[c_best]
                    else:  # its boxes before its verdict box: safe, not ending the scan
                        j0 = p_best
                        n_safe = p_best
            for j in range(j0, horizon):
                if roll == ROLL_LINEAR:  # box j from box j - 1 (or the start box)
                    box_mid_rad(lo0, hi0, q0, lo, hi, c, j, sm, sr)
                    box_step(sm, sr, am, ar, dlo, dhi, seqs[c, j], gamma, rel, absw, lo, hi,
                             c, j)
                    n_done = j + 1
                elif roll == ROLL_QUADROTOR:  # the same, by the enclosure on one box
                    for k in range(n):
                        b_lo[0, k] = lo0[q0, k] if j == 0 else lo[c, j - 1, k]
                        b_hi[0, k] = hi0[q0, k] if j == 0 else hi[c, j - 1, k]
                    for k in range(m_in):
                        b_u[0, k] = acts[seqs[c, j], k]
                    nlo, nhi = _enclose_kernel(b_lo, b_hi, b_u, b_u, qc, qsub)
                    for k in range(n):
                        lo[c, j, k] = nlo[0, k]
                        hi[c, j, k] = nhi[0, k]
                    n_done = j + 1
                elif roll == ROLL_PIECEWISE:  # the hull of the images of the cells met
                    outside = False
                    per = 1
                    for t in range(pd):
                        dim = pdims[t]
                        lj = lo0[q0, dim] if j == 0 else lo[c, j - 1, dim]
                        hj = hi0[q0, dim] if j == 0 else hi[c, j - 1, dim]
                        p_first[t], p_count[t], out_t = _cells_along(edges[t], n_edges[t],
                                                                     lj, hj)
                        outside = outside or out_t
                        per *= p_count[t]
                    if outside:
                        per = 1
                    for p in range(per):
                        rem = p
                        flat = 0
                        mult = 1
                        unknown = outside
                        for k in range(n):
                            p_clo[0, k] = lo0[q0, k] if j == 0 else lo[c, j - 1, k]
                            p_chi[0, k] = hi0[q0, k] if j == 0 else hi[c, j - 1, k]
                        if not outside:
                            for t in range(pd - 1, -1, -1):
                                cnt = p_count[t]
                                idx = p_first[t] + rem % cnt
                                rem = rem // cnt
                                flat += idx * mult
                                mult *= n_edges[t] - 1
                                dim = pdims[t]
                                el = edges[t, idx]
                                eh = edges[t, idx + 1]
                                p_clo[0, dim] = p_clo[0, dim] if p_clo[0, dim] >= el else el
                                p_chi[0, dim] = p_chi[0, dim] if p_chi[0, dim] <= eh else eh
                            unknown = not known[flat]
                        if unknown:
                            for k in range(n):
                                p_tlo[0, 0, k] = unk[0, k]
                                p_thi[0, 0, k] = unk[1, k]
                        else:
                            box_mid_rad(p_clo, p_chi, 0, p_tlo, p_thi, 0, 0, sm, sr)
                            box_step(sm, sr, pam[flat], par[flat], pdlo[flat], pdhi[flat],
                                     seqs[c, j], gamma, rel, absw, p_tlo, p_thi, 0, 0)
                        for k in range(n):
                            if p == 0 or p_tlo[0, 0, k] < lo[c, j, k]:
                                lo[c, j, k] = p_tlo[0, 0, k]
                            if p == 0 or p_thi[0, 0, k] > hi[c, j, k]:
                                hi[c, j, k] = p_thi[0, 0, k]
                    if padded:  # InflatedModel: widen(hull_lo - pads[0], hull_hi + pads[1])
                        for k in range(n):
                            x = lo[c, j, k] - pads[0, k]
                            y = hi[c, j, k] + pads[1, k]
                            lo[c, j, k] = x if math.isinf(x) else x - (abs(x) * rel + absw)
                            hi[c, j, k] = y if math.isinf(y) else y + (abs(y) * rel + absw)
                    n_done = j + 1
                # --- state limits (written as the NumPy test: a NaN bound fails) ---
                ok = True
                for k in range(n):
                    if not (lo[c, j, k] >= lim_lo[k] and hi[c, j, k] <= lim_hi[k]):
                        ok = False
                if not ok:
                    break
                # --- known-safe: touched cells inside the grid and none not-free (the float
                # range is tested before the cast: ceil(ta) >= 0 iff ta > -1, floor(tb) < shape
                # iff tb < shape; a huge or NaN bound is outside) ---
                for k in range(d):
                    ta = (lo[c, j, dims[k]] - origin[k]) / cell[k] - 1.0 - tol
                    tb = (hi[c, j, dims[k]] - origin[k]) / cell[k] + tol
                    if not (ta > -1.0 and tb < shape[k]):
                        ok = False
                        break
                    i0[k] = math.ceil(ta)
                    i1[k] = math.floor(tb)
                if not ok:
                    break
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
                if total != 0:
                    break
                n_safe = j + 1
                if wide.shape[0]:  # too wide to be ε-close, now or later: no backup
                    for k in range(n_v):
                        if hi[c, j, vdims[k]] - lo[c, j, vdims[k]] > wide[k]:
                            ok = False
                            break
                    if not ok:
                        break
                # --- closeness: some v in [hi - eps, lo + eps] (pts sorted by column 0) ---
                if j + 1 < min_len or n_p == 0:
                    continue
                qa = hi[c, j, vdims[0]] - eps[0]
                qb = lo[c, j, vdims[0]] + eps[0]
                if qa > qb:
                    continue
                close = False
                p = 0  # first point with pts[p, 0] >= qa (binary search, no view)
                top = n_p
                while p < top:
                    mid = (p + top) // 2
                    if pts[mid, 0] < qa:
                        p = mid + 1
                    else:
                        top = mid
                while p < n_p and pts[p, 0] <= qb:
                    inside = True
                    for k in range(n_v):
                        x = pts[p, k]
                        if x < hi[c, j, vdims[k]] - eps[k] or x > lo[c, j, vdims[k]] + eps[k]:
                            inside = False
                            break
                    if inside:
                        close = True
                        break
                    p += 1
                if close:
                    out_len[c] = j + 1
                    break
            out_safe[c] = n_safe
            done[c] = n_done
            if stop_first and out_len[c] > 0:
                found = True
        if roll != ROLL_NONE:  # the boxes not computed: the whole space
            for j in range(n_done, horizon):
                for k in range(n):
                    lo[c, j, k] = -np.inf
                    hi[c, j, k] = np.inf


#: ``wide`` of :func:`validate_tubes` that cuts nothing
NO_CUT = np.zeros(0)


def cut_widths(eps: np.ndarray, vdims: np.ndarray, lim_lo: np.ndarray,
               lim_hi: np.ndarray) -> np.ndarray:
    """``wide`` of :func:`validate_tubes` for closeness radii ``eps`` on components
    ``vdims`` and the state limits ``lim_lo, lim_hi`` ``(n,)``: ``2 eps`` plus ``1e-9 (1 +
    |lim_lo| + |lim_hi| + eps)``, far above the rounding of ``hi - eps`` and ``lo + eps``
    for a box inside the limits (``inf`` where a limit is infinite: no cut). A box wider
    than this is wider than ``2 eps`` in exact arithmetic too, so no box at least as wide
    can pass the closeness test."""
    lo, hi = np.abs(lim_lo[vdims]), np.abs(lim_hi[vdims])
    return np.ascontiguousarray(2.0 * eps + 1e-9 * (1.0 + lo + hi + eps), dtype=np.float64)


#: the rollout arguments of :func:`validate_tubes`: ``roll, lo0, hi0, seqs, am, ar, dlo,
#: dhi, gamma, rel, absw, acts, qc, qsub, pdims, edges, n_edges, known, pam, par, pdlo, pdhi,
#: unk, pads``
Rollout = tuple[Any, ...]

_RO = read_only_array(np.zeros((0, 0)))  # an empty array typed as a model's arrays
_NO_CONSTS = np.zeros(0)
#: the linear model's step arguments, unused (a quadrotor rollout)
NO_LINEAR = (_RO, _RO, _RO, _RO, 0.0, 0.0, 0.0)
#: the quadrotor's step arguments, unused (a linear rollout or none)
NO_QUADROTOR = (_RO, _NO_CONSTS, 0)
#: the piecewise model's step arguments and pads, unused (typed as the model's arrays)
NO_PIECEWISE = (np.zeros(0, np.int64), np.zeros((0, 0)), np.zeros(0, np.int64),
                read_only_array(np.zeros(0, bool)), np.zeros((0, 0, 0)), np.zeros((0, 0, 0)),
                np.zeros((0, 0, 0)), np.zeros((0, 0, 0)), _RO, np.zeros((0, 0)))
#: the rollout arguments of :func:`validate_tubes` with ``roll`` :data:`ROLL_NONE`: empty
#: arrays typed as in a rollout (writable start boxes and sequences, the model's read-only
#: arrays), so one compiled version serves every mode
NO_ROLLOUT: Rollout = (ROLL_NONE, np.zeros((0, 0)), np.zeros((0, 0)),
                       np.zeros((0, 0), np.int64), *NO_LINEAR, *NO_QUADROTOR, *NO_PIECEWISE)
