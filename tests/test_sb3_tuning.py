"""The DQN tuning screen of ``quadrotor-sb3`` (issue 27 item 4).

The rule never chooses a candidate that crashed or was often stuck (with a mutant showing the
test fails without that condition), ties go to the default, the screen runs on tuning
seeds only (measuring on test seeds only), the candidates are valid configs that change
what they name, and a tiny screen (``[sb3]`` extra; skipped without it) pools its jobs'
counts, trains under SHERPA without a fatal transition and gives the same numbers twice.
"""

from __future__ import annotations

import dataclasses

import pytest

from safe_explore.experiments import sb3_tuning
from safe_explore.experiments.engine.reproduce import TEST_SEEDS, TUNING_SEEDS
from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config
from safe_explore.experiments.sb3_tuning import (
    DEFAULT_CANDIDATE,
    DQN_CANDIDATES,
    TUNING_DQN_SEEDS,
    candidate_config,
    choose_dqn,
    screen_dqn,
)


def _r(name, goals_last, fatal=0, stuck=0, steps=20_000):
    return {"candidate": name, "goals_last": goals_last, "fatal": fatal, "stuck": stuck,
            "stuck_rate": stuck / steps}


def test_rule_skips_a_crashing_or_stuck_candidate():
    rows = [_r("default", 10), _r("fast", 30, fatal=1), _r("stuck", 25, stuck=21),
            _r("safe", 12, stuck=20)]  # 20 of 20,000 steps: the bound, 21: above it
    assert choose_dqn(rows) == "safe"
    with pytest.raises(ValueError, match="0 fatal"):
        choose_dqn([_r("default", 5, fatal=2)])


def test_rule_without_its_safety_condition_picks_the_crashing_candidate(monkeypatch):
    """Mutant: with :func:`qualifies` always true, the crashing candidate wins, so the
    previous test's assertion fails without the safety condition."""
    rows = [_r("default", 10), _r("fast", 30, fatal=1), _r("safe", 12)]
    monkeypatch.setattr(sb3_tuning, "qualifies", lambda row, max_stuck_rate=None: True)
    assert choose_dqn(rows) == "fast"


def test_rule_ties_go_to_the_default_then_the_order():
    assert choose_dqn([_r("a", 12), _r("default", 12), _r("b", 11)]) == DEFAULT_CANDIDATE
    assert choose_dqn([_r("default", 9), _r("a", 12), _r("b", 12)]) == "a"


def test_screen_seeds_are_tuning_seeds_and_measuring_needs_test_seeds(tmp_path):
    assert set(TUNING_DQN_SEEDS) <= set(TUNING_SEEDS)
    assert not set(TUNING_DQN_SEEDS) & set(TEST_SEEDS)
    with pytest.raises(ValueError, match="tuning seeds 9000-9099"):
        screen_dqn(seeds=(100,), out=tmp_path)
    with pytest.raises(ValueError, match="test seeds 100-199"):
        screen_dqn(seeds=(9000,), out=tmp_path, measure=True)
    with pytest.raises(ValueError, match="workers"):
        screen_dqn(seeds=(9000,), out=tmp_path, workers=0)
    with pytest.raises(ValueError, match="unknown config field"):
        candidate_config({"dqn_learning_rat": 1e-3}, (9000,))


def test_candidates_change_only_what_they_name():
    base = candidate_config({}, (9000,)).learner_kwargs("dqn")
    assert DQN_CANDIDATES[DEFAULT_CANDIDATE] == {}
    for name, changes in DQN_CANDIDATES.items():
        cfg = candidate_config(changes, (9000,))
        assert cfg.agents == ("dqn",) and cfg.filters == ("sherpa",)
        kw = cfg.learner_kwargs("dqn")
        differ = {k for k in kw if kw[k] != base[k]}
        assert len(differ) == len(changes), (name, differ)
        # PPO's settings never move with a DQN candidate
        assert cfg.learner_kwargs("ppo") == QuadrotorSB3Config().learner_kwargs("ppo")
    kw = candidate_config({"dqn_learning_rate": 2e-3}, (9000,)).learner_kwargs("dqn")
    assert kw["learning_rate"] == 2e-3
    assert candidate_config({"dqn_train_freq": 8}, (9000,)).learner_kwargs(
        "dqn")["train_freq"] == 8
    with pytest.raises(ValueError, match="dqn_train_freq"):
        QuadrotorSB3Config(dqn_train_freq=0)
    with pytest.raises(ValueError, match="dqn_learning_rate"):
        QuadrotorSB3Config(dqn_learning_rate=0.0)
    with pytest.raises(ValueError, match="dqn_exploration_fraction"):
        QuadrotorSB3Config(dqn_exploration_fraction=0.0)


def test_tiny_screen_pools_its_jobs_and_repeats(tmp_path):
    pytest.importorskip("stable_baselines3")
    size = {"episodes": 4, "window": 2, "max_steps": 40, "dqn_learning_starts": 20}
    cands = {"default": {}, "lr-1e-3": {"dqn_learning_rate": 1e-3}}
    rows = screen_dqn(cands, (9000, 9001), tmp_path / "a", **size)
    assert [r["candidate"] for r in rows] == ["default", "lr-1e-3"]
    for r in rows:
        per = r["per_seed"]
        assert [p["seed"] for p in per] == [9000, 9001]
        assert all(p["filter"] == "sherpa" and p["agent"] == "dqn" for p in per)
        assert all(p["episodes"] == 4 for p in per)
        assert r["fatal"] == 0 and r["stuck"] == 0  # SHERPA: no crash, never stuck
        assert r["timesteps"] == sum(p["timesteps"] for p in per)
        assert r["goals_last"] == round(sum(p["success_last"] for p in per) * 2)
        assert r["success_last"] == r["goals_last"] / 4
    assert choose_dqn(rows) in cands
    # same seed, same numbers (timings aside)
    again = screen_dqn({"lr-1e-3": cands["lr-1e-3"]}, (9001,), tmp_path / "b", **size)

    def counts(row):
        return {k: v for k, v in row.items() if not k.endswith("_s")
                and not k.startswith("decision_ms")}

    assert counts(again[0]["per_seed"][0]) == counts(rows[1]["per_seed"][1])
    # the default candidate is the config's defaults
    assert dataclasses.asdict(candidate_config({}, (9000,))) == dataclasses.asdict(
        QuadrotorSB3Config(agents=("dqn",), filters=("sherpa",), episodes=60, window=20,
                           seeds=(9000,)))
