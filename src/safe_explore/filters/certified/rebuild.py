"""Re-binding the certified filter after a model update (issue 28): which grid, which
kernels, and where they are built.

After the run-time monitor publishes an updated model ``M`` the certified filter
(:class:`~safe_explore.filters.certified.certified.CertifiedFilter.update_model`) needs a
certified set ``C`` whose kernels were built for a model that *contains* ``M`` (a kernel of
a wider model is a kernel of a narrower one: every continuation's true successor set lies
in the wider model's image, which lies in ``C``). This module holds the pieces:

* :func:`model_contains`: whether one bounding model contains another (same ``[A]``,
  actions and ``dt``; ``[B]`` and ``[c]`` contain the other's; or pads that do).
* :func:`sign_control_grid`: the grid the kernels of ``M`` are built on. A kernel needs,
  on every non-perceived axis ``k`` (a velocity), an action that takes the cell just below
  0 strictly above 0 and one that takes the cell just above 0 strictly below it (else
  every position image straddles its cell on both sides and the translated window empties,
  whatever the radius). Under the declared quadrotor model one step of thrust changes a
  velocity by ±0.2 m/s, twice the 0.1 m/s cell; under a thrust gain 10 % below Θ the
  strongest upward step is only +0.06 m/s (``k (u_max + g) − g``), so on 0.1 m/s cells the
  kernels are empty *for the true plant's exact model* (docs/reliability.md): an artefact
  of the grid, not physics (the faulty vehicle holds altitude by alternating full and
  zero thrust, and 0.04 m/s cells certify it). The rule refines the axes that fail the
  test, to the coarsest even number of cells that passes it within the edge budget.
* :func:`empty_kernels`: a certified set with no cell (while a build is pending).
* :func:`build_kernel_set`: translation template and kernels of a model on a grid (what
  the process-wide kernel memo of the certified filter stores), without the graph where
  the model allows (:func:`translation_template`: per-axis tables for a separable linear
  model, else one fused pass; :func:`window_kernel`: the window graph filled in one pass),
  equal array for array to the graph path, optionally **warm-started**
  (:func:`warm_start_for`: from the kernels of a model the new one contains, on the same
  grid, which gives the cold kernels).
* :class:`KernelBuilder`: builds kernel sets in a separate worker process, so that a
  cold build (seconds for 10^6 cells) runs off the decision path; the filter
  polls it once per step.
"""

from __future__ import annotations

import atexit
import contextvars
import os
import pickle
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import multi_cell_bounds, multi_index, strides
from safe_explore.graphs.block_generate import GeneratedBlocks
from safe_explore.graphs.block_solve import block_layout, halo_box
from safe_explore.graphs.block_store import generate_block_store, write_block_arrays
from safe_explore.graphs.blocked import prune_blocks
from safe_explore.graphs.hypergraph import (
    GraphSettings,
    Hypergraph,
    _accelerated_applies,
    _ranges,
    accel_cell_box,
    accel_tables,
    generate_hypergraph,
    index_dtype,
    odometer_next,
)
from safe_explore.graphs.kernels import (
    Kernel,
    TranslatedKernels,
    TranslationTemplate,
    _bad_positions,
    _c_strides,
    fold_vertex,
)
from safe_explore.graphs.pruning import alive_dtype, prune
from safe_explore.graphs.touching import action_ranges
from safe_explore.interval import ABS_WIDEN, REL_WIDEN
from safe_explore.models.base import BoundingModel
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.linear import LinearIntervalModel

__all__ = ["BUILDER", "REFINE_FACTORS", "WARM_HISTORY", "BuiltSet", "KernelBuilder",
           "RebindState", "WindowBlocks", "background_jobs", "blocked_template",
           "blocked_window_kernel", "build_kernel_set", "building_in_background",
           "check_kernel_blocks", "empty_kernels", "kernel_block_counts", "model_contains",
           "same_grid", "sign_control_grid", "translation_template", "warm_start_for",
           "window_kernel"]

#: multiples of the configured cell count tried, in order, on an axis that fails the sign
#: test of :func:`sign_control_grid` (each rounded up to an even count, so 0 stays a cell
#: boundary)
REFINE_FACTORS: tuple[float, ...] = (1.5, 2.0, 2.5, 3.0, 3.5, 3.9)


def model_contains(outer: BoundingModel, inner: BoundingModel) -> bool:
    """Whether every box ``outer`` predicts contains the one ``inner`` predicts, decided on
    the models' parameters: the same object; two
    :class:`~safe_explore.models.linear.LinearIntervalModel` with equal ``[A]``, actions and
    ``dt`` whose ``[B]`` and ``[c]`` contain ``inner``'s; or two
    :class:`~safe_explore.models.inflated.InflatedModel` of the same base with pads at
    least ``inner``'s. False otherwise (not known)."""
    if outer is inner:
        return True
    if isinstance(outer, LinearIntervalModel) and isinstance(inner, LinearIntervalModel):
        if (outer.dt != inner.dt or outer.B_lo.shape != inner.B_lo.shape
                or not all(np.array_equal(getattr(outer, k), getattr(inner, k))
                           for k in ("A_lo", "A_hi", "actions"))):
            return False
        return bool(np.all(outer.B_lo <= inner.B_lo) and np.all(outer.B_hi >= inner.B_hi)
                    and np.all(outer.c_lo <= inner.c_lo) and np.all(outer.c_hi >= inner.c_hi))
    if isinstance(outer, InflatedModel) and isinstance(inner, InflatedModel):
        return bool(outer.base is inner.base and np.all(outer.pad_lo >= inner.pad_lo)
                    and np.all(outer.pad_hi >= inner.pad_hi))
    return False


def _sign_controlled(model: BoundingModel, centre: np.ndarray, k: int, h: float) -> bool:
    """Some action takes ``x_k ∈ [-h, 0]`` strictly above 0 and some takes ``[0, h]``
    strictly below 0, from ``centre`` on the other components (one step of ``model``)."""
    na = model.n_actions
    acts = np.arange(na, dtype=np.int64)
    lo = np.tile(centre, (na, 1))
    hi = lo.copy()
    lo[:, k], hi[:, k] = -h, 0.0
    up_lo, _ = model.step_arrays(lo, hi, acts)
    lo[:, k], hi[:, k] = 0.0, h
    _, down_hi = model.step_arrays(lo, hi, acts)
    return bool(up_lo[:, k].max() > 0.0 and down_hi[:, k].min() < 0.0)


def sign_control_grid(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                      n_actions: int, max_edges: float) -> Grid:
    """``grid`` with the non-perceived axes that fail the sign test (module docstring)
    refined, for ``model``.

    An axis whose range holds 0 inside and that fails the test on ``grid`` gets
    ``2 ⌈f n / 2⌉`` cells for the first factor ``f`` of :data:`REFINE_FACTORS` that passes
    (the same span, so the grid's bounds do not move), as long as the grid stays within
    ``max_edges`` cells × ``n_actions``; an axis no factor fixes keeps its cells. The
    test is evaluated at the grid's centre on the other components (0 on a non-perceived
    one whose range holds 0). Returns ``grid`` itself when nothing changes."""
    pd = {int(k) for k in perceived_dims}
    shape = [int(s) for s in grid.shape]
    lo, hi = grid.bounds.lo, grid.bounds.hi
    centre = 0.5 * (lo + hi)
    others = [k for k in range(grid.ndim) if k not in pd]
    for k in others:
        if lo[k] <= 0.0 <= hi[k]:
            centre[k] = 0.0
    changed = False
    for k in others:
        span = float(hi[k] - lo[k])
        if not (lo[k] < 0.0 < hi[k]):
            continue  # the test is about crossing 0
        if _sign_controlled(model, centre, k, span / shape[k]):
            continue
        for f in REFINE_FACTORS:
            n = 2 * int(np.ceil(f * shape[k] / 2.0))
            cells = float(np.prod(shape)) / shape[k] * n
            if cells * n_actions > max_edges:
                break
            if _sign_controlled(model, centre, k, span / n):
                shape[k] = n
                changed = True
                break
    if not changed:
        return grid
    cell = np.empty(grid.ndim)
    for k in range(grid.ndim):
        if shape[k] == grid.shape[k]:
            cell[k] = grid.cell_size[k]
            continue
        c = (hi[k] - lo[k]) / shape[k]
        while grid.origin[k] + shape[k] * c > hi[k]:  # never past the grid's bounds
            c = np.nextafter(c, 0.0)
        cell[k] = c
    return Grid(grid.origin.copy(), cell, tuple(shape))


