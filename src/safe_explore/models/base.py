"""Bounding-model base class (docs/methods.md §2).

A bounding model ``F̄([s], a)`` returns a box containing every successor ``f(s, a, θ, w)``
of every state of ``[s]``, for every admissible parameter ``θ ∈ Θ`` and disturbance
``w ∈ W``. Subclasses implement one batched primitive, :meth:`BoundingModel.step_arrays`;
multi-step prediction (``F̄^k``) and rollouts of action sequences are derived from it and
may be overridden by faster kernels.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from safe_explore.boxes import Box


class BoundingModel(abc.ABC):
    """Sound one-step over-approximation of uncertain discrete-time dynamics.

    Attributes:
        state_dim: ``n``, the state dimension.
        actions: array ``(n_actions, m)`` of the action vectors behind each action index.
        dt: time step in seconds.
    """

    def __init__(self, state_dim: int, actions: np.ndarray, dt: float) -> None:
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2:
            raise ValueError(f"actions must have shape (n_actions, m), got {actions.shape}")
        self.state_dim = int(state_dim)
        self.actions = actions
        self.dt = float(dt)

    @property
    def n_actions(self) -> int:
        """Number of actions (rows of ``actions``)."""
        return self.actions.shape[0]

    @abc.abstractmethod
    def step_arrays(
        self, lo: np.ndarray, hi: np.ndarray, action_idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step for ``N`` boxes: ``lo, hi`` of shape ``(N, n)``, ``action_idx`` ``(N,)``."""

    # --- derived API -------------------------------------------------------------------
    def _check_actions(self, action_idx: np.ndarray) -> np.ndarray:
        a = np.asarray(action_idx)
        if a.size and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action indices must be integers, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= self.n_actions):
            bad = a[(a < 0) | (a >= self.n_actions)].ravel()[0]
            raise ValueError(
                f"action {int(bad)} outside the action set 0..{self.n_actions - 1}"
            )
        return a.astype(np.int64, copy=False)

    def step(self, box: Box, action: int | np.ndarray) -> Box:
        """``F̄(box, action)``; broadcasts an int action over the box's batch axes."""
        if box.dim != self.state_dim:
            raise ValueError(f"box has dimension {box.dim}, model expects {self.state_dim}")
        batch = box.batch_shape
        a = self._check_actions(np.broadcast_to(np.asarray(action), batch))
        lo, hi = self.step_arrays(
            box.lo.reshape(-1, self.state_dim), box.hi.reshape(-1, self.state_dim), a.ravel()
        )
        return Box.unchecked(lo.reshape(box.lo.shape), hi.reshape(box.hi.shape))

    def rollout_arrays(
        self, lo0: np.ndarray, hi0: np.ndarray, sequences: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predicted boxes along action sequences.

        Args:
            lo0: lower corners of the start boxes ``(N, n)``.
            hi0: upper corners of the start boxes ``(N, n)``.
            sequences: action indices ``(N, L)``.
        Returns:
            ``lo, hi`` of shape ``(N, L, n)``: entry ``j`` is the box after ``j + 1`` actions.
        """
        n_seq, horizon = sequences.shape
        out_lo = np.empty((n_seq, horizon, self.state_dim))
        out_hi = np.empty_like(out_lo)
        lo, hi = lo0, hi0
        for j in range(horizon):
            lo, hi = self.step_arrays(lo, hi, sequences[:, j])
            out_lo[:, j], out_hi[:, j] = lo, hi
        return out_lo, out_hi

    def rollout(self, box: Box, sequences: np.ndarray) -> Box:
        """Predicted boxes ``(N, L, n)`` of ``N`` sequences from one box or ``N`` boxes."""
        seqs = self._check_actions(np.atleast_2d(sequences))
        n_seq = seqs.shape[0]
        lo0 = np.broadcast_to(box.lo.reshape(-1, self.state_dim), (n_seq, self.state_dim))
        hi0 = np.broadcast_to(box.hi.reshape(-1, self.state_dim), (n_seq, self.state_dim))
        lo, hi = self.rollout_arrays(np.ascontiguousarray(lo0), np.ascontiguousarray(hi0), seqs)
        return Box.unchecked(lo, hi)

    def iterate(self, box: Box, action: int, k: int) -> Box:
        """``F̄^k(box, action)``: ``k`` steps of one constant action (docs/methods.md §2c)."""
        if k < 0:
            raise ValueError("k must be non-negative")
        for _ in range(k):
            box = self.step(box, action)
        return box

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description for metadata and reports."""
        return {"kind": type(self).__name__, "state_dim": self.state_dim,
                "n_actions": self.n_actions, "dt": self.dt}
