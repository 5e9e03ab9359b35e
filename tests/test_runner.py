"""Tests for the experiment infrastructure: atomic IO, executors and the resumable runner.

Job functions live at module level here so that spawn/forkserver worker processes can
import them (pytest puts this directory on ``sys.path``, which workers inherit).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import uuid
from pathlib import Path

import numpy as np
import pytest

from safe_explore import io as io_mod
from safe_explore.experiments.engine import executor as executor_mod
from safe_explore.experiments.engine.executor import (
    Executor,
    JobError,
    ProcessExecutor,
    SerialExecutor,
    make_executor,
)
from safe_explore.experiments.engine.runner import (
    Job,
    job_filename,
    key_from_filename,
    markdown_table,
    run_jobs,
    write_summary,
)
from safe_explore.io import (
    OutputDirError,
    atomic_save_figure,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    ensure_writable_dir,
)

# --------------------------------------------------------------------------- job functions


def square_job(payload: dict) -> dict:
    """Record the call with a marker file, then return numpy-valued results."""
    marker_dir = Path(payload["marker_dir"])
    (marker_dir / f"{payload['x']}-{os.getpid()}-{uuid.uuid4().hex}").touch()
    if payload.get("fail"):
        raise ValueError(f"boom on x={payload['x']}")
    x = payload["x"]
    return {"x": np.int64(x), "sq": float(x * x), "vec": np.arange(3) * x, "pid": os.getpid()}


def raise_if_called(payload: dict) -> dict:
    raise AssertionError(f"job with payload {payload!r} should have been skipped")


def not_a_dict_job(payload: int) -> list:
    return [payload]


def plain_job(payload: int) -> int:
    return payload * 10


def numba_job(payload: int) -> dict:
    import numba

    @numba.njit(cache=False)
    def total(n: int) -> int:
        s = 0
        for i in range(n):
            s += i
        return s

    return {"n": payload, "total": int(total(payload))}


# --------------------------------------------------------------------------- helpers


def markers(marker_dir: Path) -> list[int]:
    """Sorted x values of all job calls recorded in ``marker_dir``."""
    return sorted(int(p.name.split("-")[0]) for p in marker_dir.iterdir())


def make_jobs(marker_dir: Path, n: int = 6, fail: set[int] | None = None) -> list[Job]:
    fail = fail or set()
    return [
        Job(
            key=f"filter=sherpa,agent=q learning,seed={x}",
            payload={"x": x, "marker_dir": str(marker_dir), "fail": x in fail},
        )
        for x in range(n)
    ]


def expected_result(x: int) -> dict:
    return {"x": x, "sq": float(x * x), "vec": [0, x, 2 * x]}


def strip_pid(results: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "pid"} for r in results]


@pytest.fixture(scope="module")
def process_executor():
    with ProcessExecutor(n_workers=2) as ex:
        yield ex


@pytest.fixture
def marker_dir(tmp_path: Path) -> Path:
    d = tmp_path / "markers"
    d.mkdir()
    return d


def no_temp_files(directory: Path) -> bool:
    return not [p for p in directory.rglob("*") if p.name.endswith(".tmp")]


# --------------------------------------------------------------------------- io


def test_atomic_write_text_replaces_content_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    atomic_write_text(target, "first\n")
    assert target.read_text() == "first\n"
    atomic_write_text(target, "second ünïcode\n")
    assert target.read_text(encoding="utf-8") == "second ünïcode\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_failure_keeps_old_file_and_removes_temp(tmp_path, monkeypatch) -> None:
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")

    def failing_replace(src, dst):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(io_mod.os, "replace", failing_replace)
    with pytest.raises(OSError, match="simulated"):
        atomic_write_text(target, "new")
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_json_converts_numpy_and_sorts(tmp_path: Path) -> None:
    target = tmp_path / "a.json"
    obj = {"b": np.float32(1.5), "a": np.arange(3), "c": (np.int64(2), np.bool_(True))}
    atomic_write_json(target, obj)
    text = target.read_text()
    assert json.loads(text) == {"a": [0, 1, 2], "b": 1.5, "c": [2, True]}
    assert text.index('"a"') < text.index('"b"') < text.index('"c"')
    assert '\n  "a"' in text  # indent=2
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "bad.json", {"x": object()})
    assert not (tmp_path / "bad.json").exists()
    assert no_temp_files(tmp_path)


def test_atomic_write_csv(tmp_path: Path) -> None:
    rows = [{"a": 1, "b": np.float64(0.5)}, {"a": 2, "c": "x,y"}]
    atomic_write_csv(tmp_path / "all.csv", rows, None)
    with open(tmp_path / "all.csv", newline="") as fh:
        got = list(csv.reader(fh))
    assert got == [["a", "b", "c"], ["1", "0.5", ""], ["2", "", "x,y"]]
    atomic_write_csv(tmp_path / "sel.csv", rows, ["c", "a"])
    assert (tmp_path / "sel.csv").read_text() == 'c,a\n,1\n"x,y",2\n'


def test_atomic_save_figure(tmp_path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.add_subplot().plot([0, 1], [1, 0])
    target = tmp_path / "fig.png"
    atomic_save_figure(fig, target, dpi=50)
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    atomic_save_figure(fig, tmp_path / "fig.pdf")
    assert (tmp_path / "fig.pdf").read_bytes()[:4] == b"%PDF"
    with pytest.raises(ValueError, match="unsupported format"):
        atomic_save_figure(fig, tmp_path / "fig.nope")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.pdf", "fig.png"]


def test_ensure_writable_dir_creates_parents(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "c"
    assert ensure_writable_dir(target) == target
    assert target.is_dir()
    assert list(target.iterdir()) == []  # probe file removed
    ensure_writable_dir(target)  # idempotent


def test_ensure_writable_dir_under_a_file_raises(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    target = afile / "sub"
    with pytest.raises(OutputDirError) as info:
        ensure_writable_dir(target)
    assert str(target) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_ensure_writable_dir_on_a_file_raises(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(OutputDirError, match="exists and is not a directory") as info:
        ensure_writable_dir(afile)
    assert str(afile) in str(info.value)


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root bypasses permissions"
)
def test_ensure_writable_dir_read_only_dir_raises(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputDirError, match="Permission denied") as info:
            ensure_writable_dir(ro)
        assert str(ro) in str(info.value)
    finally:
        ro.chmod(0o700)


# --------------------------------------------------------------------------- executors


def test_make_executor_names() -> None:
    with make_executor("serial") as ex:
        assert isinstance(ex, SerialExecutor)
        assert ex.n_workers == 1
    with make_executor("process", n_workers=3) as ex:
        assert isinstance(ex, ProcessExecutor)
        assert ex.n_workers == 3
    assert isinstance(make_executor(), ProcessExecutor)


def test_make_executor_unknown_name_lists_known() -> None:
    with pytest.raises(ValueError, match="nope") as info:
        make_executor("nope")
    for name in ("serial", "process", "ray"):
        assert name in str(info.value)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_make_executor_bad_n_workers(bad) -> None:
    with pytest.raises(ValueError, match="n_workers"):
        make_executor("process", n_workers=bad)


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_make_executor_ray_without_ray_mentions_extra() -> None:
    with pytest.raises(ImportError, match=r"\[distributed\]"):
        make_executor("ray")


def test_default_start_method_never_fork() -> None:
    assert executor_mod.default_start_method() in ("forkserver", "spawn")


@pytest.mark.parametrize("kind", ["serial", "process"])
def test_map_unordered_yields_every_index_once(kind, process_executor) -> None:
    ex: Executor = SerialExecutor() if kind == "serial" else process_executor
    got = dict(ex.map_unordered(plain_job, list(range(7))))
    assert got == {i: 10 * i for i in range(7)}
    assert list(ex.map_unordered(plain_job, [])) == []


def test_process_executor_wraps_worker_exception(process_executor, marker_dir) -> None:
    payloads = [{"x": x, "marker_dir": str(marker_dir), "fail": x == 2} for x in range(4)]
    with pytest.raises(JobError, match="job 2 failed: ValueError: boom on x=2") as info:
        list(process_executor.map_unordered(square_job, payloads))
    assert isinstance(info.value.__cause__, ValueError)
    assert info.value.index == 2
    # the pool is still usable afterwards
    assert dict(process_executor.map_unordered(plain_job, [1, 2])) == {0: 10, 1: 20}


def test_process_executor_runs_numba_in_workers(process_executor) -> None:
    got = dict(process_executor.map_unordered(numba_job, [10, 100]))
    assert got == {0: {"n": 10, "total": 45}, 1: {"n": 100, "total": 4950}}


# --------------------------------------------------------------------------- runner


def test_job_filename_is_safe_and_reversible() -> None:
    keys = [
        "filter=sherpa,agent=qlearning,seed=3",
        "a/b\\c d:e*f?g|h%i",
        "..",
        "ünï~",
    ]
    names = [job_filename(k) for k in keys]
    assert len(set(names)) == len(names)
    for key, name in zip(keys, names, strict=True):
        assert name.endswith(".json")
        assert not name.startswith(".")
        assert all(c.isascii() and (c.isalnum() or c in "=.,_-%") for c in name)
        assert key_from_filename(name) == key
    assert job_filename(keys[0]) == "filter=sherpa,agent=qlearning,seed=3.json"
    long_a, long_b = "k" * 300 + "a", "k" * 300 + "b"
    assert len(job_filename(long_a)) <= 205
    assert job_filename(long_a) != job_filename(long_b)
    with pytest.raises(ValueError):
        job_filename("")


def test_run_jobs_serial_and_process_agree(tmp_path, marker_dir, process_executor) -> None:
    jobs = make_jobs(marker_dir)
    serial = run_jobs(square_job, jobs, tmp_path / "serial", SerialExecutor(), progress=False)
    proc = run_jobs(square_job, jobs, tmp_path / "proc", process_executor, progress=False)
    expected = [expected_result(x) for x in range(len(jobs))]
    assert strip_pid(serial) == expected
    assert strip_pid(proc) == expected
    assert {r["pid"] for r in serial} == {os.getpid()}
    assert os.getpid() not in {r["pid"] for r in proc}
    assert markers(marker_dir) == sorted(list(range(6)) * 2)
    for job in jobs:
        stored = json.loads((tmp_path / "proc" / "jobs" / job_filename(job.key)).read_text())
        assert stored["key"] == job.key
    assert no_temp_files(tmp_path)


def test_run_jobs_resume_skips_finished(tmp_path, marker_dir, process_executor) -> None:
    jobs = make_jobs(marker_dir)
    first = run_jobs(square_job, jobs, tmp_path, process_executor, progress=False)
    again = run_jobs(raise_if_called, jobs, tmp_path, process_executor, progress=False)
    assert again == first
    again_serial = run_jobs(raise_if_called, jobs, tmp_path, SerialExecutor(), progress=False)
    assert again_serial == first
    assert markers(marker_dir) == list(range(6))


def test_run_jobs_recomputes_only_deleted_job(tmp_path, marker_dir, process_executor) -> None:
    jobs = make_jobs(marker_dir)
    first = run_jobs(square_job, jobs, tmp_path, process_executor, progress=False)
    (tmp_path / "jobs" / job_filename(jobs[3].key)).unlink()
    second = run_jobs(square_job, jobs, tmp_path, process_executor, progress=False)
    assert strip_pid(second) == strip_pid(first)
    assert markers(marker_dir) == sorted([*range(6), 3])


def test_run_jobs_recomputes_corrupt_or_mismatched_files(tmp_path, marker_dir) -> None:
    jobs = make_jobs(marker_dir)
    first = run_jobs(square_job, jobs, tmp_path, SerialExecutor(), progress=False)
    jobs_dir = tmp_path / "jobs"
    # truncated (partial) file, wrong key, and valid JSON without a result dict
    path1 = jobs_dir / job_filename(jobs[1].key)
    path1.write_text(path1.read_text()[:20])
    path2 = jobs_dir / job_filename(jobs[2].key)
    path2.write_text(json.dumps({"key": "something else", "result": {"x": 99}}))
    (jobs_dir / job_filename(jobs[4].key)).write_text("[1, 2]")
    second = run_jobs(square_job, jobs, tmp_path, SerialExecutor(), progress=False)
    assert strip_pid(second) == strip_pid(first)
    assert markers(marker_dir) == sorted([*range(6), 1, 2, 4])
    assert json.loads(path1.read_text())["key"] == jobs[1].key


@pytest.mark.parametrize("kind", ["serial", "process"])
def test_run_jobs_failing_job_raises_job_error(kind, tmp_path, marker_dir, process_executor):
    ex: Executor = SerialExecutor() if kind == "serial" else process_executor
    jobs = make_jobs(marker_dir, n=4, fail={2})
    # finish job 0 first so the failing job's index differs from its position in the todo list
    run_jobs(square_job, jobs[:1], tmp_path, ex, progress=False)
    with pytest.raises(JobError) as info:
        run_jobs(square_job, jobs, tmp_path, ex, progress=False)
    message = str(info.value)
    assert "job 2 " in message
    assert jobs[2].key in message
    assert "boom on x=2" in message
    assert info.value.index == 2
    assert info.value.key == jobs[2].key
    assert isinstance(info.value.__cause__, ValueError)
    assert not (tmp_path / "jobs" / job_filename(jobs[2].key)).exists()
    if kind == "serial":  # jobs finished before the failure are kept
        assert (tmp_path / "jobs" / job_filename(jobs[1].key)).exists()


def test_run_jobs_rejects_non_dict_result_and_duplicate_keys(tmp_path) -> None:
    with pytest.raises(JobError, match="expected a dict"):
        run_jobs(not_a_dict_job, [Job("a", 1)], tmp_path, SerialExecutor(), progress=False)
    with pytest.raises(ValueError, match="duplicate job key"):
        run_jobs(plain_job, [Job("a", 1), Job("a", 2)], tmp_path, SerialExecutor())


def test_run_jobs_unwritable_out_dir(tmp_path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(OutputDirError, match="afile"):
        run_jobs(plain_job, [Job("a", 1)], afile / "out", SerialExecutor(), progress=False)


def test_run_jobs_empty(tmp_path) -> None:
    assert run_jobs(plain_job, [], tmp_path, SerialExecutor(), progress=False) == []


def test_write_summary(tmp_path) -> None:
    rows = [{"agent": "q", "return": np.float64(1.25), "extra": 1}, {"agent": "s", "return": 2}]
    write_summary(tmp_path / "out", rows, ["agent", "return"])
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == [
        {"agent": "q", "extra": 1, "return": 1.25},
        {"agent": "s", "return": 2},
    ]
    assert (tmp_path / "out" / "summary.csv").read_text() == "agent,return\nq,1.25\ns,2\n"
    assert no_temp_files(tmp_path)


def test_markdown_table() -> None:
    rows = [
        {"name": "sherpa", "rate": 1 / 3, "n": 10},
        {"name": "a|b", "rate": np.float32(2.0), "n": None},
        {"name": "opti"},
    ]
    assert markdown_table(rows, ["name", "rate", "n"]) == (
        "| name | rate | n |\n"
        "| --- | --- | --- |\n"
        "| sherpa | 0.333 | 10 |\n"
        "| a\\|b | 2 |  |\n"
        "| opti |  |  |\n"
    )
    assert markdown_table(rows[:1], ["rate"], float_fmt="{:.1f}") == (
        "| rate |\n| --- |\n| 0.3 |\n"
    )
    with pytest.raises(ValueError):
        markdown_table(rows, [])