@nb.njit(cache=True)
def _fused_template(shape, tc, tr, tm, gamma, dlo, dhi, origin, h, rel, absw, tol, pdims,
                    odims, ostr, out, tlo, thi, tin, probe, probe_lo, probe_hi, probe_out):
    """The translation template of a linear interval model's graph without the graph:
    replays ``hypergraph._accel_kernel`` (the same arithmetic, in the same order, hence the
    same index ranges) and folds each edge into ``tlo, thi, tin`` as
    ``kernels._template_pass`` does; ``out[v, a]`` is the graph's out flag. The edges of
    the (ascending) flat cells ``probe`` are also written to ``probe_lo, probe_hi,
    probe_out`` (for the sample check against the model)."""
    d = shape.shape[0]
    n_a = dlo.shape[0]
    n_cells = out.shape[0]
    npd = pdims.shape[0]
    nod = odims.shape[0]
    pc = np.zeros((d + 1, d))
    pr = np.zeros((d + 1, d))
    pm = np.zeros((d + 1, d))
    idx = np.zeros(d, dtype=np.int64)
    top = shape - 1
    blo = np.empty(d)
    bhi = np.empty(d)
    e0 = np.empty(d, dtype=np.int64)
    e1 = np.empty(d, dtype=np.int64)
    first = 0
    pi = 0
    n_probe = probe.shape[0]
    for v in range(n_cells):
        accel_cell_box(first, idx, tc, tr, tm, gamma, absw, pc, pr, pm, blo, bhi)
        oc = 0
        for j in range(nod):
            oc += idx[odims[j]] * ostr[j]
        probed = pi < n_probe and probe[pi] == v
        for a in range(n_a):
            o = action_ranges(blo, bhi, dlo, dhi, a, origin, h, rel, absw, tol, top, e0, e1)
            out[v, a] = o
            if probed:
                for i in range(d):
                    probe_lo[pi, a, i] = e0[i]
                    probe_hi[pi, a, i] = e1[i]
                probe_out[pi, a] = o
            if o:
                continue
            tin[oc, a] = True
            for j in range(npd):
                k = pdims[j]
                rl = e0[k] - idx[k]
                rh = e1[k] - idx[k]
                if rl < tlo[oc, a, j]:
                    tlo[oc, a, j] = rl
                if rh > thi[oc, a, j]:
                    thi[oc, a, j] = rh
            for j in range(nod):
                k = odims[j]
                if e0[k] < tlo[oc, a, npd + j]:
                    tlo[oc, a, npd + j] = e0[k]
                if e1[k] > thi[oc, a, npd + j]:
                    thi[oc, a, npd + j] = e1[k]
        if probed:
            pi += 1
        first = odometer_next(idx, shape)


def _axis_tables(model: LinearIntervalModel, grid: Grid, tc: np.ndarray, tr: np.ndarray,
                 tm: np.ndarray, i: int, support: list[int]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Output axis ``i``'s clipped index range and out flag, ``(n_S, A)`` each over the C-order
    cells of its support axes ``support`` (ascending): :func:`_fused_template`'s arithmetic
    for that axis, summed over the support only (the other axes' terms are exact zeros, so
    the partial sums are the same numbers)."""
    shape = [int(grid.shape[j]) for j in support]
    idx = np.indices(shape).reshape(len(shape), -1) if support else np.zeros((0, 1), np.int64)
    n_s = idx.shape[1]
    c = np.zeros(n_s)
    r = np.zeros(n_s)
    m = np.zeros(n_s)
    for t, j in enumerate(support):
        c = c + tc[i, j, idx[t]]
        r = r + tr[i, j, idx[t]]
        m = m + tm[i, j, idx[t]]
    err = float(model._gamma) * (m + r) + ABS_WIDEN
    blo, bhi = c - r - err, c + r + err
    x = blo[:, None] + model._dlo[None, :, i]
    y = bhi[:, None] + model._dhi[None, :, i]
    x = x - (np.abs(x) * REL_WIDEN + ABS_WIDEN)
    y = y + (np.abs(y) * REL_WIDEN + ABS_WIDEN)
    o, h = grid.origin[i], grid.cell_size[i]
    i0 = np.ceil((x - o) / h - 1.0 - INDEX_TOL).astype(np.int64)
    i1 = np.floor((y - o) / h + INDEX_TOL).astype(np.int64)
    top = int(grid.shape[i]) - 1
    out = (i0 < 0) | (i1 > top)
    return np.clip(i0, 0, top), np.clip(i1, 0, top), out


def _separable_template(model: LinearIntervalModel, grid: Grid, pd: np.ndarray, od: np.ndarray,
                        tc: np.ndarray, tr: np.ndarray, tm: np.ndarray) -> Any:
    """The template's arrays ``(tlo, thi, tin, bad, (supports, axis tables))`` from
    per-axis tables, when the model is **separable** over the grid: each translation axis
    ``k``'s next value depends on ``k`` and the other axes only, each other axis's on the
    other axes only (``[A]``'s sparsity; a zero entry's radius floor checked to vanish in
    the sums). Then an edge is in the grid iff each axis's range is, and the positions
    where it is form a product set, so the union over positions splits per axis (exact:
    the same index ranges as the full pass). None when the model is not separable."""
    d = grid.ndim
    pset, oset = set(pd.tolist()), set(od.tolist())
    # axis i's next value uses axis j where [A_ij]'s midpoint is non-zero; a zero entry's
    # terms are exact zeros, but for the radius floor (``linear._mid_rad``), whose terms
    # must vanish below the rounding of the first used term's (then the sums are equal)
    supp = [sorted(j for j in range(d) if model._am[i, j] != 0) for i in range(d)]
    for i in range(d):
        if not supp[i]:
            return None
        n0 = int(grid.shape[supp[i][0]])
        first = float(tr[i, supp[i][0], :n0].min())
        tiny = sum(float(tr[i, j, :int(grid.shape[j])].max()) for j in range(d)
                   if j not in supp[i])
        if not tiny <= first * 2.0 ** -60:
            return None
    for k in range(d):
        allowed = oset | {k} if k in pset else oset
        if not set(supp[k]) <= allowed:
            return None
    n_a = model.n_actions
    oshape = tuple(int(grid.shape[k]) for k in od)
    n_o = int(np.prod(oshape)) if oshape else 1
    ocell = np.indices(oshape).reshape(len(oshape), -1) if oshape else np.zeros((0, 1), np.int64)
    opos = {int(k): t for t, k in enumerate(od)}

    def o_flat(support: list[int]) -> np.ndarray:
        """Per flat other-cell, the flat index into a table over ``support``'s other axes."""
        sub = [j for j in support if j in oset]
        f = np.zeros(n_o, dtype=np.int64)
        for j in sub:
            f = f * int(grid.shape[j]) + ocell[opos[j]]
        return f

    tlo = np.zeros((n_o, n_a, d), dtype=np.int64)
    thi = np.zeros((n_o, n_a, d), dtype=np.int64)
    ok = np.ones((n_o, n_a), dtype=bool)
    tables: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for t, k in enumerate(od):
        i0, i1, out = _axis_tables(model, grid, tc, tr, tm, int(k), supp[k])
        tables[int(k)] = (i0, i1, out)
        f = o_flat(supp[k])
        tlo[:, :, len(pd) + t], thi[:, :, len(pd) + t] = i0[f], i1[f]
        ok &= ~out[f]
    bad_axis = []
    for t, k in enumerate(pd):
        k = int(k)
        i0, i1, out = _axis_tables(model, grid, tc, tr, tm, k, supp[k])
        tables[k] = (i0, i1, out)
        n_k = int(grid.shape[k])
        sub = [j for j in supp[k] if j in oset]
        n_sub = int(np.prod([int(grid.shape[j]) for j in sub])) if sub else 1
        if k in supp[k]:  # rows (own index p_k, other sub-cell in ascending axis order)
            sshape = [int(grid.shape[j]) for j in supp[k]] + [n_a]
            at = supp[k].index(k)
            i0, i1, out = (np.moveaxis(a.reshape(sshape), at, 0).reshape(n_k, n_sub, n_a)
                           for a in (i0, i1, out))
        else:  # the next position does not depend on the position ([A_kk] = 0)
            i0, i1, out = (np.broadcast_to(a.reshape(1, n_sub, n_a), (n_k, n_sub, n_a))
                           for a in (i0, i1, out))
        p = np.arange(n_k)[:, None, None]
        big = np.iinfo(np.int64).max // 4
        rl = np.where(out, big, i0 - p).min(axis=0)  # (n_sub, A)
        rh = np.where(out, -big, i1 - p).max(axis=0)
        anyok = np.asarray((~out).any(axis=0))
        f = o_flat(supp[k])
        tlo[:, :, t], thi[:, :, t] = rl[f], rh[f]
        ok &= anyok[f]
        bad_axis.append((out, f))
    tin = ok
    tlo[~tin] = 0
    thi[~tin] = 0
    pshape = tuple(int(grid.shape[k]) for k in pd)
    bad = np.zeros(pshape, dtype=bool)
    for t, (out, f) in enumerate(bad_axis):
        # p_k is bad for axis t when a usable (o, a) leaves the grid along it at p_k
        badk = np.asarray((out[:, f, :] & tin[None]).any(axis=(1, 2)))
        sl: list[slice | None] = [None] * len(pd)
        sl[t] = slice(None)
        bad |= badk[tuple(sl)]
    return tlo, thi, tin, bad.reshape(-1), (supp, tables)


def _probe_matches(model: BoundingModel, grid: Grid, probe: np.ndarray, supp: list[list[int]],
                   tables: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> bool:
    """The per-axis tables give, at the sample cells ``probe``, exactly the clipped ranges
    and out flags the model's own ``step_arrays`` gives (the accelerated generation's
    sample check)."""
    n_a, d = model.n_actions, grid.ndim
    idx = multi_index(grid, probe)
    clo, chi = multi_cell_bounds(grid, idx)
    olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0), np.repeat(chi, n_a, axis=0),
                                 np.tile(np.arange(n_a, dtype=np.int64), probe.size))
    r0, r1, o = _ranges(grid, olo, ohi, np.dtype(np.int64))
    r0, r1, o = (x.reshape(probe.size, n_a, *x.shape[1:]) for x in (r0, r1, o))
    out_any = np.zeros((probe.size, n_a), dtype=bool)
    for k in range(d):
        f = np.zeros(probe.size, dtype=np.int64)
        for j in supp[k]:
            f = f * int(grid.shape[j]) + idx[:, j]
        i0, i1, out = tables[k]
        if not (np.array_equal(i0[f], r0[:, :, k]) and np.array_equal(i1[f], r1[:, :, k])):
            return False
        out_any |= out[f]
    return bool(np.array_equal(out_any, o))


