"""A killed run leaves no worker processes behind (process executor, real processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = r"""
import sys, time
sys.path.insert(0, {tests!r})
from safe_explore.experiments.engine.executor import ProcessExecutor
from _orphan_jobs import sleepy

ex = ProcessExecutor(n_workers=2)
for _ in ex.map_unordered(sleepy, [{out!r} + "/a", {out!r} + "/b"]):
    pass
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped) counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc and kill -9")
def test_workers_exit_when_the_run_is_killed(tmp_path):
    helper = tmp_path / "_orphan_jobs.py"
    helper.write_text("import os, time\n\ndef sleepy(path):\n"
                      "    open(path, 'w').write(str(os.getpid()))\n"
                      "    time.sleep(120)\n    return path\n")
    code = SCRIPT.format(tests=str(tmp_path), out=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 60
        pids: list[int] = []
        while time.time() < deadline and len(pids) < 2:
            pids = [int(p.read_text()) for p in (tmp_path / "a", tmp_path / "b")
                    if p.exists() and p.read_text()]
            time.sleep(0.2)
        assert len(pids) == 2, "the workers never started their jobs"
        assert all(_alive(p) for p in pids)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.2)
        assert not any(_alive(p) for p in pids), "workers outlived the killed run"
    finally:
        if proc.poll() is None:
            proc.kill()
