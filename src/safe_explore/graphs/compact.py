"""Compact hypergraphs: edges recomputed from the model, pruned with a 16-bit reverse index.

The look-up matrices of :func:`~safe_explore.graphs.hypergraph.generate_hypergraph` take
``A · (2d + 1)`` bytes per vertex (81 B for the 4-D 9-action quadrotor graph) and the
reverse index of :func:`~safe_explore.graphs.pruning.prune` another 4 B per edge. For a
:class:`~safe_explore.models.linear.LinearIntervalModel` the matrices are a function of
the accelerated generation's per-axis tables (:func:`~.hypergraph.accel_tables`, a few KB):
:class:`CompactHypergraph` keeps those tables only and recomputes an edge ``(v, a)`` (the
same float operations as the accelerated kernel, so bit for bit the same ranges) whenever
it is needed.

:func:`prune_compact` gives the same levels, alive vertices and alive edges as
``prune(graph.materialize(), envelope)`` (the unique fixed point; tests compare them on
random systems) with, per vertex (``A`` actions, ``E`` in-grid edges per vertex):

* the reverse index (:class:`CompactIndex`): every in-grid edge as one word in the bucket of
  its image's lowest corner ``c`` (a counting sort, ``offsets`` 4 B per vertex). The word
  holds the action and the source's *residual*: the source ``v`` is predicted from ``c`` and
  the action by inverting the model's mid-point map in index units (``v ≈ M⁻¹ (c - b_a)``,
  the same float operations at build and scan) and only ``v - prediction`` per axis is
  stored, in bit fields (mixed radix when only that fits the word); for the quadrotor graph
  the residuals span 2–4 cells per axis, so the word is ``uint16`` (2 B per edge; ``uint32``
  / ``uint64`` when the codes do not fit). When the map is ill-conditioned the residuals
  span many cells (hundreds to ``~1/det`` per axis): where their codes would need a wider
  word than the source's own indices (``Π shape · A`` codes), or more than 64 bits, the
  predictor is zero and the residual is the source index itself. The image's extents (1–2
  values per axis) go in the word's spare low bits when they fit the same word (then the
  sweep decodes them; otherwise it recomputes them from the model). ``inmask``: the in-grid
  actions per vertex (a bitmask, :func:`.pruning.alive_dtype`). The build makes two passes
  (count, place), one row of cells (the last axis) at a time: the row's ranges, predictions,
  words in loops the compiler vectorises, then the bucket updates in C order. A
  block-separable model (:func:`_axis_blocks`: decoupled groups of axes) has each group's
  part of every entry tabulated once over the group's cells, and the passes only add table
  entries (the same index, byte for byte);
* the sweep state: levels in the smallest unsigned type (``uint8``: levels up to 254,
  the type's maximum standing for "alive"; a run that reaches it is repeated with
  ``uint16``, then ``int32``), the alive-action bitmask, the level queue (4 B) and the
  per-bucket dead-entry count (1 B); the frontier bitset, two corner bitsets and the
  least-extent one (one bit per cell, rows of the last axis padded to 64-bit words; with
  their word lists 2.2 B per vertex on the 6-D ``22^6`` grid, :func:`_dilate_corners`);
* nothing transient over all vertices: no float arrays, no ``(V, A)`` arrays.

The result (:class:`CompactPrunedGraph`) keeps the envelope, the levels in their small
type and the alive bitmask; ``.level``, ``.alive_vertex``, ``.alive_edge`` build the
arrays of :class:`~.pruning.PrunedGraph` on demand and ``.to_pruned()`` the whole object
(materialising the look-up matrices) for the checker, the files and the shields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import multi_cell_bounds, multi_index, strides
from safe_explore.interval import ABS_WIDEN, REL_WIDEN
from safe_explore.models.base import BoundingModel

from .hypergraph import (
    GridGraphSizes,
    Hypergraph,
    _accel_kernel,
    _accelerated_applies,
    _ranges,
    accel_tables,
    index_dtype,
)
from .pruning import (
    _CTZ,
    _DEBRUIJN,
    LEVEL_ALIVE,
    PrunedGraph,
    _box_hit,
    _id_dtype,
    _mark_frontier,
    alive_dtype,
    as_envelope,
    unpack_alive,
)
from .touching import clip_range, touching_range


# --- the graph ------------------------------------------------------------------------------
@dataclass
class CompactHypergraph(GridGraphSizes):
    """A hypergraph of a :class:`LinearIntervalModel` over a grid, its edges implicit.

    Attributes:
        grid: the tiling (``V = grid.n_cells`` vertices, flat C order).
        n_actions: ``A``.
        dt: time step (s).
        tables: ``(tc, tr, tm)``, each float64 ``(d, d, max(shape))``
            (:func:`~.hypergraph.accel_tables`).
        gamma: the model kernel's rounding factor; ``dlo``, ``dhi``: ``(A, d)`` per-action
            terms of the model (``LinearIntervalModel._dlo``, ``_dhi``).
        model_description: the model's ``describe()`` plus ``"generation": "compact"``.
        actions: ``(A, m)`` action vectors.

    Edge ``(v, a)``'s ranges are those of ``generate_hypergraph(model, grid)`` bit for bit
    (:meth:`materialize` returns them as a :class:`Hypergraph`).
    """

    grid: Grid
    n_actions: int
    dt: float
    tables: tuple[np.ndarray, np.ndarray, np.ndarray]
    gamma: float
    dlo: np.ndarray
    dhi: np.ndarray
    model_description: dict[str, Any] = field(default_factory=dict)
    actions: np.ndarray | None = None

    @property
    def nbytes(self) -> int:
        """Memory held by the tables (bytes): independent of the number of vertices."""
        return int(sum(t.nbytes for t in self.tables) + self.dlo.nbytes + self.dhi.nbytes)

    def params(self) -> tuple:
        """The kernels' argument tuple ``(tc, tr, tm, gamma, dlo, dhi, origin, h, shape,
        rel, absw, tol)``."""
        tc, tr, tm = self.tables
        return (tc, tr, tm, float(self.gamma), self.dlo, self.dhi,
                np.ascontiguousarray(self.grid.origin, dtype=np.float64),
                np.ascontiguousarray(self.grid.cell_size, dtype=np.float64),
                np.asarray(self.grid.shape, dtype=np.int64), REL_WIDEN, ABS_WIDEN, INDEX_TOL)

    def edges(self, cells) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lo, hi, out)`` of the vertices ``cells`` (flat indices ``(N,)``): ``(N, A, d)``
        clipped ranges of :func:`index_dtype` and ``(N, A)`` bool, as the look-up matrices'
        rows. Raises ValueError for an index outside ``0..V-1``."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1)
        if c.size and (c.min() < 0 or c.max() >= self.n_vertices):
            raise ValueError(f"cells must lie in 0..{self.n_vertices - 1}")
        d, n_a = self.ndim, self.n_actions
        lo = np.empty((c.size, n_a, d), dtype=index_dtype(self.grid))
        hi = np.empty_like(lo)
        out = np.empty((c.size, n_a), dtype=bool)
        _cx_rows(self.params(), strides(self.grid), c, lo, hi, out)
        return lo, hi, out

    def materialize(self) -> Hypergraph:
        """The look-up matrices (``A · (2d + 1)`` bytes per vertex): identical to
        ``generate_hypergraph(model, grid)`` with the accelerated method."""
        v, n_a, d = self.n_vertices, self.n_actions, self.ndim
        dtype = index_dtype(self.grid)
        lo = np.empty((v, n_a, d), dtype=dtype)
        hi = np.empty((v, n_a, d), dtype=dtype)
        out = np.empty((v, n_a), dtype=bool)
        tc, tr, tm = self.tables
        _accel_kernel(np.asarray(self.grid.shape, dtype=np.int64), tc, tr, tm,
                      float(self.gamma), self.dlo, self.dhi, self.grid.origin,
                      self.grid.cell_size, lo, hi, out, REL_WIDEN, ABS_WIDEN, INDEX_TOL)
        desc = dict(self.model_description)
        desc["generation"] = "accelerated"
        return Hypergraph(self.grid, n_a, lo, hi, out, self.dt, desc, self.actions)


def compact_hypergraph(model: BoundingModel, grid: Grid,
                       verify_cells: int = 1024) -> CompactHypergraph:
    """The :class:`CompactHypergraph` of ``model`` over ``grid`` (tables only, no per-vertex
    memory).

    ``verify_cells`` cells (the first, the last, evenly spread ones) are recomputed with
    ``model.step_arrays`` and compared with the compact edges (0 skips the check). Raises
    ValueError when the model is not a :class:`LinearIntervalModel` (or overrides
    ``step_arrays``), when its state dimension differs from the grid's, or when the sample
    disagrees (the model kernel changed: use :func:`generate_hypergraph`)."""
    if not _accelerated_applies(model):
        raise ValueError(f"compact_hypergraph needs a LinearIntervalModel that does not "
                         f"override step_arrays, got {type(model).__name__}; use "
                         f"generate_hypergraph for other models")
    if model.state_dim != grid.ndim:
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    if int(verify_cells) < 0:
        raise ValueError(f"verify_cells must be >= 0, got {verify_cells}")
    desc = dict(model.describe())
    desc["generation"] = "compact"
    g = CompactHypergraph(grid, model.n_actions, model.dt, accel_tables(model, grid),
                          float(model._gamma), np.ascontiguousarray(model._dlo, dtype=np.float64),
                          np.ascontiguousarray(model._dhi, dtype=np.float64), desc,
                          np.array(model.actions, dtype=np.float64))
    if verify_cells:
        cells = np.unique(np.linspace(0, grid.n_cells - 1, min(int(verify_cells), grid.n_cells))
                          .round().astype(np.int64))
        n_a = model.n_actions
        clo, chi = multi_cell_bounds(grid, multi_index(grid, cells))
        olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0), np.repeat(chi, n_a, axis=0),
                                     np.tile(np.arange(n_a, dtype=np.int64), cells.size))
        lo, hi, out = g.edges(cells)
        r0, r1, o = _ranges(grid, olo, ohi, lo.dtype)
        if not (np.array_equal(r0.reshape(lo.shape), lo)
                and np.array_equal(r1.reshape(hi.shape), hi)
                and np.array_equal(o.reshape(out.shape), out)):
            raise ValueError("the compact edges disagree with model.step_arrays on a sample "
                             "(the model kernel changed?); use generate_hypergraph")
    return g


# --- edge kernels (the accelerated kernel's float operations) --------------------------------
@nb.njit(cache=True, inline="always")
def _cell_box(mu, P, blo, bhi):
    """The model's image box of cell ``mu`` before the per-action term (``_accel_kernel``)."""
    tc, tr, tm, gamma = P[0], P[1], P[2], P[3]
    absw = P[10]
    d = mu.shape[0]
    for i in range(d):
        c = 0.0
        r = 0.0
        m = 0.0
        for j in range(d):
            ij = mu[j]
            c = c + tc[i, j, ij]
            r = r + tr[i, j, ij]
            m = m + tm[i, j, ij]
        err = gamma * (m + r) + absw
        blo[i] = c - r - err
        bhi[i] = c + r + err