def translation_template(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                         settings: GraphSettings | None = None) -> TranslationTemplate:
    """``TranslationTemplate.from_graph(generate_hypergraph(model, grid, settings),
    perceived_dims)``, equal array for array, without the graph where the accelerated
    generation applies (a linear interval model): one fused pass over the cells
    (:func:`_fused_template`), no ``(V, A, d)`` look-up matrices. Like the accelerated
    generation it re-evaluates ``settings.verify_cells`` sample cells with the model and
    takes the graph path on any disagreement. Other models: the graph path."""
    settings = settings or GraphSettings()
    if (settings.method != "accelerated" or not _accelerated_applies(model)
            or model.state_dim != grid.ndim):
        return TranslationTemplate.from_graph(generate_hypergraph(model, grid, settings),
                                              perceived_dims)
    d = grid.ndim
    pd = np.asarray(sorted(int(k) for k in perceived_dims), dtype=np.int64)
    if pd.size == 0 or len(set(pd.tolist())) != pd.size or pd.min() < 0 or pd.max() >= d:
        raise ValueError(f"translation axes {tuple(perceived_dims)} must be distinct axes of "
                         f"the {d}-D grid")
    od = np.asarray([k for k in range(d) if k not in set(pd.tolist())], dtype=np.int64)
    shape = grid.shape
    oshape = tuple(int(shape[k]) for k in od)
    pshape = tuple(int(shape[k]) for k in pd)
    n_o = int(np.prod(oshape)) if oshape else 1
    n_a, v = model.n_actions, grid.n_cells
    big = np.iinfo(np.int64).max // 4
    tlo = np.full((n_o, n_a, d), big, dtype=np.int64)
    thi = np.full((n_o, n_a, d), -big, dtype=np.int64)
    tin = np.zeros((n_o, n_a), dtype=bool)
    out = np.empty((v, n_a), dtype=bool)
    ostr = _c_strides(oshape) if oshape else np.zeros(0, dtype=np.int64)
    n_probe = min(int(settings.verify_cells), v)
    probe = (np.unique(np.linspace(0, v - 1, n_probe).round().astype(np.int64))
             if n_probe else np.zeros(0, dtype=np.int64))
    plo = np.empty((probe.size, n_a, d), dtype=np.int64)
    phi = np.empty_like(plo)
    pout = np.empty((probe.size, n_a), dtype=bool)
    tc, tr, tm = accel_tables(model, grid)
    sep = _separable_template(model, grid, pd, od, tc, tr, tm)
    if sep is not None:
        tlo, thi, tin, bad, (supp, tables) = sep
        if probe.size and not _probe_matches(model, grid, probe, supp, tables):
            return TranslationTemplate.from_graph(generate_hypergraph(model, grid, settings),
                                                  perceived_dims)
        desc = dict(model.describe())
        desc["generation"] = "accelerated"
        return TranslationTemplate(grid, pd, od, tlo, thi, tin, bad, desc)
    _fused_template(np.asarray(shape, dtype=np.int64), tc, tr, tm, float(model._gamma),
                    np.ascontiguousarray(model._dlo), np.ascontiguousarray(model._dhi),
                    grid.origin, grid.cell_size, REL_WIDEN, ABS_WIDEN, INDEX_TOL, pd, od, ostr,
                    out, tlo, thi, tin, probe, plo, phi, pout)
    if probe.size:  # the accelerated generation's own sample check, on the same cells
        clo, chi = multi_cell_bounds(grid, multi_index(grid, probe))
        olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0), np.repeat(chi, n_a, axis=0),
                                     np.tile(np.arange(n_a, dtype=np.int64), probe.size))
        r0, r1, o = _ranges(grid, olo, ohi, np.dtype(np.int64))
        if not (np.array_equal(r0.reshape(plo.shape), plo)
                and np.array_equal(r1.reshape(phi.shape), phi)
                and np.array_equal(o.reshape(pout.shape), pout)):
            return TranslationTemplate.from_graph(generate_hypergraph(model, grid, settings),
                                                  perceived_dims)
    bad = np.zeros(int(np.prod(pshape)), dtype=bool)
    _bad_positions(out, strides(grid), ostr, pd, od, _c_strides(pshape), tin, bad)
    del out
    tlo[~tin] = 0
    thi[~tin] = 0
    desc = dict(model.describe())
    desc["generation"] = "accelerated"
    return TranslationTemplate(grid, pd, od, tlo, thi, tin, bad, desc)


