"""Run-time model-violation monitoring of interval-linear bounding models.

A *model violation* is an observed transition outside the model's predicted box. The
monitor reports it, and (by default) inflates the violated bounds so that the observed
transition and a margin around it are inside the new model; it never crashes silently.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from safe_explore.boxes import Box
from safe_explore.interval import widen
from safe_explore.models.linear import LinearIntervalModel

logger = logging.getLogger(__name__)


class ModelViolationError(RuntimeError):
    """Raised by a monitor built with ``on_violation="raise"``."""


@dataclass(frozen=True)
class ModelViolation:
    """One observed transition outside the predicted box.

    ``index``: transition count of the monitor when seen; ``components``: violated state
    components; ``below`` / ``above``: ``(n,)`` amounts under ``lo`` / over ``hi``.
    """

    index: int
    action: int
    components: tuple[int, ...]
    below: np.ndarray
    above: np.ndarray
    predicted_lo: np.ndarray
    predicted_hi: np.ndarray
    observed: np.ndarray

    @property
    def max_excess(self) -> float:
        return float(max(self.below.max(), self.above.max()))

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "action": self.action, "components": list(self.components),
                "max_excess": self.max_excess, "below": self.below.tolist(),
                "above": self.above.tolist()}


@dataclass
class ModelViolationMonitor:
    """Check every observed transition against the model; count, log, inflate.

    Args:
        model: the interval-linear model in use.
        inflation: on a violation, each violated bound moves out by ``(1 + inflation)``
            times the excess (plus ``abs_inflation``), so the observed transition and a
            margin around it are inside the new model.
        domain: the model's validity domain (e.g. the env's state limits). A transition
            whose predicted box leaves it is outside the model's claim: counted in
            ``n_outside_domain``, not checked.
        on_violation: ``"inflate"`` (default), ``"record"`` (count and log only) or
            ``"raise"`` (:class:`ModelViolationError`).
        max_logged: violations logged at WARNING level; later ones at DEBUG (all counted).
    """

    model: LinearIntervalModel
    inflation: float = 0.5
    abs_inflation: float = 1e-9
    domain: Box | None = None
    on_violation: Literal["inflate", "record", "raise"] = "inflate"
    max_logged: int = 20
    n_checked: int = 0
    n_violations: int = 0
    n_outside_domain: int = 0
    n_inflations: int = 0
    violations: list[ModelViolation] = field(default_factory=list)
    max_kept: int = 1000

    def __post_init__(self) -> None:
        if self.on_violation not in ("inflate", "record", "raise"):
            raise ValueError(f"on_violation must be 'inflate', 'record' or 'raise', got "
                             f"{self.on_violation!r}")
        if self.inflation < 0 or self.abs_inflation < 0:
            raise ValueError("inflation factors must be non-negative")
        self.initial_model = self.model

    def _predict(self, state: np.ndarray, action: int) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(state, dtype=np.float64)[None]
        lo, hi = self.model.step_arrays(s, s, np.array([int(action)], dtype=np.int64))
        return lo[0], hi[0]

    def check(self, state: np.ndarray, action: int, next_state: np.ndarray,
              predicted: tuple[np.ndarray, np.ndarray] | None = None
              ) -> ModelViolation | None:
        """Pure check of one transition (no counting); ``None`` when inside."""
        lo, hi = predicted if predicted is not None else self._predict(state, action)
        s1 = np.asarray(next_state, dtype=np.float64)
        below = np.maximum(lo - s1, 0.0)
        above = np.maximum(s1 - hi, 0.0)
        comps = tuple(int(i) for i in np.flatnonzero((below > 0) | (above > 0)))
        if not comps:
            return None
        return ModelViolation(self.n_checked, int(action), comps, below, above, lo, hi, s1.copy())

    def in_domain(self, state: np.ndarray, action: int,
                  predicted: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
        """Whether the state and its predicted box lie inside :attr:`domain`."""
        if self.domain is None:
            return True
        lo, hi = predicted if predicted is not None else self._predict(state, action)
        s = np.asarray(state, dtype=np.float64)
        d = self.domain
        return bool((d.lo <= s).all() and (s <= d.hi).all() and (d.lo <= lo).all()
                    and (hi <= d.hi).all())

    def observe(self, state: np.ndarray, action: int, next_state: np.ndarray
                ) -> ModelViolation | None:
        """Check one transition; on a violation count, log and act per ``on_violation``."""
        if not np.isfinite(np.asarray(next_state, dtype=np.float64)).all():
            raise ModelViolationError(f"non-finite observed state {next_state!r}")
        pred = self._predict(state, action)
        if not self.in_domain(state, action, pred):
            self.n_outside_domain += 1
            self.n_checked += 1
            return None
        v = self.check(state, action, next_state, pred)
        self.n_checked += 1
        if v is None:
            return None
        self.n_violations += 1
        if len(self.violations) < self.max_kept:
            self.violations.append(v)
        level = logging.WARNING if self.n_violations <= self.max_logged else logging.DEBUG
        logger.log(level, "model violation #%d at transition %d (action %d): components %s, "
                   "max excess %.3g", self.n_violations, v.index, v.action, v.components,
                   v.max_excess)
        if self.on_violation == "raise":
            raise ModelViolationError(f"model violation at transition {v.index}: components "
                                      f"{v.components}, max excess {v.max_excess:.3g}")
        if self.on_violation == "inflate":
            self.model = self.inflate(v)
            self.n_inflations += 1
        return v

    def inflate(self, v: ModelViolation) -> LinearIntervalModel:
        """A copy of the model with ``[c]`` grown to contain ``v`` with the stated margin."""
        m = self.model
        c_lo = m.c_lo - (v.below * (1.0 + self.inflation) + np.where(v.below > 0,
                                                                      self.abs_inflation, 0.0))
        c_hi = m.c_hi + (v.above * (1.0 + self.inflation) + np.where(v.above > 0,
                                                                      self.abs_inflation, 0.0))
        w_lo, w_hi = widen(c_lo, c_hi)
        c_lo = np.where(v.below > 0, w_lo, m.c_lo)
        c_hi = np.where(v.above > 0, w_hi, m.c_hi)
        return LinearIntervalModel(m.A_lo, m.A_hi, m.B_lo, m.B_hi, c_lo, c_hi, m.actions, m.dt)

    def summary(self) -> dict[str, Any]:
        """Counts and the growth of ``[c]`` since the start (JSON-ready)."""
        m0, m = self.initial_model, self.model
        return {"checked": self.n_checked, "violations": self.n_violations,
                "outside_domain": self.n_outside_domain, "inflations": self.n_inflations,
                "c_growth_lo": (m0.c_lo - m.c_lo).tolist(),
                "c_growth_hi": (m.c_hi - m0.c_hi).tolist()}
