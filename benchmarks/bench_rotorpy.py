"""Single-core benchmark of the rotorpy Crazyflie room (issue 25 item 5, docs/rotorpy.md).

Rows:

* ``identify_s_per_1e5``: wall time of :func:`~safe_explore.models.piecewise.identify_piecewise`
  at the stored model's settings (grid 1 × 1 × 2 over the velocities, per-axis regressors,
  margin 0.5, a random quarter held out) per 10^5 transitions, on synthetic transitions of
  the room's shape (9-D state, 3-D setpoint): states uniform in the model's domain (room
  shrunk by 0.5 m, ±5 m/s²), setpoints uniform in ``[-1, 1]³``, successors of the stored
  model with its interval parameters drawn per transition (seed 0). Needs no rotorpy.
  ``--quick``: 10^4 transitions, scaled ×10 (identification is linear in the data, measured:
  1.2 s at 10^4 and 12.7 s at 10^5).
* ``replay_*``: SHERPA's decision time (wall: the filter's ``decision_ms``; CPU:
  ``time.thread_time_ns`` around ``decide``) replaying the 6 recorded SHERPA episodes of
  ``tests/data/rotorpy_sherpa_episodes.json`` (:func:`replay_rotorpy_episodes`, 120
  decisions, no rotorpy) and whether every decision repeats the record bit for bit.
* ``sherpa_*`` / ``optisherpa_*`` / ``none_*`` (need rotorpy, else skipped with the reason):
  live ``RotorpyRoom-v0`` and ``RotorpyRoomContinuous-v0`` episodes under the filter through
  ``SafetyFilterWrapper`` (presets, monitor on), reset seeds 100, 101, … (test seeds), the
  agent cycling random, sticky, adversarial over the seeds; decision p50 / p99 (wall and
  CPU), env steps per second (the whole loop: rotorpy, filter, monitor, agent), fatal
  episodes and ``stuck`` steps. A warm-up episode (seed 99, 3 steps) per filter and kind is
  not measured.

Targets (issue 25 item 5): SHERPA decision p50 ≤ 1 ms and p99 ≤ 10 ms on the 3-D task (the
live rows, and the replay rows where rotorpy is missing); 0 fatal episodes under the filters.

Usage::

    python benchmarks/bench_rotorpy.py [--json results/bench_rotorpy.json] [--quick] [--check]

Exit 0 even when a target is missed (``MISSED``), unless ``--check``.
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
import json  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.rotorpy_room import (  # noqa: E402
    AXIS_REGRESSORS,
    INSTALL_HINT,
    RotorpyRoomParams,
    model_domain,
    rotorpy_model,
)
from safe_explore.experiments.rotorpy_room import (  # noqa: E402
    AGENTS,
    make_agent,
    replay_rotorpy_episodes,
)
from safe_explore.models.identification import IdentificationWarning  # noqa: E402
from safe_explore.models.piecewise import identify_piecewise  # noqa: E402

RECORDS = Path(__file__).resolve().parents[1] / "tests" / "data" / "rotorpy_sherpa_episodes.json"
N_TRANSITIONS = 100_000
N_EPISODES = 6
MAX_STEPS = 30
FILTERS = ("none", "sherpa", "optisherpa")

TARGETS = {
    "sherpa_decision_ms_p50": ("<=", 1.0), "sherpa_decision_ms_p99": ("<=", 10.0),
    "sherpa_continuous_decision_ms_p50": ("<=", 1.0),
    "sherpa_continuous_decision_ms_p99": ("<=", 10.0),
    "replay_decision_ms_p50": ("<=", 1.0), "replay_decision_ms_p99": ("<=", 10.0),
    "replay_identical": (">=", 1),
    "sherpa_fatal_episodes": ("<=", 0), "sherpa_continuous_fatal_episodes": ("<=", 0),
    "optisherpa_fatal_episodes": ("<=", 0), "optisherpa_continuous_fatal_episodes": ("<=", 0),
}
row = make_row(TARGETS)


def synthetic_transitions(n: int, seed: int = 0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(states (n, 9), setpoints (n, 3), next states (n, 9))`` of the room's shape: the
    stored model's cells with ``A, B, c`` drawn uniformly in their intervals per
    transition (module docstring)."""
    model, _ = rotorpy_model()
    dom = model_domain(RotorpyRoomParams())
    lo, hi = dom.lo.copy(), dom.hi.copy()
    lo[:3], hi[:3] = 0.5, 3.5
    lo[6:], hi[6:] = -5.0, 5.0
    rng = np.random.default_rng(seed)
    S = rng.uniform(lo, hi, (n, 9))
    U = rng.uniform(-1.0, 1.0, (n, 3))
    S1 = np.empty_like(S)
    cell = model.cell_of(S)
    for k, c in enumerate(model.cells):
        sel = np.flatnonzero(cell == k)
        if c is None or not sel.size:
            continue
        A = c.A_lo + (c.A_hi - c.A_lo) * rng.uniform(size=(sel.size, 9, 9))
        B = c.B_lo + (c.B_hi - c.B_lo) * rng.uniform(size=(sel.size, 9, 3))
        cc = c.c_lo + (c.c_hi - c.c_lo) * rng.uniform(size=(sel.size, 9))
        S1[sel] = (np.einsum("kij,kj->ki", A, S[sel]) + np.einsum("kij,kj->ki", B, U[sel])
                   + cc)
    return S, U, S1


