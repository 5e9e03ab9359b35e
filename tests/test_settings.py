"""Filter settings live in the experiment configs: reachable by --set and config files,
validated before any job starts, saved with the results, and fingerprinted for resume."""

from __future__ import annotations

import dataclasses
import json

import pytest

from safe_explore.cli import main
from safe_explore.envs.f16 import F16_FILTER_PRESETS
from safe_explore.experiments.elevator_optisherpa import ElevatorConfig
from safe_explore.experiments.engine.runner import ResumeMismatchError
from safe_explore.experiments.mav_corridor import MAVCorridorConfig
from safe_explore.experiments.quadrotor_compare import QuadrotorCompareConfig
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig, run_quadrotor_sherpa
from safe_explore.experiments.registry import EXPERIMENTS, make_config
from safe_explore.filters.factory import FILTER_CONFIGS, settings_field_name


def _sample_value(value):
    """A valid, different value of a settings field (for the reach-every-field test)."""
    if isinstance(value, bool):
        return str(not value)
    if isinstance(value, int):
        return str(value + 1)
    if isinstance(value, float):
        return str(value * 0.5 if value else 0.25)
    if value is None:
        return "1.5"
    if isinstance(value, tuple):  # integers (e.g. kernel radii) + 1, numbers halved
        return ",".join(str(v + 1) if isinstance(v, int) and not isinstance(v, bool)
                        else str(v * 0.5) for v in value)
    raise AssertionError(f"no sample for {value!r}")


def _configs_with_settings():
    for exp in EXPERIMENTS.values():
        cls = exp.config_cls()
        for name in FILTER_CONFIGS:
            if any(f.name == settings_field_name(name) for f in dataclasses.fields(cls)):
                yield cls, name


@pytest.mark.parametrize(("cls", "name"), list(_configs_with_settings()),
                         ids=lambda x: getattr(x, "__name__", x))
def test_set_reaches_every_filter_setting(cls, name):
    field = settings_field_name(name)
    default = getattr(cls(), field)
    for f in dataclasses.fields(default):
        if f.name in ("epsilon",) and getattr(default, f.name) is None:
            continue
        raw = _sample_value(getattr(default, f.name))
        if f.name == "min_backup":  # a small backup length other than the preset's
            raw = "3" if getattr(default, f.name) != 3 else "4"
        if f.name == "policy":  # vertex-class: None (filter) or a controller's policy
            raw = "goal"
        cfg = make_config(cls, {f"{name}.{f.name}": raw})
        got = getattr(getattr(cfg, field), f.name)
        assert got != getattr(default, f.name), f"{cls.__name__}: {name}.{f.name} not set"
        # the other settings of that filter keep their (preset) values
        for g in dataclasses.fields(default):
            if g.name != f.name:
                assert getattr(getattr(cfg, field), g.name) == getattr(default, g.name)


def test_task_presets_are_the_defaults():
    q = QuadrotorSherpaConfig()
    assert q.sherpa.epsilon == (0.3, 0.3, 0.3, 0.3) and q.optisherpa.epsilon == q.sherpa.epsilon
    e = ElevatorConfig()
    assert e.optisherpa.threshold == F16_FILTER_PRESETS["optisherpa"]["threshold"]
    assert e.sherpa.epsilon == tuple(F16_FILTER_PRESETS["sherpa"]["epsilon"])
    assert QuadrotorCompareConfig().optisherpa.threshold == 0.1


def test_nested_table_and_hyphenated_names():
    cfg = make_config(QuadrotorSherpaConfig, {"sherpa": {"horizon": 30, "min_backup": 5},
                                              "fixed-backup.horizon": "7",
                                              "optisherpa.threshold": "0.5",
                                              "sherpa.epsilon": "0.2,0.2,inf,inf"})
    assert cfg.sherpa.horizon == 30 and cfg.sherpa.min_backup == 5
    assert cfg.fixed_backup.horizon == 7 and cfg.optisherpa.threshold == 0.5
    assert cfg.sherpa.epsilon == (0.2, 0.2, float("inf"), float("inf"))


@pytest.mark.parametrize(("options", "message"), [
    ({"sherpa.horizn": "3"}, "unknown setting 'sherpa.horizn'"),
    ({"sherpa.horizon": "many"}, "setting 'sherpa.horizon' expects int"),
    ({"sherpa.horizon": "0"}, "horizon must be >= 1"),
    ({"sherpa.min_backup": "50"}, "min_backup must lie in 1..horizon"),
    ({"optisherpa.threshold": "x"}, "setting 'optisherpa.threshold' expects float"),
    ({"sherpa.epsilon": "0.3,-1,0.3,0.3"}, "epsilon must hold positive radii"),
    ({"sherpa": "3"}, "is a table of settings"),
    ({"alpha.beta": "3"}, "has no sub-settings"),
    ({"on_mismatch": "maybe"}, "unknown on_mismatch value 'maybe'"),
])
def test_bad_settings_are_named(options, message):
    with pytest.raises(ValueError, match=message):
        make_config(QuadrotorSherpaConfig, options)


