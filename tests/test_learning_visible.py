"""The learning-visible quadrotor setting (``LEARNING_VISIBLE``, ``make demo``): under it
tabular Q-learning's goal rate rises with training (the learning claim: the last 20 % of
the episodes reach the goal at a rate >= 0.5 and >= 3x the first 20 %'s), with SHERPA
keeping it crash-free.

The setting was chosen on the tuning seeds 900-903; the demo runs seeds 0 and 1 and the
slow test seeds 100-103, which played no part in the choice.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safe_explore.experiments.quadrotor_sherpa import (
    LEARNED_GROWTH,
    LEARNED_RATE,
    LEARNING_VISIBLE,
    QuadrotorSherpaConfig,
    learned,
    run_quadrotor_sherpa,
)

ROOT = Path(__file__).resolve().parents[1]


def test_make_demo_uses_the_learning_visible_setting():
    text = (ROOT / "Makefile").read_text()
    demo = text[text.index("\ndemo:"):].split("\n\n")[0]
    for key, value in LEARNING_VISIBLE.items():
        assert f"--set {key}={value}" in demo, key
    assert "--filters none,sherpa" in demo and "--episodes 200" in demo


def test_the_learning_rule():
    assert learned(0.1, 0.5) and learned(0.0, 0.9)
    assert not learned(0.2, 0.5)  # 2.5x: too little growth
    assert not learned(0.05, 0.45)  # too low at the end
    assert (LEARNED_RATE, LEARNED_GROWTH) == (0.5, 3.0)


def test_short_run_reports_the_learning_claim(tmp_path):
    cfg = QuadrotorSherpaConfig(agents=("qlearning",), filters=("sherpa",), episodes=6,
                                seeds=(2,), executor="serial", max_steps=60,
                                **LEARNING_VISIBLE)
    rows = run_quadrotor_sherpa(cfg, tmp_path, progress=False)
    assert rows[0]["fatal_transitions"] == 0
    claims = json.loads((tmp_path / "claims.json").read_text())["claims"]
    growth = [c for c in claims if "learns" in c["claim"]]
    assert len(growth) == 1 and "linearly over 120 episodes" in growth[0]["measured"]


@pytest.mark.slow
def test_learning_shows_on_held_out_seeds(tmp_path):
    """Seeds 100-103 (not used to choose the setting), the demo's 200 episodes, with and
    without SHERPA: under SHERPA 0 fatal transitions, and the goal rate of the last 20 % of
    the episodes (mean over the seeds) >= 0.5 and >= 3x the first 20 %'s; the unfiltered
    agent crashes. SHERPA's stuck steps are printed (its guarantee rests on the closeness
    premise; the certified filter is the one without a stuck mode)."""
    cfg = QuadrotorSherpaConfig(agents=("qlearning",), filters=("none", "sherpa"),
                                episodes=200, seeds=(100, 101, 102, 103), **LEARNING_VISIBLE)
    rows = run_quadrotor_sherpa(cfg, tmp_path, progress=False)
    for r in rows:
        print(r["filter"], r["seed"], r["goal_rate_first_fifth"], r["goal_rate_last_fifth"],
              r["fatal_transitions"], r["stuck"])
    sherpa = [r for r in rows if r["filter"] == "sherpa"]
    assert sum(r["fatal_transitions"] for r in sherpa) == 0
    assert sum(r["fatal_transitions"] for r in rows if r["filter"] == "none") > 0
    first = float(np.mean([r["goal_rate_first_fifth"] for r in sherpa]))
    last = float(np.mean([r["goal_rate_last_fifth"] for r in sherpa]))
    assert learned(first, last), (first, last)
