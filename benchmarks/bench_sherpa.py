"""Single-core throughput and latency benchmarks of the bounding models and SHERPA.

Measures, on one core (numba, OpenMP and OpenBLAS limited to one thread):

1. bounding-model box-steps per second (batched ``step_arrays``), linear and interval model;
2. backup candidates (sequences of ``horizon`` steps) validated per second by
   ``BackupSearch.evaluate``;
3. SHERPA decision time (median, p99) in closed loop on the quadrotor with a random proposal,
   and the number of fatal transitions seen (expected 0).

Usage::

    python benchmarks/bench_sherpa.py [--json results/bench_sherpa.json] [--quick] [--check]

The script exits 0 even when a target is missed (``MISSED`` in the ``met`` column), unless
``--check`` is given, in which case it exits 1 on any missed target. See benchmarks/README.md.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import best_of, finish, make_row, pin_threads, print_table  # noqa: E402

pin_threads()  # one core: must happen before numpy (and numba) are imported

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs import (  # noqa: E402
    Quadrotor2DEnv,
    QuadrotorParams,
    quadrotor_interval_model,
    quadrotor_linear_model,
)
from safe_explore.filters import (  # noqa: E402
    OptiSherpa,
    OptiSherpaConfig,
    Sherpa,
    SherpaConfig,
)

# --- sizes (full run; --quick divides them by ~10) ------------------------------------------
N_LINEAR = 1_000_000
N_INTERVAL = 100_000
REPEATS = 5
EVAL_CALLS = 2_000  # evaluate() calls per repetition
N_EPISODES = 20  # closed-loop episodes, the first one is a warm-up (excluded)
N_CANDIDATES = 64
HORIZON = 20

# --- targets: (comparison, bound) ------------------------------------------------------------
TARGETS: dict[str, tuple[str, float]] = {
    "linear_box_steps_per_s": (">=", 1_000_000.0),
    "decision_ms_median": ("<=", 0.5),
    "decision_ms_p99": ("<=", 5.0),
    "optisherpa_decision_ms_median": ("<=", 2.0),
    "optisherpa_decision_ms_p99": ("<=", 10.0),
}
row = make_row(TARGETS)  # row(name, value, unit), checked against TARGETS
# the JSON's "machine" entry (see _common.MACHINE_FIELDS)
MACHINE_FIELDS = ("platform", "machine", "processor", "python", "python_implementation",
                  "numpy", "numba", "cpu_count", "cpus_available", "numba_threads",
                  "thread_env")


def random_boxes(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random boxes ``(n, 4)`` (lo <= hi) over the quadrotor's room and speed range."""
    rng = np.random.default_rng(seed)
    p = QuadrotorParams()
    centre_lo = np.array([0.0, 0.0, -p.speed_limit, -p.speed_limit])
    centre_hi = np.array([p.width, p.height, p.speed_limit, p.speed_limit])
    lo = rng.uniform(centre_lo, centre_hi, size=(n, 4))
    hi = lo + rng.uniform(0.0, 0.2, size=(n, 4))
    return np.ascontiguousarray(lo), np.ascontiguousarray(hi)


def bench_model(model: Any, n: int, repeats: int) -> dict[str, Any]:
    lo, hi = random_boxes(n)
    actions = np.random.default_rng(0).integers(0, 9, n).astype(np.int64)
    t0 = time.perf_counter()
    out_lo, out_hi = model.step_arrays(lo, hi, actions)  # warm-up (numba compile / caches)
    warmup_s = time.perf_counter() - t0
    assert out_lo.shape == (n, 4) and bool(np.all(out_lo <= out_hi))
    best = best_of(lambda: model.step_arrays(lo, hi, actions), repeats)
    return {"n_boxes": n, "repeats": repeats, "best_s": best, "warmup_s": warmup_s,
            "box_steps_per_s": n / best}


def make_filter(seed: int = 0, kind: str = "sherpa"
                ) -> tuple[Quadrotor2DEnv, Sherpa, np.ndarray, dict[str, Any]]:
    """SHERPA, or OptiSHERPA with 8 candidates (proposal + 6 neighbours + backup action),
    built from the quadrotor's spec and reset at the env's first state; also returns that
    state and the reset ``info`` (whose sensor reading the filter has been handed)."""
    env = Quadrotor2DEnv()
    spec = env.safety_spec()
    obs, info = env.reset(seed=seed)
    if kind == "optisherpa":
        f = OptiSherpa(spec, OptiSherpaConfig(n_candidates=N_CANDIDATES, horizon=HORIZON,
                                              n_neighbours=6), seed=0)
    else:
        f = Sherpa(spec, SherpaConfig(n_candidates=N_CANDIDATES, horizon=HORIZON), seed=0)
    f.reset(obs)
    f.handle_info(info)
    return env, f, obs, info


