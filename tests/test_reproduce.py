"""Claims with measured verdicts (experiments.claims) and ``safe-explore reproduce``."""

from __future__ import annotations

import json

import pytest

from safe_explore.cli import main
from safe_explore.experiments.engine import reproduce
from safe_explore.experiments.engine.claims import (
    Claim,
    claims_table,
    normalise_verdict,
    read_claims,
    verdict,
    write_claims,
)
from safe_explore.experiments.engine.reproduce import (
    SIZES,
    TEST_SEEDS,
    TUNED_ON,
    TUNING_SEEDS,
    check_held_out,
    experiments_without_plan,
    plan,
)
from safe_explore.experiments.registry import EXPERIMENTS, get_experiment, make_config
from safe_explore.io import CorruptFileError


def test_claim_verdicts_and_bad_input():
    assert verdict(True) == "holds" and verdict(False, "2 crashes") == "fails (2 crashes)"
    assert verdict(None) == "not measured"
    assert Claim("c", "m", "holds (3 of 4)").holds is True
    assert Claim("c", "m", "fails").holds is False
    assert Claim("c", "m", "not measured").holds is None
    assert normalise_verdict("reproduced") == "holds"
    assert normalise_verdict("collides") == "fails"
    with pytest.raises(ValueError, match="verdict"):
        Claim("c", "m", "maybe")
    with pytest.raises(ValueError, match="source"):
        Claim("c", "m", "holds", source="somebody")
    with pytest.raises(ValueError, match="claim"):
        Claim("", "m", "holds")
    with pytest.raises(ValueError, match="lacks measured"):
        Claim.from_mapping({"claim": "c", "verdict": "holds"})


def test_claims_file_round_trip_and_malformed_files(tmp_path):
    claims = [Claim("a | b", "0 fatal", "holds"), {"claim": "x", "measured": "y",
                                                    "verdict": "not reproduced"}]
    write_claims(tmp_path, "exp", claims)
    name, back = read_claims(tmp_path)
    assert name == "exp" and back[0] == claims[0] and back[1].verdict == "fails"
    table = claims_table(back, experiment="exp")
    assert "a \\| b" in table and "**fails**" in table and table.count("\n") == 4
    (tmp_path / "claims.json").write_text('{"experiment": "exp", "claims": [')
    with pytest.raises(CorruptFileError, match="claims.json"):
        read_claims(tmp_path)
    (tmp_path / "claims.json").write_text(json.dumps({"experiment": "exp", "claims": [
        {"claim": "x", "measured": "y", "verdict": "perhaps"}]}))
    with pytest.raises(ValueError, match="claims.json.*verdict"):
        read_claims(tmp_path)
    (tmp_path / "claims.json").write_text(json.dumps({"claims": []}))
    with pytest.raises(ValueError, match="expected"):
        read_claims(tmp_path)


def test_every_experiment_has_a_valid_plan_at_every_size():
    assert experiments_without_plan() == []
    for size in SIZES:
        assert set(SIZES[size]) == set(EXPERIMENTS), size
        for name, options, _ in plan(size, available=lambda m: True):
            make_config(get_experiment(name).config_cls(), options)  # raises on a bad key


def test_full_runs_ten_held_out_seeds_and_tuning_seeds_are_refused(monkeypatch):
    tuned = set(TUNING_SEEDS) | {s for rec in TUNED_ON for s in rec.seeds}
    for size in SIZES:
        for name, options, note in plan(size, available=lambda m: True):
            seeds = set(options["seeds"])
            assert seeds <= set(TEST_SEEDS) and not seeds & tuned, (size, name)
            assert "tuning" not in note
            if size == "full":
                assert len(seeds) >= 10, name
    with pytest.raises(ValueError, match="OptiSHERPA threshold.*held-out"):
        plan("smoke", only=["elevator-optisherpa"], extra={"seeds": (3,)})
    with pytest.raises(ValueError, match="tuning range 9000-9099"):
        plan("smoke", only=["maze-vst"], extra={"seeds": (9005,)})
    steps = plan("smoke", only=["quadrotor-sherpa"], extra={"seeds": (900,)},
                 allow_tuning_seeds=True)
    assert "on tuning seeds" in steps[0][2] and "LEARNING_VISIBLE" in steps[0][2]
    assert check_held_out("graph-metrics", (5, 100), allow=True).count("seeds [5]") == 1
    # mutant: without the overlap check the tuned seed passes silently
    monkeypatch.setattr(reproduce, "tuning_overlap", lambda name, seeds: [])
    assert plan("smoke", only=["elevator-optisherpa"], extra={"seeds": (3,)})[0][1] is not None


