"""Experiment ``rotorpy-room`` (issue 25 item 3, SAC): Stable-Baselines3 SAC learning in the
rotorpy Crazyflie room under SHERPA and unfiltered, on the same reset seeds. The config
and registry tests run in the core install; the runs need the ``[rotorpy]`` and ``[sb3]``
extras (skipped without them)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from safe_explore.experiments.registry import experiment_help, get_experiment, make_config
from safe_explore.experiments.rotorpy_room import (
    SAC_EPISODE_COLUMNS,
    RotorpyRoomSACConfig,
    run_rotorpy_sac,
)

#: reset seeds 10_000 s + e of these training seeds; the settings (the config defaults)
#: were compared on tuning seeds 9000-9002 (docs/rotorpy.md, "SAC in the room"), never on
#: these
SHORT_SEED = 7
SLOW_SEEDS = (1, 2, 3)
#: a bound on SHERPA's `stuck` steps (no backup held) in the slow run, as a share of its
#: steps; stated before the test seeds were run (the 204 episodes of the random, sticky
#: and adversarial agents had 0 stuck steps)
MAX_STUCK_RATE = 0.01


def needs_extras():
    pytest.importorskip("rotorpy")
    pytest.importorskip("stable_baselines3")


def test_config_checks_name_the_setting():
    with pytest.raises(ValueError, match="window"):
        RotorpyRoomSACConfig(episodes=4, window=5)
    with pytest.raises(ValueError, match="sac_train_freq"):
        RotorpyRoomSACConfig(sac_train_freq=0)
    with pytest.raises(ValueError, match="sac_learning_starts"):
        RotorpyRoomSACConfig(sac_learning_starts=-1)
    with pytest.raises(ValueError, match="unknown agent"):
        RotorpyRoomSACConfig(agents=("dqn",))
    with pytest.raises(ValueError, match="unknown filter"):
        RotorpyRoomSACConfig(filters=("certified",))
    with pytest.raises(ValueError, match="settings of filter 'sherpa'"):  # 2 of 9 radii
        make_config(RotorpyRoomSACConfig, {"sherpa.epsilon": "0.5,0.5"}).check_filters()


def test_registry_entry_and_help():
    exp = get_experiment("rotorpy-room")
    assert exp.config_cls() is RotorpyRoomSACConfig
    cfg = make_config(RotorpyRoomSACConfig, {"agents": "sac", "episodes": "3", "window": 2,
                                              "sac_learning_starts": "50"})
    assert cfg.agents == ("sac",) and cfg.episodes == 3 and cfg.sac_learning_starts == 50
    # the filters' settings default to the task's presets
    assert cfg.sherpa.min_backup == 3 and cfg.sherpa.epsilon[0] == 0.6
    text = experiment_help("rotorpy-room")
    assert "agents (--agent): sac" in text and "sac_learning_starts" in text


def _episodes(out) -> list[dict[str, str]]:
    with open(out / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_sac_under_sherpa_short_run_no_fatal_and_unfiltered_crashes(tmp_path):
    """2 episodes of at most 25 control periods per filter, SAC updating from step 20.
    SHERPA: 0 fatal, ``stuck`` counted (0). The mutant is the same run's ``none`` job (the
    no-op filter on the same reset seeds): it crashes, so the zero can fail."""
    needs_extras()
    from safe_explore.cli import main

    out = tmp_path / "o"
    rc = main(["run", "rotorpy-room", "--agent", "sac", "--filters", "none,sherpa",
               "--episodes", "2", "--seeds", f"{SHORT_SEED},", "--out", str(out),
               "--executor", "serial", "--set", "max_steps=25", "--set", "window=1",
               "--set", "sac_learning_starts=20", "--set", "sac_batch_size=32"])
    assert rc == 0
    rows = {r["filter"]: r for r in json.loads((out / "summary.json").read_text())}
    sherpa, none = rows["sherpa"], rows["none"]
    assert sherpa["episodes"] == 2 and sherpa["fatal_episodes"] == 0
    assert sherpa["stuck"] == 0
    assert sherpa["timesteps"] > 20  # SAC made gradient steps
    # the buffer held the filter's setpoint at every intervention (the last step of the
    # run is not stored: SB3 stops before storing it)
    assert sherpa["replaced_actions"] <= sherpa["interventions"] \
        <= sherpa["replaced_actions"] + 1
    assert none["stuck"] is None and none["interventions"] == 0
    assert none["fatal_episodes"] >= 1  # the mutant: without SHERPA the same seeds crash
    eps = _episodes(out)
    assert [e["filter"] for e in eps] == ["none", "none", "sherpa", "sherpa"]
    assert set(SAC_EPISODE_COLUMNS) <= set(eps[0])
    # the same layouts for both filters: reset seeds 10000 s + e
    assert [int(e["reset_seed"]) for e in eps] == [10_000 * SHORT_SEED + k
                                                   for k in (0, 1, 0, 1)]
    report = (out / "report.md").read_text()
    assert "safe-explore run rotorpy-room --agent sac" in report
    assert (out / "learning_curve.png").stat().st_size > 0


def test_sac_under_certified_hold_points_short_run_no_fatal(tmp_path):
    """The certified hold-point filter under learning SAC (2 episodes of at most 25 control
    periods, the same reset seeds as the SHERPA test, whose ``none`` job crashes on them):
    0 fatal; its ``stuck`` steps (an uncertified start) are counted, not hidden."""
    needs_extras()
    from safe_explore.cli import main

    out = tmp_path / "o"
    rc = main(["run", "rotorpy-room", "--agent", "sac", "--filters", "certified-hold-points",
               "--episodes", "2", "--seeds", f"{SHORT_SEED},", "--out", str(out),
               "--executor", "serial", "--set", "max_steps=25", "--set", "window=1",
               "--set", "sac_learning_starts=20", "--set", "sac_batch_size=32"])
    assert rc == 0
    (row,) = json.loads((out / "summary.json").read_text())
    assert row["filter"] == "certified-hold-points" and row["episodes"] == 2
    assert row["fatal_episodes"] == 0
    assert isinstance(row["stuck"], int) and 0 <= row["stuck"] <= row["timesteps"]
    assert row["interventions"] > 0


@pytest.mark.slow
def test_sac_under_sherpa_many_episodes(tmp_path, capsys):
    """The default settings (20 episodes of at most 60 control periods per job) on training
    seeds 1-3: 60 SHERPA-filtered SAC episodes (reset seeds 10000-10019, 20000-20019,
    30000-30019), 0 fatal, ``stuck`` at most :data:`MAX_STUCK_RATE` of the steps; the
    unfiltered SAC on the same reset seeds crashes (its count printed)."""
    needs_extras()
    cfg = RotorpyRoomSACConfig(seeds=SLOW_SEEDS, workers=2)
    rows = run_rotorpy_sac(cfg, tmp_path, progress=False)
    eps = _episodes(tmp_path)
    with capsys.disabled():
        print()
        for r in rows:
            print({k: r[k] for k in ("filter", "seed", "episodes", "timesteps",
                                     "fatal_episodes", "goals", "goal_first", "goal_last",
                                     "stuck", "interventions", "violations",
                                     "contact_episodes", "train_s")})
    sherpa = [r for r in rows if r["filter"] == "sherpa"]
    none = [r for r in rows if r["filter"] == "none"]
    assert sum(r["episodes"] for r in sherpa) == 60 and len(sherpa) == 3
    assert sum(r["fatal_episodes"] for r in sherpa) == 0
    assert all(int(e["fatal"]) == 0 for e in eps if e["filter"] == "sherpa")
    steps = sum(r["timesteps"] for r in sherpa)
    assert sum(r["stuck"] for r in sherpa) <= MAX_STUCK_RATE * steps
    # the no-op filter on the same reset seeds: the zero above can fail
    assert sum(r["fatal_episodes"] for r in none) > 0
    assert np.isfinite([r["goal_last"] for r in rows]).all()
