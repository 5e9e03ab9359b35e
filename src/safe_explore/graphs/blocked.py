"""Pruning in blocks: the vertex grid split into boxes, each pruned with the level engine of
:mod:`~safe_explore.graphs.pruning`, boundaries exchanged until nothing changes (issue 24).

Blocks: the grid is cut along each axis ``k`` into ``blocks[k]`` contiguous index ranges
(the product of those ranges; ``1`` leaves an axis whole). A block's *halo box* is the
smallest index box holding the block and every in-grid image of its vertices' edges; the
*halo* is the halo box minus the block (cells of other blocks its edges can reach).

State: one int32 value per vertex, ``0`` outside the envelope ``E``, :data:`TOP` ("not
pruned yet") for every other cell at the start. Solving block ``B`` (:func:`solve_block`)
builds the local hypergraph over its halo box in which ``B``'s vertices keep their edges
(translated) and halo cells have none and keep their current value, and runs the sweep of
the level engine on it: halo cells of finite value ``L`` enter the level-synchronous
worklist at level ``L`` (runs truncated at each distinct halo level,
:class:`~safe_explore.graphs.pruning.LevelSettings` ``kmax``), halo cells at :data:`TOP`
are never pruned. The block's new values replace its old ones; a block whose halo holds a
cell that changed is solved again. The driver stops when no block is left to solve.

Guarantee (levels too, not only the alive set): the result equals
:func:`~safe_explore.graphs.pruning.prune` bit for bit: ``level``, ``alive_vertex`` and
``alive_edge``. Proof sketch: ``T(x)(v) = max_a (1 + min_{u ∈ img(v,a)} x(u))`` (``1`` for
an image leaving the grid, ``0`` outside ``E``, ``TOP`` = ∞) is monotone and has one fixed
point, the levels of :func:`prune` (pruning.py's docstring). A block solve returns the
unique solution on ``B`` given its halo, monotone in the halo; starting from the top, every
state is ``≥`` the true levels (the true levels solve every block given a true halo) and
the states decrease, so the integers settle; when no block changes, every vertex satisfies
``x = T(x)``, so ``x`` is the fixed point. The alive edges are those of each block's last
solve, made with the final halo: an edge lives iff its source survives and its image holds
no cell of finite value, exactly as in the global sweep. Any order of the solves (one after
another with the newest state, or a round's dirty blocks as Ray tasks, each sent the state
of the moment it is sent, results applied as they come back) gives the same result; only
the number of solves differs. With tasks in flight the argument needs two rules the
driver keeps: a block is never in flight twice (so its values are written in the order of
its halo snapshots, each lower than the last), and a block whose halo changes while its
task is out is solved again in the next round (so the last solve saw the final halo).

Memory: a solve holds one halo box's local graph (look-up matrices, reverse index, engine
scratch: about the in-memory engine's bytes per vertex over the halo box). The driver holds
the state (int32, 4 B per vertex) and the alive bitmask (1–8 B per vertex, 2 B for 9
actions) of the whole grid, nothing else per vertex: the envelope is carried by the state
(``0`` iff outside ``E``; given as a predicate it is evaluated block by block). With a
:class:`~safe_explore.graphs.block_store.BlockStore` source the look-up matrices stay on
disk (memory-mapped chunk files, one block read at a time); with a
:class:`~safe_explore.graphs.block_generate.GeneratedBlocks` source they are generated in
the solve and never stored (10^9 vertices of the 4-D quadrotor: 6 GB on the driver).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.io import (
    CorruptFileError,
    atomic_write_text,
    atomic_write_with,
    verify_checksum,
    with_checksum,
)

from .block_generate import GeneratedBlocks, block_envelope
from .block_solve import TOP, Block, BlockSource, _halo_values, block_layout, halo_box, solve_block
from .hypergraph import Hypergraph
from .io import array_sha256
from .pruning import (
    LEVEL_ALIVE,
    PrunedGraph,
    alive_dtype,
    as_envelope,
    unpack_alive,
)

logger = logging.getLogger(__name__)


__all__ = ["TOP", "Block", "BlockedResult", "BlockSource", "GeneratedBlocks", "GraphBlocks",
           "block_layout", "halo_box", "prune_blocked", "prune_blocks", "solve_block"]



class GraphBlocks:
    """Blocks of an in-memory :class:`Hypergraph` (copies of its rows per block)."""

    def __init__(self, graph: Hypergraph, blocks: Sequence[int]) -> None:
        if not isinstance(graph, Hypergraph):
            raise ValueError(f"GraphBlocks needs a Hypergraph, got {type(graph).__name__}")
        self.graph = graph
        self.grid = graph.grid
        self.shape = tuple(graph.grid.shape)
        self.n_actions = graph.n_actions
        self.blocks = block_layout(self.shape, blocks)
        self._halo = [halo_box(b, *self.arrays(b.index)) for b in self.blocks]

    def halo(self, i: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``(start, stop)`` of block ``i``'s halo box."""
        return self._halo[i]

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``lo, hi (n, A, d)``, ``out (n, A)`` of block ``i`` in its C order."""
        g, b = self.graph, self.blocks[i]
        a, d = g.n_actions, g.ndim
        lo = np.ascontiguousarray(g.lo.reshape(self.shape + (a, d))[b.slices]).reshape(-1, a, d)
        hi = np.ascontiguousarray(g.hi.reshape(self.shape + (a, d))[b.slices]).reshape(-1, a, d)
        out = np.ascontiguousarray(g.out.reshape(self.shape + (a,))[b.slices]).reshape(-1, a)
        return lo, hi, out


# --- the driver -------------------------------------------------------------------------------
@dataclass
class BlockedResult:
    """Outcome of :func:`prune_blocks`.

    ``level``: int32 ``(V,)`` as :attr:`PrunedGraph.level` (:data:`LEVEL_ALIVE` for
    survivors); ``alive``: the alive-action bitmask ``(V, words)``; ``rounds``: passes of
    the driver; ``solves``: block solves in all.
    """

    level: np.ndarray
    alive: np.ndarray
    rounds: int
    solves: int

    @property
    def alive_vertex(self) -> np.ndarray:
        """Surviving vertices, bool ``(V,)``."""
        return self.level == LEVEL_ALIVE

    def alive_edge(self, n_actions: int) -> np.ndarray:
        """Surviving edges, bool ``(V, n_actions)``."""
        e = np.empty((self.level.size, n_actions), dtype=bool)
        unpack_alive(self.alive, e)
        return e

    def to_pruned(self, graph: Hypergraph, envelope: Any) -> PrunedGraph:
        """The :class:`PrunedGraph` of ``graph`` (the graph the blocks came from)."""
        env = as_envelope(graph.grid, envelope)
        return PrunedGraph(graph, env, self.alive_vertex, self.alive_edge(graph.n_actions),
                           self.level)


def _boxes_meet(a0, a1, b0, b1) -> bool:
    return all(x0 < y1 and y0 < x1 for x0, x1, y0, y1 in zip(a0, a1, b0, b1, strict=True))


def _readers(source: BlockSource) -> list[list[int]]:
    """``readers[i]``: the other blocks whose halo box meets block ``i``."""
    bl = source.blocks
    halos = [source.halo(b.index) for b in bl]
    return [[j for j, (h0, h1) in enumerate(halos) if j != b.index
             and _boxes_meet(b.start, b.stop, h0, h1)] for b in bl]


def _exchange(source: BlockSource, readers: list[list[int]], i: int,
              changed: np.ndarray) -> set[int]:
    """The boundary exchange: the blocks that must be solved again because cells of block
    ``i`` changed (``changed``: bool, block ``i``'s shape): those whose halo box holds one."""
    b = source.blocks[i]
    dirty = set()
    for j in readers[i]:
        h0, h1 = source.halo(j)
        sl = tuple(slice(max(s, x) - s, min(t, y) - s)
                   for s, t, x, y in zip(b.start, b.stop, h0, h1, strict=True))
        if changed[sl].any():
            dirty.add(j)
    return dirty


def _apply(state_nd, alive_nd, block: Block, bval, balive) -> np.ndarray:
    """Write a block's solve into the state; returns its changed cells (block-shaped)."""
    new = bval.reshape(block.shape)
    old = state_nd[block.slices]
    changed = new != old
    old[...] = new
    alive_nd[block.slices] = balive.reshape(block.shape + (balive.shape[1],))
    return changed


def _initial_state(source: BlockSource, envelope: Any) -> np.ndarray:
    """int32 ``(V,)``: :data:`TOP` in ``E``, ``0`` outside (no copy of the envelope kept).

    ``envelope``: bool ``(V,)`` or grid-shaped, or a pointwise predicate on cell centres
    (``fn(centres (n, d)) -> bool (n,)``), evaluated block by block (needs ``source.grid``)."""
    shape = tuple(source.shape)
    n = int(np.prod(shape))
    if callable(envelope) and not isinstance(envelope, np.ndarray):
        grid = getattr(source, "grid", None)
        if not isinstance(grid, Grid):
            raise ValueError("an envelope predicate needs a source with a grid "
                             f"({type(source).__name__} has none): pass a bool mask")
        state = np.empty(n, dtype=np.int32)
        state_nd = state.reshape(shape)
        for b in source.blocks:
            inside = block_envelope(grid, b, envelope).reshape(b.shape)
            state_nd[b.slices] = np.where(inside, np.int32(TOP), np.int32(0))
        return state
    e = np.asarray(envelope)
    if e.dtype != np.bool_:
        raise ValueError(f"envelope must be a boolean mask or a predicate, got dtype {e.dtype}")
    if e.shape == shape:
        e = e.reshape(-1)
    if e.shape != (n,):
        raise ValueError(f"envelope must have shape ({n},) or {shape}, got {e.shape}")
    return np.where(e, np.int32(TOP), np.int32(0))


def _block_env(state_nd: np.ndarray, b: Block) -> np.ndarray:
    """The envelope on block ``b`` (its C order): a cell is outside ``E`` iff its state is 0
    (in ``E`` it is :data:`TOP` or a level ``>= 1``), so the state carries the envelope."""
    return np.ascontiguousarray(state_nd[b.slices] != 0).reshape(-1)


# --- checkpoints --------------------------------------------------------------------------
CHECKPOINT_FORMAT = "safe_explore.graphs.blocked_checkpoint"
#: 2: ``progress.json`` checksummed (``sha256``), the arrays' SHA-256 in it, halo-pass saves
CHECKPOINT_VERSION = 2


def _source_key(source: BlockSource, env_digest: str) -> dict[str, Any]:
    fp = getattr(source, "fingerprint", None)
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "shape": list(source.shape), "n_actions": int(source.n_actions),
            "blocks": [[list(b.start), list(b.stop)] for b in source.blocks],
            "source": fp() if callable(fp) else type(source).__name__,
            "envelope_sha256": env_digest}


