"""Graph shield: a safety filter that allows only surviving edges (docs/methods.md §6).

At each step the measured state is mapped to the cell(s) whose closed box contains it
(the components ``state_dims`` of the state, in grid-axis order; a state on a shared face
lies in several cells, and an action is allowed when it survives in any of them, which is
sound because each such cell's image contains the successor). The filter executes the
first action of the agent's ranking that is allowed:

* ``approved``: the first proposal is allowed;
* ``reproposed``: a later proposal of the ranking is allowed (or, if none of the ranking
  is, the allowed action with the lowest index — project choice);
* ``stuck``: the state's cell did not survive, or the state is outside the grid. Best
  effort, no guarantee: among the actions of the cell (the nearest cell, clipped, when
  outside the grid), execute the one whose image has the highest minimum level, then the
  highest mean level (a surviving cell counts as ``max_level + 1``, an out-of-grid image
  scores -1); remaining ties go to the agent's ranking order, then the lowest index.
  ``stuck`` never happens from a surviving cell under a sound model (the invariant of §6).

Decision records follow SHERPA's (:class:`~safe_explore.filters.base.Decision`):
``backup_len`` is 0 (no backup is held), ``risk_perceived`` is True when some action of the
state's cell was vetoed (the envelope constrains the agent here). Works with a fixed
:class:`PrunedGraph` or with an :class:`OnlinePruner` (the shield then always reads the
pruner's current graph).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from safe_explore.filters.base import Decision, SafetyFilter, as_ranking, validate_state
from safe_explore.geometry.tiling import locate, strides
from safe_explore.graphs.pruning import PrunedGraph
from safe_explore.graphs.repruning import OnlinePruner


class GraphShield(SafetyFilter):
    """Shield from a pruned graph (or a live :class:`OnlinePruner`).

    Args:
        pruned: :class:`PrunedGraph` or :class:`OnlinePruner`.
        state_dims: the state components that map to the grid axes (default: the first
            ``d`` components).
        state_dim: length of the state vector (default ``max(state_dims) + 1``).
    """

    name = "graph-shield"

    def __init__(self, pruned: PrunedGraph | OnlinePruner,
                 state_dims: Sequence[int] | None = None, state_dim: int | None = None) -> None:
        if not isinstance(pruned, PrunedGraph | OnlinePruner):
            raise ValueError(f"GraphShield needs a PrunedGraph or OnlinePruner, got "
                             f"{type(pruned).__name__}")
        self.source = pruned
        graph = pruned.graph
        d = graph.ndim
        dims = tuple(range(d)) if state_dims is None else tuple(int(i) for i in state_dims)
        if len(dims) != d:
            raise ValueError(f"state_dims has {len(dims)} entries, the grid has {d} axes")
        if min(dims) < 0 or len(set(dims)) != d:
            raise ValueError(f"state_dims must be distinct non-negative indices, got {dims}")
        n = max(dims) + 1 if state_dim is None else int(state_dim)
        if n <= max(dims):
            raise ValueError(f"state_dim {n} too small for state_dims {dims}")
        super().__init__(graph.n_actions, n)
        self.state_dims = np.asarray(dims, dtype=np.int64)
        self.graph = graph
        self._strides = strides(graph.grid)
        self.n_stuck = 0

    @property
    def pruned(self) -> PrunedGraph:
        """The pruned graph in use (the live one of an :class:`OnlinePruner`)."""
        return self.source.pruned if isinstance(self.source, OnlinePruner) else self.source

    def reset(self, state: np.ndarray) -> None:
        """New episode (the graph is kept; only the state is validated)."""
        validate_state(state, self.state_dim)

    def cells(self, state: np.ndarray) -> np.ndarray:
        """Flat indices of the cells containing the state (empty when outside the grid)."""
        s = validate_state(state, self.state_dim)
        return locate(self.graph.grid, s[self.state_dims])

    def allowed(self, state: np.ndarray) -> np.ndarray:
        """Bool ``(A,)``: actions surviving in a surviving cell that contains the state."""
        p = self.pruned
        cells = self.cells(state)
        if cells.size == 0:
            return np.zeros(self.n_actions, dtype=bool)
        return p.alive_edge[cells].any(axis=0)

    def action_mask(self, state: np.ndarray) -> np.ndarray:
        """The actions :meth:`decide` approves when proposed alone: :meth:`allowed`."""
        return self.allowed(state)

    def decide(self, state, proposal) -> tuple[int, Decision]:
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        ranking = as_ranking(proposal, self.n_actions)
        p = self.pruned
        cells = locate(self.graph.grid, s[self.state_dims])
        allowed = p.alive_edge[cells].any(axis=0) if cells.size else np.zeros(
            self.n_actions, dtype=bool)
        risk = not bool(allowed.all())
        if allowed.any():
            for i, act in enumerate(ranking):
                if allowed[act]:
                    mode = "approved" if i == 0 else "reproposed"
                    return self._record(ranking[0], int(act), mode, i + 1, risk, t0)
            act = int(np.flatnonzero(allowed)[0])
            return self._record(ranking[0], act, "reproposed", ranking.size + 1, risk, t0)
        self.n_stuck += 1
        act = self._evasive(s, cells, ranking)
        return self._record(ranking[0], act, "stuck", ranking.size, True, t0)

    def _evasive(self, s: np.ndarray, cells: np.ndarray, ranking: np.ndarray) -> int:
        """Action whose image has the highest minimum level (module docstring)."""
        g, p = self.graph, self.pruned
        if cells.size == 0:
            grid = g.grid
            idx = np.clip(grid.cell_of(s[self.state_dims]), 0, np.asarray(grid.shape) - 1)
            cells = np.asarray([int(idx @ self._strides)])
        top = p.max_level + 1  # survivors count as one level above every pruned vertex
        lev = np.where(p.level >= 0, p.level, top).astype(np.float64).reshape(g.grid.shape)
        score = np.full((self.n_actions, 2), -1.0)
        for c in cells:
            for a in range(self.n_actions):
                if g.out[c, a]:
                    continue
                sl = tuple(slice(int(lo), int(hi) + 1) for lo, hi in zip(g.lo[c, a], g.hi[c, a],
                                                                         strict=True))
                img = lev[sl]
                score[a] = np.maximum(score[a], (img.min(), img.mean()))
        order = {int(a): i for i, a in reversed(list(enumerate(ranking)))}
        keys = [(-score[a, 0], -score[a, 1], order.get(a, len(order)), a)
                for a in range(self.n_actions)]
        return int(min(keys)[3])

    def _record(self, proposed, action: int, mode, n_props: int, risk: bool, t0: float):
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, int(n_props), 0, ms,
                                bool(risk))