def test_bad_filter_setting_fails_before_any_job(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["run", "quadrotor-sherpa", "--out", str(out), "--episodes", "1",
               "--set", "sherpa.horizon=0"])
    assert rc == 2 and "horizon must be >= 1" in capsys.readouterr().err
    assert not out.exists()


def test_epsilon_of_the_wrong_length_fails_before_any_job(tmp_path):
    cfg = make_config(QuadrotorSherpaConfig, {"sherpa.epsilon": "0.3,0.3",
                                              "filters": "sherpa", "episodes": "1",
                                              "seeds": "0", "executor": "serial"})
    with pytest.raises(ValueError, match="filter 'sherpa'.*epsilon has 2 components"):
        run_quadrotor_sherpa(cfg, tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def _small(**kw):
    base = dict(agents=("random",), filters=("none", "sherpa"), episodes=2, seeds=(0,),
                executor="serial", max_steps=60)
    base.update(kw)
    return QuadrotorSherpaConfig(**base)


def test_resolved_config_is_saved(tmp_path):
    run_quadrotor_sherpa(_small(sherpa=dataclasses.replace(_small().sherpa, horizon=12)),
                         tmp_path, progress=False)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["sherpa"]["horizon"] == 12
    assert saved["sherpa"]["epsilon"] == [0.3, 0.3, 0.3, 0.3]
    assert saved["experiment_config"] == "QuadrotorSherpaConfig"


def test_resume_reuses_refuses_or_reruns(tmp_path, capsys):
    run_quadrotor_sherpa(_small(), tmp_path, progress=False)
    jobs = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "jobs").iterdir()}
    capsys.readouterr()
    # same settings (and a changed worker count): every job reused
    run_quadrotor_sherpa(_small(workers=3), tmp_path, progress=False)
    assert "resumed 2 of 2 jobs" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "jobs").iterdir()} == jobs
    # a changed SHERPA setting: refused, nothing recomputed
    changed = _small(sherpa=dataclasses.replace(_small().sherpa, horizon=12))
    with pytest.raises(ResumeMismatchError, match="--on-mismatch rerun"):
        run_quadrotor_sherpa(changed, tmp_path, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "jobs").iterdir()} == jobs
    # ... with on_mismatch="rerun": only the sherpa job is recomputed, none are mixed
    run_quadrotor_sherpa(dataclasses.replace(changed, on_mismatch="rerun"), tmp_path,
                         progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "jobs").iterdir()}
    sherpa_job = "filter=sherpa,agent=random,seed=0.json"
    assert after[sherpa_job] != jobs[sherpa_job]
    assert after["filter=none,agent=random,seed=0.json"] == jobs[
        "filter=none,agent=random,seed=0.json"]
    assert json.loads((tmp_path / "config.json").read_text())["sherpa"]["horizon"] == 12
    # adding a seed keeps the finished jobs
    capsys.readouterr()
    run_quadrotor_sherpa(dataclasses.replace(changed, seeds=(0, 1)), tmp_path, progress=False)
    assert "resumed 2 of 4 jobs" in capsys.readouterr().err


def test_cli_refuses_a_mismatched_out_folder(tmp_path, capsys):
    args = ["run", "quadrotor-sherpa", "--agent", "random", "--filters", "sherpa",
            "--episodes", "1", "--seeds", "1", "--max-steps", "30", "--executor", "serial",
            "--no-progress", "--out", str(tmp_path)]
    assert main(args) == 0
    assert main([*args, "--set", "sherpa.horizon=10"]) == 2
    assert "other settings" in capsys.readouterr().err
    assert main([*args, "--set", "sherpa.horizon=10", "--on-mismatch", "rerun"]) == 0


def test_one_name_for_the_exploration_rate():
    for exp in EXPERIMENTS.values():
        names = {f.name for f in dataclasses.fields(exp.config_cls())}
        assert "exploration_rate" in names
        assert not names & {"epsilon", "epsilon_agent"}, exp.name
    assert MAVCorridorConfig().exploration_rate == 0.2


def test_make_filter_keeps_the_original_error():
    from safe_explore.envs import Quadrotor2DEnv
    from safe_explore.filters import make_filter

    spec = Quadrotor2DEnv().safety_spec()
    with pytest.raises(ValueError, match="unknown setting 'horizn' of filter 'sherpa'"):
        make_filter("sherpa", spec, {"horizn": 3})
    with pytest.raises(ValueError, match="bad settings for filter 'sherpa'") as err:
        make_filter("sherpa", spec, {"horizon": "thirty"})
    assert isinstance(err.value.__cause__, TypeError)  # chained, not hidden
    with pytest.raises(TypeError, match="needs a SafetySpec"):
        make_filter("sherpa", Quadrotor2DEnv())