@nb.njit(cache=True, inline="always")
def _window_vertex(pos, o, v, tlo, thi, usable, npd, w, upper, lo, hi, out):
    """Window-graph vertex ``v`` (window position ``pos[:npd]``, other cell ``o``): per
    action the offsets ``pos + [tlo, thi]`` along the translation axes and the absolute
    ``[tlo, thi]`` along the others, clipped to the window; out when ``(o, a)`` is unusable
    or the image leaves the window."""
    n_a, d = tlo.shape[1], tlo.shape[2]
    for a in range(n_a):
        ov = not usable[o, a]
        for j in range(d):
            if j < npd:
                lj = pos[j] + tlo[o, a, j]
                hj = pos[j] + thi[o, a, j]
                if lj < 0 or hj > w - 1:
                    ov = True
            else:
                lj = tlo[o, a, j]
                hj = thi[o, a, j]
            lo[v, a, j] = min(max(lj, 0), upper[j])
            hi[v, a, j] = min(max(hj, 0), upper[j])
        out[v, a] = ov


@nb.njit(cache=True)
def _window_edges(tlo, thi, usable, npd, w, upper, lo, hi, out):
    """The hyperedges of :func:`~safe_explore.graphs.kernels.build_kernel`'s window graph,
    written straight into ``lo, hi`` (its index dtype) and ``out``: vertex ``q · n_o + o``
    (``q`` the flat window cell, C order), action ``a``: offsets ``q + [tlo, thi]`` along
    the translation axes, the absolute ``[tlo, thi]`` along the others, clipped to the
    window; out when ``(o, a)`` is unusable or the image leaves the window."""
    n_o = tlo.shape[0]
    n_q = w ** npd
    q = np.empty(npd, dtype=np.int64)
    for qf in range(n_q):
        rem = qf
        for j in range(npd - 1, -1, -1):
            q[j] = rem % w
            rem //= w
        for o in range(n_o):
            _window_vertex(q, o, qf * n_o + o, tlo, thi, usable, npd, w, upper, lo, hi, out)


def window_kernel(template: TranslationTemplate, radius: int,
                  start: np.ndarray | None = None) -> Kernel:
    """:func:`~safe_explore.graphs.kernels.build_kernel` with the window graph filled in
    one Numba pass (no ``(n_q, n_o, A, d)`` int64 temporaries; the same graph, hence the
    same kernel, array for array) and an optional **warm start**: the greatest fixed point
    is iterated from ``start`` (bool, one per window vertex, or the kernel's ``alive``
    shape) instead of from every vertex. The result is the greatest subset of ``start``
    closed under the template — always an invariant set; it equals the cold kernel when
    ``start`` contains it, e.g. the kernel of a model the template's model contains, on the
    same grid and radius (:func:`warm_start_for` checks this)."""
    r = int(radius)
    if r < 0:
        raise ValueError(f"kernel radius must be >= 0, got {radius!r}")
    npd = template.pdims.size
    oshape = template.oshape
    n_o, n_a = template.usable.shape
    w = 2 * r + 1
    wshape = (w,) * npd + oshape
    grid = Grid(np.zeros(len(wshape)), np.ones(len(wshape)), wshape)
    n_q = w ** npd
    d = npd + len(oshape)
    dt = index_dtype(grid)
    lo = np.empty((n_q * n_o, n_a, d), dtype=dt)
    hi = np.empty_like(lo)
    out = np.empty((n_q * n_o, n_a), dtype=bool)
    _window_edges(template.lo, template.hi, template.usable, npd, w,
                  np.asarray(wshape, dtype=np.int64) - 1, lo, hi, out)
    graph = Hypergraph(grid, n_a, lo, hi, out, 1.0, {"kind": "translation-kernel", "radius": r})
    if start is None:
        env = np.ones(graph.n_vertices, dtype=bool)
    else:
        env = np.asarray(start)
        if env.dtype != np.bool_ or env.size != graph.n_vertices:
            raise ValueError(f"a warm start must be a boolean mask of the {graph.n_vertices} "
                             f"window vertices {wshape}, got {env.dtype} {env.shape}")
        env = env.reshape(-1)
    pruned = prune(graph, env)
    del graph, lo, hi, out
    first = np.where(pruned.alive_vertex, np.argmax(pruned.alive_edge, axis=1), -1)
    return _assemble_kernel(r, npd, n_o, wshape, pruned.alive_vertex, first)


def _assemble_kernel(r: int, npd: int, n_o: int, wshape: tuple[int, ...],
                     alive_vertex: np.ndarray, first: np.ndarray) -> Kernel:
    """The :class:`Kernel` of a pruned window graph: ``alive_vertex`` bool ``(V,)`` and
    ``first`` (the least alive action of each alive vertex, -1 elsewhere), ``(V,)``, over
    the window ``wshape`` in C order."""
    w = 2 * r + 1
    n_q = w ** npd
    alive = alive_vertex.reshape(wshape)
    action = first.astype(np.int16).reshape(wshape)
    q = np.indices((w,) * npd).reshape(npd, -1).T
    av = alive_vertex.reshape(n_q, n_o)
    counts = av.sum(axis=0)
    start_csr = np.zeros(n_o + 1, dtype=np.int64)
    np.cumsum(counts, out=start_csr[1:])
    qq, oo = np.nonzero(av)
    order = np.argsort(oo, kind="stable")
    qq, oo = qq[order], oo[order]
    offsets = (q[qq] - r).astype(np.int64)
    offset_action = first.reshape(n_q, n_o)[qq, oo].astype(np.int64)
    return Kernel(r, alive, action, start_csr, offsets, offset_action)


def build_kernel_set(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                     radii: Sequence[int], warm: Sequence[Kernel] | None = None, *,
                     blocks: int | Sequence[int] | None = None,
                     store: str | os.PathLike | None = None, ray: bool = False
                     ) -> tuple[TranslationTemplate, list[Kernel]]:
    """The translation template of ``model``'s hypergraph over ``grid``
    (:func:`translation_template`) and its kernels for ``radii`` (ascending, distinct;
    :func:`window_kernel`): what a :class:`TranslatedKernels` is made of, equal array for
    array to the graph path (``generate_hypergraph``, ``TranslationTemplate.from_graph``,
    ``build_kernel``). ``warm``: kernels to start each radius's fixed point from (one per
    radius, the same radii; :func:`warm_start_for` picks them so that the result is the
    cold one); None: cold.

    ``blocks`` (None: in memory): build **in blocks** (:func:`blocked_template`,
    :func:`blocked_window_kernel`), the same arrays bit for bit with no whole graph in
    memory: an int ``n`` (about ``n`` blocks per graph, :func:`kernel_block_counts`) or one
    count per grid axis (clipped to each graph's cells on that axis; a window graph's axes
    are the translation axes, then the others, each in grid order). ``store``: a
    directory under which the graphs are written as checksummed chunk files
    (:mod:`~safe_explore.graphs.block_store`, in a fresh sub-directory removed after the
    build) and pruned from disk; None: each block generated when it is solved.
    ``ray``: the window graphs' block solves as Ray tasks (``[distributed]`` extra; the
    template fold runs in this process); with a ``store`` the workers read the chunk files
    (on a cluster, a directory every node mounts at the same path), without one each block
    is generated here and put in Ray's object store once. ValueError on a bad count, an
    unwritable ``store``, or ``store``/``ray`` without ``blocks``."""
    rs = sorted({int(r) for r in radii})
    if warm is not None and [k.radius for k in warm] != rs:
        raise ValueError(f"warm-start kernels have radii {[k.radius for k in warm]}, the "
                         f"build needs {rs}")
    if not isinstance(ray, bool | np.bool_):
        raise ValueError(f"ray must be True or False, got {ray!r}")
    if blocks is None:
        if store is not None or ray:
            raise ValueError("a kernel store or ray needs blocks (build_kernel_set(..., "
                             "blocks=n)); without blocks the kernels are built in memory")
        template = translation_template(model, grid, perceived_dims)
        return template, [window_kernel(template, r, None if warm is None else warm[i].alive)
                          for i, r in enumerate(rs)]
    check_kernel_blocks(blocks, grid.ndim)
    scratch = None if store is None else _scratch_dir(store)
    try:
        template = blocked_template(model, grid, perceived_dims, blocks,
                                    None if scratch is None else scratch / "graph")
        kernels = [blocked_window_kernel(template, r, blocks,
                                         None if warm is None else warm[i].alive,
                                         None if scratch is None else scratch / f"window-r{r}",
                                         ray=bool(ray))
                   for i, r in enumerate(rs)]
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    return template, kernels


