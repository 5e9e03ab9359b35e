"""A certified filter over a library of free hold points (docs/rotorpy.md).

For a task whose bounding model is a :class:`~safe_explore.models.piecewise.
PiecewiseIntervalModel` partitioned over components that are *not* the hold axes (the
rotorpy room: cells over the velocities, hold axes the three positions), and a continuous
position-hold law ``u = −K (x − E h)`` with a hold *box* ``H`` of several axes:

1. **Certificate** (built once, re-checked by :func:`check_hold_point_polytope`): a robust
   invariant polytope ``P`` of the law for the interval hull of the cells the certified set
   ``⋃_{h∈H} P + E h`` meets (:func:`synthesise_hold_point_polytope`: A's linear synthesis,
   :func:`~safe_explore.filters.certified.invariant_set.synthesise_invariant_polytope`, run
   on the hull, the region of cells grown until it settles, as
   :func:`~safe_explore.filters.certified.invariant_set.synthesise_piecewise_invariant_polytope`
   does for one hold axis). For every ``h ∈ H`` and every state of ``P + E h``, the law's
   successor lies in ``P + E h`` (the model being sound) and inside the law's safe box.
2. **Usable hold points** (run time, from the knowledge map): a lattice point ``h`` of ``H``
   (the map's cell centres) is usable when the box hull of the positions of ``P + E h``
   (``h ± b``, ``b`` the polytope's unit-row bounds on the hold axes) is known-safe in the
   map (every cell it touches known free: the map's fatal set is the env's, already grown by
   the body radius). The free set only grows, so a usable point stays usable.
3. **Decision** at a state ``s`` with a held usable ``h`` (``s ∈ P + E h``): a proposal
   ``u_p`` whose sound one-step image ``F̄({s}, {u_p})`` lies in ``P + E h'`` for a usable
   lattice point ``h'`` is executed (``approved``; ``h'`` is held); else the passing input
   nearest to ``u_p`` on the segments to the law's input at ``h`` and to the nearest table
   rows (``reproposed``, :func:`~safe_explore.filters.search.nearest_safe_input`); else the
   law at ``h`` (``backup``: by invariance the successor stays in ``P + E h``). ``stuck``
   only when the state lies in no usable ``P + E h`` (counted in ``n_stuck``).

**Invariant**: from a certified start every successor lies in some usable ``P + E h``, so
in the known-free set: no fatal state and no ``stuck`` step — *relative to the identified
model*: the certificate is only as sound as the model's data (escapes are seen by the
run-time monitor, which inflates the model; the polytope is then rebuilt, or the filter
reports ``stuck``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from safe_explore.filters.base import Decision, SafetyFilter, validate_reading, validate_state
from safe_explore.filters.certified.certificate import CertificateReport
from safe_explore.filters.certified.invariant_check import (
    check_invariant_polytope,
    footprint_cells,
)
from safe_explore.filters.certified.invariant_set import (
    EIGEN,
    POLYGON,
    TAIL,
    InvariantPolytope,
    SynthesisError,
    disturbance_bound,
    footprint_state_box,
    interval_parts,
    synthesise_invariant_polytope,
    uncertainty_bound,
)
from safe_explore.filters.search import first_boxes_of, nearest_rows, nearest_safe_input
from safe_explore.models.base import BoundingModel
from safe_explore.models.hold_law import HoldLaw
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel
from safe_explore.perception.knowledge_map import KnowledgeMap
from safe_explore.perception.sensor import SensorReading
from safe_explore.spec import SafetySpec, SpecError

__all__ = ["HoldPointConfig", "HoldPointFilter", "check_hold_point_polytope",
           "synthesise_hold_point_polytope"]


# --- certificate ---------------------------------------------------------------------------
def _unit_bounds(poly: InvariantPolytope) -> np.ndarray:
    """``b`` ``(n,)``: the least bound of each unit row (the polytope's box hull radii)."""
    n = len(poly.law.dims)
    eye = np.eye(n)
    b = np.empty(n)
    for i in range(n):
        hit = np.flatnonzero(np.all(poly.rows == eye[i], axis=1))
        if hit.size == 0:
            raise ValueError(f"the polytope has no unit row for component {poly.law.dims[i]}")
        b[i] = poly.bounds[hit].min()
    return b


def _complete_tail(poly: InvariantPolytope, model: LinearIntervalModel,
                   eta: float) -> InvariantPolytope:
    """Give the last block's rows a bound the checker accepts when the closed loop has no
    slow real mode (every ``|λ| ≤`` the synthesis' eigen threshold, so it added no
    eigen-rows): the left eigenvectors ``e`` of ``M = mid A − mid B K`` as
    :data:`EIGEN` rows (a complex pair ``a ± i b``: the rows ``a`` and ``b``), each bounded
    by its own one-step invariance ``h_e = (1 + eta) |e| (d + w) / (1 − g)``, ``g = |λ|``
    (a pair: ``|Re λ| + |Im λ|``, one bound, the larger, for both rows; ``d`` the
    disturbance bound, ``w`` the uncertainty bound on ``P``). A row added only shrinks
    ``P`` (so ``w`` stays a bound); the checker verifies the result."""
    if not np.any(poly.successor == TAIL) or np.any(np.isin(poly.successor, (EIGEN, POLYGON))):
        return poly
    law = poly.law
    Am, Ar, Bm, _, _, _ = interval_parts(model, law)
    M = Am - Bm @ law.gain_matrix
    ev, W = np.linalg.eig(M.T)
    rows: list[np.ndarray] = []
    gains: list[float] = []
    group: list[int] = []
    for k in range(ev.size):
        if abs(ev[k].imag) <= 1e-12:
            pair = [W[:, k].real]
        elif ev[k].imag > 0:
            pair = [W[:, k].real, W[:, k].imag]
        else:
            continue  # the conjugate's pair
        scale = max(np.abs(r).max() for r in pair)
        rows.extend(r / scale for r in pair)
        # a M = α a − β b, b M = β a + α b for w = a + i b, λ = α + i β
        gains.extend([abs(ev[k].real) + abs(ev[k].imag)] * len(pair))
        group.extend([k] * len(pair))
    lam = np.asarray(gains)
    if lam.max() >= 1.0:
        raise SynthesisError(f"a mode of the hold law's closed loop has |Re λ| + |Im λ| = "
                             f"{lam.max():.4g} >= 1: its rows bound no last block")
    E = np.asarray(rows)
    d = disturbance_bound(model, law)
    b = _unit_bounds(poly)
    w = uncertainty_bound(Ar, poly.rows, poly.bounds, b)
    h_e = (1.0 + eta) * (np.abs(E) @ (d + w)) / (1.0 - lam)
    g = np.asarray(group)
    for k in np.unique(g):  # a pair's two rows share one bound (each row's image needs both)
        h_e[g == k] = h_e[g == k].max()
    return replace(poly, rows=np.vstack([poly.rows, E]),
                   bounds=np.concatenate([poly.bounds, h_e]),
                   successor=np.concatenate([poly.successor,
                                             np.full(E.shape[0], EIGEN, dtype=np.int64)]))


def _met_cells(model: PiecewiseIntervalModel, flo: np.ndarray, fhi: np.ndarray) -> set[int]:
    return set(int(k) for k in model.cells_meeting(flo, fhi))


def synthesise_hold_point_polytope(model: PiecewiseIntervalModel, law: HoldLaw,
                                   depth: int = 20, eta: float = 0.002,
                                   max_rounds: int = 12) -> InvariantPolytope:
    """A robust invariant polytope ``P`` of ``law`` (any number of hold axes) for a
    piecewise model partitioned over components of ``law.dims`` (module docstring, 1).

    The region of cells starts with those the law's targets (``E h``, zero elsewhere on
    ``law.dims``) meet; each round synthesises ``P`` for the region's hull
    (:meth:`~safe_explore.models.piecewise.PiecewiseIntervalModel.hull_model`), completes
    its last block (:func:`_complete_tail`), and adds the cells the certified set's
    footprint meets, until it stays inside the region (the result's ``cells``). Raises
    :class:`~safe_explore.filters.certified.invariant_set.SynthesisError` naming the round
    and the failed condition (a footprint leaving the domain or meeting an unknown cell, or
    the hull's synthesis failing: its message says which bound, by how much).
    """
    if not isinstance(model, PiecewiseIntervalModel):
        raise TypeError(f"need a PiecewiseIntervalModel, got {type(model).__name__}")
    dims = list(law.dims)
    if any(d not in dims for d in model.dims):
        raise SynthesisError(f"the partition components {model.dims} must be among the "
                             f"law's components {law.dims}")
    inside = np.isin(np.arange(model.state_dim), dims)
    lo = np.where(inside, 0.0, model.domain.lo)
    hi = np.where(inside, 0.0, model.domain.hi)
    h_lo, h_hi = law.hold_box
    ax = [dims[a] for a in law.hold_axes]
    lo[ax], hi[ax] = h_lo, h_hi
    region = _met_cells(model, lo, hi)
    for rnd in range(max_rounds):
        if -1 in region:
            raise SynthesisError(f"round {rnd}: the certified set leaves the piecewise "
                                 f"model's domain along {model.dims}")
        unknown = sorted(k for k in region if not model.known[k])
        if unknown:
            raise SynthesisError(f"round {rnd}: the certified set meets unknown cells "
                                 f"{unknown[:6]} (too few transitions: unsafe)")
        hull = model.hull_model(sorted(region))
        try:
            poly = synthesise_invariant_polytope(hull, law, depth=depth, eta=eta)
            poly = _complete_tail(poly, hull, eta)
        except SynthesisError as exc:
            raise SynthesisError(f"round {rnd}, on the hull of the {len(region)} cells "
                                 f"{sorted(region)}: {exc}") from None
        flo, fhi = footprint_state_box(poly, model.state_dim)
        met = _met_cells(model, flo, fhi)
        if met <= region:
            return replace(poly, cells=np.array(sorted(region), dtype=np.int64))
        region |= met
    raise SynthesisError(f"the region of cells did not settle in {max_rounds} rounds")


def check_hold_point_polytope(poly: InvariantPolytope,
                              model: PiecewiseIntervalModel) -> CertificateReport:
    """Re-verify a hold-point polytope from its arrays, its law and the model alone.

    (0) the box hull of ``⋃_{h∈H} P + E h`` (unit rows, hold box added) lies in the model's
    domain on every component of ``law.dims``, and every cell it meets along the partition
    is known and among ``poly.cells``; then the linear checks 1–5 of
    :func:`~safe_explore.filters.certified.invariant_check.check_invariant_polytope` on the
    interval hull of those cells' models (elementwise min/max, computed here). The usable
    points are a run-time test re-checked from the map (:meth:`HoldPointFilter.usable`).
    """
    problems: list[str] = []
    law = poly.law
    dims = list(law.dims)

    def fail() -> CertificateReport:
        return CertificateReport(False, tuple(problems[:50]), n_cells=int(poly.rows.shape[0]))

    if not isinstance(model, PiecewiseIntervalModel):
        problems.append(f"need a PiecewiseIntervalModel, got {type(model).__name__}")
        return fail()
    if any(d not in dims for d in model.dims):
        problems.append(f"the partition components {model.dims} are not all among the "
                        f"law's components {law.dims}")
        return fail()
    if poly.cells is None or len(poly.cells) == 0:
        problems.append("the polytope names no cells of the piecewise model")
        return fail()
    named = np.unique(np.asarray(poly.cells, dtype=np.int64))
    if named[0] < 0 or named[-1] >= len(model.cells):
        problems.append(f"the polytope's cells must index the model's {len(model.cells)} "
                        "cells")
        return fail()
    try:
        b = _unit_bounds(poly)
    except ValueError as exc:
        problems.append(str(exc))
        return fail()
    lo, hi = -b, b.copy()
    h_lo, h_hi = law.hold_box
    axes = list(law.hold_axes)
    lo[axes] += h_lo
    hi[axes] += h_hi
    met, _, found = footprint_cells(model, dims, lo, hi)
    problems += found
    if met is None:
        return fail()
    missing = np.setdiff1d(met, named)
    if missing.size:
        problems.append(f"the certified set meets {missing.size} cells the polytope was not "
                        f"built for: {missing.tolist()[:6]}")
    models = [model.cells[int(c)] for c in named]
    if any(m is None for m in models):
        problems.append("the polytope's cells include unknown cells (no model: unsafe)")
        return fail()
    known = [m for m in models if m is not None]
    hull = LinearIntervalModel(
        np.min([m.A_lo for m in known], axis=0), np.max([m.A_hi for m in known], axis=0),
        np.min([m.B_lo for m in known], axis=0), np.max([m.B_hi for m in known], axis=0),
        np.min([m.c_lo for m in known], axis=0), np.max([m.c_hi for m in known], axis=0),
        model.actions, model.dt)
    rep = check_invariant_polytope(poly, hull)
    found = problems + list(rep.problems)
    return CertificateReport(not found, tuple(found[:50]), n_cells=rep.n_cells)


# --- the filter ----------------------------------------------------------------------------
@dataclass(frozen=True)
class HoldPointConfig:
    """Settings of :class:`HoldPointFilter`.

    ``depth``: powers of the closed loop per base direction (20: deeper chains of a fast
    loop shrink below the checker's relative rounding margin, docs/rotorpy.md); ``eta``:
    relative slack of the bounds; ``max_candidates``: most lattice points tested per
    predicted box (nearest to the box's centre first).
    """

    depth: int = 20
    eta: float = 0.002
    max_candidates: int = 512

    def __post_init__(self) -> None:
        for name in ("depth", "max_candidates"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
            object.__setattr__(self, name, int(v))
        if not (np.isfinite(self.eta) and self.eta > 0):
            raise ValueError(f"eta must be a positive number, got {self.eta!r}")
        object.__setattr__(self, "eta", float(self.eta))


#: table rows nearest to a failed proposal searched after the law's input, grid points and
#: bisection steps per segment and the budget of tests (as ``certified-invariant``)
N_ROW_TARGETS = 2
SEARCH_GRID = 4
SEARCH_REFINE = 6
SEARCH_MAX_TESTS = 16


class HoldPointFilter(SafetyFilter):
    """Certified filter over a library of free hold points (module docstring)."""

    name = "certified-hold-points"
    supports_continuous = True

    def __init__(self, spec: SafetySpec, config: HoldPointConfig | None = None,
                 law: HoldLaw | None = None) -> None:
        cfg = self.settings_from(spec, config, HoldPointConfig)
        spec.require_state_observation("the certified-hold-points filter")
        # the map first, then the law: each refusal names the one missing field
        if spec.map_grid is None or spec.perceived_dims is None:
            raise SpecError(f"{spec.name}: the certified-hold-points filter needs a map grid "
                            "over the hold axes (map_grid, perceived_dims)")
        law = law if law is not None else spec.hold_law
        if law is None:
            raise SpecError(f"{spec.name}: the certified-hold-points filter needs a hold law "
                            "(the spec's hold_law, or law=...)")
        if not isinstance(law, HoldLaw) or law.quantised:
            raise SpecError(f"{spec.name}: the certified-hold-points filter needs a "
                            "continuous HoldLaw (quantised=False)")
        if spec.input_box is None:
            raise SpecError(f"{spec.name}: the certified-hold-points filter needs the "
                            "continuous task (input_box); the finite action set is not "
                            "supported")
        hold_dims = tuple(law.dims[a] for a in law.hold_axes)
        if tuple(spec.perceived_dims) != hold_dims:
            raise SpecError(f"{spec.name}: the hold axes {hold_dims} must be the perceived "
                            f"components {tuple(spec.perceived_dims)}")
        if not isinstance(spec.model, PiecewiseIntervalModel):
            raise SpecError(f"{spec.name}: the certified-hold-points filter needs a "
                            f"PiecewiseIntervalModel, got {type(spec.model).__name__}")
        super().__init__(spec.n_actions, spec.state_dim, spec.input_box)
        self.spec = spec
        self.config = cfg
        self.law = law
        self.knowledge_map = KnowledgeMap(spec.map_grid)
        self._dims = list(law.dims)
        self._axes = list(law.hold_axes)
        grid = spec.map_grid
        h_lo, h_hi = law.hold_box
        # the lattice: the map's cell centres inside the hold box, per axis
        self._lattice = []
        for k in range(len(self._axes)):
            c = grid.origin[k] + (np.arange(grid.shape[k]) + 0.5) * grid.cell_size[k]
            self._lattice.append(c[(c >= h_lo[k]) & (c <= h_hi[k])])
        self.model: PiecewiseIntervalModel = spec.model
        self.polytope: InvariantPolytope | None = None
        self._build(spec.model, strict=True)
        self.hold: np.ndarray | None = None
        self.n_stuck = 0
        self.certified_start = False
        self._first = True
        self._started = False
        self._last: tuple[np.ndarray, np.ndarray, list[Any]] | None = None

    # --- certificate ------------------------------------------------------------------
    def _build(self, model: PiecewiseIntervalModel, strict: bool) -> None:
        try:
            poly = synthesise_hold_point_polytope(model, self.law, self.config.depth,
                                                  self.config.eta)
            rep = check_hold_point_polytope(poly, model)
            if not rep.ok:
                raise SynthesisError(f"the hold-point polytope fails the independent check: "
                                     f"{rep.problems[0]}")
        except (SynthesisError, ValueError, TypeError):
            if strict:
                raise
            self.polytope = None
            return
        self.polytope = poly
        self.model = model
        V = np.ascontiguousarray(poly.rows)
        self._V = V
        self._absV = np.abs(V)
        self._VE = np.ascontiguousarray(V[:, self._axes])
        self._h = np.asarray(poly.bounds)
        self._reach = _unit_bounds(poly)[self._axes]

    def certificate(self) -> InvariantPolytope:
        """The polytope ``P`` with its law and cells, for :func:`check_hold_point_polytope`."""
        if self.polytope is None:
            raise RuntimeError("no certified polytope for the current model")
        return self.polytope

    def usable(self, holds: np.ndarray) -> np.ndarray:
        """Whether each hold point ``(N, p)`` (m) is usable: inside the hold box and the box
        ``h ± b`` (``b`` ``(p,)`` the polytope's reach on the hold axes) known-safe in the
        filter's knowledge map, ``(N,)`` bool (module docstring, 2)."""
        H = np.atleast_2d(np.asarray(holds, dtype=np.float64))
        if self.polytope is None:
            return np.zeros(H.shape[0], dtype=bool)
        lo, hi = self.law.hold_box
        inside = np.all((H >= lo) & (H <= hi), axis=1)
        return inside & self.knowledge_map.known_safe(H - self._reach, H + self._reach)

    def _contains(self, c: np.ndarray, r: np.ndarray, H: np.ndarray) -> np.ndarray:
        """Whether the box ``[c ± r]`` of ``x[dims]`` lies in ``P + E h`` for each row of
        ``H`` ``(N, p)``: ``|v_j · c − (v_j E) h| + |v_j| · r ≤ h_j`` (less a relative
        margin of 1e-12)."""
        vc = self._V @ c
        veh = self._VE @ H.T                                      # (J, N)
        lhs = np.abs(vc[:, None] - veh) + (self._absV @ r)[:, None]
        tol = 1e-12 * (np.abs(vc)[:, None] + np.abs(veh) + self._h[:, None])
        return np.all(lhs <= self._h[:, None] - tol, axis=0)

    def _find(self, lo1: np.ndarray, hi1: np.ndarray, prefer: np.ndarray | None
              ) -> np.ndarray | None:
        """A usable lattice hold point ``h`` with the state box ``[lo1, hi1]`` ``(n,)``
        inside ``P + E h`` and the state limits (``prefer`` first, then the lattice points
        nearest to the box's centre), or None."""
        if self.polytope is None:
            return None
        lim = self.spec.state_limits
        if not (np.all(lo1 >= lim.lo) and np.all(hi1 <= lim.hi)):
            return None
        x_lo, x_hi = lo1[self._dims], hi1[self._dims]
        c = 0.5 * (x_lo + x_hi)
        r = np.maximum(x_hi - c, c - x_lo)
        if prefer is not None and self._contains(c, r, prefer[None])[0] \
                and self.usable(prefer[None])[0]:
            return prefer.copy()
        ca, ra = c[self._axes], r[self._axes]
        axes = []
        for k, lat in enumerate(self._lattice):
            a = lat[(lat >= ca[k] + ra[k] - self._reach[k])
                    & (lat <= ca[k] - ra[k] + self._reach[k])]
            if a.size == 0:
                return None
            axes.append(a)
        H = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
        ref = ca if prefer is None else prefer
        order = np.argsort(np.linalg.norm(H - ref, axis=1), kind="stable")
        H = H[order[:self.config.max_candidates]]
        ok = self.usable(H)
        if not ok.any():
            return None
        H = H[ok]
        inside = self._contains(c, r, H)
        if not inside.any():
            return None
        return H[int(np.argmax(inside))].copy()

    # --- events -------------------------------------------------------------------------
    def reset(self, state: np.ndarray) -> None:
        """Start an episode at ``state`` (the map is cleared; the start is certified when,
        at the first decision, after the first reading, it lies in a usable ``P + E h``)."""
        validate_state(state, self.state_dim)
        self.knowledge_map.reset()
        self.hold = None
        self.certified_start = False
        self._first = True
        self._started = True

    def observe(self, reading: SensorReading) -> None:
        """Record a range-sensor reading in the knowledge map."""
        self.knowledge_map.update(validate_reading(reading, self.knowledge_map.grid.shape))

    @property
    def knowledge(self) -> KnowledgeMap:
        """The filter's knowledge map (unknown / free / fatal cells of the hold axes)."""
        return self.knowledge_map

    def update_model(self, model: BoundingModel) -> None:
        """Rebuild the certificate for a replacement model (a monitor's
        :class:`~safe_explore.models.inflated.InflatedModel` of the piecewise model is kept
        piecewise, its pads on every cell's ``[c]``); when none is found or the checker
        rejects it, every later step is ``stuck``. The held point is re-found."""
        if isinstance(model, InflatedModel) and isinstance(model.base, PiecewiseIntervalModel):
            model = model.base.with_padding(model.pad_lo, model.pad_hi)
        if isinstance(model, PiecewiseIntervalModel):
            self._build(model, strict=False)
        else:
            self.polytope = None
        self.hold = None

    # --- decision -----------------------------------------------------------------------
    def decide(self, state, proposal) -> tuple[Any, Decision]:
        t0 = time.perf_counter()
        if not self._started:
            raise RuntimeError("HoldPointFilter.decide() called before reset()")
        s = validate_state(state, self.state_dim)
        u_p, _ = self._parse_proposal(proposal)
        assert u_p is not None and self.input_box is not None  # a continuous filter
        if self.hold is None:
            self.hold = self._find(s, s, None)
        if self._first:
            self.certified_start = self.hold is not None
            self._first = False
        box = self.input_box
        if self.hold is None:
            self.n_stuck += 1
            h_lo, h_hi = self.law.hold_box
            h0 = np.clip(s[self._dims][self._axes], h_lo, h_hi)
            u_b = np.clip(self.law.input(s, h0), box.lo, box.hi)
            return self._input_record(u_p, u_b, "stuck", 1, 0, t0, False)
        first = first_boxes_of(self.model, s, s)
        self._last = None
        lo1, hi1 = first(u_p[None])
        h = self._find(lo1[0], hi1[0], self.hold)
        if h is not None:
            self.hold = h
            return self._input_record(u_p, u_p, "approved", 1, 0, t0, False)
        u_b = np.clip(self.law.input(s, self.hold), box.lo, box.hi)
        rows = nearest_rows(self.model.actions, u_p, N_ROW_TARGETS)
        targets = [u_b] + [self.model.actions[r] for r in rows]
        found = nearest_safe_input(u_p, targets, box, first, self._test, grid=SEARCH_GRID,
                                   refine=SEARCH_REFINE, screen=self._screen,
                                   max_tests=SEARCH_MAX_TESTS)
        if found is not None:
            self.hold = np.asarray(found.result, dtype=np.float64)
            return self._input_record(u_p, found.u, "reproposed", found.n_tested, 0, t0,
                                      False)
        return self._input_record(u_p, u_b, "backup", 1, 0, t0, False)

    def _screen(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray:
        """The one-step test batched over boxes ``(K, n)``: ``(K,)`` bool (exact; its hold
        points are kept for :meth:`_test`)."""
        res = [self._find(lo1[k], hi1[k], self.hold) for k in range(lo1.shape[0])]
        self._last = (lo1, hi1, res)
        return np.array([h is not None for h in res], dtype=bool)

    def _test(self, lo1: np.ndarray, hi1: np.ndarray) -> np.ndarray | None:
        """The one-step test for one box ``(n,)``: the hold point to keep, or None."""
        last = self._last
        if last is not None:
            k = np.flatnonzero((last[0] == lo1).all(axis=1) & (last[1] == hi1).all(axis=1))
            if k.size:
                h = last[2][int(k[0])]
                return None if h is None else h.copy()
        return self._find(lo1, hi1, self.hold)

    def _snapshot(self) -> Any:
        hold = None if self.hold is None else self.hold.copy()
        return (hold, self.n_stuck, self.certified_start, self._first, self._started)

    def _restore(self, snap: Any) -> None:
        (self.hold, self.n_stuck, self.certified_start, self._first,
         self._started) = snap
