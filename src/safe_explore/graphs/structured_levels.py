"""Exact truncated level sweeps on bitplanes, for graphs that are translation invariant
along their first axes (the vertex classification's fast path).

**Structure.** The graph of a position–velocity model on a regular grid is translation
invariant in position away from the grid's edge: the image box of vertex ``(p, w)``
(``p`` the cell index along the first ``m`` axes, ``w`` the flat index of the other
axes) under action ``a`` is ``(p + [δlo(w, a), δhi(w, a)]) × B(w, a)``, and it leaves the
grid exactly when ``p + [δlo, δhi]`` does (or ``B`` does, for every ``p``).
:meth:`ProductStructure.detect` derives that *profile* from the look-up matrices and then
checks it against every edge: the profile reproduces ``lo``, ``hi`` (of every in-grid
edge) and ``out`` exactly, or no structure is returned and the callers use the general
engine. Nothing is assumed about the model: the check is the definition.

With ``m = 2`` the first axis indexes *rows* and the second the *bits* of one 64-bit word
per row (so ``shape[1] <= 64``); ``m = 1`` has one row. Vertex ``v = (r·NB + b)·W + w``.

**Levels on bitplanes.** ``D_k`` (cells of level ``<= k``) is one bitplane per ``(row, w)``:
``D_0 = V_j`` and ``D_{k+1} = D_k ∪ ⋂_a H^k_a`` where ``H^k_a`` (the vertices whose edge
``a`` leaves the grid or whose image meets ``D_k``) is the union of the ``D_k`` planes of the
velocity box ``B(w, a)``, dilated by the position offsets. These are the naive sweeps of
the definition (``graphs.classification.levels_reference``), truncated at the horizon
``L``, evaluated 64 cells per word. From the planes follow, per vertex, exactly the state
a truncated sweep from scratch leaves (:func:`_extract`): the level (``<= L``, else the
survivor value ``V + 1``), the alive actions of survivors (``H^{L-1}_a`` clear), a witness
(an action first hit at level ``x - 1``: it attains ``x = 1 + least image level``) and
the coefficient count (``#{a : H^{λ-2}_a clear}``, all actions at ``λ = 1``). So the
incremental re-sweep of :mod:`~safe_explore.graphs.pruning` can continue from that state.

**Windows.** A new violation set changes ``D_k`` only within ``k`` steps of its rows (the
offsets are bounded): a type built from the base recomputes the planes of those rows only
and compares them with the base's stored planes; only the vertices whose planes differ
from the base are rewritten. On the MAV graph a 2 m obstacle touches about half the rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from .hypergraph import Hypergraph

#: the bitplanes of the base and the scratch may take at most this many bytes per vertex
MAX_PLANE_BYTES_PER_VERTEX = 96


@nb.njit(cache=True)
def _derive(lo, hi, out, n_rows, nbit, inner, m, found, dr0, dr1, db0, db1, vlo, vhi):
    """Profile of each ``(w, a)`` from its first in-grid edge (``found`` False: none)."""
    n_a = out.shape[1]
    d = lo.shape[2]
    for w in range(inner):
        for a in range(n_a):
            found[w, a] = False
            for r in range(n_rows):
                if found[w, a]:
                    break
                for b in range(nbit):
                    v = (r * nbit + b) * inner + w
                    if out[v, a]:
                        continue
                    if m == 2:
                        dr0[w, a] = np.int64(lo[v, a, 0]) - r
                        dr1[w, a] = np.int64(hi[v, a, 0]) - r
                    else:
                        dr0[w, a] = 0
                        dr1[w, a] = 0
                    db0[w, a] = np.int64(lo[v, a, m - 1]) - b
                    db1[w, a] = np.int64(hi[v, a, m - 1]) - b
                    for k in range(m, d):
                        vlo[w, a, k - m] = lo[v, a, k]
                        vhi[w, a, k - m] = hi[v, a, k]
                    found[w, a] = True
                    break


@nb.njit(cache=True)
def _verify(lo, hi, out, n_rows, nbit, inner, m, found, dr0, dr1, db0, db1, vlo, vhi):
    """Does the profile reproduce ``out`` of every edge and ``lo``/``hi`` of every in-grid
    edge exactly?"""
    n_a = out.shape[1]
    d = lo.shape[2]
    for r in range(n_rows):
        for b in range(nbit):
            for w in range(inner):
                v = (r * nbit + b) * inner + w
                for a in range(n_a):
                    if not found[w, a]:
                        if not out[v, a]:
                            return False
                        continue
                    p0 = r + dr0[w, a]
                    p1 = r + dr1[w, a]
                    q0 = b + db0[w, a]
                    q1 = b + db1[w, a]
                    o = p0 < 0 or p1 > n_rows - 1 or q0 < 0 or q1 > nbit - 1
                    if o != out[v, a]:
                        return False
                    if o:
                        continue
                    if m == 2 and (np.int64(lo[v, a, 0]) != p0 or np.int64(hi[v, a, 0]) != p1):
                        return False
                    if np.int64(lo[v, a, m - 1]) != q0 or np.int64(hi[v, a, m - 1]) != q1:
                        return False
                    for k in range(m, d):
                        if lo[v, a, k] != vlo[w, a, k - m] or hi[v, a, k] != vhi[w, a, k - m]:
                            return False
    return True


@nb.njit(cache=True)
def _box_members(blo, bhi, vshape, box_w, box_n):
    """Flat inner indices ``w`` of each velocity box ``blo[i]..bhi[i]`` (C order)."""
    n_box, dv = blo.shape
    cur = np.empty(max(dv, 1), dtype=np.int64)
    for i in range(n_box):
        n = 0
        for k in range(dv):
            cur[k] = blo[i, k]
        while True:
            f = 0
            for k in range(dv):
                f = f * vshape[k] + cur[k]
            box_w[i, n] = f
            n += 1
            k = dv - 1
            while k >= 0:
                if cur[k] < bhi[i, k]:
                    cur[k] += 1
                    break
                cur[k] = blo[i, k]
                k -= 1
            if k < 0:
                break
        box_n[i] = n


@dataclass
class ProductStructure:
    """The translation-invariant profile of a graph (module docstring)."""

    m: int  # translation axes (1 or 2)
    n_rows: int  # R
    nbit: int  # NB (<= 64)
    inner: int  # W
    n_actions: int
    box: np.ndarray  # (W, A) int64 velocity-box id, -1: the edge always leaves the grid
    dr0: np.ndarray  # (W, A) int64 row offsets
    dr1: np.ndarray
    db0: np.ndarray  # (W, A) int64 bit offsets
    db1: np.ndarray
    valid: np.ndarray  # (W, A) uint64: bits whose image stays in the grid along the bit axis
    box_w: np.ndarray  # (n_box, k) int64 inner indices of each box
    box_n: np.ndarray  # (n_box,) int64
    reach_lo: int  # least row offset (<= 0)
    reach_hi: int  # largest row offset (>= 0)
    #: with two velocity axes: ``(n_box, 4)`` int64 ``[xlo, xhi, ylo, yhi]`` of each box
    #: (its members are ``x * ny + y``), else None
    box_xy: np.ndarray | None = None
    ny: int = 0  # the size of the last velocity axis (with ``box_xy``)

    @classmethod
    def detect(cls, graph: Hypergraph) -> ProductStructure | None:
        """The structure with ``m = 2`` (else ``m = 1``) translation axes when the profile
        reproduces the graph exactly; None otherwise."""
        shape = tuple(int(s) for s in graph.grid.shape)
        d = len(shape)
        for m in (2, 1):
            if d < m or shape[m - 1] > 64:
                continue
            s = cls._try(graph, shape, m)
            if s is not None:
                return s
        return None

    @classmethod
    def _try(cls, graph: Hypergraph, shape: tuple[int, ...], m: int) -> ProductStructure | None:
        n_a = graph.n_actions
        n_rows = shape[0] if m == 2 else 1
        nbit = shape[m - 1]
        inner = int(np.prod(shape[m:], dtype=np.int64))
        dv = len(shape) - m
        found = np.zeros((inner, n_a), dtype=np.bool_)
        dr0, dr1, db0, db1 = (np.zeros((inner, n_a), dtype=np.int64) for _ in range(4))
        vlo = np.zeros((inner, n_a, max(dv, 1)), dtype=np.int64)
        vhi = np.zeros((inner, n_a, max(dv, 1)), dtype=np.int64)
        _derive(graph.lo, graph.hi, graph.out, n_rows, nbit, inner, m, found, dr0, dr1, db0,
                db1, vlo, vhi)
        if not _verify(graph.lo, graph.hi, graph.out, n_rows, nbit, inner, m, found, dr0, dr1,
                       db0, db1, vlo, vhi):
            return None
        box = np.full((inner, n_a), -1, dtype=np.int64)
        if found.any():
            keys = np.concatenate([vlo, vhi], axis=2)[found][:, : 2 * dv]
            if dv:
                uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            else:
                uniq, inv = np.zeros((1, 0), np.int64), np.zeros(keys.shape[0], np.int64)
            box[found] = inv.reshape(-1)
            blo = np.ascontiguousarray(uniq[:, :dv], dtype=np.int64)
            bhi = np.ascontiguousarray(uniq[:, dv:], dtype=np.int64)
            size = np.prod(bhi - blo + 1, axis=1) if dv else np.ones(1, np.int64)
            box_w = np.zeros((uniq.shape[0], int(size.max())), dtype=np.int64)
            box_n = np.zeros(uniq.shape[0], dtype=np.int64)
            _box_members(blo, bhi, np.asarray(shape[m:], dtype=np.int64), box_w, box_n)
        else:
            box_w = np.zeros((1, 1), dtype=np.int64)
            box_n = np.zeros(1, dtype=np.int64)
        lo_b = np.maximum(0, -db0)
        hi_b = nbit - 1 - db1
        bits = np.arange(nbit, dtype=np.int64)
        ok = (bits >= lo_b[..., None]) & (bits <= hi_b[..., None])
        valid = (ok.astype(np.uint64) << bits.astype(np.uint64)).sum(axis=2, dtype=np.uint64)
        valid[~found] = 0
        reach_lo = int(min(0, dr0[found].min(initial=0)))
        reach_hi = int(max(0, dr1[found].max(initial=0)))
        box_xy = None
        if dv == 2 and found.any():
            box_xy = np.ascontiguousarray(np.stack([blo[:, 0], bhi[:, 0], blo[:, 1], bhi[:, 1]],
                                                   axis=1), dtype=np.int64)
        return cls(m, n_rows, nbit, inner, n_a, box, dr0, dr1, db0, db1, valid, box_w, box_n,
                   reach_lo, reach_hi, box_xy, int(shape[-1]) if box_xy is not None else 0)

    def plane_bytes(self, horizon: int) -> int:
        """Bytes of the stored base planes plus one scratch set (``H`` dominates)."""
        words = self.n_rows * self.inner
        return 2 * 8 * words * ((horizon + 1) + horizon * self.n_actions)


@nb.njit(cache=True, inline="always")
def _mask(n):
    if n >= 64:
        return ~np.uint64(0)
    return (np.uint64(1) << np.uint64(n)) - np.uint64(1)


@nb.njit(cache=True)
def _windows(r0, r1, n_rows, lcap, rlo, rhi, full, win):
    """Row windows per level: ``win[k] = (c0, c1, e0, e1, q0, q1)``: the rows where
    ``D_k`` may differ from the base, those where ``H^k`` may (= those of ``D_{k+1}``) and
    the rows of ``D_k`` read. Returns the final window of ``D_L``."""
    c0, c1 = r0, r1
    for k in range(lcap):
        if full:
            e0, e1 = 0, n_rows - 1
        else:
            e0 = max(0, c0 - rhi)
            e1 = min(n_rows - 1, c1 - rlo)
        win[k, 0] = c0
        win[k, 1] = c1
        win[k, 2] = e0
        win[k, 3] = e1
        win[k, 4] = max(0, e0 + rlo)
        win[k, 5] = min(n_rows - 1, e1 + rhi)
        c0, c1 = e0, e1
    win[lcap, 0] = c0
    win[lcap, 1] = c1
    win[lcap, 2] = c0
    win[lcap, 3] = c1
    win[lcap, 4] = c0
    win[lcap, 5] = c1
    return c0, c1


# Shared blocks of the two sweep kernels. Row loops run over unsigned indices: with signed
# ones Numba emits wrap-around code for negative indices on every access, which keeps LLVM
# from vectorizing them.
@nb.njit(cache=True, inline="always")
def _base_rows(k, c0, c1, q0, q1, dn, bd):
    """``D_k`` on the rows ``q0..q1`` read outside ``c0..c1`` (where it may differ) is the
    base's."""
    for w in range(dn.shape[1]):
        for r in range(np.uint64(q0), np.uint64(max(q0, min(c0, q1 + 1)))):
            dn[k, w, r] = bd[k, w, r]
        for r in range(np.uint64(max(c1 + 1, q0)), np.uint64(q1 + 1)):
            dn[k, w, r] = bd[k, w, r]


