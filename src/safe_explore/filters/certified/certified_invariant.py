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

Continuous actions (docs/methods.md §11; the spec's ``input_box`` ``U``, with a hold law in
the model's input units, e.g. :func:`~safe_explore.models.hold_law.scaled_hold_law`
of a normalised F-16): the proposal is a vector ``u_p``; step 1's test is applied to
``[s'] = F̄({s}, {u_p})`` (the model bounds input boxes) and a passing ``u_p`` is executed
unchanged (``approved``). Otherwise the input nearest to ``u_p`` that passes the same test
is searched along the segments to the hold law's next input (the action-table row of step 2)
and to the :data:`N_ROW_TARGETS` rows nearest to ``u_p``
(:func:`~safe_explore.filters.search.nearest_safe_input`, mode ``reproposed``; its hold
value is kept as in step 1); failing that, step 2 executes the hold law's row (``backup``).
``U`` must lie in the hull of the action table: the law's safe box keeps one step of *any
action* inside the model's domain (the F-16's servo travel less one step of the largest
rate), so an input beyond the table's hull would leave that premise (a ``SpecError``).

**A continuous vector law with its own model** (the planar quadrotor: ``spec.hold_model``,
an interval-linear model sound on the law's safe box for the law's own inputs, and
``spec.model`` a model sound for every input of ``U``): the certificate is built and
checked on ``spec.hold_model``; step 1's test uses ``spec.model``; the backup executes the
law's continuous input ``offset + input_map (−K z)`` (:meth:`~safe_explore.models.hold_law.
HoldLaw.input`), and the search's first target is that input, then the
:data:`N_ROW_TARGETS` table rows nearest to ``u_p``. Every state met from a certified
start lies in ``C`` (inside the safe box, the hold model's premise), so ``U`` need not lie
in the table's hull. Several hold axes (a hold box ``H``): ``C = ⋃_{h₀ ∈ H} P + E h₀``,
tested by :meth:`~safe_explore.filters.certified.invariant_set.InvariantPolytope.
hold_points` (exact when no row of ``P`` touches two hold axes, else conservative); the
held value is then a vector ``(p,)``.

**Invariant**: after every decision from a state in ``C``, every true successor lies in
``C`` (the model being sound). Hence from a certified start no fatal transition and no
``stuck`` step ever happens, for any agent and any proposal format (an index, a ranking or,
on a continuous task, any input of ``U``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from safe_explore.filters.base import (
    Decision,
    SafetyFilter,
    validate_state,
)
from safe_explore.filters.certified.invariant_check import check_invariant_polytope
from safe_explore.filters.certified.invariant_set import (
    InvariantPolytope,
    SynthesisError,
    box_row_index,
    synthesise_invariant_polytope,
    synthesise_piecewise_invariant_polytope,
)
from safe_explore.filters.search import nearest_rows, nearest_safe_input, repeat_rows
from safe_explore.models.base import BoundingModel
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel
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
#: action-table rows nearest to a failed continuous proposal searched after the hold law's
#: row (project choice: the test is one batched polytope query, so a few rows are cheap)
N_ROW_TARGETS = 2
#: points per segment and bisection steps of the nearest-safe-input search (a passing set
#: of a scalar input is an interval, so the bisection converges on its nearer end; six
#: halvings of the last grid step: within 1/256 of the segment's length)
SEARCH_GRID = 4
SEARCH_REFINE = 6
SEARCH_MAX_TESTS = 16
#: (id(model), id(law), depth, eta) -> polytope; a model or law is immutable here
_CACHE: dict[tuple[int, int, int, float], tuple[Any, Any, InvariantPolytope]] = {}


def certified_polytope(model: BoundingModel, spec: SafetySpec,
                       config: InvariantSetConfig) -> InvariantPolytope:
    """The checked invariant polytope of ``spec.hold_law`` for ``model`` (cached).

    ``model``: a :class:`LinearIntervalModel`, or a
    :class:`~safe_explore.models.piecewise.PiecewiseIntervalModel` (the polytope of the hull
    of the cells its set meets,
    :func:`~safe_explore.filters.certified.invariant_set.synthesise_piecewise_invariant_polytope`,
    checked cell-wise). Raises
    :class:`~safe_explore.filters.certified.invariant_set.SynthesisError` when none is
    found or the independent checker rejects it.
    """
    law = spec.hold_law
    if law is None:
        raise SpecError(f"{spec.name}: an invariant polytope needs the spec's hold_law")
    if not law.quantised and spec.hold_model is None and spec.input_box is None:
        raise SpecError(f"{spec.name}: a continuous hold law needs a continuous task")
    key = (id(model), id(law), config.depth, config.eta)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model and hit[1] is law:
        return hit[2]
    depth = config.depth
    piecewise = model if isinstance(model, PiecewiseIntervalModel) else None
    # synthesis refuses (TypeError) any other model
    linear = cast(LinearIntervalModel, model)
    while True:
        if piecewise is not None:
            poly = synthesise_piecewise_invariant_polytope(piecewise, law, depth=depth,
                                                           eta=config.eta)
            report = check_invariant_polytope(poly, piecewise)
        else:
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


def _require_input_box_in_hull(spec: SafetySpec) -> None:
    """A :class:`SpecError` unless the input box ``U`` lies in the hull of the action table
    (the hold law's safe box is declared for one step of any action of the table)."""
    u = spec.input_box
    assert u is not None  # called for a continuous spec only
    rows = spec.model.actions
    lo, hi = rows.min(axis=0), rows.max(axis=0)
    out = (u.lo < lo) | (u.hi > hi)
    if out.any():
        k = int(np.argmax(out))
        raise SpecError(f"{spec.name}: the certified-invariant filter needs input_box inside "
                        f"the action table's hull (its hold law's safe box covers one step of "
                        f"the table's inputs); input {k} spans [{float(u.lo[k])!r}, "
                        f"{float(u.hi[k])!r}], the table [{float(lo[k])!r}, {float(hi[k])!r}]")


class InvariantSetFilter(SafetyFilter):
    """Certified filter over translates of an invariant polytope of the spec's hold law."""

    name = "certified-invariant"
    supports_continuous = True

    def __init__(self, spec: SafetySpec, config: InvariantSetConfig | None = None) -> None:
        cfg = self.settings_from(spec, config, InvariantSetConfig)
        spec.require_state_observation("the certified-invariant filter")
        if spec.hold_law is None:
            raise SpecError(f"{spec.name}: the certified-invariant filter needs the spec's "
                            "hold_law (an a-priori hold law); this task declares none")
        law = spec.hold_law
        if not law.quantised and spec.input_box is None:
            raise SpecError(f"{spec.name}: the hold law is continuous (vector inputs); the "
                            "certified-invariant filter needs the continuous task")
        cert = spec.hold_model if spec.hold_model is not None else spec.model
        if isinstance(cert, PiecewiseIntervalModel) and len(law.hold_axes) > 1:
            raise SpecError(f"{spec.name}: the hold law has {len(law.hold_axes)} hold axes "
                            "on a piecewise model; the certified-invariant filter's piecewise "
                            "synthesis takes one hold axis (use certified-hold-points)")
        if spec.input_box is not None and spec.hold_model is None:
            _require_input_box_in_hull(spec)
        super().__init__(spec.n_actions, spec.state_dim, spec.input_box)
        self.spec = spec
        self.config = cfg
        self.law = law
        self.model = spec.model
        #: the model the certificate is built and checked on
        self.cert_model = spec.hold_model if spec.hold_model is not None else spec.model
        self.values = np.asarray(spec.model.actions[:, 0], dtype=np.float64)
        self.polytope: InvariantPolytope | None = certified_polytope(self.cert_model, spec,
                                                                     self.config)
        self._dims = list(self.law.dims)
        self._axes = list(self.law.hold_axes)
        self._multi = len(self._axes) > 1
        self._last_screen: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._lim_lo = np.ascontiguousarray(spec.state_limits.lo, dtype=np.float64)
        self._lim_hi = np.ascontiguousarray(spec.state_limits.hi, dtype=np.float64)
        self.hold: Any = None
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
        when none exists, the state is no longer certified (``stuck`` steps follow). A
        monitor's :class:`~safe_explore.models.inflated.InflatedModel` of a piecewise model
        is kept piecewise (every known cell's ``[c]`` grown by the pads: the same images
        inside known cells)."""
        if isinstance(model, InflatedModel) and isinstance(model.base,
                                                           PiecewiseIntervalModel):
            model = model.base.with_padding(model.pad_lo, model.pad_hi)
        self.model = model
        cert: BoundingModel = model
        if self.spec.hold_model is not None:
            # the certificate's own model grows by the monitor's pads ([c] widened)
            hm = self.spec.hold_model
            if isinstance(model, InflatedModel) and isinstance(hm, LinearIntervalModel):
                cert = LinearIntervalModel(hm.A_lo, hm.A_hi, hm.B_lo, hm.B_hi,
                                           hm.c_lo - model.pad_lo, hm.c_hi + model.pad_hi,
                                           hm.actions, hm.dt)
            elif model is self.spec.model:
                cert = hm
            else:
                cert = model  # no sound hold model for it: synthesis refuses (stuck)
        self.cert_model = cert
        try:
            self.polytope = certified_polytope(cert, self.spec, self.config)
        except (SynthesisError, ValueError, TypeError):
            self.polytope = None
        self.hold = None

    def _find_hold(self, s: np.ndarray, prefer: Any) -> Any:
        if self.polytope is None:
            return None
        x = s[self._dims]
        if self._multi:
            ref = x[self._axes] if prefer is None else np.asarray(prefer, dtype=np.float64)
            h, ok = self.polytope.hold_points(x[None], np.zeros((1, x.size)), ref[None])
            return h[0].copy() if ok[0] else None
        lo, hi = self.polytope.hold_interval(x, np.zeros_like(x))
        if lo > hi:
            return None
        ref = x[self.law.hold_axis] if prefer is None else prefer
        return float(min(max(ref, lo), hi))

    # --- decision -------------------------------------------------------------------------
    def decide(self, state, proposal) -> tuple[Any, Decision]:
        t0 = time.perf_counter()
        s = validate_state(state, self.state_dim)
        u_p, ranking = self._parse_proposal(proposal)
        self._u_prop = u_p
        if not self._started:
            raise RuntimeError("InvariantSetFilter.decide() called before reset()")
        if self.hold is None:
            self.hold = self._find_hold(s, None)
        if self.hold is None:
            self.n_stuck += 1
            h_lo, h_hi = self.law.hold_box
            h0 = np.clip(s[self._dims][self._axes], h_lo, h_hi)
            if not self.law.quantised:
                assert u_p is not None and self.input_box is not None  # checked in __init__
                u_b = np.clip(self.law.input(s, h0 if self._multi else float(h0[0])),
                              self.input_box.lo, self.input_box.hi)
                return self._input_record(u_p, u_b, "stuck", 1, 0, t0, False)
            return self._record(ranking[0], self.law.action(s, float(h0[0]), self.values),
                                "stuck", ranking.size, t0)
        if u_p is not None:
            return self._decide_input(s, u_p, t0)
        n = self.state_dim
        lo1, hi1 = self.model.step_arrays(np.broadcast_to(s, (ranking.size, n)),
                                          np.broadcast_to(s, (ranking.size, n)), ranking)
        holds = self._holds(lo1, hi1)
        ok = ~np.isnan(holds)
        if ok.any():
            i = int(np.argmax(ok))
            self.hold = float(holds[i])
            mode = "approved" if i == 0 else "reproposed"
            return self._record(ranking[0], int(ranking[i]), mode, i + 1, t0)
        a = self.law.action(s, self.hold, self.values)
        return self._record(ranking[0], a, "backup", ranking.size, t0)

    def _holds(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray:
        """Step 1's test for predicted boxes ``(K, n)``: per box the hold value ``h₀'`` with
        the box inside the state limits and ``P + h₀' e_hold`` (the held value when it
        fits, else the nearest that does), NaN where none exists, ``(K,)``."""
        lim = self.spec.state_limits
        assert self.polytope is not None and self.hold is not None  # a hold was found
        if self._multi:
            return self.polytope.hold_points_of_states(lo1, hi1, self._lim_lo, self._lim_hi,
                                                       self.hold)
        inside = np.all((lo1 >= lim.lo) & (hi1 <= lim.hi), axis=1)
        c = 0.5 * (lo1 + hi1)[:, self._dims]
        r = np.maximum(hi1[:, self._dims] - c, c - lo1[:, self._dims])
        h_lo, h_hi = self.polytope.hold_intervals(c, r)
        ok = inside & (h_lo <= h_hi)
        held = np.minimum(np.maximum(self.hold, h_lo), h_hi)
        return np.where(ok, held, np.nan)

    def _input_test(self, lo1: np.ndarray, hi1: np.ndarray) -> Any:
        """Step 1's test for one predicted box ``(n,)``: the hold value to keep, or None
        (several hold axes: a box the last :meth:`_screen` tested reuses its result, the
        screen being this same test)."""
        if self._multi:
            last = self._last_screen
            if last is not None:
                k = box_row_index(last[0], last[1], lo1, hi1)
                if k >= 0:
                    hv = last[2][k]
                    return None if np.isnan(hv[0]) else hv.copy()
            hv = self._holds(lo1[None], hi1[None])[0]
            return None if np.isnan(hv).any() else hv.copy()
        h = float(self._holds(lo1[None], hi1[None])[0])
        return None if np.isnan(h) else h

    def _screen(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray:
        """Step 1's test, batched over boxes ``(K, n)``: ``(K,)`` bool (exact, not only a
        necessary condition)."""
        h = self._holds(lo1, hi1)
        if self._multi:
            self._last_screen = (lo1, hi1, h)
            return ~np.isnan(h[:, 0])
        return ~np.isnan(h)

    def _decide_input(self, s: np.ndarray, u_p: np.ndarray, t0: float):
        """A continuous proposal (module docstring): unchanged when it passes, else the
        nearest passing input, else the hold law's row."""
        first = self._first_boxes(s)
        self._last_screen = None
        lo1, hi1 = first(u_p[None])
        h = self._input_test(lo1[0], hi1[0])
        if h is not None:
            self.hold = h
            return self._input_record(u_p, u_p, "approved", 1, 0, t0, False)
        assert self.hold is not None and self.input_box is not None  # decide checked both
        if not self.law.quantised:
            u_b = np.clip(self.law.input(s, self.hold), self.input_box.lo, self.input_box.hi)
            rows = nearest_rows(self.model.actions, u_p, N_ROW_TARGETS)
            targets = [u_b] + [self.model.actions[r] for r in rows]
        else:
            b = self.law.action(s, self.hold, self.values)
            rows = [b] + nearest_rows(self.model.actions, u_p, N_ROW_TARGETS, exclude=[b])
            targets = [self.model.actions[r] for r in rows]
        found = nearest_safe_input(u_p, targets, self.input_box,
                                   first, self._input_test, grid=SEARCH_GRID,
                                   refine=SEARCH_REFINE, screen=self._screen,
                                   max_tests=SEARCH_MAX_TESTS)
        if found is not None:
            self.hold = found.result if self._multi else float(found.result)
            return self._input_record(u_p, found.u, "reproposed", found.n_tested, 0, t0, False)
        if not self.law.quantised:
            return self._input_record(u_p, u_b, "backup", 1, 0, t0, False)
        return self._record(-1, b, "backup", 1, t0)

    def _first_boxes(self, s: np.ndarray):
        """``u (K, m) -> (lo, hi)``: the model's boxes ``(K, n)`` from the point state ``s``
        under each input (what :func:`~safe_explore.filters.search.first_boxes_of` gives;
        the repeated state rows are built once per ``K`` and decision)."""
        model = self.model
        reps: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def first(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            k = u.shape[0]
            r = reps.get(k)
            if r is None:
                r = reps[k] = (repeat_rows(s, k), repeat_rows(s, k))
            return model.step_inputs(r[0], r[1], u, u)

        return first

    def _record(self, proposed: int, action: int, mode, n_props: int, t0: float):
        if self.continuous:  # a row of the action table, as an input vector
            assert self._u_prop is not None  # decide keeps a continuous decision's proposal
            return self._input_record(self._u_prop, self.model.actions[action], mode, n_props,
                                      0, t0, False, row=action)
        ms = (time.perf_counter() - t0) * 1e3
        return action, Decision(int(proposed), int(action), mode, int(n_props), 0, ms, False)

    def _snapshot(self):
        """What :meth:`decide` changes: the held value, the counters, the flags."""
        hold = self.hold.copy() if isinstance(self.hold, np.ndarray) else self.hold
        return (hold, self.n_stuck, self.certified_start, self._started)

    def _restore(self, snap) -> None:
        self.hold, self.n_stuck, self.certified_start, self._started = snap

    # --- certificate ----------------------------------------------------------------------
    def certificate(self) -> InvariantPolytope:
        """The polytope ``P`` (with its law), for
        :func:`~safe_explore.filters.certified.invariant_check.check_invariant_polytope`."""
        if self.polytope is None:
            raise RuntimeError("no certified polytope for the current model")
        return self.polytope
