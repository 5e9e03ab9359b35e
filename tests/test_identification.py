"""identify_and_validate: the identification entry point validates on held-out transitions,
reports the escapes in its result and its file, warns (IdentificationWarning) on escapes,
or refuses with strict=True; enough data gives none."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from safe_explore.models.identification import (
    IdentificationError,
    IdentificationWarning,
    containment_excess,
    identify_and_validate,
    read_identified_model,
)

ACTIONS = np.array([[-1.0], [0.0], [1.0]])
GAIN = (0.85, 1.0)   # velocity kept per step (friction), unknown per episode
W = 0.05


def _data(n, seed, gain=None, w=None):
    """(x, v): v' = g v + 0.1 u + w, x' = x + 0.1 v'; g per episode of 20 steps."""
    rng = np.random.default_rng(seed)
    s = np.empty((n, 2))
    a = rng.integers(0, 3, n)
    s1 = np.empty((n, 2))
    x = np.array([0.0, 0.0])
    for k in range(n):
        if k % 20 == 0:
            x = rng.uniform([-1, -1], [1, 1])
            g = rng.uniform(*GAIN) if gain is None else gain
        wk = rng.uniform(-W, W) if w is None else w
        v = g * x[1] + 0.1 * ACTIONS[a[k], 0] + wk
        s[k], s1[k] = x, (x[0] + 0.1 * v, v)
        x = s1[k]
    return s, a, s1


def _edges(n_each=300):
    parts = [_data(n_each, 50 + k, gain=g, w=sw * W)
             for k, (g, sw) in enumerate((g, sw) for g in GAIN for sw in (-1, 1))]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def test_too_few_transitions_warn_with_the_count_and_the_remedy():
    with pytest.warns(IdentificationWarning, match=r"(\d+) of 1200 held-out transitions "
                      r"escape.*from 40 transitions.*more transitions.*margin") as rec:
        res = identify_and_validate(_data(40, 0), ACTIONS, 0.0, validation=_edges())
    assert res.n_escapes > 0 and not res.sound_on_validation
    assert f"{res.n_escapes} of 1200" in str(rec[0].message)
    assert res.n_fit == 40 and res.n_validation == 1200 and res.validation == "given"
    # the count is the real containment check of the returned model
    exc = containment_excess(res.model, *_edges())
    assert res.n_escapes == int((exc.max(axis=1) > 0).sum())
    np.testing.assert_array_equal(res.max_excess, exc.max(axis=0))


def test_strict_refuses_and_writes_nothing(tmp_path):
    path = tmp_path / "model.json"
    with pytest.raises(IdentificationError, match="held-out transitions escape"):
        identify_and_validate(_data(40, 0), ACTIONS, 0.0, validation=_edges(), strict=True,
                              path=path)
    assert not path.exists()


def test_enough_transitions_give_no_warning_and_the_file_records_the_validation(tmp_path):
    path = tmp_path / "model.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = identify_and_validate(_data(4000, 1), ACTIONS, 0.1, validation=_edges(),
                                    strict=True, path=path)
    assert res.n_escapes == 0 and res.sound_on_validation
    model, validation = read_identified_model(path)
    assert validation["n_escapes"] == 0 and validation["n_fit"] == 4000
    np.testing.assert_array_equal(model.A_lo, res.model.A_lo)
    np.testing.assert_array_equal(model.c_hi, res.model.c_hi)


def test_a_file_of_a_model_with_escapes_says_so(tmp_path):
    path = tmp_path / "model.json"
    with pytest.warns(IdentificationWarning):
        res = identify_and_validate(_data(40, 0), ACTIONS, 0.0, validation=_edges(),
                                    path=path)
    _model, validation = read_identified_model(path)
    assert validation["n_escapes"] == res.n_escapes > 0
    assert validation["max_excess"] == res.max_excess.tolist()


def test_held_out_share_is_not_fitted():
    data = _data(2000, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentificationWarning)
        res = identify_and_validate(data, ACTIONS, 0.0, holdout=0.3, seed=3)
    assert res.n_fit == 1400 and res.n_validation == 600
    assert res.validation == "held-out share"
    with pytest.raises(ValueError, match="holdout"):
        identify_and_validate(data, ACTIONS, holdout=1.0)
    with pytest.raises(ValueError, match="too few"):
        identify_and_validate(_data(2, 0), ACTIONS, holdout=0.25)


def test_lp_radii_a_hair_below_zero_are_clipped_and_the_model_still_contains_its_data(
        monkeypatch):
    """HiGHS meets ``β_r ≥ 0`` only to its tolerance: on near-exact data (10⁵ transitions)
    it returned radii of about -1e-12 and ``LinearIntervalModel`` refused ``[A]`` with a
    lower bound above its upper one. A solver that returns such radii must give a model."""
    from safe_explore.models import identification as ident
    from safe_explore.models.identification import identify_interval_model

    real = ident._lp

    def negative_radii(cost, A_ub, b_ub, bounds):
        x = real(cost, A_ub, b_ub, bounds)
        q = (len(x) - 2) // 2
        x = x.copy()
        x[q:2 * q] = -1e-12
        x[2 * q + 1] = -1e-12
        return x

    monkeypatch.setattr(ident, "_lp", negative_radii)
    s, a, s1 = _data(400, 3, gain=0.9, w=0.0)
    bm, br, _cm, cr = ident.interval_fit(np.c_[s, ACTIONS[a]], s1[:, 1])
    assert (br >= 0).all() and cr >= 0
    model = identify_interval_model((s, a, s1), ACTIONS, margin=0.0, dt=0.1)
    assert (model.A_lo <= model.A_hi).all() and (model.B_lo <= model.B_hi).all()
    assert containment_excess(model, s, a, s1).max() <= 0.0
