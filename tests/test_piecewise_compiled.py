"""The compiled rollout of :class:`PiecewiseIntervalModel` (issue 25 item 5): bit for bit the
per-cell path (``_pairs`` / ``_image`` and each cell's ``LinearIntervalModel``), on random
boxes that meet one or several cells, leave the domain or meet an unknown cell; on the
stored rotorpy and F-16 models; and after a monitor's padding."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel, read_piecewise_model


def _per_cell(monkeypatch):
    """The same model's per-cell path (the compiled one switched off)."""
    monkeypatch.setattr(PiecewiseIntervalModel, "_compiled", lambda self: False)


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _random_model(seed: int) -> PiecewiseIntervalModel:
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    acts = rng.uniform(-1, 1, (5, m))
    domain = Box(np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0]))
    edges = [np.array([-2.0, -0.5, 0.0, 2.0]), np.array([-3.0, 0.3, 3.0])]
    cells = []
    for k in range(6):
        if k == 4:
            cells.append(None)  # unknown
            continue
        A = rng.normal(0, 0.5, (n, n))
        B = rng.normal(0, 0.5, (n, m))
        c = rng.normal(0, 0.1, n)
        ra, rb, rc = (rng.uniform(0, 0.05, x.shape) for x in (A, B, c))
        cells.append(LinearIntervalModel(A - ra, A + ra, B - rb, B + rb, c - rc, c + rc,
                                         acts, 0.1))
    return PiecewiseIntervalModel((1, 2), edges, cells, domain, acts, 0.1)


def _boxes(model, n_boxes, seed):
    rng = np.random.default_rng(seed)
    d = model.domain
    w = d.hi - d.lo
    c = rng.uniform(d.lo - 0.1 * w, d.hi + 0.1 * w, (n_boxes, model.state_dim))
    r = rng.uniform(0, 0.2, (n_boxes, model.state_dim)) * w * rng.uniform(0, 1, (n_boxes, 1))
    lo, hi = c - r, c + r
    # boxes on cell edges exactly (a closed cell meets both neighbours)
    for dim, e in zip(model.dims, model.edges, strict=True):
        k = rng.integers(0, e.size, n_boxes // 4)
        lo[: n_boxes // 4, dim] = e[k]
        hi[n_boxes // 8: n_boxes // 4, dim] = e[k[n_boxes // 8:]]
    lo = np.minimum(lo, hi)
    return lo, hi


def _compare(model, monkeypatch, seed=0, n_boxes=400, horizon=4):
    lo, hi = _boxes(model, n_boxes, seed)
    rng = np.random.default_rng(seed + 1)
    seqs = rng.integers(0, model.n_actions, (n_boxes, horizon))
    u = rng.uniform(-1, 1, (n_boxes, model.input_dim))
    du = rng.uniform(0, 0.1, u.shape)
    assert model._compiled()
    fast = (model.step_arrays(lo, hi, seqs[:, 0]), model.rollout_arrays(lo, hi, seqs),
            model.step_inputs(lo, hi, u - du, u + du))
    with monkeypatch.context() as mp:
        _per_cell(mp)
        assert not model._compiled()
        slow = (model.step_arrays(lo, hi, seqs[:, 0]), model.rollout_arrays(lo, hi, seqs),
                model.step_inputs(lo, hi, u - du, u + du))
    for f, s in zip(fast, slow, strict=True):
        for a, b in zip(f, s, strict=True):
            assert a.shape == b.shape
            np.testing.assert_array_equal(_bits(a), _bits(b))
    return lo, hi


def test_compiled_rollout_is_bit_identical_on_random_boxes(monkeypatch):
    model = _random_model(0)
    lo, hi = _compare(model, monkeypatch)
    # the draw covers the cases: several cells met, an unknown cell met, leaving the domain
    met = [model.cells_meeting(a, b) for a, b in zip(lo, hi, strict=True)]
    assert any(len(c) > 1 and c[0] >= 0 for c in met)
    assert any(c[0] == -1 for c in met)
    assert any(4 in c for c in met)
    # after a monitor's padding too
    _compare(model.with_padding(np.full(3, 0.01), np.zeros(3)), monkeypatch, seed=3)


@pytest.mark.parametrize("name", ["rotorpy_crazyflie_piecewise.json",
                                  "f16_jsbsim_piecewise.json"])
def test_compiled_rollout_is_bit_identical_on_the_stored_models(name, monkeypatch):
    ref = resources.files("safe_explore.data").joinpath(name)
    with resources.as_file(ref) as f:
        model, _ = read_piecewise_model(f)
    _compare(model, monkeypatch, seed=5, n_boxes=300)


def test_compiled_rollout_checks_its_arguments():
    model = _random_model(1)
    lo = np.zeros((3, 3))
    with pytest.raises(ValueError, match="one start box per sequence"):
        model.rollout_arrays(lo, lo, np.zeros((2, 1), dtype=np.int64))
    with pytest.raises(ValueError, match="action indices"):
        model.rollout_arrays(lo, lo, np.full((3, 1), 5))


def test_mutant_a_kernel_without_the_hull_differs(monkeypatch):
    """The comparison can fail: a per-cell path that keeps only the first cell met (no
    hull) gives other bits on boxes across cell edges."""
    model = _random_model(2)
    real = PiecewiseIntervalModel._pairs

    def first_cell_only(self, lo_, hi_):
        box, cell, sl, sh, starts = real(self, lo_, hi_)
        keep = np.zeros(box.size, bool)
        keep[starts] = True
        return (box[keep], cell[keep], sl[keep], sh[keep],
                np.arange(starts.size))

    lo, hi = _boxes(model, 200, 9)
    seqs = np.zeros((200, 1), dtype=np.int64)
    fast = model.step_arrays(lo, hi, seqs[:, 0])
    monkeypatch.setattr(PiecewiseIntervalModel, "_pairs", first_cell_only)
    assert not model._compiled()  # a replaced _pairs takes the per-cell path
    slow = model.step_arrays(lo, hi, seqs[:, 0])
    assert not np.array_equal(_bits(fast[0]), _bits(slow[0]))