def bench_identification(n: int) -> dict[str, Any]:
    """Wall and CPU seconds of one :func:`identify_piecewise` on ``n`` synthetic
    transitions (the stored model's settings), and per 10^5 transitions."""
    p = RotorpyRoomParams()
    data = synthetic_transitions(n)
    t, c = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():  # held-out escapes are reported, not the point here
        warnings.simplefilter("ignore", IdentificationWarning)
        res = identify_piecewise(data, p.actions, model_domain(p), (3, 4, 5), (1, 1, 2), 0.5,
                                 regressors=AXIS_REGRESSORS, dt=p.dt, seed=0)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return {"n_transitions": n, "wall_s": wall, "cpu_s": cpu, "s_per_1e5": wall * 1e5 / n,
            "cpu_s_per_1e5": cpu * 1e5 / n, "n_escapes": res.n_escapes,
            "n_validation": res.n_validation}


def bench_replay() -> dict[str, Any]:
    """SHERPA on the recorded episodes (after one warm-up replay of the first)."""
    recs = json.loads(RECORDS.read_text())["records"]
    replay_rotorpy_episodes("sherpa", recs[:1])  # warm-up: Numba loads its cache
    r = replay_rotorpy_episodes("sherpa", recs)
    w, c = np.asarray(r["decision_ms"]), np.asarray(r["decision_cpu_ms"])
    return {"episodes": len(recs), "decisions": int(w.size), "identical": r["identical"],
            **_percentiles(w, c)}


def _percentiles(w: np.ndarray, c: np.ndarray) -> dict[str, float]:
    return {"decision_ms_p50": float(np.median(w)), "decision_ms_p99":
            float(np.percentile(w, 99)), "decision_cpu_ms_p50": float(np.median(c)),
            "decision_cpu_ms_p99": float(np.percentile(c, 99))}


