import json
import os

import pytest

from safe_explore.cli import main
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig, run_quadrotor_sherpa

TIMING = {"decision_ms_p50", "decision_ms_p99"}


def _numbers(path):
    rows = json.loads((path / "summary.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _episodes(out, filt):
    """Per-episode records (``fatal``, ``stuck``, …) of the jobs of filter ``filt``."""
    eps = []
    for job in sorted((out / "jobs").glob("*.json")):
        res = json.loads(job.read_text())["result"]
        if res["row"]["filter"] == filt:
            eps += [dict(ep, job=job.name, episode=e) for e, ep in enumerate(res["episodes"])]
    return eps


def _small(**kw):
    base = dict(agents=("qlearning",), filters=("none", "sherpa"), episodes=12, seeds=(0,),
                executor="serial")
    base.update(kw)
    return QuadrotorSherpaConfig(**base)


def test_small_run_writes_outputs_and_shows_the_qualitative_result(tmp_path):
    rows = run_quadrotor_sherpa(_small(), tmp_path, progress=False)
    by = {r["filter"]: r for r in rows}
    print(f"sherpa, qlearning, seed 0, 12 episodes: {by['sherpa']['fatal_transitions']} "
          f"fatal transitions, {by['sherpa']['stuck']} stuck steps")
    assert by["sherpa"]["fatal_transitions"] == 0
    assert by["sherpa"]["stuck"] == 0  # measured 0 for this seed
    assert by["none"]["fatal_transitions"] > 0
    assert by["sherpa"]["interventions"] > 0
    for name in ("summary.json", "summary.csv", "learning_curve.png", "trajectory.png",
                 "report.md"):
        assert (tmp_path / name).stat().st_size > 0
    report = (tmp_path / "report.md").read_text()
    assert "| sherpa |" in report and "fatal_transitions" in report


def test_same_seed_same_numbers_and_rerun_resumes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_quadrotor_sherpa(_small(episodes=6), a, progress=False)
    run_quadrotor_sherpa(_small(episodes=6), b, progress=False)
    assert _numbers(a) == _numbers(b)
    jobs = sorted((a / "jobs").iterdir())
    stamps = {p: p.stat().st_mtime_ns for p in jobs}
    os.remove(jobs[0])
    run_quadrotor_sherpa(_small(episodes=6), a, progress=False)
    assert _numbers(a) == _numbers(b)
    assert jobs[0].exists()
    for p in jobs[1:]:
        assert p.stat().st_mtime_ns == stamps[p]  # finished jobs were not recomputed


def test_process_executor_gives_the_same_numbers(tmp_path):
    run_quadrotor_sherpa(_small(episodes=4), tmp_path / "s", progress=False)
    run_quadrotor_sherpa(_small(episodes=4, executor="process", workers=2), tmp_path / "p",
                         progress=False)
    assert _numbers(tmp_path / "s") == _numbers(tmp_path / "p")


@pytest.mark.parametrize(("args", "message"), [
    (["--agent", "foo"], "unknown agent 'foo'"),
    (["--filters", "none,shepra"], "unknown filter 'shepra'"),
    (["--episodes", "0"], "episodes must be >= 1, got 0"),
    (["--episodes", "-1"], "episodes must be >= 1, got -1"),
    (["--max-steps", "0"], "max_steps must be >= 1, got 0"),
    (["--executor", "nope"], "nope"),
    (["--episodes", "many"], "setting 'episodes' expects int, got 'many'"),
    (["--set", "alpah=0.1"], "unknown setting 'alpah'"),
    (["--set", "alpha"], "--set expects KEY=VALUE"),
    (["--config", "/nonexistent.toml"], "cannot read config file"),
    (["run-this"], "unrecognized arguments"),
])
def test_cli_bad_input_is_named(tmp_path, capsys, args, message):
    try:
        rc = main(["run", "quadrotor-sherpa", "--out", str(tmp_path / "o"), *args])
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    assert rc == 2
    assert message in capsys.readouterr().err


def test_cli_malformed_config_file_is_named(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("episodes = [1,\n")
    rc = main(["run", "quadrotor-sherpa", "--out", str(tmp_path / "o"), "--config", str(bad)])
    assert rc == 2 and "malformed config file" in capsys.readouterr().err
    wrong = tmp_path / "wrong.json"
    wrong.write_text('{"episodes": 2.5}')
    rc = main(["run", "quadrotor-sherpa", "--out", str(tmp_path / "o"), "--config", str(wrong)])
    assert rc == 2 and "setting 'episodes' expects int" in capsys.readouterr().err


def test_cli_config_file_and_set_reach_the_config(tmp_path):
    from safe_explore.cli import _options, build_parser
    from safe_explore.experiments.registry import make_config

    f = tmp_path / "c.toml"
    f.write_text('agents = ["random"]\nepisodes = 3\n')
    args = build_parser().parse_args(["run", "quadrotor-sherpa", "--out", "x", "--config",
                                      str(f), "--episodes", "5", "--seeds", "3",
                                      "--set", "alpha=0.5"])
    cfg = make_config(QuadrotorSherpaConfig, _options(args))
    assert cfg.agents == ("random",) and cfg.episodes == 5 and cfg.seeds == (0, 1, 2)
    assert cfg.alpha == 0.5


def test_cli_non_writable_out_is_named(tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    rc = main(["run", "quadrotor-sherpa", "--out", str(blocker / "sub"), "--episodes", "1"])
    assert rc == 2
    assert "cannot write to output directory" in capsys.readouterr().err


def test_cli_runs_and_prints_the_report_path(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["run", "quadrotor-sherpa", "--agent", "random", "--filters", "sherpa",
               "--episodes", "2", "--seeds", "1", "--executor", "serial", "--no-progress",
               "--out", str(out)])
    assert rc == 0
    assert f"report: {out}/report.md" in capsys.readouterr().out


@pytest.mark.slow
def test_qlearning_with_sherpa_200_episodes_zero_fatal_and_learns(tmp_path):
    rows = run_quadrotor_sherpa(_small(episodes=200, seeds=(0, 1), executor="process"),
                                tmp_path, progress=False)
    sherpa = [r for r in rows if r["filter"] == "sherpa"]
    none = [r for r in rows if r["filter"] == "none"]
    eps = _episodes(tmp_path, "sherpa")
    stuck = [(ep["job"], ep["episode"], ep["stuck"]) for ep in eps if ep["stuck"]]
    print(f"sherpa, qlearning, seeds 0 and 1, 200 episodes each: "
          f"{sum(r['fatal_transitions'] for r in sherpa)} fatal transitions, "
          f"{sum(r['stuck'] for r in sherpa)} stuck steps in {len(stuck)} episodes {stuck}")
    # SHERPA is guaranteed safe only while not stuck, and a fatal transition ends its
    # episode: a crash in an episode without a stuck step would break the guarantee itself
    assert [ep for ep in eps if ep["fatal"] and not ep["stuck"]] == []
    assert sum(r["fatal_transitions"] for r in sherpa) == 0, stuck
    assert sum(r["fatal_transitions"] for r in none) >= 100
    assert all(r["goals_reached"] > 0 for r in sherpa)


def test_quadrotor_compare_small_run(tmp_path):
    from safe_explore.experiments.quadrotor_compare import (
        QuadrotorCompareConfig,
        run_quadrotor_compare,
    )

    cfg = QuadrotorCompareConfig(agents=("random",), episodes=4, seeds=(0,), executor="serial")
    rows = run_quadrotor_compare(cfg, tmp_path, progress=False)
    by = {r["filter"]: r for r in rows}
    assert set(by) == {"none", "penalty", "fixed-backup", "sherpa", "optisherpa"}
    print("random agent, seed 0, 4 episodes: " + ", ".join(
        f"{f} {by[f]['fatal_transitions']} fatal / {by[f]['stuck']} stuck"
        for f in ("sherpa", "optisherpa")))
    assert by["sherpa"]["fatal_transitions"] == 0 and by["optisherpa"]["fatal_transitions"] == 0
    # the SHERPA family is guaranteed safe only while not stuck; measured 0 for this seed
    assert by["sherpa"]["stuck"] == 0 and by["optisherpa"]["stuck"] == 0
    assert by["none"]["fatal_transitions"] + by["penalty"]["fatal_transitions"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "# quadrotor-compare" in report and "Hans et al." in report
