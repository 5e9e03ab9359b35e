"""The certified filter's re-binding ladder (filters.certified.kernel_model): after a model
update it binds to a model that contains the new one, on a geometric ladder of rungs, so a
run of detected escapes rebuilds its kernels once per rung, not once per escape."""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.filters import make_filter
from safe_explore.filters.certified.certified import _round_up_growth, kernel_model
from safe_explore.models import LinearIntervalModel
from safe_explore.models.monitor import InflatedModel, ModelViolation, ModelViolationMonitor


def _declared():
    return Quadrotor2DEnv().safety_spec().model


def _contains(outer, inner, rng, n=400):
    """Every box ``outer`` predicts contains ``inner``'s, on random boxes and actions."""
    d = inner.state_dim
    lo = rng.uniform(-3, 3, size=(n, d))
    hi = lo + rng.uniform(0, 0.5, size=(n, d))
    a = rng.integers(0, inner.n_actions, size=n)
    ilo, ihi = inner.step_arrays(lo, hi, a)
    olo, ohi = outer.step_arrays(lo, hi, a)
    return bool(np.all(olo <= ilo) and np.all(ohi >= ihi))


def _violation(model, below, above):
    n = model.state_dim
    below, above = np.asarray(below, float), np.asarray(above, float)
    comps = tuple(int(i) for i in np.flatnonzero((below > 0) | (above > 0)))
    return ModelViolation(index=0, action=0, components=comps, below=below, above=above,
                          predicted_lo=np.zeros(n), predicted_hi=np.zeros(n),
                          observed=np.zeros(n))


def test_round_up_growth_is_never_below_and_lands_on_rungs():
    rng = np.random.default_rng(0)
    g = rng.uniform(0, 10, size=1000) * (rng.random(1000) > 0.2)
    unit = np.full(g.shape, 0.01)
    r = _round_up_growth(g, unit, 2.0)
    assert np.all(r >= g) and np.all(r[g == 0] == 0)
    k = np.log2(r[g > 0] / 0.01)
    assert np.allclose(k, np.round(k)) and np.all(r[g > 0] < np.maximum(2 * g[g > 0], 0.01)
                                                  + 1e-12)


def test_kernel_model_contains_the_model_and_uses_few_rungs():
    """A fault that comes back (10 gusts, 3 escapes each of a similar size, the monitor
    relaxing to the declared model in between): 30 distinct inflated models, few rungs."""
    rng = np.random.default_rng(1)
    declared = _declared()
    assert kernel_model(declared, declared) is declared
    mon = ModelViolationMonitor(declared)
    n = declared.state_dim
    rungs, exact = set(), set()
    for _ in range(10):
        model = declared  # relaxed after the previous gust
        for _ in range(3):
            above = np.zeros(n)
            above[2:] = 0.02 * rng.uniform(0.8, 1.2, n - 2)  # velocity components
            mon.model = model
            model = mon.inflate(_violation(model, np.zeros(n), above))
            k = kernel_model(model, declared)
            assert isinstance(k, LinearIntervalModel)
            assert np.all(k.c_lo <= model.c_lo) and np.all(k.c_hi >= model.c_hi)
            assert _contains(k, model, rng)
            rungs.add((k.c_lo.tobytes(), k.c_hi.tobytes()))
            exact.add((model.c_lo.tobytes(), model.c_hi.tobytes()))
    assert len(exact) == 30
    assert len(rungs) <= 10  # kernels built once per rung and reused


def test_the_containment_check_sees_a_model_that_is_too_small():
    """The check above can fail: a rung rounded *down* misses the model's boxes."""
    rng = np.random.default_rng(2)
    declared = _declared()
    grown = LinearIntervalModel(declared.A_lo, declared.A_hi, declared.B_lo, declared.B_hi,
                                declared.c_lo - 0.3, declared.c_hi + 0.3, declared.actions,
                                declared.dt)
    down = LinearIntervalModel(declared.A_lo, declared.A_hi, declared.B_lo, declared.B_hi,
                               declared.c_lo - 0.2, declared.c_hi + 0.2, declared.actions,
                               declared.dt)
    assert _contains(kernel_model(grown, declared), grown, rng)
    assert not _contains(down, grown, rng)


def test_inflated_models_of_other_kinds_are_padded_up():
    rng = np.random.default_rng(3)
    declared = _declared()
    n = declared.state_dim
    m = InflatedModel(declared, rng.uniform(0, 0.1, n), rng.uniform(0, 0.1, n))
    k = kernel_model(m, declared)
    assert isinstance(k, InflatedModel) and k.base is declared
    assert np.all(k.pad_lo >= m.pad_lo) and np.all(k.pad_hi >= m.pad_hi)
    assert _contains(k, m, rng)
    other = InflatedModel(m, np.zeros(n), np.zeros(n))  # not a padding of the declared model
    assert kernel_model(other, declared) is other


@pytest.mark.parametrize("steps", [6])
def test_certified_filter_rebuilds_once_per_rung(steps):
    """Successive small inflations: the filter's model contains each, and it re-binds only
    when a new rung is needed (the bound model object stays the same otherwise)."""
    env = Quadrotor2DEnv()
    spec = env.safety_spec()
    filt = make_filter("certified", spec, seed=0)
    declared = spec.model
    mon = ModelViolationMonitor(declared)
    n = declared.state_dim
    bound = []
    model = declared
    for i in range(steps):
        mon.model = model
        e = np.zeros(n)
        e[2] = 1e-4 * (1 + i)  # tiny growths of the same component: one rung
        model = mon.inflate(_violation(model, np.zeros(n), e))
        filt.update_model(model)
        assert np.all(filt.model.c_hi >= model.c_hi) and np.all(filt.model.c_lo <= model.c_lo)
        bound.append(filt.model)
    assert len({id(b) for b in bound}) == 1
    filt.update_model(declared)  # the monitor relaxes: back to the declared model
    assert filt.model is declared