def bench_evaluate(calls: int, repeats: int) -> dict[str, Any]:
    _, f, obs, info = make_filter()
    f.knowledge.update(info["sensor_reading"])  # perceive R(obs), as decide() would
    f.visited.add(obs)
    cands = f.search.candidates(np.empty(0, np.int64))
    assert cands.shape == (N_CANDIDATES, HORIZON), cands.shape
    ev = f.search.evaluate(obs, obs, cands, stop_first=False)  # warm-up

    def run() -> None:
        for _ in range(calls):
            f.search.evaluate(obs, obs, cands, stop_first=False)

    best = best_of(run, repeats)
    per_batch = best / calls
    return {"n_candidates": int(cands.shape[0]), "horizon": int(cands.shape[1]),
            "calls_per_repeat": calls, "repeats": repeats, "best_s": best,
            "batch_ms": per_batch * 1e3, "candidates_per_s": cands.shape[0] / per_batch,
            "box_steps_per_s": cands.size / per_batch,
            "n_valid_in_batch": int((ev.length > 0).sum())}


def bench_decide(episodes: int, kind: str = "sherpa") -> dict[str, Any]:
    env, f, _, _ = make_filter(kind=kind)
    rng = np.random.default_rng(0)
    times: list[float] = []
    modes: Counter[str] = Counter()
    fatal = 0
    steps = 0
    goals = 0
    for ep in range(episodes):
        obs, info = env.reset(seed=ep)
        f.reset(obs)
        f.handle_info(info)  # the sensor reading at obs, consumed by the next decide()
        while True:
            act, rec = f.decide(obs, int(rng.integers(9)))
            obs, _r, term, trunc, info = env.step(act)
            f.handle_info(info)
            fatal += int(info["cost"] > 0)
            if ep > 0:  # episode 0 is the warm-up (numba compile)
                times.append(rec.decision_ms)
                modes[rec.mode] += 1
                steps += 1
            if term or trunc:
                goals += int(bool(info.get("goal_reached", False)))
                break
    t = np.asarray(times)
    return {"episodes": episodes, "warmup_episodes": 1, "measured_decisions": steps,
            "decision_ms_median": float(np.median(t)) if t.size else float("nan"),
            "decision_ms_p99": float(np.percentile(t, 99)) if t.size else float("nan"),
            "decision_ms_mean": float(t.mean()) if t.size else float("nan"),
            "decision_ms_max": float(t.max()) if t.size else float("nan"),
            "fatal_transitions": fatal, "goals_reached": goals, "modes": dict(modes)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="~10x smaller sizes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)

    div = 10 if args.quick else 1
    n_lin, n_int = N_LINEAR // div, N_INTERVAL // div
    calls, episodes = max(1, EVAL_CALLS // div), max(2, N_EPISODES // div)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()

    lin = bench_model(quadrotor_linear_model(QuadrotorParams()), n_lin, REPEATS)
    itv = bench_model(quadrotor_interval_model(QuadrotorParams()), n_int, REPEATS)
    ev = bench_evaluate(calls, REPEATS)
    dec = bench_decide(episodes)
    opt = bench_decide(episodes, "optisherpa")

    rows = [
        row("linear_box_steps_per_s", lin["box_steps_per_s"], "box-steps/s"),
        row("interval_box_steps_per_s", itv["box_steps_per_s"], "box-steps/s"),
        row("candidates_per_s", ev["candidates_per_s"], f"seqs/s (L={HORIZON})"),
        row("evaluate_batch_ms", ev["batch_ms"], f"ms/{N_CANDIDATES} cands"),
        row("decision_ms_median", dec["decision_ms_median"], "ms"),
        row("decision_ms_p99", dec["decision_ms_p99"], "ms"),
        row("fatal_transitions", dec["fatal_transitions"], "count"),
        row("optisherpa_decision_ms_median", opt["decision_ms_median"], "ms"),
        row("optisherpa_decision_ms_p99", opt["decision_ms_p99"], "ms"),
        row("optisherpa_fatal_transitions", opt["fatal_transitions"], "count"),
    ]
    print_table(rows)
    print(f"\n{dec['measured_decisions']} decisions over {episodes - 1} measured episodes "
          f"(+1 warm-up); modes: {dec['modes']}")
    for name, d in (("SHERPA", dec), ("OptiSHERPA", opt)):
        if d["fatal_transitions"]:
            print(f"WARNING: {name}: {d['fatal_transitions']} fatal transition(s) (expected 0)")
    return finish("bench_sherpa", rows, args, argv, started, MACHINE_FIELDS,
                  {"linear_model": lin, "interval_model": itv, "evaluate": ev,
                   "decide": dec, "decide_optisherpa": opt}, t_start=t_start)


if __name__ == "__main__":
    sys.exit(main())
