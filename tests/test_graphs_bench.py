"""Smoke test of benchmarks/bench_graphs.py --quick (no timing is asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_graphs_quick_smoke(tmp_path):
    out = tmp_path / "bench_graphs.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_graphs.py"),
                           "--quick", "--skip-hj", "--json", str(out)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    metrics = {m["metric"]: m for m in data["metrics"]}
    assert metrics["gen_identical"]["value"] == 1.0
    assert metrics["online_mismatches"]["value"] == 0
    assert metrics["anchor_violations"]["value"] == 0
    assert "metric" in proc.stdout and "skipped" in proc.stdout
