"""A report's "Command:" line is generated from the resolved config, and running it gives
the same results; one seed, a list and a count are unambiguous on the command line."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from safe_explore.cli import main
from safe_explore.experiments.engine.config import command_line
from safe_explore.experiments.registry import EXPERIMENTS, get_experiment, make_config

#: per-run figures that are timings, not results
TIMINGS = ("decision_ms_p50", "decision_ms_p99")


def _command(out: Path) -> list[str]:
    text = (out / "report.md").read_text()
    m = re.search(r"^Command: `(.+)`$", text, re.M)
    assert m, text[:400]
    argv = shlex.split(m.group(1))
    assert argv[:2] == ["safe-explore", "run"]
    return argv[1:]


def _results(out: Path) -> list[dict]:
    rows = json.loads((out / "summary.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


def test_the_printed_command_reruns_the_same_results(tmp_path, capsys):
    first = tmp_path / "first"
    argv = ["run", "quadrotor-sherpa", "--filters", "sherpa", "--episodes", "3",
            "--seeds", "7,", "--max-steps", "25", "--set", "sherpa.horizon=12",
            "--set", "exploration_rate=0.5", "--set", "bins=6,4,3,3",
            "--executor", "serial", "--no-progress", "--out", str(first)]
    assert main(argv) == 0
    cmd = _command(first)
    shown = " ".join(cmd)
    for part in ("--seeds 7,", "--set max_steps=25", "--set sherpa.horizon=12",
                 "--set exploration_rate=0.5", "--set bins=6,4,3,3"):
        assert part in shown, shown
    second = tmp_path / "second"
    assert main([*cmd, "--executor", "serial", "--no-progress", "--out", str(second)]) == 0
    assert _results(second) == _results(first)
    assert _command(second) == cmd


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_default_command_parses_back_to_the_same_config(name):
    """``command_line`` of each experiment's defaults and of a changed config reads back, through
    the CLI's own parsing, to the config it was made from."""
    cls = get_experiment(name).config_cls()
    for cfg in (cls(), make_config(cls, {"seeds": "3,", "episodes": "60"})):
        argv = shlex.split(command_line(name, cfg))[2:]
        options: dict[str, str] = {}
        it = iter(argv[1:])
        for opt in it:
            value = next(it)
            if opt == "--set":
                key, _, value = value.partition("=")
                options[key] = value
            else:
                field = {"--agent": "agents"}.get(opt, opt[2:].replace("-", "_"))
                options[field] = value
        assert make_config(cls, options) == cfg


def test_one_seed_a_list_and_a_count(tmp_path, capsys):
    from safe_explore.cli import _seeds

    assert _seeds("3") == "0,1,2"
    assert _seeds("5,") == "5,"
    assert _seeds("5,9") == "5,9"
    cls = get_experiment("quadrotor-sherpa").config_cls()
    assert make_config(cls, {"seeds": _seeds("5,")}).seeds == (5,)
    assert make_config(cls, {"seeds": _seeds("0,")}).seeds == (0,)
    with pytest.raises(SystemExit):
        main(["run", "quadrotor-sherpa", "--seeds", "0", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert "--seeds 0," in err
    with pytest.raises(ValueError, match="expects int"):
        make_config(cls, {"seeds": "5,,6"})
