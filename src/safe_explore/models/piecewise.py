"""Piecewise identified bounding models (docs/methods.md §14).

A global interval-linear model of a nonlinear plant is as wide as its worst region.
:class:`PiecewiseIntervalModel` partitions the declared state box (``domain``) by a grid
over chosen state components (``dims``: the ones that drive the nonlinearity); each cell
``P_k`` holds an interval-linear model ``[A_k] s + [B_k] u + [c_k]`` identified by the
set-membership LP (:func:`~safe_explore.models.identification.fit_interval_linear`) from
the transitions that start in ``P_k``, with a stated margin.

Image of a state box ``[s]``: for every cell whose *closed* range meets ``[s]``, that
cell's model applied to ``[s] ∩ P_k``; the image is the hull of these boxes. It contains
every successor the cells' models contain (a state of ``[s]`` lies in some closed cell met;
a state exactly on a cell boundary is in both neighbours' images).

Unknown cells (project choice, sound without changing filter code): a cell with fewer
than ``min_transitions`` training transitions, and any box leaving the domain along a
partition component, has as image the *unknown box*: the domain widened outward by
``unknown_pad`` times its width on every side. It strictly contains the declared domain,
so a filter that requires its predicted boxes inside the declared state limits (the domain
on the limited components) or inside the known-safe map (the domain covering unmapped or
fatal ground on the perceived components) rejects every transition into it, and the hull
with any other image stays that wide. The domain must therefore be finite and should be
the state limits the filters are given (with finite bounds for unlimited components).

The promise is empirical, not a proof: each cell contains its own training transitions
exactly (as float64 computes them); only held-out transitions (:func:`identify_piecewise`
counts their escapes per cell and writes them into the model file) say whether the data
was enough. Keep the run-time monitor on.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from safe_explore.boxes import Box, read_only_array
from safe_explore.interval import ABS_WIDEN, EPS, REL_WIDEN, widen
from safe_explore.io import atomic_write_json, read_json_file, with_checksum
from safe_explore.models.base import BoundingModel
from safe_explore.models.identification import (
    IdentificationError,
    IdentificationWarning,
    _as_either,
    containment_excess,
    fit_interval_linear,
    split_for_validation,
)
from safe_explore.models.linear import (
    LinearIntervalModel,
    _input_mid_rad,
    _input_term_tail,
    _mid_rad,
    box_mid_rad,
    box_step,
)

logger = logging.getLogger(__name__)

#: record kind of a piecewise model file
PIECEWISE_KIND = "identified PiecewiseIntervalModel"


def _check_domain(domain: Box, n: int) -> Box:
    if not isinstance(domain, Box) or domain.batch_shape != () or domain.dim != n:
        raise ValueError(f"domain must be a Box of shape ({n},)")
    if not (np.isfinite(domain.lo).all() and np.isfinite(domain.hi).all()):
        raise ValueError("domain must be finite (give finite bounds for unlimited "
                         "components: the unknown cells' image covers it)")
    if (domain.hi <= domain.lo).any():
        raise ValueError("domain must have lo < hi in every component")
    return domain


@nb.njit(cache=True, inline="always")
def _cells_along(e, ne, lj, hj):
    """``(first, count, outside)`` of the cells ``e[a]..e[a+1]`` along one partitioned
    dimension that the interval ``[lj, hj]`` meets (``e``: its ``ne`` edges, padded);
    ``outside`` when the interval leaves ``[e[0], e[ne-1]]``. The look-ups are
    ``searchsorted(e[1:], lj, "left")`` and ``searchsorted(e[:-1], hj, "right") - 1``,
    clipped to the cells."""
    nc = ne - 1
    outside = not (lj >= e[0] and hj <= e[ne - 1])
    a = 0
    while a < nc and e[a + 1] < lj:
        a += 1
    b = 0
    while b < nc and e[b] <= hj:
        b += 1
    b -= 1
    a = min(max(a, 0), nc - 1)
    b = min(max(b, 0), nc - 1)
    return a, max(b - a + 1, 1), outside


@nb.njit(cache=True, inline="always")
def _clip_to_cell(p, first, count, n_edges, dims, edges, clo, chi):
    """The flat index of the ``p``-th cell met (C order over the partition components'
    ranges ``first, count`` ``(d,)``), with the box ``clo, chi`` ``(1, n)`` clipped to it in
    place along the partition components ``dims``."""
    rem = p
    flat = 0
    mult = 1
    for t in range(dims.shape[0] - 1, -1, -1):
        c = count[t]
        idx = first[t] + rem % c
        rem = rem // c
        flat += idx * mult
        mult *= n_edges[t] - 1
        dim = dims[t]
        el = edges[t, idx]
        eh = edges[t, idx + 1]
        clo[0, dim] = clo[0, dim] if clo[0, dim] >= el else el
        chi[0, dim] = chi[0, dim] if chi[0, dim] <= eh else eh
    return flat


@nb.njit(cache=True)
def _piecewise_rollout_kernel(lo0, hi0, seqs, dims, edges, n_edges, known, am, ar, dlo, dhi,
                              gamma, rel, absw, unk_lo, unk_hi, out_lo, out_hi):
    """Boxes after each action of ``seqs`` ``(N, L)`` from ``lo0, hi0`` ``(N, n)`` under a
    piecewise model whose cells are all :class:`LinearIntervalModel`: per step, the cells
    met (:meth:`PiecewiseIntervalModel._pairs`, in C order), each one's
    :func:`~safe_explore.models.linear.box_step` of the box clipped to it, their hull (the
    unknown box for an unknown cell or a box leaving the domain). The same operations in
    the same order as :meth:`PiecewiseIntervalModel.step_arrays` per step, so the same
    bits (tested on recorded episodes). ``edges`` ``(d, E)`` padded, ``n_edges`` ``(d,)``;
    per cell ``am, ar`` ``(K, n, n)``, ``dlo, dhi`` ``(K, n_actions, n)`` (zeros for unknown
    cells). It inlines ``box_mid_rad`` / ``box_step`` of ``models/linear.py``: after editing
    those, clear the Numba cache (``__pycache__``), as linear.py says (a stale cache fails
    ``tests/test_piecewise_compiled.py``)."""
    n_seq, horizon = seqs.shape
    n = lo0.shape[1]
    d = dims.shape[0]
    first = np.empty(d, dtype=np.int64)
    count = np.empty(d, dtype=np.int64)
    clo = np.empty((1, n))
    chi = np.empty((1, n))
    sm = np.empty(n)
    sr = np.empty(n)
    tlo = np.empty((1, 1, n))
    thi = np.empty((1, 1, n))
    hlo = np.empty(n)
    hhi = np.empty(n)
    for q in range(n_seq):
        for j in range(horizon):
            outside = False
            per = 1
            for t in range(d):
                dim = dims[t]
                lj = lo0[q, dim] if j == 0 else out_lo[q, j - 1, dim]
                hj = hi0[q, dim] if j == 0 else out_hi[q, j - 1, dim]
                first[t], count[t], out_t = _cells_along(edges[t], n_edges[t], lj, hj)
                outside = outside or out_t
                per *= count[t]
            if outside:
                per = 1
            for p in range(per):
                flat = 0
                unknown = outside
                for k in range(n):
                    clo[0, k] = lo0[q, k] if j == 0 else out_lo[q, j - 1, k]
                    chi[0, k] = hi0[q, k] if j == 0 else out_hi[q, j - 1, k]
                if not outside:
                    flat = _clip_to_cell(p, first, count, n_edges, dims, edges, clo, chi)
                    unknown = not known[flat]
                if unknown:
                    for k in range(n):
                        tlo[0, 0, k] = unk_lo[k]
                        thi[0, 0, k] = unk_hi[k]
                else:
                    box_mid_rad(clo, chi, 0, tlo, thi, 0, 0, sm, sr)
                    box_step(sm, sr, am[flat], ar[flat], dlo[flat], dhi[flat], seqs[q, j],
                             gamma, rel, absw, tlo, thi, 0, 0)
                for k in range(n):
                    if p == 0 or tlo[0, 0, k] < hlo[k]:
                        hlo[k] = tlo[0, 0, k]
                    if p == 0 or thi[0, 0, k] > hhi[k]:
                        hhi[k] = thi[0, 0, k]
            for k in range(n):
                out_lo[q, j, k] = hlo[k]
                out_hi[q, j, k] = hhi[k]


@nb.njit(cache=True)
def _cells_met_kernel(lo, hi, dims, edges, n_edges, shape_strides, met):
    """``met[q, k]`` = whether box ``q`` meets closed cell ``k`` (as
    :meth:`PiecewiseIntervalModel._pairs` counts them; nothing for a box leaving the
    domain along a partition component)."""
    n_box = lo.shape[0]
    d = dims.shape[0]
    first = np.empty(d, dtype=np.int64)
    count = np.empty(d, dtype=np.int64)
    for q in range(n_box):
        outside = False
        per = 1
        for t in range(d):
            dim = dims[t]
            first[t], count[t], out_t = _cells_along(edges[t], n_edges[t], lo[q, dim],
                                                     hi[q, dim])
            outside = outside or out_t
            per *= count[t]
        if outside:
            continue
        for p in range(per):
            rem = p
            flat = 0
            for t in range(d - 1, -1, -1):
                c = count[t]
                flat += (first[t] + rem % c) * shape_strides[t]
                rem = rem // c
            met[q, flat] = True


@nb.njit(cache=True)
def _first_parts_kernel(s_lo, s_hi, dims, edges, n_edges, known, am, ar, gamma, absw,
                        flat_out, pre_lo, pre_hi):
    """The part of :func:`_piecewise_rollout_kernel`'s step of the one box ``s_lo, s_hi``
    ``(n,)`` that does not depend on the input: per cell met ``p`` (in the kernel's order;
    returns their number, 0 when the box leaves the domain along a partition component),
    ``flat_out[p]`` its flat index (-1: unknown) and ``pre_lo[p], pre_hi[p]`` ``(n,)``
    the values ``c - r - err`` and ``c + r + err`` of ``box_step`` on the box clipped to
    it, before the input row is added (the same operations in the same order:
    :func:`_first_step_kernel` completes the step bit for bit; edit with
    ``models/linear.py``'s ``box_step``, and clear the Numba cache after)."""
    n = s_lo.shape[0]
    d = dims.shape[0]
    first = np.empty(d, dtype=np.int64)
    count = np.empty(d, dtype=np.int64)
    clo = np.empty((1, n))
    chi = np.empty((1, n))
    sm = np.empty(n)
    sr = np.empty(n)
    outside = False
    per = 1
    for t in range(d):
        dim = dims[t]
        first[t], count[t], out_t = _cells_along(edges[t], n_edges[t], s_lo[dim], s_hi[dim])
        outside = outside or out_t
        per *= count[t]
    if outside:
        return 0
    for p in range(per):
        for k in range(n):
            clo[0, k] = s_lo[k]
            chi[0, k] = s_hi[k]
        flat = _clip_to_cell(p, first, count, n_edges, dims, edges, clo, chi)
        if not known[flat]:
            flat_out[p] = -1
            continue
        flat_out[p] = flat
        box_mid_rad(clo, chi, 0, clo, chi, 0, 0, sm, sr)
        for i in range(n):  # box_step up to its input row
            c = 0.0
            r = 0.0
            mag = 0.0
            for k in range(n):
                asm = abs(sm[k])
                aam = abs(am[flat, i, k])
                c += am[flat, i, k] * sm[k]
                r += aam * sr[k] + ar[flat, i, k] * (asm + sr[k])
                mag += aam * asm
            err = gamma * (mag + r) + absw
            pre_lo[p, i] = c - r - err
            pre_hi[p, i] = c + r + err
    return per


@nb.njit(cache=True)
def _first_step_kernel(n_met, flat, pre_lo, pre_hi, slot, dlo, dhi, rel, absw, unk_lo, unk_hi,
                       out_lo, out_hi):
    """``out_lo, out_hi`` ``(K, n)``: the step :func:`_first_parts_kernel` began, for ``K``
    input terms ``dlo, dhi`` ``(S, K, n)`` (cell met ``p`` takes slot ``slot[p]``): the
    input row added, rounded outward, the hull over the cells met in order (the unknown box
    for an unknown cell; for every input when ``n_met`` is 0)."""
    n_in, n = out_lo.shape
    for q in range(n_in):
        if n_met == 0:
            for i in range(n):
                out_lo[q, i] = unk_lo[i]
                out_hi[q, i] = unk_hi[i]
            continue
        for p in range(n_met):
            for i in range(n):
                if flat[p] < 0:
                    a = unk_lo[i]
                    b = unk_hi[i]
                else:
                    lo = pre_lo[p, i] + dlo[slot[p], q, i]
                    hi = pre_hi[p, i] + dhi[slot[p], q, i]
                    a = lo - (abs(lo) * rel + absw)
                    b = hi + (abs(hi) * rel + absw)
                if p == 0 or a < out_lo[q, i]:
                    out_lo[q, i] = a
                if p == 0 or b > out_hi[q, i]:
                    out_hi[q, i] = b


class PiecewiseIntervalModel(BoundingModel):
    """Interval-linear models on the cells of a grid over ``dims`` of ``domain``.

    Args:
        dims: partition components ``(d,)``, distinct indices into the state.
        edges: per partition component, strictly increasing cell edges (state units) from
            ``domain.lo[dims[j]]`` to ``domain.hi[dims[j]]``; cell ``(i_0, …)`` spans
            ``[edges[j][i_j], edges[j][i_j + 1]]``.
        cells: one :class:`LinearIntervalModel` per cell in C order of the grid shape, or
            None for an unknown cell; every model has this model's action table.
        domain: the declared state box ``(n,)``, finite.
        actions: ``(n_actions, m)`` action table.
        dt: time step (s).
        unknown_pad: the unknown box is ``domain`` widened by ``unknown_pad × width`` on
            every side (``> 0``).
    """

    def __init__(self, dims: Sequence[int], edges: Sequence[np.ndarray],
                 cells: Sequence[LinearIntervalModel | None], domain: Box,
                 actions: np.ndarray, dt: float, unknown_pad: float = 0.01) -> None:
        known = [c for c in cells if c is not None]
        if not len(cells):
            raise ValueError("a piecewise model needs at least one cell")
        n = known[0].state_dim if known else int(getattr(domain, "dim", -1))
        super().__init__(n, actions, dt)
        self.domain = _check_domain(domain, n).read_only()
        dims_t = tuple(int(d) for d in dims)
        if not dims_t or len(set(dims_t)) != len(dims_t) or min(dims_t) < 0 or max(dims_t) >= n:
            raise ValueError(f"dims must be distinct state components in 0..{n - 1}, got "
                             f"{tuple(dims)}")
        if len(edges) != len(dims_t):
            raise ValueError(f"need one edge array per partition component ({len(dims_t)}), "
                             f"got {len(edges)}")
        ed = []
        for j, (d, e) in enumerate(zip(dims_t, edges, strict=True)):
            e = np.asarray(e, dtype=np.float64)
            if e.ndim != 1 or e.size < 2 or not np.isfinite(e).all() or (np.diff(e) <= 0).any():
                raise ValueError(f"edges[{j}] must be a strictly increasing finite array of "
                                 f"at least 2 edges")
            if e[0] != self.domain.lo[d] or e[-1] != self.domain.hi[d]:
                raise ValueError(f"edges[{j}] must run from domain.lo[{d}] to domain.hi[{d}] "
                                 f"({self.domain.lo[d]}, {self.domain.hi[d]}), got "
                                 f"({e[0]}, {e[-1]})")
            ed.append(read_only_array(e))
        self.dims = dims_t
        self.edges = tuple(ed)
        self.shape = tuple(e.size - 1 for e in ed)
        if len(cells) != int(np.prod(self.shape)):
            raise ValueError(f"grid {self.shape} has {int(np.prod(self.shape))} cells, got "
                             f"{len(cells)} models")
        for c in known:
            if c.state_dim != n or c.actions.shape != self.actions.shape or not np.array_equal(
                    c.actions, self.actions):
                raise ValueError("every cell model needs this model's state dimension and "
                                 "action table")
        self.cells = tuple(cells)
        self.known = read_only_array(np.array([c is not None for c in cells]), dtype=bool)
        if not float(unknown_pad) > 0 or not np.isfinite(unknown_pad):
            raise ValueError(f"unknown_pad must be finite and > 0, got {unknown_pad!r}")
        self.unknown_pad = float(unknown_pad)
        width = self.domain.hi - self.domain.lo
        ulo, uhi = widen(self.domain.lo - self.unknown_pad * width,
                         self.domain.hi + self.unknown_pad * width)
        self.unknown_lo, self.unknown_hi = read_only_array(ulo), read_only_array(uhi)
        self._kernel_args = self._stack_cells()
        self._strides = np.array([int(np.prod(self.shape[t + 1:])) for t in
                                  range(len(self.shape))], dtype=np.int64)

    def _stack_cells(self) -> tuple[np.ndarray, ...] | None:
        """The compiled rollout's arrays (:func:`_piecewise_rollout_kernel`), or None when
        a known cell is not exactly a :class:`LinearIntervalModel` (then the per-cell
        ``step_arrays`` path runs)."""
        known = [c for c in self.cells if c is not None]
        if not known or any(type(c) is not LinearIntervalModel for c in known):
            return None
        ref = known[0].kernel_arrays()
        if any(c.kernel_arrays()[4:] != ref[4:] for c in known):
            return None  # one rounding factor and widening for all cells
        n, n_act, K = self.state_dim, self.n_actions, self.n_cells
        am, ar = np.zeros((K, n, n)), np.zeros((K, n, n))
        dlo, dhi = np.zeros((K, n_act, n)), np.zeros((K, n_act, n))
        for k, c in enumerate(self.cells):
            if c is not None:
                am[k], ar[k], dlo[k], dhi[k] = c.kernel_arrays()[:4]
        E = max(e.size for e in self.edges)
        edges = np.zeros((len(self.dims), E))
        for t, e in enumerate(self.edges):
            edges[t, :e.size] = e
        n_edges = np.array([e.size for e in self.edges], dtype=np.int64)
        return (np.asarray(self.dims, dtype=np.int64), edges, n_edges,
                np.ascontiguousarray(self.known), am, ar, dlo, dhi)

    # --- cells ----------------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        """Number of grid cells (known and unknown)."""
        return len(self.cells)

    def cell_bounds(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed ranges ``(K, d)`` of cells (flat C-order indices ``(K,)``) along ``dims``."""
        idx = np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape)
        lo = np.stack([e[i] for e, i in zip(self.edges, idx, strict=True)], axis=-1)
        hi = np.stack([e[i + 1] for e, i in zip(self.edges, idx, strict=True)], axis=-1)
        return lo, hi

    def cell_of(self, states: np.ndarray) -> np.ndarray:
        """Flat cell index ``(N,)`` of each state ``(N, n)`` (a state on an inner edge goes
        to the upper cell, on the domain's upper edge to the last), ``-1`` outside the
        domain along a partition component. The training assignment."""
        s = np.atleast_2d(np.asarray(states, dtype=np.float64))
        out = np.zeros(s.shape[0], dtype=np.int64)
        inside = np.ones(s.shape[0], dtype=bool)
        for j, (d, e) in enumerate(zip(self.dims, self.edges, strict=True)):
            x = s[:, d]
            inside &= (x >= e[0]) & (x <= e[-1])
            i = np.clip(np.searchsorted(e, x, side="right") - 1, 0, self.shape[j] - 1)
            out = out * self.shape[j] + i
        return np.where(inside, out, -1)

    def cells_meeting(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Sorted flat indices of the cells whose *closed* range meets the box ``[lo, hi]``
        ``(n,)`` along ``dims`` (a box touching an edge meets both neighbours), with ``-1``
        first when the box leaves the domain along a partition component. These are the
        cells whose models :meth:`step_arrays` uses for a box inside ``[lo, hi]``."""
        lo2 = np.asarray(lo, dtype=np.float64).reshape(1, self.state_dim)
        hi2 = np.asarray(hi, dtype=np.float64).reshape(1, self.state_dim)
        if not (lo2 <= hi2).all():
            raise ValueError("cells_meeting needs lo <= hi in every component")
        _box, cell, _sl, _sh, _st = self._pairs(lo2, hi2)
        return np.unique(cell)

    def hull_model(self, cells: Sequence[int] | np.ndarray) -> LinearIntervalModel:
        """The interval hull ``(min A_lo, max A_hi, …)`` of the models of ``cells`` (flat
        indices, all known): one :class:`LinearIntervalModel` containing each of them, so
        its image of any state of those cells contains that cell's image (the sound, single
        model of a region the cells cover). ``ValueError`` naming an unknown cell, an index
        outside the grid or an empty selection."""
        idx = np.unique(np.asarray(cells, dtype=np.int64).reshape(-1))
        if idx.size == 0:
            raise ValueError("hull_model needs at least one cell")
        if idx[0] < 0 or idx[-1] >= self.n_cells:
            raise ValueError(f"cell indices must lie in 0..{self.n_cells - 1} (a -1 is a box "
                             f"leaving the domain), got {idx.tolist()[:8]}")
        unknown = idx[~self.known[idx]]
        if unknown.size:
            grid = [tuple(int(i) for i in np.unravel_index(int(k), self.shape))
                    for k in unknown[:5]]
            raise ValueError(f"cells {grid}{' …' if unknown.size > 5 else ''} (grid index "
                             f"along dims {self.dims}) are unknown: too few transitions")
        ms = [self.cells[int(k)] for k in idx]
        assert all(m is not None for m in ms)  # known

        def lo_of(name: str) -> np.ndarray:
            return np.min([getattr(m, name) for m in ms], axis=0)

        def hi_of(name: str) -> np.ndarray:
            return np.max([getattr(m, name) for m in ms], axis=0)

        return LinearIntervalModel(lo_of("A_lo"), hi_of("A_hi"), lo_of("B_lo"), hi_of("B_hi"),
                                   lo_of("c_lo"), hi_of("c_hi"), self.actions, self.dt)

    def with_padding(self, pad_lo: np.ndarray, pad_hi: np.ndarray) -> PiecewiseIntervalModel:
        """Every known cell's ``[c]`` widened by ``pad_lo``, ``pad_hi`` ``(n,)`` (≥ 0, state
        units): the same images as an :class:`~safe_explore.models.inflated.InflatedModel`
        of this model with those pads on a box inside known cells (a monitor's inflation,
        kept piecewise)."""
        plo = np.asarray(pad_lo, dtype=np.float64).reshape(-1)
        phi = np.asarray(pad_hi, dtype=np.float64).reshape(-1)
        if plo.shape != (self.state_dim,) or phi.shape != (self.state_dim,) or not (
                np.isfinite(plo).all() and np.isfinite(phi).all()) or (plo < 0).any() \
                or (phi < 0).any():
            raise ValueError(f"pads must be finite, >= 0 and of shape ({self.state_dim},)")
        cells: list[LinearIntervalModel | None] = []
        for c in self.cells:
            if c is None:
                cells.append(None)
                continue
            lo, hi = widen(c.c_lo - plo, c.c_hi + phi)
            cells.append(LinearIntervalModel(c.A_lo, c.A_hi, c.B_lo, c.B_hi,
                                             np.where(plo > 0, lo, c.c_lo),
                                             np.where(phi > 0, hi, c.c_hi), self.actions,
                                             self.dt))
        return PiecewiseIntervalModel(self.dims, self.edges, cells, self.domain, self.actions,
                                      self.dt, self.unknown_pad)

    def _pairs(self, lo: np.ndarray, hi: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every (box, closed cell it meets) pair: ``box (P,)``, ``cell (P,)`` (-1 for a box
        leaving the domain), the clipped boxes ``(P, n)``, and each box's first pair."""
        N, d = lo.shape[0], len(self.dims)
        first = np.empty((N, d), dtype=np.int64)
        count = np.empty((N, d), dtype=np.int64)
        outside = np.zeros(N, dtype=bool)
        for j, (dim, e) in enumerate(zip(self.dims, self.edges, strict=True)):
            lj, hj = lo[:, dim], hi[:, dim]
            outside |= ~((lj >= e[0]) & (hj <= e[-1]))  # NaN counts as outside
            a = np.clip(np.searchsorted(e[1:], lj, side="left"), 0, self.shape[j] - 1)
            b = np.clip(np.searchsorted(e[:-1], hj, side="right") - 1, 0, self.shape[j] - 1)
            first[:, j] = a
            count[:, j] = np.maximum(b - a + 1, 1)
        count[outside] = 1
        per_box = count.prod(axis=1)
        starts = np.cumsum(per_box) - per_box
        box = np.repeat(np.arange(N), per_box)
        rem = np.arange(box.size) - starts[box]
        idx = np.empty((box.size, d), dtype=np.int64)
        for j in range(d - 1, -1, -1):
            c = count[box, j]
            idx[:, j] = first[box, j] + rem % c
            rem = rem // c
        cell = np.asarray(np.ravel_multi_index(tuple(idx.T), self.shape), dtype=np.int64)
        sub_lo, sub_hi = lo[box], hi[box]
        for j, (dim, e) in enumerate(zip(self.dims, self.edges, strict=True)):
            sub_lo[:, dim] = np.maximum(sub_lo[:, dim], e[idx[:, j]])
            sub_hi[:, dim] = np.minimum(sub_hi[:, dim], e[idx[:, j] + 1])
        cell[outside[box]] = -1
        return box, cell, sub_lo, sub_hi, starts

    def _image(self, lo: np.ndarray, hi: np.ndarray, step_cell) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, self.state_dim)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, self.state_dim)
        if lo.shape[0] == 0:
            return np.empty_like(lo), np.empty_like(hi)
        box, cell, sub_lo, sub_hi, starts = self._pairs(lo, hi)
        p_lo = np.empty_like(sub_lo)
        p_hi = np.empty_like(sub_hi)
        unknown = cell < 0
        unknown[~unknown] = ~self.known[cell[~unknown]]
        p_lo[unknown], p_hi[unknown] = self.unknown_lo, self.unknown_hi
        order = np.flatnonzero(~unknown)
        order = order[np.argsort(cell[order], kind="stable")]
        if order.size:
            ks, first = np.unique(cell[order], return_index=True)
            bounds = np.append(first, order.size)
            for k, a, b in zip(ks, bounds[:-1], bounds[1:], strict=True):
                sel = order[a:b]
                model = self.cells[int(k)]
                assert model is not None
                p_lo[sel], p_hi[sel] = step_cell(model, sub_lo[sel], sub_hi[sel], box[sel])
        # hull over each box's pairs (they are contiguous, in box order)
        return np.minimum.reduceat(p_lo, starts, axis=0), np.maximum.reduceat(p_hi, starts,
                                                                               axis=0)

    def _compiled(self) -> bool:
        """Whether the compiled path runs: every known cell exactly a
        :class:`LinearIntervalModel`, and ``_pairs`` / ``_image`` those of this class (a
        subclass or a test that replaces them gets the per-cell path it changed)."""
        cls = type(self)
        return (self._kernel_args is not None and cls._pairs is _BASE_PAIRS
                and cls._image is _BASE_IMAGE)

    def kernel_arrays(self) -> tuple[Any, ...] | None:
        """``(dims, edges, n_edges, known, am, ar, dlo, dhi, unk, gamma, rel, absw)``: what
        :func:`_piecewise_rollout_kernel` steps with (``unk`` ``(2, n)``: the unknown box's
        ``lo, hi``; ``gamma, rel, absw``: the cells' rounding factor and widening
        constants), for a kernel elsewhere that writes the same step out (the filters'
        fused validation); None when the compiled path does not run (:meth:`_compiled`)."""
        if not self._compiled():
            return None
        assert self._kernel_args is not None  # _compiled() checked it
        unk = self.__dict__.get("_unknown2")
        if unk is None:  # cached (an instance unpickled from an older version lacks it)
            unk = self._unknown2 = read_only_array(np.stack([self.unknown_lo,
                                                             self.unknown_hi]))
        gamma, rel, absw = next(c for c in self.cells if c is not None).kernel_arrays()[4:]
        return (*self._kernel_args, unk, gamma, rel, absw)

    def step_arrays(self, lo, hi, action_idx):
        a = np.asarray(action_idx, dtype=np.int64).reshape(-1)
        if self._compiled():
            out_lo, out_hi = self.rollout_arrays(lo, hi, a.reshape(-1, 1))
            return out_lo[:, 0], out_hi[:, 0]
        return self._image(lo, hi, lambda m, sl, sh, b: m.step_arrays(sl, sh, a[b]))

    def rollout_arrays(self, lo0, hi0, sequences):
        """Boxes ``(N, L, n)`` after each action of ``sequences`` ``(N, L)``: with every
        known cell a :class:`LinearIntervalModel`, one compiled pass
        (:func:`_piecewise_rollout_kernel`, bit for bit the per-step :meth:`step_arrays`
        of the cells); otherwise step by step."""
        if not self._compiled():
            return super().rollout_arrays(lo0, hi0, sequences)
        seqs = np.ascontiguousarray(sequences, dtype=np.int64)
        lo = np.ascontiguousarray(lo0, dtype=np.float64).reshape(-1, self.state_dim)
        hi = np.ascontiguousarray(hi0, dtype=np.float64).reshape(-1, self.state_dim)
        n_seq, horizon = seqs.shape
        if lo.shape[0] != n_seq or hi.shape[0] != n_seq:
            raise ValueError(f"need one start box per sequence: {n_seq} sequences, start "
                             f"boxes {lo.shape[0]} / {hi.shape[0]}")
        if seqs.size and (seqs.min() < 0 or seqs.max() >= self.n_actions):
            raise ValueError(f"action indices must lie in 0..{self.n_actions - 1}")
        out_lo = np.empty((n_seq, horizon, self.state_dim))
        out_hi = np.empty_like(out_lo)
        if n_seq and horizon:
            dims, edges, n_edges, known, am, ar, dlo, dhi = self._kernel_args
            gamma, rel, absw = next(c for c in self.cells if c is not None
                                    ).kernel_arrays()[4:]
            _piecewise_rollout_kernel(lo, hi, seqs, dims, edges, n_edges, known, am, ar, dlo,
                                      dhi, gamma, rel, absw, self.unknown_lo, self.unknown_hi,
                                      out_lo, out_hi)
        return out_lo, out_hi

    #: most ``cells × boxes × n`` input-term entries the compiled :meth:`step_inputs` holds
    #: (larger batches take the per-cell path)
    KERNEL_INPUT_ENTRIES = 4_000_000

    def step_inputs(self, lo, hi, u_lo, u_hi):
        """``F̄`` under input boxes ``(N, m)``. With every known cell a
        :class:`LinearIntervalModel`: each known cell's input term on the boxes that meet
        it, in box order (the rows the per-cell path hands that cell), then the compiled
        step of :meth:`rollout_arrays` (each box its own input row): the same bits as the
        per-cell path. The input term is :func:`~safe_explore.models.linear.input_term`'s
        operations on the same operands in the same order (its matrix products by NumPy,
        with the cell's ``[B]`` midpoint and radius and the inputs' midpoint and radius
        computed once, :meth:`_input_parts`), so a decision's several first-box calls
        (SHERPA on a continuous input, ~7 per decision) cost less."""
        ulo = np.asarray(u_lo, dtype=np.float64).reshape(-1, self.input_dim)
        uhi = np.asarray(u_hi, dtype=np.float64).reshape(-1, self.input_dim)
        args = self._kernel_args
        lo2 = np.ascontiguousarray(lo, dtype=np.float64).reshape(-1, self.state_dim)
        hi2 = np.ascontiguousarray(hi, dtype=np.float64).reshape(-1, self.state_dim)
        N = lo2.shape[0]
        if args is None or not self._compiled() or N == 0 or self.n_cells * N * self.state_dim > \
                self.KERNEL_INPUT_ENTRIES or ulo.shape[0] != N or uhi.shape[0] != N \
                or hi2.shape[0] != N:
            return self._image(lo, hi,
                               lambda m, sl, sh, b: m.step_inputs(sl, sh, ulo[b], uhi[b]))
        dims, edges, n_edges, known, am, ar, _dlo, _dhi = args
        parts, steps = self._input_parts()
        n = self.state_dim
        met = np.zeros((N, self.n_cells), dtype=bool)
        _cells_met_kernel(lo2, hi2, dims, edges, n_edges, self._strides, met)
        dlo = np.zeros((self.n_cells, N, n))
        dhi = np.zeros_like(dlo)
        hit = np.flatnonzero(met.any(axis=0) & self.known)
        if hit.size:
            # the inputs' midpoint and radius, as input_term computes them (elementwise: a
            # row's values do not depend on the other rows)
            ulo_c = np.ascontiguousarray(ulo)
            uhi_c = np.ascontiguousarray(uhi)
            um = np.empty_like(ulo_c)
            ur = np.empty_like(ulo_c)
            aum = np.empty_like(ulo_c)
            _input_mid_rad(ulo_c, uhi_c, 1.0 + 4.0 * EPS, ABS_WIDEN, um, ur, aum)
        for k in hit:
            bm_t, abm_t, br_t, s_t, c_lo, c_hi, g = parts[int(k)]
            rows = np.flatnonzero(met[:, k])
            whole = rows.size == N
            um_k, ur_k, aum_k = (um, ur, aum) if whole else (um[rows], ur[rows], aum[rows])
            centre = um_k @ bm_t
            p1 = ur_k @ abm_t
            p2 = aum_k @ br_t
            p3 = aum_k @ s_t
            if whole:  # into the cell's rows directly (C-contiguous views)
                _input_term_tail(centre, p1, p2, p3, g, c_lo, c_hi, REL_WIDEN, ABS_WIDEN,
                                 dlo[k], dhi[k])
            else:
                t_lo = np.empty_like(centre)
                t_hi = np.empty_like(centre)
                _input_term_tail(centre, p1, p2, p3, g, c_lo, c_hi, REL_WIDEN, ABS_WIDEN,
                                 t_lo, t_hi)
                dlo[k, rows], dhi[k, rows] = t_lo, t_hi
        gamma, rel, absw = steps
        out_lo = np.empty((N, 1, n))
        out_hi = np.empty_like(out_lo)
        _piecewise_rollout_kernel(lo2, hi2, np.arange(N, dtype=np.int64).reshape(-1, 1),
                                  dims, edges, n_edges, known, am, ar, dlo, dhi, gamma, rel,
                                  absw, self.unknown_lo, self.unknown_hi, out_lo, out_hi)
        return out_lo[:, 0], out_hi[:, 0]

    def first_boxes(self, s_lo: np.ndarray, s_hi: np.ndarray
                    ) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None:
        """``u (K, m) -> (lo, hi)`` ``(K, n)``: the boxes predicted from the one state box
        ``[s_lo, s_hi]`` ``(n,)`` under each point input ``u`` — bit for bit
        ``step_inputs(s_lo, s_hi, u, u)`` with the state box repeated per row (tested), the
        work that does not depend on ``u`` (the cells met, each one's ``[A]`` term) done
        once here, so the first boxes of a decision's many tested inputs cost little. None
        when the compiled path does not run or a subclass overrides :meth:`step_inputs`
        (then use ``step_inputs``)."""
        if not self._compiled() or type(self).step_inputs is not _BASE_STEP_INPUTS:
            return None
        n, m = self.state_dim, self.input_dim
        slo = np.ascontiguousarray(s_lo, dtype=np.float64).reshape(-1)
        shi = np.ascontiguousarray(s_hi, dtype=np.float64).reshape(-1)
        if slo.shape != (n,) or shi.shape != (n,):
            raise ValueError(f"first_boxes needs a state box of shape ({n},), got "
                             f"{np.shape(s_lo)} and {np.shape(s_hi)}")
        assert self._kernel_args is not None  # _compiled() checked it
        dims, edges, n_edges, known, am, ar, _dlo, _dhi = self._kernel_args
        parts, (gamma, rel, absw) = self._input_parts()
        n_max = int(np.prod(self.shape))
        flat = np.empty(n_max, dtype=np.int64)
        pre_lo = np.empty((n_max, n))
        pre_hi = np.empty((n_max, n))
        n_met = _first_parts_kernel(slo, shi, dims, edges, n_edges, known, am, ar, gamma,
                                    absw, flat, pre_lo, pre_hi)
        cells = [int(k) for k in dict.fromkeys(flat[:n_met].tolist()) if k >= 0]
        slot = np.zeros(max(n_met, 1), dtype=np.int64)
        for p in range(n_met):
            if flat[p] >= 0:
                slot[p] = cells.index(int(flat[p]))
        unk_lo, unk_hi = self.unknown_lo, self.unknown_hi

        def first(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            uc = np.ascontiguousarray(u, dtype=np.float64)
            if uc.ndim != 2 or uc.shape[1] != m:
                raise ValueError(f"inputs must have shape (K, {m}), got {np.shape(u)}")
            k_in = uc.shape[0]
            dlo = np.empty((max(len(cells), 1), k_in, n))
            dhi = np.empty_like(dlo)
            if cells:  # the input term of each cell met, as step_inputs computes it
                um = np.empty_like(uc)
                ur = np.empty_like(uc)
                aum = np.empty_like(uc)
                _input_mid_rad(uc, uc, 1.0 + 4.0 * EPS, ABS_WIDEN, um, ur, aum)
                for j, k in enumerate(cells):
                    part = parts[k]
                    assert part is not None  # a known cell
                    bm_t, abm_t, br_t, s_t, c_lo, c_hi, g = part
                    _input_term_tail(um @ bm_t, ur @ abm_t, aum @ br_t, aum @ s_t, g, c_lo,
                                     c_hi, REL_WIDEN, ABS_WIDEN, dlo[j], dhi[j])
            out_lo = np.empty((k_in, n))
            out_hi = np.empty_like(out_lo)
            _first_step_kernel(n_met, flat, pre_lo, pre_hi, slot, dlo, dhi, rel, absw,
                               unk_lo, unk_hi, out_lo, out_hi)
            return out_lo, out_hi

        return first

    def _input_parts(self) -> tuple[list[tuple[Any, ...] | None], tuple[float, float, float]]:
        """Per cell, what :func:`~safe_explore.models.linear.input_term` derives from its
        ``[B], [c]`` on every call (None for an unknown cell): ``(bm.T, |bm|.T, br.T,
        (|bm| + br).T, c_lo, c_hi, 2 (m + 3) eps)`` with ``bm, br`` the midpoint and radius
        of ``[B]`` ``(n, m)`` (the transposes are views, as input_term multiplies by), and
        the cells' ``(gamma, rel, absw)``. Computed once per model (a model's cells do not
        change; :meth:`with_padding` builds a new model)."""
        cached = self.__dict__.get("_input_parts_cache")
        if cached is not None:
            return cached
        parts: list[tuple[Any, ...] | None] = []
        g = 2 * (self.input_dim + 3) * EPS
        for c in self.cells:
            if c is None:
                parts.append(None)
                continue
            bm, br = _mid_rad(c.B_lo, c.B_hi)
            abm = np.abs(bm)
            parts.append((bm.T, abm.T, br.T, (abm + br).T, np.ascontiguousarray(c.c_lo),
                          np.ascontiguousarray(c.c_hi), g))
        known = next(c for c in self.cells if c is not None)
        gamma, rel, absw = known.kernel_arrays()[4:]
        cached = self._input_parts_cache = (parts, (gamma, rel, absw))
        return cached

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(dims=list(self.dims), edges=[e.tolist() for e in self.edges],
                 domain_lo=self.domain.lo.tolist(), domain_hi=self.domain.hi.tolist(),
                 unknown_pad=self.unknown_pad, known=self.known.tolist(),
                 cells=[None if c is None else c.describe() for c in self.cells],
                 actions=self.actions.tolist())
        return d


_BASE_PAIRS = PiecewiseIntervalModel._pairs
_BASE_STEP_INPUTS = PiecewiseIntervalModel.step_inputs
_BASE_IMAGE = PiecewiseIntervalModel._image


# --- identification ---------------------------------------------------------------------------

def uniform_edges(domain: Box, dims: Sequence[int], cells: Sequence[int]) -> list[np.ndarray]:
    """``cells[j]`` equal cells along ``domain``'s component ``dims[j]`` (edges exact at the
    domain's ends)."""
    if len(cells) != len(dims):
        raise ValueError(f"need one cell count per partition component: dims {tuple(dims)}, "
                         f"cells {tuple(cells)}")
    out = []
    for d, c in zip(dims, cells, strict=True):
        if not 0 <= int(d) < domain.dim:
            raise ValueError(f"dims must be distinct state components in "
                             f"0..{domain.dim - 1}, got {tuple(dims)}")
        if int(c) != c or int(c) < 1:
            raise ValueError(f"cell counts must be integers >= 1, got {c!r}")
        e = np.linspace(domain.lo[d], domain.hi[d], int(c) + 1)
        e[0], e[-1] = domain.lo[d], domain.hi[d]
        out.append(e)
    return out


@dataclass(frozen=True)
class PiecewiseIdentificationResult:
    """A piecewise model and its validation.

    ``cells``: one record per cell (C order): ``index`` (grid index), ``lo``, ``hi`` (its
    range along ``dims``), ``known``, ``n_fit``, ``n_validation``, ``n_escapes``,
    ``max_excess`` ``(n,)`` (state units), ``c_radius`` ``(n,)`` (radius of ``[c_k]``, 0
    if unknown) and ``mean_width`` ``(n,)`` (mean width of the predicted boxes of its
    training states, 0 if unknown). ``coverage``: share of the domain's volume in known
    cells. ``n_outside``: transitions (fit or validation) starting outside the domain.
    """

    model: PiecewiseIntervalModel
    margin: tuple[float, ...]
    min_transitions: int
    n_fit: int
    n_validation: int
    n_escapes: int
    max_excess: np.ndarray
    validation: str
    coverage: float
    n_outside: int
    cells: tuple[dict[str, Any], ...]

    @property
    def sound_on_validation(self) -> bool:
        """Whether no held-out transition escaped (necessary, not sufficient)."""
        return self.n_escapes == 0

    def summary(self) -> dict[str, Any]:
        """The validation figures, JSON-ready (per cell in ``cells``)."""
        return {"n_fit": self.n_fit, "n_validation": self.n_validation,
                "n_escapes": self.n_escapes,
                "escape_rate": self.n_escapes / max(self.n_validation, 1),
                "max_excess": self.max_excess.tolist(), "margin": list(self.margin),
                "min_transitions": self.min_transitions, "validation": self.validation,
                "coverage": self.coverage, "n_cells": self.model.n_cells,
                "n_known": int(self.model.known.sum()), "n_outside": self.n_outside,
                "cells": [dict(c) for c in self.cells]}

    def record(self) -> dict[str, Any]:
        """The model and its validation, JSON-ready (what :meth:`save` writes)."""
        m = self.model
        cells = []
        for c in m.cells:
            cells.append(None if c is None else {
                "A_lo": c.A_lo.tolist(), "A_hi": c.A_hi.tolist(), "B_lo": c.B_lo.tolist(),
                "B_hi": c.B_hi.tolist(), "c_lo": c.c_lo.tolist(), "c_hi": c.c_hi.tolist()})
        return {"kind": PIECEWISE_KIND, "dt": m.dt, "actions": m.actions.tolist(),
                "dims": list(m.dims), "edges": [e.tolist() for e in m.edges],
                "domain_lo": m.domain.lo.tolist(), "domain_hi": m.domain.hi.tolist(),
                "unknown_pad": m.unknown_pad, "cells": cells, "validation": self.summary()}

    def save(self, path: str | Path, provenance: Mapping[str, Any] | None = None) -> Path:
        """Write :meth:`record` (with a checksum) atomically to ``path``; returns it.
        ``provenance``: JSON-ready facts about the data (plant, seeds, policy), stored
        under ``"provenance"``."""
        rec = self.record()
        if provenance is not None:
            rec["provenance"] = dict(provenance)
        return atomic_write_json(Path(path), with_checksum(rec))


def piecewise_from_record(rec: dict[str, Any], path: str | Path = "record"
                          ) -> PiecewiseIntervalModel:
    """The model of a :meth:`PiecewiseIdentificationResult.record` (read back)."""
    try:
        actions = np.asarray(rec["actions"], dtype=np.float64)
        cells = [None if c is None else LinearIntervalModel(
            c["A_lo"], c["A_hi"], c["B_lo"], c["B_hi"], c["c_lo"], c["c_hi"], actions,
            rec["dt"]) for c in rec["cells"]]
        domain = Box(np.asarray(rec["domain_lo"], float), np.asarray(rec["domain_hi"], float))
        return PiecewiseIntervalModel(rec["dims"], rec["edges"], cells, domain, actions,
                                      rec["dt"], rec["unknown_pad"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a piecewise model file ({exc})") from exc


def read_piecewise_model(path: str | Path) -> tuple[PiecewiseIntervalModel, dict[str, Any]]:
    """The model in a file written by :meth:`PiecewiseIdentificationResult.save` and its
    validation record (checksum verified)."""
    rec = read_json_file(path, "piecewise model", checksum=True)
    if rec.get("kind") != PIECEWISE_KIND:
        raise ValueError(f"{path}: not a piecewise model file (kind {rec.get('kind')!r})")
    return piecewise_from_record(rec, path), dict(rec["validation"])


def identify_piecewise(
    transitions: tuple[np.ndarray, np.ndarray, np.ndarray],
    actions: np.ndarray,
    domain: Box,
    dims: Sequence[int],
    cells: Sequence[int] | None = None,
    margin: float | np.ndarray = 0.1,
    *,
    edges: Sequence[np.ndarray] | None = None,
    min_transitions: int | None = None,
    validation: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    holdout: float = 0.25,
    seed: int = 0,
    strict: bool = False,
    unknown_pad: float = 0.01,
    path: str | Path | None = None,
    dt: float = 1.0,
    cell_transform: Callable[[LinearIntervalModel], LinearIntervalModel] | None = None,
    **fit_options: Any,
) -> PiecewiseIdentificationResult:
    """Identify a :class:`PiecewiseIntervalModel` and validate it on held-out transitions.

    Args:
        transitions: ``(states (N, n), action indices (N,) or inputs (N, m), next states
            (N, n))``.
        actions: ``(n_actions, m)`` the model's action table.
        domain: declared state box ``(n,)``, finite (the unknown image covers it).
        dims: partition components (those that drive the nonlinearity).
        cells: cells per partition component (uniform grid), or give ``edges``.
        margin: relative inflation of each cell's radii (stated margin, ``≥ 0``).
        edges: explicit cell edges per partition component (instead of ``cells``).
        min_transitions: fewer training transitions make a cell unknown; default
            ``10 (n + m + 1)``.
        validation: held-out transitions (then all ``transitions`` are fitted), or None: a
            random share ``holdout`` of ``transitions`` (split by ``seed``).
        strict: held-out escapes raise ``IdentificationError`` instead of warning.
        unknown_pad: see :class:`PiecewiseIntervalModel`.
        path: where to write the model and its validation, or None.
        dt: time step (s), metadata.
        cell_transform: applied to each fitted cell model before validation (known
            structure the LP cannot express, e.g. a row derived from another); it must
            keep the cell's training transitions inside (checked: ``ValueError``).
        **fit_options: ``method``, ``abs_margin``, ``regressors``, ``known`` of
            :func:`~safe_explore.models.identification.fit_interval_linear`.
    """
    acts = np.asarray(actions, dtype=np.float64)
    if acts.ndim != 2:
        raise ValueError(f"actions must have shape (n_actions, m), got {acts.shape}")
    s, mid, s1 = _as_either(transitions, acts)
    n, m = s.shape[1], acts.shape[1]
    domain = _check_domain(domain, n)
    if edges is None:
        if cells is None:
            raise ValueError("give cells (counts per partition component) or edges")
        edges = uniform_edges(domain, dims, cells)
    n_min = 10 * (n + m + 1) if min_transitions is None else int(min_transitions)
    if n_min < 1:
        raise ValueError(f"min_transitions must be >= 1, got {min_transitions!r}")
    margin_v = np.broadcast_to(np.asarray(margin, dtype=np.float64), (n,))
    fit, val, source = split_for_validation((s, mid, s1), acts, validation, holdout, seed)
    u_fit = fit[1] if fit[1].ndim == 2 else acts[fit[1]]
    # the grid (an all-unknown model, to assign states to cells)
    probe = PiecewiseIntervalModel(dims, edges, [None] * int(np.prod([len(e) - 1 for e in
                                                                       edges])),
                                   domain, acts, dt, unknown_pad)
    cell_fit = probe.cell_of(fit[0])
    models: list[LinearIntervalModel | None] = []
    for k in range(probe.n_cells):
        sel = cell_fit == k
        if sel.sum() < n_min:
            models.append(None)
            continue
        cell_model = LinearIntervalModel(*fit_interval_linear(
            fit[0][sel], u_fit[sel], fit[2][sel], margin_v, **fit_options), acts, dt)
        models.append(cell_model if cell_transform is None else cell_transform(cell_model))
    model = PiecewiseIntervalModel(dims, edges, models, domain, acts, dt, unknown_pad)
    exc = containment_excess(model, *val)
    escaped = exc.max(axis=1) > 0
    cell_val = model.cell_of(val[0])
    exc_fit = containment_excess(model, *fit)
    # each known cell contains its own data by construction (a transition starting outside
    # the domain or in an unknown cell has the unknown box, which claims nothing beyond it)
    in_known = cell_fit >= 0
    in_known[in_known] = model.known[cell_fit[in_known]]
    if (exc_fit[in_known] > 0).any():
        if cell_transform is not None:
            raise ValueError("cell_transform dropped a training transition out of its "
                             "cell's model: it must keep every cell's data inside")
        raise RuntimeError("piecewise identification lost a training transition")
    lo_f, hi_f = (model.step_inputs(fit[0], fit[0], u_fit, u_fit))
    width = hi_f - lo_f
    c_lo, c_hi = model.cell_bounds(np.arange(model.n_cells))
    vol = np.prod(c_hi - c_lo, axis=1)
    records = []
    for k in range(model.n_cells):
        mk = models[k]
        vk = cell_val == k
        fk = cell_fit == k
        records.append({
            "index": [int(i) for i in np.unravel_index(k, model.shape)],
            "lo": c_lo[k].tolist(), "hi": c_hi[k].tolist(), "known": mk is not None,
            "n_fit": int(fk.sum()), "n_validation": int(vk.sum()),
            "n_escapes": int(escaped[vk].sum()),
            "max_excess": (exc[vk].max(axis=0) if vk.any() else np.zeros(n)).tolist(),
            "c_radius": (np.zeros(n) if mk is None else 0.5 * (mk.c_hi - mk.c_lo)).tolist(),
            "mean_width": (width[fk].mean(axis=0) if (mk is not None and fk.any())
                           else np.zeros(n)).tolist()})
    res = PiecewiseIdentificationResult(
        model=model, margin=tuple(float(x) for x in margin_v), min_transitions=n_min,
        n_fit=len(fit[0]), n_validation=len(val[0]), n_escapes=int(escaped.sum()),
        max_excess=exc.max(axis=0), validation=source,
        coverage=float(vol[model.known].sum() / vol.sum()),
        n_outside=int((cell_fit < 0).sum() + (cell_val < 0).sum()), cells=tuple(records))
    if res.n_escapes:
        bad = [r["index"] for r in records if r["n_escapes"]]
        msg = (f"{res.n_escapes} of {res.n_validation} held-out transitions escape the "
               f"piecewise model identified from {res.n_fit} transitions with margin "
               f"{margin} (cells {bad[:5]}{' …' if len(bad) > 5 else ''}): it is not a sound "
               f"model of this plant yet. Fit on more transitions in those cells, or raise "
               f"margin / abs_margin, and validate again")
        if strict:
            raise IdentificationError(msg)
        warnings.warn(IdentificationWarning(msg), stacklevel=2)
    logger.info("piecewise model: %d of %d cells known; %d of %d held-out escape",
                int(model.known.sum()), model.n_cells, res.n_escapes, res.n_validation)
    if path is not None:
        res.save(path)
    return res
