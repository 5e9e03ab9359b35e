"""``safe-explore run EXPERIMENT --help``: the common options plus the experiment's own."""

from __future__ import annotations

import pytest

from safe_explore.cli import main
from safe_explore.experiments.registry import EXPERIMENTS


def _help(capsys, *argv):
    assert main(["run", *argv, "--help"]) == 0
    return capsys.readouterr().out


def test_each_experiment_lists_its_filters_agents_and_settings(capsys):
    texts = {}
    for name in EXPERIMENTS:
        out = _help(capsys, name)
        assert "--out OUT" in out and f"{name}: " in out
        assert "filters (--filters):" in out and "agents (--agent):" in out
        assert "  episodes (int) = " in out
        texts[name] = out
    assert len(set(texts.values())) == len(EXPERIMENTS)      # not the same for all
    assert "sherpa.horizon (int) = " in texts["quadrotor-sherpa"]
    assert "variants (list of str) = exhaustive/exact/conservative" in texts["maze-vst"]
    assert "agents (--agent): flat, hrl, vst" in texts["maze-vst"]


def test_help_with_other_options_and_plain_run_help(capsys):
    out = _help(capsys, "maze-vst", "--out", "x", "--episodes", "3")
    assert "modes (list of str) = classic,fatal" in out
    with pytest.raises(SystemExit) as exc:       # no experiment named: argparse's help
        main(["run", "--help"])
    assert exc.value.code == 0
    assert "one of:" in capsys.readouterr().out


def test_top_level_help_is_plain_and_whole(capsys):
    """``safe-explore --help`` starts with whole sentences, without reST markup."""
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    description = out.split("\n\n")[1]
    assert "``" not in description and description.rstrip().endswith(".")
    assert "safe-explore run EXPERIMENT" in " ".join(description.split())