# --- kernels built in blocks ---------------------------------------------------------------
def check_kernel_blocks(blocks: Any, ndim: int | None = None) -> int | tuple[int, ...]:
    """``blocks`` of :func:`build_kernel_set` checked: an int ``>= 1`` or a sequence of
    ints ``>= 1`` (``ndim`` of them, when given); ValueError naming the problem."""
    def bad(x: Any) -> bool:
        return bool(isinstance(x, bool | np.bool_) or not isinstance(x, int | np.integer)
                    or x < 1)

    if isinstance(blocks, int | np.integer) and not isinstance(blocks, bool | np.bool_):
        if blocks < 1:
            raise ValueError(f"kernel blocks must be a positive integer or one positive "
                             f"count per grid axis, got {blocks!r}")
        return int(blocks)
    if isinstance(blocks, str) or not isinstance(blocks, Sequence) or not blocks \
            or any(bad(b) for b in blocks):
        raise ValueError(f"kernel blocks must be a positive integer or one positive count "
                         f"per grid axis, got {blocks!r}")
    if ndim is not None and len(blocks) != ndim:
        raise ValueError(f"kernel blocks give {len(blocks)} counts, the grid has {ndim} "
                         f"axes: {tuple(blocks)!r}")
    return tuple(int(b) for b in blocks)


def kernel_block_counts(shape: Sequence[int], blocks: int | Sequence[int]) -> tuple[int, ...]:
    """Block counts per axis for a graph over a grid of ``shape``: a sequence is clipped to
    each axis's cells; an int ``n`` cuts, one more block at a time, the axis with the most
    cells per block (the lowest such axis on a tie) until there are ``>= n`` blocks or every
    axis is cut into single cells. Deterministic: the same shape and ``blocks``, the same
    layout."""
    shape = [int(x) for x in shape]
    b = check_kernel_blocks(blocks, len(shape))
    if isinstance(b, tuple):
        return tuple(min(c, n) for c, n in zip(b, shape, strict=True))
    counts = [1] * len(shape)
    while int(np.prod(counts)) < b:
        k = max((k for k in range(len(shape)) if counts[k] < shape[k]),
                key=lambda k: (shape[k] / counts[k], -k), default=None)
        if k is None:
            break
        counts[k] += 1
    return tuple(counts)


def _scratch_dir(store: str | os.PathLike) -> Path:
    """A fresh sub-directory of ``store`` (created if needed) for one build's chunk files;
    ValueError when ``store`` cannot be created or written."""
    if isinstance(store, bool) or not isinstance(store, str | os.PathLike):
        raise ValueError(f"kernel store must be a directory path, got {store!r}")
    root = Path(store)
    try:
        root.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix="kernels-", dir=root))
    except OSError as exc:
        raise ValueError(f"kernel store {os.fspath(root)!r} is not a writable directory: "
                         f"{exc}") from exc


@nb.njit(cache=True)
def _template_block(lo, hi, out, start, bshape, pdims, odims, ostr, tlo, thi, tin):
    """``kernels._template_pass`` over one block's rows (the block's C order, global cell
    indices): the same union (a min/max, so any order of blocks gives the same arrays)."""
    n_v, _, d = lo.shape
    nod = odims.shape[0]
    loc = np.zeros(d, dtype=np.int64)
    idx = np.empty(d, dtype=np.int64)
    for v in range(n_v):
        for k in range(d):
            idx[k] = start[k] + loc[k]
        o = 0
        for j in range(nod):
            o += idx[odims[j]] * ostr[j]
        fold_vertex(lo, hi, out, v, idx, o, pdims, odims, tlo, thi, tin)
        odometer_next(loc, bshape)


@nb.njit(cache=True)
def _bad_block(out, start, bshape, pdims, odims, ostr, ppstr, tin, bad):
    """``kernels._bad_positions`` over one block's out flags (its C order)."""
    d = bshape.shape[0]
    n_a = out.shape[1]
    loc = np.zeros(d, dtype=np.int64)
    for v in range(out.shape[0]):
        o = 0
        for j in range(odims.shape[0]):
            o += (start[odims[j]] + loc[odims[j]]) * ostr[j]
        p = 0
        for j in range(pdims.shape[0]):
            p += (start[pdims[j]] + loc[pdims[j]]) * ppstr[j]
        for a in range(n_a):
            if out[v, a] and tin[o, a]:
                bad[p] = True
                break
        odometer_next(loc, bshape)


def _axes(perceived_dims: Sequence[int], d: int) -> tuple[np.ndarray, np.ndarray]:
    pd = np.asarray(sorted(int(k) for k in perceived_dims), dtype=np.int64)
    if pd.size == 0 or len(set(pd.tolist())) != pd.size or pd.min() < 0 or pd.max() >= d:
        raise ValueError(f"translation axes {tuple(perceived_dims)} must be distinct axes of "
                         f"the {d}-D grid")
    od = np.asarray([k for k in range(d) if k not in set(pd.tolist())], dtype=np.int64)
    return pd, od


