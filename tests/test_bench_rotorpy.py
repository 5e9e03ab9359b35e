"""Smoke test of benchmarks/bench_rotorpy.py --quick (no timing is asserted): the
identification and replay rows run without rotorpy; the live rows run with it, or are
skipped with the reason."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_rotorpy_quick_smoke(tmp_path):
    out = tmp_path / "bench_rotorpy.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_rotorpy.py"),
                           "--quick", "--json", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["benchmark"] == "bench_rotorpy" and data["quick"] is True
    metrics = {m["metric"]: m for m in data["metrics"]}
    for key in ("identify_s_per_1e5", "identify_cpu_s_per_1e5", "replay_decision_ms_p50",
                "replay_decision_ms_p99", "replay_decision_cpu_ms_p50",
                "replay_decision_cpu_ms_p99", "replay_identical"):
        assert key in metrics, key
    assert metrics["identify_s_per_1e5"]["value"] > 0
    assert data["details"]["identification"]["n_transitions"] == 10_000
    # the replayed SHERPA decisions repeat the recorded ones bit for bit
    assert metrics["replay_identical"]["value"] == 1 and metrics["replay_identical"]["met"]
    assert data["details"]["replay"]["decisions"] == 120
    assert "replay_decision_ms_p50" in proc.stdout
    if importlib.util.find_spec("rotorpy") is None:
        assert "pip install 'safe-explore[rotorpy]'" in data["details"]["live"]["skipped"]
        assert "sherpa_decision_ms_p50" not in metrics
    else:
        for key in ("none_steps_per_s", "sherpa_steps_per_s", "sherpa_decision_ms_p50",
                    "optisherpa_continuous_decision_cpu_ms_p99"):
            assert key in metrics, key
        assert metrics["sherpa_fatal_episodes"]["value"] == 0
        assert metrics["sherpa_stuck"]["value"] == 0
