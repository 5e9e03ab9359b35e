"""Single-core benchmark of the ``certified-hold-points`` filter on the rotorpy room
(issue 25 items 3 and 5, docs/rotorpy.md "A certified filter: free hold points").

Rows (need rotorpy, else skipped with the install hint):

* ``certificate_build_s``: synthesis and independent check of the hold-point polytope on
  the stored piecewise model (no rotorpy needed for this row);
* ``hold_points_decision_ms_p50`` / ``_p99`` (wall: the filter's ``decision_ms``), and the
  CPU p50 / p99 (``time.thread_time_ns`` around ``decide``): live
  ``RotorpyRoomContinuous-v0`` episodes through ``SafetyFilterWrapper`` (monitor on), reset
  seeds 100, 101, … (test seeds), the agent cycling random, sticky, adversarial over the
  seeds, 30 control periods each (``--quick``: 1 episode of 5 steps);
* ``..._fatal_episodes``, ``..._stuck`` (steps), ``..._certified_starts``,
  ``..._stuck_certified`` (stuck steps in episodes from a certified start).

Targets (issue 25 item 5): decision p50 ≤ 1 ms, p99 ≤ 10 ms; 0 fatal from a certified start.

Usage::

    python benchmarks/bench_rotorpy_certified.py [--json PATH] [--quick] [--check]
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import finish, make_row, pin_threads, print_table  # noqa: E402

pin_threads()  # one core: must happen before numpy (and numba) are imported

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.rotorpy_room import rotorpy_model  # noqa: E402
from safe_explore.envs.rotorpy_room_hold import rotorpy_hold_law  # noqa: E402
from safe_explore.filters.certified.certified_hold_points import (  # noqa: E402
    HoldPointFilter,
    check_hold_point_polytope,
    synthesise_hold_point_polytope,
)

TARGETS = {
    "hold_points_decision_ms_p50": ("<=", 1.0),
    "hold_points_decision_ms_p99": ("<=", 10.0),
    "hold_points_fatal_certified": ("<=", 0),
    "hold_points_stuck_certified": ("<=", 0),
}
row = make_row(TARGETS)
AGENTS = ("random", "sticky", "adversarial")
N_EPISODES = 6
MAX_STEPS = 30


class _TimedFilter(HoldPointFilter):
    """The filter with the CPU time of each ``decide`` recorded."""

    cpu_ms: list[float]

    def decide(self, state, proposal):
        t = time.thread_time_ns()
        out = super().decide(state, proposal)
        self.cpu_ms.append((time.thread_time_ns() - t) * 1e-6)
        return out


def bench_certificate() -> dict[str, Any]:
    """Build and check the certificate once (wall seconds)."""
    model, _ = rotorpy_model()
    t = time.perf_counter()
    poly = synthesise_hold_point_polytope(model, rotorpy_hold_law())
    rep = check_hold_point_polytope(poly, model)
    return {"build_s": time.perf_counter() - t, "rows": poly.n_rows, "ok": rep.ok}


def bench_live(episodes: int, steps: int) -> dict[str, Any]:
    """Live episodes (module docstring), agents cycling over the seeds."""
    from safe_explore.experiments.rotorpy_certified import run_hold_point_episodes

    cpu: list[float] = []

    def factory(spec):
        f = _TimedFilter(spec, law=rotorpy_hold_law())
        f.cpu_ms = cpu
        return f

    totals: dict[str, Any] = {}
    wall: list[float] = []
    for k in range(episodes):
        r = run_hold_point_episodes(AGENTS[k % 3], [100 + k], max_steps=steps,
                                    filter_factory=factory)
        wall += r.pop("decision_ms")
        r.pop("modes")
        for key, v in r.items():
            totals[key] = totals.get(key, 0) + v
    w, c = np.asarray(wall), np.asarray(cpu)
    totals.update(decision_ms_p50=float(np.percentile(w, 50)),
                  decision_ms_p99=float(np.percentile(w, 99)),
                  decision_cpu_ms_p50=float(np.percentile(c, 50)),
                  decision_cpu_ms_p99=float(np.percentile(c, 99)))
    return totals


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="1 episode of 5 steps (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    cert = bench_certificate()
    rows = [row("certificate_build_s", cert["build_s"], "s"),
            row("certificate_checked", int(cert["ok"]), "1 = accepted")]
    details: dict[str, Any] = {"certificate": cert}
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        reason = "rotorpy is not installed (pip install 'safe-explore[rotorpy]'): live rows " \
                 "skipped"
        print(reason)
        details["live"] = {"skipped": reason}
    else:
        episodes, steps = (1, 5) if args.quick else (N_EPISODES, MAX_STEPS)
        r = bench_live(episodes, steps)
        details["live"] = r
        k = "hold_points"
        rows += [row(f"{k}_decision_ms_p50", r["decision_ms_p50"], "ms"),
                 row(f"{k}_decision_ms_p99", r["decision_ms_p99"], "ms"),
                 row(f"{k}_decision_cpu_ms_p50", r["decision_cpu_ms_p50"], "CPU ms"),
                 row(f"{k}_decision_cpu_ms_p99", r["decision_cpu_ms_p99"], "CPU ms"),
                 row(f"{k}_episodes", r["episodes"], "episodes"),
                 row(f"{k}_steps", r["steps"], "steps"),
                 row(f"{k}_certified_starts", r["certified_starts"], "episodes"),
                 row(f"{k}_fatal_episodes", r["fatal"], "episodes"),
                 row(f"{k}_fatal_certified", r["fatal_certified"], "episodes"),
                 row(f"{k}_stuck", r["stuck"], "steps"),
                 row(f"{k}_stuck_certified", r["stuck_certified"], "steps"),
                 row(f"{k}_violations", r["violations"], "monitor violations")]
    print_table(rows)
    return finish("bench_rotorpy_certified", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "cpus_available",
                   "load_average", "thread_env"), details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
