"""The filters' action masks (``SafetyFilter.action_mask``, the wrapper's ``action_masks``).

The mask is exact: an action it allows, proposed alone, is approved by the decision that
follows, and an action it refuses is not. Probing leaves the filter unchanged (the run with
masks queried every step equals the run without).
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_explore.envs import Quadrotor2DEnv
from safe_explore.filters import SafetyFilterWrapper, make_filter


def _run(name: str, steps: int, query: bool, seed: int = 3):
    base = Quadrotor2DEnv()
    env = SafetyFilterWrapper(base, make_filter(name, base.safety_spec(), seed=0))
    rng = np.random.default_rng(1)
    env.reset(seed=seed)
    masks, decisions = [], []
    for _ in range(steps):
        if query:
            masks.append(env.safety_filter.action_mask(env._obs))
        a = int(rng.integers(9))
        _, _, term, trunc, info = env.step(a)
        decisions.append((a, info["safety"]["mode"], info["safety"]["executed"]))
        if term or trunc:
            env.reset(seed=seed + 1)
    return masks, decisions


@pytest.mark.parametrize(("name", "steps"), [("sherpa", 40), ("optisherpa", 40),
                                             ("certified", 120), ("fixed-backup", 25)])
def test_mask_is_exact_and_leaves_the_filter_unchanged(name, steps):
    masks, decisions = _run(name, steps, query=True)
    for m, (a, mode, _) in zip(masks, decisions, strict=True):
        assert bool(m[a]) == (mode == "approved")
    # the filter refused some actions somewhere (the test could fail)
    assert any(not m.all() for m in masks)
    # probing changed nothing: the same run without masks decides the same
    _, plain = _run(name, steps, query=False)
    assert plain == decisions


@pytest.mark.parametrize("name", ["none", "penalty"])
def test_pass_through_allows_everything(name):
    masks, _ = _run(name, 5, query=True)
    assert all(m.all() for m in masks)


def test_wrapper_mask_allows_every_action_when_the_filter_approves_none(monkeypatch):
    base = Quadrotor2DEnv()
    env = SafetyFilterWrapper(base, make_filter("sherpa", base.safety_spec(), seed=0))
    with pytest.raises(RuntimeError, match="reset"):
        env.action_masks()
    env.reset(seed=0)
    m = env.action_masks()
    assert m.dtype == bool and m.shape == (9,)
    monkeypatch.setattr(env.safety_filter, "action_mask", lambda s: np.zeros(9, dtype=bool))
    assert env.action_masks().all()


def test_sparse_reward_has_no_progress_term():
    dense, sparse = Quadrotor2DEnv(), Quadrotor2DEnv(reward="sparse")
    dense.reset(seed=0)
    sparse.reset(seed=0)
    _, r_dense, *_ = dense.step(8)  # accelerate towards the goal (up-right)
    _, r_sparse, term, *_ = sparse.step(8)
    assert not term
    assert r_sparse == pytest.approx(sparse.params.step_reward)
    assert r_dense > r_sparse
    with pytest.raises(ValueError, match="unknown reward"):
        Quadrotor2DEnv(reward="dense")


def test_quadrotor_config_reward_variant():
    from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig

    assert QuadrotorSherpaConfig(reward="sparse").make_env().params.progress_weight == 0.0
    assert QuadrotorSherpaConfig().make_env().reward_kind == "progress"
    with pytest.raises(ValueError, match="unknown reward"):
        QuadrotorSherpaConfig(reward="dense")