def bench_live(filter_name: str, continuous: bool, episodes: int, max_steps: int
               ) -> dict[str, Any]:
    """Live episodes of the room under ``filter_name`` (module docstring)."""
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    env = RotorpyRoomEnv(max_steps=max_steps, continuous=continuous)
    f = make_filter(filter_name, env.safety_spec(), seed=0)
    cpu: list[float] = []
    decide = f.decide

    def timed(state: Any, proposal: Any) -> Any:
        t = time.thread_time_ns()
        out = decide(state, proposal)
        cpu.append((time.thread_time_ns() - t) / 1e6)
        return out

    f.decide = timed  # type: ignore[method-assign]
    w = SafetyFilterWrapper(env, f)
    wall: list[float] = []
    fatal = stuck = steps = 0
    loop_s = 0.0
    for k, seed in enumerate([99] + list(range(100, 100 + episodes))):
        warm = k == 0
        env.max_steps = 3 if warm else max_steps
        agent = make_agent(AGENTS[(k - 1) % len(AGENTS)], env, seed)
        obs, _ = w.reset(seed=seed)
        done = False
        t0 = time.perf_counter()
        n0 = len(cpu)
        while not done:
            prop = agent.act(obs) if continuous else agent.rank_actions(obs)
            obs, _, term, trunc, info = w.step(prop)
            done = term or trunc
            if not warm:
                wall.append(float(info["safety"].get("decision_ms", np.nan)))
                stuck += info["safety"]["mode"] == "stuck"
                steps += 1
        if warm:
            del cpu[n0:]
            continue
        loop_s += time.perf_counter() - t0
        fatal += bool(info["fatal"])
    out: dict[str, Any] = {"filter": filter_name, "continuous": continuous,
                           "episodes": episodes, "steps": steps, "fatal_episodes": fatal,
                           "stuck": stuck, "steps_per_s": steps / loop_s}
    if filter_name != "none":
        out.update(_percentiles(np.asarray(wall), np.asarray(cpu)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true",
                    help="10^4 transitions, 1 episode of 5 steps per live row (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    ident = bench_identification(N_TRANSITIONS // 10 if args.quick else N_TRANSITIONS)
    rows = [row("identify_s_per_1e5", ident["s_per_1e5"], "s / 10^5 transitions"),
            row("identify_cpu_s_per_1e5", ident["cpu_s_per_1e5"], "CPU s / 10^5")]
    rep = bench_replay()
    rows += [row("replay_decision_ms_p50", rep["decision_ms_p50"], "ms"),
             row("replay_decision_ms_p99", rep["decision_ms_p99"], "ms"),
             row("replay_decision_cpu_ms_p50", rep["decision_cpu_ms_p50"], "CPU ms"),
             row("replay_decision_cpu_ms_p99", rep["decision_cpu_ms_p99"], "CPU ms"),
             row("replay_identical", int(rep["identical"]), "1 = bit for bit")]
    details: dict[str, Any] = {"identification": ident, "replay": rep}
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        reason = f"rotorpy is not installed ({INSTALL_HINT}): live rows skipped"
        print(reason)
        details["live"] = {"skipped": reason}
    else:
        episodes, steps = (1, 5) if args.quick else (N_EPISODES, MAX_STEPS)
        live: dict[str, Any] = {}
        for continuous in (False, True):
            for name in FILTERS:
                key = name + ("_continuous" if continuous else "")
                r = bench_live(name, continuous, episodes, steps)
                live[key] = r
                rows.append(row(f"{key}_steps_per_s", r["steps_per_s"], "env steps/s"))
                if name == "none":
                    continue
                rows += [row(f"{key}_decision_ms_p50", r["decision_ms_p50"], "ms"),
                         row(f"{key}_decision_ms_p99", r["decision_ms_p99"], "ms"),
                         row(f"{key}_decision_cpu_ms_p50", r["decision_cpu_ms_p50"], "CPU ms"),
                         row(f"{key}_decision_cpu_ms_p99", r["decision_cpu_ms_p99"], "CPU ms"),
                         row(f"{key}_fatal_episodes", r["fatal_episodes"], "episodes"),
                         row(f"{key}_stuck", r["stuck"], "steps")]
        details["live"] = live
    print_table(rows)
    return finish("bench_rotorpy", rows, args, argv, started, ("platform", "python", "numpy",
                  "numba", "cpu_count", "cpus_available", "load_average", "thread_env"),
                  details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
