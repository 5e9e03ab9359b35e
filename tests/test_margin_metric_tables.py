"""The margin metric's distance tables (issue 25 item 5): the not-free table computed on the
window of the free cells equals the Euclidean distance transform of the whole padded map,
bit for bit, on random maps and readings; OptiSHERPA decides the same with it as with the
whole-map transform."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from safe_explore.boxes import Box
from safe_explore.filters.sherpa.metrics import MarginMetric
from safe_explore.geometry.grid import Grid
from safe_explore.perception.knowledge_map import FATAL, FREE, KnowledgeMap
from safe_explore.perception.sensor import SensorReading


def _whole_map_tables(metric: MarginMetric) -> tuple[np.ndarray, np.ndarray]:
    """The tables as the metric computed them before the window: the transforms of the
    whole (padded) map."""
    status = metric.map.status
    h = metric._sampling
    free = np.pad(status == FREE, 1, constant_values=False)
    inner = tuple(slice(1, -1) for _ in range(status.ndim))
    notfree = distance_transform_edt(free, sampling=h)[inner]
    fatal = status == FATAL
    d_fatal = (distance_transform_edt(~fatal, sampling=h) if fatal.any()
               else np.full(status.shape, np.inf))
    return notfree, d_fatal


class _WholeMapMetric(MarginMetric):
    """The reference: both tables from the whole map, every map version."""

    def _notfree_table(self):
        return _whole_map_tables(self)[0]

    def _fatal_table(self):
        return _whole_map_tables(self)[1]


@pytest.mark.parametrize("ndim", [2, 3])
def test_windowed_tables_equal_the_whole_map_transform(ndim):
    """40 random readings per map (grids of 3-12 cells a side, isotropic and anisotropic
    cells and distance scales), the tables read after each: equal to the whole-map
    transforms exactly. Mutant: the window without its ring of not-free cells differs."""
    rng = np.random.default_rng(10 + ndim)
    mutant_differs = False
    for trial in range(6):
        shape = tuple(int(x) for x in rng.integers(3, 13, ndim))
        cell = np.full(ndim, 0.1) if trial % 2 else rng.choice([0.1, 0.25, 1.0], ndim)
        m = KnowledgeMap(Grid(np.zeros(ndim), cell, shape))
        metric = MarginMetric(m, tuple(range(ndim)), Box(np.full(ndim, -np.inf),
                                                         np.full(ndim, np.inf)),
                              rng.uniform(0.5, 2.0, ndim))
        truth = rng.random(shape) < 0.15
        n = np.asarray(shape)
        for _ in range(40):
            i0 = rng.integers(0, n)
            i1 = np.minimum(i0 + rng.integers(0, np.maximum(n // 3, 1) + 1), n - 1)
            sl = tuple(slice(a, b + 1) for a, b in zip(i0, i1, strict=True))
            m.update(SensorReading(i0, i1, truth[sl]))
            notfree, d_fatal = _whole_map_tables(metric)
            np.testing.assert_array_equal(metric._notfree_table(), notfree)
            np.testing.assert_array_equal(metric._fatal_table(), d_fatal)
            free = m.status == FREE
            if free.any() and not free.all():
                on = [np.flatnonzero(free.any(axis=tuple(a for a in range(ndim) if a != k)))
                      for k in range(ndim)]
                win = tuple(slice(int(o[0]), int(o[-1]) + 1) for o in on)
                bare = np.zeros(shape)
                bare[win] = distance_transform_edt(free[win], sampling=metric._sampling)
                mutant_differs |= not np.array_equal(bare, notfree)
    assert mutant_differs


def test_optisherpa_decides_as_with_the_whole_map_transform():
    """The recorded rotorpy room episodes (discrete and continuous) replayed under
    OptiSHERPA with the windowed tables and with the whole-map ones: the same executed
    actions and modes, step for step (no rotorpy needed)."""
    from safe_explore.experiments.rotorpy_room import RotorpyReplayEnv
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    path = Path(__file__).resolve().parent / "data" / "rotorpy_sherpa_episodes.json"
    recs = json.loads(path.read_text())["records"]
    runs = []
    for whole in (False, True):
        out = []
        for rec in (recs[0], recs[3]):  # one discrete, one continuous
            env = RotorpyReplayEnv(rec)
            f = make_filter("optisherpa", env.safety_spec(), seed=0)
            if whole:
                f.metric.__class__ = _WholeMapMetric
            w = SafetyFilterWrapper(env, f)
            w.reset(seed=int(rec.get("seed", 0)))
            for proposal in rec["proposals"]:
                prop = np.asarray(proposal, dtype=np.float64 if env.continuous else np.int64)
                _, _, _, _, info = w.step(prop)
                out.append((info["safety"]["executed"], info["safety"]["mode"]))
        runs.append(out)
    assert len(runs[0]) == 40 and runs[0] == runs[1]
    assert {m for _, m in runs[0]} & {"approved", "reproposed"}
