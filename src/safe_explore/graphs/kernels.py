"""Translated viability kernels: a certified set that grows with the known-free space
(docs/methods.md §10).

The state's grid axes split into the *translation axes* ``P`` (the perceived components,
e.g. positions) and the *other axes* ``O`` (e.g. velocities). From a hypergraph ``G`` of
the bounding model over a global grid, :class:`TranslationTemplate` takes, per other-cell
``o`` and action ``a``, the **union over every position cell** of the image's offset
along ``P`` (target cell index minus source cell index) and of its absolute range along
``O``. The template is therefore a sound over-approximation of ``G``'s edges at every
position, whatever the dynamics (no translation invariance is assumed; where the
dynamics are translation invariant the union is as tight as one position's image). An
``(o, a)`` whose image leaves the grid along ``O`` at every position is unusable; a
position at which a usable ``(o, a)`` leaves the grid is flagged (it is never used).

For a window radius ``r`` (cells, per translation axis) the *kernel* ``H_r`` is the
greatest fixed point (:func:`~safe_explore.graphs.pruning.prune`) of the template on the
window ``[-r, r]^|P| × O``: every kernel vertex has an action whose template image stays
in ``H_r``. Hence, for any position ``c`` whose whole window ``c + [-r, r]^|P|`` is
known-free, the translate ``H_r + c`` is a set of grid cells, each with an action whose
true successor set lies in ``H_r + c`` (``G``'s image ⊆ the template's, by construction)
and inside known-free cells. A union of such translates (several radii, every free
centre) is closed in the same sense: that union is the certified set ``C``.
:class:`TranslatedKernels` holds the kernels and the free centres per radius; growth after
a perception event recomputes the free centres (a summed-area table over the position
cells: microseconds to a millisecond), and membership of a grid cell is a scan over the
kernel's offsets for the cell's other-index.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import strides

from .hypergraph import Hypergraph, index_dtype
from .pruning import prune


@nb.njit(cache=True, inline="always")
def fold_vertex(lo, hi, out, v, idx, o, pdims, odims, tlo, thi, tin):
    """Fold vertex ``v``'s rows (cell indices ``idx``, other-component code ``o``) into the
    translation template: per usable action the min/max of the relative ``P`` offsets and
    of the absolute ``O`` ranges (a union: any order of vertices gives the same arrays)."""
    npd = pdims.shape[0]
    nod = odims.shape[0]
    for a in range(lo.shape[1]):
        if out[v, a]:
            continue
        tin[o, a] = True
        for j in range(npd):
            k = pdims[j]
            rl = np.int64(lo[v, a, k]) - idx[k]
            rh = np.int64(hi[v, a, k]) - idx[k]
            if rl < tlo[o, a, j]:
                tlo[o, a, j] = rl
            if rh > thi[o, a, j]:
                thi[o, a, j] = rh
        for j in range(nod):
            k = odims[j]
            al = np.int64(lo[v, a, k])
            ah = np.int64(hi[v, a, k])
            if al < tlo[o, a, npd + j]:
                tlo[o, a, npd + j] = al
            if ah > thi[o, a, npd + j]:
                thi[o, a, npd + j] = ah


@nb.njit(cache=True)
def _template_pass(lo, hi, out, pshape, pstr, ostr, pdims, odims, n_o, tlo, thi, tin):
    """Union over positions of relative ``P`` offsets and absolute ``O`` ranges."""
    n_v, _, d = lo.shape
    nod = odims.shape[0]
    for v in range(n_v):
        o = 0
        rem = v
        # decode the flat vertex into its per-axis indices (C order over the full grid)
        idx = np.empty(d, dtype=np.int64)
        for k in range(d):
            s = pstr[k]
            idx[k] = rem // s
            rem -= idx[k] * s
        for j in range(nod):
            o += idx[odims[j]] * ostr[j]
        fold_vertex(lo, hi, out, v, idx, o, pdims, odims, tlo, thi, tin)


@nb.njit(cache=True)
def _bad_positions(out, pstr, ostr, pdims, odims, ppstr, tin, bad):
    """``bad[p]``: some usable ``(o, a)`` leaves the grid at position ``p``."""
    n_v, n_a = out.shape
    d = pstr.shape[0]
    idx = np.empty(d, dtype=np.int64)
    for v in range(n_v):
        rem = v
        for k in range(d):
            idx[k] = rem // pstr[k]
            rem -= idx[k] * pstr[k]
        o = 0
        for j in range(odims.shape[0]):
            o += idx[odims[j]] * ostr[j]
        p = 0
        for j in range(pdims.shape[0]):
            p += idx[pdims[j]] * ppstr[j]
        for a in range(n_a):
            if out[v, a] and tin[o, a]:
                bad[p] = True
                break


def _c_strides(shape: Sequence[int]) -> np.ndarray:
    s = np.ones(len(shape), dtype=np.int64)
    for k in range(len(shape) - 2, -1, -1):
        s[k] = s[k + 1] * int(shape[k + 1])
    return s


@dataclass
class TranslationTemplate:
    """Per other-cell and action, the union over positions of a graph's images.

    Attributes:
        grid: the global grid of the graph.
        pdims, odims: translation axes and other axes (grid axes, ascending).
        lo, hi: int64 ``(n_o, A, |P| + |O|)``: offsets along ``P`` (relative to the
            source cell) then absolute index ranges along ``O``.
        usable: bool ``(n_o, A)``: the image stays in the grid along ``O`` somewhere.
        bad_position: bool ``(n_p,)``: a usable ``(o, a)`` leaves the grid there.
        model_description: the graph's model description.
    """

    grid: Grid
    pdims: np.ndarray
    odims: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    usable: np.ndarray
    bad_position: np.ndarray
    model_description: dict

    @property
    def pshape(self) -> tuple[int, ...]:
        """Grid shape along the translation axes ``pdims``."""
        return tuple(int(self.grid.shape[k]) for k in self.pdims)

    @property
    def oshape(self) -> tuple[int, ...]:
        """Grid shape along the other axes ``odims``."""
        return tuple(int(self.grid.shape[k]) for k in self.odims)

    @classmethod
    def from_graph(cls, graph: Hypergraph, pdims: Sequence[int]) -> TranslationTemplate:
        """The template of ``graph`` with translation axes ``pdims`` (ValueError unless they
        are distinct axes of its grid)."""
        if not isinstance(graph, Hypergraph):
            raise ValueError(f"a template needs a Hypergraph, got {type(graph).__name__}")
        d = graph.ndim
        pd = np.asarray(sorted(int(k) for k in pdims), dtype=np.int64)
        if pd.size == 0 or len(set(pd.tolist())) != pd.size or pd.min() < 0 or pd.max() >= d:
            raise ValueError(f"translation axes {tuple(pdims)} must be distinct axes of the "
                             f"{d}-D grid")
        od = np.asarray([k for k in range(d) if k not in set(pd.tolist())], dtype=np.int64)
        shape = graph.grid.shape
        oshape = tuple(int(shape[k]) for k in od)
        pshape = tuple(int(shape[k]) for k in pd)
        n_o = int(np.prod(oshape)) if oshape else 1
        n_a = graph.n_actions
        big = np.iinfo(np.int64).max // 4
        tlo = np.full((n_o, n_a, d), big, dtype=np.int64)
        thi = np.full((n_o, n_a, d), -big, dtype=np.int64)
        tin = np.zeros((n_o, n_a), dtype=bool)
        gstr = strides(graph.grid)
        ostr = _c_strides(oshape) if oshape else np.zeros(0, dtype=np.int64)
        _template_pass(graph.lo, graph.hi, graph.out, np.asarray(pshape, dtype=np.int64),
                       gstr, ostr, pd, od, n_o, tlo, thi, tin)
        bad = np.zeros(int(np.prod(pshape)), dtype=bool)
        _bad_positions(graph.out, gstr, ostr, pd, od, _c_strides(pshape), tin, bad)
        tlo[~tin] = 0
        thi[~tin] = 0
        return cls(graph.grid, pd, od, tlo, thi, tin, bad, dict(graph.model_description))


@dataclass
class Kernel:
    """Viability kernel ``H_r`` of a template on the window ``[-r, r]^|P| × O``.

    Attributes:
        radius: ``r`` (cells per translation axis).
        alive: bool ``(2r+1, …, 2r+1, *oshape)`` (translation axes first).
        action: int8/int16 same shape: an action keeping the vertex in the kernel (-1 when
            not alive).
        offsets_start, offsets: CSR over the flat other-cell ``o``: the relative positions
            ``q`` ``(k, |P|)`` of the alive vertices with other-cell ``o``, and their
            actions ``offset_action``.
    """

    radius: int
    alive: np.ndarray
    action: np.ndarray
    offsets_start: np.ndarray
    offsets: np.ndarray
    offset_action: np.ndarray

    @property
    def n_alive(self) -> int:
        """Number of vertices in the kernel."""
        return int(self.alive.sum())


def build_kernel(template: TranslationTemplate, radius: int) -> Kernel:
    """The kernel ``H_r`` of ``template`` (module docstring), via :func:`prune`."""
    r = int(radius)
    if r < 0:
        raise ValueError(f"kernel radius must be >= 0, got {radius!r}")
    npd = template.pdims.size
    oshape = template.oshape
    n_o = template.usable.shape[0]
    n_a = template.usable.shape[1]
    w = 2 * r + 1
    wshape = (w,) * npd + oshape
    grid = Grid(np.zeros(len(wshape)), np.ones(len(wshape)), wshape)
    n_q = w ** npd
    q = np.indices((w,) * npd).reshape(npd, -1).T  # (n_q, |P|) window indices 0..2r
    d = npd + len(oshape)
    # vertices in C order over (q..., o...): flat = q_flat * n_o + o
    lo = np.empty((n_q, n_o, n_a, d), dtype=np.int64)
    hi = np.empty_like(lo)
    lo[..., :npd] = q[:, None, None, :] + template.lo[None, :, :, :npd]
    hi[..., :npd] = q[:, None, None, :] + template.hi[None, :, :, :npd]
    lo[..., npd:] = template.lo[None, :, :, npd:]
    hi[..., npd:] = template.hi[None, :, :, npd:]
    out = ~np.broadcast_to(template.usable[None], (n_q, n_o, n_a)).copy()
    out |= (lo[..., :npd] < 0).any(axis=-1) | (hi[..., :npd] > w - 1).any(axis=-1)
    upper = np.asarray(wshape, dtype=np.int64) - 1
    lo = np.clip(lo, 0, upper)
    hi = np.clip(hi, 0, upper)
    dt = index_dtype(grid)
    graph = Hypergraph(grid, n_a, lo.reshape(-1, n_a, d).astype(dt),
                       hi.reshape(-1, n_a, d).astype(dt), out.reshape(-1, n_a), 1.0,
                       {"kind": "translation-kernel", "radius": r})
    pruned = prune(graph, np.ones(graph.n_vertices, dtype=bool))
    alive = pruned.alive_vertex.reshape(wshape)
    first = np.where(pruned.alive_vertex, np.argmax(pruned.alive_edge, axis=1), -1)
    action = first.astype(np.int16).reshape(wshape)
    # CSR of the alive relative offsets per other-cell
    av = pruned.alive_vertex.reshape(n_q, n_o)
    counts = av.sum(axis=0)
    start = np.zeros(n_o + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    qq, oo = np.nonzero(av)  # sorted by q then o; re-sort by o
    order = np.argsort(oo, kind="stable")
    qq, oo = qq[order], oo[order]
    offsets = (q[qq] - r).astype(np.int64)
    offset_action = first.reshape(n_q, n_o)[qq, oo].astype(np.int64)
    return Kernel(r, alive, action, start, offsets, offset_action)


@nb.njit(cache=True)
def _find(pcell, o, starts, offs, acts, frees, r, fshape, fstr):
    """First offset ``q`` of kernel ``r`` at other-cell ``o`` whose centre ``pcell - q`` is
    a free centre; returns the flat centre and the action (or -1, -1)."""
    npd = pcell.shape[0]
    for i in range(starts[r, o], starts[r, o + 1]):
        c = 0
        ok = True
        for j in range(npd):
            cj = pcell[j] - offs[i, j]
            if cj < 0 or cj >= fshape[j]:
                ok = False
                break
            c += cj * fstr[j]
        if ok and frees[r, c]:
            return c, acts[i]
    return -1, -1


@nb.njit(cache=True)
def cells_certified(i0, i1, gshape, pdims, odims, ostr, starts, offs, acts, frees, fshape,
                    fstr):
    """All grid cells of the inclusive index box ``i0..i1`` ``(d,)`` are certified (lie in
    some kernel translate at a free centre); False when the box leaves the grid."""
    d = i0.shape[0]
    for k in range(d):
        if i0[k] < 0 or i1[k] >= gshape[k] or i0[k] > i1[k]:
            return False
    idx = i0.copy()
    npd = pdims.shape[0]
    n_k = starts.shape[0]
    pcell = np.empty(npd, dtype=np.int64)
    while True:
        o = 0
        for j in range(odims.shape[0]):
            o += idx[odims[j]] * ostr[j]
        for j in range(npd):
            pcell[j] = idx[pdims[j]]
        hit = False
        for r in range(n_k):
            c, _ = _find(pcell, o, starts, offs, acts, frees, r, fshape, fstr)
            if c >= 0:
                hit = True
                break
        if not hit:
            return False
        k = d - 1
        while k >= 0:
            idx[k] += 1
            if idx[k] <= i1[k]:
                break
            idx[k] = i0[k]
            k -= 1
        if k < 0:
            return True


@nb.njit(cache=True)
def _materialise(gshape, pdims, odims, ostr, starts, offs, acts, frees, fshape, fstr, gstr,
                 best):
    """``best[v]`` = a certifying action of every certified cell ``v`` (kernels in order)."""
    n_k, n_o1 = starts.shape
    npd = pdims.shape[0]
    nod = odims.shape[0]
    n_p = frees.shape[1]
    ocell = np.empty(nod, dtype=np.int64)
    centre = np.empty(npd, dtype=np.int64)
    for r in range(n_k):
        for o in range(n_o1 - 1):
            rem = o
            for j in range(nod):
                ocell[j] = rem // ostr[j]
                rem -= ocell[j] * ostr[j]
            obase = 0
            for j in range(nod):
                obase += ocell[j] * gstr[odims[j]]
            for c in range(n_p):
                if not frees[r, c]:
                    continue
                rem = c
                for j in range(npd):
                    centre[j] = rem // fstr[j]
                    rem -= centre[j] * fstr[j]
                for i in range(starts[r, o], starts[r, o + 1]):
                    v = obase
                    for j in range(npd):
                        v += (centre[j] + offs[i, j]) * gstr[pdims[j]]
                    if best[v] < 0:
                        best[v] = acts[i]


class TranslatedKernels:
    """The certified set ``C``: translates of kernels at known-free centres (module doc).

    Args:
        template: :class:`TranslationTemplate` of the model's graph.
        radii: kernel window radii in cells (ascending order is tried first: small
            kernels are cheap to scan).
    """

    def __init__(self, template: TranslationTemplate, radii: Sequence[int],
                 kernels: Sequence[Kernel] | None = None) -> None:
        if not radii:
            raise ValueError("need at least one kernel radius")
        rs = sorted({int(r) for r in radii})
        if kernels is None:
            kernels = [build_kernel(template, r) for r in rs]
        elif [k.radius for k in kernels] != rs:
            raise ValueError("prebuilt kernels do not match the radii")
        self.template = template
        self.kernels = list(kernels)
        self._pshape = np.asarray(template.pshape, dtype=np.int64)
        self._fstr = _c_strides(template.pshape)
        self._gshape = np.asarray(template.grid.shape, dtype=np.int64)
        self._ostr = _c_strides(template.oshape) if template.oshape else np.zeros(0, np.int64)
        base = np.cumsum([0] + [k.offsets.shape[0] for k in self.kernels])
        #: concatenated kernels: CSR starts per kernel ``(n_k, n_o + 1)`` into ``offs``
        #: ``(total, |P|)`` and ``acts`` ``(total,)``; free centres ``(n_k, n_p)``
        self.starts = np.stack([k.offsets_start + b for k, b in zip(self.kernels, base,
                                                                     strict=False)])
        npd = template.pdims.size
        self.offs = np.ascontiguousarray(np.concatenate(
            [k.offsets.reshape(-1, npd) for k in self.kernels]).astype(np.int64))
        self.acts = np.concatenate([k.offset_action for k in self.kernels]).astype(np.int64)
        self.free_position = np.zeros(int(np.prod(template.pshape)), dtype=bool)
        self.frees = np.zeros((len(self.kernels), self.free_position.size), dtype=bool)
        self._radii = np.asarray([k.radius for k in self.kernels], dtype=np.int64)

    @property
    def radii(self) -> tuple[int, ...]:
        """The kernels' window radii (cells), in the order they are tried."""
        return tuple(k.radius for k in self.kernels)

    def set_free_positions(self, free: np.ndarray) -> None:
        """Known-free position cells ``(n_p,)`` (or ``pshape``); recomputes the free
        centres of every kernel (a window is free iff all its cells are)."""
        f = np.asarray(free, dtype=bool).reshape(-1)
        if f.shape != self.free_position.shape:
            raise ValueError(f"free positions must have {self.free_position.size} cells, "
                             f"got {f.size}")
        f = f & ~self.template.bad_position
        self.free_position = f
        shape = self.template.pshape
        bad = (~f).reshape(shape).astype(np.int32)
        sat = np.pad(bad, [(1, 0)] * len(shape))
        for ax in range(len(shape)):
            np.cumsum(sat, axis=ax, out=sat)
        for i, r in enumerate(self._radii):
            self.frees[i] = _window_free(sat, shape, int(r)).reshape(-1)

    def query_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                  np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The arrays :func:`cells_certified` takes after ``i0, i1`` (for Numba callers)."""
        t = self.template
        return (self._gshape, t.pdims, t.odims, self._ostr, self.starts, self.offs, self.acts,
                self.frees, self._pshape, self._fstr)

    def contains_cells(self, i0: np.ndarray, i1: np.ndarray) -> bool:
        """Whether every grid cell of the inclusive index box ``i0..i1`` is certified."""
        return bool(cells_certified(np.asarray(i0, dtype=np.int64),
                                    np.asarray(i1, dtype=np.int64), *self.query_args()))

    def witness(self, cell: np.ndarray) -> tuple[int, int, int]:
        """``(kernel index, flat centre, action)`` certifying grid cell ``cell`` (multi-index),
        or ``(-1, -1, -1)``."""
        t = self.template
        cell = np.asarray(cell, dtype=np.int64)
        if (cell < 0).any() or (cell >= self._gshape).any():
            return -1, -1, -1
        o = int(cell[t.odims] @ self._ostr) if t.odims.size else 0
        pcell = cell[t.pdims].copy()
        for i in range(len(self.kernels)):
            c, a = _find(pcell, o, self.starts, self.offs, self.acts, self.frees, i,
                         self._pshape, self._fstr)
            if c >= 0:
                return i, int(c), int(a)
        return -1, -1, -1

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Every certified grid cell (flat ids, ascending) and one certifying action each
        (explicit materialisation, for certificates and plots: every kernel offset at every
        free centre)."""
        t = self.template
        best = np.full(t.grid.n_cells, -1, dtype=np.int16)
        _materialise(self._gshape, t.pdims, t.odims, self._ostr, self.starts, self.offs,
                     self.acts, self.frees, self._pshape, self._fstr, strides(t.grid), best)
        ids = np.flatnonzero(best >= 0)
        return ids, best[ids].astype(np.int64)

    def n_free_centres(self) -> tuple[int, ...]:
        """Per kernel radius, the number of positions whose window of that radius is known
        free."""
        return tuple(int(f.sum()) for f in self.frees)


def _window_free(sat: np.ndarray, shape: tuple[int, ...], r: int) -> np.ndarray:
    """``out[c]``: no bad cell in ``c + [-r, r]^d`` (the window must lie in the grid), from
    the padded summed-area table ``sat`` of the bad cells (NumPy slices: about 0.1 ms per
    radius on the quadrotor's 70 × 50 positions, twice as fast as a Numba loop)."""
    d = len(shape)
    out = np.zeros(shape, dtype=bool)
    if any(n - 2 * r <= 0 for n in shape):
        return out
    total = np.zeros(tuple(n - 2 * r for n in shape), dtype=np.int64)
    for corner in itertools.product((0, 1), repeat=d):
        sl = tuple(slice(2 * r + 1, n + 1) if c else slice(0, n - 2 * r)
                   for c, n in zip(corner, shape, strict=True))
        sign = -1 if (d - sum(corner)) % 2 else 1
        total += sign * sat[sl]
    out[tuple(slice(r, n - r) for n in shape)] = total == 0
    return out
