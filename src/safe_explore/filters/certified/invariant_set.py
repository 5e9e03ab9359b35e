"""Robust invariant polytopes of a quantised linear hold law (docs/methods.md §10, F-16).

For a linear interval model ``x' ∈ [A] x + [B] u + [c]`` and a :class:`HoldLaw`
``u = Q(−K z)`` (quantised, scalar) or ``u = −K z`` (continuous, ``K`` ``(m, n)``),
``z = x[dims] − h₀ e_hold`` (or ``x[dims] − E h₀`` over a hold *box* of several axes,
:attr:`~safe_explore.models.hold_law.HoldLaw.hold_axes`), this module builds a symmetric
polytope

    P = { z : |v_j · z| ≤ h_j,  j = 1..J }

such that, for every hold value ``h₀`` in the law's range, ``P + h₀ e_hold`` is robustly
invariant under the law and lies inside the law's safe box. The rows are ``u M^k``
(``M = A_mid − B_mid K``, ``k = 0..L``) for a set ``U`` of base directions (unit vectors,
the rows of ``K``, and sign patterns of the rows of ``rad [A]``), plus the left eigenvectors of
the slow real modes of ``M``. Each row's image ``v_j M`` is bounded by a *successor*: the
row ``u M^{k+1}`` for ``k < L``, and for the last block and the eigen-rows a combination of
eigen-rows; what remains is bounded by the box hull of ``P`` (its unit-vector rows). The
bounds ``h_j`` are the supports of the minimal invariant set of ``M`` under the summed
disturbance, inflated by ``1 + eta``; the uncertainty term ``rad[A] |z|`` is bounded on
``P`` itself through the sign-pattern rows and found by a fixed-point iteration.

:func:`~safe_explore.filters.certified.invariant_check.check_invariant_polytope` re-verifies a
polytope from its arrays and the model alone.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import zipfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import cast

import numba as nb
import numpy as np

from safe_explore.io import CorruptFileError, atomic_write_with
from safe_explore.models.hold_law import HoldLaw, quantiser_bounds
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel

#: successor code of a last-block row (bounded by a combination of eigen-rows)
TAIL = -1
#: successor code of an eigen-row (bounded by its own multiple)
EIGEN = -2
#: successor code of a row of the slow-plane polygon (bounded by its two neighbours)
POLYGON = -3
#: relative slack of each chain step ``h_k − h_{k+1} = (1 + CHAIN_SLACK) |v_k| (d + w)``
CHAIN_SLACK = 1e-3
#: share of each safe limit the raised chains keep off it
LIMIT_MARGIN = 0.02
#: rows of the polygon in the plane of the two slowest real modes (half-turn)
POLYGON_ROWS = 1024
#: eigen-rows are taken for real modes of ``M`` with ``|λ|`` above this
EIGEN_THRESHOLD = 0.9
#: an entry of ``rad [A]`` enters the sign patterns when it carries at least this share of
#: its row's uncertainty over the box hull (the rest is bounded through the box hull)
SIGN_SHARE = 1e-2


class SynthesisError(ValueError):
    """No invariant polytope for this model and law (the message says which check failed)."""


def interval_parts(model: LinearIntervalModel, law: HoldLaw):
    """Midpoint/radius parts of ``model`` restricted to the law's components.

    Returns ``(Am, Ar, Bm, Br, c_abs, hold_offset)``: ``(n, n)``, ``(n, n)``, ``(n, m)``,
    ``(n, m)``, ``(n,)`` (``|c|`` bound over all actions' constant terms) and ``(n,)`` (the
    bound ``Σ_k max|h₀_k| · |A e_k − e_k|`` over the hold axes ``k``). Raises
    ``ValueError`` when components outside ``dims`` feed the law's components, or the
    model's input dimension is not the law's.
    """
    if not isinstance(model, LinearIntervalModel):
        raise TypeError(f"an invariant polytope needs a LinearIntervalModel, got "
                        f"{type(model).__name__}")
    m = law.gain_matrix.shape[0]
    if model.actions.shape[1] != m:
        raise ValueError(f"the law has {m} inputs, the model {model.actions.shape[1]}")
    d = list(law.dims)
    if max(d) >= model.state_dim:
        raise ValueError(f"law dims {law.dims} outside the model's {model.state_dim} states")
    others = [i for i in range(model.state_dim) if i not in d]
    if others and (np.any(model.A_lo[np.ix_(d, others)] != 0)
                   or np.any(model.A_hi[np.ix_(d, others)] != 0)):
        raise ValueError(f"state components {others} feed the law's components {law.dims}: "
                         "the certificate must cover them")
    lo, hi = model.A_lo[np.ix_(d, d)], model.A_hi[np.ix_(d, d)]
    Am, Ar = 0.5 * (lo + hi), 0.5 * (hi - lo)
    Bm = 0.5 * (model.B_lo[d, :] + model.B_hi[d, :])
    Br = 0.5 * (model.B_hi[d, :] - model.B_lo[d, :])
    c_abs = np.maximum(np.abs(model.c_lo[d]), np.abs(model.c_hi[d]))
    hold_offset = np.zeros(len(d))
    h_lo, h_hi = law.hold_box
    for k, ax in enumerate(law.hold_axes):
        e = np.eye(len(d))[ax]
        h_max = max(abs(h_lo[k]), abs(h_hi[k]))
        hold_offset = hold_offset + h_max * (np.abs(Am[:, ax] - e) + Ar[:, ax])
    return Am, Ar, Bm, Br, c_abs, hold_offset


def disturbance_bound(model: LinearIntervalModel, law: HoldLaw) -> np.ndarray:
    """Per-step bound ``d`` ``(n,)`` on everything but ``M z`` and ``rad[A] |z|``.

    ``rad B · u_max + |mid B| · q + |c| + Σ_k max|h₀_k| · |A e_k − e_k|`` with
    ``(q, u_max)`` ``(m,)`` the quantiser's bounds inside ``|K z| ≤ kappa``
    (:func:`law_input_bounds`).
    """
    _, _, Bm, Br, c_abs, hold_offset = interval_parts(model, law)
    q, u_max = law_input_bounds(model, law)
    return Br @ u_max + np.abs(Bm) @ q + c_abs + hold_offset


def law_input_bounds(model: LinearIntervalModel, law: HoldLaw
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(q, u_max)`` ``(m,)``: per input, the bound of the quantisation error and of the
    model input inside ``|K_i z| ≤ kappa_i`` (a continuous law: ``q = 0``,
    ``u_max = kappa``)."""
    if not law.quantised:
        return np.zeros(law.kappas.size), law.kappas.copy()
    q, u_max = quantiser_bounds(model.actions[:, 0], float(law.kappas[0]))
    return np.array([q]), np.array([u_max])


