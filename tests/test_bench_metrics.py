"""Smoke test of benchmarks/bench_metrics.py --quick (no timing is asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

METRIC_KEYS = ["graph_vertices", "graph_edges", "graph_build_s", "lookup_bytes_per_edge",
               "fatal_map_ms_median", "fatal_map_ms_p99", "incremental_mismatches",
               "peak_rss_bytes"] + [
    f"{k}_{m}" for k in ("operative", "proximity")
    for m in ("metric_bytes_per_edge", "bytes_per_edge", "scratch_s", "update_ms_median",
              "update_ms_p99", "update_ms_max", "decide_ms_median", "decide_ms_p99",
              "handle_info_ms_p99")]


def test_bench_metrics_quick_smoke(tmp_path):
    out = tmp_path / "bench_metrics.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_metrics.py"),
                           "--quick", "--json", str(out)], capture_output=True, text=True,
                          timeout=300)
    # without --check the script exits 0 even when (quick-size) targets are missed
    assert proc.returncode in (0, 1), proc.stderr
    data = json.loads(out.read_text())
    assert data["benchmark"] == "bench_metrics" and data["quick"] is True
    metrics = {m["metric"]: m for m in data["metrics"]}
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["incremental_mismatches"]["value"] == 0
    assert "metric" in proc.stdout
