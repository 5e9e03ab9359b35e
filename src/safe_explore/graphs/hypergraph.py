"""Hypergraph of a bounding model over a tiling, as look-up matrices (docs/methods.md §6).

Vertex ``v`` = grid cell (flat C-order index, :mod:`safe_explore.geometry.tiling`);
hyperedge ``(v, a)`` = the cells that the closed image box ``F̄(cell_v, a)`` touches, stored
as inclusive per-dimension index ranges ``lo[v, a, :] .. hi[v, a, :]``, computed with the
conservative rounding of :meth:`Grid.touching`. The ranges are clipped to the grid (so
they fit the smallest *unsigned* integer type holding ``max(shape) - 1``) and ``out[v, a]``
flags images that touch anything outside the grid (such edges are always pruned).

Two generation methods give identical matrices:

* ``"standard"``: evaluate ``model.step_arrays`` on every cell box, in batches of
  ``batch_size`` hyperedges.
* ``"accelerated"`` (for :class:`LinearIntervalModel`): the model's midpoint–radius bound
  (``linear.py``) is a sum over input dimensions ``j`` of terms that depend only on the
  cell's index along ``j``, plus a per-action term. The terms are tabulated once per 1-D
  index and summed in the kernel's own order along the grid's C-order odometer (partial
  sums reused across inner loops), so every float operation of the model kernel and of
  ``Grid.touching`` is replayed on identical operands: the result is bit-identical by
  construction and no per-cell model evaluation happens (the sign of the cell centre
  enters through the tabulated ``|sm|``, so no sign split is needed). Because this relies
  on the kernel's formula, a sample of cells (``GraphSettings.verify_cells``) is checked
  against ``step_arrays``; on any mismatch (the model kernel changed) generation falls back
  to the standard method and logs a warning. Any other model (or a subclass overriding
  ``step_arrays``) also uses the standard method.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Literal, TypeGuard

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import cell_bounds_1d, multi_cell_bounds, multi_index
from safe_explore.interval import ABS_WIDEN, REL_WIDEN
from safe_explore.models.base import BoundingModel
from safe_explore.models.linear import LinearIntervalModel

from .touching import action_ranges

logger = logging.getLogger(__name__)

Method = Literal["standard", "accelerated"]
METHODS: tuple[Method, ...] = ("standard", "accelerated")


@dataclass(frozen=True)
class GraphSettings:
    """Settings of :func:`generate_hypergraph`.

    ``method``: ``"standard"`` or ``"accelerated"`` (ValueError otherwise);
    ``batch_size``: hyperedges per batch of the standard method (bounds its scratch memory);
    ``verify_cells``: cells of the accelerated result re-checked against the model
    (0 disables the check).
    """

    method: Method = "accelerated"
    batch_size: int = 1 << 16
    verify_cells: int = 1024

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown generation method {self.method!r}; choose one of "
                             f"{', '.join(METHODS)}")
        if int(self.batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if int(self.verify_cells) < 0:
            raise ValueError(f"verify_cells must be >= 0, got {self.verify_cells}")


def index_dtype(grid: Grid) -> np.dtype:
    """Smallest unsigned integer dtype holding every cell index ``0..max(shape)-1``."""
    top = max(grid.shape) - 1
    for dt in (np.uint8, np.uint16, np.uint32, np.uint64):
        if top <= np.iinfo(dt).max:
            return np.dtype(dt)
    raise ValueError("grid too large")  # pragma: no cover


class GridGraphSizes:
    """The sizes of a graph with one vertex per cell of ``grid`` and one hyperedge per
    vertex and action (``n_actions``): shared by :class:`Hypergraph` and the compact graph."""

    grid: Grid
    n_actions: int

    @property
    def n_vertices(self) -> int:
        """Number of vertices (the grid's cells)."""
        return self.grid.n_cells

    @property
    def n_edges(self) -> int:
        """Number of hyperedges, one per vertex and action."""
        return self.grid.n_cells * self.n_actions

    @property
    def ndim(self) -> int:
        """Number of grid axes."""
        return self.grid.ndim


@dataclass
class Hypergraph(GridGraphSizes):
    """Look-up matrices of the hyperedges (docs/methods.md §6).

    Attributes:
        grid: the tiling; ``V = grid.n_cells`` vertices in flat C order.
        n_actions: ``A``.
        lo, hi: ``(V, A, d)`` inclusive cell-index ranges of each image, clipped to the grid,
            dtype :func:`index_dtype`.
        out: ``(V, A)`` bool, the image touches cells outside the grid.
        dt: time step (s).
        model_description: JSON-serialisable description of the bounding model.
        actions: ``(A, m)`` action vectors, when known.
    """

    grid: Grid
    n_actions: int
    lo: np.ndarray
    hi: np.ndarray
    out: np.ndarray
    dt: float
    model_description: dict[str, Any] = field(default_factory=dict)
    actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        v, a, d = self.grid.n_cells, int(self.n_actions), self.grid.ndim
        self.n_actions = a
        if self.lo.shape != (v, a, d) or self.hi.shape != (v, a, d):
            raise ValueError(f"look-up matrices must have shape {(v, a, d)}, got "
                             f"{self.lo.shape} and {self.hi.shape}")
        if self.out.shape != (v, a) or self.out.dtype != np.bool_:
            raise ValueError(f"out must be bool of shape {(v, a)}, got {self.out.dtype} "
                             f"{self.out.shape}")
        if not (np.issubdtype(self.lo.dtype, np.integer) and self.lo.dtype == self.hi.dtype):
            raise ValueError(f"look-up matrices must share an integer dtype, got "
                             f"{self.lo.dtype} and {self.hi.dtype}")
        if self.actions is not None:
            self.actions = np.asarray(self.actions, dtype=np.float64)
            if self.actions.ndim != 2 or self.actions.shape[0] != a:
                raise ValueError(f"actions must have shape ({a}, m), got {self.actions.shape}")



# --- standard generation --------------------------------------------------------------------
def _ranges(grid: Grid, olo: np.ndarray, ohi: np.ndarray, dtype: np.dtype):
    """Clipped index ranges and out flag of image boxes ``(N, d)`` (``Grid.touching``)."""
    i0, i1 = grid.touching(olo, ohi)
    top = np.asarray(grid.shape, dtype=np.int64) - 1
    out = ((i0 < 0) | (i1 > top)).any(axis=-1)
    return (np.clip(i0, 0, top).astype(dtype), np.clip(i1, 0, top).astype(dtype), out)


def _standard(model: BoundingModel, grid: Grid, batch_size: int, lo, hi, out,
              cells: np.ndarray | None = None) -> None:
    """Fill ``lo, hi, out`` (rows ``cells`` or all) by evaluating the model per cell."""
    n_a, dtype = model.n_actions, lo.dtype
    flat = np.arange(grid.n_cells, dtype=np.int64) if cells is None else cells
    per = max(1, batch_size // n_a)
    acts = np.tile(np.arange(n_a, dtype=np.int64), per)
    for s in range(0, flat.size, per):
        f = flat[s:s + per]
        clo, chi = multi_cell_bounds(grid, multi_index(grid, f))
        olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0), np.repeat(chi, n_a, axis=0),
                                     acts[:f.size * n_a])
        r0, r1, o = _ranges(grid, olo, ohi, dtype)
        d = grid.ndim
        lo[f] = r0.reshape(f.size, n_a, d)
        hi[f] = r1.reshape(f.size, n_a, d)
        out[f] = o.reshape(f.size, n_a)