@dataclass(frozen=True, eq=False)
class InvariantPolytope:
    """A certified invariant polytope ``P = {z : |V z| ≤ h}`` of a :class:`HoldLaw`.

    ``rows`` ``(J, n)``; ``bounds`` ``(J,)``; ``successor`` ``(J,)``: the row bounding
    ``rows[j] M`` (its index), :data:`TAIL` (a combination of eigen-rows and polygon rows),
    :data:`EIGEN` (the row itself: an eigen-row) or :data:`POLYGON` (the two polygon rows
    around its image). ``law``: the law, ``n = len(law.dims)``. ``cells``: for a
    polytope of a :class:`~safe_explore.models.piecewise.PiecewiseIntervalModel`, the flat
    indices of the cells whose hull model it was built for (it must meet no other cell:
    :func:`synthesise_piecewise_invariant_polytope`); None for a single linear model.
    """

    rows: np.ndarray
    bounds: np.ndarray
    successor: np.ndarray
    law: HoldLaw
    cells: np.ndarray | None = None

    @property
    def n_rows(self) -> int:
        """Number of rows ``J``."""
        return int(self.rows.shape[0])

    def hold_interval(self, center: np.ndarray, radius: np.ndarray) -> tuple[float, float]:
        """Hold values ``h₀`` (in the law's range) with ``box ⊆ P + h₀ e_hold``.

        ``center``, ``radius`` ``(n,)``: the box ``[center ± radius]`` of ``x[dims]``.
        Returns ``(lo, hi)``; empty when ``lo > hi``. Each row ``j`` allows the ``h₀`` with
        ``|v_j · (center − h₀ e_hold)| + |v_j| · radius ≤ h_j`` (less a relative rounding
        margin of 1e-12); the result intersects them with the range.
        """
        lo, hi = self.hold_intervals(np.reshape(center, (1, -1)), np.reshape(radius, (1, -1)))
        return float(lo[0]), float(hi[0])

    def hold_intervals(self, centers: np.ndarray, radii: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`hold_interval` for a batch: ``centers``, ``radii`` ``(N, n)`` → ``(N,)``×2
        (a Numba loop over the rows that stops at the first row a box cannot meet)."""
        if len(self.law.hold_axes) != 1:
            raise ValueError("hold_intervals is for one hold axis; use hold_points")
        C = np.ascontiguousarray(centers, dtype=np.float64)
        R = np.ascontiguousarray(radii, dtype=np.float64)
        lo, hi = cast(tuple[float, float], self.law.hold_range)
        out_lo = np.empty(C.shape[0])
        out_hi = np.empty(C.shape[0])
        _hold_kernel(self.rows, self._abs_rows, self.bounds, self.law.hold_axes[0],
                     float(lo), float(hi), C, R, out_lo, out_hi)
        return out_lo, out_hi

    def hold_points(self, centers: np.ndarray, radii: np.ndarray, prefer: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Hold values ``h₀`` ``(N, p)`` of the hold box with ``box_i ⊆ P + E h₀`` and
        whether one was found ``(N,)`` (any number of hold axes).

        ``centers``, ``radii`` ``(N, n)``; ``prefer`` ``(N, p)``: the wanted hold values.
        Each row ``j`` is the slab ``|v_j · c − (v_j E) h₀| ≤ h_j − |v_j| · r`` (less the
        relative margin 1e-12 of :meth:`hold_interval`). The rows touching one hold axis
        cut an interval of it (exact); the rows touching several are tested at candidate
        points (``prefer`` clipped into the intervals, then their centre): sound, and exact
        when no row touches two hold axes (the planar quadrotor's rows: its ``x`` and ``z``
        chains are decoupled); a Numba loop. Rows implied by the box hull
        (``|v_j| · b ≤ h_j (1 − 1e-9)``, ``b`` the unit rows' bounds, which are kept) are
        skipped: a box meeting the unit rows meets them.
        """
        C = np.ascontiguousarray(centers, dtype=np.float64)
        R = np.ascontiguousarray(radii, dtype=np.float64)
        pref = np.ascontiguousarray(prefer, dtype=np.float64).reshape(C.shape[0], -1)
        V, absV, VT, absVT, h, touch, lo, hi = self._box_rows
        out = np.empty((C.shape[0], lo.size))
        ok = np.empty(C.shape[0], dtype=np.bool_)
        _hold_box_kernel(V, absV, VT, absVT, h, touch,
                         np.asarray(self.law.hold_axes, dtype=np.int64), lo, hi, C, R, pref,
                         out, ok)
        return out, ok

    def hold_points_of_states(self, lo1: np.ndarray, hi1: np.ndarray, lim_lo: np.ndarray,
                              lim_hi: np.ndarray, prefer: np.ndarray) -> np.ndarray:
        """:meth:`hold_points` for state boxes ``[lo1, hi1]`` ``(K, n_state)`` (e.g. one-step
        images), also requiring them inside the state limits ``[lim_lo, lim_hi]``
        ``(n_state,)``: ``(K, p)`` hold values, NaN rows where none exists. ``prefer``
        ``(p,)``: the wanted hold value. The centre and radius on the law's components are
        those of :meth:`hold_interval`'s callers (``c = (lo + hi)/2``,
        ``r = max(hi − c, c − lo)``), computed in one compiled pass."""
        V, absV, VT, absVT, h, touch, lo, hi = self._box_rows
        consts = self.__dict__.get("_state_consts")
        if consts is None:
            consts = (np.asarray(self.law.dims, dtype=np.int64),
                      np.asarray(self.law.hold_axes, dtype=np.int64))
            object.__setattr__(self, "_state_consts", consts)
        # one compiled call (no per-call NumPy temporaries): the same two kernels
        return _states_hold_kernel(np.ascontiguousarray(lo1, dtype=np.float64),
                                   np.ascontiguousarray(hi1, dtype=np.float64),
                                   np.ascontiguousarray(lim_lo, dtype=np.float64),
                                   np.ascontiguousarray(lim_hi, dtype=np.float64),
                                   consts[0], np.asarray(prefer, dtype=np.float64).reshape(-1),
                                   V, absV, VT, absVT, h, touch, consts[1], lo, hi)

    @property
    def _box_rows(self):
        """:meth:`hold_points`' rows ``V`` (those not implied by the box hull), ``|V|``, their
        transposes (C order), the bounds, the hold axis each touches (−1: none, −2:
        several) and the hold box."""
        c = self.__dict__.get("_box_cache")
        if c is None:
            n = len(self.law.dims)
            eye = np.eye(n)
            b = np.array([self.bounds[np.all(self.rows == eye[i], axis=1)].min()
                          for i in range(n)])
            hull = np.abs(self.rows) @ b
            keep = np.flatnonzero(~(hull <= self.bounds * (1.0 - 1e-9)))
            # the unit rows first (most boxes outside P leave its box hull), then the rows
            # cutting deepest into the box hull (a box outside P fails sooner; the test's
            # result does not depend on the order: it takes minima and maxima of the rows'
            # bounds and requires every row)
            unit = np.array([bool(np.count_nonzero(self.rows[j]) == 1) for j in keep])
            keep = keep[np.lexsort((self.bounds[keep] / hull[keep], ~unit))]
            V = np.ascontiguousarray(self.rows[keep])
            nz = V[:, list(self.law.hold_axes)] != 0.0
            touch = np.where(nz.sum(axis=1) == 0, -1,
                             np.where(nz.sum(axis=1) > 1, -2, np.argmax(nz, axis=1)))
            lo, hi = self.law.hold_box
            absV = np.abs(V)
            c = (V, absV, np.ascontiguousarray(V.T), np.ascontiguousarray(absV.T),
                 np.ascontiguousarray(self.bounds[keep]), touch.astype(np.int64), lo, hi)
            object.__setattr__(self, "_box_cache", c)
        return c

    @property
    def _abs_rows(self) -> np.ndarray:
        a = self.__dict__.get("_abs_cache")
        if a is None:
            a = np.abs(self.rows)
            object.__setattr__(self, "_abs_cache", a)
        return a

    def footprint(self) -> tuple[np.ndarray, np.ndarray]:
        """Box hull ``(lo, hi)`` ``(n,)`` of the certified set ``⋃_{h₀} P + h₀ e_hold`` on
        the law's components (state units): the unit rows' bounds, the hold range added
        on the hold axis."""
        n = len(self.law.dims)
        eye = np.eye(n)
        b = np.empty(n)
        for i in range(n):
            hit = np.flatnonzero(np.all(self.rows == eye[i], axis=1))
            if hit.size == 0:
                raise ValueError(f"the polytope has no unit row for component "
                                 f"{self.law.dims[i]}")
            b[i] = self.bounds[hit].min()
        lo, hi = -b, b.copy()
        h_lo, h_hi = self.law.hold_box
        ax = list(self.law.hold_axes)
        lo[ax] += h_lo
        hi[ax] += h_hi
        return lo, hi

    def contains(self, state: np.ndarray, hold: float | np.ndarray) -> bool:
        """Whether ``x[dims] − E hold`` lies in ``P`` (a state ``(n_state,)``)."""
        z = self.law.deviation(state, hold)
        return bool(np.all(np.abs(self.rows @ z) <= self.bounds))

    # --- files ---------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """Every array of the polytope and its law, by name (for ``.npz`` files)."""
        law = self.law
        out = {"rows": self.rows, "bounds": self.bounds, "successor": self.successor,
               "gain": law.gain, "dims": np.asarray(law.dims, dtype=np.int64),
               "hold_axis": np.asarray(law.hold_axis), "hold_range":
               np.asarray(law.hold_range), "safe_lo": law.safe_lo, "safe_hi": law.safe_hi,
               "kappa": np.asarray(law.kappa)}
        if not law.quantised:
            out["continuous"] = np.asarray(True)
            if law.offset is not None:
                out["offset"] = law.offset
            if law.input_map is not None:
                out["input_map"] = law.input_map
        if self.cells is not None:
            out["cells"] = np.asarray(self.cells, dtype=np.int64)
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` (no pickles) with a SHA-256 checksum, atomically."""
        arrays = self.arrays()
        arrays["sha256"] = np.asarray(_digest(arrays))
        p = Path(path)
        # mypy checks **arrays against savez's allow_pickle: bool too
        atomic_write_with(p, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> InvariantPolytope:
        """Read a file written by :meth:`save`; a damaged file raises ``CorruptFileError``."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise CorruptFileError(p, f"not a readable invariant polytope ({exc})") from None
        names = ("rows", "bounds", "successor", "gain", "dims", "hold_axis", "hold_range",
                 "safe_lo", "safe_hi", "kappa", "sha256")
        missing = [k for k in names if k not in a]
        if missing:
            raise CorruptFileError(p, f"invariant polytope lacks {missing}")
        if str(a["sha256"]) != _digest(a):
            raise CorruptFileError(p, "invariant polytope checksum mismatch")
        axis: int | tuple[int, ...] = (int(a["hold_axis"]) if a["hold_axis"].ndim == 0
                                       else tuple(int(x) for x in a["hold_axis"]))
        rng = a["hold_range"]
        hold_range: tuple[float, float] | tuple[tuple[float, float], ...] = (
            cast(tuple[float, float], tuple(float(x) for x in rng)) if rng.ndim == 1
            else tuple((float(x), float(y)) for x, y in rng))
        kappa = float(a["kappa"]) if a["kappa"].ndim == 0 else a["kappa"]
        cont = "continuous" in a
        law = HoldLaw(a["gain"], tuple(int(x) for x in a["dims"]), axis, hold_range,
                      a["safe_lo"], a["safe_hi"], kappa, quantised=not cont,
                      offset=a.get("offset"), input_map=a.get("input_map"))
        cells = a["cells"].astype(np.int64) if "cells" in a else None
        return cls(a["rows"], a["bounds"], a["successor"].astype(np.int64), law, cells)


@nb.njit(cache=True)
def _hold_kernel(V, absV, h, axis, lo, hi, C, R, out_lo, out_hi):
    """Per box ``i``: the hold values ``[out_lo, out_hi]`` with ``box_i ⊆ P + h₀ e_axis``
    (empty, ``lo > hi``, as soon as one row rules every hold value out)."""
    J, n = V.shape
    for i in range(C.shape[0]):
        a, b = lo, hi
        for j in range(J):
            vc = 0.0
            vr = 0.0
            for k in range(n):
                vc += V[j, k] * C[i, k]
                vr += absV[j, k] * R[i, k]
            # a relative margin far above the rounding of these 2n-term sums
            slack = h[j] - vr - 1e-12 * (h[j] + vr + abs(vc))
            ve = V[j, axis]
            if slack < 0.0:
                a, b = 1.0, 0.0
                break
            if ve == 0.0:
                if abs(vc) > slack:
                    a, b = 1.0, 0.0
                    break
                continue
            t1 = (vc - slack) / ve
            t2 = (vc + slack) / ve
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > a:
                a = t1
            if t2 < b:
                b = t2
            if a > b:
                break
        out_lo[i] = a
        out_hi[i] = b


#: rows per block of :func:`_hold_box_kernel`'s products (computed column by column)
_ROW_BLOCK = 32


@nb.njit(cache=True)
def _hold_box_kernel(V, absV, VT, absVT, h, touches, axes, lo, hi, C, R, prefer, out, ok):
    """:meth:`InvariantPolytope.hold_points`: per box ``i`` the intervals of the rows that
    touch one hold axis (``touches[j]``), then the rows touching several (``-2``) tested
    at two candidates. ``VT``, ``absVT`` ``(n, J)``: ``V.T``, ``|V|.T`` (C order): the
    products ``v_j · c`` and ``|v_j| · r`` of a block of rows are summed column by column
    (the same terms in the same order as row by row: the same bits), which vectorises."""
    J, n = V.shape
    p = axes.size
    a = np.empty(p)
    b = np.empty(p)
    cand = np.empty(p)
    mixed = np.empty(J, dtype=np.int64)
    slacks = np.empty(J)
    vcs = np.empty(J)
    vcb = np.empty(_ROW_BLOCK)
    vrb = np.empty(_ROW_BLOCK)
    for i in range(C.shape[0]):
        for k in range(p):
            a[k] = lo[k]
            b[k] = hi[k]
        good = True
        n_mixed = 0
        j0 = 0
        while good and j0 < J:
            m = min(_ROW_BLOCK, J - j0)
            for t in range(m):
                vcb[t] = 0.0
                vrb[t] = 0.0
            for q in range(n):
                cq = C[i, q]
                rq = R[i, q]
                for t in range(m):
                    vcb[t] += VT[q, j0 + t] * cq
                    vrb[t] += absVT[q, j0 + t] * rq
            for t in range(m):
                j = j0 + t
                vc = vcb[t]
                vr = vrb[t]
                slack = h[j] - vr - 1e-12 * (h[j] + vr + abs(vc))
                if slack < 0.0:
                    good = False
                    break
                touch = touches[j]
                if touch == -1:
                    if abs(vc) > slack:
                        good = False
                        break
                    continue
                if touch == -2:
                    mixed[n_mixed] = j
                    slacks[n_mixed] = slack
                    vcs[n_mixed] = vc
                    n_mixed += 1
                    continue
                ve = V[j, axes[touch]]
                t1 = (vc - slack) / ve
                t2 = (vc + slack) / ve
                if t1 > t2:
                    t1, t2 = t2, t1
                if t1 > a[touch]:
                    a[touch] = t1
                if t2 < b[touch]:
                    b[touch] = t2
                if a[touch] > b[touch]:
                    good = False
                    break
            j0 += m
        found = False
        if good:
            for attempt in range(2):
                for k in range(p):
                    if attempt == 0:
                        cand[k] = min(max(prefer[i, k], a[k]), b[k])
                    else:
                        cand[k] = 0.5 * (a[k] + b[k])
                fits = True
                for t in range(n_mixed):
                    j = mixed[t]
                    ve = 0.0
                    for k in range(p):
                        ve += V[j, axes[k]] * cand[k]
                    # the candidate's own rounding: a further relative 1e-12
                    if abs(vcs[t] - ve) > slacks[t] - 1e-12 * (abs(vcs[t]) + abs(ve)):
                        fits = False
                        break
                if fits:
                    found = True
                    break
        ok[i] = found
        for k in range(p):
            out[i, k] = cand[k] if found else np.nan


@nb.njit(cache=True)
def _state_box_kernel(lo1, hi1, lim_lo, lim_hi, dims, prefer, C, R, inside, pref):
    """Per state box: inside the limits, centre ``(lo + hi)/2`` and radius
    ``max(hi − c, c − lo)`` on ``dims``, and the preferred hold value copied per box."""
    for i in range(lo1.shape[0]):
        ins = True
        for q in range(lo1.shape[1]):
            if not (lo1[i, q] >= lim_lo[q] and hi1[i, q] <= lim_hi[q]):
                ins = False
        inside[i] = ins
        for k in range(dims.size):
            d = dims[k]
            c = 0.5 * (lo1[i, d] + hi1[i, d])
            C[i, k] = c
            R[i, k] = max(hi1[i, d] - c, c - lo1[i, d])
        for k in range(prefer.size):
            pref[i, k] = prefer[k]


@nb.njit(cache=True)
def _states_hold_kernel(lo1, hi1, lim_lo, lim_hi, dims, prefer, V, absV, VT, absVT, h,
                        touches, axes, lo, hi):
    """:meth:`InvariantPolytope.hold_points_of_states` in one compiled call:
    :func:`_state_box_kernel`, then :func:`_hold_box_kernel`, then NaN rows for the boxes
    outside the limits or with no hold value; ``(K, p)``."""
    K = lo1.shape[0]
    n = dims.size
    p = axes.size
    C = np.empty((K, n))
    R = np.empty((K, n))
    inside = np.empty(K, dtype=np.bool_)
    pref = np.empty((K, p))
    _state_box_kernel(lo1, hi1, lim_lo, lim_hi, dims, prefer, C, R, inside, pref)
    out = np.empty((K, p))
    ok = np.empty(K, dtype=np.bool_)
    _hold_box_kernel(V, absV, VT, absVT, h, touches, axes, lo, hi, C, R, pref, out, ok)
    for i in range(K):
        if not (ok[i] and inside[i]):
            for k in range(p):
                out[i, k] = np.nan
    return out


@nb.njit(cache=True)
def box_row_index(lo: np.ndarray, hi: np.ndarray, lo1: np.ndarray, hi1: np.ndarray) -> int:
    """The first ``k`` with ``lo[k] == lo1`` and ``hi[k] == hi1`` (``(K, n)``, ``(n,)``;
    elementwise ``==``), or −1: a filter's lookup of a box it has just tested in a batch."""
    for k in range(lo.shape[0]):
        same = True
        for q in range(lo.shape[1]):
            if not (lo[k, q] == lo1[q] and hi[k, q] == hi1[q]):
                same = False
                break
        if same:
            return k
    return -1


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == "sha256":
            continue
        x = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{x.dtype.str}:{x.shape}".encode())
        h.update(x.tobytes())
    return h.hexdigest()


# --- synthesis ---------------------------------------------------------------------------
def _sign_rows(Ar_i: np.ndarray, box: np.ndarray, share: float) -> np.ndarray:
    """Sign patterns (up to a global sign) of the significant entries of one row."""
    contrib = Ar_i * box
    total = contrib.sum()
    if total <= 0:
        return np.zeros((0, Ar_i.size))
    sig = np.flatnonzero(contrib >= share * total)
    rows = []
    for s in itertools.product((-1.0, 1.0), repeat=len(sig) - 1):
        v = np.zeros(Ar_i.size)
        v[sig[0]] = Ar_i[sig[0]]
        v[sig[1:]] = np.asarray(s) * Ar_i[sig[1:]]
        rows.append(v)
    return np.asarray(rows)


def uncertainty_bound(Ar: np.ndarray, rows: np.ndarray, bounds: np.ndarray,
                      box: np.ndarray) -> np.ndarray:
    """``w`` ``(n,)`` with ``Σ_l rad[A]_{il} |z_l| ≤ w_i`` on ``{|rows z| ≤ bounds}``.

    For every sign pattern ``s`` (up to a global sign), ``max_z (s ⊙ rad[A]_i) · z`` is
    bounded by the best of ``|t| · box`` and ``bounds_j + |rows_j ∓ t| · box`` over the rows
    (``box``: the polytope's box-hull radii).
    """
    n = Ar.shape[1]
    signs = np.array([(1.0,) + s for s in itertools.product((-1.0, 1.0), repeat=n - 1)])
    w = np.zeros(Ar.shape[0])
    for i in range(Ar.shape[0]):
        T = signs * Ar[i]                                        # (S, n)
        best = np.abs(T) @ box
        for sgn in (1.0, -1.0):
            dev = np.abs(rows[None, :, :] - sgn * T[:, None, :]) @ box   # (S, J)
            best = np.minimum(best, (bounds[None, :] + dev).min(axis=1))
        w[i] = best.max()
    return w


def synthesise_invariant_polytope(model: LinearIntervalModel, law: HoldLaw,
                                  depth: int = 250, eta: float = 0.02,
                                  max_iter: int = 200) -> InvariantPolytope:
    """Build an :class:`InvariantPolytope` of ``law`` for ``model`` (seconds).

    ``depth``: ``L``, the number of powers of ``M`` per base direction; ``eta``: relative
    inflation of the minimal invariant set's supports (the slack every row keeps). Raises
    :class:`SynthesisError` naming the failed condition (``M`` not stable, the uncertainty
    fixed point diverging, the polytope leaving the safe box or ``|K z| ≤ kappa``).
    The result still has to pass the independent checker; the filter runs it.
    """
    if depth < 1 or not eta > 0:
        raise ValueError(f"need depth >= 1 and eta > 0, got {depth}, {eta}")
    Am, Ar, Bm, _, _, _ = interval_parts(model, law)
    d = disturbance_bound(model, law)
    K = law.gain_matrix
    n_in, n = K.shape
    M = Am - Bm @ K
    ev, W = np.linalg.eig(M.T)
    rho = float(np.abs(ev).max())
    if rho >= 1.0:
        raise SynthesisError(f"the hold law's nominal closed loop is not stable "
                             f"(spectral radius {rho:.6f} >= 1)")
    n_tail = int(min(60000, np.ceil(np.log(1e-12) / np.log(rho)))) if rho > 0 else 1
    # eigen-rows of the slow real modes
    real = np.flatnonzero((np.abs(ev.imag) < 1e-12) & (np.abs(ev) > EIGEN_THRESHOLD))
    real = real[np.argsort(-np.abs(ev[real]))]
    E = W[:, real].real.T
    E = E / np.abs(E).max(axis=1, keepdims=True) if E.size else np.zeros((0, n))

    def powers(U: np.ndarray, blocks: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``U M^k`` (k < blocks) and ``|U M^k|`` for k < blocks + n_tail."""
        steps = blocks + n_tail
        absr = np.empty((steps, U.shape[0], n))
        rows = np.empty((blocks, U.shape[0], n))
        X = U.copy()
        for k in range(steps):
            if k < blocks:
                rows[k] = X
            absr[k] = np.abs(X)
            X = X @ M
        return rows, absr

    base = np.vstack([np.eye(n), K])
    # 1) a first fixed point with every sign pattern, for the box-hull estimate
    signs = np.array([(1.0,) + s for s in itertools.product((-1.0, 1.0), repeat=n - 1)])
    full = np.vstack([base] + [signs * Ar[i] for i in range(n)])
    H = np.zeros_like(full)
    X = full.copy()
    for _ in range(1 + n_tail):
        H += np.abs(X)
        X = X @ M
    w = np.zeros(n)
    for _ in range(max_iter):
        s = H @ (d + w)
        w_new = s[base.shape[0]:].reshape(n, -1).max(axis=1)
        if not np.isfinite(w_new).all() or w_new.max() > 1e12:
            raise SynthesisError("the uncertainty fixed point diverges: the model's "
                                 "interval radii are too wide for this hold law")
        if np.allclose(w_new, w, rtol=1e-10, atol=0):
            break
        w = w_new
    else:
        raise SynthesisError("the uncertainty fixed point did not converge "
                             f"in {max_iter} iterations")
    box_est = s[:n]
    # 2) base directions: unit vectors, K, significant sign patterns per uncertain row
    U = np.vstack([base] + [_sign_rows(Ar[i], box_est, SIGN_SHARE) for i in range(n)])
    nU = U.shape[0]
    blocks = depth + 1
    rows, absr = powers(U, blocks)
    # 3) fixed point on the polytope itself. Chains: the first row of each is the minimal
    # invariant set's support inflated by 1 + eta; below it, the largest chain with that
    # first row, h_k = h_0 − (1 + CHAIN_SLACK) Σ_{j<k} g_j; the chains of the limited
    # directions (unit rows with a finite safe bound, and K) are raised to their limits
    # less LIMIT_MARGIN (a larger set under the same invariance argument)
    limit = _limits(law) * (1.0 - LIMIT_MARGIN)
    wt = w.copy()
    for _ in range(max_iter):
        g = absr @ (d + wt)                                   # (steps, nU)
        hs0 = np.cumsum(g[::-1], axis=0)[-1]                  # Σ_j g_j per chain
        before = np.concatenate([np.zeros((1, nU)), np.cumsum(g[:blocks - 1], axis=0)])
        chains = (1.0 + eta) * hs0[None, :] - (1.0 + CHAIN_SLACK) * before
        raise_by = np.zeros(nU)
        raise_by[:n + n_in] = np.where(np.isfinite(limit),
                                       np.maximum(limit - chains[0, :n + n_in], 0.0), 0.0)
        chains = chains + raise_by[None, :]
        wp = uncertainty_bound(Ar, rows[0], chains[0], chains[0, :n])
        if not np.isfinite(wp).all() or wp.max() > 1e12:
            raise SynthesisError("the uncertainty fixed point on the polytope diverges")
        if np.all(wp <= wt):
            break
        wt = np.maximum(wt, wp) * (1.0 + 1e-6)
    else:
        raise SynthesisError("the uncertainty fixed point on the polytope did not converge")
    bounds = chains.reshape(-1)
    V = rows.reshape(-1, n)
    succ = np.arange(V.shape[0], dtype=np.int64) + nU
    succ[-nU:] = TAIL
    extra = E
    codes = np.full(E.shape[0], EIGEN, dtype=np.int64)
    if E.shape[0] >= 2:
        # the two slowest modes' plane: a polygon of rows instead of the two eigen-rows
        phi = np.pi * np.arange(POLYGON_ROWS) / POLYGON_ROWS
        Pg = np.cos(phi)[:, None] * E[0] + np.sin(phi)[:, None] * E[1]
        Pg /= np.abs(Pg).max(axis=1, keepdims=True)
        extra = np.vstack([Pg, E[2:]])
        codes = np.concatenate([np.full(POLYGON_ROWS, POLYGON, dtype=np.int64), codes[2:]])
    acc = np.zeros(extra.shape[0])
    X = extra.copy()
    for _ in range(blocks + n_tail):
        acc += np.abs(X) @ (d + wt)
        X = X @ M
    V = np.vstack([V, extra])
    bounds = np.concatenate([bounds, (1.0 + eta) * acc])
    succ = np.concatenate([succ, codes])
    poly = InvariantPolytope(V, bounds, succ, law)
    _check_safe_box(poly)
    return poly


def _limits(law: HoldLaw) -> np.ndarray:
    """Largest first-row bounds ``(n + m,)`` the safe box and ``kappa`` allow: per
    component ``min(−safe_lo, safe_hi)`` (the hold range taken off the hold axes; inf where
    unbounded), then ``kappa_i`` for the rows of ``K``."""
    lo = -np.asarray(law.safe_lo, dtype=np.float64)
    hi = np.asarray(law.safe_hi, dtype=np.float64).copy()
    h_lo, h_hi = law.hold_box
    ax = list(law.hold_axes)
    lo[ax] += h_lo
    hi[ax] -= h_hi
    return np.append(np.minimum(lo, hi), law.kappas)


def _check_safe_box(poly: InvariantPolytope) -> None:
    law = poly.law
    n_in, n = law.gain_matrix.shape
    box = poly.bounds[:n]
    lo = -box.copy()
    hi = box.copy()
    h_lo, h_hi = law.hold_box
    ax = list(law.hold_axes)
    lo[ax] += h_lo
    hi[ax] += h_hi
    if np.any(lo <= law.safe_lo) or np.any(hi >= law.safe_hi):
        k = int(np.flatnonzero((lo <= law.safe_lo) | (hi >= law.safe_hi))[0])
        raise SynthesisError(f"the invariant polytope leaves the safe box on component "
                             f"{law.dims[k]}: [{lo[k]:.4g}, {hi[k]:.4g}] vs "
                             f"({law.safe_lo[k]:.4g}, {law.safe_hi[k]:.4g})")
    for i in range(n_in):
        if poly.bounds[n + i] > law.kappas[i]:
            raise SynthesisError(f"|K_{i} z| reaches {poly.bounds[n + i]:.4g} > kappa "
                                 f"{law.kappas[i]:.4g} in the polytope: the quantiser (or "
                                 "input) bound does not hold")


# --- piecewise models ---------------------------------------------------------------------
def footprint_state_box(poly: InvariantPolytope, state_dim: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`InvariantPolytope.footprint` as a state box ``(state_dim,)`` (``±inf`` on the
    components the law does not read)."""
    lo = np.full(state_dim, -np.inf)
    hi = np.full(state_dim, np.inf)
    flo, fhi = poly.footprint()
    lo[list(poly.law.dims)], hi[list(poly.law.dims)] = flo, fhi
    return lo, hi


def synthesise_piecewise_invariant_polytope(model: PiecewiseIntervalModel, law: HoldLaw,
                                            depth: int = 250, eta: float = 0.02,
                                            max_rounds: int = 12) -> InvariantPolytope:
    """An :class:`InvariantPolytope` of ``law`` for a piecewise model, cell-wise sound.

    The invariance argument is made on the hull of the models of the cells the certified
    set meets (:meth:`~safe_explore.models.piecewise.PiecewiseIntervalModel.hull_model`):
    every state of the set lies in one of those cells, whose image the hull contains. The
    region starts with the cells the hold law's target points ``{h₀ e_hold}`` meet; each
    round synthesises the polytope for the region's hull and adds the cells its footprint
    (:meth:`InvariantPolytope.footprint`) meets, until the footprint stays inside the
    region (the result's ``cells``). :class:`SynthesisError` names the round, the region
    and why: the footprint meets an unknown cell or leaves the domain (no data there:
    unsafe), or the hull's synthesis failed (its own message).
    """
    if not isinstance(model, PiecewiseIntervalModel):
        raise TypeError(f"need a PiecewiseIntervalModel, got {type(model).__name__}")
    dims = list(law.dims)
    if len(law.hold_axes) != 1:
        raise SynthesisError("a piecewise model's polytope takes one hold axis")
    if any(d not in dims for d in model.dims):
        raise SynthesisError(f"the partition components {model.dims} must be among the "
                             f"law's components {law.dims} (the certificate bounds no other)")
    lo = np.where(np.isin(np.arange(model.state_dim), dims), 0.0, model.domain.lo)
    hi = np.where(np.isin(np.arange(model.state_dim), dims), 0.0, model.domain.hi)
    ax = dims[law.hold_axes[0]]
    lo[ax], hi[ax] = cast(tuple[float, float], law.hold_range)
    region = set(int(k) for k in model.cells_meeting(lo, hi))
    flo: np.ndarray | None = None
    fhi: np.ndarray | None = None
    for rnd in range(max_rounds):
        where = "" if flo is None or fhi is None else (
            f" (round {rnd}: the footprint along {model.dims} is "
            f"{_fmt_box(flo, fhi, model.dims)})")
        if -1 in region:
            raise SynthesisError(f"the certified set leaves the piecewise model's domain "
                                 f"along {model.dims}{where}: no data there")
        unknown = sorted(k for k in region if not model.known[k])
        if unknown:
            grid = [tuple(int(i) for i in np.unravel_index(k, model.shape)) for k in unknown]
            raise SynthesisError(f"the certified set meets unknown cells {grid[:6]}"
                                 f"{' …' if len(grid) > 6 else ''} (grid along "
                                 f"{model.dims}; too few transitions: unsafe){where}")
        hull = model.hull_model(sorted(region))
        try:
            poly = synthesise_invariant_polytope(hull, law, depth=depth, eta=eta)
        except SynthesisError as exc:
            which = "around the hold law's targets" if rnd == 0 else "the set meets"
            raise SynthesisError(f"on the hull of the {len(region)} cells {which}{where}: "
                                 f"{exc}") from None
        flo, fhi = footprint_state_box(poly, model.state_dim)
        met = set(int(k) for k in model.cells_meeting(flo, fhi))
        if met <= region:
            return replace(poly, cells=np.array(sorted(region), dtype=np.int64))
        region |= met
    raise SynthesisError(f"the region of cells did not settle in {max_rounds} rounds")


def _fmt_box(lo: np.ndarray, hi: np.ndarray, dims: tuple[int, ...]) -> str:
    return " × ".join(f"[{lo[d]:.4g}, {hi[d]:.4g}]" for d in dims)