def _env_digest(state: np.ndarray) -> str:
    return hashlib.sha256(np.packbits(state != 0).data).hexdigest()


Halos = Sequence["tuple[Sequence[int], Sequence[int]] | None"]


def _save_checkpoint(path: Path, key: dict[str, Any], state: np.ndarray | None,
                     alive: np.ndarray | None, rounds: int, solves: int, dirty: set[int],
                     halos: Halos) -> None:
    """Write a checkpoint: the state after a finished round, or between two solves of a
    round (``dirty``: every block still to solve, those in flight included), or, with
    ``state=None``, during the halo pass (``halos``: the boxes found so far, None for the
    others; nothing else has changed from the initial state then).

    Arrays first (names new to this save, each ``.npy`` written atomically and its
    SHA-256 recorded), then ``progress.json`` naming them, checksummed and renamed into
    place atomically, then the older arrays are removed: a run stopped at any moment
    leaves the last complete checkpoint."""
    path.mkdir(parents=True, exist_ok=True)
    names: dict[str, str] = {}
    digests: dict[str, str] = {}
    if state is not None and alive is not None:
        tag = f"r{rounds}.s{solves}"
        names = {"state": f"state.{tag}.npy", "alive": f"alive.{tag}.npy"}
        for k, arr in (("state", state), ("alive", alive)):
            atomic_write_with(path / names[k], functools.partial(_save_npy, arr))
            digests[k] = array_sha256(k, arr)
    prog = dict(key, phase="halos" if state is None else "rounds", rounds=rounds,
                solves=solves, dirty=sorted(dirty), files=names, arrays_sha256=digests,
                halos=[None if h is None else [list(h[0]), list(h[1])] for h in halos])
    atomic_write_text(path / "progress.json", json.dumps(with_checksum(prog), sort_keys=True))
    for f in path.glob("*.r*.npy"):
        if f.name not in names.values():
            f.unlink(missing_ok=True)


