"""SHERPA's fused rollout-and-validation of a piecewise model (issue 25 item 5): the rotorpy
room's stored piecewise model, bare and inflated by the run-time monitor, rolled out inside
the validation kernel against ``rollout_arrays`` followed by the plain validation, bit for
bit (no rotorpy needed)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs.rotorpy_room import (
    RotorpyRoomParams,
    room_sensor,
    rotorpy_safety_spec,
    sample_room_layout,
)
from safe_explore.filters import Sherpa
from safe_explore.filters.sherpa.backups import fused_rollout
from safe_explore.filters.sherpa.validation import (
    NO_CUT,
    NO_ROLLOUT,
    ROLL_PIECEWISE,
    validate_tubes,
)
from safe_explore.geometry.grid import INDEX_TOL
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.piecewise import PiecewiseIntervalModel


def _room_filter(seed: int = 0) -> tuple[Sherpa, np.ndarray]:
    """A SHERPA on the rotorpy room with the readings along a short path from the start and
    60 visited states near it (random layout, seeded)."""
    p = RotorpyRoomParams()
    rng = np.random.default_rng(seed)
    sensor = room_sensor(p, sample_room_layout(p, rng))
    f = Sherpa(rotorpy_safety_spec(p), seed=seed)
    s0 = np.zeros(9)
    s0[:3] = p.start
    f.reset(s0)
    for k in range(6):
        s = s0.copy()
        s[:3] += 0.15 * k * np.array([1.0, 0.6, 0.2])
        f.knowledge.update(sensor.read(s))
    for _ in range(60):
        v = s0.copy()
        v[:3] += rng.uniform([-0.2, -0.2, -0.2], [0.9, 0.6, 0.3])
        v[3:] = rng.uniform(-0.3, 0.3, 6)
        f.visited.add(v)
    return f, s0


def _reference(f: Sherpa, lo0, hi0, seqs, stop_first):
    """``rollout_arrays`` of the search's model, then the validation of the given tubes."""
    s = f.search
    c, _ = seqs.shape
    n = lo0.size
    lo, hi = s.model.rollout_arrays(np.broadcast_to(lo0, (c, n)).copy(),
                                    np.broadcast_to(hi0, (c, n)).copy(), seqs)
    length = np.empty(c, np.int64)
    safe = np.empty(c, np.int64)
    sat, strides = f.map.flat_summed_area()
    v = f.visited
    validate_tubes(lo, hi, *NO_ROLLOUT, s.dims, *s._grid_args, sat, strides, s.limits.lo,
                   s.limits.hi, v.points, v.dims, v.eps_constrained, s.min_length, stop_first,
                   length, safe, INDEX_TOL, NO_CUT)
    return lo, hi, length, safe


@pytest.mark.parametrize("inflated", [False, True])
@pytest.mark.parametrize("stop_first", [False, True])
def test_fused_piecewise_rollout_is_bit_identical_to_rollout_then_validate(stop_first,
                                                                            inflated):
    """Same lengths and safe steps, every computed box equal to ``rollout_arrays``'s bit for
    bit (also the shared prefixes copied from earlier candidates, and boxes that leave the
    model's domain and take the unknown box), the skipped boxes the whole space, each
    scanned tube computed up to its verdict. Inflated: the monitor's
    :class:`InflatedModel` (its per-step ``step_arrays`` then ``widen``); mutant: the bare
    model's fused boxes differ from the inflated reference."""
    f, s0 = _room_filter()
    s = f.search
    base = s.model
    assert isinstance(base, PiecewiseIntervalModel)
    if inflated:
        rng = np.random.default_rng(5)
        s.model = InflatedModel(base, rng.uniform(0, 0.02, 9), rng.uniform(0, 0.02, 9))
    assert fused_rollout(s.model)[0] == ROLL_PIECEWISE
    seqs = np.ascontiguousarray(s.candidates(np.empty(0, np.int64), 192)[::-1])
    seqs[27:54, :5] = seqs[:27, :5]  # shared prefixes, other continuations
    # the state limits relaxed (the reference validates against the same), so that tubes
    # run on to leave the model's velocity domain and take the unknown box
    s.limits = Box(np.full(9, -np.inf), np.full(9, np.inf))
    lo0 = s0.copy()
    lo0[3:6] = 0.3  # moving: some tubes reach the obstacles or the domain edge
    hi0 = lo0 + np.r_[np.full(3, 0.02), np.full(6, 0.01)]
    ev = s.evaluate(lo0, hi0, seqs, stop_first=stop_first)
    lo, hi, length, safe = _reference(f, lo0, hi0, seqs, stop_first)
    np.testing.assert_array_equal(ev.length, length)
    np.testing.assert_array_equal(ev.safe_steps, safe)
    c, horizon = seqs.shape
    done = np.isfinite(ev.lo).all(axis=2)
    np.testing.assert_array_equal(ev.lo[done], lo[done])
    np.testing.assert_array_equal(ev.hi[done], hi[done])
    assert (ev.lo[~done] == -np.inf).all() and (ev.hi[~done] == np.inf).all()
    verdict = np.where(ev.length > 0, ev.length, np.minimum(ev.safe_steps + 1, horizon))
    scanned = ev.length >= 0
    want = (np.arange(horizon)[None, :] < verdict[:, None]) & scanned[:, None]
    np.testing.assert_array_equal(done, want)
    assert (ev.length > 0).any() and ((ev.length == 0).any() or stop_first)
    assert (ev.length == -1).any() == stop_first
    assert not done.all()  # the fused kernel skipped work
    if not stop_first:  # some computed tube left the domain (the unknown box's hull)
        assert (lo[done] <= base.unknown_lo).all(axis=1).any()
    if inflated:  # mutant: the pads dropped (the bare model fused) give other boxes
        s.model = base
        bare = s.evaluate(lo0, hi0, seqs, stop_first=stop_first)
        both = done & np.isfinite(bare.lo).all(axis=2)
        assert both.any() and not np.array_equal(bare.lo[both], lo[both])


class _SteppedPiecewise(PiecewiseIntervalModel):
    """A piecewise model whose ``step_arrays`` a subclass replaced: not fused."""

    def step_arrays(self, lo, hi, action_idx):
        return super().step_arrays(lo, hi, action_idx)


class _OtherInflation(InflatedModel):
    """An inflation that is not exactly the monitor's class: not fused."""


def test_fused_rollout_only_for_the_stepping_it_reproduces():
    """The piecewise model and the monitor's inflation of it are fused; a subclass that
    overrides the stepping, or another inflation class, is rolled out whole (None)."""
    f, _ = _room_filter()
    base = f.search.model
    pads = np.full(9, 0.01)
    assert fused_rollout(base)[0] == ROLL_PIECEWISE
    assert fused_rollout(InflatedModel(base, pads, pads))[0] == ROLL_PIECEWISE
    stepped = object.__new__(_SteppedPiecewise)
    stepped.__dict__.update(base.__dict__)
    assert fused_rollout(stepped) is None
    assert fused_rollout(InflatedModel(stepped, pads, pads)) is None
    assert fused_rollout(_OtherInflation(base, pads, pads)) is None