@nb.njit(cache=True, inline="always")
def _axis_range(blo, bhi, a, i, P):
    """Unclipped inclusive range ``(i0, i1)`` along axis ``i`` of action ``a``'s image."""
    dlo, dhi, origin, h = P[4], P[5], P[6], P[7]
    rel, absw, tol = P[9], P[10], P[11]
    return touching_range(blo[i] + dlo[a, i], bhi[i] + dhi[a, i], origin[i], h[i], rel,
                          absw, tol)


@nb.njit(cache=True)
def _cx_rows(P, strd, cells, lo, hi, out):
    """``lo, hi, out`` rows (clipped, as the look-up matrices) of the flat ``cells``."""
    shape = P[8]
    d = shape.shape[0]
    n_a = lo.shape[1]
    mu = np.empty(d, dtype=np.int64)
    blo = np.empty(d)
    bhi = np.empty(d)
    for n in range(cells.shape[0]):
        for k in range(d):
            mu[k] = (cells[n] // strd[k]) % shape[k]
        _cell_box(mu, P, blo, bhi)
        for a in range(n_a):
            o = False
            for i in range(d):
                i0, i1 = _axis_range(blo, bhi, a, i, P)
                i0, i1, oi = clip_range(i0, i1, shape[i] - 1)
                o = o or oi
                lo[n, a, i] = i0
                hi[n, a, i] = i1
            out[n, a] = o


@nb.njit(cache=True, inline="always")
def _predict_base(cmu, q, minv, nzj, nnz):
    """``Σ_j minv[q, j] cmu[j]`` from 0, over the non-zero ``minv[q, j]`` in order
    (``j = nzj[q, :nnz[q]]``, :func:`_nonzeros`): the part of the predicted source index
    along axis ``q`` shared by every action of the corner ``cmu``; the prediction of
    action ``a`` is ``floor(base + bpred[a, q] + 1/2)`` (the build's :func:`_row_ranges`
    and the sweep evaluate exactly this, in this order)."""
    t = 0.0
    for m in range(nnz[q]):
        j = nzj[q, m]
        t += minv[q, j] * np.float64(cmu[j])
    return t


@nb.njit(cache=True, inline="always")
def _nonzeros(minv):
    """``(nzj, nnz)``: per row of ``minv`` its non-zero columns, in order, and their number."""
    d = minv.shape[0]
    nzj = np.zeros((d, d), dtype=np.int64)
    nnz = np.zeros(d, dtype=np.int64)
    for q in range(d):
        for j in range(d):
            if minv[q, j] != 0.0:
                nzj[q, nnz[q]] = j
                nnz[q] += 1
    return nzj, nnz


@nb.njit(cache=True)
def _row_ranges(P, pcd, prd, pmd, blo, bhi, r0, r1, minv, bpred, nzj, nnz, pred):
    """The ranges of one row of cells (every index but the last fixed, the last ``t = 0 ..
    n - 1``): ``r0, r1 (d, A, n)`` int32, :func:`_axis_range`'s ``(i0, i1)`` clipped to
    ``-1 .. shape[i]`` (which keeps the in-grid test and every in-grid range), and
    ``pred (d, A, n)`` int64, the predicted source (:func:`_predict_base`) of the corner
    ``r0[:, a, t]`` (the same float operations in the same order; meaningful for in-grid
    edges only).

    ``pcd, prd, pmd (d,)``: the kernel's partial sums over the first ``d - 1`` axes; the
    last axis's terms are added per cell, then the box and the ranges are the kernel's float
    operations in its order, bit for bit (no fast-math), in loops over ``t`` that the
    compiler vectorises; ``blo, bhi (n,)`` scratch."""
    tc, tr, tm, gamma = P[0], P[1], P[2], P[3]
    dlo, dhi, origin, h = P[4], P[5], P[6], P[7]
    shape = P[8]
    rel, absw, tol = P[9], P[10], P[11]
    d = shape.shape[0]
    n_a = dlo.shape[0]
    n = r0.shape[2]
    last = d - 1
    for i in range(d):
        top = np.float64(shape[i])
        for t in range(n):
            c = pcd[i] + tc[i, last, t]
            r = prd[i] + tr[i, last, t]
            err = gamma * ((pmd[i] + tm[i, last, t]) + r) + absw
            blo[t] = c - r - err
            bhi[t] = c + r + err
        oi = origin[i]
        hi = h[i]
        for a in range(n_a):
            dl = dlo[a, i]
            dh = dhi[a, i]
            for t in range(n):
                x = blo[t] + dl
                y = bhi[t] + dh
                x = x - (abs(x) * rel + absw)
                y = y + (abs(y) * rel + absw)
                f0 = np.ceil((x - oi) / hi - 1.0 - tol)
                f1 = np.floor((y - oi) / hi + tol)
                r0[i, a, t] = np.int32(min(max(f0, -1.0), top))
                r1[i, a, t] = np.int32(min(max(f1, -1.0), top))
    acc = blo
    for q in range(d):
        for a in range(n_a):
            for t in range(n):
                acc[t] = 0.0
            for m in range(nnz[q]):
                j = nzj[q, m]
                coef = minv[q, j]
                for t in range(n):
                    acc[t] += coef * np.float64(r0[j, a, t])
            bq = bpred[a, q]
            for t in range(n):
                pred[q, a, t] = np.int64(np.floor(acc[t] + bq + 0.5))


@nb.njit(cache=True, inline="always")
def _finish_offsets(phase, offsets):
    """After a build pass: phase 0 turns the bucket counts (at ``c + 1``) into start
    offsets by a prefix sum; phase 1, whose fill advanced each start to its end, shifts
    them back so that ``offsets[c]`` is bucket ``c``'s start again."""
    if phase == 0:
        for i in range(1, offsets.shape[0]):
            offsets[i] += offsets[i - 1]
    else:
        for i in range(offsets.shape[0] - 1, 0, -1):
            offsets[i] = offsets[i - 1]
        offsets[0] = 0


@nb.njit(cache=True)
def _cx_build(phase, P, strd, minv, bpred, rmin, rad, rcode, xmin, xrad, offsets, words,
              inmask, stats):
    """Both passes of the :class:`CompactIndex` counting sort, over every edge in C order
    (cell, then action), one row of cells at a time (:func:`_row_ranges`; the per-edge
    in-grid test, corner, statistics and word in loops over the row that the compiler
    vectorises, then the bucket updates in C order).

    ``phase 0``: ``offsets[c + 1]`` = in-grid edges with image corner ``c`` (then summed),
    ``inmask`` = in-grid actions, ``stats`` rows: largest extent - 1, least and largest
    residual, least extent - 1 per axis. ``phase 1``: the words ``a · rcode + Σ_q (r_q -
    rmin_q) · rad_q + Σ_q (e_q - xmin_q) · xrad_q`` (``e_q``: extent - 1; ``xrad`` zeros
    when the extents are not stored) placed by corner (``offsets`` used as cursors and
    shifted back)."""
    tc, tr, tm = P[0], P[1], P[2]
    shape = P[8]
    d = shape.shape[0]
    n_a = P[4].shape[0]
    n = shape[d - 1]
    n_rows = inmask.shape[0] // n
    nw = inmask.shape[1]
    bpw = inmask.itemsize * 8
    big = np.int64(1) << 62
    pc = np.zeros((d, d))
    pr = np.zeros((d, d))
    pm = np.zeros((d, d))
    idx = np.zeros(d, dtype=np.int64)
    r0 = np.empty((d, n_a, n), dtype=np.int32)
    r1 = np.empty((d, n_a, n), dtype=np.int32)
    pred = np.empty((d, n_a, n), dtype=np.int64)
    blo = np.empty(n)
    bhi = np.empty(n)
    ok = np.empty((n_a, n), dtype=np.int64)  # 1: in grid
    cc = np.empty((n_a, n), dtype=np.int64)  # corner
    ww = np.empty((n_a, n), dtype=np.int64)  # word
    tt = np.arange(n)
    nzj, nnz = _nonzeros(minv)
    if phase == 0:
        offsets[:] = 0
    first = 0
    for row in range(n_rows):
        for j in range(first, d - 1):
            ij = idx[j]
            for i in range(d):
                pc[j + 1, i] = pc[j, i] + tc[i, j, ij]
                pr[j + 1, i] = pr[j, i] + tr[i, j, ij]
                pm[j + 1, i] = pm[j, i] + tm[i, j, ij]
        _row_ranges(P, pc[d - 1], pr[d - 1], pm[d - 1], blo, bhi, r0, r1, minv, bpred, nzj,
                    nnz, pred)
        for a in range(n_a):
            oka = ok[a]
            cca = cc[a]
            for t in range(n):
                oka[t] = 1
                cca[t] = 0
            for i in range(d):
                top = shape[i] - 1
                si = strd[i]
                r0i = r0[i, a]
                r1i = r1[i, a]
                for t in range(n):
                    x0 = np.int64(r0i[t])
                    oka[t] &= np.int64((x0 >= 0) & (np.int64(r1i[t]) <= top))
                    cca[t] += x0 * si
            if phase == 0:
                for q in range(d):
                    r0q = r0[q, a]
                    r1q = r1[q, a]
                    pq = pred[q, a]
                    iq = idx[q]
                    emax = stats[0, q]
                    emin = stats[3, q]
                    rlo = stats[1, q]
                    rhi = stats[2, q]
                    for t in range(n):
                        e = np.int64(r1q[t]) - np.int64(r0q[t])
                        rq = (tt[t] if q == d - 1 else iq) - pq[t]
                        m = oka[t] != 0
                        emax = max(emax, e if m else -big)
                        emin = min(emin, e if m else big)
                        rlo = min(rlo, rq if m else big)
                        rhi = max(rhi, rq if m else -big)
                    stats[0, q] = emax
                    stats[3, q] = emin
                    stats[1, q] = rlo
                    stats[2, q] = rhi
            else:
                wa = ww[a]
                for t in range(n):
                    wa[t] = np.int64(a) * rcode
                for q in range(d):
                    r0q = r0[q, a]
                    r1q = r1[q, a]
                    pq = pred[q, a]
                    iq = idx[q]
                    rq0 = rmin[q]
                    rdq = rad[q]
                    xq0 = xmin[q]
                    xdq = xrad[q]
                    for t in range(n):
                        rq = (tt[t] if q == d - 1 else iq) - pq[t]
                        e = np.int64(r1q[t]) - np.int64(r0q[t])
                        wa[t] += (rq - rq0) * rdq + (e - xq0) * xdq
        v0 = row * n
        if phase == 0:
            for t in range(n):
                for j in range(nw):
                    inmask[v0 + t, j] = 0
                for a in range(n_a):
                    if ok[a, t]:
                        ja = a // bpw
                        inmask[v0 + t, ja] |= np.uint64(1) << np.uint64(a - ja * bpw)
                        offsets[cc[a, t] + 1] += 1
        else:
            for t in range(n):
                for a in range(n_a):
                    if ok[a, t]:
                        c = cc[a, t]
                        p = offsets[c]
                        words[p] = ww[a, t]
                        offsets[c] = p + 1
        k = d - 2
        while k >= 0:
            idx[k] += 1
            if idx[k] < shape[k]:
                break
            idx[k] = 0
            k -= 1
        first = max(k, 0)
    _finish_offsets(phase, offsets)


@nb.njit(cache=True)
def _max_bucket(offsets):
    m = 0
    for i in range(offsets.shape[0] - 1):
        x = offsets[i + 1] - offsets[i]
        if x > m:
            m = x
    return m


@dataclass
class CompactIndex:
    """Every in-grid edge of a :class:`CompactHypergraph`, bucketed by the lowest corner of
    its image (module docstring): ``offsets (V + 1,)``, ``words (n,)`` (action and the
    source's residual from the predicted source, ``uint16`` when the codes fit),
    ``inmask (V, words)`` (in-grid actions), the predictor ``minv (d, d)``,
    ``bpred (A, d)`` (:func:`_predict_base`),
    the residual layout ``rmin, rad (d,)``, ``rcode`` (codes per action), the frontier
    geometry (as :class:`~.pruning.ReverseIndex`: ``width``, ``geom``, ``rshape``, ``rstr``,
    ``rwid``, ``strd``) and the extents' layout ``xmin, xrad (d,)``, ``xcode`` (the image's
    extent - 1 per axis as the word's lowest digits, ``(w // xrad_q) % size_q + xmin_q``;
    ``xcode = 0``: not stored, recomputed from the model at scan time). Depends on the graph
    only: build it once per graph."""

    offsets: np.ndarray
    words: np.ndarray
    inmask: np.ndarray
    minv: np.ndarray
    bpred: np.ndarray
    rmin: np.ndarray
    rad: np.ndarray
    rcode: int
    width: np.ndarray
    geom: np.ndarray
    rshape: np.ndarray
    rstr: np.ndarray
    rwid: np.ndarray
    strd: np.ndarray
    max_bucket: int
    xmin: np.ndarray
    xrad: np.ndarray
    xcode: int

    @property
    def nbytes(self) -> int:
        """Memory held by the per-vertex and per-edge arrays (bytes)."""
        return int(self.offsets.nbytes + self.words.nbytes + self.inmask.nbytes)


def _predictor(graph: CompactHypergraph) -> tuple[np.ndarray, np.ndarray]:
    """``(minv, bpred)``: the inverse of the model's mid-point map in index units
    (``c ≈ M v + b_a``, ``M_ij = am_ij h_j / h_i``) and the per-action constants
    ``-M⁻¹ b_a`` (so that ``v ≈ M⁻¹ c + bpred[a]``); the identity and zeros (residual =
    ``v - c``) when ``M`` is ill-conditioned."""
    grid, d = graph.grid, graph.ndim
    h, o = np.asarray(grid.cell_size, float), np.asarray(grid.origin, float)
    tc = graph.tables[0]
    # am_ij * sm_j = tc[i, j, k] with sm_j the centre of cell k: recover am from two cells
    am = np.zeros((d, d))
    for j, n in enumerate(grid.shape):
        if n > 1:
            am[:, j] = (tc[:, j, 1] - tc[:, j, 0]) / h[j]
        else:
            c0 = o[j] + 0.5 * h[j]
            am[:, j] = tc[:, j, 0] / c0 if c0 != 0 else 0.0
    m = am * h[None, :] / h[:, None]
    try:
        ok = bool(np.isfinite(m).all()) and np.linalg.cond(m) < 1e6
    except np.linalg.LinAlgError:  # pragma: no cover
        ok = False
    if not ok:
        return np.eye(d), np.zeros((graph.n_actions, d))
    b = ((am @ (o + 0.5 * h))[None, :] + graph.dlo - o[None, :]) / h[None, :] - 1.0
    minv = np.linalg.inv(m)
    minv[np.abs(minv) < 1e-12 * np.abs(minv).max()] = 0.0  # the sparsity the model has
    return np.ascontiguousarray(minv), np.ascontiguousarray(-(b @ minv.T))


def _word_dtype(codes: int) -> type[np.unsignedinteger[Any]]:
    """The smallest word holding ``codes`` values (``uint64``: up to ``2^63``, the sweep
    reads words as int64); ValueError beyond."""
    if codes <= 1 << 16:
        return np.uint16
    if codes <= 1 << 32:
        return np.uint32
    if codes <= 1 << 63:
        return np.uint64
    raise ValueError(f"hyperedge codes too large for the compact index: {codes} codes "
                     f"(about 2^{codes.bit_length() - 1}) exceed the 2^63 of a 64-bit word")


def _radix(size: np.ndarray, low: int, bits: bool) -> tuple[np.ndarray, int]:
    """Place values (``(d,)``, axis ``d - 1`` lowest) of digits of ``size`` values each,
    starting at ``low``, and the code count above them: mixed radix, or bit fields of
    ``bit_length(size - 1)`` bits (``low`` a power of two) when ``bits``."""
    d = size.shape[0]
    rad = np.zeros(d, dtype=np.int64)
    top = int(low)
    for k in range(d - 1, -1, -1):
        rad[k] = top
        top = top << int(size[k] - 1).bit_length() if bits else top * int(size[k])
    return rad, top


def _word_layout(rsize: np.ndarray, xsize: np.ndarray, n_actions: int
                 ) -> tuple[np.ndarray, np.ndarray, int, int, type[np.unsignedinteger[Any]]]:
    """``(rad, xrad, rcode, xcode, dtype)`` of the index words: the action above the
    residual digits (``rsize`` values per axis) above the extent digits (``xsize``), in the
    smallest word the residuals and the action need; the extents are stored only when they
    fit that same word (``xrad`` zeros, ``xcode = 0`` otherwise: memory never grows for
    them), and bit fields (shift/mask decoding) are used when they fit it too."""
    _, rc = _radix(rsize, 1, False)
    wdt = _word_dtype(rc * n_actions)
    for with_x in (True, False):
        for bits in (True, False):
            xrad, xc = _radix(xsize, 1, bits) if with_x else (np.zeros_like(rsize), 1)
            rad, rcode = _radix(rsize, xc, bits)
            codes = (rcode << int(n_actions - 1).bit_length() if bits
                     else rcode * n_actions)
            if _word_dtype(codes) == wdt:
                return rad, xrad, rcode, xc if with_x else 0, wdt
    raise AssertionError("the mixed radix without extents fits by construction")  # pragma: no cover


# --- the index of a block-separable model (the build's fast path) ----------------------------
def _negligible_columns(graph: CompactHypergraph) -> np.ndarray:
    """bool ``(d, d)``: the terms of input axis ``j`` leave output ``i``'s box sums
    (:func:`_cell_box`: ``c, r, m``, summed over ``j`` in order from ``+0``) unchanged,
    bit for bit, whatever the cell's index along ``j``.

    The mid-point and magnitude terms (``tc, tm``) must be exactly zero (``±0`` added to a
    running sum that starts at ``+0`` never changes it). The radius terms ``tr`` are never
    zero (``ar`` carries ``ABS_WIDEN``), so a tiny column (``< 2^-900``) counts only when
    it is provably absorbed: every term is non-negative, the first non-tiny term ``T``
    (least value ``T_min > 0``) exceeds four times the tiny terms before it by far more than
    their sum (``fl(S + T) = T``), and each tiny term after it is below a quarter of
    ``ulp(T_min)`` (``fl(S + t) = S`` for every running sum ``S ≥ T_min``)."""
    d = graph.ndim
    shape = graph.grid.shape
    tc, tr, tm = graph.tables
    out = np.zeros((d, d), dtype=bool)
    for i in range(d):
        zero = np.array([bool((tc[i, j, :shape[j]] == 0.0).all()
                              and (tm[i, j, :shape[j]] == 0.0).all()) for j in range(d)])
        rmax = np.array([tr[i, j, :shape[j]].max() for j in range(d)])
        rlow = np.array([tr[i, j, :shape[j]].min() for j in range(d)])
        tiny = zero & (rlow >= 0.0) & (rmax < 2.0 ** -900)
        if tiny.all() or not tiny.any():
            continue
        j1 = int(np.flatnonzero(~tiny)[0])
        if not (np.isfinite(rlow).all() and (rlow[~tiny] >= 0.0).all() and rlow[j1] > 0.0):
            continue
        quarter = float(np.spacing(rlow[j1])) / 4.0
        before = float(rmax[:j1].sum()) * 2.0
        after = rmax[j1:][tiny[j1:]]
        if before < quarter and (after < quarter).all():
            out[i] = tiny
    return out


def _axis_blocks(graph: CompactHypergraph, minv: np.ndarray) -> list[np.ndarray] | None:
    """The axes in groups (connected components, each sorted) such that every per-axis
    part of an edge's index entry — the axis's range, in-grid test, corner term, extent and
    residual — depends on the cell's indices along its own group only; None when there is
    a single group or the groups' tables would not be small (``Σ_K Π_{j∈K} n_j > V / 8``).

    Axis ``i``'s image box depends on axis ``j`` unless the ``(i, j)`` terms cannot change
    its float sums (:func:`_negligible_columns`). Axis ``q``'s residual depends on the
    ranges of the axes ``j`` with ``minv[q, j] != 0``."""
    d = graph.ndim
    shape = graph.grid.shape
    dep = ~_negligible_columns(graph)
    link = np.eye(d, dtype=bool) | dep
    for q in range(d):
        for j in np.flatnonzero(minv[q] != 0.0):
            link[q, j] = True
            link[q] |= dep[j]
    link |= link.T
    reach = link.copy()  # transitive closure (d <= a few dozen)
    for k in range(d):
        reach |= reach[:, k:k + 1] & reach[k:k + 1, :]
    blocks, seen = [], np.zeros(d, dtype=bool)
    for q in range(d):
        if not seen[q]:
            members = np.flatnonzero(reach[q])
            seen[members] = True
            blocks.append(members.astype(np.int64))
    size = sum(int(np.prod([shape[j] for j in b])) for b in blocks)
    if len(blocks) < 2 or size * 8 > graph.n_vertices:
        return None
    return blocks


@nb.njit(cache=True)
def _block_tables(P, strd, minv, bpred, nzj, nnz, axes, bst, bsize, toff, cT, rT, eT):
    """For every block ``K`` (``axes[k, :nax]`` its axes, ``bst`` their strides inside the
    block, ``bsize[k]`` its index combinations from ``toff[k]`` on) and action ``a``, at
    each combination ``s`` of the block's indices (the other axes at 0, which the block's
    quantities do not depend on): ``cT[a, s]`` the block's part of the image's lowest
    corner ``Σ r0_q strd_q`` (``-2^50`` when an axis of the block leaves the grid),
    ``rT[q, a, s]`` the residual ``μ_q - pred_q`` and ``eT[q, a, s]`` the extent
    ``r1_q - r0_q`` of the block's axes ``q``. The float operations are
    :func:`_row_ranges`' (the box, the touching ranges clipped to ``-1 .. shape``, the
    prediction in :func:`_predict_base`'s order), so the values are the row build's."""
    dlo, dhi, origin, h = P[4], P[5], P[6], P[7]
    shape = P[8]
    rel, absw, tol = P[9], P[10], P[11]
    d = shape.shape[0]
    n_a = dlo.shape[0]
    sent = -(np.int64(1) << 50)
    mu = np.zeros(d, dtype=np.int64)
    blo = np.empty(d)
    bhi = np.empty(d)
    r0 = np.empty(d, dtype=np.int64)
    r1 = np.empty(d, dtype=np.int64)
    for k in range(axes.shape[0]):
        for s in range(bsize[k]):
            for j in range(d):
                mu[j] = 0
            for m in range(axes.shape[1]):
                j = axes[k, m]
                if j < 0:
                    break
                mu[j] = (s // bst[k, m]) % shape[j]
            _cell_box(mu, P, blo, bhi)
            g = toff[k] + s
            for a in range(n_a):
                for i in range(d):
                    x = blo[i] + dlo[a, i]
                    y = bhi[i] + dhi[a, i]
                    x = x - (abs(x) * rel + absw)
                    y = y + (abs(y) * rel + absw)
                    f0 = np.ceil((x - origin[i]) / h[i] - 1.0 - tol)
                    f1 = np.floor((y - origin[i]) / h[i] + tol)
                    top = np.float64(shape[i])
                    r0[i] = np.int64(np.int32(min(max(f0, -1.0), top)))
                    r1[i] = np.int64(np.int32(min(max(f1, -1.0), top)))
                c = np.int64(0)
                for m in range(axes.shape[1]):
                    q = axes[k, m]
                    if q < 0:
                        break
                    if r0[q] < 0 or r1[q] > shape[q] - 1:
                        c = sent
                    if c != sent:
                        c += r0[q] * strd[q]
                    acc = 0.0
                    for mm in range(nnz[q]):
                        j = nzj[q, mm]
                        acc += minv[q, j] * np.float64(r0[j])
                    rT[q, a, g] = mu[q] - np.int64(np.floor(acc + bpred[a, q] + 0.5))
                    eT[q, a, g] = r1[q] - r0[q]
                cT[a, g] = c


def _block_stats(blocks, toff, bsize, cT, rT, eT) -> np.ndarray:
    """The row build's ``stats`` (largest extent, least and largest residual, least extent
    per axis over the in-grid edges) from the block tables: the in-grid edges of action
    ``a`` are the product over the blocks of the combinations where the block stays in the
    grid, so each axis's extremes are those over its own block's in-grid combinations of
    the actions in grid in every block."""
    d = rT.shape[0]
    big = np.int64(1) << 62
    stats = np.zeros((4, d), dtype=np.int64)
    stats[1], stats[2], stats[3] = big, -big, big
    for a in range(cT.shape[0]):
        oks = [cT[a, toff[k]:toff[k] + bsize[k]] >= 0 for k in range(len(blocks))]
        if not all(o.any() for o in oks):
            continue
        for k, b in enumerate(blocks):
            sl = slice(int(toff[k]), int(toff[k] + bsize[k]))
            for q in b:
                r = rT[q, a, sl][oks[k]]
                e = eT[q, a, sl][oks[k]]
                stats[0, q] = max(stats[0, q], e.max())
                stats[3, q] = min(stats[3, q], e.min())
                stats[1, q] = min(stats[1, q], r.min())
                stats[2, q] = max(stats[2, q], r.max())
    return stats


@nb.njit(cache=True)
def _cx_build_blocks(phase, shape, bst_full, toff, cT, wT, offsets, words, inmask, rcode):
    """Both passes of the counting sort (:func:`_cx_build`'s, the same order: cell, then
    action) for a block-separable model: edge ``(v, a)``'s corner is ``Σ_K cT[a, s_K]``
    (negative: out of the grid) and its word ``a · rcode + Σ_K wT[a, s_K]``, ``s_K`` the
    cell's combination in block ``K`` (``toff[K] + Σ_{j∈K} μ_j bst_full[K, j]``)."""
    d = shape.shape[0]
    nb_ = toff.shape[0]
    n_a = cT.shape[0]
    n = shape[d - 1]
    n_rows = inmask.shape[0] // n
    nw = inmask.shape[1]
    bpw = inmask.itemsize * 8
    idx = np.zeros(d, dtype=np.int64)
    base = np.zeros(nb_, dtype=np.int64)
    step = np.zeros(nb_, dtype=np.int64)
    for k in range(nb_):
        step[k] = bst_full[k, d - 1]
    if phase == 0:
        offsets[:] = 0
    for row in range(n_rows):
        for k in range(nb_):
            s = toff[k]
            for j in range(d - 1):
                s += idx[j] * bst_full[k, j]
            base[k] = s
        v0 = row * n
        for t in range(n):
            v = v0 + t
            if phase == 0:
                for j in range(nw):
                    inmask[v, j] = 0
            for a in range(n_a):
                c = np.int64(0)
                for k in range(nb_):
                    c += cT[a, base[k] + t * step[k]]
                if c < 0:
                    continue
                if phase == 0:
                    ja = a // bpw
                    inmask[v, ja] |= np.uint64(1) << np.uint64(a - ja * bpw)
                    offsets[c + 1] += 1
                else:
                    w = np.int64(a) * rcode
                    for k in range(nb_):
                        w += wT[a, base[k] + t * step[k]]
                    p = offsets[c]
                    words[p] = w
                    offsets[c] = p + 1
        k = d - 2
        while k >= 0:
            idx[k] += 1
            if idx[k] < shape[k]:
                break
            idx[k] = 0
            k -= 1
    _finish_offsets(phase, offsets)


def build_compact_index(graph: CompactHypergraph, _path: str = "auto") -> CompactIndex:
    """The :class:`CompactIndex` of ``graph`` (two passes recomputing every edge).

    The words hold the residuals from the predicted source unless the source's own indices
    need a narrower word (or the residuals more than 64 bits: an ill-conditioned map), then
    the predictor is zero (``minv``, ``bpred`` zeros, ``rmin`` 0: module docstring).

    When the model is block-separable (:func:`_axis_blocks`: e.g. decoupled axes) each
    block's part of every index entry is tabulated once over the block's own cells and the
    passes only add table entries; otherwise each row of cells is recomputed from the
    model (:func:`_cx_build`). Both give the same index, byte for byte. ``_path``: tests
    only (``"rows"`` forces the row build, ``"blocks"`` requires the tables)."""
    if not isinstance(graph, CompactHypergraph):
        raise ValueError(f"build_compact_index needs a CompactHypergraph, got "
                         f"{type(graph).__name__}")
    if _path not in ("auto", "rows", "blocks"):
        raise ValueError(f"_path must be 'auto', 'rows' or 'blocks', got {_path!r}")
    grid, d = graph.grid, graph.ndim
    shape = np.asarray(grid.shape, dtype=np.int64)
    strd = strides(grid)
    P = graph.params()
    minv, bpred = _predictor(graph)
    offsets = np.empty(graph.n_vertices + 1, dtype=_id_dtype(graph.n_edges + 1))
    adt, nw = alive_dtype(graph.n_actions)
    inmask = np.empty((graph.n_vertices, nw), dtype=adt)
    big = np.int64(1) << 62
    blocks = None if _path == "rows" else _axis_blocks(graph, minv)
    if blocks is None and _path == "blocks":
        raise ValueError("the model is not block-separable on this grid")
    if blocks is not None:
        n_b, n_a = len(blocks), graph.n_actions
        width_b = max(len(b) for b in blocks)
        axes = np.full((n_b, width_b), -1, dtype=np.int64)
        bst = np.zeros((n_b, width_b), dtype=np.int64)
        bst_full = np.zeros((n_b, d), dtype=np.int64)
        bsize = np.zeros(n_b, dtype=np.int64)
        for k, b in enumerate(blocks):
            axes[k, :len(b)] = b
            sz = 1
            for m in range(len(b) - 1, -1, -1):
                bst[k, m] = sz
                bst_full[k, b[m]] = sz
                sz *= int(shape[b[m]])
            bsize[k] = sz
        toff = np.concatenate([[0], np.cumsum(bsize)[:-1]]).astype(np.int64)
        tot = int(bsize.sum())
        cT = np.empty((n_a, tot), dtype=np.int64)
        rT = np.zeros((d, n_a, tot), dtype=np.int64)
        eT = np.zeros((d, n_a, tot), dtype=np.int64)
        nzj, nnz = _nonzeros(minv)
        _block_tables(P, strd, minv, bpred, nzj, nnz, axes, bst, bsize, toff, cT, rT, eT)
        stats = _block_stats(blocks, toff, bsize, cT, rT, eT)
        _cx_build_blocks(0, shape, bst_full, toff, cT, cT, offsets, np.zeros(0, np.uint16),
                         inmask, 0)
    else:
        stats = np.zeros((4, d), dtype=np.int64)
        stats[1], stats[2], stats[3] = big, -big, big
        empty = np.zeros(d, dtype=np.int64)
        _cx_build(0, P, strd, minv, bpred, empty, empty, 0, empty, empty, offsets,
                  np.zeros(0, np.uint16), inmask, stats)
    n = int(offsets[-1])
    if n == 0:
        stats[1:] = 0
    rmin, xmin = stats[1].copy(), stats[3].copy()
    xsize = stats[0] - stats[3] + 1
    try:
        layout = _word_layout(stats[2] - stats[1] + 1, xsize, graph.n_actions)
    except ValueError:  # the residuals span too many cells for one 64-bit word
        layout = None
    # the source's own indices as the residual (no prediction: ``Π shape · A`` codes)
    try:
        flat = _word_layout(shape.copy(), xsize, graph.n_actions)
    except ValueError as e:  # pragma: no cover - V · A > 2^63 does not fit in memory
        raise ValueError(f"{e}: {graph.n_vertices} vertices x {graph.n_actions} actions; "
                         f"use generate_hypergraph and prune") from None
    if layout is None or np.dtype(flat[4]).itemsize < np.dtype(layout[4]).itemsize:
        layout = flat
        minv, bpred = np.zeros((d, d)), np.zeros((graph.n_actions, d))
        rmin = np.zeros(d, dtype=np.int64)
        if blocks is not None:  # the tables' residuals with the zero predictor
            nzj, nnz = _nonzeros(minv)
            _block_tables(P, strd, minv, bpred, nzj, nnz, axes, bst, bsize, toff, cT, rT, eT)
    rad, xrad, rcode, xcode, wdt = layout
    words = np.empty(n, dtype=wdt)
    if blocks is not None:
        wT = np.zeros_like(cT)
        for k, b in enumerate(blocks):
            sl = slice(int(toff[k]), int(toff[k] + bsize[k]))
            for q in b:
                wT[:, sl] += ((rT[q, :, sl] - rmin[q]) * rad[q]
                              + (eT[q, :, sl] - xmin[q]) * xrad[q])
        _cx_build_blocks(1, shape, bst_full, toff, cT, wT, offsets, words, inmask,
                         np.int64(rcode))
    else:
        _cx_build(1, P, strd, minv, bpred, rmin, rad, rcode, xmin, xrad, offsets, words,
                  inmask, stats)
    width = stats[0] + 1
    if width[-1] <= 64:
        nr, nbit, wbit = d - 1, int(shape[-1]), int(width[-1])
    else:
        nr, nbit, wbit = d, 1, 1
    wpr = (nbit + 63) // 64
    geom = np.array([nr, nbit, wbit, wpr, (graph.n_vertices // nbit) * wpr], dtype=np.int64)
    return CompactIndex(offsets, words, inmask, minv, bpred, rmin, rad, rcode, width, geom,
                        shape[:nr].copy(), (strd[:nr] // nbit).astype(np.int64),
                        width[:nr].copy(), strd, int(_max_bucket(offsets)), xmin, xrad,
                        xcode)


# --- the sweep ------------------------------------------------------------------------------
@nb.njit(cache=True)
def _cx_init(inmask, envelope, value, alive, cap, seeds):
    """As :func:`.pruning._init_sweep` from the index's in-grid masks: cells outside ``E``
    level 0, ``E`` vertices without an in-grid edge level 1, the others ``cap`` with every
    in-grid edge alive; ``seeds`` gets the level-0 then the level-1 vertices."""
    n_v, nw = inmask.shape
    n0 = 0
    for v in range(n_v):
        if not envelope[v]:
            value[v] = 0
            for j in range(nw):
                alive[v, j] = 0
            seeds[n0] = v
            n0 += 1
    n = n0
    for v in range(n_v):
        if not envelope[v]:
            continue
        any_in = False
        for j in range(nw):
            alive[v, j] = inmask[v, j]
            if inmask[v, j] != 0:
                any_in = True
        if any_in:
            value[v] = cap
        else:
            value[v] = 1
            seeds[n] = v
            n += 1
    return n


@nb.njit(cache=True, inline="always")
def _dilate_pass(q, amt, src, sw, n, dst, dw, wpr, rshape, rstr, clear):
    """One axis of the backward dilation: the words ``src[sw[:n]]`` OR-ed into ``dst``
    (``dw`` gets its new non-zero words; returns their number), along row axis ``q``
    (``amt`` rows back, clipped at index 0) or, for ``q < 0``, along the bits (``amt``
    back, carried into the previous word of the row); ``clear`` zeroes the
    source words read. Source and destination differ, so the order does not matter."""
    m = 0
    for i in range(n):
        t = sw[i]
        x = src[t]
        if clear:
            src[t] = 0
        if q < 0:
            low = x
            high = np.uint64(0)
            for s in range(1, amt + 1):
                low |= x >> np.uint64(s)
                high |= x << np.uint64(64 - s)
            old = dst[t]
            if old == 0:
                dw[m] = t
                m += 1
            dst[t] = old | low
            if t % wpr != 0 and high != 0:
                old = dst[t - 1]
                if old == 0:
                    dw[m] = t - 1
                    m += 1
                dst[t - 1] = old | high
        else:
            step = rstr[q] * wpr
            reach = min(amt, ((t // wpr) // rstr[q]) % rshape[q])
            u = t
            for _ in range(reach + 1):
                old = dst[u]
                if old == 0:
                    dw[m] = u
                    m += 1
                dst[u] = old | x
                u -= step
    return m


@nb.njit(cache=True, inline="always")
def _dilate_corners(fb, fw, nf, geom, rshape, rstr, rwid, least, sc):
    """The corner bitset of :func:`.pruning._mark_corners` — the frontier ``fb`` dilated
    backwards by the widths, ``cw[:nc]`` its non-zero words — one axis at a time, from
    one buffer into the other (``cb2``, left zero), so that a dense frontier costs
    ``Σ_q width_q`` updates per word instead of ``Π_q width_q`` (the box is the product
    of the axes' ranges, each clipped at index 0, so the set is the same). The dilation by
    the least extents ``least (nr + 1,)`` (every in-grid image's extent along each row
    axis, then the bits, is at least this) comes first and is kept in ``fx``
    (``fxw[:nfx]`` its words): an image box ``[c, c + e]`` holds a frontier cell iff the
    box ``[c, c + e - least]`` holds one of ``fx``. Returns ``(nc, nfx)``; ``nfx = -1`` when
    every least extent is 0 (``fx`` unused: ``fb``)."""
    fb_, cb, fw_, cw, dead, cb2, cw2, fx, fxw, _live = sc
    nr = geom[0]
    wbit = geom[2]
    wpr = geom[3]
    some = least[nr] > 0
    n_pass = 1 + (1 if wbit - 1 - least[nr] > 0 else 0)
    for q in range(nr):
        if least[q] > 0:
            n_pass += 1
            some = True
        if rwid[q] - 1 - least[q] > 0:
            n_pass += 1
    src, sw = (cb, cw) if n_pass % 2 == 1 else (cb2, cw2)
    dst, dw = (cb2, cw2) if n_pass % 2 == 1 else (cb, cw)
    n = _dilate_pass(-1, least[nr], fb, fw, nf, src, sw, wpr, rshape, rstr, False)
    for q in range(nr - 1, -1, -1):
        if least[q] > 0:
            n = _dilate_pass(q, least[q], src, sw, n, dst, dw, wpr, rshape, rstr, True)
            src, sw, dst, dw = dst, dw, src, sw
    nfx = -1
    if some:
        for i in range(n):
            t = sw[i]
            fx[t] = src[t]
            fxw[i] = t
        nfx = n
    if wbit - 1 - least[nr] > 0:
        n = _dilate_pass(-1, wbit - 1 - least[nr], src, sw, n, dst, dw, wpr, rshape, rstr,
                         True)
        src, sw, dst, dw = dst, dw, src, sw
    for q in range(nr - 1, -1, -1):
        if rwid[q] - 1 - least[q] > 0:
            n = _dilate_pass(q, rwid[q] - 1 - least[q], src, sw, n, dst, dw, wpr, rshape,
                             rstr, True)
            src, sw, dst, dw = dst, dw, src, sw
    return n, nfx


@nb.njit(cache=True)
def _pack_live(value, cap, live):
    """``live``: one bit per vertex (``v >> 6``, bit ``v & 63``), set iff ``value[v] ==
    cap`` (a vertex with an alive edge; the sweep clears the bit when the vertex falls)."""
    live[:] = 0
    for v in range(value.shape[0]):
        if value[v] == cap:
            live[v >> 6] |= np.uint64(1) << np.uint64(v & 63)


#: the sweep reads the corner bitset in order instead of sorting its word list when the
#: list holds more than this fraction (1 / ratio) of the bitset's words
_SCAN_RATIO = 32


@nb.njit(cache=True)
def _cx_sweep(cap, queue, n_seeds, value, alive, P, ix, sc, mutant):
    """The level engine's sweep (:func:`.pruning._levels`, ``MODE_SWEEP``) on a
    :class:`CompactIndex`: each entry's source is decoded from its residual and its image
    recomputed from the model. ``mutant`` (for the tests only; 0 in use): 1 skips the
    frontier test (every alive edge of a scanned bucket dies), 2 never kills an edge (the
    safety check removed), 3 takes every image as its lowest corner cell (the extents
    dropped). Returns the vertices queued beyond
    the seeds, or -1 when a level reached ``cap`` (the value type is too small)."""
    (strd, offsets, words, minv, bpred, rmin, rad, rcode, geom, rshape, rstr, rwid, xmin,
     xrad, xcode) = ix
    fb, cb, fw, cw, dead, cb2, cw2, fx, fxw, live = sc
    shape = P[8]
    d = shape.shape[0]
    nr = geom[0]
    nbit = geom[1]
    wpr = geom[3]
    bpw = alive.itemsize * 8
    ext = np.zeros(max(nr, 1), dtype=np.int64)
    o = np.zeros(max(nr, 1), dtype=np.int64)
    cmu = np.zeros(d, dtype=np.int64)
    vmu = np.zeros(d, dtype=np.int64)
    base = np.zeros(d)
    rsz = np.zeros(d, dtype=np.int64)
    for q in range(d):
        rsz[q] = (rcode // rad[q]) if q == 0 else rad[q - 1] // rad[q]
    # powers of two (bit fields): decode with shifts and masks, not divisions
    pow2 = (rcode & (rcode - 1)) == 0
    ash = np.int64(0)
    sh = np.zeros(d, dtype=np.int64)
    mk = rsz - 1
    for q in range(d):
        if (rad[q] & (rad[q] - 1)) != 0 or (rsz[q] & (rsz[q] - 1)) != 0:
            pow2 = False
    # the extents stored as the lowest digits (xcode > 0): decoded, not recomputed
    xsz = np.ones(d, dtype=np.int64)
    xsh = np.zeros(d, dtype=np.int64)
    if xcode > 0:
        for q in range(d):
            xsz[q] = (xcode // xrad[q]) if q == 0 else xrad[q - 1] // xrad[q]
    xmk = xsz - 1
    nzj, nnz = _nonzeros(minv)
    # every in-grid image's least extent per row axis, then along the bits
    least = np.zeros(nr + 1, dtype=np.int64)
    for q in range(nr):
        least[q] = min(max(xmin[q], 0), rwid[q] - 1)
    if nr < d:
        least[nr] = min(max(xmin[d - 1], 0), geom[2] - 1)
    if pow2:
        while (np.int64(1) << ash) < rcode:
            ash += 1
        for q in range(d):
            while (np.int64(1) << sh[q]) < rad[q]:
                sh[q] += 1
            if xcode > 0:
                while (np.int64(1) << xsh[q]) < xrad[q]:
                    xsh[q] += 1
    blo = np.empty(d)
    bhi = np.empty(d)
    n_words = cb.shape[0]
    head = 0
    tail = n_seeds
    while head < tail:
        k = np.int64(value[queue[head]])
        end = head
        while end < tail and np.int64(value[queue[end]]) == k:
            end += 1
        nf = _mark_frontier(queue, head, end, nbit, wpr, fb, fw)
        nc, nfx = _dilate_corners(fb, fw, nf, geom, rshape, rstr, rwid, least, sc)
        # the buckets in memory order (the same kills in any order): a sort of the word
        # list, or, when the words are dense (a sort's ``nc log nc`` above a scan of the
        # whole bitset), the bitset's non-zero words read in order (the same list)
        if nc * _SCAN_RATIO > n_words:
            nc = 0
            for t in range(n_words):
                if cb[t] != 0:
                    cw[nc] = t
                    nc += 1
        else:
            cw[:nc].sort()
        nxt = k + 1
        for i in range(nc):
            t = cw[i]
            bits = cb[t]
            cb[t] = 0
            r = t // wpr
            j = t % wpr
            # the corner's indices but the last are the bitset row's: once per word
            for q in range(d - 1):
                cmu[q] = ((r * nbit) // strd[q]) % shape[q]
            while bits != 0:
                lowbit = bits & (~bits + np.uint64(1))
                bits ^= lowbit
                p = j * 64 + _CTZ[(lowbit * np.uint64(_DEBRUIJN)) >> np.uint64(58)]
                c = r * nbit + p
                if nbit > 1:
                    cmu[d - 1] = p
                else:
                    cmu[d - 1] = c % shape[d - 1]
                for q in range(d):
                    base[q] = _predict_base(cmu, q, minv, nzj, nnz)
                e = offsets[c]
                stop_e = offsets[c + 1] - dead[c]
                while e < stop_e:
                    w = np.int64(words[e])
                    v = np.int64(0)
                    if pow2:
                        a = w >> ash
                        for q in range(d):
                            vmu[q] = (np.int64(np.floor(base[q] + bpred[a, q] + 0.5))
                                      + ((w >> sh[q]) & mk[q]) + rmin[q])
                            v += vmu[q] * strd[q]
                    else:
                        a = w // rcode
                        rem = w - a * rcode
                        for q in range(d):
                            vmu[q] = (np.int64(np.floor(base[q] + bpred[a, q] + 0.5))
                                      + (rem // rad[q]) % rsz[q] + rmin[q])
                            v += vmu[q] * strd[q]
                    ja = a // bpw
                    bit = np.uint64(1) << np.uint64(a - ja * bpw)
                    lbit = np.uint64(1) << np.uint64(v & 63)
                    # the packed live bit first (L3-sized: 1 bit per vertex), then the
                    # alive byte: a source outside the envelope is rejected by the bit
                    if (live[v >> 6] & lbit) != 0 and np.uint64(alive[v, ja]) & bit:
                        if mutant == 2:
                            e += 1
                            continue
                        if mutant != 1:
                            eb = np.int64(0)
                            if xcode > 0 and pow2:
                                for q in range(nr):
                                    ext[q] = ((w >> xsh[q]) & xmk[q]) + xmin[q]
                                if nr < d:
                                    eb = ((w >> xsh[d - 1]) & xmk[d - 1]) + xmin[d - 1]
                            elif xcode > 0:
                                for q in range(nr):
                                    ext[q] = (w // xrad[q]) % xsz[q] + xmin[q]
                                if nr < d:
                                    eb = (w // xrad[d - 1]) % xsz[d - 1] + xmin[d - 1]
                            else:
                                _cell_box(vmu, P, blo, bhi)
                                for q in range(nr):
                                    i0, i1 = _axis_range(blo, bhi, a, q, P)
                                    ext[q] = i1 - i0
                                if nr < d:
                                    i0, i1 = _axis_range(blo, bhi, a, d - 1, P)
                                    eb = i1 - i0
                            if mutant == 3:
                                ext[:] = 0
                                eb = 0
                                hit = _box_hit(fb, r, p, eb, ext, o, nr, rstr, wpr)
                            elif nfx >= 0:  # fx: the frontier dilated by the least extents
                                for q in range(nr):
                                    ext[q] -= least[q]
                                hit = _box_hit(fx, r, p, eb - least[nr], ext, o, nr, rstr,
                                               wpr)
                            else:
                                hit = _box_hit(fb, r, p, eb, ext, o, nr, rstr, wpr)
                            if not hit:
                                e += 1
                                continue
                        alive[v, ja] = np.uint64(alive[v, ja]) & ~bit
                        fell = True
                        for jj in range(alive.shape[1]):
                            if alive[v, jj] != 0:
                                fell = False
                        if fell:
                            if nxt >= cap:
                                return -1
                            live[v >> 6] &= ~lbit
                            value[v] = nxt
                            queue[tail] = v
                            tail += 1
                    stop_e -= 1
                    words[e] = words[stop_e]
                    words[stop_e] = w
                dead[c] = offsets[c + 1] - stop_e
        for i in range(nf):
            fb[fw[i]] = 0
        for i in range(nfx):
            fx[fxw[i]] = 0
        head = end
    return tail - n_seeds


#: value types of the sweep, smallest first (the type's maximum stands for "alive")
LEVEL_DTYPES: tuple[np.dtype[Any], ...] = (np.dtype(np.uint8), np.dtype(np.uint16),
                                           np.dtype(np.int32))


@dataclass
class CompactPrunedGraph:
    """The result of :func:`prune_compact`: what :class:`~.pruning.PrunedGraph` holds, in
    4–6 bytes per vertex.

    Attributes:
        graph: the :class:`CompactHypergraph`.
        envelope: bool ``(V,)``.
        codes: ``(V,)`` levels in a type of :data:`LEVEL_DTYPES`; its maximum ``cap`` marks
            survivors.
        alive_bits: ``(V, words)`` bitmask of the surviving edges (:func:`alive_dtype`).

    ``level``, ``alive_vertex``, ``alive_edge`` are the arrays of ``PrunedGraph`` (built on
    each access: int32, bool, bool ``(V, A)``); ``to_pruned()`` is the ``PrunedGraph``.
    """

    graph: CompactHypergraph
    envelope: np.ndarray
    codes: np.ndarray
    alive_bits: np.ndarray

    @property
    def cap(self) -> int:
        """The code of a survivor (the maximum of ``codes``' type)."""
        return int(np.iinfo(self.codes.dtype).max)

    @property
    def level(self) -> np.ndarray:
        """int32 ``(V,)``: :data:`LEVEL_ALIVE` for survivors, else the sweep of the fall."""
        lev = self.codes.astype(np.int32)
        lev[self.codes == self.cap] = LEVEL_ALIVE
        return lev

    @property
    def alive_vertex(self) -> np.ndarray:
        """bool ``(V,)``: surviving vertices."""
        return self.codes == self.cap

    @property
    def alive_edge(self) -> np.ndarray:
        """bool ``(V, A)``: surviving edges (only of surviving vertices)."""
        out = np.empty((self.graph.n_vertices, self.graph.n_actions), dtype=bool)
        unpack_alive(self.alive_bits, out)
        return out

    @property
    def n_alive(self) -> int:
        """Number of surviving vertices."""
        return int(_count_equal(self.codes, self.cap))

    @property
    def max_level(self) -> int:
        """Highest level of any pruned vertex (-1 when there is none)."""
        return int(_max_below(self.codes, self.cap))

    @property
    def nbytes(self) -> int:
        """Memory of the per-vertex arrays (bytes)."""
        return int(self.envelope.nbytes + self.codes.nbytes + self.alive_bits.nbytes)

    def to_pruned(self, graph: Hypergraph | None = None) -> PrunedGraph:
        """The :class:`~.pruning.PrunedGraph` (``graph``: the materialised look-up matrices,
        built when None)."""
        g = self.graph.materialize() if graph is None else graph
        return PrunedGraph(g, self.envelope, self.alive_vertex, self.alive_edge, self.level)


@nb.njit(cache=True)
def _count_equal(x, c):
    n = 0
    for i in range(x.shape[0]):
        if x[i] == c:
            n += 1
    return n


@nb.njit(cache=True)
def _max_below(x, c):
    m = -1
    for i in range(x.shape[0]):
        y = np.int64(x[i])
        if y != c and y > m:
            m = y
    return m


def prune_compact(graph: CompactHypergraph, envelope, index: CompactIndex | None = None,
                  level_dtype=None, _mutant: int = 0) -> CompactPrunedGraph:
    """Prune ``graph`` against ``envelope`` (bool ``(V,)`` or grid-shaped) to the fixed
    point: the levels, alive vertices and alive edges of
    ``prune(graph.materialize(), envelope)``, in a few bytes per vertex (module docstring).

    ``index``: a :class:`CompactIndex` of ``graph`` to reuse (None builds one and frees it
    on return). ``level_dtype``: the first value type tried (default ``uint8``; one of
    :data:`LEVEL_DTYPES`); a run whose levels overflow it is repeated with the next.
    ``_mutant``: tests only (:func:`_cx_sweep`)."""
    if not isinstance(graph, CompactHypergraph):
        raise ValueError(f"prune_compact needs a CompactHypergraph, got {type(graph).__name__}")
    env = as_envelope(graph.grid, envelope)
    if index is None:
        index = build_compact_index(graph)
    elif not isinstance(index, CompactIndex) or index.offsets.shape != (graph.n_vertices + 1,):
        raise ValueError("index must be the CompactIndex of this graph (build_compact_index)")
    dtypes: list[np.dtype[Any]] = list(LEVEL_DTYPES)
    if level_dtype is not None:
        if np.dtype(level_dtype) not in dtypes:
            raise ValueError(f"level_dtype must be one of {[t.name for t in dtypes]}, got "
                             f"{np.dtype(level_dtype).name}")
        dtypes = dtypes[dtypes.index(np.dtype(level_dtype)):]
    v = graph.n_vertices
    n_words = int(index.geom[4])
    wid = _id_dtype(n_words)
    fb = np.zeros(n_words, dtype=np.uint64)
    cb = np.zeros(n_words, dtype=np.uint64)
    fw = np.empty(n_words, dtype=wid)
    cw = np.empty(n_words, dtype=wid)
    cb2 = np.zeros(n_words, dtype=np.uint64)
    cw2 = np.empty(n_words, dtype=wid)
    fx = np.zeros(n_words, dtype=np.uint64)
    fxw = np.empty(n_words, dtype=wid)
    queue = np.empty(v, dtype=_id_dtype(v))
    big = index.max_bucket
    dead = np.zeros(v, dtype=np.uint8 if big < 256 else np.uint16 if big < 65536 else np.uint32)
    alive = np.empty_like(index.inmask)
    live = np.empty((v + 63) // 64, dtype=np.uint64)
    ix = (index.strd, index.offsets, index.words, index.minv, index.bpred, index.rmin,
          index.rad, np.int64(index.rcode), index.geom, index.rshape, index.rstr, index.rwid,
          index.xmin, index.xrad, np.int64(index.xcode))
    P = graph.params()
    for dt in dtypes:
        cap = int(np.iinfo(dt).max)
        value = np.empty(v, dtype=dt)
        n = _cx_init(index.inmask, env, value, alive, cap, queue)
        _pack_live(value, cap, live)
        dead.fill(0)
        if _cx_sweep(cap, queue, n, value, alive, P, ix,
                     (fb, cb, fw, cw, dead, cb2, cw2, fx, fxw, live), int(_mutant)) >= 0:
            return CompactPrunedGraph(graph, env, value, alive)
        del value
        fb.fill(0)
        cb.fill(0)
        fx.fill(0)
    raise AssertionError("int32 levels overflowed")  # pragma: no cover - levels <= V
