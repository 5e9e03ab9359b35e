"""Graph shield for time-varying envelopes with preview (docs/methods.md §6, online re-pruning).

Moved here from the ``mav-corridor`` experiment: :class:`PreviewGraphShield` re-prunes a
hypergraph online as the envelope changes and keeps a valid *anchor* snapshot for the
steps where the state has left the newly pruned set (see the class docstring).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

import numpy as np

from safe_explore.filters.base import Decision, SafetyFilter, as_ranking, validate_state
from safe_explore.filters.graph_shield import GraphShield
from safe_explore.graphs.hypergraph import Hypergraph
from safe_explore.graphs.repruning import OnlinePruner
from safe_explore.spec import SafetySpec

Fallback = Literal["anchor", "none"]


class PreviewGraphShield(SafetyFilter):
    """Graph shield for a time-varying envelope with preview (docs/methods.md §6).

    The env hands the shield the envelope of the current step whenever it changes
    (:meth:`update_envelope`, from ``info["envelope"]``; always at reset); the shield
    re-prunes then (:meth:`OnlinePruner.update`) and decides with a
    :class:`~safe_explore.filters.graph_shield.GraphShield` reading the pruner's current graph:
    the agent's most preferred action among the surviving edges of the state's cell.

    Why an anchor (``fallback="anchor"``): when the envelope shrinks, the state may lie in
    the old surviving set but not in the new one (the viability kernel of a fixed set says
    nothing about a set that moves). Every envelope of the corridor is the intersection of
    the corridor over a preview window of ``H = preview_steps`` steps, so the
    graph pruned for step ``n_a`` keeps the state inside the real walls up to step
    ``n_a + H``. The shield therefore keeps a snapshot of the surviving edges of the graph
    at the last step ``n_a`` at which the state's cell survived (the anchor) and, while the
    state is outside the current surviving set and ``n < n_a + H``, executes an edge that
    survives in the anchor (mode ``"backup"``; ``backup_len`` = steps of guarantee left),
    steering back: the action whose image has the highest minimum level in the current
    graph (survivors count as infinite), then the largest surviving fraction of its image,
    then the agent's ranking. Sound by construction while the anchor is valid. Mode
    ``"stuck"`` (no guarantee; the GraphShield's best-effort action) happens only when the
    anchor expired or the state left the grid. ``fallback="none"`` is the plain re-pruning
    shield: ``"stuck"`` as soon as the state's cell is pruned.

    Attributes:
        reprune_seconds: wall time (s) of every :meth:`OnlinePruner.update` so far.
        n_changes: envelope changes handled so far.
        initial_prune_seconds: time of the first, from-scratch pruning (s).
    """

    name = "graph-shield"

    def __init__(self, graph: Hypergraph, state_dim: int, dims: Sequence[int] = (0, 1),
                 fallback: Fallback = "anchor", preview_steps: int = 0) -> None:
        if not isinstance(graph, Hypergraph):
            raise ValueError(f"graph must be a Hypergraph, got {type(graph).__name__}")
        if fallback not in ("anchor", "none"):
            raise ValueError(f"unknown fallback {fallback!r}; choose 'anchor' or 'none'")
        if int(preview_steps) < 0:
            raise ValueError(f"preview_steps must be >= 0, got {preview_steps}")
        dims = tuple(int(k) for k in dims)
        if len(dims) != graph.ndim or any(not 0 <= k < state_dim for k in dims):
            raise ValueError(f"dims {dims} must pick {graph.ndim} of the {state_dim} state "
                             f"components")
        super().__init__(graph.n_actions, state_dim)
        self.graph = graph
        self.dims = dims
        self.fallback = fallback
        self.name = "graph-shield" if fallback == "anchor" else "graph-shield-plain"
        self.pruner: OnlinePruner | None = None
        self.current: GraphShield | None = None
        self.reprune_seconds: list[float] = []
        self.n_changes = 0
        self.initial_prune_seconds = float("nan")
        self._horizon = int(preview_steps)
        self._step = 0
        self._pending: np.ndarray | None = None  # envelope to re-prune against
        self._awaiting = True  # no envelope yet this episode
        self._anchor_step = -1
        self._anchor_live = False
        self._anchor_edges: np.ndarray | None = None

    @classmethod
    def from_spec(cls, spec: SafetySpec, graph: Hypergraph, fallback: Fallback = "anchor",
                  preview_steps: int = 0) -> PreviewGraphShield:
        """Shield over ``graph`` (built on ``spec.graph_grid``) for ``spec``'s observation."""
        grid = spec.require("graph_grid", "graph-shield")
        if graph.grid.shape != grid.shape:
            raise ValueError(f"graph is over a {graph.grid.shape} grid, the spec's graph_grid "
                             f"is {grid.shape}")
        return cls(graph, spec.observation_dim, spec.graph_dims, fallback, preview_steps)

    def update_envelope(self, envelope: np.ndarray) -> None:
        """The envelope of the current step; the shield re-prunes against it at its next
        :meth:`decide` (so an envelope that arrives with the episode's last step costs
        nothing, and the decision time includes the re-pruning it needs)."""
        mask = np.asarray(envelope, dtype=bool).reshape(-1)
        if mask.shape != (self.graph.n_vertices,):
            raise ValueError(f"envelope has {mask.size} cells, the graph has "
                             f"{self.graph.n_vertices}")
        self._pending = mask
        self._awaiting = False

    def _apply_envelope(self) -> None:
        """Re-prune against the pending envelope (snapshot the anchor first)."""
        mask, self._pending = self._pending, None
        if self.pruner is None:
            t0 = time.perf_counter()
            self.pruner = OnlinePruner(self.graph, mask)
            self.initial_prune_seconds = time.perf_counter() - t0
            self.current = GraphShield(self.pruner, self.dims, self.state_dim)
            return
        if self._anchor_live:
            self._anchor_edges = self.pruner.pruned.alive_edge.copy()
            self._anchor_live = False
        self.reprune_seconds.append(self.pruner.update(mask))
        self.n_changes += 1

    def reset(self, state: np.ndarray) -> None:
        """New episode at step 0; the env's first envelope follows (:meth:`update_envelope`)."""
        validate_state(state, self.state_dim)
        self._step = 0
        self._pending = None  # an envelope left from the last episode's final step
        self._awaiting = True
        self._anchor_step = -1
        self._anchor_live = False
        self._anchor_edges = None

    def _steer(self, cells: np.ndarray, allowed: np.ndarray, ranking: np.ndarray) -> int:
        """Allowed action with the best image in the current graph (class docstring)."""
        g, p = self.graph, self.pruner.pruned
        shape = g.grid.shape
        big = np.iinfo(np.int64).max
        level = np.where(p.level >= 0, p.level.astype(np.int64), big).reshape(shape)
        alive = p.alive_vertex.reshape(shape)
        best_key, best = None, -1
        for rank, a in enumerate(ranking):
            a = int(a)
            if not allowed[a]:
                continue
            lev, frac = -1, -1.0
            for c in cells:
                if not self._anchor_edges[c, a]:
                    continue
                sl = tuple(slice(int(lo), int(hi) + 1)
                           for lo, hi in zip(g.lo[c, a], g.hi[c, a], strict=True))
                lev = max(lev, int(level[sl].min()))
                frac = max(frac, float(alive[sl].mean()))
            key = (-lev, -frac, rank)
            if best_key is None or key < best_key:
                best_key, best = key, a
        return best

    def decide(self, state: np.ndarray, proposal: int | Sequence[int]) -> tuple[int, Decision]:
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        ranking = as_ranking(proposal, self.n_actions)
        if self._awaiting:
            raise RuntimeError("PreviewGraphShield.decide() needs the episode's envelope: "
                               "call reset() and update_envelope(mask) first (the wrapper "
                               "does, from info['envelope'])")
        if self._pending is not None:
            self._apply_envelope()
        step = self._step
        self._step += 1
        cells = self.current.cells(s)
        if cells.size and self.pruner.pruned.alive_edge[cells].any():
            self._anchor_step, self._anchor_live = step, True
        left = self._anchor_step + self._horizon - step if self._anchor_step >= 0 else 0
        if (self.fallback == "anchor" and self._anchor_step != step and left > 0
                and self._anchor_edges is not None and cells.size):
            allowed = self._anchor_edges[cells].any(axis=0)
            if allowed.any():
                act = self._steer(cells, allowed, ranking)
                n_prop = int(np.flatnonzero(ranking == act)[0]) + 1
                ms = (time.perf_counter() - t0) * 1e3
                return act, Decision(int(ranking[0]), act, "backup", n_prop, left, ms, True)
        act, dec = self.current.decide(s, ranking)
        ms = (time.perf_counter() - t0) * 1e3
        return act, replace(dec, decision_ms=ms, backup_len=max(left, 0))
