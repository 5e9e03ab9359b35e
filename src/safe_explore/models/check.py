"""Sampling check of a bounding model's soundness (docs/methods.md §0, §2).

``check_bounding_model`` draws random boxes, states inside them (corners included),
parameters ``θ ∈ Θ``, disturbances ``w ∈ W`` and action sequences, simulates the true
plant and counts the successors that escape the model's predicted boxes. A sound model
gives zero escapes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safe_explore.boxes import Box
from safe_explore.models.base import BoundingModel

#: true plant, batched: (states (N, n), action indices (N,), theta (N, p), w (N, q)) ->
#: next states (N, n); the contract is in :func:`check_bounding_model`
TrueStep = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class BoundingCheckReport:
    """Outcome of :func:`check_bounding_model`."""

    n_samples: int
    n_escapes: int
    max_violation: float  # largest distance (sup-norm) of an escaped state outside its box
    steps: int

    @property
    def sound(self) -> bool:
        """Whether no sampled transition escaped its predicted box."""
        return self.n_escapes == 0


def check_bounding_model(
    model: BoundingModel,
    true_step: TrueStep,
    region: Box,
    theta: Box,
    w: Box,
    *,
    n_boxes: int = 1000,
    states_per_box: int = 100,
    max_width: float | np.ndarray = 0.5,
    steps: int = 1,
    seed: int = 0,
) -> BoundingCheckReport:
    """Count escapes of true successors from the model's ``steps``-step predicted boxes.

    Boxes have random centres in ``region`` and random widths up to ``max_width`` (some
    degenerate to points); each holds ``states_per_box`` states, the first ``2^n`` of
    which are corners when ``states_per_box`` allows. Every state gets its own ``θ``
    (held over the ``steps``) and a fresh ``w`` per step; every box its own random action
    sequence. Total samples ``n_boxes * states_per_box * steps``.

    Args:
        model: the bounding model under test (its action table indexes the actions).
        true_step: the true plant, batched and vectorised, called once per step as
            ``true_step(states, actions, theta, w) -> next_states`` with ``states``
            ``(N, n)`` float64, ``actions`` ``(N,)`` int64 indices into
            ``model.actions``, ``theta`` ``(N, p)`` (``p = theta.dim``) and ``w``
            ``(N, q)`` (``q = w.dim``), one row per state, drawn uniformly from the boxes
            below; it returns the ``(N, n)`` successors and must not modify its inputs.
            ``N = n_boxes * states_per_box`` (10^5 by default). States lie within
            ``max_width / 2`` of ``region`` at the first step and wherever the plant takes
            them after it.
        region: box ``(n,)`` of the box centres.
        theta: box ``(p,)`` of the parameters (constant per state over the ``steps``).
        w: box ``(q,)`` of the disturbance (drawn afresh every step).
        n_boxes: number of random boxes.
        states_per_box: states per box (corners first).
        max_width: largest box width per component (scalar or ``(n,)``).
        steps: length of every action sequence; the ``k``-step boxes are the model's
            rollout, so ``steps > 1`` also tests the model on its own predicted boxes.
        seed: seed of every draw.

    Returns:
        :class:`BoundingCheckReport`: samples, escapes, largest sup-norm excess.
    """
    rng = np.random.default_rng(seed)
    n = model.state_dim
    centres = rng.uniform(region.lo, region.hi, size=(n_boxes, n))
    widths = rng.uniform(0.0, 1.0, size=(n_boxes, n)) * np.asarray(max_width)
    widths[rng.random(n_boxes) < 0.1] = 0.0
    lo0, hi0 = centres - widths / 2, centres + widths / 2
    seqs = rng.integers(0, model.n_actions, size=(n_boxes, steps))
    pred_lo, pred_hi = model.rollout_arrays(lo0, hi0, seqs)

    frac = rng.random((n_boxes, states_per_box, n))
    n_corners = min(2**n, states_per_box)
    corners = ((np.arange(n_corners)[:, None] >> np.arange(n)[None, :]) & 1).astype(float)
    frac[:, :n_corners] = corners
    x = (lo0[:, None, :] + frac * (hi0 - lo0)[:, None, :]).reshape(-1, n)
    total = x.shape[0]
    th = rng.uniform(theta.lo, theta.hi, size=(total, theta.dim))
    escapes = 0
    worst = 0.0
    for j in range(steps):
        a = np.repeat(seqs[:, j], states_per_box)
        wj = rng.uniform(w.lo, w.hi, size=(total, w.dim))
        x = true_step(x, a, th, wj)
        plo = np.repeat(pred_lo[:, j], states_per_box, axis=0)
        phi = np.repeat(pred_hi[:, j], states_per_box, axis=0)
        out = np.maximum(plo - x, x - phi).max(axis=-1)
        escapes += int((out > 0).sum())
        worst = max(worst, float(out.max()))
    return BoundingCheckReport(total * steps, escapes, max(worst, 0.0) if escapes else 0.0, steps)
