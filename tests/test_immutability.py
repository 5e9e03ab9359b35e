"""Models and specs are immutable after construction: a write into their arrays or
presets raises, so what ``describe()`` reports (cache keys, certificates) is what the
precomputed kernels use (issue 21, item 4)."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.models.linear import LinearIntervalModel


def _model() -> LinearIntervalModel:
    eye = np.eye(2)
    return LinearIntervalModel(eye, eye, np.ones((2, 1)) * 0.1, np.ones((2, 1)) * 0.2,
                               np.zeros(2), np.full(2, 0.01), np.array([[-1.0], [1.0]]), 0.1)


@pytest.mark.parametrize("name", ["A_lo", "A_hi", "B_lo", "B_hi", "c_lo", "c_hi", "actions"])
def test_linear_model_arrays_are_read_only(name):
    m = _model()
    before = m.describe()
    with pytest.raises(ValueError, match="read-only"):
        getattr(m, name)[...] += 100.0
    assert m.describe() == before


def test_linear_model_copies_the_callers_arrays():
    c_hi = np.full(2, 0.01)
    m = LinearIntervalModel(np.eye(2), np.eye(2), np.zeros((2, 1)), np.zeros((2, 1)),
                            np.zeros(2), c_hi, np.array([[0.0]]), 0.1)
    c_hi[:] = 5.0  # the caller's array stays writable and the model does not see the write
    assert m.c_hi.tolist() == [0.01, 0.01]
    lo, hi = m.step_arrays(np.zeros((1, 2)), np.zeros((1, 2)), np.array([0]))
    assert hi.max() < 0.02


def test_spec_limits_and_presets_are_read_only():
    spec = gym.make("safe_explore/Quadrotor2D-v0").unwrapped.safety_spec()
    with pytest.raises(ValueError, match="read-only"):
        spec.state_limits.lo[0] = -1e9
    with pytest.raises(TypeError):
        spec.presets["sherpa"]["horizon"] = 3  # type: ignore[index]
    with pytest.raises(TypeError):
        spec.presets["new"] = {}  # type: ignore[index]
    mine = spec.preset("sherpa")  # a copy to change
    mine["horizon"] = 3
    assert "horizon" not in spec.presets["sherpa"] or spec.presets["sherpa"]["horizon"] != 3
    # still a plain value to pickle and copy (process executors, filter snapshots)
    assert pickle.loads(pickle.dumps(spec.presets)) == spec.presets
    assert copy.deepcopy(spec.presets) == spec.presets


def test_every_model_kind_and_the_certificate_are_read_only(tmp_path):
    import dataclasses

    from safe_explore.boxes import Box
    from safe_explore.models.monitor import InflatedModel
    from safe_explore.models.nonlinear import IntervalArithmeticModel

    base = _model()
    inflated = InflatedModel(base, np.full(2, 0.1), np.full(2, 0.2))
    for arr in (inflated.pad_lo, inflated.pad_hi, inflated.actions):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0

    def fn(s, u, theta, w):
        return [s[0] + u[0] * theta[0] + w[0]]

    theta = Box(np.array([0.9]), np.array([1.1]))
    nl = IntervalArithmeticModel(fn, 1, np.array([[-1.0], [1.0]]), theta,
                                 Box(np.zeros(1), np.zeros(1)), 0.1)
    with pytest.raises(ValueError, match="read-only"):
        nl.theta.hi[0] = 5.0
    theta.hi[0] = 5.0  # the caller's box stays theirs
    assert nl.theta.hi[0] == 1.1

    env = gym.make("safe_explore/Quadrotor2D-v0").unwrapped
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    filt = make_filter("certified", env.safety_spec())
    wrapped = SafetyFilterWrapper(env, filt)
    wrapped.reset(seed=3)
    wrapped.step(0)
    cert = filt.certificate()
    for name in ("cells", "actions", "map_status", "start_state"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(cert, name)[...] = 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cert.cells = np.zeros(1, dtype=np.int64)  # type: ignore[misc]
