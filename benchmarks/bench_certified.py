"""Single-core benchmark of the certified filter on the quadrotor (docs/methods.md §10).

Measures, on one core (numba, OpenMP and OpenBLAS limited to one thread), with the
``Quadrotor2D-v0`` preset (70 × 50 × 20 × 20 cells, kernel radii 2–12):

1. build: hypergraph generation, translation template and kernels (s), and their bytes;
2. closed loop, after a warm-up episode: decision time (median, p99) with a random ranking,
   a single random action and the adversarial agent; growth of the certified set after a
   map change (median, p99, max); fatal transitions and ``stuck`` steps (expected 0);
3. certificate: materialisation and independent check of an episode's certified set (s).

Usage::

    python benchmarks/bench_certified.py [--json results/bench_certified.json] [--quick]
                                         [--check]

Exits 0 even when a target is missed (``MISSED`` in the ``met`` column), unless ``--check``
is given (then 1 on any missed target). Targets: decision median ≤ 1 ms, p99 ≤ 10 ms;
growth p99 ≤ 20 ms.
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

from safe_explore.agents import RandomAgent, adversarial_agent_for  # noqa: E402
from safe_explore.envs import Quadrotor2DEnv  # noqa: E402
from safe_explore.filters import SafetyFilterWrapper, make_filter  # noqa: E402
from safe_explore.filters.certified import certified as certified_mod  # noqa: E402
from safe_explore.filters.certified.certificate import check_certificate  # noqa: E402

TARGETS = {
    "decide_ms_median": ("<=", 1.0),
    "decide_ms_p99": ("<=", 10.0),
    "grow_ms_p99": ("<=", 20.0),
    "fatal_transitions": ("<=", 0),
    "stuck_steps": ("<=", 0),
}
row = make_row(TARGETS)


def closed_loop(env, filt, agent, episodes: int, seed0: int, single: bool) -> dict[str, Any]:
    w = SafetyFilterWrapper(env, filt)
    times: list[float] = []
    fatal = stuck = steps = 0
    for e in range(episodes):
        obs, _ = w.reset(seed=seed0 + e)
        filt.n_stuck = 0
        done = False
        while not done:
            r = agent.rank_actions(obs)
            obs, _, term, trunc, info = w.step(r[:1] if single else r)
            times.append(info["safety"]["decision_ms"])
            steps += 1
            done = term or trunc
        agent.end_episode()
        fatal += int(info["fatal"])
        stuck += filt.n_stuck
    return {"times": times, "fatal": fatal, "stuck": stuck, "steps": steps}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results JSON here")
    ap.add_argument("--quick", action="store_true", help="fewer episodes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 on a missed target")
    args = ap.parse_args(argv)
    started = _dt.datetime.now()
    t_start = time.perf_counter()
    episodes = 3 if args.quick else 20
    env = Quadrotor2DEnv(max_steps=100 if args.quick else 300)
    spec = env.safety_spec()
    certified_mod._KERNEL_MEMO.clear()
    t0 = time.perf_counter()
    filt = make_filter("certified", spec)
    build_s = time.perf_counter() - t0
    ks = filt.kernels
    kernel_bytes = int(sum(a.nbytes for a in (ks.starts, ks.offs, ks.acts, ks.frees))
                       + sum(k.alive.nbytes + k.action.nbytes for k in ks.kernels))
    # warm-up (JIT compilation or cache load), not measured
    closed_loop(env, filt, RandomAgent(9, seed=99), 1, 900, single=False)
    filt.grow_ms.clear()
    runs = {
        "ranking": closed_loop(env, filt, RandomAgent(9, seed=1), episodes, 1000, False),
        "single": closed_loop(env, filt, RandomAgent(9, seed=2), episodes, 2000, True),
        "adversarial": closed_loop(env, filt, adversarial_agent_for(env, seed=3), episodes,
                                   3000, False),
    }
    grow = np.asarray(filt.grow_ms)
    t0 = time.perf_counter()
    cert = filt.certificate()
    mat_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    rep = check_certificate(cert, env.bounding_model)
    check_s = time.perf_counter() - t0
    all_t = np.concatenate([np.asarray(r["times"]) for r in runs.values()])
    rows = [
        row("graph_vertices", filt.grid.n_cells, "cells"),
        row("build_s", build_s, "s"),
        row("kernel_bytes", kernel_bytes, "B"),
        row("kernel_cells", sum(k.n_alive for k in ks.kernels), "cells"),
        row("decide_ms_median", float(np.median(all_t)), "ms"),
        row("decide_ms_p99", float(np.percentile(all_t, 99)), "ms"),
    ]
    for name, r in runs.items():
        t = np.asarray(r["times"])
        rows += [row(f"decide_ms_median_{name}", float(np.median(t)), "ms"),
                 row(f"decide_ms_p99_{name}", float(np.percentile(t, 99)), "ms")]
    rows += [
        row("grow_events", int(grow.size), "events"),
        row("grow_ms_median", float(np.median(grow)), "ms"),
        row("grow_ms_p99", float(np.percentile(grow, 99)), "ms"),
        row("grow_ms_max", float(grow.max()), "ms"),
        row("steps", sum(r["steps"] for r in runs.values()), "steps"),
        row("fatal_transitions", sum(r["fatal"] for r in runs.values()), "episodes"),
        row("stuck_steps", sum(r["stuck"] for r in runs.values()), "steps"),
        row("certificate_cells", cert.n_cells, "cells"),
        row("certificate_materialise_s", mat_s, "s"),
        row("certificate_check_s", check_s, "s"),
        row("certificate_ok", int(rep.ok), "bool"),
    ]
    print_table(rows)
    details = {"episodes_per_run": episodes, "max_steps": env.max_steps,
               "radii": list(filt.config.radii), "grid_shape": list(filt.grid.shape)}
    return finish("bench_certified", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                   "thread_env"), details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
