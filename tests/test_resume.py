"""Resume must not lie: stored job results are reused only for the same settings.

Job functions are module-level so that they could also run in worker processes; these tests
use the serial executor. Every call of :func:`counted_job` leaves a marker file, so a test can
tell which jobs really ran.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import uuid
from pathlib import Path

import numpy as np
import pytest

import safe_explore._version
from safe_explore.experiments.engine.executor import SerialExecutor
from safe_explore.experiments.engine.runner import (
    ON_MISMATCH_CHOICES,
    Job,
    ResumeMismatchError,
    fingerprint,
    job_filename,
    run_jobs,
)

# --------------------------------------------------------------------------- helpers


def counted_job(payload: dict) -> dict:
    (Path(payload["marker_dir"]) / f"{payload['x']}-{uuid.uuid4().hex}").touch()
    return {"x": payload["x"], "value": payload["x"] * payload["scale"]}


def calls(marker_dir: Path) -> list[int]:
    return sorted(int(p.name.split("-")[0]) for p in marker_dir.iterdir())


def make_jobs(marker_dir: Path, scales: list[float]) -> list[Job]:
    return [
        Job(f"agent=q,seed={x}", {"x": x, "scale": scale, "marker_dir": str(marker_dir)})
        for x, scale in enumerate(scales)
    ]


def job_path(out: Path, job: Job) -> Path:
    return out / "jobs" / job_filename(job.key)


def stored(out: Path, job: Job) -> dict:
    return json.loads(job_path(out, job).read_text())


def snapshot(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "jobs").iterdir())}


def run(jobs: list[Job], out: Path, **kwargs) -> list[dict]:
    return run_jobs(counted_job, jobs, out, SerialExecutor(), progress=False, **kwargs)


@pytest.fixture
def marker_dir(tmp_path: Path) -> Path:
    d = tmp_path / "markers"
    d.mkdir()
    return d


@pytest.fixture
def out(tmp_path: Path) -> Path:
    return tmp_path / "results"


# --------------------------------------------------------------------------- fingerprint


def test_fingerprint_is_sha256_of_canonical_json_with_version() -> None:
    settings = {"b": (1, 2.5), "a": "x"}
    canonical = (
        '{"package_version":' + json.dumps(safe_explore.__version__)
        + ',"settings":{"a":"x","b":[1,2.5]}}'
    )
    assert fingerprint(settings) == hashlib.sha256(canonical.encode()).hexdigest()
    assert len(fingerprint(settings)) == 64


def test_fingerprint_canonical_forms_agree() -> None:
    plain = {"a": 1, "b": [0.5, 2.0], "c": [1, 2], "d": True}
    numpy = {"d": np.bool_(True), "c": np.arange(1, 3), "b": (np.float64(0.5), 2.0),
             "a": np.int64(1)}
    assert fingerprint(numpy) == fingerprint(plain)
    assert fingerprint({1: "x"}) == fingerprint({"1": "x"})
    assert fingerprint({1: "x", "k": 2}) == fingerprint({"k": 2, 1: "x"})  # mixed keys sort


def test_fingerprint_distinguishes_settings() -> None:
    base = {"episodes": 10, "alpha": 0.2}
    assert fingerprint(base) != fingerprint({**base, "episodes": 11})
    assert fingerprint(base) != fingerprint({**base, "gamma": 0.9})
    assert fingerprint([1, 2]) != fingerprint([2, 1])
    assert fingerprint(1) != fingerprint("1")


def test_fingerprint_non_finite_floats_are_deterministic() -> None:
    settings = {"lo": -math.inf, "hi": np.float64(np.inf), "v": [float("nan"), np.nan]}
    assert fingerprint(settings) == fingerprint(dict(settings))
    assert fingerprint(settings) == fingerprint(
        {"lo": float("-inf"), "hi": float("inf"), "v": [math.nan, float("nan")]}
    )
    assert fingerprint(math.nan) != fingerprint("nan")
    assert fingerprint(math.inf) != fingerprint("inf")
    assert fingerprint(math.inf) != fingerprint(-math.inf)
    assert len({fingerprint(math.nan), fingerprint(math.inf), fingerprint(-math.inf)}) == 3


def test_fingerprint_changes_with_package_version(monkeypatch) -> None:
    settings = {"episodes": 10}
    before = fingerprint(settings)
    monkeypatch.setattr(safe_explore._version, "__version__", "999.0.0")
    after = fingerprint(settings)
    assert after != before
    monkeypatch.undo()
    assert fingerprint(settings) == before


def test_fingerprint_rejects_non_json() -> None:
    with pytest.raises(TypeError):
        fingerprint({"x": object()})


# --------------------------------------------------------------------------- run_jobs


def test_stored_file_holds_fingerprint_and_version(out, marker_dir) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0])
    run(jobs, out)
    for job in jobs:
        data = stored(out, job)
        assert data["key"] == job.key
        assert data["fingerprint"] == fingerprint(job.payload)
        assert data["package_version"] == safe_explore.__version__
        assert set(data) == {"key", "fingerprint", "package_version", "result", "sha256"}


def test_same_settings_are_reused_and_reported(out, marker_dir, capsys) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0, 3.0])
    first = run(jobs, out)
    assert "resumed" not in capsys.readouterr().err  # nothing reused on a fresh run
    assert calls(marker_dir) == [0, 1, 2]
    again = run(jobs, out)  # progress=False: the line is printed anyway
    assert again == first
    assert calls(marker_dir) == [0, 1, 2]  # not called again
    assert capsys.readouterr().err.splitlines() == [f"jobs: resumed 3 of 3 jobs from {out}"]


def test_partial_resume_line_counts_reused_jobs(out, marker_dir, capsys) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0, 3.0, 4.0])
    run(jobs[:3], out)
    capsys.readouterr()
    run_jobs(counted_job, jobs, out, SerialExecutor(), progress=False, desc="mav-corridor")
    assert calls(marker_dir) == [0, 1, 2, 3]
    err = capsys.readouterr().err
    assert f"mav-corridor: resumed 3 of 4 jobs from {out}\n" in err
    assert "other settings" not in err


def test_changed_payload_is_refused_before_running_anything(out, marker_dir) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    run(jobs[:5], out)  # job 5 not stored yet: it must not run either
    before = snapshot(out)
    changed = make_jobs(marker_dir, [1.0, 2.5, 3.5, 4.5, 5.5, 6.0])
    with pytest.raises(ResumeMismatchError) as info:
        run_jobs(counted_job, changed, out, SerialExecutor(), progress=False, desc="quad")
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert message.startswith("quad: 4 of 6 jobs have stored results")
    for job in changed[1:4]:  # the first few mismatched keys are named
        assert repr(job.key) in message
    assert repr(changed[0].key) not in message  # same settings: not a mismatch
    assert "and 1 more" in message
    assert "results of other settings" in message
    assert "--on-mismatch rerun" in message
    assert 'on_mismatch="rerun"' in message
    assert "--out" in message
    assert calls(marker_dir) == [0, 1, 2, 3, 4]  # nothing ran
    assert snapshot(out) == before  # nothing overwritten, nothing added


def test_changed_payload_with_rerun_recomputes_and_overwrites(out, marker_dir, capsys) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0, 3.0])
    run(jobs, out)
    capsys.readouterr()
    changed = make_jobs(marker_dir, [1.0, 10.0, 3.0])
    results = run(changed, out, on_mismatch="rerun")
    assert [r["value"] for r in results] == [0.0, 10.0, 6.0]
    assert calls(marker_dir) == [0, 1, 1, 2]  # only the mismatched job ran again
    data = stored(out, changed[1])
    assert data["result"] == {"x": 1, "value": 10.0}
    assert data["fingerprint"] == fingerprint(changed[1].payload)
    assert not [p for p in (out / "jobs").iterdir() if p.name.endswith(".tmp")]
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "jobs: 1 of 3 stored jobs had other settings; rerunning them",
        f"jobs: resumed 2 of 3 jobs from {out}",
    ]
    # the overwritten file now resumes cleanly with the default "refuse"
    assert run(changed, out) == results
    assert calls(marker_dir) == [0, 1, 1, 2]


def test_legacy_file_without_fingerprint_is_a_mismatch(out, marker_dir, capsys) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0])
    run(jobs, out)
    legacy = job_path(out, jobs[0])
    legacy.write_text(json.dumps({"key": jobs[0].key, "result": {"x": 0, "value": 0.0}}))
    with pytest.raises(ResumeMismatchError, match="1 of 2 jobs") as info:
        run(jobs, out)
    assert "older version" in str(info.value)
    assert repr(jobs[0].key) in str(info.value)
    assert calls(marker_dir) == [0, 1]
    assert "fingerprint" not in json.loads(legacy.read_text())
    capsys.readouterr()
    run(jobs, out, on_mismatch="rerun")
    assert calls(marker_dir) == [0, 0, 1]
    assert stored(out, jobs[0])["fingerprint"] == fingerprint(jobs[0].payload)
    assert "1 of 2 stored jobs had other settings" in capsys.readouterr().err


def test_package_version_change_is_a_mismatch(out, marker_dir, monkeypatch) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0])
    run(jobs, out)
    monkeypatch.setattr(safe_explore._version, "__version__", "999.0.0")
    with pytest.raises(ResumeMismatchError, match="2 of 2 jobs"):
        run(jobs, out)
    assert calls(marker_dir) == [0, 1]
    run(jobs, out, on_mismatch="rerun")
    assert calls(marker_dir) == [0, 0, 1, 1]
    assert stored(out, jobs[0])["package_version"] == "999.0.0"


def test_explicit_fingerprint_is_honoured(out, marker_dir) -> None:
    def with_fp(scales: list[float], fp: str) -> list[Job]:
        return [Job(j.key, j.payload, fingerprint=fp) for j in make_jobs(marker_dir, scales)]

    run(with_fp([1.0, 2.0], "settings-v1"), out)
    assert stored(out, with_fp([1.0], "settings-v1")[0])["fingerprint"] == "settings-v1"
    # payload changed, explicit fingerprint not: reused (the fingerprint decides)
    reused = run(with_fp([5.0, 5.0], "settings-v1"), out)
    assert [r["value"] for r in reused] == [0.0, 2.0]
    assert calls(marker_dir) == [0, 1]
    # payload the same, explicit fingerprint changed: mismatch
    with pytest.raises(ResumeMismatchError, match="2 of 2 jobs"):
        run(with_fp([1.0, 2.0], "settings-v2"), out)
    # a default (payload) fingerprint is not the explicit one either
    with pytest.raises(ResumeMismatchError):
        run(make_jobs(marker_dir, [1.0, 2.0]), out)
    assert calls(marker_dir) == [0, 1]


def test_non_json_payload_needs_explicit_fingerprint(out) -> None:
    with pytest.raises(TypeError, match="fingerprint=") as info:
        run_jobs(counted_job, [Job("a", object())], out, SerialExecutor(), progress=False)
    assert "'a'" in str(info.value)
    with pytest.raises(TypeError, match="fingerprint must be"):
        run_jobs(counted_job, [Job("a", 1, fingerprint=3)], out, SerialExecutor())


@pytest.mark.parametrize("bad", ["reuse", "", None, "REFUSE"])
def test_invalid_on_mismatch_is_rejected_before_anything(bad, out, marker_dir) -> None:
    with pytest.raises(ValueError, match="on_mismatch") as info:
        run(make_jobs(marker_dir, [1.0]), out, on_mismatch=bad)
    for name in ON_MISMATCH_CHOICES:
        assert repr(name) in str(info.value)
    assert set(ON_MISMATCH_CHOICES) == {"refuse", "rerun"}
    assert not out.exists()
    assert calls(marker_dir) == []


def test_corrupt_file_is_still_recomputed_with_a_warning(out, marker_dir, caplog) -> None:
    jobs = make_jobs(marker_dir, [1.0, 2.0])
    run(jobs, out)
    job_path(out, jobs[1]).write_text('{"key": ')
    with caplog.at_level(logging.WARNING, logger="safe_explore.experiments.engine.runner"):
        run(jobs, out)  # default "refuse": a corrupt file is not a mismatch
    assert "corrupt" in caplog.text
    assert calls(marker_dir) == [0, 1, 1]
    assert stored(out, jobs[1])["fingerprint"] == fingerprint(jobs[1].payload)
