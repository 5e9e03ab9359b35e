"""The knowledge map's incremental summed-area table and compiled reading update (issue 25
item 5): after every reading the table equals a from-scratch build, and the cells and the
conflict count equal the NumPy rule's, on random 2-D and 3-D maps and readings."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.geometry.grid import Grid
from safe_explore.perception.knowledge_map import (
    FATAL,
    FREE,
    UNKNOWN,
    KnowledgeMap,
    summed_area_table,
)
from safe_explore.perception.sensor import SensorReading


def _numpy_update(status: np.ndarray, reading: SensorReading) -> int:
    """The reading rule written in NumPy (the map's former code): returns the conflicts."""
    block = status[reading.slices]
    new = np.where(reading.fatal, FATAL, FREE).astype(np.int8)
    changed = block == UNKNOWN
    conflict = (block == FREE) & reading.fatal
    changed |= conflict
    block[changed] = new[changed]
    return int(conflict.sum())


def _random_reading(rng: np.random.Generator, shape: tuple[int, ...], truth: np.ndarray,
                    p_fault: float) -> SensorReading:
    """A random block of the map with the true fatal mask, a share ``p_fault`` of its cells
    flipped to fatal (a faulty sensor: conflicts with cells already recorded free)."""
    n = np.asarray(shape)
    i0 = rng.integers(0, n)
    i1 = np.minimum(i0 + rng.integers(0, np.maximum(n // 2, 1) + 1), n - 1)
    sl = tuple(slice(a, b + 1) for a, b in zip(i0, i1, strict=True))
    fatal = truth[sl] | (rng.random(truth[sl].shape) < p_fault)
    return SensorReading(i0, i1, fatal)


class _SkipsMarking(KnowledgeMap):
    """Mutant: forgets to mark the stale entries of one update in three."""

    _n = 0

    def _mark_changed(self, i0):
        self._n += 1
        if self._n % 3:
            super()._mark_changed(i0)


@pytest.mark.parametrize("shape", [(9, 7), (30, 25), (6, 5, 4), (20, 18, 12)])
def test_incremental_summed_area_equals_a_from_scratch_build(shape):
    """60 random readings (some faulty) per map, the table queried after each: the table
    equals ``summed_area_table`` of the status, which equals the NumPy rule's; the conflict
    count too; across a reset as well. A mutant that skips some updates' marking differs."""
    rng = np.random.default_rng(sum(shape) * 7 + len(shape))
    grid = Grid(np.zeros(len(shape)), np.ones(len(shape)), shape)
    m = KnowledgeMap(grid)
    mutant = _SkipsMarking(grid)
    ref = np.zeros(shape, dtype=np.int8)
    n_conflicts = 0
    truth = rng.random(shape) < 0.25
    mutant_differs = False
    for step in range(60):
        if step == 30:  # a new episode
            m.reset()
            mutant.reset()
            ref[...] = UNKNOWN
            n_conflicts = m.n_conflicts
        r = _random_reading(rng, shape, truth, 0.05 if step % 4 == 0 else 0.0)
        m.update(r)
        mutant.update(r)
        n_conflicts += _numpy_update(ref, r)
        np.testing.assert_array_equal(m.status, ref)
        assert m.n_conflicts == n_conflicts
        sat = m.summed_area
        assert sat.dtype == np.int32
        np.testing.assert_array_equal(sat, summed_area_table(m.status))
        mutant_differs |= not np.array_equal(mutant.summed_area,
                                              summed_area_table(mutant.status))
    assert m.n_conflicts > 0  # the faulty readings did contradict the map
    assert mutant_differs


def test_a_reading_that_does_not_fit_the_map_is_an_error():
    """A fatal mask whose shape is not its block's is refused, naming the shapes."""
    m = KnowledgeMap(Grid(np.zeros(3), np.ones(3), (4, 4, 4)))
    bad = SensorReading(np.array([0, 0, 0]), np.array([1, 1, 1]), np.zeros((2, 2, 3), bool))
    with pytest.raises(ValueError, match="does not fit the map"):
        m.update(bad)
