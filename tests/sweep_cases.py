"""A small, fast sweep shared by the interruption and executor-determinism tests.

``quadrotor-sherpa`` with the unfiltered agent and SHERPA, 3 seeds, 2 episodes of at most
60 steps: 6 jobs, a few seconds serially. Run through the real CLI (``python -m
safe_explore.cli``) so that a test can kill the process that runs it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

EXPERIMENT = "quadrotor-sherpa"
FILTERS = ("none", "sherpa")
SEEDS = (0, 1, 2)
EPISODES = 2
MAX_STEPS = 60
N_JOBS = len(FILTERS) * len(SEEDS)
#: result fields that measure time, not behaviour (excluded from the comparisons)
TIMING_PREFIXES = ("decision_ms",)


def cli_args(out: Path, executor: str, workers: int | None = None) -> list[str]:
    args = [sys.executable, "-m", "safe_explore.cli", "run", EXPERIMENT, "--out", str(out),
            "--filters", ",".join(FILTERS), "--episodes", str(EPISODES),
            "--seeds", ",".join(map(str, SEEDS)), "--max-steps", str(MAX_STEPS),
            "--executor", executor, "--no-progress"]
    if workers is not None:
        args += ["--workers", str(workers)]
    return args


def config_kwargs(executor: str, workers: int | None = None) -> dict[str, Any]:
    """The same sweep as :func:`cli_args`, as ``QuadrotorSherpaConfig`` keyword arguments."""
    return dict(filters=FILTERS, agents=("qlearning",), episodes=EPISODES, seeds=SEEDS,
                max_steps=MAX_STEPS, executor=executor, workers=workers)


_REFERENCE: dict[str, Path] = {}


def reference_run(tmp_path_factory) -> Path:
    """The uninterrupted serial run, computed once per test session (in this process)."""
    if "serial" not in _REFERENCE:
        from safe_explore.experiments.quadrotor_sherpa import (
            QuadrotorSherpaConfig,
            run_quadrotor_sherpa,
        )

        out = tmp_path_factory.mktemp("reference")
        run_quadrotor_sherpa(QuadrotorSherpaConfig(**config_kwargs("serial")), out,
                             progress=False)
        _REFERENCE["serial"] = out
    return _REFERENCE["serial"]


def _strip_timing(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip_timing(v) for k, v in obj.items()
                if not str(k).startswith(TIMING_PREFIXES)}
    if isinstance(obj, list):
        return [_strip_timing(v) for v in obj]
    return obj


def summary_numbers(out: Path) -> list[dict[str, Any]]:
    """``summary.json`` rows without the timing fields."""
    return _strip_timing(json.loads((Path(out) / "summary.json").read_text()))


def job_numbers(out: Path) -> dict[str, Any]:
    """Every stored job result (key -> result without timing fields)."""
    found: dict[str, Any] = {}
    for p in sorted((Path(out) / "jobs").glob("*.json")):
        data = json.loads(p.read_text())
        assert data["key"] not in found, f"job {data['key']!r} stored twice"
        found[data["key"]] = _strip_timing(data["result"])
    return found


def job_files(out: Path) -> dict[str, bytes]:
    d = Path(out) / "jobs"
    return {p.name: p.read_bytes() for p in sorted(d.glob("*.json"))} if d.is_dir() else {}


def run_cli(out: Path, executor: str, workers: int | None = None,
            timeout: float = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run(cli_args(out, executor, workers), capture_output=True, text=True,
                          timeout=timeout, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    env.setdefault("RAY_DISABLE_IMPORT_WARNING", "1")
    return env


def kill_midway(out: Path, executor: str, workers: int, at_least: int = 2,
                timeout: float = 240) -> int:
    """Start the sweep in its own session, ``kill -9`` its main process once ``at_least``
    job results are stored (and before all are), then kill whatever of its session is left
    (Ray's agents outlive their driver). Returns the number of results stored at the kill.
    """
    proc = subprocess.Popen(cli_args(out, executor, workers), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=_env())
    try:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if len(job_files(out)) >= at_least:
                break
            if proc.poll() is not None:
                raise AssertionError(f"the sweep ended before the kill: {proc.stderr.read()}")
            time.sleep(0.02)
        else:
            raise AssertionError("the sweep stored no results in time")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        time.sleep(1.0)  # process workers exit within 0.5 s of the parent's death
        return len(job_files(out))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the session we started, and only it
        except ProcessLookupError:
            pass
