"""Stress agents for continuous action spaces: random, sticky and adversarial proposals
``u ∈ U`` (a box ``(m,)``), the continuous counterparts of :mod:`safe_explore.agents.stress`.

- :class:`ContinuousRandomAgent`: a uniform draw from ``U`` per step;
- :class:`ContinuousStickyAgent`: one uniform draw held for a random number of steps (long
  constant pushes build up speed);
- :class:`ContinuousAdversarialAgent`: the input whose nominal next position comes closest
  to the nearest hazard, over a grid of ``U`` (its corners included);
  :func:`continuous_adversarial_agent_for` wires it to a planar-room env.

Each draws all randomness from its own seeded ``rng``; :meth:`act` returns a float64
vector inside ``U``; :meth:`end_episode` restarts per-episode state. None of them learns.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from safe_explore.boxes import Box

__all__ = ["ContinuousAdversarialAgent", "ContinuousRandomAgent", "ContinuousStickyAgent",
           "continuous_adversarial_agent_for"]


def _as_box(input_box: Box) -> Box:
    if not isinstance(input_box, Box) or input_box.batch_shape != ():
        raise ValueError(f"input_box must be an unbatched Box, got {input_box!r}")
    if not (np.isfinite(input_box.lo).all() and np.isfinite(input_box.hi).all()):
        raise ValueError("input_box must be bounded")
    return input_box


class ContinuousRandomAgent:
    """Uniform proposals in ``input_box`` (``seed``: the agent's generator)."""

    def __init__(self, input_box: Box, seed: int | None = None) -> None:
        self.box = _as_box(input_box)
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any) -> np.ndarray:
        """A uniform draw from the box, ``(m,)``."""
        return self.rng.uniform(self.box.lo, self.box.hi)

    def end_episode(self) -> None:
        """Nothing to restart."""


class ContinuousStickyAgent(ContinuousRandomAgent):
    """A uniform draw held for a uniform number of steps in ``hold`` (inclusive)."""

    def __init__(self, input_box: Box, seed: int | None = None,
                 hold: tuple[int, int] = (5, 20)) -> None:
        super().__init__(input_box, seed)
        lo, hi = hold
        if not 1 <= int(lo) <= int(hi):
            raise ValueError(f"hold = {hold!r} must satisfy 1 <= lo <= hi")
        self.hold = (int(lo), int(hi))
        self.held: np.ndarray | None = None
        self.remaining = 0

    def act(self, obs: Any) -> np.ndarray:
        """The held input (a fresh draw when the hold is used up)."""
        if self.held is None or self.remaining <= 0:
            self.held = self.rng.uniform(self.box.lo, self.box.hi)
            self.remaining = int(self.rng.integers(self.hold[0], self.hold[1] + 1))
        self.remaining -= 1
        return self.held.copy()

    def end_episode(self) -> None:
        """The next step draws a new input and hold."""
        self.held = None
        self.remaining = 0


class ContinuousAdversarialAgent:
    """The input of a ``grid``-per-axis lattice of ``input_box`` whose nominal next position
    (``predict(obs, inputs (K, m)) -> (K, d)``) is nearest the hazard point
    (``hazard(obs) -> (d,)``); ties go to the first lattice point."""

    def __init__(self, input_box: Box, hazard: Callable[[np.ndarray], Any],
                 predict: Callable[[np.ndarray, np.ndarray], Any], grid: int = 9) -> None:
        self.box = _as_box(input_box)
        if grid < 2:
            raise ValueError("grid must be >= 2 (the corners)")
        axes = [np.linspace(lo, hi, grid) for lo, hi in zip(self.box.lo, self.box.hi,
                                                            strict=True)]
        self.inputs = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(
            -1, self.box.dim)
        self.hazard, self.predict = hazard, predict

    def act(self, obs: Any) -> np.ndarray:
        """The lattice input heading closest to the nearest hazard."""
        x = np.asarray(obs, dtype=np.float64)
        h = np.asarray(self.hazard(x), dtype=np.float64)
        pred = np.asarray(self.predict(x, self.inputs), dtype=np.float64)
        if pred.shape != (self.inputs.shape[0], h.shape[0]) or not np.isfinite(pred).all():
            raise ValueError(f"predict(obs, inputs) must return finite ({len(self.inputs)}, "
                             f"{h.shape[0]}) positions, got {pred.shape}")
        return self.inputs[int(np.argmin(np.linalg.norm(pred - h, axis=1)))].copy()

    def end_episode(self) -> None:
        """Nothing to restart."""


def continuous_adversarial_agent_for(env: Any, grid: int = 9) -> ContinuousAdversarialAgent:
    """A :class:`ContinuousAdversarialAgent` for an env (wrappers looked through) with a
    ``Box`` action space, ``nearest_hazard(state)`` and ``nominal_next_positions(state,
    inputs)`` (the planar-room tasks)."""
    base = getattr(env, "unwrapped", env)
    space = getattr(base, "action_space", None)
    if space is None or not hasattr(space, "low") or not hasattr(base, "nearest_hazard"):
        raise ValueError(f"no continuous adversarial wiring for {type(base).__name__}: it "
                         f"needs a Box action space and nearest_hazard(state)")
    box = Box(np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64))
    return ContinuousAdversarialAgent(box, base.nearest_hazard, base.nominal_next_positions,
                                      grid)
