"""Normalised inputs for the continuous task variants (docs/methods.md §11).

A continuous variant's action space is ``Box(-1, 1, (m,))`` (what Stable-Baselines3
expects); the env executes the physical input ``u = scale ⊙ a``. Its bounding model takes
``a`` itself: ``[B'] = [B] ⊙ scale`` (per input column, rounded outward), ``[A]`` and
``[c]`` unchanged, action table ``actions / scale`` (the finite set backups are made of,
inside ``[-1, 1]^m`` when ``scale`` is the largest ``|row|`` per input).
"""

from __future__ import annotations

import numpy as np

from safe_explore.boxes import Box
from safe_explore.interval import widen
from safe_explore.models import LinearIntervalModel

__all__ = ["normalised_input_box", "normalised_input_model", "row_scale"]


def row_scale(actions: np.ndarray) -> np.ndarray:
    """Largest ``|row|`` per input ``(m,)`` of an action table ``(n, m)``: the scale that
    maps the table's hull into ``[-1, 1]^m``. ValueError if a column is all zero."""
    a = np.abs(np.asarray(actions, dtype=np.float64))
    if a.ndim != 2 or not np.isfinite(a).all():
        raise ValueError(f"actions must be a finite (n, m) array, got shape {a.shape}")
    s = a.max(axis=0)
    if not (s > 0).all():
        raise ValueError(f"every input needs a non-zero action, got scale {s.tolist()}")
    return s


def normalised_input_box(m: int) -> Box:
    """``[-1, 1]^m``, the input box of a normalised command."""
    return Box(-np.ones(m), np.ones(m))


def normalised_input_model(model: LinearIntervalModel, scale: np.ndarray | float
                           ) -> LinearIntervalModel:
    """``model`` with input ``a = u / scale`` (``scale`` > 0, ``(m,)`` or a scalar): for every
    ``u = scale ⊙ a`` the box ``[A][s] + [B'] a + [c]`` contains ``[A][s] + [B] u + [c]``
    because ``[B'] ⊇ [B] ⊙ scale`` (each product rounded outward)."""
    m = model.input_dim
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (m,))
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise ValueError(f"scale must be positive and finite, got {scale!r}")
    b_lo, b_hi = widen(model.B_lo * s, model.B_hi * s)
    return LinearIntervalModel(model.A_lo, model.A_hi, b_lo, b_hi, model.c_lo, model.c_hi,
                               model.actions / s, model.dt)
