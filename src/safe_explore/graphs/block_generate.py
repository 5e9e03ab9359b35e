"""Blocks generated on demand (issue 24 item 4): a :class:`~safe_explore.graphs.block_solve.
BlockSource` that computes a block's look-up matrices from the model, the grid and the block
layout whenever the block is solved, so that no graph is stored anywhere.

:func:`generate_block_arrays` is the generation of
:func:`~safe_explore.graphs.hypergraph.generate_hypergraph` restricted to one block: the rows
of ``generate_hypergraph(model, grid)`` for the block's cells, bit for bit, by the standard
method (``model.step_arrays`` on each cell box; what
:func:`~safe_explore.graphs.block_store.generate_block_store` writes) or the accelerated one
(for a :class:`~safe_explore.models.linear.LinearIntervalModel`: the tabulated kernel run
over the block's cells, sampled cells re-checked against ``step_arrays``).
:class:`GeneratedBlocks` serves those arrays to :func:`~safe_explore.graphs.blocked.
prune_blocks`; with ``ray=True`` a task receives only the (model, grid, layout) spec, the
block's id and its halo values, and generates the block itself
(:mod:`~safe_explore.graphs.blocked_ray`).

A block's halo box needs its edges, so the halo boxes are found by one generation pass
before the first round (in parallel on Ray). A block is re-solved in later rounds; it is
then generated again, or, with ``spill_dir``, read back from a local chunk file written the
first time (``block{i}.npz`` under ``spill_dir/<fingerprint>``, written atomically; the
fingerprint is a SHA-256 of the model description, grid, layout and batch size, so a
changed model never reads stale chunks; an unreadable chunk is regenerated). Each node of a
cluster keeps its own spill files (a block solved on another node is regenerated there).
Spilled bytes: ``A·(2·d·s + 1)`` per vertex (``s``: the index dtype's size, 1 B up to 256
cells per axis): 81 B for the 4-D, 9-action quadrotor.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from safe_explore.geometry.grid import INDEX_TOL, Grid
from safe_explore.geometry.tiling import multi_cell_bounds
from safe_explore.interval import ABS_WIDEN, REL_WIDEN
from safe_explore.io import atomic_write_with, to_jsonable
from safe_explore.models.base import BoundingModel

from .block_solve import Block, block_layout, halo_box
from .hypergraph import (
    METHODS,
    Method,
    _accelerated_applies,
    _ranges,
    accel_cell_box,
    accel_tables,
    index_dtype,
    odometer_next,
)
from .touching import action_ranges

logger = logging.getLogger(__name__)

__all__ = ["GeneratedBlocks", "block_envelope", "generate_block_arrays"]


def _check_spec(model: BoundingModel, grid: Grid, batch_size: int) -> None:
    if not isinstance(model, BoundingModel):
        raise ValueError(f"model must be a BoundingModel, got {type(model).__name__}")
    if not isinstance(grid, Grid):
        raise ValueError(f"grid must be a Grid, got {type(grid).__name__}")
    if model.state_dim != grid.ndim:
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer) \
            or int(batch_size) < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")


@nb.njit(cache=True)
def _accel_block_kernel(start, bshape, gshape, tc, tr, tm, gamma, dlo, dhi, origin, h, lo, hi,
                        out, rel, absw, tol):
    """The accelerated generation (``hypergraph._accel_kernel``) over one block: the same
    :func:`~safe_explore.graphs.hypergraph.accel_cell_box` and touching ranges on the
    block's global multi-indices, in the block's C order. A cell's partial sums depend only
    on its own index prefix, so each box is the one the whole-grid kernel computes."""
    d = bshape.shape[0]
    n_a = dlo.shape[0]
    pc = np.zeros((d + 1, d))
    pr = np.zeros((d + 1, d))
    pm = np.zeros((d + 1, d))
    loc = np.zeros(d, dtype=np.int64)
    idx = start.copy()
    top = gshape - 1
    blo = np.empty(d)
    bhi = np.empty(d)
    first = 0
    for v in range(lo.shape[0]):
        for k in range(first, d):
            idx[k] = start[k] + loc[k]
        accel_cell_box(first, idx, tc, tr, tm, gamma, absw, pc, pr, pm, blo, bhi)
        for a in range(n_a):
            out[v, a] = action_ranges(blo, bhi, dlo, dhi, a, origin, h, rel, absw, tol, top,
                                      lo[v, a], hi[v, a])
        first = odometer_next(loc, bshape)


def _standard_block(model: BoundingModel, grid: Grid, multi: np.ndarray, batch_size: int,
                    lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
    n_a, d = model.n_actions, grid.ndim
    per = max(1, int(batch_size) // n_a)
    acts = np.tile(np.arange(n_a, dtype=np.int64), per)
    for s in range(0, multi.shape[0], per):
        m = multi[s:s + per]
        clo, chi = multi_cell_bounds(grid, m)
        olo, ohi = model.step_arrays(np.repeat(clo, n_a, axis=0),
                                     np.repeat(chi, n_a, axis=0), acts[:m.shape[0] * n_a])
        r0, r1, o = _ranges(grid, olo, ohi, lo.dtype)
        lo[s:s + m.shape[0]] = r0.reshape(-1, n_a, d)
        hi[s:s + m.shape[0]] = r1.reshape(-1, n_a, d)
        out[s:s + m.shape[0]] = o.reshape(-1, n_a)


def generate_block_arrays(model: BoundingModel, grid: Grid, block: Block,
                          batch_size: int = 1 << 16, method: Method = "accelerated",
                          verify_cells: int = 16
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The look-up matrices of ``block``'s vertices: ``lo, hi (n, A, d)`` (global cell
    indices, :func:`~safe_explore.graphs.hypergraph.index_dtype`), ``out (n, A)``, in the
    block's C order; equal bit for bit to those rows of ``generate_hypergraph(model,
    grid)``.

    ``method``: ``"standard"`` (``model.step_arrays`` on each cell box, ``batch_size``
    hyperedges per call) or ``"accelerated"`` (for a :class:`LinearIntervalModel`: the
    tabulated kernel of :mod:`~safe_explore.graphs.hypergraph` on the block; other models
    use the standard method). As there, ``verify_cells`` cells of an accelerated block are
    re-evaluated with ``step_arrays`` and any mismatch falls back to the standard method
    (with a warning)."""
    _check_spec(model, grid, batch_size)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    n_a, d, dtype = model.n_actions, grid.ndim, index_dtype(grid)
    lo = np.empty((block.n_cells, n_a, d), dtype=dtype)
    hi = np.empty_like(lo)
    out = np.empty((block.n_cells, n_a), dtype=bool)
    if method == "accelerated" and _accelerated_applies(model):
        tc, tr, tm = accel_tables(model, grid)
        _accel_block_kernel(np.asarray(block.start, dtype=np.int64),
                            np.asarray(block.shape, dtype=np.int64),
                            np.asarray(grid.shape, dtype=np.int64), tc, tr, tm,
                            float(model._gamma), np.ascontiguousarray(model._dlo),
                            np.ascontiguousarray(model._dhi), grid.origin, grid.cell_size,
                            lo, hi, out, REL_WIDEN, ABS_WIDEN, INDEX_TOL)
        rows = np.unique(np.linspace(0, block.n_cells - 1, min(verify_cells, block.n_cells))
                         .round().astype(np.int64)) if verify_cells > 0 else np.zeros(0, int)
        if rows.size == 0:
            return lo, hi, out
        multi = _block_multi(block, rows)
        vlo, vhi = np.empty((rows.size, n_a, d), dtype), np.empty((rows.size, n_a, d), dtype)
        vout = np.empty((rows.size, n_a), dtype=bool)
        _standard_block(model, grid, multi, batch_size, vlo, vhi, vout)
        if (np.array_equal(vlo, lo[rows]) and np.array_equal(vhi, hi[rows])
                and np.array_equal(vout, out[rows])):
            return lo, hi, out
        logger.warning("accelerated generation of block %d disagreed with the model on a "
                       "sample; falling back to standard generation", block.index)
    _standard_block(model, grid, _block_multi(block, np.arange(block.n_cells)), batch_size,
                    lo, hi, out)
    return lo, hi, out