# --- accelerated generation (LinearIntervalModel) -------------------------------------------
@nb.njit(cache=True, inline="always")
def accel_cell_box(first, idx, tc, tr, tm, gamma, absw, pc, pr, pm, blo, bhi):
    """The image box ``blo, bhi`` ``(d,)`` (before the action's input term) of the cell at
    multi-index ``idx``, from the per-axis terms of :func:`accel_tables`: the partial sums
    ``pc, pr, pm`` ``(d + 1, d)`` are brought up to date from axis ``first`` on (the axes
    before it kept their indices since the previous cell), then the model's rounding bound
    is added. Shared by :func:`_accel_kernel` and the certified filter's graph-free template
    (the same float operations, in the same order, hence the same boxes)."""
    d = idx.shape[0]
    for j in range(first, d):
        ij = idx[j]
        for i in range(d):
            pc[j + 1, i] = pc[j, i] + tc[i, j, ij]
            pr[j + 1, i] = pr[j, i] + tr[i, j, ij]
            pm[j + 1, i] = pm[j, i] + tm[i, j, ij]
    for i in range(d):
        c = pc[d, i]
        r = pr[d, i]
        err = gamma * (pm[d, i] + r) + absw
        blo[i] = c - r - err
        bhi[i] = c + r + err


@nb.njit(cache=True, inline="always")
def odometer_next(idx, shape):
    """Advance the C-order multi-index ``idx`` over ``shape`` (last axis fastest); returns
    the first axis whose index changed (``0`` after wrapping round)."""
    k = idx.shape[0] - 1
    while k >= 0:
        idx[k] += 1
        if idx[k] < shape[k]:
            break
        idx[k] = 0
        k -= 1
    return max(k, 0)


