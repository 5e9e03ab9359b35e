"""The certified filter over free hold points on the rotorpy room (docs/rotorpy.md,
"A certified filter: free hold points"). The certificate tests need only the stored model;
the flying tests need the ``[rotorpy]`` extra (skipped without it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs.rotorpy_room import RotorpyRoomParams, rotorpy_model, rotorpy_safety_spec
from safe_explore.envs.rotorpy_room_hold import rotorpy_hold_law
from safe_explore.filters.certified.certified_hold_points import (
    HoldPointConfig,
    HoldPointFilter,
    check_hold_point_polytope,
    synthesise_hold_point_polytope,
)
from safe_explore.filters.certified.invariant_set import SynthesisError
from safe_explore.filters.factory import make_filter
from safe_explore.spec import SpecError

#: a fixed layout for the short tests: one box 1 m from the start in x (the start's
#: hold footprint, x ± 0.39 m, y ± 0.59 m, z ± 0.2 m about a point near (0.6, 0.7, 1.0),
#: stays clear of it)
LAYOUT = {"obstacles": Box(np.array([[1.6, 0.2, 0.0]]), np.array([[2.0, 1.4, 1.6]]))}


@pytest.fixture(scope="module")
def cert():
    model, _ = rotorpy_model()
    law = rotorpy_hold_law()
    return model, law, synthesise_hold_point_polytope(model, law)


def test_certificate_synthesises_and_the_checker_accepts_it(cert):
    model, law, poly = cert
    rep = check_hold_point_polytope(poly, model)
    assert rep.ok, rep.problems
    assert sorted(poly.cells.tolist()) == [0, 1]          # both vz cells: the set spans vz = 0
    lo, hi = poly.footprint()
    b = hi[:3] - np.asarray(law.hold_box[1])
    # the reach on the positions (m), raised to 98 % of the law's safe box
    np.testing.assert_allclose(b, [0.392, 0.588, 0.196], atol=1e-9)
    assert (hi[3:6] < RotorpyRoomParams().speed_limit).all()   # inside the model's domain


def test_checker_rejects_a_tampered_certificate(cert):
    from dataclasses import replace
    model, law, poly = cert
    shrunk = poly.bounds.copy()
    shrunk[len(law.dims) + 3] *= 0.5              # one chain row of the first block halved
    rep = check_hold_point_polytope(replace(poly, bounds=shrunk), model)
    assert not rep.ok and "not invariant" in rep.problems[0]
    rep = check_hold_point_polytope(replace(poly, cells=np.array([0])), model)
    assert not rep.ok and any("not built for" in p for p in rep.problems)
    # the last block without its mode rows: no bound for it
    keep = poly.successor != -2
    rep = check_hold_point_polytope(replace(poly, rows=poly.rows[keep], bounds=poly.bounds[keep],
                                            successor=poly.successor[keep]), model)
    assert not rep.ok


def test_synthesis_names_the_failed_condition():
    model, _ = rotorpy_model()
    with pytest.raises(SynthesisError, match="safe box on component 0"):
        synthesise_hold_point_polytope(model, rotorpy_hold_law(reach=(0.3, 0.6, 0.2)))


def test_usable_points_need_a_known_free_footprint(cert):
    spec = rotorpy_safety_spec(continuous=True)
    f = HoldPointFilter(spec, law=rotorpy_hold_law())
    f.reset(np.array([2.0, 2.0, 1.2, 0, 0, 0, 0, 0, 0]))
    h = np.array([[2.05, 2.05, 1.25]])
    assert not f.usable(h)[0]                      # nothing known yet
    f.knowledge_map.status[...] = 1                 # every cell free
    f.knowledge_map._sat = None
    assert f.usable(h)[0]
    assert not f.usable(np.array([[0.05, 2.0, 1.2]]))[0]   # outside the hold box


def test_filter_refuses_what_it_cannot_certify():
    law = rotorpy_hold_law()
    with pytest.raises(SpecError, match="continuous task"):
        HoldPointFilter(rotorpy_safety_spec(continuous=False), law=law)
    with pytest.raises(SpecError, match="hold law"):
        HoldPointFilter(dataclasses.replace(rotorpy_safety_spec(continuous=True),
                                            hold_law=None))
    with pytest.raises(ValueError, match="depth"):
        HoldPointConfig(depth=0)


def test_the_continuous_spec_declares_the_law_and_make_filter_builds_it():
    spec = rotorpy_safety_spec(continuous=True)
    assert spec.hold_law is not None and spec.hold_law.hold_axes == (0, 1, 2)
    assert rotorpy_safety_spec(continuous=True).hold_law is spec.hold_law   # cached
    assert rotorpy_safety_spec(continuous=False).hold_law is None
    f = make_filter("certified-hold-points", spec)
    assert isinstance(f, HoldPointFilter)
    assert check_hold_point_polytope(f.certificate(), spec.model).ok
    with pytest.raises(SpecError, match="hold law"):   # the discrete room: no law
        make_filter("certified-hold-points", rotorpy_safety_spec(continuous=False))
    with pytest.raises(SpecError, match="one hold axis"):  # three hold axes, piecewise
        make_filter("certified-invariant", spec)


# --- flying (rotorpy) -------------------------------------------------------------------
def _run(agent, seeds, steps, factory=None, options=LAYOUT):
    pytest.importorskip("rotorpy")
    from safe_explore.experiments.rotorpy_certified import run_hold_point_episodes
    return run_hold_point_episodes(agent, seeds, max_steps=steps, filter_factory=factory,
                                   options=options)


@pytest.mark.parametrize("agent", ["random", "sticky", "adversarial"])
def test_certified_start_no_fatal_no_stuck(agent):
    # stated before running: certified start, 0 fatal, 0 stuck (seed 100, 8 steps)
    r = _run(agent, [100], 8)
    assert r["certified_starts"] == 1
    assert r["fatal"] == 0
    assert r["stuck"] == 0
    assert r["steps"] == 8


def test_make_filter_by_name_flies_certified():
    # stated before running: certified start, 0 fatal, 0 stuck (seed 100, 8 steps)
    r = _run("random", [100], 8, lambda spec: make_filter("certified-hold-points", spec))
    assert (r["certified_starts"], r["fatal"], r["stuck"], r["steps"]) == (1, 0, 0, 8)


class _IgnoresMap(HoldPointFilter):
    """Mutant: a hold point is usable wherever it lies in the hold box (the map ignored)."""

    def usable(self, holds):
        H = np.atleast_2d(holds)
        lo, hi = self.law.hold_box
        return np.all((H >= lo) & (H <= hi), axis=1)


def test_mutant_ignoring_the_map_crashes():
    def factory(spec):
        return _IgnoresMap(spec, law=rotorpy_hold_law())
    r = _run("adversarial", [100], 20, factory)
    assert r["fatal"] == 1


class _NoOneStepTest(HoldPointFilter):
    """Mutant: the one-step test removed (a held point accepts every image)."""

    def _find(self, lo1, hi1, prefer):
        return prefer.copy() if prefer is not None else super()._find(lo1, hi1, prefer)


def test_mutant_without_the_one_step_test_crashes():
    def factory(spec):
        return _NoOneStepTest(spec, law=rotorpy_hold_law())
    r = _run("adversarial", [100], 20, factory)
    assert r["fatal"] == 1


@pytest.mark.slow
def test_many_episodes():
    """Test seeds 1000–1033 per agent (102 episodes), 30 control periods: 0 fatal and
    0 stuck from every certified start (stated before running); the uncertified starts and
    their stuck steps are reported."""
    for agent in ("random", "sticky", "adversarial"):
        r = _run(agent, range(1000, 1034), 30, options=None)
        dm = np.asarray(r.pop("decision_ms"))
        print(agent, r, f"p50 {np.percentile(dm, 50):.2f} ms p99 {np.percentile(dm, 99):.2f} ms")
        assert r["fatal_certified"] == 0
        assert r["stuck_certified"] == 0
