"""Hypothesis fuzzing of the config loader and the CLI options.

Oracle: :func:`make_config` either returns a config every one of whose settings is sane
(finite numbers in their documented ranges, known names) or raises ``ValueError`` naming a
setting; ``safe-explore run`` exits 0 (the run function is replaced by a recorder) or 2
with a message, never with a traceback. The cases found while writing the suite are
pinned with ``@example`` (docs/reliability.md, "bad inputs").
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from safe_explore import cli
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig
from safe_explore.experiments.registry import EXPERIMENTS, make_config

FUZZ = settings(max_examples=150, derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])

FIELDS = [f.name for f in dataclasses.fields(QuadrotorSherpaConfig)]
DOTTED = ["sherpa.horizon", "sherpa.epsilon", "sherpa.min_backup", "sherpa.n_candidates",
          "sherpa.visited_resolution", "optisherpa.threshold", "optisherpa.n_neighbours",
          "penalty.crash_penalty", "fixed-backup.horizon", "fixed_backup.horizon",
          "sherpa.nope", "episodes.x", "nope"]

values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8)
    | st.sampled_from(["1", "0", "-1", "nan", "inf", "1e9", "none", "true", "0.5", "1,2",
                       "sherpa", "none,sherpa", "qlearning", "ray", "serial", "refuse", ""]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(["horizon", "epsilon", "x", "threshold"]), inner, max_size=3),
    max_leaves=6)


def _sane(x, name: str) -> None:
    """Every number of a config (recursively) is a finite int/float or an allowed inf."""
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return
    if isinstance(x, int | float):
        # ε = inf leaves a component unconstrained; an OptiSHERPA threshold of ±inf lets
        # every / no candidate pass
        allowed_inf = name in ("epsilon", "threshold")
        assert not math.isnan(x), f"{name} is NaN"
        assert math.isfinite(x) or allowed_inf, f"{name} is {x}"
        return
    if dataclasses.is_dataclass(x):
        for f in dataclasses.fields(x):
            _sane(getattr(x, f.name), f.name)
        return
    if isinstance(x, tuple | list):
        for v in x:
            _sane(v, name)
        return
    raise AssertionError(f"{name} holds a {type(x).__name__}")


def check_config(cfg: QuadrotorSherpaConfig) -> None:
    _sane(cfg, "config")
    assert cfg.episodes >= 1 and cfg.max_steps >= 1 and cfg.seeds
    assert 0 < cfg.alpha <= 1 and 0 <= cfg.gamma <= 1 and 0 <= cfg.exploration_rate <= 1
    assert cfg.workers is None or cfg.workers >= 1
    assert cfg.executor in ("serial", "process", "ray")
    assert all(b >= 1 for b in cfg.bins)
    assert all(s >= 0 for s in cfg.seeds)
    eps = cfg.sherpa.epsilon
    assert eps is None or all(e > 0 for e in eps)


@FUZZ
@given(st.dictionaries(st.sampled_from(FIELDS + DOTTED), values, max_size=5))
@example({"alpha": math.nan})                    # found: NaN learning rate was accepted
@example({"gamma": 2.0})                         # found: discount above 1 was accepted
@example({"alpha": 0.0})                         # found: a zero learning rate
@example({"bins": (0, 1, 1, 1)})                 # found: an empty discretisation axis
@example({"seeds": [-1]})                        # found: a negative seed (np.random refuses)
@example({"workers": 0})                         # found: zero workers accepted here
@example({"executor": "threads"})                # found: unknown executor accepted here
@example({"sherpa.epsilon": "nan,0.1,0.1,0.1"})  # guard (already refused)
@example({"sherpa.epsilon": "-1,0.1,0.1,0.1"})   # guard (already refused)
@example({"sherpa.visited_resolution": "nan"})
@example({"optisherpa.threshold": math.nan})     # found: NaN threshold accepted
@example({"episodes": 1e300})
@example({"episodes": "1e9"})
@example({"sherpa": {"horizon": {"x": 1}}})
def test_make_config_returns_sane_configs_or_names_the_setting(options):
    try:
        cfg = make_config(QuadrotorSherpaConfig, options)
    except ValueError as exc:
        assert str(exc)
        return
    check_config(cfg)


class _Stop(Exception):
    pass


@pytest.fixture
def recorder(monkeypatch):
    """Replace every experiment's run function by one that records its config."""
    seen = []

    def fake_run(cfg, out, progress=True):
        seen.append(cfg)
        return []

    for exp in EXPERIMENTS.values():
        monkeypatch.setattr(type(exp), "run_fn", lambda self: fake_run)
    return seen


options = st.lists(st.sampled_from(
    ["--episodes", "--seeds", "--max-steps", "--workers", "--executor", "--filters",
     "--agent", "--set", "--on-mismatch", "--config", "--no-progress", "-v", "--bogus"]),
    max_size=4)
option_values = st.sampled_from(
    ["3", "0", "-2", "x", "1,2", "", "nan", "inf", "1e3", "serial", "ray", "none,sherpa",
     "sherpa", "qlearning,random", "alpha=nan", "alpha=0.5", "sherpa.horizon=0", "=3",
     "episodes", "rerun", "/nonexistent.toml", "--", "2.5"]) | st.text(max_size=5)


@FUZZ
@given(st.sampled_from(sorted(EXPERIMENTS) + ["nope"]), options,
       st.lists(option_values, min_size=4, max_size=4))
@example("quadrotor-sherpa", ["--set"], ["alpha=nan", "", "", ""])
@example("quadrotor-sherpa", ["--seeds"], ["0", "", "", ""])
@example("quadrotor-sherpa", ["--episodes"], ["2.5", "", "", ""])
@example("quadrotor-sherpa", ["--config"], ["/nonexistent.toml", "", "", ""])
def test_cli_exits_0_or_2_with_a_message(tmp_path_factory, recorder, capsys, experiment,
                                         opts, vals):
    # the fixtures are per test, not per example: the recorder only appends, and every
    # example gets its own output folder
    argv = ["run", experiment, "--out", str(tmp_path_factory.mktemp("o"))]
    for opt, val in zip(opts, vals, strict=False):
        argv += [opt] if opt in ("--no-progress", "-v") else [opt, val]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse: usage errors exit 2 with a message
        rc = exc.code
    err = capsys.readouterr().err
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        assert err.strip(), argv
        assert "Traceback" not in err
    else:
        cfg = recorder[-1]
        if isinstance(cfg, QuadrotorSherpaConfig):
            check_config(cfg)


def test_cli_valid_options_reach_the_run_function(tmp_path, recorder):
    """The fuzzed CLI test can pass: a valid command line runs (the recorder sees it)."""
    rc = cli.main(["run", "quadrotor-sherpa", "--out", str(tmp_path), "--episodes", "3",
                   "--seeds", "2", "--set", "alpha=0.5", "--set", "sherpa.horizon=30"])
    assert rc == 0
    cfg = recorder[-1]
    assert cfg.episodes == 3 and cfg.seeds == (0, 1) and cfg.alpha == 0.5
    assert cfg.sherpa.horizon == 30
