"""Single-core benchmark of SHERPA's decision time on the planar quadrotor's figure-8 (issue 23
item 6; the ``quadrotor-constraints`` task: ``PlanarQuadrotor-v0``, continuous thrusts, the
task's SHERPA preset, the run-time monitor on as in the experiment).

A fixed seeded set of episodes: scenarios ``nominal`` and the vertices of the declared bounds
(``--vertices``: how many of the 16, in :func:`scenario_names` order; default 4), agents
``lqr`` (the figure-8 tracker) and ``random`` (uniform thrusts), reset seeds ``10000 *
seed`` for seeds 100, 101 (as ``constraints_job``; the filter seeded with ``seed``), up to
300 steps (6 s). One warm-up episode (nominal, LQR, seed 99, 20 steps; Numba loads its
cache) is not measured.

Per decision: wall ms (the filter's own ``decision_ms``) and CPU ms (``time.thread_time``
around ``decide``: what the decision costs on this thread, without the time the scheduler
gives other processes on a loaded machine). Rows: p50 / p99 of both, pooled and per
scenario group and agent, the p99 per mode (``approved``, ``reproposed``, ``backup``,
``stuck``), the share of decisions over 10 ms, fatal episodes and ``stuck`` steps (the
filter's figures, for context: unchanged by speed work, which keeps decisions bit for bit,
``tests/test_sherpa_speed_equal.py``).

Targets (issue 23 item 6): SHERPA decision p50 <= 1 ms and p99 <= 10 ms (wall, pooled).

Usage::

    python benchmarks/bench_sherpa_planar.py [--json results/bench_sherpa_planar.json]
        [--quick] [--vertices K] [--check]

``--quick``: 1 vertex, seed 100 only, 100 steps (smoke test). Exit 0 even when a target is
missed (``MISSED``), unless ``--check``.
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
import os  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv  # noqa: E402
from safe_explore.experiments import quadrotor_constraints as qc  # noqa: E402
from safe_explore.filters import SafetyFilterWrapper  # noqa: E402

AGENTS = ("lqr", "random")
SEEDS = (100, 101)
MAX_STEPS = 300
MODES = ("approved", "reproposed", "backup", "stuck")

TARGETS = {"decision_ms_p50": ("<=", 1.0), "decision_ms_p99": ("<=", 10.0)}
row = make_row(TARGETS)


def run_episode(scenario: str, agent_name: str, seed: int, max_steps: int
                ) -> dict[str, Any]:
    """One figure-8 episode under SHERPA (module docstring): per-decision wall and CPU ms
    and modes, fatal, steps."""
    cfg = qc.QuadrotorConstraintsConfig()
    env = PlanarQuadrotorEnv(max_steps=max_steps)
    spec = env.safety_spec()
    filt = qc.build_filter("sherpa", spec, cfg, seed)
    decide = filt.decide
    cpu: list[float] = []

    def timed(state: Any, proposal: Any) -> Any:
        t = time.thread_time_ns()
        out = decide(state, proposal)
        cpu.append((time.thread_time_ns() - t) / 1e6)
        return out

    filt.decide = timed  # type: ignore[method-assign]
    w = SafetyFilterWrapper(env, filt)
    agent = qc.make_agent(agent_name, spec, cfg)
    obs, info = w.reset(seed=10_000 * seed, options={"scenario": qc.scenario(scenario)})
    agent.reset(10_000 * seed)
    wall: list[float] = []
    modes: list[str] = []
    done = fatal = False
    while not done:
        obs, _, term, trunc, info = w.step(np.asarray(agent.act(obs, info), dtype=np.float32))
        done = term or trunc
        d = info["safety"]
        wall.append(float(d["decision_ms"]))
        modes.append(str(d["mode"]))
        fatal = fatal or bool(info["fatal"])
    return {"scenario": scenario, "agent": agent_name, "seed": seed, "steps": len(wall),
            "fatal": fatal, "wall_ms": wall, "cpu_ms": cpu, "modes": modes}


def _stats(eps: list[dict[str, Any]]) -> dict[str, Any]:
    w = np.concatenate([e["wall_ms"] for e in eps])
    c = np.concatenate([e["cpu_ms"] for e in eps])
    modes = np.concatenate([e["modes"] for e in eps])
    out: dict[str, Any] = {
        "decisions": int(w.size), "episodes": len(eps),
        "fatal_episodes": int(sum(e["fatal"] for e in eps)),
        "stuck": int((modes == "stuck").sum()),
        "decision_ms_p50": float(np.median(w)), "decision_ms_p99": float(np.percentile(w, 99)),
        "decision_ms_max": float(w.max()),
        "decision_cpu_ms_p50": float(np.median(c)),
        "decision_cpu_ms_p99": float(np.percentile(c, 99)),
        "share_over_10ms": float((w > 10.0).mean()),
    }
    for m in MODES:
        sel = modes == m
        out[f"{m}_decisions"] = int(sel.sum())
        if sel.any():
            out[f"{m}_cpu_ms_p99"] = float(np.percentile(c[sel], 99))
            out[f"{m}_ms_p99"] = float(np.percentile(w[sel], 99))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true",
                    help="1 vertex, seed 100, 100 steps (smoke test)")
    ap.add_argument("--vertices", type=int, default=4,
                    help="vertex scenarios measured (the first K of the 16; default 4)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    names = qc.scenario_names()
    k = 1 if args.quick else args.vertices
    if not 0 <= k <= len(names) - 1:
        ap.error(f"--vertices must lie in 0..{len(names) - 1}, got {k}")
    seeds = SEEDS[:1] if args.quick else SEEDS
    steps = 100 if args.quick else MAX_STEPS
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    load_before = os.getloadavg()
    run_episode("nominal", "lqr", 99, 20)  # warm-up, not measured
    scenarios = ("nominal", *names[1:1 + k])
    eps = [run_episode(s, a, seed, steps) for s in scenarios for a in AGENTS for seed in seeds]
    load_after = os.getloadavg()
    groups: dict[str, list[dict[str, Any]]] = {"all": eps}
    for a in AGENTS:
        groups[f"nominal_{a}"] = [e for e in eps if e["scenario"] == "nominal" and
                                  e["agent"] == a]
        if k:
            groups[f"vertices_{a}"] = [e for e in eps if e["scenario"] != "nominal" and
                                       e["agent"] == a]
    stats = {g: _stats(v) for g, v in groups.items() if v}
    tot: dict[str, Any] = stats["all"]
    rows = [row("decision_ms_p50", tot["decision_ms_p50"], "ms"),
            row("decision_ms_p99", tot["decision_ms_p99"], "ms"),
            row("decision_cpu_ms_p50", tot["decision_cpu_ms_p50"], "CPU ms"),
            row("decision_cpu_ms_p99", tot["decision_cpu_ms_p99"], "CPU ms"),
            row("decision_ms_max", tot["decision_ms_max"], "ms"),
            row("share_over_10ms", tot["share_over_10ms"], "of decisions"),
            row("decisions", tot["decisions"], "decisions")]
    for m in MODES:
        if f"{m}_cpu_ms_p99" in tot:
            rows.append(row(f"{m}_cpu_ms_p99", tot[f"{m}_cpu_ms_p99"],
                            f"CPU ms ({tot[f'{m}_decisions']} decisions)"))
    for g, s in stats.items():
        if g == "all":
            continue
        rows += [row(f"{g}_decision_ms_p50", s["decision_ms_p50"], "ms"),
                 row(f"{g}_decision_ms_p99", s["decision_ms_p99"], "ms"),
                 row(f"{g}_decision_cpu_ms_p99", s["decision_cpu_ms_p99"], "CPU ms")]
    rows += [row("fatal_episodes", tot["fatal_episodes"], f"of {tot['episodes']} episodes"),
             row("stuck", tot["stuck"], "steps")]
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} "
          f"(1 min); {len(eps)} episodes, scenarios {', '.join(scenarios)}")
    print_table(rows)
    details = {"stats": stats, "scenarios": list(scenarios), "seeds": list(seeds),
               "max_steps": steps, "load_average_before": list(load_before),
               "load_average_after": list(load_after),
               "episodes": [{k2: v for k2, v in e.items() if k2 not in ("wall_ms", "cpu_ms")}
                            | {"modes": {m: e["modes"].count(m) for m in MODES}}
                            for e in eps]}
    return finish("bench_sherpa_planar", rows, args, argv, started, (
        "platform", "python", "numpy", "numba", "cpu_count", "cpus_available",
        "load_average", "thread_env"), details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