def blocked_template(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                     blocks: int | Sequence[int], store: str | os.PathLike | None = None,
                     settings: GraphSettings | None = None) -> TranslationTemplate:
    """:func:`translation_template` (equal array for array) with the graph in blocks: a
    separable linear interval model needs no graph (the per-axis tables, as there); any
    other model's graph is generated block by block
    (:func:`~safe_explore.graphs.block_generate.generate_block_arrays`, or written to the
    chunk store ``store`` first, :func:`~safe_explore.graphs.block_store.generate_block_store`)
    and folded into the template one block at a time. Memory: one block's look-up
    matrices, the template, and the out flags bit-packed (``V·A/8`` B; read back from the
    store instead when there is one) for the bad positions, which need the final
    ``usable``."""
    settings = settings or GraphSettings()
    if model.state_dim != grid.ndim:
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    d = grid.ndim
    pd, od = _axes(perceived_dims, d)
    accel = settings.method == "accelerated" and _accelerated_applies(model)
    desc = dict(model.describe())
    desc["generation"] = "accelerated" if accel else "standard"
    if accel and isinstance(model, LinearIntervalModel):
        tc, tr, tm = accel_tables(model, grid)
        sep = _separable_template(model, grid, pd, od, tc, tr, tm)
        n_probe = min(int(settings.verify_cells), grid.n_cells)
        probe = (np.unique(np.linspace(0, grid.n_cells - 1, n_probe).round().astype(np.int64))
                 if n_probe else np.zeros(0, dtype=np.int64))
        if sep is not None and (not probe.size
                                or _probe_matches(model, grid, probe, *sep[4])):
            return TranslationTemplate(grid, pd, od, sep[0], sep[1], sep[2], sep[3], desc)
    counts = kernel_block_counts(grid.shape, blocks)
    source: Any
    if store is None:
        source = GeneratedBlocks(model, grid, counts, batch_size=settings.batch_size,
                                 method=settings.method)
    else:
        source = generate_block_store(store, model, grid, counts, settings.batch_size,
                                      settings.method)
    shape = grid.shape
    oshape = tuple(int(shape[k]) for k in od)
    pshape = tuple(int(shape[k]) for k in pd)
    n_o = int(np.prod(oshape)) if oshape else 1
    n_a = model.n_actions
    big = np.iinfo(np.int64).max // 4
    tlo = np.full((n_o, n_a, d), big, dtype=np.int64)
    thi = np.full((n_o, n_a, d), -big, dtype=np.int64)
    tin = np.zeros((n_o, n_a), dtype=bool)
    ostr = _c_strides(oshape) if oshape else np.zeros(0, dtype=np.int64)
    packed: list[np.ndarray] = []
    for b in source.blocks:
        lo, hi, out = source.arrays(b.index)
        st, bs = np.asarray(b.start, dtype=np.int64), np.asarray(b.shape, dtype=np.int64)
        _template_block(lo, hi, out, st, bs, pd, od, ostr, tlo, thi, tin)
        if store is None:
            packed.append(np.packbits(out))
        del lo, hi, out
    bad = np.zeros(int(np.prod(pshape)), dtype=bool)
    ppstr = _c_strides(pshape)
    for b in source.blocks:
        if store is None:
            out = np.unpackbits(packed[b.index], count=b.n_cells * n_a).view(bool)
            out = out.reshape(b.n_cells, n_a)
            packed[b.index] = np.zeros(0, np.uint8)
        else:
            out = source.arrays(b.index)[2]
        _bad_block(out, np.asarray(b.start, dtype=np.int64),
                   np.asarray(b.shape, dtype=np.int64), pd, od, ostr, ppstr, tin, bad)
    tlo[~tin] = 0
    thi[~tin] = 0
    return TranslationTemplate(grid, pd, od, tlo, thi, tin, bad, desc)


@nb.njit(cache=True)
def _window_block_edges(tlo, thi, usable, npd, w, upper, start, bshape, ostr, lo, hi, out):
    """:func:`_window_edges` on one block of the window grid (its C order): the same
    arithmetic on the block's global window multi-indices (translation axes first, then
    the other axes, whose flat index with strides ``ostr`` is the other-cell ``o``)."""
    d = tlo.shape[2]
    nod = d - npd
    loc = np.zeros(d, dtype=np.int64)
    idx = np.empty(d, dtype=np.int64)
    for v in range(lo.shape[0]):
        for k in range(d):
            idx[k] = start[k] + loc[k]
        o = 0
        for j in range(nod):
            o += idx[npd + j] * ostr[j]
        _window_vertex(idx, o, v, tlo, thi, usable, npd, w, upper, lo, hi, out)
        odometer_next(loc, bshape)


