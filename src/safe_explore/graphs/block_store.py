"""A hypergraph written to disk in blocks: memory-mapped, checksummed chunk files (issue 24).

Layout of a store directory (format ``safe_explore.graphs.blocks``, version 1): per block
``i`` the files ``block{i}_lo.npy``, ``block{i}_hi.npy``, ``block{i}_out.npy`` (the block's
rows of the look-up matrices, :class:`~safe_explore.graphs.hypergraph.Hypergraph`, in the
block's C order, global cell indices) and ``manifest.json``: grid, ``n_actions``,
``actions``, ``dt``, model description, the block counts and, per block, its box, its halo
box (:func:`~safe_explore.graphs.blocked.halo_box`) and each chunk's file, dtype, shape and
SHA-256 (:func:`~safe_explore.graphs.io.array_sha256`), and the manifest's own ``sha256``
(:func:`~safe_explore.graphs.io.metadata_sha256`), as graph files carry. Chunks are written
atomically, the manifest last: a store without one is incomplete. Reading memory-maps a
chunk (``np.load(mmap_mode="r")``, no pickles) and verifies its hash the first time it is
read by this :class:`BlockStore` (``verify="always"``: every time); any mismatch raises
:class:`~safe_explore.io.CorruptFileError` naming the file. Only the blocks being solved are
in memory: :func:`~safe_explore.graphs.blocked.prune_blocks` takes a store as its source.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.io import CorruptFileError, atomic_write_text, atomic_write_with, to_jsonable
from safe_explore.models.base import BoundingModel

from .block_generate import generate_block_arrays
from .block_solve import Block, block_layout, halo_box
from .hypergraph import METHODS, Hypergraph, Method, _accelerated_applies, index_dtype
from .io import array_sha256, metadata_sha256

FORMAT = "safe_explore.graphs.blocks"
VERSION = 1
MANIFEST = "manifest.json"
CHUNKS = ("lo", "hi", "out")

__all__ = ["BlockStore", "generate_block_store", "write_block_arrays", "write_block_store"]


def _save_chunk(directory: Path, name: str, arr: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(arr)
    atomic_write_with(directory / name, lambda fh: np.save(fh, a, allow_pickle=False))
    return {"file": name, "dtype": a.dtype.str, "shape": list(a.shape),
            "sha256": array_sha256(name, a)}


def _write(directory: str | os.PathLike, grid: Grid, n_actions: int, dt: float,
           model_description: dict[str, Any], actions: np.ndarray | None,
           blocks: Sequence[int], block_arrays) -> BlockStore:
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    if (path / MANIFEST).exists():
        (path / MANIFEST).unlink()  # the store is incomplete until the new manifest lands
    layout = block_layout(grid.shape, blocks)
    entries = []
    for b in layout:
        lo, hi, out = block_arrays(b)
        h0, h1 = halo_box(b, lo, hi, out)
        files = {n: _save_chunk(path, f"block{b.index}_{n}.npy", a)
                 for n, a in zip(CHUNKS, (lo, hi, out), strict=True)}
        entries.append({"start": list(b.start), "stop": list(b.stop), "halo_start": list(h0),
                        "halo_stop": list(h1), "arrays": files})
        del lo, hi, out
    meta: dict[str, Any] = {
        "format": FORMAT, "version": VERSION,
        "grid": {"origin": grid.origin.tolist(), "cell_size": grid.cell_size.tolist(),
                 "shape": list(grid.shape)},
        "n_actions": int(n_actions), "dt": float(dt),
        "actions": None if actions is None else np.asarray(actions).tolist(),
        "model_description": to_jsonable(model_description),
        "blocks": list(layout_counts(blocks)), "block_list": entries}
    meta["sha256"] = metadata_sha256(meta)
    atomic_write_text(path / MANIFEST, json.dumps(meta, sort_keys=True))
    return BlockStore(path)


def write_block_arrays(directory: str | os.PathLike, grid: Grid, n_actions: int,
                       blocks: Sequence[int],
                       block_arrays: Callable[[Block], tuple[np.ndarray, np.ndarray, np.ndarray]],
                       *, dt: float = 1.0, description: dict[str, Any] | None = None,
                       actions: np.ndarray | None = None) -> BlockStore:
    """Write a graph given block by block to ``directory``: ``block_arrays(block)`` returns
    the block's ``lo, hi (n, A, d)`` (global cell indices, ``index_dtype(grid)``) and
    ``out (n, A)`` in its C order; only one block is in memory at a time (e.g. the window
    graph of a certified kernel, :func:`~safe_explore.filters.certified.rebuild.build_kernel_set`
    with ``blocks`` and ``store``). ``blocks``: counts per axis (:func:`block_layout`)."""
    if not isinstance(grid, Grid):
        raise ValueError(f"grid must be a Grid, got {type(grid).__name__}")
    return _write(directory, grid, int(n_actions), dt, dict(description or {}), actions,
                  blocks, block_arrays)


def layout_counts(blocks: Sequence[int]) -> tuple[int, ...]:
    """The block counts as plain ints."""
    return tuple(int(b) for b in blocks)


def write_block_store(directory: str | os.PathLike, graph: Hypergraph,
                      blocks: Sequence[int]) -> BlockStore:
    """Write an in-memory ``graph`` to ``directory`` in ``blocks`` (counts per axis)."""
    if not isinstance(graph, Hypergraph):
        raise ValueError(f"write_block_store needs a Hypergraph, got {type(graph).__name__}")
    shape, a, d = tuple(graph.grid.shape), graph.n_actions, graph.ndim

    def arrays(b: Block):
        return (graph.lo.reshape(shape + (a, d))[b.slices].reshape(-1, a, d),
                graph.hi.reshape(shape + (a, d))[b.slices].reshape(-1, a, d),
                graph.out.reshape(shape + (a,))[b.slices].reshape(-1, a))

    return _write(directory, graph.grid, a, graph.dt, graph.model_description, graph.actions,
                  blocks, arrays)


def generate_block_store(directory: str | os.PathLike, model: BoundingModel, grid: Grid,
                         blocks: Sequence[int], batch_size: int = 1 << 16,
                         method: Method = "standard") -> BlockStore:
    """Generate the hypergraph of ``model`` over ``grid`` block by block straight to disk
    (only one block's look-up matrices in memory): the standard method of
    :func:`~safe_explore.graphs.hypergraph.generate_hypergraph` (``model.step_arrays`` on
    each cell box, ``batch_size`` hyperedges per batch,
    :func:`~safe_explore.graphs.block_generate.generate_block_arrays`), so the chunks equal
    the rows of ``generate_hypergraph(model, grid)`` bit for bit (the accelerated method is
    bit-identical to the standard one). ``method="accelerated"``: the tabulated kernel per
    block for a linear interval model (sample-checked per block, as there)."""
    if model.state_dim != grid.ndim:
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")

    def arrays(b: Block):
        return generate_block_arrays(model, grid, b, batch_size, method)

    desc = dict(model.describe())
    desc["generation"] = ("accelerated" if method == "accelerated"
                          and _accelerated_applies(model) else "standard")
    return _write(directory, grid, model.n_actions, model.dt, desc, np.array(model.actions),
                  blocks, arrays)


class BlockStore:
    """A store written by :func:`write_block_store` or :func:`generate_block_store`, opened
    for :func:`~safe_explore.graphs.blocked.prune_blocks` (a
    :class:`~safe_explore.graphs.blocked.BlockSource`). The manifest is verified on
    opening; each chunk when read (``verify="first"``: once per store object,
    ``"always"``: at every read)."""

    def __init__(self, directory: str | os.PathLike,
                 verify: Literal["first", "always"] = "first") -> None:
        if verify not in ("first", "always"):
            raise ValueError(f"verify must be 'first' or 'always', got {verify!r}")
        self.directory = Path(directory)
        self.verify = verify
        mpath = self.directory / MANIFEST
        if not mpath.is_file():
            raise CorruptFileError(mpath, "no manifest: not a block store, or an incomplete "
                                          "one (the manifest is written last)")
        try:
            meta = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CorruptFileError(mpath, f"manifest is not valid JSON ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise CorruptFileError(mpath, f"unknown format {found!r}, expected {FORMAT!r}")
        if meta.get("version") != VERSION:
            raise CorruptFileError(mpath, f"unsupported version {meta.get('version')!r}")
        if meta.get("sha256") != metadata_sha256(meta):
            raise CorruptFileError(mpath, "manifest sha256 mismatch (modified or corrupt)")
        try:
            g = meta["grid"]
            self.grid = Grid(np.asarray(g["origin"]), np.asarray(g["cell_size"]),
                             tuple(g["shape"]))
            self.n_actions = int(meta["n_actions"])
            self.dt = float(meta["dt"])
            self.model_description = meta["model_description"]
            self.actions = None if meta["actions"] is None else np.asarray(meta["actions"])
            self.counts = tuple(int(x) for x in meta["blocks"])
            self.blocks = block_layout(self.grid.shape, self.counts)
            entries = meta["block_list"]
            if len(entries) != len(self.blocks):
                raise ValueError(f"{len(entries)} blocks listed, the layout has "
                                 f"{len(self.blocks)}")
            for b, e in zip(self.blocks, entries, strict=True):
                if list(b.start) != e["start"] or list(b.stop) != e["stop"]:
                    raise ValueError(f"block {b.index} box disagrees with the layout")
            self._halo = [(tuple(e["halo_start"]), tuple(e["halo_stop"])) for e in entries]
            self._files = [e["arrays"] for e in entries]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CorruptFileError(mpath, f"manifest does not describe a block store "
                                          f"({type(exc).__name__}: {exc})") from exc
        self._verified: set[int] = set()

    @property
    def shape(self) -> tuple[int, ...]:
        """The grid's shape."""
        return tuple(self.grid.shape)

    def halo(self, i: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``(start, stop)`` of block ``i``'s halo box."""
        return self._halo[i]

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Block ``i``'s ``lo, hi (n, A, d)``, ``out (n, A)``, memory-mapped read-only."""
        check = self.verify == "always" or i not in self._verified
        got = []
        for n in CHUNKS:
            rec = self._files[i][n]
            fpath = self.directory / rec["file"]
            try:
                a = np.load(fpath, mmap_mode="r", allow_pickle=False)
            except FileNotFoundError as exc:
                raise CorruptFileError(fpath, "chunk file is missing") from exc
            except (ValueError, OSError, EOFError) as exc:
                raise CorruptFileError(fpath, f"not a readable .npy chunk ({exc})") from exc
            if a.dtype.str != rec["dtype"] or list(a.shape) != rec["shape"]:
                raise CorruptFileError(fpath, f"chunk has dtype {a.dtype.str} shape "
                                              f"{list(a.shape)}, the manifest says {rec!r}")
            if check and array_sha256(rec["file"], a) != rec["sha256"]:
                raise CorruptFileError(fpath, "chunk does not match its recorded sha256 "
                                              "(the file was modified or is corrupt)")
            got.append(np.asarray(a))
        self._verified.add(i)
        return got[0], got[1], got[2]

    def to_hypergraph(self) -> Hypergraph:
        """The whole graph in memory (for graphs that fit: tests, the checker)."""
        shape, a, d = self.shape, self.n_actions, self.grid.ndim
        dt = index_dtype(self.grid)
        lo = np.empty(shape + (a, d), dtype=dt)
        hi = np.empty_like(lo)
        out = np.empty(shape + (a,), dtype=bool)
        for b in self.blocks:
            blo, bhi, bout = self.arrays(b.index)
            lo[b.slices] = blo.reshape(b.shape + (a, d))
            hi[b.slices] = bhi.reshape(b.shape + (a, d))
            out[b.slices] = bout.reshape(b.shape + (a,))
        return Hypergraph(self.grid, a, lo.reshape(-1, a, d), hi.reshape(-1, a, d),
                          out.reshape(-1, a), self.dt, dict(self.model_description),
                          self.actions)