@nb.njit(cache=True, inline="always")
def _union(k, q0, q1, dn, u, box_w, box_n, ux, yr, ny, t):
    """``u[i, q0..q1]``: the union of the ``D_k`` planes of velocity box ``i``. With
    ``ux``/``yr``/``ny``/``t`` (:func:`_box_axes`; boxes that are products of two ranges)
    one axis after the other, else box by box."""
    zero = np.uint64(0)
    uq0, uq1 = np.uint64(q0), np.uint64(q1 + 1)
    if ux is not None:  # per axis: t[x, j] = ⋃ of y in range j, then ⋃ of x
        n_j = yr.shape[0]
        for x in range(dn.shape[1] // ny):
            for j in range(n_j):
                row = x * n_j + j
                for r in range(uq0, uq1):
                    t[row, r] = zero
                for y in range(yr[j, 0], yr[j, 1] + 1):
                    ww = x * ny + y
                    for r in range(uq0, uq1):
                        t[row, r] |= dn[k, ww, r]
        for i in range(box_n.shape[0]):
            for r in range(uq0, uq1):
                u[i, r] = zero
            for x in range(ux[i, 0], ux[i, 1] + 1):
                row = x * n_j + ux[i, 2]
                for r in range(uq0, uq1):
                    u[i, r] |= t[row, r]
    else:
        for i in range(box_n.shape[0]):
            for r in range(uq0, uq1):
                u[i, r] = zero
            for j in range(box_n[i]):
                ww = box_w[i, j]
                for r in range(uq0, uq1):
                    u[i, r] |= dn[k, ww, r]


@nb.njit(cache=True, inline="always")
def _word_start(e0, e1, acc, dacc, allb):
    """Reset the row accumulators of one inner cell: ``⋂_a H`` and the changed bits."""
    for r in range(np.uint64(e0), np.uint64(e1 + 1)):
        acc[r] = allb
        dacc[r] = np.uint64(0)


@nb.njit(cache=True, inline="always")
def _word_end(k, w, e0, e1, full, dn, acc, dacc, diff):
    """``D_{k+1} = D_k ∪ ⋂_a H^k_a`` on rows ``e0..e1`` of inner cell ``w``; the changed
    bits go to ``diff`` (not ``full``)."""
    for r in range(np.uint64(e0), np.uint64(e1 + 1)):
        dn[k + 1, w, r] = dn[k, w, r] | acc[r]
    if not full:
        for r in range(np.uint64(e0), np.uint64(e1 + 1)):
            diff[w, r] |= dacc[r]


@nb.njit(cache=True)
def _sweep(full, win, lcap, nbit, box, dr0, dr1, db0, db1, valid, box_w, box_n, dn, hn, bd,
           bh, u, diff, tx, ty, acc, dacc):
    """The planes ``D_1..D_L`` and ``H^0..H^{L-1}`` over the windows (``dn[0]`` set on rows
    ``win[0, 0..1]``); ``diff[w, r]`` gets the bits whose planes differ from the base's
    (``full``: no base, every row). Planes are stored row-innermost (``dn[k, w, r]``,
    ``hn[k, w, a, r]``, ``u[box, r]``) so that every inner loop runs over the rows of a
    window with loop-invariant offsets and vectorizes; ``tx``, ``ty``, ``acc``, ``dacc``
    are row scratch vectors."""
    n_w, n_a = box.shape
    n_rows = dn.shape[2]
    allb = _mask(nbit)
    zero = np.uint64(0)
    for k in range(lcap):
        c0, c1, e0, e1, q0, q1 = win[k, 0], win[k, 1], win[k, 2], win[k, 3], win[k, 4], win[k, 5]
        if not full:
            _base_rows(k, c0, c1, q0, q1, dn, bd)
        _union(k, q0, q1, dn, u, box_w, box_n, None, None, 0, None)
        for w in range(n_w):
            _word_start(e0, e1, acc, dacc, allb)
            for a in range(n_a):
                i = box[w, a]
                d0 = dr0[w, a]
                d1 = dr1[w, a]
                for r in range(e0, e1 + 1):
                    ty[r] = allb
                if i >= 0:  # rows whose image stays in the grid along the rows
                    lo_r = max(e0, -d0)
                    hi_r = min(e1, n_rows - 1 - d1)
                    if lo_r <= hi_r:
                        for r in range(lo_r, hi_r + 1):
                            tx[r] = zero
                        for sft in range(d0, d1 + 1):
                            for r in range(lo_r, hi_r + 1):
                                tx[r] |= u[i, r + sft]
                        vinv = ~valid[w, a]
                        for r in range(lo_r, hi_r + 1):
                            ty[r] = vinv
                        for t in range(db0[w, a], db1[w, a] + 1):
                            if t >= 0:
                                sh = np.uint64(t)
                                for r in range(lo_r, hi_r + 1):
                                    ty[r] |= tx[r] >> sh
                            else:
                                sh = np.uint64(-t)
                                for r in range(lo_r, hi_r + 1):
                                    ty[r] |= tx[r] << sh
                        for r in range(lo_r, hi_r + 1):
                            ty[r] &= allb
                if not full:  # before the write: ``bh`` may be ``hn`` (in place)
                    for r in range(e0, e1 + 1):
                        dacc[r] |= ty[r] ^ bh[k, w, a, r]
                for r in range(e0, e1 + 1):
                    hn[k, w, a, r] = ty[r]
                    acc[r] &= ty[r]
            _word_end(k, w, e0, e1, full, dn, acc, dacc, diff)


def _fused_terms(st: ProductStructure) -> np.ndarray | None:
    """Per ``(w, a)``: ``[box, three row offsets, three (right, left) shift pairs]`` for
    :func:`_sweep3`, or None when a row or bit span exceeds 3. A span of 1 or 2 repeats its
    last term (OR is idempotent), and a bit offset ``t`` is the pair ``(t, 0)`` for
    ``t >= 0``, else ``(0, -t)``: ``(x >> p) << q`` is exactly the shift by ``t``."""
    found = st.box >= 0
    rs = st.dr1 - st.dr0
    bs = st.db1 - st.db0
    if found.any() and (rs[found].max() > 2 or bs[found].max() > 2):
        return None
    pk = np.zeros((*st.box.shape, 10), dtype=np.int64)
    pk[..., 0] = st.box
    for j in range(3):
        pk[..., 1 + j] = st.dr0 + np.minimum(j, rs)
        t = st.db0 + np.minimum(j, bs)
        pk[..., 4 + 2 * j] = np.maximum(t, 0)
        pk[..., 5 + 2 * j] = np.maximum(-t, 0)
    pk[~found, 1:] = 0
    return pk


@nb.njit(cache=True)
def _sweep3(full, win, lcap, nbit, pk, valid, box_w, box_n, dn, hn, bd, bh, u, diff, acc,
            dacc, tmp, inplace=False, ux=None, yr=None, ny=0, t=None):
    """:func:`_sweep` with every row and bit span at most 3 (:func:`_fused_terms`): one
    branch-free loop over the rows per ``(w, a)``, with the same planes. ``inplace``:
    ``bd``/``bh`` are ``dn``/``hn`` themselves (a type's own planes); ``H`` is then
    computed into the row scratch ``tmp`` and compared with the old planes before it is
    written. ``ux``/``yr``/``ny``/``t`` (:func:`_box_axes`): the velocity boxes are
    products of two ranges, and their union is taken one axis after the other.

    The main row loops (the union, ``H`` and the accumulators) run over unsigned indices
    and write at most two arrays besides the one they read, so that LLVM vectorizes them
    (with signed indices Numba emits wrap-around code per access, and more arrays exceed
    the runtime aliasing checks LLVM inserts; checked on the disassembly, 2026-12-22)."""
    n_w, n_a = pk.shape[0], pk.shape[1]
    n_rows = dn.shape[2]
    allb = _mask(nbit)
    for k in range(lcap):
        c0, c1, e0, e1, q0, q1 = win[k, 0], win[k, 1], win[k, 2], win[k, 3], win[k, 4], win[k, 5]
        if not full and not inplace:
            _base_rows(k, c0, c1, q0, q1, dn, bd)
        _union(k, q0, q1, dn, u, box_w, box_n, ux, yr, ny, t)
        for w in range(n_w):
            _word_start(e0, e1, acc, dacc, allb)
            for a in range(n_a):
                i = pk[w, a, 0]
                if i < 0:  # the edge always leaves the grid
                    lo_r, hi_r = e1 + 1, e1
                else:
                    lo_r = max(e0, -pk[w, a, 1])
                    hi_r = min(e1, n_rows - 1 - pk[w, a, 3])
                # rows whose image leaves the grid along the rows: H = every bit
                for r in range(e0, min(lo_r, e1 + 1)):
                    if not full:
                        dacc[r] |= allb ^ bh[k, w, a, r]
                    hn[k, w, a, r] = allb
                for r in range(max(hi_r + 1, e0), e1 + 1):
                    if not full:
                        dacc[r] |= allb ^ bh[k, w, a, r]
                    hn[k, w, a, r] = allb
                if lo_r > hi_r:
                    continue
                # row offsets as unsigned (r + o >= 0 on these rows: wrapping sums)
                o0, o1, o2 = np.uint64(pk[w, a, 1]), np.uint64(pk[w, a, 2]), np.uint64(pk[w, a, 3])
                p0, q0_ = np.uint64(pk[w, a, 4]), np.uint64(pk[w, a, 5])
                p1, q1_ = np.uint64(pk[w, a, 6]), np.uint64(pk[w, a, 7])
                p2, q2_ = np.uint64(pk[w, a, 8]), np.uint64(pk[w, a, 9])
                vinv = ~valid[w, a] & allb
                ulo, uhi = np.uint64(lo_r), np.uint64(hi_r + 1)
                hrow = tmp if inplace else hn[k, w, a]
                for r in range(ulo, uhi):
                    x = u[i, r + o0] | u[i, r + o1] | u[i, r + o2]
                    hrow[r] = (vinv | ((x >> p0) << q0_) | ((x >> p1) << q1_)
                               | ((x >> p2) << q2_)) & allb
                if full:
                    for r in range(ulo, uhi):
                        acc[r] &= hrow[r]
                elif inplace:
                    for r in range(ulo, uhi):
                        dacc[r] |= hrow[r] ^ hn[k, w, a, r]
                        acc[r] &= hrow[r]
                    for r in range(ulo, uhi):
                        hn[k, w, a, r] = hrow[r]
                else:
                    for r in range(ulo, uhi):
                        dacc[r] |= hrow[r] ^ bh[k, w, a, r]
                        acc[r] &= hrow[r]
            _word_end(k, w, e0, e1, full, dn, acc, dacc, diff)


def _box_axes(st: ProductStructure):
    """For the per-axis union of :func:`_sweep3`: ``ux`` ``(n_box, 3)`` = ``[xlo, xhi, j]``
    with ``yr[j]`` the box's range of the last axis, ``yr`` ``(J, 2)`` the distinct ranges;
    None without ``box_xy``."""
    if st.box_xy is None:
        return None
    yr, inv = np.unique(st.box_xy[:, 2:4], axis=0, return_inverse=True)
    ux = np.stack([st.box_xy[:, 0], st.box_xy[:, 1], inv.reshape(-1)], axis=1)
    return np.ascontiguousarray(ux, dtype=np.int64), np.ascontiguousarray(yr, dtype=np.int64)


@nb.njit(cache=True, inline="always")
def _extract_word(w, r, bits, ld, lh, wi, ri, lcap, nbit, n_w, cap, values, alive, wit,
                  coef):
    """The state of the vertices of the bits ``bits`` of word ``(w, r)`` into the arrays
    (module docstring), from the planes ``ld[k, wi, ri]`` (``D_k``) and ``lh[k, wi, a, ri]``
    (``H^k_a``): a type's planes (``wi, ri = w, r``: only the levels a vertex needs are
    read) or a gathered copy of the word's. Returns the number of vertices whose stored
    value changed."""
    n_a = lh.shape[2]
    nw = alive.shape[1]
    bpw = alive.itemsize * 8
    one = np.uint64(1)
    changed = 0
    while bits != 0:
        low = bits & (~bits + one)
        bits ^= low
        b = 0
        while (low >> np.uint64(b)) != one:
            b += 1
        bb = np.uint64(b)
        v = (r * nbit + b) * n_w + w
        x = lcap + 1
        for k in range(lcap + 1):
            if (ld[k, wi, ri] >> bb) & one:
                x = k
                break
        val = cap if x > lcap else x
        if np.int64(values[v]) != val:
            changed += 1
        values[v] = val
        for j in range(nw):
            alive[v, j] = 0
        if x > lcap:  # survivor: the edges not hit below L
            for a in range(n_a):
                if ((lh[lcap - 1, wi, a, ri] >> bb) & one) == 0:
                    j = a // bpw
                    alive[v, j] = alive[v, j] | (one << np.uint64(a - j * bpw))
            wit[v] = 0
        elif x >= 2:  # an action first hit at level x - 1
            arg = 0
            for a in range(n_a):
                if ((lh[x - 1, wi, a, ri] >> bb) & one) != 0 and \
                        ((lh[x - 2, wi, a, ri] >> bb) & one) == 0:
                    arg = a
                    break
            wit[v] = arg
        else:
            wit[v] = 0
        lam = min(x, lcap)
        if lam == 0:
            coef[v] = 0
        elif lam == 1:
            coef[v] = n_a
        else:
            cnt = 0
            for a in range(n_a):
                if ((lh[lam - 2, wi, a, ri] >> bb) & one) == 0:
                    cnt += 1
            coef[v] = cnt
    return changed


@nb.njit(cache=True)
def _extract(full, win, lcap, nbit, cap, dn, hn, bd, bh, diff, values, alive, wit, coef):
    """Per vertex of the bits in ``diff`` (every vertex when ``full``) on the rows of the
    final window: the state a truncated sweep from scratch leaves (module docstring).
    Returns the number of vertices whose stored value changed.

    The planes of one word ``(w, r)`` are gathered first (``D_k`` from ``dn`` on the rows
    level ``k`` read, ``win[k, 4..5]``, ``H^k`` on the rows it computed, ``win[k, 2..3]``,
    and from the base's ``bd``/``bh`` elsewhere: equal to the base there), then its bits
    are read from the gathered copy (:func:`_extract_word`)."""
    n_w, n_rows = dn.shape[1], dn.shape[2]
    n_a = hn.shape[2]
    allb = _mask(nbit)
    r0, r1 = (0, n_rows - 1) if full else (win[lcap, 0], win[lcap, 1])
    ld = np.empty((lcap + 1, 1, 1), dtype=np.uint64)
    lh = np.empty((max(lcap, 1), 1, n_a, 1), dtype=np.uint64)
    changed = 0
    for w in range(n_w):
        for r in range(r0, r1 + 1):
            bits = allb if full else diff[w, r]
            if bits == 0:
                continue
            for k in range(lcap + 1):
                if full or win[k, 4] <= r <= win[k, 5]:
                    ld[k, 0, 0] = dn[k, w, r]
                else:
                    ld[k, 0, 0] = bd[k, w, r]
            for k in range(lcap):
                if full or win[k, 2] <= r <= win[k, 3]:
                    for a in range(n_a):
                        lh[k, 0, a, 0] = hn[k, w, a, r]
                else:
                    for a in range(n_a):
                        lh[k, 0, a, 0] = bh[k, w, a, r]
            changed += _extract_word(w, r, bits, ld, lh, 0, 0, lcap, nbit, n_w, cap, values,
                                     alive, wit, coef)
    return changed


@nb.njit(cache=True)
def _extract_pending(dn, hn, pending, r0, r1, lcap, nbit, cap, values, alive, wit, coef):
    """The state of every vertex of ``pending`` (rows ``r0..r1``, where a type's own planes
    ``dn``/``hn`` are written) into the arrays; ``pending`` is cleared there."""
    n_w = dn.shape[1]
    for w in range(n_w):
        for r in range(r0, r1 + 1):
            bits = pending[w, r]
            if bits == 0:
                continue
            _extract_word(w, r, bits, dn, hn, w, r, lcap, nbit, n_w, cap, values, alive, wit,
                          coef)
            pending[w, r] = 0


@nb.njit(cache=True, inline="always")
def box_off_grid(i0, i1, shape, b) -> bool:
    """Whether the inclusive index box ``i0[b]..i1[b]`` leaves the grid ``shape`` (or is
    empty) on some axis: the box kernels then read nothing of it."""
    for k in range(i0.shape[1]):
        if i0[b, k] < 0 or i1[b, k] >= shape[k] or i1[b, k] < i0[b, k]:
            return True
    return False


@nb.njit(cache=True)
def _extract_boxes(i0, i1, m, shape, dn, hn, pending, lcap, cap, values, alive, wit, coef):
    """:func:`_extract_pending` restricted to the vertices of the inclusive index boxes
    ``i0[b]..i1[b]`` (``(B, d)`` grid indices, unclipped: a box leaving the grid is
    skipped, nothing of it is read). Returns the number of vertices written."""
    n_b, d = i0.shape
    n_w = dn.shape[1]
    nbit = shape[m - 1]
    one = np.uint64(1)
    cur = np.empty(max(d - m, 1), dtype=np.int64)
    n = 0
    for b in range(n_b):
        if box_off_grid(i0, i1, shape, b):
            continue
        q0, q1 = i0[b, m - 1], i1[b, m - 1]
        span = q1 - q0 + 1
        mask = (~np.uint64(0) if span >= 64 else (one << np.uint64(span)) - one) \
            << np.uint64(q0)
        ra, rb = (i0[b, 0], i1[b, 0]) if m == 2 else (0, 0)
        for r in range(ra, rb + 1):
            for k in range(m, d):
                cur[k - m] = i0[b, k]
            while True:
                w = 0
                for k in range(m, d):
                    w = w * shape[k] + cur[k - m]
                bits = pending[w, r] & mask
                if bits != 0:
                    _extract_word(w, r, bits, dn, hn, w, r, lcap, nbit, n_w, cap, values,
                                  alive, wit, coef)
                    pending[w, r] ^= bits
                    n += 1
                k = d - 1
                while k >= m:
                    if cur[k - m] < i1[b, k]:
                        cur[k - m] += 1
                        break
                    cur[k - m] = i0[b, k]
                    k -= 1
                if k < m:
                    break
    return n


@nb.njit(cache=True)
def _extract_boxes_slots(i0, i1, m, shape, dn_all, hn_all, pend_all, bufs, slots, lcap, cap,
                         values, alive, wit, coef):
    """:func:`_extract_boxes` for several types at once: type ``t`` with ``bufs[t] >= 0``
    has the planes ``dn_all[bufs[t]]``, ``hn_all[...]``, ``pend_all[...]`` and the arrays
    of slot ``slots[t]``. Returns the number of words written."""
    n = 0
    for t in range(bufs.shape[0]):
        bi = bufs[t]
        if bi < 0:
            continue
        j = slots[t]
        n += _extract_boxes(i0, i1, m, shape, dn_all[bi], hn_all[bi], pend_all[bi], lcap,
                            cap, values[j], alive[j], wit[j], coef[j])
    return n


@nb.njit(cache=True)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@nb.njit(cache=True)
def _count_changed(dn, old, r0, r1, o0):
    """The vertices of rows ``r0..r1`` whose level (the least ``k`` with the vertex in
    ``D_k``) differs between the planes ``dn`` and ``old`` (``old``'s rows start at row
    ``o0``): the vertices whose stored value a sweep changes."""
    n = 0
    x = np.empty(dn.shape[2], dtype=np.uint64)
    ur0, ur1, uo = np.uint64(r0), np.uint64(r1 + 1), np.uint64(o0)
    for w in range(dn.shape[1]):
        for r in range(ur0, ur1):
            x[r] = 0
        for k in range(dn.shape[0]):
            for r in range(ur0, ur1):
                x[r] |= dn[k, w, r] ^ old[k, w, r - uo]
        for r in range(ur0, ur1):
            n += _popcount(x[r])
    return n


@nb.njit(cache=True)
def _copy_rows(dn, hn, bd, bh, r0, r1, isbase):
    """``dn[..., r]  = bd[..., r]`` and the same for ``hn``/``bh`` on the rows ``r0..r1``
    that do not hold the base's planes already (``isbase[r]``)."""
    for k in range(bd.shape[0]):
        for w in range(bd.shape[1]):
            for r in range(r0, r1 + 1):
                if not isbase[r]:
                    dn[k, w, r] = bd[k, w, r]
    for k in range(bh.shape[0]):
        for w in range(bh.shape[1]):
            for a in range(bh.shape[2]):
                for r in range(r0, r1 + 1):
                    if not isbase[r]:
                        hn[k, w, a, r] = bh[k, w, a, r]


@nb.njit(cache=True)
def _fill(dn, hn, bd, bh, win, lcap, r0, r1, isbase):
    """After a sweep from the base into ``dn``/``hn``: the base's planes on the rows of
    ``r0..r1`` the sweep did not write (``D_k`` was written on ``win[k, 4..5]`` for
    ``k < L`` and ``D_L`` on ``win[L, 0..1]``; ``H^k`` on ``win[k, 2..3]``), except those
    that hold them already (``isbase[r]``)."""
    for k in range(lcap + 1):
        a, b = (win[k, 4], win[k, 5]) if k < lcap else (win[k, 0], win[k, 1])
        for w in range(bd.shape[1]):
            for r in range(r0, min(a, r1 + 1)):
                if not isbase[r]:
                    dn[k, w, r] = bd[k, w, r]
            for r in range(max(b + 1, r0), r1 + 1):
                if not isbase[r]:
                    dn[k, w, r] = bd[k, w, r]
    for k in range(lcap):
        a, b = win[k, 2], win[k, 3]
        for w in range(bh.shape[1]):
            for x in range(bh.shape[2]):
                for r in range(r0, min(a, r1 + 1)):
                    if not isbase[r]:
                        hn[k, w, x, r] = bh[k, w, x, r]
                for r in range(max(b + 1, r0), r1 + 1):
                    if not isbase[r]:
                        hn[k, w, x, r] = bh[k, w, x, r]


@nb.njit(cache=True)
def _seed(ids, nbit, n_w, win, dn, bd, diff, full):
    """``D_0 = base D_0 ∪ V`` on rows ``win[0, 0..1]``; the bits of ``V`` go to ``diff``
    (cleared on the final window first)."""
    r0, r1 = win[0, 0], win[0, 1]
    lcap = win.shape[0] - 1
    if not full:
        for w in range(n_w):
            for r in range(win[lcap, 0], win[lcap, 1] + 1):
                diff[w, r] = 0
    for w in range(n_w):
        for r in range(r0, r1 + 1):
            dn[0, w, r] = np.uint64(0) if full else bd[0, w, r]
    for i in range(ids.shape[0]):
        v = ids[i]
        w = v % n_w
        p = v // n_w
        r = p // nbit
        b = p - r * nbit
        bit = np.uint64(1) << np.uint64(b)
        if not full and not (bd[0, w, r] & bit):
            diff[w, r] |= bit
        dn[0, w, r] |= bit


class StructuredSweeper:
    """Bitplane level sweeps of one graph with a :class:`ProductStructure`, holding the base
    state's planes (module docstring)."""

    def __init__(self, structure: ProductStructure, horizon: int, n_vertices: int) -> None:
        s = structure
        self.s = s
        self.horizon = int(horizon)
        self.cap = int(n_vertices) + 1
        lc = self.horizon
        # row-innermost planes: dn[k, w, r], hn[k, w, a, r], u[box, r], diff[w, r]
        self.dn = np.zeros((lc + 1, s.inner, s.n_rows), dtype=np.uint64)
        self.hn = np.zeros((lc, s.inner, s.n_actions, s.n_rows), dtype=np.uint64)
        self.bd = np.zeros((1, 1, 1), dtype=np.uint64)
        self.bh = np.zeros((1, 1, 1, 1), dtype=np.uint64)
        self.u = np.zeros((s.box_n.shape[0], s.n_rows), dtype=np.uint64)
        self.diff = np.zeros((s.inner, s.n_rows), dtype=np.uint64)
        self.rowtmp = np.zeros((4, s.n_rows), dtype=np.uint64)
        self.win = np.zeros((lc + 1, 6), dtype=np.int64)
        self.has_base = False
        #: the vertex id range ``[lo, hi)`` the last :meth:`sweep_type` may have written
        #: (or, when lazy, left to :meth:`materialize`)
        self.written = (0, 0)
        #: the fused kernel's terms (None: a span exceeds 3, the general loop kernel runs)
        self.fused = _fused_terms(s)
        #: the per-axis union of the velocity boxes (None: box by box)
        self.axes = _box_axes(s) if self.fused is not None else None
        if self.axes is not None:
            self.tbox = np.zeros((s.inner // s.ny * self.axes[1].shape[0], s.n_rows),
                                 dtype=np.uint64)

    def _axes_args(self) -> tuple:
        if self.axes is None:
            return None, None, 0, None
        return self.axes[0], self.axes[1], self.s.ny, self.tbox

    @property
    def nbytes(self) -> int:
        """Bytes held by the sweeper's work arrays."""
        return int(sum(a.nbytes for a in (self.dn, self.hn, self.bd, self.bh, self.u,
                                          self.diff, self.rowtmp)))

    def _run(self, full: bool, ids: np.ndarray, r0: int, r1: int) -> None:
        s = self.s
        _windows(r0, r1, s.n_rows, self.horizon, s.reach_lo, s.reach_hi, full, self.win)
        _seed(ids, s.nbit, s.inner, self.win, self.dn, self.bd, self.diff, full)
        if self.fused is not None:
            _sweep3(full, self.win, self.horizon, s.nbit, self.fused, s.valid, s.box_w,
                    s.box_n, self.dn, self.hn, self.bd, self.bh, self.u, self.diff,
                    self.rowtmp[2], self.rowtmp[3], self.rowtmp[1], False,
                    *self._axes_args())
            return
        _sweep(full, self.win, self.horizon, s.nbit, s.box, s.dr0, s.dr1, s.db0, s.db1,
               s.valid, s.box_w, s.box_n, self.dn, self.hn, self.bd, self.bh, self.u,
               self.diff, self.rowtmp[0], self.rowtmp[1], self.rowtmp[2], self.rowtmp[3])

    def build_base(self, values, alive, wit, coef) -> None:
        """The base state (no violation cell) into the arrays; its planes are kept."""
        empty = np.zeros(0, dtype=np.int64)
        self._run(True, empty, 0, self.s.n_rows - 1)
        _extract(True, self.win, self.horizon, self.s.nbit, self.cap, self.dn, self.hn,
                 self.bd, self.bh, self.diff, values, alive, wit, coef)
        self.bd = self.dn.copy()
        self.bh = self.hn.copy()
        self.has_base = True

    #: measured on the MAV graph (one core): seconds per bitplane word-item of a window
    #: (row × inner cell × action × level), and per new cell of an incremental re-sweep
    SEC_PER_ITEM = 33e-9
    SEC_PER_RESWEPT_CELL = 20e-6

    def rebuild_pays(self, n_new: int, rows: np.ndarray) -> bool:
        """Is rebuilding a type from the base over the window of its cells (on ``rows``)
        expected to be faster than re-sweeping ``n_new`` added cells? (Either gives the same
        capped levels and coefficients; this only picks the cheaper.)"""
        s = self.s
        span = int(rows.max() - rows.min() + 1) + self.horizon * (s.reach_hi - s.reach_lo)
        items = min(span, s.n_rows) * s.inner * s.n_actions * self.horizon
        return n_new * self.SEC_PER_RESWEPT_CELL > items * self.SEC_PER_ITEM + 3e-3

    def rows_of(self, ids: np.ndarray) -> np.ndarray:
        """The bitplane row (one 64-bit word line) of each flat vertex id in ``ids``."""
        return ids // (self.s.nbit * self.s.inner)

    def add_to_base(self, ids: np.ndarray, values, alive, wit, coef) -> int:
        """Arrays holding the base state become the state of violation cells ``ids``
        (sorted unique); returns the number of vertices whose stored value changed."""
        if not self.has_base:
            raise RuntimeError("build_base first")
        if ids.size == 0:
            return 0
        rows = ids // (self.s.nbit * self.s.inner)
        self._run(False, ids, int(rows.min()), int(rows.max()))
        return int(_extract(False, self.win, self.horizon, self.s.nbit, self.cap, self.dn,
                            self.hn, self.bd, self.bh, self.diff, values, alive, wit, coef))

    def new_planes(self) -> TypePlanes:
        """Empty planes for one type (they stand for the base's until a sweep writes them)."""
        if not self.has_base:
            raise RuntimeError("build_base first")
        return TypePlanes(self._alloc(1), 0)

    def _alloc(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked arrays for ``n`` plane buffers: ``dn``, ``hn``, ``pending``."""
        return (np.empty((n, *self.bd.shape), dtype=np.uint64),
                np.empty((n, *self.bh.shape), dtype=np.uint64),
                np.zeros((n, *self.diff.shape), dtype=np.uint64))

    def new_buffers(self, n: int) -> list[TypePlanes]:
        """``n`` planes as :meth:`new_planes`, stored in three stacked arrays
        (:attr:`stack`: ``dn``, ``hn``, ``pending``, buffer first) so that one kernel can
        read them all; each knows its ``index`` in the stack."""
        if not self.has_base:
            raise RuntimeError("build_base first")
        #: the stacked arrays of :meth:`new_buffers`
        self.stack = self._alloc(n)
        return [TypePlanes(self.stack, i) for i in range(n)]

    def clean(self, planes: TypePlanes) -> None:
        """Make every row of the buffer ``planes`` hold the base's planes (``isbase``), so
        that a later sweep into it skips their copies; for buffers no type holds."""
        planes.clear()
        nb_ = ~planes.isbase
        if nb_.any():
            rows = np.flatnonzero(nb_)
            _copy_rows(planes.dn, planes.hn, self.bd, self.bh, int(rows[0]), int(rows[-1]),
                       planes.isbase)
            planes.isbase[:] = True

    def sweep_type(self, planes: TypePlanes, ids: np.ndarray, values, alive, wit,
                   coef, lazy: bool = False) -> int:
        """Add violation cells ``ids`` (sorted unique, none of them in the type yet) to the
        type whose planes are ``planes`` and whose state is in the arrays, in place.

        The arrays must hold the state extracted from ``planes`` (the base state for fresh
        planes), except at the vertices of ``planes.pending``. ``D_k`` only grows with the
        violation set, and it changes only within ``k`` steps of the rows of ``ids``, so the
        sweep runs over the windows of ``ids`` alone, starting from the type's own planes,
        and only the vertices whose planes changed are rewritten. ``lazy``: they are not
        written but added to ``planes.pending`` (:meth:`materialize` writes them; the planes
        are the type's state). Returns the number of vertices whose stored value changed
        (with ``lazy``: whose stored value the writes will change).
        """
        self.written = (0, 0)
        if ids.size == 0:
            return 0
        s = self.s
        rows = ids // (s.nbit * s.inner)
        _windows(int(rows.min()), int(rows.max()), s.n_rows, self.horizon, s.reach_lo,
                 s.reach_hi, False, self.win)
        # rows read or written: the type's planes must hold its state there (base rows
        # are copied in where the planes have not been written yet)
        need0 = int(self.win[:, 4].min())
        need1 = int(self.win[:, 5].max())
        dn, hn = planes.dn, planes.hn
        fresh = planes.r0 > planes.r1
        if fresh:  # the type's planes are the base's: sweep from the base's, fill after
            bd, bh = self.bd, self.bh
        else:  # in place: rows not written yet get the base's planes first
            planes.cover(need0, need1, self.bd, self.bh)
            bd, bh = dn, hn
        f0, f1 = int(self.win[self.horizon, 0]), int(self.win[self.horizon, 1])
        if lazy and not fresh:  # the levels before the sweep (the count of changed values)
            old_d = np.ascontiguousarray(dn[:, :, f0:f1 + 1])
        _seed(ids, s.nbit, s.inner, self.win, dn, bd, self.diff, False)
        if self.fused is not None:
            _sweep3(False, self.win, self.horizon, s.nbit, self.fused, s.valid, s.box_w,
                    s.box_n, dn, hn, bd, bh, self.u, self.diff, self.rowtmp[2],
                    self.rowtmp[3], self.rowtmp[1], not fresh, *self._axes_args())
        else:
            _sweep(False, self.win, self.horizon, s.nbit, s.box, s.dr0, s.dr1, s.db0,
                   s.db1, s.valid, s.box_w, s.box_n, dn, hn, bd, bh, self.u, self.diff,
                   self.rowtmp[0], self.rowtmp[1], self.rowtmp[2], self.rowtmp[3])
        if fresh:
            _fill(dn, hn, self.bd, self.bh, self.win, self.horizon, need0, need1,
                  planes.isbase)
            planes.r0, planes.r1 = need0, need1
        planes.isbase[need0:need1 + 1] = False  # (rows the sweep or the fill wrote)
        per_row = s.nbit * s.inner
        self.written = (f0 * per_row, (f1 + 1) * per_row)
        if lazy:
            planes.defer(self.diff, f0, f1)
            if fresh:
                return int(_count_changed(dn, self.bd, f0, f1, 0))
            return int(_count_changed(dn, old_d, f0, f1, f0))
        return int(_extract(False, self.win, self.horizon, s.nbit, self.cap, dn, hn, dn, hn,
                            self.diff, values, alive, wit, coef))

    def materialize(self, planes: TypePlanes, values, alive, wit, coef,
                    boxes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                    ) -> tuple[int, int]:
        """Write the state of the vertices of ``planes.pending`` into the arrays, from the
        type's planes; with ``boxes = (i0, i1, shape)`` only those of the inclusive index
        boxes ``i0[b]..i1[b]`` (``(B, d)``) of the grid of ``shape``. Returns the vertex id
        range ``[lo, hi)`` written (``(0, 0)``: none)."""
        if planes.p0 > planes.p1:
            return 0, 0
        s = self.s
        per_row = s.nbit * s.inner
        span = (planes.p0 * per_row, (planes.p1 + 1) * per_row)
        if boxes is None:
            _extract_pending(planes.dn, planes.hn, planes.pending, planes.p0, planes.p1,
                             self.horizon, s.nbit, self.cap, values, alive, wit, coef)
            planes.p0, planes.p1 = 0, -1
            return span
        if _extract_boxes(boxes[0], boxes[1], s.m, boxes[2], planes.dn, planes.hn,
                          planes.pending, self.horizon, self.cap, values, alive, wit,
                          coef) == 0:
            return 0, 0
        return span


class TypePlanes:
    """One violation type's bitplanes ``D_0..D_L`` and ``H^0..H^{L-1}`` (the layout of
    :class:`StructuredSweeper`'s), written on the rows ``r0..r1`` only: the type's planes
    equal the base's on every other row."""

    def __init__(self, stack: tuple[np.ndarray, np.ndarray, np.ndarray], index: int) -> None:
        #: the stacked arrays ``(dn, hn, pending)`` (buffer first) holding these planes at
        #: ``index``; the planes are read through them (not held as views), so a deep copy
        #: of a classifier keeps every buffer in the copied stack its kernels read
        self.stack = stack
        self.index = int(index)
        self.r0 = 0
        self.r1 = -1  # no row written: the base's planes
        self.p0 = 0  # pending words on rows p0..p1 only
        self.p1 = -1
        #: rows on which the buffer holds the base's planes (copies of them are skipped)
        self.isbase = np.zeros(stack[0].shape[3], dtype=np.bool_)

    @property
    def dn(self) -> np.ndarray:
        """``D_k`` planes, ``(L + 1, W, R)``."""
        return self.stack[0][self.index]

    @property
    def hn(self) -> np.ndarray:
        """``H^k_a`` planes, ``(L, W, A, R)``."""
        return self.stack[1][self.index]

    @property
    def pending(self) -> np.ndarray:
        """``(W, R)`` words: the vertices whose state in the type's arrays is stale (the
        planes hold it)."""
        return self.stack[2][self.index]

    def touch(self) -> None:
        """Write every page of the planes once (their first touch costs page faults)."""
        self.dn.fill(0)
        self.hn.fill(0)
        self.pending.fill(0)
        self.isbase[:] = False

    def defer(self, bits: np.ndarray, r0: int, r1: int) -> None:
        """The vertices of ``bits`` (``(w, r)`` words) on rows ``r0..r1`` become pending."""
        self.pending[:, r0:r1 + 1] |= bits[:, r0:r1 + 1]
        if self.p0 > self.p1:
            self.p0, self.p1 = r0, r1
        else:
            self.p0, self.p1 = min(self.p0, r0), max(self.p1, r1)

    @property
    def has_pending(self) -> bool:
        """Whether some vertex's state is held by the planes only."""
        return self.p0 <= self.p1

    def clear(self) -> None:
        """Back to the base's planes (no row written, nothing pending: the arrays must be
        reset to the base's state too)."""
        self.r0, self.r1 = 0, -1
        if self.p0 <= self.p1:
            self.pending[:, self.p0:self.p1 + 1] = 0
        self.p0, self.p1 = 0, -1

    def cover(self, q0: int, q1: int, bd: np.ndarray, bh: np.ndarray) -> None:
        """Make rows ``q0..q1`` hold the type's planes: copy the base's planes ``bd``/``bh``
        to the rows of ``q0..q1`` not written yet (the written rows become the hull)."""
        if self.r0 > self.r1:
            spans = [(q0, q1)]
            lo, hi = q0, q1
        else:
            lo, hi = min(q0, self.r0), max(q1, self.r1)
            spans = [(lo, self.r0 - 1), (self.r1 + 1, hi)]
        for a, b in spans:
            if a <= b:
                _copy_rows(self.dn, self.hn, bd, bh, a, b, self.isbase)
        self.r0, self.r1 = lo, hi

    @property
    def nbytes(self) -> int:
        """Bytes of the plane arrays and the pending words."""
        return int(self.dn.nbytes + self.hn.nbytes + self.pending.nbytes)
