"""The certified filter: approvals backed by an infinite safe plan (docs/methods.md §10).

Its guarantee needs only a sound bounding model, a correct sensor and a certified start;
no closeness premise. It keeps a **certified set** ``C``: grid cells of the full state,
each with a continuation (one action) whose true successor set lies in ``C``, and every
cell inside known-free space and the state limits. ``C`` is the union of translated
viability kernels (:mod:`safe_explore.graphs.kernels`) at every centre whose window of
position cells is known-free; it grows as perception reveals free space and never shrinks
(free cells stay free under a correct sensor).

Per step, at measured state ``s`` with the agent's proposal or ranking:

1. the map records the last sensor reading; when cells changed, ``C`` grows (the free
   position cells and the kernels' free centres are recomputed);
2. for each action ``a`` of the ranking in order, ``[s'] = F̄({s}, a)``: ``a`` is approved
   when ``[s']`` lies inside ``C`` (every grid cell it touches is certified), or when a
   *backup* from ``[s']`` exists: a constant-action sequence (or the held plan's tail) of
   at most ``horizon`` steps whose predicted boxes, ``[s']`` included, are known-safe and
   inside the state limits, and whose last box lies inside ``C``. The backup becomes the
   held plan;
3. if no ranked action is approved: the held plan's next action (mode ``backup``); with no
   plan left the state is in ``C``, and the continuation of a certified cell containing it
   is executed, held for ``CertifiedConfig.periods`` periods (mode ``recovery``);
4. ``stuck`` only when the state is neither in ``C`` nor on a held plan: at the start of an
   episode whose start state is not certified, or after a model change (``update_model``)
   rebuilt ``C`` for a new model. Best effort then: the action whose constant-action
   rollout stays known-safe for the most steps, else the proposal;
   :attr:`CertifiedFilter.n_stuck` counts these steps.

Continuous actions (docs/methods.md §11; the spec's ``input_box``): the proposal ``u_p`` is
approved and executed unchanged when step 2's test passes for ``[s'] = F̄({s}, {u_p})``;
otherwise the passing input nearest to ``u_p`` is searched along the segments to the held
plan's next input, the continuation of a certified cell containing ``s`` and the action
rows nearest to ``u_p`` (:func:`~safe_explore.filters.search.nearest_safe_input`, mode
``reproposed``); failing that, steps 3–4 execute a row of the action table.

**Certified input box** (:meth:`CertifiedFilter.safe_input_box`, continuous actions): an
input box ``[u] ⊆ U`` whose whole image passes step 2's test, found by refinement of input
boxes (:mod:`safe_explore.filters.input_box`): every input in it is approved at that state.

**Invariant** (proved in docs/methods.md §10): after every decision, either the next state
lies in a box of ``C``'s cells or the held plan is valid from the box that contains it and
ends in ``C``. Hence, from a certified start, no fatal transition and no ``stuck`` step ever
happens, for any agent and any proposal format. :meth:`CertifiedFilter.certificate` exports
``C`` for :func:`~safe_explore.filters.certified.certificate.check_certificate`, which
re-verifies it with the model and the map alone.
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from safe_explore.boxes import Box
from safe_explore.filters.base import (
    Decision,
    SafetyFilter,
    validate_reading,
    validate_state,
)
from safe_explore.filters.certified.rebuild import (
    BUILDER,
    RebindState,
    background_jobs,
    build_kernel_set,
    building_in_background,
    check_kernel_blocks,
    empty_kernels,
    model_contains,
    sign_control_grid,
)
from safe_explore.filters.input_box import certified_input_box
from safe_explore.filters.search import first_boxes_of, nearest_rows, nearest_safe_input
from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import locate, multi_index
from safe_explore.graphs.cache import graph_cache_key
from safe_explore.graphs.hypergraph import GraphSettings
from safe_explore.graphs.kernels import (
    Kernel,
    TranslatedKernels,
    TranslationTemplate,
    cells_certified,
)
from safe_explore.graphs.pruning import _box_count
from safe_explore.models.base import BoundingModel
from safe_explore.models.held_input import HeldInputModel, HeldTubeModel
from safe_explore.perception.knowledge_map import KnowledgeMap
from safe_explore.perception.sensor import SensorReading
from safe_explore.spec import SafetySpec, SpecError

#: largest certified grid (cells × actions) built without complaint (~10^8 bytes of look-up
#: matrices per 10^7 hyperedges)
MAX_EDGES = 5e7
#: the same limit when the kernels are built in blocks (``CertifiedConfig.kernel_blocks``,
#: ``kernel_store`` or ``kernel_ray``): the graphs are then never held whole, only the
#: template, the kernels and one block's rows at a time
MAX_EDGES_BLOCKED = 1e9
#: an action's effect on a component counts for the derived cell size when it differs
#: from another action's by more than this fraction of the largest such difference
#: (identified models carry tiny spurious cross-terms in ``B``) …
NEGLIGIBLE_REL = 1e-2
#: … and by more than this fraction of the component's span (at most 1,000 cells an axis)
NEGLIGIBLE_SPAN = 1e-3
#: kernel window radii (cells) tried by default: small kernels certify slow states in
#: narrow free space, large ones faster states in open space
DEFAULT_RADII: tuple[int, ...] = (2, 3, 4, 6, 8, 12)


@dataclass(frozen=True)
class CertifiedConfig:
    """Settings of :class:`CertifiedFilter`.

    ``cell``: grid cell size per state component (state units); None: the map's cell size
    on the perceived components and ``other_cell`` elsewhere. ``other_cell``: cell size of
    the non-perceived components when ``cell`` is None; None: per component, half the
    least change one step of a different action makes to it (from the model at the grid's
    centre; a coarser cell leaves no viable cell when the dynamics do not contract),
    ignoring differences below :data:`NEGLIGIBLE_REL` of the largest or
    :data:`NEGLIGIBLE_SPAN` of the span (an identified model's spurious cross-terms).
    ``other_bounds``: ``(lo_1, hi_1, lo_2, hi_2, …)``, a flat list of one ``(lo, hi)`` pair
    per non-perceived component in state order (``--set certified.other_bounds=-1,1,-1,1``),
    the range the certified grid covers (states outside it are never certified); None: the
    spec's finite state limits. ``radii``: kernel window
    radii (cells, >= 1). ``horizon``: longest backup (steps, >= 0; 0 approves only actions
    whose predicted box lies in ``C``). ``periods``: ``k >= 1``, the control periods a
    certified cell's continuation is held (:mod:`safe_explore.models.held_input`): the
    kernels are computed on the ``k``-period abstraction (every intermediate box in the
    constraint set, the end box in ``C``) and a recovery holds the continuation for ``k``
    periods (docs/certified.md, "Held plans"); ``horizon`` should be ``>= k``.
    ``held_actions``: rows ``(A, m)`` of the action table the held plans and backups use
    (model input units; continuous-action specs only); None: the model's table.
    ``kernel_blocks``: build the kernels **in blocks** (docs/certified.md, "Kernels built in
    blocks"; :func:`~safe_explore.filters.certified.rebuild.build_kernel_set`): an int
    ``n >= 1`` (about ``n`` blocks per graph) or one count ``>= 1`` per state component
    (``--set certified.kernel_blocks=2,2,4,4``); the same kernels bit for bit, with no
    whole graph in memory; 1 (one block, the default): in memory, unless ``kernel_store``
    or ``kernel_ray`` is set. ``kernel_store``: a directory for the graphs' chunk files
    while they are built; None: blocks generated per solve. ``kernel_ray``: block solves as
    Ray tasks (the ``[distributed]`` extra).
    """

    cell: tuple[float, ...] | None = None
    other_cell: float | None = None
    other_bounds: tuple[float, ...] | None = None
    radii: tuple[int, ...] = DEFAULT_RADII
    horizon: int = 5
    periods: int = 1
    held_actions: tuple[tuple[float, ...], ...] | None = None
    kernel_blocks: int | tuple[int, ...] = 1
    kernel_store: str | None = None
    kernel_ray: bool = False

    def __post_init__(self) -> None:
        if self.cell is not None:
            c = tuple(float(x) for x in self.cell)
            if not all(np.isfinite(x) and x > 0 for x in c):
                raise ValueError(f"cell sizes must be positive and finite, got {self.cell!r}")
            object.__setattr__(self, "cell", c)
        if self.other_cell is not None:
            try:
                oc = float(self.other_cell)
            except (TypeError, ValueError):
                raise ValueError(f"other_cell must be a positive number or None, got "
                                 f"{self.other_cell!r}") from None
            if not (np.isfinite(oc) and oc > 0):
                raise ValueError(f"other_cell must be positive and finite, got "
                                 f"{self.other_cell!r}")
            object.__setattr__(self, "other_cell", oc)
        if self.other_bounds is not None:
            try:
                b = tuple(float(x) for x in self.other_bounds)
            except (TypeError, ValueError):
                raise ValueError(f"other_bounds must be a flat list of numbers lo_1, hi_1, "
                                 f"lo_2, hi_2, …, got {self.other_bounds!r}") from None
            pairs = list(zip(b[0::2], b[1::2], strict=False))
            if len(b) % 2 or not all(np.isfinite(lo) and np.isfinite(hi) and lo < hi
                                     for lo, hi in pairs):
                raise ValueError(f"other_bounds must hold finite (lo, hi) pairs with lo < hi "
                                 f"(a flat list lo_1, hi_1, lo_2, hi_2, …), got "
                                 f"{self.other_bounds!r}")
            object.__setattr__(self, "other_bounds", b)

        r = tuple(int(x) for x in self.radii)
        if not r or min(r) < 1:
            raise ValueError(f"radii must be a non-empty list of integers >= 1, got "
                             f"{self.radii!r}")
        object.__setattr__(self, "radii", r)
        if isinstance(self.horizon, bool) or int(self.horizon) != self.horizon \
                or self.horizon < 0:
            raise ValueError(f"horizon must be an integer >= 0, got {self.horizon!r}")
        object.__setattr__(self, "horizon", int(self.horizon))
        if isinstance(self.periods, bool) or int(self.periods) != self.periods \
                or self.periods < 1:
            raise ValueError(f"periods must be an integer >= 1, got {self.periods!r}")
        object.__setattr__(self, "periods", int(self.periods))
        if self.held_actions is not None:
            try:
                rows = np.asarray(self.held_actions, dtype=np.float64)
            except (TypeError, ValueError):
                rows = np.empty(0)
            if rows.ndim != 2 or rows.shape[0] < 1 or not np.isfinite(rows).all():
                raise ValueError(f"held_actions must be a non-empty list of finite input "
                                 f"rows (A, m), got {self.held_actions!r}")
            object.__setattr__(self, "held_actions",
                               tuple(tuple(float(x) for x in r) for r in rows))
        kb: Any = self.kernel_blocks
        if isinstance(kb, str):  # from the command line: "64" or "2,2,4,4"
            try:
                parts = [int(x) for x in kb.split(",") if x.strip()]
            except ValueError:
                raise ValueError(f"kernel_blocks must be a positive integer or one positive "
                                 f"count per state component, got {kb!r}") from None
            kb = parts[0] if len(parts) == 1 and "," not in kb else tuple(parts)
        object.__setattr__(self, "kernel_blocks", check_kernel_blocks(kb))
        if self.kernel_store is not None:
            if isinstance(self.kernel_store, bool) or \
                    not isinstance(self.kernel_store, str | os.PathLike) or not self.kernel_store:
                raise ValueError(f"kernel_store must be a directory path or None, got "
                                 f"{self.kernel_store!r}")
            object.__setattr__(self, "kernel_store", os.fspath(self.kernel_store))
        if not isinstance(self.kernel_ray, bool | np.bool_):
            raise ValueError(f"kernel_ray must be True or False, got {self.kernel_ray!r}")
        object.__setattr__(self, "kernel_ray", bool(self.kernel_ray))

    @property
    def kernel_options(self) -> dict[str, Any]:
        """The keyword arguments of ``build_kernel_set`` for the blocked build (empty: in
        memory: one block, no store, no Ray)."""
        if self.kernel_blocks == 1 and self.kernel_store is None and not self.kernel_ray:
            return {}
        return {"blocks": self.kernel_blocks, "store": self.kernel_store,
                "ray": self.kernel_ray}

    @property
    def bound_pairs(self) -> tuple[tuple[float, float], ...] | None:
        """``other_bounds`` as ``(lo, hi)`` pairs (None when unset)."""
        b = self.other_bounds
        return None if b is None else tuple(zip(b[0::2], b[1::2], strict=True))


def certified_grid(spec: SafetySpec, config: CertifiedConfig) -> Grid:
    """The full-state grid of the certified set: the map's extent on the perceived
    components, ``other_bounds`` elsewhere (state-component order)."""
    mg = spec.require_map_grid("certified")
    n = spec.state_dim
    pd = spec.perceived_dims
    others = [k for k in range(n) if k not in pd]
    if config.other_bounds is not None:
        pairs = config.bound_pairs
        assert pairs is not None  # bound_pairs is None only without other_bounds
        if len(pairs) != len(others):
            raise ValueError(f"certified: other_bounds has {len(pairs)} (lo, hi) pairs, "
                             f"the state of {spec.name!r} has {len(others)} non-perceived "
                             f"components {others}")
        ob = dict(zip(others, pairs, strict=True))
    else:
        lim = spec.state_limits
        ob = {}
        for k in others:
            if not (np.isfinite(lim.lo[k]) and np.isfinite(lim.hi[k])):
                raise ValueError(f"certified: state component {k} of {spec.name!r} has no "
                                 f"finite limits; give CertifiedConfig.other_bounds")
            ob[k] = (float(lim.lo[k]), float(lim.hi[k]))
    if config.cell is not None:
        if len(config.cell) != n:
            raise ValueError(f"certified: cell has {len(config.cell)} sizes, the state has {n}")
        cell = np.asarray(config.cell)
    else:
        if config.other_cell is not None:
            cell = np.full(n, config.other_cell)
        else:
            cell = _derived_cells(spec.model, mg, pd, ob)
        for j, k in enumerate(pd):
            cell[k] = mg.cell_size[j]
    origin = np.empty(n)
    shape = []
    mb = mg.bounds
    n_cells = 1.0
    for k in range(n):
        if k in pd:
            j = pd.index(k)
            lo, hi = mb.lo[j], mb.hi[j]
        else:
            lo, hi = ob[k]
        origin[k] = lo
        shape.append(max(1, int(np.floor((hi - lo) / cell[k] + 1e-9))))
        if k not in pd:  # fit the cells into [lo, hi] exactly (never past the limits)
            c = (hi - lo) / shape[-1]
            while lo + shape[-1] * c > hi:
                c = np.nextafter(c, 0.0)
            cell[k] = c
        n_cells *= shape[-1]
    n_act = spec.n_actions if config.held_actions is None else len(config.held_actions)
    if n_cells * n_act > grid_budget(config):
        raise _budget_error(spec, config, shape, cell, n_cells)
    return Grid(origin, cell, tuple(shape))


def _derived_cells(model: BoundingModel, mg: Grid, pd: tuple[int, ...],
                   ob: dict[int, tuple[float, float]]) -> np.ndarray:
    """Default cell sizes of the non-perceived components (see :class:`CertifiedConfig`)."""
    n = model.state_dim
    s0 = np.empty(n)
    mb = mg.bounds
    for k in range(n):
        s0[k] = 0.5 * (mb.lo[pd.index(k)] + mb.hi[pd.index(k)]) if k in pd else \
            0.5 * (ob[k][0] + ob[k][1])
    na = model.n_actions
    lo, hi = model.step_arrays(np.tile(s0, (na, 1)), np.tile(s0, (na, 1)),
                               np.arange(na, dtype=np.int64))
    mid = 0.5 * (lo + hi)
    cell = np.empty(n)
    for k in range(n):
        if k in pd:
            cell[k] = np.nan
            continue
        diffs = np.abs(mid[:, None, k] - mid[None, :, k])
        span = ob[k][1] - ob[k][0]
        floor = max(NEGLIGIBLE_REL * float(diffs.max()), NEGLIGIBLE_SPAN * span,
                    1e-12 * max(1.0, float(np.abs(mid[:, k]).max())))
        nz = diffs[diffs > floor]
        cell[k] = 0.5 * float(nz.min()) if nz.size else span / 20.0
    return cell


def grid_budget(config: CertifiedConfig) -> float:
    """The largest grid (cells × actions) ``config`` builds: :data:`MAX_EDGES` in memory,
    :data:`MAX_EDGES_BLOCKED` when its kernels are built in blocks."""
    return MAX_EDGES_BLOCKED if config.kernel_options else MAX_EDGES


def _budget_error(spec: SafetySpec, config: CertifiedConfig, shape: list[int],
                  cell: np.ndarray, n_cells: float) -> ValueError:
    """The named error of a grid past its budget (:func:`grid_budget`): which component
    has the most cells, which setting sizes it, and an ``other_cell`` that fits."""
    budget = grid_budget(config)
    pd = spec.perceived_dims
    others = [k for k in range(len(shape)) if k not in pd]
    rows = ", ".join(f"x[{k}]: {shape[k]} cells of {cell[k]:.3g}" for k in range(len(shape)))
    k_big = max(range(len(shape)), key=lambda k: shape[k])
    free = budget / spec.n_actions
    for k in pd:
        free /= shape[k]
    hint = ""
    if others and free >= 1.0:
        per_axis = free ** (1.0 / len(others))
        widest = max(float(cell[k]) * shape[k] for k in others)
        hint = (f"; CertifiedConfig(other_cell={widest / max(1.0, np.floor(per_axis)):.3g}) "
                f"(--set certified.other_cell=…) fits the budget")
    if k_big in pd:
        setting = "the map grid's cell size (SafetySpec.map_grid) or CertifiedConfig.cell"
    elif config.cell is not None:
        setting = "CertifiedConfig.cell"
    elif config.other_cell is not None:
        setting = "CertifiedConfig.other_cell"
    else:
        setting = ("CertifiedConfig.other_cell (derived from the model: half the least "
                   "change one step of a different action makes to it)")
    return ValueError(
        f"certified: the grid {tuple(shape)} has {n_cells:.3g} cells × {spec.n_actions} "
        f"actions, more than {budget:.0e} hyperedges ({rows}); x[{k_big}] has the most "
        f"cells: set {setting} coarser, or narrow CertifiedConfig.other_bounds{hint}"
        + ("" if config.kernel_options else
           f"; kernels built in blocks (CertifiedConfig.kernel_blocks, "
           f"--set certified.kernel_blocks=64) allow {MAX_EDGES_BLOCKED:.0e}"))


@nb.njit(cache=True)
def _certified_tubes(lo, hi, lim_lo, lim_hi, pd, morigin, mcell, mshape, sat, sstr, gorigin,
                     gcell, gshape, pdims, odims, ostr, starts, offs, acts, frees, fshape, fstr,
                     stop_first, out_len, out_safe, tol):
    """For tubes ``lo, hi`` ``(C, L, n)``: ``out_len[c]`` = the first step ``j + 1`` whose box
    lies in the certified set with every earlier box safe (0: none; -1: not scanned after a
    valid candidate with ``stop_first``; ``tol``: ``grid.INDEX_TOL``, passed in since Numba
    freezes a global into the cached code); ``out_safe[c]``: box 0 is safe (inside the limits
    and known-safe in the map). A box in the certified set counts as safe."""
    n_c, horizon, n = lo.shape
    d = pd.shape[0]
    i0 = np.empty(d, np.int64)
    i1 = np.empty(d, np.int64)
    g0 = np.empty(n, np.int64)
    g1 = np.empty(n, np.int64)
    found = False
    for c in range(n_c):
        out_len[c] = -1 if found else 0
        out_safe[c] = False
        if found:
            continue
        for j in range(horizon):
            # in the certified set? (implies safe: certified cells are known-free, in limits)
            for k in range(n):
                g0[k] = math.ceil((lo[c, j, k] - gorigin[k]) / gcell[k] - 1.0 - tol)
                g1[k] = math.floor((hi[c, j, k] - gorigin[k]) / gcell[k] + tol)
            if cells_certified(g0, g1, gshape, pdims, odims, ostr, starts, offs, acts, frees,
                               fshape, fstr):
                if j == 0:
                    out_safe[c] = True
                out_len[c] = j + 1
                break
            ok = True
            for k in range(n):
                if lo[c, j, k] < lim_lo[k] or hi[c, j, k] > lim_hi[k]:
                    ok = False
            if ok:
                for k in range(d):
                    a = math.ceil((lo[c, j, pd[k]] - morigin[k]) / mcell[k] - 1.0 - tol)
                    b = math.floor((hi[c, j, pd[k]] - morigin[k]) / mcell[k] + tol)
                    if a < 0 or b >= mshape[k]:
                        ok = False
                    i0[k] = a
                    i1[k] = b
            if ok:
                ok = _box_count(sat, sstr, i0, i1, d) == 0
            if not ok:
                break
            if j == 0:
                out_safe[c] = True
        if stop_first and out_len[c] > 0:
            found = True


@nb.njit(cache=True)
def _free_boxes(sat, sstr, i0, i1, valid, out):
    """``out[p]``: box ``p`` (inclusive map index ranges ``i0[p]..i1[p]``) is valid and
    holds no not-free map cell (padded summed-area table ``sat``, flat, strides ``sstr``)."""
    n, d = i0.shape
    for p in range(n):
        out[p] = valid[p] and _box_count(sat, sstr, i0[p], i1[p], d) == 0


#: steps the ``stuck`` fallback looks ahead at least (:meth:`CertifiedFilter._evasive`)
EVASION_STEPS = 10
#: relative widening (at least absolute, state units) of an input box's image before it is
#: tested (:meth:`CertifiedFilter.safe_input_box`): covers the float rounding by which a
#: point input's own image may differ from the box image's (~1e-16 relative), 10^6 times
INPUT_BOX_MARGIN = 1e-9
#: growth factor of the ladder of models the filter re-binds to after a model update
#: (:func:`kernel_model`): an inflated model is rounded up to the next rung, so a run of
#: detected escapes rebuilds the kernels once per rung, not once per escape
REBIND_LADDER = 1.25
#: the ladder's first rung, as a fraction of the declared ``[c]`` width of the component
REBIND_UNIT_FRACTION = 0.125
#: the ladder's first rung per component where the declared bound has no width (model units)
REBIND_UNIT = 1e-6


def _round_up_growth(g: np.ndarray, unit: np.ndarray, factor: float) -> np.ndarray:
    """Per component, ``g`` (≥ 0) rounded up to ``unit · factor^k`` (integer ``k ≥ 0``);
    0 stays 0. The result is ≥ ``g`` componentwise."""
    g = np.asarray(g, dtype=np.float64)
    out = np.zeros_like(g)
    pos = g > 0
    if np.any(pos):
        k = np.ceil(np.log(np.maximum(g[pos] / unit[pos], 1.0)) / math.log(factor))
        r = unit[pos] * factor ** k
        out[pos] = np.where(r >= g[pos], r, r * factor)
    return out


def _round_down_growth(g: np.ndarray, unit: np.ndarray, factor: float) -> np.ndarray:
    """Per component, the largest ``unit · factor^k`` (integer ``k ≥ 0``) not above ``g``
    (≥ 0), or 0 where ``g < unit``. The result is ≤ ``g`` componentwise."""
    g = np.asarray(g, dtype=np.float64)
    out = np.zeros_like(g)
    pos = g >= unit
    if np.any(pos):
        k = np.floor(np.log(g[pos] / unit[pos]) / math.log(factor))
        r = unit[pos] * factor ** np.maximum(k, 0.0)
        r = np.where(r <= g[pos], r, r / factor)
        out[pos] = np.where(r >= unit[pos], r, 0.0)
    return out


def _lattice_outward(lo: np.ndarray, hi: np.ndarray, d_lo: np.ndarray, d_hi: np.ndarray,
                     unit: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """``[lo, hi]`` rounded outward, per entry, to the lattice ``{d ± unit · factor^k} ∪
    {d}`` around each declared end ``d`` (``d_lo`` for the lower end, ``d_hi`` for the
    upper): an end beyond the declared one is moved out to the next point, one inside it
    (a shifted interval) out to the point below (above) it. The result contains ``[lo,
    hi]``; nearby intervals share it."""
    glo = d_lo - lo  # > 0: the lower end lies below the declared one
    out_lo = np.where(glo > 0, d_lo - _round_up_growth(np.maximum(glo, 0.0), unit, factor),
                      d_lo + _round_down_growth(np.maximum(-glo, 0.0), unit, factor))
    ghi = hi - d_hi
    out_hi = np.where(ghi > 0, d_hi + _round_up_growth(np.maximum(ghi, 0.0), unit, factor),
                      d_hi - _round_down_growth(np.maximum(-ghi, 0.0), unit, factor))
    # a rounding-level miss of the subtraction: the model's own end (containment first)
    return np.minimum(out_lo, lo), np.maximum(out_hi, hi)


def kernel_model(model: BoundingModel, declared: BoundingModel,
                 factor: float = REBIND_LADDER) -> BoundingModel:
    """The model the certified filter builds its kernels for when asked to use ``model``.

    When ``model`` is a :class:`~safe_explore.models.linear.LinearIntervalModel` with
    ``declared``'s ``[A]``, actions and ``dt`` (as the run-time monitor makes them: an
    inflated ``[c]``, or a re-identified one, whose ``[c]`` may be shifted and whose ``[B]``
    may be re-fitted), each end of the model's own ``[c]`` and ``[B]`` is rounded outward
    to a lattice about the declared end (:func:`_lattice_outward`: the declared end ±
    ``unit · factor^k``, ``unit`` = :data:`REBIND_UNIT_FRACTION` × the declared width of
    the entry, or :data:`REBIND_UNIT` where it has none). The result contains ``model``
    (every box it predicts contains ``model``'s: its ``[B]`` and ``[c]`` contain
    ``model``'s), so it is a sound model wherever ``model`` is; it is not hulled with the
    declared bounds (a shifted ``[c]`` stays shifted, so the kernels are not emptied); and
    nearby updates land on the same lattice point, whose kernels are built once per
    process. An :class:`~safe_explore.models.monitor.InflatedModel` of ``declared`` has
    its pads rounded up on the same ladder. Any other model is returned as it is."""
    from safe_explore.models.linear import LinearIntervalModel
    from safe_explore.models.monitor import InflatedModel

    if model is declared:
        return model
    if (isinstance(model, LinearIntervalModel) and isinstance(declared, LinearIntervalModel)
            and model.dt == declared.dt and model.B_lo.shape == declared.B_lo.shape
            and all(np.array_equal(getattr(model, k), getattr(declared, k))
                    for k in ("A_lo", "A_hi", "actions"))):
        unit = np.maximum(REBIND_UNIT_FRACTION * (declared.c_hi - declared.c_lo), REBIND_UNIT)
        c_lo, c_hi = _lattice_outward(model.c_lo, model.c_hi, declared.c_lo, declared.c_hi,
                                      unit, factor)
        ub = np.maximum(REBIND_UNIT_FRACTION * (declared.B_hi - declared.B_lo), REBIND_UNIT)
        B_lo, B_hi = _lattice_outward(model.B_lo, model.B_hi, declared.B_lo, declared.B_hi,
                                      ub, factor)
        if all(np.array_equal(a, b) for a, b in ((c_lo, declared.c_lo), (c_hi, declared.c_hi),
                                                 (B_lo, declared.B_lo), (B_hi, declared.B_hi))):
            return declared
        return LinearIntervalModel(declared.A_lo, declared.A_hi, B_lo, B_hi, c_lo, c_hi,
                                   declared.actions, declared.dt)
    if isinstance(model, InflatedModel) and model.base is declared:
        unit = np.full(model.pad_lo.shape, REBIND_UNIT)
        pad_lo = _round_up_growth(np.maximum(model.pad_lo, 0.0), unit, factor)
        pad_hi = _round_up_growth(np.maximum(model.pad_hi, 0.0), unit, factor)
        return InflatedModel(declared, np.maximum(pad_lo, model.pad_lo),
                             np.maximum(pad_hi, model.pad_hi))
    return model


#: how many (model, grid) kernel sets a process keeps (least recently used dropped first):
#: a run that re-binds through many inflated models does not grow without bound
KERNEL_MEMO_SIZE = 8
#: (graph key, perceived dims, radii) -> (template, kernels), shared by filters of a
#: process, most recently used last
_KERNEL_MEMO: OrderedDict[tuple, tuple[TranslationTemplate, list[Kernel]]] = OrderedDict()


def certified_kernels(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int],
                      radii: Sequence[int], options: dict[str, Any] | None = None
                      ) -> TranslatedKernels:
    """A fresh :class:`TranslatedKernels` (no free space yet) for ``model`` over ``grid``.

    The graph, template and kernels depend on the model and grid only; they are built once
    per process (seconds for 10^6 cells) and shared; the process keeps the
    :data:`KERNEL_MEMO_SIZE` most recently used sets. Inside
    :func:`~safe_explore.filters.certified.rebuild.building_in_background` a set not in
    the memo is queued on the background builder instead (``(key, future)`` appended to
    the block's job list) and an empty set (``C = ∅``) returned meanwhile. ``options``:
    ``build_kernel_set``'s blocked-build arguments (:attr:`CertifiedConfig.kernel_options`;
    the same kernels, so the memo key ignores them)."""
    opts = dict(options or {})
    key = (graph_cache_key(model, grid, GraphSettings()), tuple(perceived_dims),
           tuple(sorted(set(radii))))
    if key not in _KERNEL_MEMO:
        jobs = background_jobs()
        if jobs is not None:
            jobs.append((key, BUILDER.submit(model, grid, perceived_dims, radii, opts)))
            return empty_kernels(grid, perceived_dims, radii, model.n_actions,
                                 dict(model.describe()))
        memoise_kernels(key, *build_kernel_set(model, grid, perceived_dims, radii, **opts))
    _KERNEL_MEMO.move_to_end(key)
    template, kernels = _KERNEL_MEMO[key]
    proto = _PROTO_MEMO.get(key)
    if proto is None or proto.template is not template or proto.radii != key[2]:
        proto = TranslatedKernels(template, radii, kernels)
        _PROTO_MEMO[key] = proto
        for k in [k for k in _PROTO_MEMO if k not in _KERNEL_MEMO]:
            del _PROTO_MEMO[k]
    return _fresh_kernels(proto)


#: memo key -> a :class:`TranslatedKernels` of the memo's set (its concatenated CSR
#: arrays, shared read-only by the filters; each gets its own free centres)
_PROTO_MEMO: dict[tuple, TranslatedKernels] = {}


def _fresh_kernels(proto: TranslatedKernels) -> TranslatedKernels:
    """A :class:`TranslatedKernels` sharing ``proto``'s kernels and CSR arrays (never
    written after construction) with its own, empty, free positions and centres (what
    ``set_free_positions`` writes): binding a memoised set costs no concatenation."""
    tk = copy.copy(proto)
    tk.free_position = np.zeros_like(proto.free_position)
    tk.frees = np.zeros_like(proto.frees)
    return tk


def memoise_kernels(key: tuple, template: TranslationTemplate, kernels: list[Kernel]) -> None:
    """Keep a built kernel set under its memo key (the least recently used beyond
    :data:`KERNEL_MEMO_SIZE` is dropped)."""
    _KERNEL_MEMO[key] = (template, list(kernels))
    _KERNEL_MEMO.move_to_end(key)
    while len(_KERNEL_MEMO) > KERNEL_MEMO_SIZE:
        _KERNEL_MEMO.popitem(last=False)


def _same_bounds(a: BoundingModel, b: BoundingModel) -> bool:
    """``a`` and ``b`` are the same lattice point (equal ``[B]`` and ``[c]``, or equal
    pads)."""
    keys = ("B_lo", "B_hi", "c_lo", "c_hi") if hasattr(a, "c_lo") else ("pad_lo", "pad_hi")
    return all(hasattr(b, k) and np.array_equal(getattr(a, k), getattr(b, k)) for k in keys)


def lattice_hull(a: BoundingModel, b: BoundingModel,
                 declared: BoundingModel) -> BoundingModel | None:
    """The smallest model containing both ``a`` and ``b`` when both are updated
    :class:`~safe_explore.models.linear.LinearIntervalModel` s of ``declared``'s form (its
    ``[A]``, actions, ``dt``; neither the declared model itself): entrywise the outer ends
    of their ``[B]`` and ``[c]`` (on :func:`kernel_model`'s lattice when both are); ``a``
    itself when it contains ``b``. None otherwise."""
    from safe_explore.models.linear import LinearIntervalModel

    if a is declared or b is declared or not all(
            isinstance(m, LinearIntervalModel) for m in (a, b, declared)):
        return None
    assert isinstance(a, LinearIntervalModel) and isinstance(b, LinearIntervalModel)
    assert isinstance(declared, LinearIntervalModel)
    for m in (a, b):
        if (m.dt != declared.dt or m.B_lo.shape != declared.B_lo.shape
                or not all(np.array_equal(getattr(m, k), getattr(declared, k))
                           for k in ("A_lo", "A_hi", "actions"))):
            return None
    if model_contains(a, b):
        return a
    return LinearIntervalModel(declared.A_lo, declared.A_hi, np.minimum(a.B_lo, b.B_lo),
                               np.maximum(a.B_hi, b.B_hi), np.minimum(a.c_lo, b.c_lo),
                               np.maximum(a.c_hi, b.c_hi), declared.actions, declared.dt)


def sign_controlled_grid(model: BoundingModel, grid: Grid, perceived_dims: Sequence[int]
                         ) -> bool:
    """Whether ``model`` passes :func:`~safe_explore.filters.certified.rebuild.sign_control_grid`'s
    sign test on every non-perceived axis of ``grid`` that holds 0 inside (a kernel can
    have cells there)."""
    from safe_explore.filters.certified.rebuild import _sign_controlled

    pd = {int(k) for k in perceived_dims}
    lo, hi = grid.bounds.lo, grid.bounds.hi
    centre = 0.5 * (lo + hi)
    others = [k for k in range(grid.ndim) if k not in pd]
    for k in others:
        if lo[k] <= 0.0 <= hi[k]:
            centre[k] = 0.0
    return all(_sign_controlled(model, centre, k, float(grid.cell_size[k]))
               for k in others if lo[k] < 0.0 < hi[k])


class CertifiedFilter(SafetyFilter):
    """Certified filter (module docstring) built from a task's spec.

    Args:
        spec: the task's :class:`SafetySpec` (needs a map grid, perceived dims, a sensor
            radius; the observation must be the model's state).
        config: :class:`CertifiedConfig` (default: the spec's ``"certified"`` preset).
        seed: unused (the filter draws nothing at random); accepted like the other filters.

    Attributes:
        n_stuck: ``stuck`` decisions so far (0 from a certified start).
        grow_ms: wall time (ms) of every growth of ``C`` (one per map change).
        certified_start: whether the episode's first state was in ``C``.
    """

    name = "certified"
    supports_continuous = True
    #: action rows tried as search targets besides the plan's and the witness's
    N_ROW_TARGETS = 3
    #: tests of input boxes :meth:`safe_input_box` spends before growing the box it found
    INPUT_BOX_TESTS = 64

    def __init__(self, spec: SafetySpec, config: CertifiedConfig | None = None,
                 seed: int | None = None) -> None:
        cfg = self.settings_from(spec, config, CertifiedConfig)
        spec.require_state_observation(self.name)
        map_grid = spec.require_map_grid(self.name)
        super().__init__(spec.n_actions, spec.state_dim, spec.input_box)
        self.spec = spec
        self.config = cfg
        self.map = KnowledgeMap(map_grid)
        self._pd = np.asarray(spec.perceived_dims, dtype=np.int64)
        self.grid = certified_grid(spec, cfg)
        #: the task's declared model (the base of :func:`kernel_model`'s ladder)
        self.declared_model = spec.model
        self._bind(spec.model)
        self._reading: SensorReading | None = None
        self._started = False
        self._map_version = -1
        self.plan = np.empty(0, dtype=np.int64)
        self.n_stuck = 0
        self.grow_ms: list[float] = []
        self.certified_start = False
        self.start_state: np.ndarray | None = None
        self.last_risk = False
        if self.background_rebuild:  # the worker's start-up is not part of the first wait
            BUILDER.start()

    def _bind(self, model: BoundingModel) -> None:
        """Build ``C``'s kernels for ``model`` and check the grid against the limits."""
        spec, grid = self.spec, self.grid
        lim = spec.state_limits
        gb = grid.bounds
        others = [k for k in range(spec.state_dim) if k not in spec.perceived_dims]
        for k in others:
            if gb.lo[k] < lim.lo[k] or gb.hi[k] > lim.hi[k]:
                raise SpecError(f"certified: the grid covers component {k} over "
                                f"[{gb.lo[k]}, {gb.hi[k]}], outside the state limits "
                                f"[{lim.lo[k]}, {lim.hi[k]}] of {spec.name!r}")
        cfg = self.config
        if cfg.held_actions is not None:
            if spec.input_box is None:
                raise SpecError(f"certified: held_actions needs continuous actions; "
                                f"{spec.name!r} has a finite action set")
            model = HeldInputModel(model, 1, cfg.held_actions)
        self.model = model
        #: the model the kernels are built on: ``model`` itself (one period), or the
        #: ``k``-period tube abstraction (``CertifiedConfig.periods``)
        self.kernel_model: BoundingModel = model
        if cfg.periods > 1 or cfg.held_actions is not None:
            self.kernel_model = HeldTubeModel(HeldInputModel(model, cfg.periods),
                                              spec.perceived_dims, lim.lo, lim.hi)
        self.kernels = certified_kernels(self.kernel_model, grid, spec.perceived_dims,
                                         cfg.radii, cfg.kernel_options)
        pshape = self.kernels.template.pshape
        pidx = np.indices(pshape).reshape(len(pshape), -1).T
        h = grid.cell_size[self._pd]
        o = grid.origin[self._pd]
        self._pos_lo = o + pidx * h
        self._pos_hi = o + (pidx + 1) * h
        inside = np.all((self._pos_lo >= lim.lo[self._pd]) & (self._pos_hi <= lim.hi[self._pd]),
                        axis=1)
        self._pos_inside = inside
        self._mshape = np.asarray(self.map.grid.shape, dtype=np.int64)
        # the map cells each position cell touches (fixed per grid): free when all are FREE
        m0, m1 = self.map.grid.touching(self._pos_lo, self._pos_hi)
        in_map = np.all((m0 >= 0) & (m1 < self._mshape), axis=1)
        self._pos_m0 = np.clip(m0, 0, self._mshape - 1)
        self._pos_m1 = np.clip(m1, 0, self._mshape - 1)
        self._pos_valid = inside & in_map
        L = max(self.config.horizon, 1)
        self._constant = np.repeat(np.arange(model.n_actions, dtype=np.int64)[:, None], L,
                                   axis=1)
        self._map_version = -1

    @property
    def knowledge(self) -> KnowledgeMap:
        return self.map

    # --- episode and events ---------------------------------------------------------------
    def reset(self, state: np.ndarray) -> None:
        """New episode: empty map (hence ``C = ∅`` until the first reading), no plan."""
        s = validate_state(state, self.state_dim)
        self.map.reset()
        self.kernels.set_free_positions(np.zeros_like(self._pos_inside))
        self._map_version = self.map.version
        self.plan = np.empty(0, dtype=np.int64)
        self._reading = None
        self._started = True
        self._first = True
        self.start_state = s.copy()
        self.certified_start = False

    def observe(self, reading: SensorReading) -> None:
        """The sensor's reading at the current state (used by the next :meth:`decide`)."""
        self._reading = validate_reading(reading, self.map.grid.shape)

    #: queue cold kernel builds after a model update on the background builder (the
    #: filter holds ``C = ∅`` until the build arrives) instead of building on the decision
    #: path (:mod:`~safe_explore.filters.certified.rebuild`). The decisions then depend on
    #: when a build arrives (wall time): False builds inline, reproducibly
    background_rebuild = True
    #: request the kernels for the smallest lattice model containing both the update and
    #: the model of the kernels in use (or awaited) when that passes the sign test
    #: (:func:`lattice_hull`): the requests grow monotonically, so later re-fits are
    #: contained (``kept``, no build) and the worker warm-starts each build from the
    #: previous one; a hull whose kernels come back empty turns this off for the filter's
    #: life and the update's own lattice point is requested
    hull_updates = True

    def update_model(self, model: BoundingModel) -> None:
        """Use ``model`` from now on (issue 28; :mod:`~safe_explore.filters.certified.rebuild`).

        The kernels in use are kept when the model they were built for contains ``model``
        (and ``C`` can hold cells); otherwise the filter binds to :func:`kernel_model` of
        it (``model`` or a model containing it on the re-binding ladder) on
        :func:`~safe_explore.filters.certified.rebuild.sign_control_grid` (finer velocity
        cells where the configured ones leave no viable cell): an earlier background build
        whose model contains ``model`` is re-used, a memoised set bound at once, and a set
        not yet built queued on the background builder with ``C = ∅`` until it (or an
        earlier request whose model contains the latest update) arrives
        (``background_rebuild``; False builds inline). A re-bind drops the held
        plan: the guarantee restarts from the state (``stuck`` if it is not in the new
        ``C``). :meth:`binding` says which."""
        t0 = time.perf_counter()
        r = self._rebind_state()
        r.latest = model
        if model is r.bound:
            return
        if model_contains(r.bound, model) and r.pending is None and self._holds_cells():
            r.record("kept", t0)  # a kernel of a wider model is one of this model
            return
        for key, b, g in reversed(r.built):  # an arrived build that contains it
            if key in _KERNEL_MEMO and model_contains(b, model):
                r.pending = None
                self._rebind_to(b, g)
                r.record("reused", t0)
                return
        bound = kernel_model(model, self.declared_model)
        grid = sign_control_grid(bound, r.grid0, self.spec.perceived_dims, self.n_actions,
                                 grid_budget(self.config))
        hulled = False
        if self.hull_updates and not r.hull_failed:  # slack: contain the models before
            head = r.pending[2] if r.pending is not None else r.bound
            h = lattice_hull(head, bound, self.declared_model)
            if h is not None:
                hg = sign_control_grid(h, r.grid0, self.spec.perceived_dims,
                                       self.n_actions, grid_budget(self.config))
                if sign_controlled_grid(h, hg, self.spec.perceived_dims):
                    bound, grid, hulled = h, hg, True
        if (r.pending is not None and model_contains(r.pending[2], model)
                and bound is not self.declared_model):
            return  # the build awaited contains it: keep waiting for that one
        if (grid.shape == self.grid.shape and r.pending is None
                and isinstance(r.bound, type(bound))
                and _same_bounds(bound, r.bound)):
            return  # the same rung as now
        jobs: list = []
        with building_in_background(jobs if self.background_rebuild else None):
            self._rebind_to(bound, grid)
        r.pending = (*jobs[-1], bound, grid) if jobs else None
        r.jobs += [(key, fut, bound, grid) for key, fut in jobs]
        if hulled:
            r.hulled.update(key for key, _ in jobs)
            if not jobs and not self._holds_cells():  # bound at once and empty
                r.hull_failed = True  # the hull left no cell: the update's own point
                self.update_model(model)
        r.record("pending" if jobs else "cached-or-built", t0)

    def _rebind_state(self) -> RebindState:
        if getattr(self, "_rebind", None) is None:
            self._rebind = RebindState(self.grid, self.spec.model, self.spec.model)
        return self._rebind

    def _rebind_to(self, bound: BoundingModel, grid: Grid) -> None:
        """Bind ``C``'s kernels for ``bound`` over ``grid`` (the held plan is dropped)."""
        self.spec = self.spec.with_model(bound)
        self.grid = grid
        self._bind(bound)
        self._rebind_state().bound = bound
        self.plan = np.empty(0, dtype=np.int64)
        self._grow()

    def _holds_cells(self) -> bool:
        """Whether some kernel in use has a cell (``C`` can be non-empty)."""
        return any(k.offsets.shape[0] > 0 for k in self.kernels.kernels)

    def handle_info(self, info: Any) -> None:
        """Bind a background build that has arrived, then the step's events."""
        self._poll_rebuild()
        super().handle_info(info)

    def _poll_rebuild(self) -> None:
        """Memoise the background builds that have arrived; bind the one awaited, or an
        earlier one whose model contains the latest update (or build inline if the
        builder failed)."""
        r = getattr(self, "_rebind", None)
        if r is None or not r.jobs:
            return
        for job in [j for j in r.jobs if j[1].done()]:
            r.jobs.remove(job)
            key, fut, bound, grid = job
            if fut.cancelled():  # replaced by a later request (latest wins)
                continue
            ok = fut.exception() is None
            if ok:
                template, kernels, ms, warm, proto = fut.result()
                r.n_warm += int(warm)
                memoise_kernels(key, template, kernels)
                _PROTO_MEMO[key] = proto  # the worker built its concatenated arrays
                r.build_ms.append(ms)
                if any(k.offsets.shape[0] > 0 for k in kernels):
                    r.built = [*r.built[-(KERNEL_MEMO_SIZE - 1):], (key, bound, grid)]
            awaited = r.pending is not None and r.pending[1] is fut
            if r.pending is not None and (awaited or (ok and model_contains(bound,
                                                                            r.latest))):
                t0 = time.perf_counter()
                r.pending = None
                self._rebind_to(bound, grid)  # from the memo (inline if the build failed)
                r.record("background" if ok else "built", t0)
                if key in r.hulled and not self._holds_cells():
                    r.hull_failed = True  # the hull left no cell: the update's own point
                    self.update_model(r.latest)

    def binding(self) -> dict[str, Any]:
        """What ``C``'s kernels stand on (JSON-ready; the wrapper's ``info["model"]
        ["filter"]``, :meth:`RebindState.status
        <safe_explore.filters.certified.rebuild.RebindState.status>`): before any update,
        the declared model's kernels."""
        r = self._rebind_state()
        return r.status(r.bound is self.declared_model, self.grid)

    def _grow(self) -> None:
        if self.map.version == self._map_version:
            return
        t0 = time.perf_counter()
        sat, sstr = self.map.flat_summed_area()
        free = np.empty(self._pos_valid.size, dtype=np.bool_)
        _free_boxes(sat, sstr, self._pos_m0, self._pos_m1, self._pos_valid, free)
        self.kernels.set_free_positions(free)
        self._map_version = self.map.version
        self.grow_ms.append((time.perf_counter() - t0) * 1e3)

    # --- queries --------------------------------------------------------------------------
    def box_in_set(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Whether the box ``[lo, hi]`` ``(n,)`` lies inside ``C`` (every grid cell it
        touches is certified)."""
        i0, i1 = self.grid.touching(lo, hi)
        return self.kernels.contains_cells(i0, i1)

    def state_witness(self, state: np.ndarray) -> int:
        """Continuation action of a certified cell containing ``state``, or -1."""
        for c in locate(self.grid, state):
            _, _, a = self.kernels.witness(multi_index(self.grid, np.asarray([c]))[0])
            if a >= 0:
                return a
        return -1

    def _safe(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Known-safe and inside the state limits, for boxes ``(N, n)``."""
        lim = self.spec.state_limits
        inside = np.all((lo >= lim.lo) & (hi <= lim.hi), axis=-1)
        return inside & self.map.known_safe(lo[:, self._pd], hi[:, self._pd])

    def tubes(self, lo: np.ndarray, hi: np.ndarray, stop_first: bool = True
              ) -> tuple[np.ndarray, np.ndarray]:
        """Fused check of predicted tubes ``lo, hi`` ``(C, L, n)``: ``(length, safe0)``,
        the first step whose box lies in ``C`` with all earlier boxes safe (0: none; -1:
        not scanned after the first valid tube with ``stop_first``) and whether box 0 is
        safe."""
        c = lo.shape[0]
        out_len = np.empty(c, dtype=np.int64)
        out_safe = np.empty(c, dtype=np.bool_)
        sat, sstr = self.map.flat_summed_area()
        mg, lim, g = self.map.grid, self.spec.state_limits, self.grid
        _certified_tubes(lo, hi, lim.lo, lim.hi, self._pd, mg.origin, mg.cell_size,
                         self._mshape, sat, sstr, g.origin, g.cell_size,
                         *self.kernels.query_args(), stop_first, out_len, out_safe, INDEX_TOL)
        return out_len, out_safe

    def _backup(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray | None:
        """Shortest valid backup from ``[lo1, hi1]`` (module docstring), or None: the held
        plan's tail first, then every constant action."""
        L = self.config.horizon
        if L == 0:
            return None
        seqs = self._constant
        if self.plan.size >= 2:
            tail = self.plan[1:]
            row = np.concatenate([tail, np.full(max(0, L - tail.size), tail[-1])])[:L]
            seqs = np.concatenate([row[None].astype(np.int64), seqs])
        c, n = seqs.shape[0], self.state_dim
        lo, hi = self.model.rollout_arrays(np.broadcast_to(lo1, (c, n)),
                                           np.broadcast_to(hi1, (c, n)), seqs)
        length, _ = self.tubes(lo, hi, stop_first=True)
        hit = np.flatnonzero(length > 0)
        if hit.size == 0:
            return None
        return seqs[hit[0], : length[hit[0]]].copy()

    # --- action masks (probe snapshots) -----------------------------------------------------
    def _snapshot(self):
        """What :meth:`decide` changes besides the map and ``C`` (which only gain the pending
        reading, as the real decision does): the plan, flags, counters, the reading."""
        return (self.plan, self._first, self.certified_start, self.n_stuck, self._reading,
                self.last_risk)

    def _restore(self, snap) -> None:
        (self.plan, self._first, self.certified_start, self.n_stuck, self._reading,
         self.last_risk) = snap

    # --- decision -------------------------------------------------------------------------
    def decide(self, state, proposal) -> tuple[Any, Decision]:
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        u_p, ranking = self._parse_proposal(proposal)
        self._u_prop = u_p
        self._take_reading(s, "decide")
        if u_p is not None:
            found = self._decide_input(s, u_p, t0)
            if found is not None:
                return found
        else:
            found = self._decide_ranking(s, ranking, t0)
            if found is not None:
                return found
        if self.plan.size:
            a = int(self.plan[0])
            self.plan = self.plan[1:]
            return self._record(ranking[0], a, "backup", ranking.size, t0)
        a = self.state_witness(s)
        if a >= 0:  # the cell's continuation, held for its k periods
            self.plan = np.full(self.config.periods - 1, a, dtype=np.int64)
            return self._record(ranking[0], a, "recovery", ranking.size, t0)
        self.n_stuck += 1
        if u_p is not None:  # best effort: the action whose rollout stays safe longest
            ranking = np.asarray(nearest_rows(self.model.actions, u_p, 1), dtype=np.int64)
        return self._record(ranking[0], self._evasive(s, ranking), "stuck", ranking.size, t0)

    def _take_reading(self, s: np.ndarray, caller: str) -> None:
        """Step 1 at ``s``: record the pending reading, grow ``C``; at an episode's first
        state, whether it is certified (``caller``: the method, for the errors)."""
        if not self._started:
            raise RuntimeError(f"CertifiedFilter.{caller}() called before reset()")
        if self._reading is not None:
            self.map.update(self._reading)
            self.last_risk = self._reading.risk_perceived
            self._reading = None
        elif self._first:
            raise RuntimeError(f"CertifiedFilter.{caller}() needs the sensor reading at the "
                               f"episode's first state: call observe(reading) first (the "
                               f"wrapper does, from info['sensor_reading'])")
        self._grow()
        if self._first:
            self._first = False
            self.certified_start = self.state_witness(s) >= 0

    def _decide_ranking(self, s: np.ndarray, ranking: np.ndarray, t0: float):
        """Step 2 for a ranking: the first approved action's decision, or None."""
        n = self.state_dim
        lo1, hi1 = self.model.step_arrays(np.broadcast_to(s, (ranking.size, n)),
                                          np.broadcast_to(s, (ranking.size, n)), ranking)
        in_set, safe = self.tubes(lo1[:, None], hi1[:, None], stop_first=False)
        for i, a in enumerate(ranking):
            plan: np.ndarray | None
            if in_set[i] > 0:
                plan = np.empty(0, dtype=np.int64)
            elif safe[i]:
                plan = self._backup(lo1[i], hi1[i])
                if plan is None:
                    continue
            else:
                continue
            self.plan = plan
            mode = "approved" if i == 0 else "reproposed"
            return self._record(ranking[0], int(a), mode, i + 1, t0)
        return None

    def _screen(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray:
        """Batched necessary condition of :meth:`_input_test`: boxes ``(K, n)`` inside ``C``
        or known-safe inside the limits."""
        in_set, safe = self.tubes(lo1[:, None], hi1[:, None], stop_first=False)
        return (in_set > 0) | safe

    def _input_test(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray | None:
        """Step 2 for one predicted box: the plan to hold (empty inside ``C``), or None."""
        in_set, safe = self.tubes(lo1[None, None], hi1[None, None], stop_first=False)
        if in_set[0] > 0:
            return np.empty(0, dtype=np.int64)
        if not safe[0]:
            return None
        return self._backup(lo1, hi1)

    def _decide_input(self, s: np.ndarray, u_p: np.ndarray, t0: float):
        """A continuous proposal: unchanged when it passes, else the nearest passing input
        (module docstring); None when nothing passes (the caller falls back)."""
        first = first_boxes_of(self.model, s, s)
        lo1, hi1 = first(u_p[None])
        plan = self._input_test(lo1[0], hi1[0])
        if plan is not None:
            self.plan = plan
            return self._input_record(u_p, u_p, "approved", 1, plan.size, t0, self.last_risk)
        rows = [int(self.plan[0])] if self.plan.size else []
        w = self.state_witness(s)
        if w >= 0 and w not in rows:
            rows.append(w)
        rows += nearest_rows(self.model.actions, u_p, self.N_ROW_TARGETS, exclude=rows)
        assert self.input_box is not None  # a continuous proposal: the filter is continuous
        found = nearest_safe_input(u_p, [self.model.actions[r] for r in rows],
                                   self.input_box, first, self._input_test,
                                   screen=self._screen)
        if found is None:
            return None
        self.plan = found.result
        return self._input_record(u_p, found.u, "reproposed", found.n_tested,
                                  self.plan.size, t0, self.last_risk)

    # --- certified input box (continuous actions) -----------------------------------------
    def safe_input_box(self, state: np.ndarray) -> Box | None:
        """An input box ``[u] ⊆ U`` every input of which :meth:`decide` would approve at
        ``state`` now (mode ``"approved"``, executed unchanged), or None when refinement
        finds none within its budget.

        Found by :func:`~safe_explore.filters.input_box.certified_input_box`: a box passes
        when the image ``F̄({s}, [u])`` of the whole box (``model.step_inputs``), widened by
        :data:`INPUT_BOX_MARGIN`, passes step 2's test (inside ``C``, or known-safe with a
        backup ending in ``C``); seeds: the held plan's next input and the continuation of
        a certified cell containing ``state``. **Invariant**: for every ``u`` in the box,
        ``F̄({s}, {u})`` lies inside that widened image, and step 2's test is monotone (a
        sub-box of a box in ``C`` is in ``C``; a backup valid from a box is valid from its
        sub-boxes), so ``decide(state, u)`` approves ``u``. Like :meth:`action_mask`, it is
        called between the reading of a state and the decision there and leaves the filter
        as it was (the pending reading enters the map, as the decision's would)."""
        s = validate_state(state, self.state_dim)
        if self.input_box is None:
            return super().safe_input_box(s)  # the named error of a finite action set
        snap = self._snapshot()
        try:
            self._take_reading(s, "safe_input_box")
            seeds = [self.model.actions[int(self.plan[0])]] if self.plan.size else []
            w = self.state_witness(s)
            if w >= 0:
                seeds.append(self.model.actions[w])
            return certified_input_box(self.input_box,
                                       lambda lo, hi: self._input_box_passes(s, lo, hi),
                                       seeds, max_tests=self.INPUT_BOX_TESTS)
        finally:
            self._restore(snap)

    def _input_box_passes(self, s: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray) -> bool:
        """Step 2's test on the image of the whole input box ``[u_lo, u_hi]`` from ``{s}``,
        widened by :data:`INPUT_BOX_MARGIN` (relative, at least absolute)."""
        lo, hi = self.model.step_inputs(s[None], s[None], u_lo[None], u_hi[None])
        pad = INPUT_BOX_MARGIN * (1.0 + np.maximum(np.abs(lo[0]), np.abs(hi[0])))
        return self._input_test(lo[0] - pad, hi[0] + pad) is not None

    def _evasive(self, s: np.ndarray, ranking: np.ndarray) -> int:
        """Best effort without a guarantee: the action whose constant-action rollout from
        ``s`` stays known-safe and inside the limits for the most steps (up to
        ``max(horizon, EVASION_STEPS)``; ties: ranking order, then index), else the
        proposal. Used only in ``stuck``, which needs a broken assumption or an
        uncertified start."""
        order = list(ranking) + [a for a in range(self.model.n_actions)
                                 if a not in set(ranking)]
        acts = np.asarray(order, dtype=np.int64)
        c, n = acts.size, self.state_dim
        L = max(self.config.horizon, EVASION_STEPS)
        lo, hi = self.model.rollout_arrays(np.broadcast_to(s, (c, n)),
                                           np.broadcast_to(s, (c, n)),
                                           np.repeat(acts[:, None], L, axis=1))
        safe = self._safe(lo.reshape(c * L, n), hi.reshape(c * L, n)).reshape(c, L)
        prefix = np.argmin(np.concatenate([safe, np.zeros((c, 1), dtype=bool)], axis=1),
                           axis=1)  # leading known-safe steps per action
        if prefix.max() == 0:
            return int(ranking[0])
        return int(acts[int(np.argmax(prefix))])  # argmax: the first of the longest

    def _record(self, proposed: int, action: int, mode, n_props: int, t0: float):
        if self.continuous:  # a row of the action table, as an input vector
            assert self._u_prop is not None  # decide keeps a continuous decision's proposal
            return self._input_record(self._u_prop, self.model.actions[action], mode, n_props,
                                      self.plan.size, t0, self.last_risk, row=action)
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, int(n_props),
                                int(self.plan.size), ms, bool(self.last_risk))

    # --- certificate ----------------------------------------------------------------------
    def certificate(self) -> Any:
        """The current ``C`` as a :class:`~safe_explore.filters.certified.certificate.Certificate`
        (cells, continuation actions, the map, the limits, the episode's start state)."""
        from safe_explore.filters.certified.certificate import Certificate

        cells, actions = self.kernels.cells()
        start = self.start_state if self.start_state is not None else np.full(
            self.state_dim, np.nan)
        return Certificate(grid=self.grid, cells=cells, actions=actions,
                           map_grid=self.map.grid, map_status=self.map.status.copy(),
                           perceived_dims=tuple(int(k) for k in self._pd),
                           state_limits_lo=self.spec.state_limits.lo.copy(),
                           state_limits_hi=self.spec.state_limits.hi.copy(),
                           start_state=np.asarray(start, dtype=np.float64).copy(),
                           model_description=dict(self.kernel_model.describe()))