def _save_npy(arr: np.ndarray, fh: Any) -> None:
    np.save(fh, arr, allow_pickle=False)


def _load_checkpoint(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The checkpoint in ``path`` (None if there is none). ValueError if it is another
    run's (source, layout or envelope differ: the key names which);
    :class:`~safe_explore.io.CorruptFileError` if ``progress.json`` or an array does not
    match its checksum."""
    pfile = path / "progress.json"
    if not pfile.is_file():
        return None
    try:
        prog = json.loads(pfile.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CorruptFileError(pfile, f"the checkpoint's progress file is not JSON ({exc})") \
            from exc
    if isinstance(prog, dict) and prog.get("version") != key["version"]:
        raise ValueError(f"checkpoint {path} has format version {prog.get('version')!r}, "
                         f"this version reads {key['version']}: remove it or pass another "
                         "directory")
    verify_checksum(prog, pfile, "the checkpoint's progress file")
    for k, v in key.items():
        if prog.get(k) != v:
            raise ValueError(f"checkpoint {path} is for another run ({k} differs: "
                             f"{_short(prog.get(k))} there, {_short(v)} here): remove it "
                             "or pass another directory")
    for k, name in prog["files"].items():
        arr = np.load(path / name, allow_pickle=False)
        if array_sha256(k, arr) != prog["arrays_sha256"][k]:
            raise CorruptFileError(path / name, "the checkpoint's array does not match its "
                                   "SHA-256 in progress.json (modified or corrupt)")
        prog[k] = arr
    return prog


def _short(v: Any) -> str:
    t = json.dumps(v)
    return t if len(t) <= 60 else t[:57] + "..."


def _known_halos(source: BlockSource) -> list[Any]:
    """Each block's halo box if known without generating it, else None."""
    known = getattr(source, "known_halos", None)
    if callable(known):
        return list(known())
    return [source.halo(b.index) for b in source.blocks]


def _unfinished(dirty: set[int], queue: list[int], pending: dict[Any, int]) -> set[int]:
    """The blocks a mid-round Ray checkpoint must resume with: those marked dirty, those
    not sent yet and those in flight (their results are lost with the run)."""
    return set(dirty) | set(queue) | set(pending.values())


def _window(runner: Any, window: int | None) -> int:
    if window is None:
        return max(1, 2 * runner.n_cpus)
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window must be None or an integer >= 1, got {window!r}")
    return int(window)


def prune_blocks(source: BlockSource, envelope: Any, *, ray: bool = False,
                 max_rounds: int | None = None, window: int | None = None,
                 checkpoint: str | os.PathLike | None = None,
                 checkpoint_every: float = 600.0, runner: Any = None) -> BlockedResult:
    """Prune the graph of ``source`` against ``envelope`` in blocks, to the fixed point of
    :func:`~safe_explore.graphs.pruning.prune` (same levels, alive vertices and edges;
    module docstring).

    ``envelope``: bool ``(V,)`` or grid-shaped, or a pointwise predicate on cell centres
    (evaluated block by block, for a source with a ``grid``: no ``V``-sized mask is made).
    ``ray=False``: one process, blocks solved one after another with the newest state;
    ``ray=True``: a round's dirty blocks are solved as Ray tasks
    (:mod:`~safe_explore.graphs.blocked_ray`; needs the ``[distributed]`` extra), at most
    ``window`` in flight (None: twice the cluster's CPUs), each sent the newest state; a
    block changed by a result while in flight is solved again in the next round.
    ``max_rounds``: RuntimeError when the exchange has not settled after that many rounds
    (None: no limit; it always settles, each round lowering some value).

    ``checkpoint``: a directory where progress is written (atomically, checksummed) and
    from which a run of the same source, layout and envelope resumes (another run's
    checkpoint is refused with a ValueError naming what differs). Written: after each
    finished round; during the halo pass of a source that finds its halo boxes by
    generating its blocks (:class:`GeneratedBlocks`: one generation per block before round
    1), once ``checkpoint_every`` seconds have passed since the last write, the boxes found
    so far (resumed: only the others are generated); between two solves of a round, once
    ``checkpoint_every`` seconds have passed, the state and the blocks still to solve (on
    Ray: checked after each completed window of tasks; the blocks not sent yet and those in
    flight count as still to solve). A resumed run continues with those blocks; the fixed
    point does not depend on the order of solves, so the result is the same bit for bit
    (the round and solve counts may differ). ``checkpoint_every``: seconds ``>= 0`` (0: a
    write at every opportunity). ``runner``: another executor with the Ray runner's
    interface (``n_cpus``, ``submit(i, state_nd)``, ``wait(refs)``, ``get(ref)``; optional
    ``prepare(window, on_halo)``, ``close()``), run like ``ray=True``.

    Driver memory: the state (int32, 4 B per vertex; it also carries the envelope: 0 iff
    outside ``E``) and the alive bitmask (1–8 B per vertex, 2 B for 9 actions), plus
    ``window`` halo boxes of int32 in flight."""
    shape = tuple(source.shape)
    if max_rounds is not None and (isinstance(max_rounds, bool) or int(max_rounds) < 1):
        raise ValueError(f"max_rounds must be None or an integer >= 1, got {max_rounds!r}")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int | float) \
            or not checkpoint_every >= 0:
        raise ValueError(f"checkpoint_every must be a number of seconds >= 0, got "
                         f"{checkpoint_every!r}")
    state = _initial_state(source, envelope)
    wdt, nw = alive_dtype(source.n_actions)
    alive = np.zeros((state.size, nw), dtype=wdt)
    dirty = set(range(len(source.blocks)))
    rounds = solves = 0
    ck = None if checkpoint is None else Path(checkpoint)
    key: dict[str, Any] = {}
    if ck is not None:
        key = _source_key(source, _env_digest(state))
        prog = _load_checkpoint(ck, key)
        if prog is not None:
            if prog["phase"] == "rounds":
                state[...] = prog["state"]
                alive[...] = prog["alive"]
                rounds, solves, dirty = prog["rounds"], prog["solves"], set(prog["dirty"])
            if hasattr(source, "set_halo"):
                for i, h in enumerate(prog["halos"]):
                    if h is not None:
                        source.set_halo(i, h[0], h[1])
            logger.info("blocked pruning: resumed from %s (%s, after round %d, %d solves)",
                        ck, prog["phase"], rounds, solves)
    state_nd = state.reshape(shape)
    alive_nd = alive.reshape(shape + (nw,))
    saved = [time.monotonic()]

    def save_halos(force: bool = False) -> None:
        """During the halo pass: the boxes found so far, when due."""
        if ck is not None and (force or time.monotonic() - saved[0] >= checkpoint_every):
            _save_checkpoint(ck, key, None, None, 0, 0, dirty, _known_halos(source))
            saved[0] = time.monotonic()

    def save_state(n_rounds: int, n_solves: int, todo: set[int], force: bool = False) -> None:
        """The state and the blocks still to solve, when due (or ``force``)."""
        if ck is not None and (force or time.monotonic() - saved[0] >= checkpoint_every):
            _save_checkpoint(ck, key, state, alive, n_rounds, n_solves, todo,
                             [source.halo(b.index) for b in source.blocks])
            saved[0] = time.monotonic()

    owned = False
    if ray:
        if runner is not None:
            raise ValueError("pass ray=True or a runner, not both")
        from .blocked_ray import RayBlockRunner

        runner, owned = RayBlockRunner(source), True
    try:
        _halo_pass(source, runner, None if runner is None else _window(runner, window),
                   save_halos)
        readers = _readers(source)
        while dirty:
            if max_rounds is not None and rounds >= max_rounds:
                raise RuntimeError(f"blocked pruning did not settle in {max_rounds} rounds "
                                   f"({len(dirty)} blocks still to solve)")
            rounds += 1
            todo = sorted(dirty)
            if runner is not None:
                base, now = solves, rounds
                solves += _ray_round(
                    runner, source, readers, todo, dirty, state_nd, alive_nd,
                    _window(runner, window),
                    lambda done, rest, b=base, k=now: save_state(k - 1, b + done, rest))
            else:
                for i in todo:  # Gauss-Seidel: each solve sees the newest state
                    dirty.discard(i)  # (marked by a solve earlier in this round: seen now)
                    b = source.blocks[i]
                    h0, h1 = source.halo(i)
                    lo, hi, out = source.arrays(i)
                    r = solve_block(lo, hi, out, _block_env(state_nd, b), b.start, b.stop, h0,
                                    _halo_values(state_nd, h0, h1))
                    del lo, hi, out
                    solves += 1
                    dirty |= _exchange(source, readers, i, _apply(state_nd, alive_nd, b, *r))
                    if dirty:  # mid-round: resumed as a round over ``dirty`` (this one's rest)
                        save_state(rounds - 1, solves, dirty)
            save_state(rounds, solves, dirty, force=True)
    finally:
        if owned:
            runner.close()
    state[state == TOP] = LEVEL_ALIVE
    logger.info("blocked pruning: %d blocks, %d rounds, %d solves", len(source.blocks),
                rounds, solves)
    return BlockedResult(state, alive, rounds, solves)


