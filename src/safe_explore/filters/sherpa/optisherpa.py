"""OptiSHERPA: safety assessment as an optimisation over a restricted set (docs/methods.md §5).

Per step, after perceiving and extending ``V`` as SHERPA does:

1. restricted candidate set: the agent's proposal, its ``n_neighbours`` nearest actions in
   action space (Euclidean distance of the action vectors), and the first action of the
   held backup;
2. for each candidate ``a`` with a known-safe ``[s'] = F̄({s}, a)``, all backup candidates
   from ``[s']`` are validated in one batch (no early stop); a candidate's **safety
   metric** is the best, over its valid backups, of the worst :class:`MarginMetric`
   margin along ``[s']`` and the backup's boxes;
3. execute the candidate the agent prefers most (its rank in the agent's ranking) among
   those whose metric reaches ``threshold``;
4. if none reaches it: with perceived risk (``R(s) ≠ ∅``) the **evasion metric** decides
   (the valid candidate whose ``[s']`` lies farthest from the perceived fatal cells),
   otherwise the safest valid candidate. (Project choice: in a room the sensor sees a wall
   almost always, so evasion is kept for the steps where safety is actually at stake.)
5. no candidate has a valid backup: SHERPA's fallback (held backup, recovery, evasive).

The chosen candidate's best backup becomes the held backup, so SHERPA's guarantee holds.

Continuous actions (docs/methods.md §11): the restricted set is made of input vectors:
the proposal ``u_p``, the points ``(1 − λ) u_p + λ r`` (``λ`` in :data:`SEGMENT_STEPS`) on
the segments to its ``n_neighbours`` nearest action-table rows ``r`` and to the held
backup's next input, preferred in order of their distance to ``u_p``. The proposal is
executed unchanged when it reaches the threshold; every executed input passed the same
validation (a valid backup from its predicted box).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_explore.filters.search import nearest_rows, segment_inputs
from safe_explore.filters.sherpa.sherpa import Sherpa, SherpaConfig, first_boxes
from safe_explore.spec import SafetySpec

#: points of each segment from the proposal to a neighbouring row (continuous actions)
SEGMENT_STEPS: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class OptiSherpaConfig(SherpaConfig):
    """SHERPA settings plus ``n_neighbours`` (M), ``threshold`` (normalised margin a
    candidate must reach) and ``evasion`` (let the evasion metric decide under perceived
    risk)."""

    n_neighbours: int = 6
    threshold: float = 0.1
    evasion: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_neighbours < 0:
            raise ValueError("n_neighbours must be >= 0")
        if np.isnan(self.threshold):  # ±inf are meaningful: every / no candidate passes
            raise ValueError(f"threshold must be a margin (±inf allowed), got "
                             f"{self.threshold!r}")


class OptiSherpa(Sherpa):
    """OptiSHERPA (same interfaces as :class:`Sherpa`)."""

    name = "optisherpa"
    config_cls = OptiSherpaConfig

    def __init__(self, spec: SafetySpec, config: OptiSherpaConfig | None = None,
                 seed: int | None = None) -> None:
        super().__init__(spec, config, seed)
        u = self.model.actions
        dist = np.linalg.norm(u[:, None, :] - u[None, :, :], axis=-1)
        #: neighbours[a] = other actions sorted by distance to action a (stable order)
        np.fill_diagonal(dist, np.inf)
        self.neighbours = np.argsort(dist, axis=1, kind="stable")
        self.last_metrics: dict[str, Any] = {}

    def restricted_set(self, ranking: np.ndarray) -> np.ndarray:
        """Proposal, its M nearest neighbours, and the held backup's first action."""
        cfg: OptiSherpaConfig = self.config  # type: ignore[assignment]
        a0 = int(ranking[0])
        cands = [a0, *self.neighbours[a0, : cfg.n_neighbours].tolist()]
        if self.backup.size:
            cands.append(int(self.backup[0]))
        return np.asarray(list(dict.fromkeys(cands)), dtype=np.int64)

    def restricted_inputs(self, u_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous restricted set ``(K, m)`` (module docstring), nearest first, with
        each candidate's action-table row (-1 where it is not a row)."""
        cfg: OptiSherpaConfig = self.config  # type: ignore[assignment]
        held = [int(self.backup[0])] if self.backup.size else []
        rows = nearest_rows(self.model.actions, u_p, cfg.n_neighbours, exclude=held) + held
        cands, row_of = [u_p[None]], [-1]
        lam = np.asarray(SEGMENT_STEPS)
        assert self.input_box is not None  # restricted sets are of continuous proposals
        for r in rows:
            cands.append(segment_inputs(u_p, self.model.actions[r], lam, self.input_box))
            row_of += [-1] * (lam.size - 1) + [r]
        U = np.concatenate(cands)
        order = np.argsort(np.linalg.norm(U - u_p[None], axis=1), kind="stable")
        return U[order], np.asarray(row_of, dtype=np.int64)[order]

    def decide(self, state, proposal):
        t0 = time.perf_counter()
        s, ranking = self._begin(state, proposal)
        cfg: OptiSherpaConfig = self.config
        n = self.state_dim
        s_lo, s_hi = self.spec.state_box(s)  # the measured state's box (state_noise)
        if self.continuous:
            U, row_of = self.restricted_inputs(ranking)
            k = U.shape[0]
            lo1, hi1 = first_boxes(self.model, s_lo, s_hi)(U)
            prefs = np.arange(k)  # nearest to the proposal first (the proposal itself: 0)
        else:
            cands = self.restricted_set(ranking)
            k = cands.size
            lo1, hi1 = self.model.step_arrays(np.broadcast_to(s_lo, (k, n)),
                                              np.broadcast_to(s_hi, (k, n)), cands)
            rank_of = np.empty(self.n_actions, dtype=np.int64)
            rank_of[ranking] = np.arange(ranking.size)
            prefs = rank_of[cands] if ranking.size == self.n_actions else np.where(
                cands == ranking[0], 0, 1 + np.arange(k))
        best_metric, best_backup = self._assess(lo1, hi1)
        valid = np.isfinite(best_metric)
        if not valid.any():
            return self._fallback(s, np.zeros(1, dtype=np.int64) if self.continuous
                                  else ranking, k, t0)
        passing = valid & (best_metric >= cfg.threshold)
        if passing.any():
            choice = int(np.flatnonzero(passing)[np.argmin(prefs[passing])])
        elif cfg.evasion and self.last_risk:
            ev_metric = np.where(valid, self.metric.evasion(lo1, hi1), -np.inf)
            choice = int(np.argmax(ev_metric))
        else:
            choice = int(np.argmax(best_metric))
        self.backup = best_backup[choice]
        self.search.remember(self.backup)
        if self.continuous:
            self.last_metrics = {"candidates": U, "safety": best_metric, "choice": choice}
            mode = "approved" if choice == 0 else "reproposed"
            return self._input_record(ranking, U[choice], mode, k, self.backup.size, t0,
                                      self.last_risk, row=int(row_of[choice]))
        self.last_metrics = {"candidates": cands, "safety": best_metric, "choice": choice}
        mode = "approved" if cands[choice] == ranking[0] else "reproposed"
        return self._record(ranking[0], int(cands[choice]), mode, k, t0)

    def _assess(self, lo1: np.ndarray, hi1: np.ndarray
                ) -> tuple[np.ndarray, list[np.ndarray | None]]:
        """Step 2 for the candidates' first boxes ``(K, n)``: each one's safety metric
        (``-inf`` without a valid backup) and its best backup."""
        k = lo1.shape[0]
        ok1 = self.search.safe_boxes_fused(lo1, hi1)
        best_metric = np.full(k, -np.inf)
        best_backup: list[np.ndarray | None] = [None] * k
        if not ok1.any():
            return best_metric, best_backup
        idx = np.flatnonzero(ok1)
        search = self.search
        if search.controller is None:
            seqs = search.candidates(self.backup)
            c = seqs.shape[0]
            tiled = np.tile(seqs, (idx.size, 1))
        else:  # each box's seeded candidate first, then the shared ones
            rest = search.candidates(self.backup, search.n_candidates - 1)
            c = rest.shape[0] + 1
            seeds = search.seeded(lo1[idx], hi1[idx])
            tiled = np.concatenate([seeds[:, None, :], np.broadcast_to(
                rest, (idx.size, *rest.shape))], axis=1).reshape(idx.size * c, -1)
        ev = search.evaluate(lo1[idx], hi1[idx], tiled,
                             stop_first=False, safe_steps=False)  # box j: j*c..
        L = tiled.shape[1]
        # margins only of the boxes inside valid backups (the rest cannot matter)
        within = np.arange(L)[None, :] < np.maximum(ev.length, 0)[:, None]
        rows, cols = np.nonzero(within)  # row-major: each row's boxes are consecutive
        box_m = self.metric.safety(ev.lo[rows, cols], ev.hi[rows, cols])
        tube_metric: np.ndarray = np.full(ev.length.size, np.inf)
        if rows.size:  # the minimum over each row's boxes (np.minimum.at, segment-wise)
            starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
            tube_metric[rows[starts]] = np.minimum.reduceat(box_m, starts)
        first = self.metric.safety(lo1[idx], hi1[idx])
        tube_metric = np.minimum(tube_metric, np.repeat(first, c))
        tube_metric = np.where(ev.length > 0, tube_metric, -np.inf).reshape(idx.size, c)
        for j, i in enumerate(idx):
            cbest = int(np.argmax(tube_metric[j]))
            if np.isfinite(tube_metric[j, cbest]):
                best_metric[i] = tube_metric[j, cbest]
                row = j * c + cbest
                best_backup[i] = ev.sequences[row, : ev.length[row]].copy()
        return best_metric, best_backup
