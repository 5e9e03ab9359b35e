"""The soak benchmark runs and writes its JSON (a short run; the 10,000-episode figures are in
docs/reliability.md)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # ~60 s: 30 filters built (certified ones included) on a loaded machine
def test_soak_benchmark_short_run(tmp_path):
    out = tmp_path / "soak.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_reliability.py"),
                           "--episodes", "30", "--max-steps", "10", "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    metrics = {m["metric"]: m for m in data["metrics"]}
    assert metrics["episodes"]["value"] == 30
    for f in ("sherpa", "optisherpa", "certified"):
        assert metrics[f"fatal transitions, {f}"]["met"] is True
    assert metrics["model violations detected"]["value"] == 0
    combos = data["details"]["per_combination"]
    assert len(combos) == 30 and all(c["episodes"] == 1 for c in combos)  # one each
    assert len(data["details"]["rss_samples_kib"]) >= 2
