"""The filter's time in a step after a model update: what a rebuild costs, counted.

After the run-time monitor detects a model violation it publishes an inflated model, and
the filter rebuilds what depends on the model (backups, kernels, certificates) while the
wrapper hands it the step's events. That time is ``info["safety"]["event_ms"]``, and the
step's whole filter time is ``filter_ms = decision_ms + event_ms`` (docs/guide.md). This
script runs ``Quadrotor2D-v0`` under a model fault (``delay``, ``gust``,
``parameter-drift`` from ``safe_explore.envs.faults``, with the reliability suite's
settings) with random rankings through ``SafetyFilterWrapper`` (monitor on), per filter
(``sherpa``, ``certified``), and reports per fault and filter: the model updates seen,
the worst ``filter_ms`` of a step that carried one, the median ``filter_ms`` of the other
steps, and the worst ``decision_ms``.

Target: none yet (issue 28 sets the rebuild budget, 100 ms per update on the quadrotor);
the table shows where it stands.

Usage::

    python benchmarks/bench_model_update.py [--json results/bench_model_update.json]
        [--quick] [--episodes N]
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
import logging  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from safe_explore.envs.faults import FAULTS  # noqa: E402
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv  # noqa: E402
from safe_explore.experiments.reliability import QUADROTOR_FAULTS  # noqa: E402
from safe_explore.filters import SafetyFilterWrapper, make_filter  # noqa: E402
from safe_explore.spec import INFO_MODEL_UPDATE  # noqa: E402

FAULT_NAMES = ("delay", "gust", "parameter-drift")
FILTERS = ("sherpa", "certified")
N_EPISODES = 6
row = make_row({})


def bench_fault(fault: str, name: str, episodes: int, seed: int = 2) -> dict[str, Any]:
    """One fault × filter run; the timing figures of the module docstring."""
    env_f = FAULTS[fault](Quadrotor2DEnv(max_steps=200), seed=seed,
                          **QUADROTOR_FAULTS.get(fault, {}))
    get_spec = getattr(env_f, "safety_spec", None) or env_f.unwrapped.safety_spec
    env = SafetyFilterWrapper(env_f, make_filter(name, get_spec(), seed=seed))
    rng = np.random.default_rng(seed)
    update: list[float] = []
    other: list[float] = []
    decision: list[float] = []
    for e in range(episodes):
        env.reset(seed=1_000 * seed + e)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(rng.permutation(9))
            done = term or trunc
            s = info["safety"]
            decision.append(s["decision_ms"])
            (update if INFO_MODEL_UPDATE in info else other).append(s["filter_ms"])
    return {"updates": len(update), "steps": len(other) + len(update),
            "update_filter_ms_max": float(max(update)) if update else 0.0,
            "other_filter_ms_median": float(np.median(other)) if other else 0.0,
            "decision_ms_max": float(max(decision)) if decision else 0.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="one fault, two episodes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    ap.add_argument("--episodes", type=int, default=N_EPISODES, help="episodes per run")
    args = ap.parse_args(argv)
    logging.getLogger("safe_explore.models.monitor").setLevel(logging.ERROR)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    faults = FAULT_NAMES[:1] if args.quick else FAULT_NAMES
    episodes = 2 if args.quick else args.episodes
    rows, details = [], {}
    for fault in faults:
        for name in FILTERS:
            r = bench_fault(fault, name, episodes)
            details[f"{fault}/{name}"] = r
            key = f"{fault}_{name}"
            rows += [row(f"{key}_updates", r["updates"], "model updates"),
                     row(f"{key}_update_step_filter_ms_max", r["update_filter_ms_max"], "ms"),
                     row(f"{key}_other_steps_filter_ms_median", r["other_filter_ms_median"],
                         "ms"),
                     row(f"{key}_decision_ms_max", r["decision_ms_max"], "ms")]
    print_table(rows)
    return finish("bench_model_update", rows, args, argv, started, (), details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