class WindowBlocks:
    """The window graph of :func:`window_kernel` (``template``, ``radius``) as a
    :class:`~safe_explore.graphs.block_solve.BlockSource`: each block's rows generated
    when asked (:func:`_window_block_edges`, equal to those rows of the in-memory window
    graph); nothing stored but the halo boxes. ``blocks``: counts per axis of the window
    grid ``(2r+1,)·|P| + oshape`` (:func:`kernel_block_counts`)."""

    def __init__(self, template: TranslationTemplate, radius: int,
                 blocks: int | Sequence[int]) -> None:
        r = int(radius)
        if r < 0:
            raise ValueError(f"kernel radius must be >= 0, got {radius!r}")
        self.template = template
        self.radius = r
        self.npd = int(template.pdims.size)
        self.w = 2 * r + 1
        self.wshape = (self.w,) * self.npd + template.oshape
        d = len(self.wshape)
        self.grid = Grid(np.zeros(d), np.ones(d), self.wshape)
        self.dtype = index_dtype(self.grid)
        self.counts = kernel_block_counts(self.wshape, blocks)
        self.blocks = block_layout(self.wshape, self.counts)
        oshape = template.oshape
        self._ostr = _c_strides(oshape) if oshape else np.zeros(0, dtype=np.int64)
        self._upper = np.asarray(self.wshape, dtype=np.int64) - 1
        self._halo: list[tuple[tuple[int, ...], tuple[int, ...]] | None] = \
            [None] * len(self.blocks)

    @property
    def shape(self) -> tuple[int, ...]:
        """The window grid's shape."""
        return self.wshape

    @property
    def n_actions(self) -> int:
        """Actions per vertex."""
        return int(self.template.usable.shape[1])

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Block ``i``'s ``lo, hi (n, A, d)``, ``out (n, A)`` (window cell indices)."""
        b = self.blocks[i]
        n_a, d = self.n_actions, len(self.wshape)
        lo = np.empty((b.n_cells, n_a, d), dtype=self.dtype)
        hi = np.empty_like(lo)
        out = np.empty((b.n_cells, n_a), dtype=bool)
        t = self.template
        _window_block_edges(t.lo, t.hi, t.usable, self.npd, self.w, self._upper,
                            np.asarray(b.start, dtype=np.int64),
                            np.asarray(b.shape, dtype=np.int64), self._ostr, lo, hi, out)
        return lo, hi, out

    def halo(self, i: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``(start, stop)`` of block ``i``'s halo box (generating the block once)."""
        h = self._halo[i]
        if h is None:
            h = self._halo[i] = halo_box(self.blocks[i], *self.arrays(i))
        return h


@nb.njit(cache=True)
def _first_alive(level, alive, bpw, first):
    """``first[v]``: the least action whose bit is set in ``alive[v]`` for a surviving
    vertex (``level == -1``), else -1: ``argmax`` of the alive-edge row."""
    for v in range(level.shape[0]):
        first[v] = -1
        if level[v] != -1:
            continue
        first[v] = 0
        for j in range(alive.shape[1]):
            x = np.uint64(alive[v, j])
            if x != 0:
                b = 0
                while (x >> np.uint64(b)) & np.uint64(1) == 0:
                    b += 1
                first[v] = j * bpw + b
                break


def blocked_window_kernel(template: TranslationTemplate, radius: int,
                          blocks: int | Sequence[int], start: np.ndarray | None = None,
                          store: str | os.PathLike | None = None, *,
                          ray: bool = False) -> Kernel:
    """:func:`window_kernel` (the same :class:`Kernel`, array for array) with the window
    graph pruned block by block (:func:`~safe_explore.graphs.blocked.prune_blocks`, halo
    exchange until the fixed point): its blocks generated per solve (:class:`WindowBlocks`)
    or, with ``store``, written there first as checksummed chunk files
    (:func:`~safe_explore.graphs.block_store.write_block_arrays`) and memory-mapped one
    block at a time. ``start``: a warm start as in :func:`window_kernel`. ``ray``: block
    solves as Ray tasks. Memory: the prune state (4 B per window vertex), the alive bitmask,
    the kernel's own arrays and one block's local graph."""
    src = WindowBlocks(template, radius, blocks)
    n_v = src.grid.n_cells
    if start is None:
        env = np.ones(n_v, dtype=bool)
    else:
        env = np.asarray(start)
        if env.dtype != np.bool_ or env.size != n_v:
            raise ValueError(f"a warm start must be a boolean mask of the {n_v} window "
                             f"vertices {src.wshape}, got {env.dtype} {env.shape}")
        env = env.reshape(-1)
    source: Any = src
    if store is not None:
        source = write_block_arrays(store, src.grid, src.n_actions, src.counts,
                                    lambda b: src.arrays(b.index),
                                    description={"kind": "translation-kernel",
                                                 "radius": src.radius})
    res = prune_blocks(source, env, ray=ray)
    wdt, _ = alive_dtype(src.n_actions)
    first = np.empty(n_v, dtype=np.int64)
    _first_alive(res.level, res.alive, 8 * wdt.itemsize, first)
    n_o = int(template.usable.shape[0])
    return _assemble_kernel(src.radius, src.npd, n_o, src.wshape, res.alive_vertex, first)


def same_grid(a: Grid, b: Grid) -> bool:
    """Whether two grids are the same cells (equal origin, cell sizes and shape)."""
    return (tuple(a.shape) == tuple(b.shape) and np.array_equal(a.origin, b.origin)
            and np.array_equal(a.cell_size, b.cell_size))


@dataclass
class BuiltSet:
    """A kernel set built for ``model`` over ``grid`` (a warm-start candidate)."""

    model: BoundingModel
    grid: Grid
    perceived_dims: tuple[int, ...]
    radii: tuple[int, ...]
    kernels: list[Kernel]


def warm_start_for(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                   radii: Sequence[int], history: Sequence[BuiltSet]) -> BuiltSet | None:
    """The most recent set of ``history`` a warm start of ``model``'s kernels may begin
    from with a result equal to the cold build: the same grid, translation axes and radii,
    and a model that ``model`` contains (:func:`model_contains`; then every image of
    ``model`` contains the old model's, so ``model``'s kernel lies inside the old kernel
    and the fixed point iterated from the old kernel is ``model``'s greatest one). None
    when no set qualifies (build cold)."""
    pd = tuple(sorted(int(k) for k in perceived_dims))
    rs = tuple(sorted({int(r) for r in radii}))
    for b in reversed(history):
        if (b.perceived_dims == pd and b.radii == rs and same_grid(b.grid, grid)
                and model_contains(model, b.model)):
            return b
    return None


def empty_kernels(grid: Grid, perceived_dims: Sequence[int], radii: Sequence[int],
                  n_actions: int, description: dict[str, Any]) -> TranslatedKernels:
    """A :class:`TranslatedKernels` over ``grid`` with no usable action and no kernel cell
    (``C = ∅`` whatever the free space): what the filter holds while the kernels of its
    new model are being built (microseconds)."""
    d = grid.ndim
    pd = np.asarray(sorted(int(k) for k in perceived_dims), dtype=np.int64)
    od = np.asarray([k for k in range(d) if k not in set(pd.tolist())], dtype=np.int64)
    oshape = tuple(int(grid.shape[k]) for k in od)
    pshape = tuple(int(grid.shape[k]) for k in pd)
    n_o = int(np.prod(oshape)) if oshape else 1
    z = np.zeros((n_o, max(int(n_actions), 1), d), dtype=np.int64)
    template = TranslationTemplate(grid, pd, od, z, z.copy(), np.zeros(z.shape[:2], bool),
                                   np.zeros(int(np.prod(pshape)), bool), dict(description))
    kernels = []
    for r in sorted({int(r) for r in radii}):
        shape = (2 * r + 1,) * pd.size + oshape  # read-only views: nothing allocated
        kernels.append(Kernel(r, np.broadcast_to(np.zeros(1, bool), shape),
                              np.broadcast_to(np.full(1, -1, np.int16), shape),
                              np.zeros(n_o + 1, np.int64), np.zeros((0, pd.size), np.int64),
                              np.zeros(0, np.int64)))
    return TranslatedKernels(template, radii, kernels)


# --- the background builder ---------------------------------------------------------------
_HEADER = struct.Struct("<Q")


def _send(stream: IO[bytes], obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _receive(stream: IO[bytes]) -> Any:
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("kernel builder closed its pipe")
    (n,) = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        raise EOFError("kernel builder closed its pipe")
    return pickle.loads(data)


#: kernel sets the worker keeps as warm-start candidates (most recent last)
WARM_HISTORY = 4


def _serve(stdin: IO[bytes], stdout: IO[bytes]) -> None:
    """The worker's loop: ``(job, model, grid, perceived_dims, radii[, options])`` in, ``(job, ok,
    (template, kernels, wall_ms, warm, translated) or an error message)`` out, until stdin
    closes (``translated``: the :class:`TranslatedKernels` of the set, whose concatenated
    arrays are then not built on the filter's decision path).
    It keeps its last :data:`WARM_HISTORY` builds and warm-starts a build from one whose
    model the request's contains (:func:`warm_start_for`; ``warm``: whether it did)."""
    history: list[BuiltSet] = []
    while True:
        try:
            job, model, grid, pdims, radii, *rest = _receive(stdin)
        except EOFError:
            return
        t0 = time.perf_counter()
        try:
            start = warm_start_for(model, grid, pdims, radii, history)
            template, kernels = build_kernel_set(model, grid, pdims, radii,
                                                 None if start is None else start.kernels,
                                                 **(rest[0] if rest else {}))
            history = [*history[-(WARM_HISTORY - 1):],
                       BuiltSet(model, grid, tuple(sorted(int(k) for k in pdims)),
                                tuple(sorted({int(r) for r in radii})), kernels)]
            ms = (time.perf_counter() - t0) * 1e3
            proto = TranslatedKernels(template, radii, kernels)  # its CSR arrays, built here
            _send(stdout, (job, True, (template, kernels, ms, start is not None, proto)))
        except Exception as exc:  # reported to the filter, which builds inline instead
            _send(stdout, (job, False, f"{type(exc).__name__}: {exc}"))


class KernelBuilder:
    """Builds kernel sets (:func:`build_kernel_set`) in one worker process, one at a time;
    :meth:`submit` returns a :class:`~concurrent.futures.Future` of ``(template, kernels,
    build_ms)``. **Latest wins**: a request submitted while a build runs waits in a single
    slot, and a later request replaces it (the replaced future is cancelled), so a run of
    updates never queues stale builds. The worker (``python -m
    safe_explore.filters.certified.rebuild``, niceness :attr:`NICENESS`: 0, since at +10 on
    a loaded machine it starved) starts at the first submission or :meth:`start` (about a
    second to import, then a tiny warm-up build that loads the compiled code) and ends
    with the process (or :meth:`close`). A failed build sets the future's
    exception."""

    NICENESS = 0

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None
        self._jobs: dict[int, Future] = {}
        self._next = 0
        self._busy = False
        self._waiting: tuple[int, Future, tuple] | None = None
        self._lock = threading.Lock()

    def _start(self) -> subprocess.Popen[bytes]:
        if self._proc is not None and self._proc.poll() is None:
            return self._proc
        env = dict(os.environ)
        env.setdefault("PYTHONHASHSEED", "0")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "safe_explore.filters.certified.rebuild",
             str(self.NICENESS)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, env=env)
        self._busy, self._waiting = False, None
        threading.Thread(target=self._read, args=(self._proc,), daemon=True,
                         name="certified-kernel-builder").start()
        return self._proc

    def start(self) -> None:
        """Start the worker now (if it is not running), so that its import and the
        loading of its compiled code (seconds) are not part of the first build's wait:
        the certified filter calls it at construction in background mode."""
        with self._lock:
            self._start()

    def _send_locked(self, proc: subprocess.Popen[bytes], job: int, fut: Future,
                     request: tuple) -> None:
        """Send a request (the lock held); a broken pipe, or a pipe already closed by
        :meth:`close` (at interpreter exit the reader thread may still hand on a waiting
        request: ``ValueError: write to closed file``), fails its future."""
        assert proc.stdin is not None
        self._jobs[job] = fut
        self._busy = True
        try:
            _send(proc.stdin, (job, *request))
        except (OSError, ValueError) as exc:
            self._jobs.pop(job, None)
            self._busy = False
            if not fut.done():
                fut.set_exception(RuntimeError(f"the kernel builder is gone: {exc}"))

    def _read(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        while True:
            try:
                job, ok, payload = _receive(proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                break
            with self._lock:
                fut = self._jobs.pop(job, None)
                self._busy = False
                if self._waiting is not None:  # the latest request waiting: send it now
                    nxt, self._waiting = self._waiting, None
                    self._send_locked(proc, *nxt)
            if fut is None:
                continue
            if ok:
                fut.set_result(payload)
            else:
                fut.set_exception(RuntimeError(f"kernel build failed: {payload}"))
        with self._lock:  # the worker ended: every open job fails (the filter builds inline)
            left, self._jobs = list(self._jobs.values()), {}
            if self._waiting is not None:
                left.append(self._waiting[1])
                self._waiting = None
            self._busy = False
        for fut in left:
            if not fut.done():
                fut.set_exception(RuntimeError("the kernel builder process ended"))

    def submit(self, model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
               radii: Sequence[int], options: dict[str, Any] | None = None) -> Future:
        """Request a build (latest wins, class docstring); the future's result is
        ``(template, kernels, build_ms)``. ``options``: :func:`build_kernel_set`'s
        blocked-build keywords (``blocks``, ``store``, ``ray``)."""
        fut: Future = Future()
        request = (model, grid, tuple(int(k) for k in perceived_dims),
                   tuple(int(r) for r in radii), dict(options or {}))
        with self._lock:
            proc = self._start()
            job = self._next
            self._next += 1
            if self._busy:
                if self._waiting is not None:
                    self._waiting[1].cancel()
                self._waiting = (job, fut, request)
            else:
                self._send_locked(proc, job, fut, request)
        return fut

    def close(self) -> None:
        """End the worker (its open jobs fail; a waiting request is cancelled)."""
        with self._lock:  # the reader thread sends a waiting request under this lock
            proc, self._proc = self._proc, None
            waiting, self._waiting = self._waiting, None
            if proc is not None and proc.stdin is not None:
                try:
                    proc.stdin.close()
                except OSError:
                    pass
        if waiting is not None:
            waiting[1].cancel()
        if proc is None:
            return
        try:
            proc.wait(timeout=1)  # a build in progress is not waited for
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()


#: where :func:`certified_kernels <safe_explore.filters.certified.certified.certified_kernels>`
#: queues a build instead of running it (None: build inline)
_JOBS: contextvars.ContextVar[list[tuple[tuple, Future]] | None] = contextvars.ContextVar(
    "certified_background_jobs", default=None)


@contextmanager
def building_in_background(jobs: list[tuple[tuple, Future]] | None) -> Iterator[None]:
    """Within the block, a kernel set not in the memo is queued on :data:`BUILDER` and
    ``(memo key, future)`` appended to ``jobs`` (an empty set is used meanwhile); None
    builds inline as always."""
    token = _JOBS.set(jobs)
    try:
        yield
    finally:
        _JOBS.reset(token)


def background_jobs() -> list[tuple[tuple, Future]] | None:
    """The job list of the enclosing :func:`building_in_background` (None outside)."""
    return _JOBS.get()


@dataclass
class RebindState:
    """What the certified filter's kernels stand on after model updates (its
    ``info["model"]["filter"]`` record, :meth:`status`).

    ``grid0``: the configured grid (refinements start from it); ``bound``: the model the
    kernels in use were built for (before any held-plan wrapping); ``latest``: the last
    model published; ``source``: how the kernels in use were obtained (``"declared"``,
    ``"kept"``: the kernels of ``bound`` contain the update, nothing rebuilt; ``"cached"``:
    from the process's memo; ``"built"``: built inline, on the decision path;
    ``"pending"``: queued on the background builder, ``C = ∅`` meanwhile (the filter is
    ``stuck`` unless its state is on a held plan); ``"background"``: a build arrived whose
    model contains the latest update and was bound; ``"reused"``: an earlier arrived build
    contains the update); ``pending``: ``(memo key, future, bound, grid)`` of the build
    awaited; ``jobs``: the builds requested and not yet arrived, ``(key, future, bound,
    grid)``; ``built``: the arrived builds with cells, ``(key, bound, grid)``, most recent
    last; ``counts``: updates per source; ``on_path_ms``: the decision-path time of
    each update (the re-bind in :meth:`update_model`, or the bind of an arrived build);
    ``build_ms``: the wall time of each background build (in the worker); ``n_warm``:
    how many of them the worker warm-started from an earlier build
    (:func:`warm_start_for`); ``hulled``: the memo keys of builds requested for a hull
    (``CertifiedFilter.hull_updates``); ``hull_failed``: a hull's kernels came back empty
    (no more hulls)."""

    grid0: Grid
    bound: BoundingModel
    latest: BoundingModel
    source: str = "declared"
    pending: tuple[tuple, Future, BoundingModel, Grid] | None = None
    jobs: list[tuple[tuple, Future, BoundingModel, Grid]] = field(default_factory=list)
    built: list[tuple[tuple, BoundingModel, Grid]] = field(default_factory=list)
    counts: Counter = field(default_factory=Counter)
    on_path_ms: list[float] = field(default_factory=list)
    build_ms: list[float] = field(default_factory=list)
    n_warm: int = 0
    hulled: set = field(default_factory=set)
    hull_failed: bool = False

    def record(self, source: str, t0: float) -> None:
        """Count an update (or an arrival) obtained by ``source``, timed from ``t0``."""
        self.source = source
        self.counts[source] += 1
        self.on_path_ms.append((time.perf_counter() - t0) * 1e3)

    def status(self, declared: bool, grid: Grid) -> dict[str, Any]:
        """JSON-ready: ``kernels_for`` (``"declared"`` / ``"updated"`` model), ``source``,
        ``pending`` (a build awaited: ``C`` is empty meanwhile), ``cell_size`` (the
        grid's cell sizes), ``updates`` (per source) and ``on_path_ms_max``."""
        return {"kernels_for": "declared" if declared else "updated",
                "source": self.source, "pending": self.pending is not None,
                "cell_size": [float(c) for c in grid.cell_size],
                "updates": dict(self.counts),
                "on_path_ms_max": max(self.on_path_ms, default=0.0)}


#: the process's builder (one worker for every certified filter of the process)
BUILDER = KernelBuilder()
atexit.register(BUILDER.close)


def _warm_up() -> None:
    """A tiny build (a 1-D double integrator on 6 × 6 cells), so that the worker has
    loaded the compiled code of the build before the first request arrives."""
    m = LinearIntervalModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.1],
                                                                           [0.0, 1.0]]),
                            np.array([[0.0], [0.1]]), np.array([[0.0], [0.1]]),
                            np.zeros(2), np.zeros(2), np.array([[-1.0], [0.0], [1.0]]), 0.1)
    build_kernel_set(m, Grid(np.array([0.0, -0.3]), np.array([0.1, 0.1]), (6, 6)), (0,), (1,))


if __name__ == "__main__":  # the worker process
    if len(sys.argv) > 1:
        os.nice(int(sys.argv[1]))
    _out = os.fdopen(os.dup(1), "wb")  # the pipe, private: a stray print goes to stderr
    os.dup2(2, 1)
    try:
        _warm_up()
    except Exception:  # noqa: BLE001  (a failed warm-up only costs the first build time)
        pass
    _serve(sys.stdin.buffer, _out)
