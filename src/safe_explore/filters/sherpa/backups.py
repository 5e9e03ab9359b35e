"""Backup candidates and their batched validation (docs/methods.md §3).

A *backup* from a box ``[s0]`` is an action sequence ``b = (b_1..b_L)``,
``L_min ≤ L ≤ L_max``, whose predicted boxes ``[s_j] = F̄([s_{j-1}], b_j)`` are all
known-safe and inside the state limits, and whose last box is ε-close to the visited
safe set. Candidates (project choice, random search) come in this order:

0. when the spec declares a backup controller (``SafetySpec.backup_controller``, state ->
row of the action table), the filter's ``seed_controller`` is on and the search knows its
start box: the rows that controller
produces along a closed loop from the start box's centre (:meth:`BackupSearch.seeded`:
the controller's own nominal rollout when it offers ``rollout_rows(states, horizon)``,
else the controller applied to the centre of each box the bounding model predicts along
the sequence), 1. the tail of the held backup (``b^k[1:]``), 2. every constant action
sequence, 3. a library of recent successful backups, 4. single-action perturbations of the
held backup, 5. random piecewise-constant sequences.

Candidate 0 is a project choice beyond the dissertation (which draws candidates at
random): an attitude vehicle brakes by a closed-loop manoeuvre (tilt against the velocity,
then level) that constant or random piecewise-constant sequences rarely are. It is put
first so that, when valid, it is the backup SHERPA holds (and executes when nothing is
approved), and it is validated by the same sound box test as every other candidate: it is
never trusted unverified (``tests/test_sherpa_planar_backups.py``).

All candidates are rolled out as one batch; a candidate's backup is its shortest valid
prefix. Sequences are padded to ``L_max`` by repeating their last action. For an
interval-linear model, the planar quadrotor's enclosure (Numba backend) and a piecewise
interval-linear model on its compiled path (also when the run-time monitor has inflated it)
the rollout and the validation are one fused kernel that stops each candidate at its
verdict (:mod:`~safe_explore.filters.sherpa.validation`, :func:`fused_rollout`); other
models are rolled out whole first. Both give the same verdicts and the same computed
boxes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from safe_explore.boxes import Box
from safe_explore.filters.search import repeat_rows
from safe_explore.filters.sherpa.closeness import VisitedSet
from safe_explore.filters.sherpa.validation import (
    NO_CUT,
    NO_LINEAR,
    NO_PIECEWISE,
    NO_QUADROTOR,
    NO_ROLLOUT,
    ROLL_LINEAR,
    ROLL_PIECEWISE,
    ROLL_QUADROTOR,
    Rollout,
    cut_widths,
)
from safe_explore.filters.sherpa.validation import validate_tubes as _validate_tubes
from safe_explore.geometry.grid import INDEX_TOL
from safe_explore.models.base import BoundingModel
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel
from safe_explore.models.planar_quadrotor_model import PlanarQuadrotorModel
from safe_explore.perception.knowledge_map import KnowledgeMap

#: the fused kernel, called with the rollout tuples star-unpacked (``Rollout``: their length
#: depends on the model kind, which the type checker cannot count against the signature)
validate_tubes: Callable[..., None] = _validate_tubes

#: probability that a random candidate switches action at a step (candidates, item 5)
P_SWITCH = 0.3


@nb.njit(cache=True)
def _piecewise_constant(u, draws, p_switch, out):
    """``out[r, j] = draws[r, i]`` for the last ``i <= j`` with ``i = 0`` or
    ``u[r, i] < p_switch``: sequences ``(R, L)`` that switch action where a uniform draw
    ``u`` falls below ``p_switch``."""
    for r in range(u.shape[0]):
        cur = draws[r, 0]
        out[r, 0] = cur
        for j in range(1, u.shape[1]):
            if u[r, j] < p_switch:
                cur = draws[r, j]
            out[r, j] = cur


def fused_rollout(model: BoundingModel) -> tuple[int, tuple, bool] | None:
    """``(roll, step arguments, widening)`` of :func:`validate_tubes` when ``model``'s
    rollout can be fused with the validation (its boxes computed by the model's own
    compiled step, bit for bit): an interval-linear model, the planar quadrotor's
    enclosure on its Numba backend, whose rollout (and, for the quadrotor, ``step_inputs``
    and ``step_arrays``) a subclass does not override, or a piecewise model on its
    compiled path whose ``step_arrays`` and rollout a subclass does not override, also
    wrapped in the run-time monitor's :class:`~safe_explore.models.inflated.InflatedModel`
    (exactly that class: each step the base's, grown by the pads and rounded outward);
    None otherwise (the model is rolled out whole first). ``widening``: no component of
    a box is narrower than the box it came from (the quadrotor's enclosure: every
    component of the image is the component's own interval plus other intervals, rounded
    outward; a linear model may contract, and so may a piecewise one), so a too-wide box
    ends a scan
    (:func:`~safe_explore.filters.sherpa.validation.cut_widths`)."""
    cls = type(model)
    if isinstance(model, LinearIntervalModel) and (
            cls.rollout_arrays is LinearIntervalModel.rollout_arrays):
        return ROLL_LINEAR, (*model.kernel_arrays(), *NO_QUADROTOR, *NO_PIECEWISE), False
    if (isinstance(model, PlanarQuadrotorModel) and model.backend == "numba"
            and cls.rollout_arrays is BoundingModel.rollout_arrays
            and cls.step_arrays is BoundingModel.step_arrays
            and cls.step_inputs is PlanarQuadrotorModel.step_inputs):
        return (ROLL_QUADROTOR, (*NO_LINEAR, model.actions, model._consts, model.substeps,
                                 *NO_PIECEWISE), True)
    pads = NO_PIECEWISE[-1]
    if isinstance(model, InflatedModel) and cls is InflatedModel:
        pads = np.stack([model.pad_lo, model.pad_hi]).astype(np.float64)
        model = model.base
        cls = type(model)
    if (isinstance(model, PiecewiseIntervalModel)
            and cls.step_arrays is PiecewiseIntervalModel.step_arrays
            and cls.rollout_arrays is PiecewiseIntervalModel.rollout_arrays):
        ka = model.kernel_arrays()
        if ka is not None:
            return (ROLL_PIECEWISE, (*NO_LINEAR[:4], *ka[9:], *NO_QUADROTOR, *ka[:9], pads),
                    False)
    return None


def pad(seq: np.ndarray, horizon: int) -> np.ndarray:
    """Pad (or cut) a non-empty sequence to ``horizon`` by repeating its last action."""
    seq = np.asarray(seq, dtype=np.int64)
    if seq.size >= horizon:
        return seq[:horizon]
    return np.concatenate([seq, np.full(horizon - seq.size, seq[-1], dtype=np.int64)])


@dataclass
class BackupEvaluation:
    """Result of validating candidates from one start box.

    ``lo, hi``: predicted boxes ``(C, L, n)``, each candidate's at least up to its verdict
    (its backup's last box, or its first box that is not safe); later boxes, and those of
    candidates not scanned, may be the whole space ``[-inf, inf]`` (not computed: the fused
    linear kernel stops there; a sound enclosure on which every check fails);
    ``length``: ``(C,)`` shortest valid backup length (0 = none; -1 = not scanned because
    an earlier candidate was valid and the search stopped there); ``safe_steps``: ``(C,)``
    leading known-safe boxes.
    """

    sequences: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    length: np.ndarray
    safe_steps: np.ndarray

    def first_valid(self) -> int | None:
        """Index of the first candidate with a valid backup (None: none)."""
        idx = np.flatnonzero(self.length > 0)
        return int(idx[0]) if idx.size else None

    def backup(self, c: int) -> np.ndarray:
        """The valid backup of candidate ``c`` (its first ``length[c]`` actions)."""
        return self.sequences[c, : self.length[c]].copy()


class BackupSearch:
    """Generates candidate backups and validates them in one batch.

    Args:
        model: the bounding model.
        knowledge_map: map of the perceived sub-space.
        perceived_dims: state components the map covers.
        state_limits: box of admissible states (e.g. speed limits); may hold ``±inf``.
        visited: the visited safe set ``V``.
        horizon: ``L_max``; ``min_length``: ``L_min``.
        n_candidates: candidates per search (``C``); ``library_size``: stored backups.
        rng: the filter's generator.
        controller: the spec's backup controller (candidate 0 of the module docstring), or
            None (no seeded candidate).
    """

    def __init__(self, model: BoundingModel, knowledge_map: KnowledgeMap,
                 perceived_dims: tuple[int, ...], state_limits: Box, visited: VisitedSet,
                 horizon: int, min_length: int, n_candidates: int, library_size: int,
                 rng: np.random.Generator,
                 controller: Callable[[np.ndarray], int] | None = None) -> None:
        if horizon < 1 or not 1 <= min_length <= horizon:
            raise ValueError("need 1 <= min_length <= horizon")
        if n_candidates < 1:
            raise ValueError("n_candidates must be positive")
        self.model = model
        self.map = knowledge_map
        self.dims = np.asarray(perceived_dims, dtype=np.int64)
        self.limits = state_limits
        self.visited = visited
        self.horizon = int(horizon)
        self.min_length = int(min_length)
        self.n_candidates = int(n_candidates)
        self.library: deque[np.ndarray] = deque(maxlen=int(library_size))
        self._library_padded = np.empty((0, self.horizon), dtype=np.int64)
        self.rng = rng
        self.controller = controller
        self._rollout_rows = getattr(controller, "rollout_rows", None)
        na = model.n_actions
        self._constant = np.repeat(np.arange(na, dtype=np.int64)[:, None], self.horizon, axis=1)
        self._cut: np.ndarray | None = None  # cut_widths, once
        self._held_key: np.ndarray | None = None  # the held array _held_pads was built from
        self._held_pads: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        self._fused_of: BoundingModel | None = None  # the model _fused was derived from
        self._fused: tuple[int, tuple, bool] | None = None
        self._fixed_key: np.ndarray | None = None  # the _library_padded _fixed was built from
        self._fixed = self._constant
        g = knowledge_map.grid
        self._grid_args = (g.origin, g.cell_size, np.asarray(g.shape, dtype=np.int64))
        self._sat: tuple[np.ndarray | None, np.ndarray, np.ndarray] = (
            None, np.zeros(0, np.int32), np.zeros(0, np.int64))

    def clear(self) -> None:
        """Forget the stored backups (the library)."""
        self.library.clear()
        self._library_padded = np.empty((0, self.horizon), dtype=np.int64)

    def remember(self, backup: np.ndarray) -> None:
        """Store a successful backup in the library (skipping a repeat of the newest)."""
        if self.library and np.array_equal(self.library[-1], backup):
            return
        self.library.append(backup)
        # newest first; the deque dropped its oldest (the last row) when full
        self._library_padded = np.concatenate([pad(backup, self.horizon)[None],
                                               self._library_padded])[: len(self.library)]

    # --- candidates ----------------------------------------------------------------------
    def seeded(self, lo0: np.ndarray, hi0: np.ndarray) -> np.ndarray:
        """Candidate 0 (module docstring) from each start box ``lo0, hi0`` ``(K, n)`` (or
        ``(n,)``): ``(K, L_max)`` rows of the action table. ValueError when there is no
        controller or it returns a row outside the table."""
        if self.controller is None:
            raise ValueError("no backup controller: the spec declares none")
        n, L, na = self.model.state_dim, self.horizon, self.model.n_actions
        lo = np.asarray(lo0, dtype=np.float64).reshape(-1, n)
        hi = np.asarray(hi0, dtype=np.float64).reshape(-1, n)
        centre = 0.5 * (lo + hi)
        if self._rollout_rows is not None:  # the controller's own nominal closed loop
            rows = np.asarray(self._rollout_rows(centre, L), dtype=np.int64)
        else:  # the controller at the centre of each box the bounding model predicts
            rows = np.empty((lo.shape[0], L), dtype=np.int64)
            for k in range(lo.shape[0]):
                blo, bhi = lo[k:k + 1], hi[k:k + 1]
                for j in range(L):
                    a = int(self.controller(0.5 * (blo[0] + bhi[0])))
                    if not 0 <= a < na:
                        break
                    rows[k, j] = a
                    if j + 1 < L:
                        blo, bhi = self.model.step_arrays(blo, bhi, rows[k, j:j + 1])
                else:
                    continue
                raise ValueError(f"the backup controller returned row {a}, outside the "
                                 f"action table 0..{na - 1}")
        if rows.shape != (lo.shape[0], L) or (rows < 0).any() or (rows >= na).any():
            raise ValueError(f"the backup controller's rollout_rows gave rows of shape "
                             f"{rows.shape} (need {(lo.shape[0], L)}) or outside the action "
                             f"table 0..{na - 1}")
        return rows

    def candidates(self, held: np.ndarray, n: int | None = None,
                   start: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``(C, L_max)`` candidate sequences (see module docstring for the order).

        ``start``: the start box ``(lo, hi)`` ``(n,)``; with it and a controller, row 0
        is the seeded candidate (:meth:`seeded`) and the other ``C - 1`` follow as
        without it. Random draws, in this order: the perturbed actions, their positions,
        the switch draws and the actions of the random sequences (each sequence switches
        action at a step with probability :data:`P_SWITCH`)."""
        n = self.n_candidates if n is None else int(n)
        if start is not None and self.controller is not None:
            rest = self.candidates(held, n - 1) if n > 1 else np.empty((0, self.horizon),
                                                                      dtype=np.int64)
            return np.concatenate([self.seeded(*start), rest])
        L, na = self.horizon, self.model.n_actions
        held = np.asarray(held, dtype=np.int64)
        n_tail = 1 if held.size >= 2 else 0
        n_fixed = min(n, n_tail + na + self._library_padded.shape[0])
        n_left = n - n_fixed
        n_pert = n_left // 3 if held.size >= 1 else 0
        out = np.empty((n, L), dtype=np.int64)
        # 1.-3.: the held backup's tail, the constant sequences, the library (cut to n)
        padded, tail = self._padded_held(held)
        if tail is not None:  # n_tail == 1
            out[0] = tail
        out[n_tail:n_fixed] = self._fixed_rows()[: n_fixed - n_tail]
        if n_left == 0:
            return out
        rng = self.rng
        if padded is not None:  # 4. single-action perturbations of the held backup
            pert = out[n_fixed: n_fixed + n_pert]
            pert[:] = padded
            actions = rng.integers(0, na, size=n_pert)  # drawn before the positions
            pert[np.arange(n_pert), rng.integers(0, held.size, size=n_pert)] = actions
        # 5. random piecewise-constant sequences
        n_rand = n_left - n_pert
        switch = rng.random((n_rand, L))
        draws = rng.integers(0, na, size=(n_rand, L))
        _piecewise_constant(switch, draws, P_SWITCH, out[n_fixed + n_pert:])
        return out

    def _padded_held(self, held: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``pad(held, L)`` and ``pad(held[1:], L)`` (None where empty), kept for the last
        ``held`` array (a decision's searches all pass the same held backup; the filters
        replace it, never write into it)."""
        if self._held_key is not held:
            L = self.horizon
            self._held_pads = (pad(held, L) if held.size else None,
                               pad(held[1:], L) if held.size >= 2 else None)
            self._held_key = held
        return self._held_pads

    def _fixed_rows(self) -> np.ndarray:
        """The constant sequences and then the library (candidates 2.-3.), ``(na + |lib|,
        L_max)``, re-built only when the library's padded rows are a new array (each
        :meth:`remember`, :meth:`clear`, or a probe's restore assigns a new one)."""
        if self._fixed_key is not self._library_padded:
            self._fixed = np.concatenate([self._constant, self._library_padded])
            self._fixed_key = self._library_padded
        return self._fixed

    # --- validation ---------------------------------------------------------------------
    def _flat_sat(self) -> tuple[np.ndarray, np.ndarray]:
        """The map's flattened summed-area table and strides, re-derived only when the map
        has built a new table (the map's own cache decides when)."""
        sat = self.map.summed_area
        if sat is not self._sat[0]:
            self._sat = (sat, *self.map.flat_summed_area())
        return self._sat[1], self._sat[2]

    def safe_boxes(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Known-safe and inside the state limits, for boxes ``(N, n)`` (the NumPy
        reference of :meth:`safe_boxes_fused`)."""
        inside = np.all((lo >= self.limits.lo) & (hi <= self.limits.hi), axis=-1)
        return inside & self.map.known_safe(lo[:, self.dims], hi[:, self.dims])

    def safe_boxes_fused(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """:meth:`safe_boxes` of boxes ``(N, n)`` in one call of the fused kernel (each box
        a one-step tube; the same answer, tested): the filters' per-decision screens."""
        k, n = lo.shape
        out_len = np.empty(k, dtype=np.int64)
        out_safe = np.empty(k, dtype=np.int64)
        sat, strides = self._flat_sat()
        v = self.visited
        validate_tubes(np.ascontiguousarray(lo).reshape(k, 1, n),
                       np.ascontiguousarray(hi).reshape(k, 1, n), *NO_ROLLOUT, self.dims,
                       *self._grid_args, sat, strides, self.limits.lo, self.limits.hi,
                       v.points, v.dims, v.eps_constrained, 2, False, out_len, out_safe,
                       INDEX_TOL, NO_CUT)
        return out_safe == 1

    def evaluate(self, lo0: np.ndarray, hi0: np.ndarray, sequences: np.ndarray,
                 stop_first: bool = True, safe_steps: bool = True) -> BackupEvaluation:
        """Validate ``sequences`` ``(C, L)`` from the start box ``lo0, hi0`` ``(n,)``, or
        from start boxes ``(K, n)``, ``C`` a multiple of ``K``: each for ``C / K``
        consecutive candidates (``K = C``: one each). ``safe_steps`` False: the caller
        reads only the lengths and the boxes of valid backups, so a candidate without a
        backup may end its scan before its first unsafe box (at a box too wide to be
        ε-close, for a model whose boxes only widen: :func:`fused_rollout`); its
        ``safe_steps`` then count up to there."""
        c, horizon = sequences.shape
        n = self.model.state_dim
        if c % max(1, np.size(lo0) // n) or np.shape(lo0) != np.shape(hi0):
            raise ValueError(f"start boxes of shape {np.shape(lo0)} and {np.shape(hi0)} do not "
                             f"divide {c} candidates")
        seqs = np.ascontiguousarray(sequences, dtype=np.int64)
        model = self.model
        if self._fused_of is not model:  # a new model (update_model): re-derive
            self._fused, self._fused_of = fused_rollout(model), model
        fused = self._fused
        cut = NO_CUT
        if fused is not None:
            # fused: each candidate rolled out only up to its verdict (the kernel sets the
            # later boxes to the whole space); one start box row serves all candidates
            lo = np.empty((c, horizon, n))
            hi = np.empty((c, horizon, n))
            roll: Rollout = (fused[0],
                             np.ascontiguousarray(lo0, dtype=np.float64).reshape(-1, n),
                             np.ascontiguousarray(hi0, dtype=np.float64).reshape(-1, n), seqs,
                             *fused[1])
            if fused[2] and not safe_steps:
                cut = self._cut_widths()
        else:
            lo0 = np.asarray(lo0, dtype=np.float64).reshape(-1, n)
            hi0 = np.asarray(hi0, dtype=np.float64).reshape(-1, n)
            per = c // lo0.shape[0]
            lo, hi = model.rollout_arrays(repeat_rows(lo0.repeat(per, axis=0), c),
                                          repeat_rows(hi0.repeat(per, axis=0), c), seqs)
            roll = NO_ROLLOUT
        length = np.empty(c, dtype=np.int64)
        safe = np.empty(c, dtype=np.int64)
        self._validate(lo, hi, roll, stop_first, length, safe, cut)
        return BackupEvaluation(sequences, lo, hi, length, safe)

    def _validate(self, lo: np.ndarray, hi: np.ndarray, roll: Rollout, stop_first: bool,
                  length: np.ndarray, safe: np.ndarray, cut: np.ndarray) -> None:
        """:func:`validate_tubes` of tubes ``lo, hi`` ``(C, L, n)`` (or rolled out by
        ``roll``) against the map, the limits and ``V``, into ``length, safe`` ``(C,)``."""
        sat, strides = self._flat_sat()
        v = self.visited
        validate_tubes(lo, hi, *roll, self.dims, *self._grid_args, sat, strides,
                       self.limits.lo, self.limits.hi, v.points, v.dims, v.eps_constrained,
                       self.min_length, stop_first, length, safe, INDEX_TOL, cut)

    def _cut_widths(self) -> np.ndarray:
        """:func:`cut_widths` of ``V``'s radii and the state limits (computed once)."""
        if self._cut is None:
            v = self.visited
            self._cut = cut_widths(v.eps_constrained, v.dims, self.limits.lo, self.limits.hi)
        return self._cut

    def search(self, lo0: np.ndarray, hi0: np.ndarray, held: np.ndarray,
               n: int | None = None) -> np.ndarray | None:
        """First valid backup from the box ``[lo0, hi0]``, or None (and remember it)."""
        ev = self.evaluate(lo0, hi0, self.candidates(held, n, start=(lo0, hi0)),
                           safe_steps=False)
        c = ev.first_valid()
        if c is None:
            return None
        b = ev.backup(c)
        self.remember(b)
        return b
