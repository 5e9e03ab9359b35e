"""Bounding-model base class (docs/methods.md §2).

A bounding model ``F̄([s], [u])`` returns a box containing every successor
``f(s, u, θ, w)`` of every state of ``[s]`` under every input of the input box ``[u]``, for
every admissible parameter ``θ ∈ Θ`` and disturbance ``w ∈ W`` (docs/methods.md §11). A
finite action set is the special case of degenerate input boxes: action ``a`` is the row
``actions[a]``, and ``F̄([s], a) = F̄([s], [actions[a], actions[a]])``.

Subclasses implement the batched primitive :meth:`BoundingModel.step_inputs` (state boxes
under input boxes); :meth:`BoundingModel.step_arrays` (state boxes under action indices)
defaults to it on the rows of the action table and may be overridden by a faster kernel
that gives the same boxes. A model written before input boxes existed may implement only
``step_arrays``: it serves finite action sets, and a continuous-action filter refuses it
with a named error. Multi-step prediction (``F̄^k``) and rollouts of action sequences are
derived from ``step_arrays``.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from safe_explore.boxes import Box, read_only_array


class BoundingModel(abc.ABC):  # noqa: B024 - one of two methods is required (__init_subclass__)
    """Sound one-step over-approximation of uncertain discrete-time dynamics.

    Attributes:
        state_dim: ``n``, the state dimension.
        actions: array ``(n_actions, m)`` of the input vectors behind each action index
            (for a continuous-action task: the finite set its backups are made of).
        dt: time step in seconds.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if (not getattr(cls, "__abstractmethods__", None)
                and cls.step_inputs is BoundingModel.step_inputs
                and cls.step_arrays is BoundingModel.step_arrays):
            raise TypeError(f"{cls.__name__} must implement step_inputs (state boxes under "
                            f"input boxes) or step_arrays (under action indices)")

    def __init__(self, state_dim: int, actions: np.ndarray, dt: float) -> None:
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2:
            raise ValueError(f"actions must have shape (n_actions, m), got {actions.shape}")
        self.state_dim = int(state_dim)
        self.actions = read_only_array(actions)
        self.dt = float(dt)

    @property
    def n_actions(self) -> int:
        """Number of actions (rows of ``actions``)."""
        return int(self.actions.shape[0])

    @property
    def input_dim(self) -> int:
        """``m``, the length of an input vector (columns of ``actions``)."""
        return int(self.actions.shape[1])

    @property
    def supports_input_boxes(self) -> bool:
        """Whether :meth:`step_inputs` is implemented (continuous actions need it)."""
        return type(self).step_inputs is not BoundingModel.step_inputs

    def step_inputs(
        self, lo: np.ndarray, hi: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step for ``N`` state boxes ``lo, hi`` ``(N, n)`` under ``N`` input boxes
        ``u_lo, u_hi`` ``(N, m)``: ``(N, n)`` boxes containing every successor of every
        state and input of the pair (a point input is ``u_lo == u_hi``)."""
        raise NotImplementedError(
            f"{type(self).__name__} bounds only the rows of its action table "
            f"(step_arrays); continuous actions need step_inputs (state boxes under input "
            f"boxes, docs/methods.md §11)")

    def step_arrays(
        self, lo: np.ndarray, hi: np.ndarray, action_idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step for ``N`` boxes: ``lo, hi`` of shape ``(N, n)``, ``action_idx`` ``(N,)``
        (default: :meth:`step_inputs` on the degenerate input boxes ``actions[a]``)."""
        u = self.actions[np.asarray(action_idx, dtype=np.int64)]
        return self.step_inputs(lo, hi, u, u)

    def step_input_box(self, box: Box, u_lo: np.ndarray, u_hi: np.ndarray) -> Box:
        """``F̄(box, [u_lo, u_hi])`` with validation; broadcasts one input box ``(m,)`` over
        the box's batch axes (or takes one per box, ``batch + (m,)``)."""
        if box.dim != self.state_dim:
            raise ValueError(f"box has dimension {box.dim}, model expects {self.state_dim}")
        batch = box.batch_shape
        m = self.input_dim
        ulo = np.asarray(u_lo, dtype=np.float64)
        uhi = np.asarray(u_hi, dtype=np.float64)
        if ulo.shape[-1:] != (m,) or uhi.shape != ulo.shape:
            raise ValueError(f"input box corners must end in ({m},), got {ulo.shape} and "
                             f"{uhi.shape}")
        if not (np.isfinite(ulo).all() and np.isfinite(uhi).all()) or (ulo > uhi).any():
            raise ValueError("input box corners must be finite with u_lo <= u_hi")
        ulo = np.broadcast_to(ulo, batch + (m,)).reshape(-1, m)
        uhi = np.broadcast_to(uhi, batch + (m,)).reshape(-1, m)
        lo, hi = self.step_inputs(box.lo.reshape(-1, self.state_dim),
                                  box.hi.reshape(-1, self.state_dim), ulo, uhi)
        return Box.unchecked(lo.reshape(box.lo.shape), hi.reshape(box.hi.shape))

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