def test_plan_without_optional_extras():
    steps = {n: (o, note) for n, o, note in plan("full", available=lambda m: False)}
    assert steps["quadrotor-sb3"][0] is None and "[sb3]" in steps["quadrotor-sb3"][1]
    assert steps["elevator-optisherpa"][0]["plants"] == ("linear",)
    assert "[jsbsim]" in steps["elevator-optisherpa"][1]
    with pytest.raises(ValueError, match="unknown experiment"):
        plan("smoke", only=["no-such"])
    with pytest.raises(ValueError, match="unknown size"):
        plan("huge")


def test_reproduce_smoke_writes_one_claims_table(tmp_path, capsys):
    """Two fast experiments at the smoke size: each one's claims reach the table, with
    the verdicts the experiments' own reports state."""
    out = tmp_path / "rep"
    code = main(["reproduce", "--out", str(out), "--size", "smoke", "--only",
                 "quadrotor-compare,maze-vst", "--executor", "serial", "--no-progress"])
    assert code == 0
    data = json.loads((out / "claims.json").read_text())
    by_exp = {}
    for c in data["claims"]:
        by_exp.setdefault(c["experiment"], []).append(c)
    assert set(by_exp) == {"quadrotor-compare", "maze-vst"}
    for name in by_exp:
        _, own = read_claims(out / name)
        assert [c.claim for c in own] == [c["claim"] for c in by_exp[name]]
    sherpa = next(c for c in by_exp["quadrotor-compare"] if c["claim"].startswith("sherpa:"))
    assert sherpa["verdict"] == "holds"
    unfiltered = next(c for c in by_exp["quadrotor-compare"]
                      if c["claim"] == "the unfiltered agents crash")
    assert unfiltered["verdict"] == "holds"  # random agents crash within 40 steps
    md = (out / "claims.md").read_text()
    assert "| quadrotor-compare |" in md and "## Runs" in md
    assert "| interval | p | verdict |" in md and "α = 0.05" in md
    # the zero-fatal claim carries its interval (1 episode at smoke size: 0/1, CI 0-0.975)
    assert sherpa["evidence"][0]["counts"] == [[0, sherpa["evidence"][0]["counts"][0][1]]]
    assert "95% CI 0–" in sherpa["interval"] and sherpa["p"] == "–"
    assert (out / "claims.csv").read_text().startswith("experiment,claim,source,measured")
    assert "claims:" in capsys.readouterr().out
    # resume: nothing is rerun, the table is the same
    assert main(["reproduce", "--out", str(out), "--size", "smoke", "--only",
                 "quadrotor-compare,maze-vst", "--executor", "serial", "--no-progress"]) == 0
    assert json.loads((out / "claims.json").read_text())["claims"] == data["claims"]


def test_reproduce_bad_options(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--only", "nope"]) == 2
    assert "unknown experiment 'nope'" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_every_experiment_smoke(tmp_path):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--size", "smoke", "--no-progress"]) == 0
    data = json.loads((out / "claims.json").read_text())
    ran = {r["experiment"] for r in data["runs"] if r["status"] == "ran"}
    assert ran >= set(EXPERIMENTS) - {"quadrotor-sb3", "elevator-optisherpa", "rotorpy-room"}