def _halo_pass(source: BlockSource, runner: Any, window: int | None,
               save: Any) -> None:
    """Find the halo boxes a source does not know yet (:meth:`GeneratedBlocks.
    missing_halos`: each found by generating the block), one after another or by the
    runner's ``prepare`` (Ray tasks, ``window`` in flight); ``save()`` is called after each
    box is recorded (it writes a checkpoint when one is due) and ``save(True)`` at the end.
    A source without ``missing_halos`` knows its boxes already (or finds them when asked)."""
    missing = getattr(source, "missing_halos", None)
    if not callable(missing) or not missing():
        return
    if runner is not None and hasattr(runner, "prepare"):
        runner.prepare(window, on_halo=save)
    else:
        for i in missing():
            source.halo(i)
            save()
    save(True)


def _ray_round(runner: Any, source: BlockSource, readers: list[list[int]], todo: list[int],
               dirty: set[int], state_nd: np.ndarray, alive_nd: np.ndarray,
               window: int, save: Any = None) -> int:
    """One round on Ray: the blocks of ``todo`` sent with the newest state, at most
    ``window`` in flight; ``dirty`` is left holding the blocks to solve next round (those
    changed after their task was sent). After each completed window of results (``window``
    applied since the last call) ``save(done, still_to_solve)`` is called (it writes a
    mid-round checkpoint when one is due; :func:`_unfinished`). Returns the solves made."""
    pending: dict[Any, int] = {}
    queue = list(reversed(todo))
    done_n = since = 0
    while queue or pending:
        while queue and len(pending) < window:
            i = queue.pop()
            dirty.discard(i)  # its task sees every change applied so far
            pending[runner.submit(i, state_nd)] = i
        for ref in runner.wait(list(pending)):
            i = pending.pop(ref)
            bval, balive = runner.get(ref)
            done_n += 1
            since += 1
            dirty |= _exchange(source, readers, i,
                               _apply(state_nd, alive_nd, source.blocks[i], bval, balive))
        if save is not None and since >= window and (queue or pending):
            since = 0
            save(done_n, _unfinished(dirty, queue, pending))
    return done_n


def prune_blocked(graph: Hypergraph, envelope: Any, blocks: Sequence[int], *,
                  ray: bool = False) -> PrunedGraph:
    """:func:`prune` of an in-memory ``graph`` computed in ``blocks`` (counts per axis):
    the same :class:`PrunedGraph`, bit for bit (module docstring)."""
    res = prune_blocks(GraphBlocks(graph, blocks), envelope, ray=ray)
    return res.to_pruned(graph, envelope)
