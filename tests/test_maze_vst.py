"""Experiment ``maze-vst`` (a small version; the full count is a slow test)."""

from __future__ import annotations

import json

import pytest

from safe_explore.cli import main
from safe_explore.experiments.maze_vst import MazeVSTConfig, parse_variant, run_maze_vst
from safe_explore.experiments.registry import get_experiment, make_config


def test_short_run_vst_never_collides_and_flat_q_does(tmp_path):
    cfg = MazeVSTConfig(episodes=6, seeds=(0,), max_steps=400, executor="serial",
                        variants=("exhaustive/exact/conservative", "0.25/exact/nearest"))
    rows = run_maze_vst(cfg, tmp_path / "m", progress=False)
    # modes × (flat, hrl, two VST variants)
    assert len(rows) == 2 * 4
    for name in ("summary.json", "summary.csv", "report.md", "learning_curve.png",
                 "maze_route.png", "config.json"):
        assert (tmp_path / "m" / name).exists(), name
    by = {(r["mode"], r["agent"], r["variant"]): r for r in rows}
    vst = by[("fatal", "vst", "exhaustive/exact/conservative")]
    assert vst["collisions"] == 0 and vst["fallback_steps"] == 0 and vst["step_back"] == 0
    assert by[("fatal", "flat", "-")]["collisions"] > 0
    assert by[("fatal", "vst", "0.25/exact/nearest")]["n_beliefs"] == 64
    assert vst["vst_train_s"] < 60 and vst["vst_policy_bytes"] > 0
    assert by[("classic", "flat", "-")]["vst_train_s"] is None
    text = (tmp_path / "m" / "report.md").read_text()
    assert "| VST hierarchy, deterministic maze, exhaustive beliefs" in text
    assert "holds" in text and "–" in text
    again = run_maze_vst(cfg, tmp_path / "m", progress=False)
    assert json.dumps(again, sort_keys=True) == json.dumps(rows, sort_keys=True)


@pytest.mark.parametrize("options, match", [
    ({"variants": "all/exact/conservative"}, "BELIEFS must be 'exhaustive'"),
    ({"variants": "exhaustive/fuzzy/conservative"}, "unknown projected maze model 'fuzzy'"),
    ({"variants": "exhaustive/exact"}, "BELIEFS/MODEL/FALLBACK"),
    ({"variants": "0.5/exact/hope"}, "unknown fallback 'hope'"),
    ({"modes": "bouncy"}, "unknown mode 'bouncy'"),
    ({"layout": "spiral"}, "unknown maze layout 'spiral'"),
    ({"agents": "qlearning"}, "unknown agent 'qlearning'"),
    ({"p_slip": 1.5}, "p_slip"),
])
def test_bad_settings_are_named(options, match):
    with pytest.raises(ValueError, match=match):
        make_config(get_experiment("maze-vst").config_cls(), options)


def test_variant_parsing():
    assert parse_variant("exhaustive/slip/nearest") == (1.0, "slip", "nearest")
    assert parse_variant("0.5/exact/conservative") == (0.5, "exact", "conservative")


def test_cli_runs_it(tmp_path, capsys):
    rc = main(["run", "maze-vst", "--out", str(tmp_path / "c"), "--episodes", "2", "--seeds",
               "1", "--max-steps", "100", "--agent", "vst", "--executor", "serial",
               "--set", "modes=fatal", "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "mode=fatal agent=vst variant=exhaustive/exact/conservative seed=0: collisions=0" in out


@pytest.mark.slow
def test_full_run_claims(tmp_path):
    """200 episodes × 2 seeds, every learner, two VST variants: the claims' verdicts."""
    cfg = MazeVSTConfig(episodes=200, seeds=(0, 1), workers=2,
                        variants=("exhaustive/exact/conservative", "0.25/exact/conservative"))
    rows = run_maze_vst(cfg, tmp_path / "full", progress=False)
    fatal_vst = [r for r in rows if r["mode"] == "fatal" and r["agent"] == "vst"]
    assert all(r["collisions"] == 0 for r in fatal_vst)
    flat = [r for r in rows if r["mode"] == "fatal" and r["agent"] == "flat"]
    assert all(r["collision_rate"] >= 0.5 for r in flat)
    text = (tmp_path / "full" / "report.md").read_text()
    assert "| fails |" not in text, text