@nb.njit(cache=True)
def _accel_kernel(shape, tc, tr, tm, gamma, dlo, dhi, origin, h, lo, hi, out, rel, absw, tol):
    """Replay ``linear._rollout_kernel`` + ``Grid.touching`` on tabulated per-axis terms.

    ``rel, absw, tol``: ``interval.REL_WIDEN``, ``interval.ABS_WIDEN``, ``grid.INDEX_TOL``,
    passed in (Numba freezes a global into the cached code, keyed on this file only).

    ``tc, tr, tm``: ``(n, n, max_len)`` tables of ``am·sm``, ``|am|·sr + ar·(|sm| + sr)`` and
    ``|am|·|sm|`` for output ``i``, input axis ``j``, 1-D index; sums run over ``j`` in the
    kernel's order, with partial sums ``P[j+1] = P[j] + t[j]`` kept along the odometer.
    """
    d = shape.shape[0]
    n_a = dlo.shape[0]
    n_cells = lo.shape[0]
    pc = np.zeros((d + 1, d))
    pr = np.zeros((d + 1, d))
    pm = np.zeros((d + 1, d))
    idx = np.zeros(d, dtype=np.int64)
    top = shape - 1
    blo = np.empty(d)
    bhi = np.empty(d)
    first = 0  # first axis whose partial sums must be recomputed
    for v in range(n_cells):
        accel_cell_box(first, idx, tc, tr, tm, gamma, absw, pc, pr, pm, blo, bhi)
        for a in range(n_a):
            out[v, a] = action_ranges(blo, bhi, dlo, dhi, a, origin, h, rel, absw, tol, top,
                                      lo[v, a], hi[v, a])
        first = odometer_next(idx, shape)


