"""Block solves of :func:`~safe_explore.graphs.blocked.prune_blocks` as Ray tasks
(``[distributed]`` extra; ``ray`` is imported only when a runner is made).

Each round, the driver sends every dirty block's solve (:func:`~safe_explore.graphs.blocked.
solve_block`) as one task with the current values over its halo box (which also give the
block's envelope: 0 iff outside ``E``), at most a window of tasks in flight, and applies each
result as it comes back, exchanging the boundaries. The look-up matrices of an in-memory
graph are put in Ray's object store once; a
:class:`~safe_explore.graphs.block_store.BlockStore` is read by the tasks themselves from its
directory, which on a multi-node cluster must be on a file system every node mounts at the
same path; a :class:`~safe_explore.graphs.block_generate.GeneratedBlocks` source sends only
its spec (model, grid, layout: put in the object store once), the block's id and the halo
values, and the task generates the block (halo boxes are found first by one pass of tasks).
If Ray is not initialised, a local instance is started (all CPUs) and shut down at the end;
an instance the caller started or connected (``ray.init(address="auto")``) is used as is
and left running.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

from .block_generate import GeneratedBlocks
from .block_solve import BlockSource, _halo_values, solve_block

RAY_MISSING_MESSAGE = ("pruning in blocks on Ray needs the [distributed] extra: "
                       "pip install 'safe-explore[distributed]'")


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_MISSING_MESSAGE) from exc
    return ray


def _solve_stored(directory: str, i: int, start, stop, h0, halo):
    """A task's solve of block ``i`` of the store in ``directory`` (read by the worker)."""
    from .block_store import BlockStore

    lo, hi, out = BlockStore(directory).arrays(i)
    return solve_block(lo, hi, out, _env_of(halo, start, stop, h0), start, stop, h0, halo)


def _solve_given(arrays, start, stop, h0, halo):
    """A task's solve of a block whose matrices came through the object store."""
    lo, hi, out = arrays
    return solve_block(lo, hi, out, _env_of(halo, start, stop, h0), start, stop, h0, halo)


def _solve_generated(spec, i: int, start, stop, h0, halo):
    """A task's solve of block ``i`` of a :class:`GeneratedBlocks` spec: the worker
    generates the block (or reads its spill file on this node)."""
    lo, hi, out = GeneratedBlocks.from_spec(spec).arrays(i)
    return solve_block(lo, hi, out, _env_of(halo, start, stop, h0), start, stop, h0, halo)


def _halo_generated(spec, i: int):
    """A task finding block ``i``'s halo box (generating, and spilling, the block)."""
    return GeneratedBlocks.from_spec(spec).block_halo(i)


def _env_of(halo: np.ndarray, start, stop, h0) -> np.ndarray:
    """The block's envelope from the state over its halo box (0 iff outside ``E``)."""
    sl = tuple(slice(a - o, b - o) for a, b, o in zip(start, stop, h0, strict=True))
    return np.ascontiguousarray(halo[sl] != 0).reshape(-1)


class RayBlockRunner:
    """Sends block solves as Ray tasks (one CPU each) and hands back their results."""

    def __init__(self, source: BlockSource) -> None:
        from .block_store import BlockStore

        self._ray = ray = _import_ray()
        self._owns = False
        if not ray.is_initialized():
            ray.init(include_dashboard=False, ignore_reinit_error=True)
            self._owns = True
        self.source = source
        self.n_cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._directory = (os.fspath(source.directory.resolve())
                           if isinstance(source, BlockStore) else None)
        self._spec = (ray.put(source.spec) if isinstance(source, GeneratedBlocks) else None)
        self._stored = ray.remote(num_cpus=1)(_solve_stored)
        self._given = ray.remote(num_cpus=1)(_solve_given)
        self._generated = ray.remote(num_cpus=1)(_solve_generated)
        self._halo = ray.remote(num_cpus=1)(_halo_generated)
        self._refs: dict[int, Any] = {}

    def prepare(self, window: int, on_halo: Callable[[], None] | None = None) -> None:
        """Find the halo boxes of a :class:`GeneratedBlocks` source not known yet, as tasks
        (at most ``window`` in flight); ``on_halo()`` is called after each box is recorded
        (the driver's halo-pass checkpoint)."""
        src = self.source
        if not isinstance(src, GeneratedBlocks) or src.has_halos:
            return
        ray = self._ray
        queue = src.missing_halos()[::-1]
        pending: dict[Any, int] = {}
        while queue or pending:
            while queue and len(pending) < window:
                i = queue.pop()
                pending[self._halo.remote(self._spec, i)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                src.set_halo(pending.pop(ref), *ray.get(ref))
                if on_halo is not None:
                    on_halo()

    def submit(self, i: int, state_nd: np.ndarray) -> Any:
        """Send block ``i``'s solve on the current ``state_nd`` (its halo box's values are
        copied into the object store now); returns the task's reference."""
        b = self.source.blocks[i]
        h0, h1 = self.source.halo(i)
        halo = _halo_values(state_nd, h0, h1)
        if self._spec is not None:
            return self._generated.remote(self._spec, i, b.start, b.stop, h0, halo)
        if self._directory is not None:
            return self._stored.remote(self._directory, i, b.start, b.stop, h0, halo)
        if i not in self._refs:
            self._refs[i] = self._ray.put(self.source.arrays(i))
        return self._given.remote(self._refs[i], b.start, b.stop, h0, halo)

    def wait(self, refs: list[Any]) -> list[Any]:
        """The references of ``refs`` whose tasks have finished (at least one)."""
        done, _ = self._ray.wait(refs, num_returns=1)
        return list(done)

    def get(self, ref: Any) -> tuple[np.ndarray, np.ndarray]:
        """A finished task's ``(values, alive)``."""
        return self._ray.get(ref)

    def solve(self, state_nd: np.ndarray, todo: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        """``solve_block`` of each block of ``todo`` on the same ``state_nd`` (a Jacobi
        round, results in the order asked)."""
        return list(self._ray.get([self.submit(i, state_nd) for i in todo]))

    def close(self) -> None:
        """Drop the object-store copies; shut down a Ray this runner started."""
        self._refs.clear()
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False
