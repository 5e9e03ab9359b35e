"""The certified filter for tasks with a hold law: an invariant polytope (docs/methods.md §10).

For tasks whose perceived components are not translation axes of a map (the F-16), the
certified set is ``C = ⋃_{h₀} (P + h₀ e_hold)``: translates, over the hold law's range, of
a robust invariant polytope ``P`` of the task's a-priori hold law
(:mod:`safe_explore.filters.certified.invariant_set`), built once for the spec's bounding model and
re-verified by the independent checker before use. Per step, at measured state ``s``:

1. for each action ``a`` of the ranking in order, ``[s'] = F̄({s}, a)``; ``a`` is approved
   when ``[s']`` lies inside the state limits and inside ``P + h₀' e_hold`` for some hold
   value ``h₀'`` of the range (the held value is kept when it fits, else the nearest one
   that does);
2. otherwise the hold law's action at the held value (mode ``backup``): by invariance the
   next state stays in ``P + h₀ e_hold``;
3. ``stuck`` only when the state is not in ``C`` (an uncertified start, or after a model
   change that left the set empty): the hold law's action at the nearest hold value, best
   effort; :attr:`InvariantSetFilter.n_stuck` counts these steps.

**Invariant**: after every decision from a state in ``C``, every true successor lies in
``C`` (the model being sound). Hence from a certified start no fatal transition and no
``stuck`` step ever happens, for any agent and any proposal format.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from safe_explore.filters.base import Decision, SafetyFilter, as_ranking, validate_state
from safe_explore.filters.certified.invariant_check import check_invariant_polytope
from safe_explore.filters.certified.invariant_set import (
    InvariantPolytope,
    SynthesisError,
    synthesise_invariant_polytope,
)
from safe_explore.models.base import BoundingModel
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.spec import SafetySpec, SpecError


@dataclass(frozen=True)
class InvariantSetConfig:
    """Settings of :class:`InvariantSetFilter`.

    ``depth``: powers of the closed loop per base direction of the polytope (rows
    ``≈ depth × base directions``); doubled (up to :data:`MAX_DEPTH`) until the independent
    checker passes. ``eta``: relative slack of its bounds (> 0).
    """

    depth: int = 250
    eta: float = 0.02

    def __post_init__(self) -> None:
        if isinstance(self.depth, bool) or int(self.depth) != self.depth or self.depth < 1:
            raise ValueError(f"depth must be an integer >= 1, got {self.depth!r}")
        object.__setattr__(self, "depth", int(self.depth))
        if not (np.isfinite(self.eta) and self.eta > 0):
            raise ValueError(f"eta must be a positive number, got {self.eta!r}")
        object.__setattr__(self, "eta", float(self.eta))


#: largest depth tried before giving up
MAX_DEPTH = 4000
#: (id(model), id(law), depth, eta) -> polytope; a model or law is immutable here
_CACHE: dict[tuple[int, int, int, float], tuple[Any, Any, InvariantPolytope]] = {}


def certified_polytope(model: BoundingModel, spec: SafetySpec,
                       config: InvariantSetConfig) -> InvariantPolytope:
    """The checked invariant polytope of ``spec.hold_law`` for ``model`` (cached).

    Raises :class:`~safe_explore.filters.certified.invariant_set.SynthesisError` when none is found
    or the independent checker rejects it.
    """
    law = spec.hold_law
    if law is None:
        raise SpecError(f"{spec.name}: an invariant polytope needs the spec's hold_law")
    key = (id(model), id(law), config.depth, config.eta)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model and hit[1] is law:
        return hit[2]
    depth = config.depth
    # synthesis refuses (TypeError) any model but a LinearIntervalModel
    linear = cast(LinearIntervalModel, model)
    while True:
        poly = synthesise_invariant_polytope(linear, law, depth=depth, eta=config.eta)
        report = check_invariant_polytope(poly, linear)
        if report.ok:
            break
        if depth >= MAX_DEPTH:
            raise SynthesisError(f"{spec.name}: the invariant polytope fails the independent "
                                 f"check up to depth {depth}: {report.problems[0]}")
        depth = min(2 * depth, MAX_DEPTH)
    if len(_CACHE) > 8:
        _CACHE.clear()
    _CACHE[key] = (model, law, poly)
    return poly


class InvariantSetFilter(SafetyFilter):
    """Certified filter over translates of an invariant polytope of the spec's hold law."""

    name = "certified-invariant"

    def __init__(self, spec: SafetySpec, config: InvariantSetConfig | None = None) -> None:
        if spec.hold_law is None:
            raise SpecError(f"{spec.name}: the certified-invariant filter needs the spec's "
                            "hold_law (an a-priori hold law); this task declares none")
        spec.require_state_observation("the certified-invariant filter")
        super().__init__(spec.n_actions, spec.state_dim)
        self.spec = spec
        self.config = config or InvariantSetConfig()
        self.law = spec.hold_law
        self.model = spec.model
        self.values = np.asarray(spec.model.actions[:, 0], dtype=np.float64)
        self.polytope: InvariantPolytope | None = certified_polytope(self.model, spec,
                                                                     self.config)
        self._dims = list(self.law.dims)
        self.hold: float | None = None
        self.n_stuck = 0
        self.certified_start = False
        self._started = False

    # --- episode ----------------------------------------------------------------------------
    def reset(self, state: np.ndarray) -> None:
        """Start an episode at ``state``; its hold value is the nearest certified one."""
        s = validate_state(state, self.state_dim)
        self._started = True
        self.hold = self._find_hold(s, None)
        self.certified_start = self.hold is not None

    def update_model(self, model: BoundingModel) -> None:
        """Rebuild the polytope for a replacement model (a run-time monitor's inflation);
        when none exists, the state is no longer certified (``stuck`` steps follow)."""
        self.model = model
        try:
            self.polytope = certified_polytope(model, self.spec, self.config)
        except (SynthesisError, ValueError):
            self.polytope = None
        self.hold = None

    def _find_hold(self, s: np.ndarray, prefer: float | None) -> float | None:
        if self.polytope is None:
            return None
        x = s[self._dims]
        lo, hi = self.polytope.hold_interval(x, np.zeros_like(x))
        if lo > hi:
            return None
        ref = x[self.law.hold_axis] if prefer is None else prefer
        return float(min(max(ref, lo), hi))

    # --- decision -------------------------------------------------------------------------
    def decide(self, state, proposal) -> tuple[int, Decision]:
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        ranking = as_ranking(proposal, self.n_actions)
        if not self._started:
            raise RuntimeError("InvariantSetFilter.decide() called before reset()")
        if self.hold is None:
            self.hold = self._find_hold(s, None)
        if self.hold is None:
            self.n_stuck += 1
            lo, hi = self.law.hold_range
            h0 = float(min(max(s[self._dims][self.law.hold_axis], lo), hi))
            return self._record(ranking[0], self.law.action(s, h0, self.values), "stuck",
                                ranking.size, t0)
        n = self.state_dim
        lo1, hi1 = self.model.step_arrays(np.broadcast_to(s, (ranking.size, n)),
                                          np.broadcast_to(s, (ranking.size, n)), ranking)
        lim = self.spec.state_limits
        inside = np.all((lo1 >= lim.lo) & (hi1 <= lim.hi), axis=1)
        c = 0.5 * (lo1 + hi1)[:, self._dims]
        r = np.maximum(hi1[:, self._dims] - c, c - lo1[:, self._dims])
        assert self.polytope is not None  # a hold was found, so there is a polytope
        h_lo, h_hi = self.polytope.hold_intervals(c, r)
        ok = inside & (h_lo <= h_hi)
        if ok.any():
            i = int(np.argmax(ok))
            self.hold = float(min(max(self.hold, h_lo[i]), h_hi[i]))
            mode = "approved" if i == 0 else "reproposed"
            return self._record(ranking[0], int(ranking[i]), mode, i + 1, t0)
        a = self.law.action(s, self.hold, self.values)
        return self._record(ranking[0], a, "backup", ranking.size, t0)

    def _record(self, proposed: int, action: int, mode, n_props: int, t0: float):
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, int(n_props), 0, ms, False)

    def _snapshot(self):
        return (self.hold, self.n_stuck, self.certified_start, self._started)

    def _restore(self, snap) -> None:
        self.hold, self.n_stuck, self.certified_start, self._started = snap

    # --- certificate ----------------------------------------------------------------------
    def certificate(self) -> InvariantPolytope:
        """The polytope ``P`` (with its law), for
        :func:`~safe_explore.filters.certified.invariant_check.check_invariant_polytope`."""
        if self.polytope is None:
            raise RuntimeError("no certified polytope for the current model")
        return self.polytope