def accel_tables(model: LinearIntervalModel, grid: Grid
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-axis terms ``(tc, tr, tm)``, each ``(d, d, max(shape))`` float64, of the
    accelerated generation (:func:`_accel_kernel`): for output ``i``, input axis ``j`` and
    1-D index ``k``: ``am·sm``, ``|am|·sr + ar·(|sm| + sr)``, ``|am|·|sm|`` of cell ``k``'s
    midpoint ``sm`` and radius ``sr`` along ``j``. Shared with :mod:`.compact`, which
    recomputes edges from them (bit-identical to the look-up matrices)."""
    d = grid.ndim
    m = max(grid.shape)
    tc = np.zeros((d, d, m))
    tr = np.zeros((d, d, m))
    tm = np.zeros((d, d, m))
    am, ar = model._am, model._ar
    for j, n in enumerate(grid.shape):
        slo, shi = cell_bounds_1d(grid, j, np.arange(n))
        sm = 0.5 * (slo + shi)  # exactly as linear._rollout_kernel
        sr = np.maximum(shi - sm, sm - slo)
        asm = np.abs(sm)
        for i in range(d):
            aam = abs(am[i, j])
            tc[i, j, :n] = am[i, j] * sm
            tr[i, j, :n] = aam * sr + ar[i, j] * (asm + sr)
            tm[i, j, :n] = aam * asm
    return tc, tr, tm


def _accelerated(model: LinearIntervalModel, grid: Grid, lo, hi, out) -> None:
    tc, tr, tm = accel_tables(model, grid)
    _accel_kernel(np.asarray(grid.shape, dtype=np.int64), tc, tr, tm, float(model._gamma),
                  np.ascontiguousarray(model._dlo), np.ascontiguousarray(model._dhi),
                  grid.origin, grid.cell_size, lo, hi, out, REL_WIDEN, ABS_WIDEN, INDEX_TOL)


def _accelerated_applies(model: BoundingModel) -> TypeGuard[LinearIntervalModel]:
    return (isinstance(model, LinearIntervalModel)
            and type(model).step_arrays is LinearIntervalModel.step_arrays)


def _verify_sample(model: BoundingModel, grid: Grid, lo, hi, out, n_cells: int) -> bool:
    """Re-evaluate ``n_cells`` cells (the first, the last, evenly spread ones) with the model."""
    cells = np.unique(np.linspace(0, grid.n_cells - 1, min(n_cells, grid.n_cells))
                      .round().astype(np.int64))
    n_a = model.n_actions
    clo, chi = multi_cell_bounds(grid, multi_index(grid, cells))
    olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0), np.repeat(chi, n_a, axis=0),
                                 np.tile(np.arange(n_a, dtype=np.int64), cells.size))
    r0, r1, o = _ranges(grid, olo, ohi, lo.dtype)
    shape = (cells.size, n_a, grid.ndim)
    return bool(np.array_equal(r0.reshape(shape), lo[cells])
                and np.array_equal(r1.reshape(shape), hi[cells])
                and np.array_equal(o.reshape(shape[:2]), out[cells]))


def generate_hypergraph(model: BoundingModel, grid: Grid,
                        settings: GraphSettings | None = None) -> Hypergraph:
    """Look-up matrices of ``model`` over ``grid`` (docs/methods.md §6), see the module docstring.

    Raises ValueError when the model's state dimension differs from the grid's.
    """
    settings = settings or GraphSettings()
    if not isinstance(settings, GraphSettings):
        raise ValueError(f"settings must be a GraphSettings, got {type(settings).__name__}")
    if model.state_dim != grid.ndim:
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    v, n_a, d = grid.n_cells, model.n_actions, grid.ndim
    dtype = index_dtype(grid)
    lo = np.empty((v, n_a, d), dtype=dtype)
    hi = np.empty((v, n_a, d), dtype=dtype)
    out = np.empty((v, n_a), dtype=bool)
    used = "standard"
    if settings.method == "accelerated" and _accelerated_applies(model):
        _accelerated(model, grid, lo, hi, out)
        used = "accelerated"
        if settings.verify_cells and not _verify_sample(model, grid, lo, hi, out,
                                                        settings.verify_cells):
            logger.warning("accelerated generation disagreed with the model on a sample; "
                           "falling back to standard generation")
            used = "standard"
    if used == "standard":
        _standard(model, grid, settings.batch_size, lo, hi, out)
    desc = dict(model.describe())
    desc["generation"] = used
    return Hypergraph(grid, n_a, lo, hi, out, model.dt, desc, np.array(model.actions))
