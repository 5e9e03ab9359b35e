"""Smoke test of benchmarks/bench_certified.py --quick (no timing is asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

METRIC_KEYS = ["graph_vertices", "build_s", "kernel_bytes", "kernel_cells", "decide_ms_median",
               "decide_ms_p99", "grow_events", "grow_ms_median", "grow_ms_p99", "grow_ms_max",
               "fatal_transitions", "stuck_steps", "certificate_cells",
               "certificate_materialise_s", "certificate_check_s", "certificate_ok"]


def test_bench_certified_quick_smoke(tmp_path):
    out = tmp_path / "bench_certified.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_certified.py"),
                           "--quick", "--json", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["benchmark"] == "bench_certified" and data["quick"] is True
    metrics = {m["metric"]: m for m in data["metrics"]}
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["fatal_transitions"]["value"] == 0
    assert metrics["stuck_steps"]["value"] == 0
    assert metrics["certificate_ok"]["value"] == 1
    assert "decide_ms_median" in proc.stdout
