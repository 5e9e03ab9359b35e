import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_example_runs(capsys, monkeypatch):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import sherpa_quadrotor
    finally:
        sys.path.pop(0)
    modes = []

    class CountingSherpa(sherpa_quadrotor.Sherpa):  # records every decision's mode
        def decide(self, state, proposal):
            action, decision = super().decide(state, proposal)
            modes.append(decision.mode)
            return action, decision

    monkeypatch.setattr(sherpa_quadrotor, "Sherpa", CountingSherpa)
    sherpa_quadrotor.main(episodes=1)
    out = capsys.readouterr().out
    print(f"{out.strip()}; {modes.count('stuck')} stuck of {len(modes)} decisions")
    assert "episode 0:" in out and "0 crashes" in out
    # SHERPA is only guaranteed safe while not stuck; measured 0 stuck steps for this seed
    assert modes and modes.count("stuck") == 0, f"{modes.count('stuck')} stuck decisions"


def test_benchmark_quick_smoke(tmp_path):
    """The benchmark script runs and writes its JSON (no timing is asserted here)."""
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_sherpa.py"),
                           "--quick", "--json", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data
    assert "median" in proc.stdout or "decision" in proc.stdout


def test_vst_maze_example_runs(capsys):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import vst_maze
    finally:
        sys.path.pop(0)
    vst_maze.main(episodes=2)
    out = capsys.readouterr().out
    assert "VST: 256 beliefs trained offline" in out
    assert "episode 1:" in out and "0 crashes so far" in out.splitlines()[-1]