def _block_multi(block: Block, rows: np.ndarray) -> np.ndarray:
    """Global multi-indices ``(len(rows), d)`` of the block's cells ``rows`` (C order)."""
    multi = np.stack(np.unravel_index(rows, block.shape), axis=-1).astype(np.int64)
    return multi + np.asarray(block.start, dtype=np.int64)


def block_envelope(grid: Grid, block: Block,
                   predicate: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``predicate(centres (n, d)) -> bool (n,)`` on ``block``'s cell centres, in its C
    order: the block's rows of ``envelope_from_predicate(grid, predicate)`` bit for bit (the
    same float expression; ``predicate`` must be pointwise)."""
    idx = np.stack(np.unravel_index(np.arange(block.n_cells), block.shape), axis=-1)
    idx += np.asarray(block.start, dtype=np.int64)
    o, h = np.asarray(grid.origin, float), np.asarray(grid.cell_size, float)
    centres = o[None, :] + (idx.astype(np.float64) + 0.5) * h[None, :]
    got = np.asarray(predicate(centres))
    if got.shape != (block.n_cells,) or got.dtype != bool:
        raise ValueError(f"the envelope predicate must return bool ({block.n_cells},) for "
                         f"{block.n_cells} centres, got {got.dtype} {got.shape}")
    return got


class GeneratedBlocks:
    """The blocks of ``model``'s graph over ``grid`` (``blocks``: counts per axis),
    generated when asked (:func:`generate_block_arrays`); nothing is stored except the
    halo boxes (2·d ints per block) and, with ``spill_dir``, the spilled chunks.

    ``halos``: the halo boxes from an earlier pass (:attr:`halos`, e.g. a checkpoint),
    else found lazily (:meth:`halo` generates the block) or in parallel by the Ray runner.
    Picklable: a Ray task gets the spec (:attr:`spec`) and rebuilds the source."""

    def __init__(self, model: BoundingModel, grid: Grid, blocks: Sequence[int], *,
                 batch_size: int = 1 << 16, method: Method = "accelerated",
                 spill_dir: str | os.PathLike | None = None,
                 halos: Sequence[tuple[Sequence[int], Sequence[int]]] | None = None) -> None:
        _check_spec(model, grid, batch_size)
        self.model = model
        self.grid = grid
        self.counts = tuple(int(b) for b in blocks)
        self.blocks = block_layout(tuple(grid.shape), self.counts)
        self.batch_size = int(batch_size)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.method: Method = method
        self.spill_dir = None if spill_dir is None else Path(spill_dir)
        self._halo: list[tuple[tuple[int, ...], tuple[int, ...]] | None] = \
            [None] * len(self.blocks)
        if halos is not None:
            if len(halos) != len(self.blocks):
                raise ValueError(f"halos gives {len(halos)} boxes, the layout has "
                                 f"{len(self.blocks)} blocks")
            for i, (h0, h1) in enumerate(halos):
                self.set_halo(i, h0, h1)
        self.generated = 0  # blocks generated by this object (not by Ray tasks)
        self.spill_reads = 0

    @property
    def shape(self) -> tuple[int, ...]:
        """The grid's shape."""
        return tuple(self.grid.shape)

    @property
    def n_actions(self) -> int:
        """Actions per vertex."""
        return int(self.model.n_actions)

    @property
    def spec(self) -> dict[str, Any]:
        """What a task needs to rebuild this source (no halo boxes, no arrays)."""
        return {"model": self.model, "grid": self.grid, "blocks": self.counts,
                "batch_size": self.batch_size, "method": self.method,
                "spill_dir": None if self.spill_dir is None else os.fspath(self.spill_dir)}

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> GeneratedBlocks:
        """The source of :attr:`spec`."""
        return cls(spec["model"], spec["grid"], spec["blocks"], batch_size=spec["batch_size"],
                   method=spec["method"], spill_dir=spec["spill_dir"])

    def fingerprint(self) -> str:
        """SHA-256 of the model description, grid, layout, method and batch size (hex, 16
        characters)."""
        g = self.grid
        doc = {"model": to_jsonable(self.model.describe()), "origin": g.origin.tolist(),
               "method": self.method,
               "cell_size": g.cell_size.tolist(), "shape": list(g.shape),
               "blocks": list(self.counts), "batch_size": self.batch_size,
               "actions": np.asarray(self.model.actions).tolist()}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    @property
    def has_halos(self) -> bool:
        """Whether every block's halo box is known."""
        return all(h is not None for h in self._halo)

    def missing_halos(self) -> list[int]:
        """The blocks whose halo box is not known yet."""
        return [i for i, h in enumerate(self._halo) if h is None]

    def known_halos(self) -> list[tuple[tuple[int, ...], tuple[int, ...]] | None]:
        """Each block's halo box if known, else None (nothing is generated)."""
        return list(self._halo)

    @property
    def halos(self) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
        """Every block's halo box (generating the blocks whose box is not known yet)."""
        return [self.halo(i) for i in range(len(self.blocks))]

    def set_halo(self, i: int, h0: Sequence[int], h1: Sequence[int]) -> None:
        """Record block ``i``'s halo box (found elsewhere, e.g. by a Ray task)."""
        self._halo[i] = (tuple(int(x) for x in h0), tuple(int(x) for x in h1))

    def halo(self, i: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``(start, stop)`` of block ``i``'s halo box."""
        h = self._halo[i]
        if h is None:
            self.block_halo(i)
            h = self._halo[i]
            assert h is not None
        return h

    def block_halo(self, i: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Generate block ``i`` (spilling it if asked) and return its halo box."""
        lo, hi, out = self.arrays(i)
        h0, h1 = halo_box(self.blocks[i], lo, hi, out)
        self.set_halo(i, h0, h1)
        return h0, h1

    def _spill_path(self, i: int) -> Path | None:
        if self.spill_dir is None:
            return None
        return self.spill_dir / self.fingerprint() / f"block{i}.npz"

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Block ``i``'s ``lo, hi (n, A, d)``, ``out (n, A)`` (generated, or read back
        from its spill file)."""
        b = self.blocks[i]
        path = self._spill_path(i)
        if path is not None and path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    got = z["lo"], z["hi"], z["out"]
                n_a, d = self.n_actions, self.grid.ndim
                if got[0].shape == got[1].shape == (b.n_cells, n_a, d) \
                        and got[2].shape == (b.n_cells, n_a):
                    self.spill_reads += 1
                    return got
            except (OSError, ValueError, KeyError, EOFError):
                pass  # unreadable: generate it again (and rewrite it)
        lo, hi, out = generate_block_arrays(self.model, self.grid, b, self.batch_size,
                                            self.method)
        self.generated += 1
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_with(path, lambda fh: np.savez(fh, lo=lo, hi=hi, out=out))
        return lo, hi, out

    def envelope_block(self, i: int, predicate: Callable[[np.ndarray], np.ndarray]
                       ) -> np.ndarray:
        """:func:`block_envelope` of block ``i``."""
        return block_envelope(self.grid, self.blocks[i], predicate)
