"""Single-core benchmark of the planar quadrotor's validated enclosure (issue 23 item 2).

``PlanarQuadrotorModel.step_inputs`` (the Numba kernel, default backend; and the NumPy
reference ``step_inputs_numpy``, the "before") on ``N`` random state boxes
around the figure-8's constraint box under random input boxes, under point inputs and
``step_arrays`` on the action table (box-steps per second, best of ``REPEATS``); the mean
box width per component for point states under point inputs (the enclosure's own width:
the declared (m, I_yy, F) box plus the Taylor remainder and the margins); and one env
step (1 kHz RK4 physics, sensor reading), ms; SHERPA's and OptiSHERPA's decision times
p50/p99 (target 1 ms / 10 ms, issue 23 item 6), wall (the decision's own
``decision_ms``) and CPU (``time.thread_time`` around ``decide``: the better figure on a
loaded machine), stuck and fatal steps, and fatal steps in mode ``stuck``, on the figure-8
under random proposals (each filter with the spec's preset). The certified filter is
measured the same way when ``make_filter("certified", spec)`` builds on this spec; else
its row says ``not built: <reason>`` (today its default grid is refused:
docs/planar_quadrotor.md). ``certified-invariant`` (the hover law's checked invariant set,
docs/planar_quadrotor.md "A certified invariant set") is measured the same way, from the
env's own starts (the uncertified ones are ``stuck`` until the state enters the set), with
its episodes from a certified start and its constraint-violation steps; also the share of
the figure-8's start draws its certificate covers (``COVERAGE_DRAWS``, seed 0, by
``|θ|``) and, with ``--vertex-starts``, its record from the env's own starts at the 16
vertex scenarios (seeds 0-63, random proposals, 300 steps).

Usage::

    python benchmarks/bench_planar_quadrotor.py [--json results/bench_planar_quadrotor.json]
                                                [--quick] [--check] [--vertex-starts]

Exit 0 even when a target is missed (``MISSED``), unless ``--check``.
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
import os  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.planar_quadrotor import (  # noqa: E402
    PlanarQuadrotorEnv,
    PlanarQuadrotorParams,
    planar_quadrotor_model,
)

N_BOXES = 200_000
REPEATS = 5
ENV_STEPS = 600

FILTERS = ("sherpa", "optisherpa", "certified", "certified-invariant")
#: row-name prefix of each filter
KEYS = {name: name.replace("-", "_") for name in FILTERS}
FILTER_EPISODES = 4
FILTER_STEPS = 150

TARGETS = {"input_box_steps_per_s": (">=", 1e6),
           **{f"{KEYS[f]}_decision_ms_p50{k}": ("<=", 1.0) for f in FILTERS
              for k in ("", "_cpu")},
           **{f"{KEYS[f]}_decision_ms_p99{k}": ("<=", 10.0) for f in FILTERS
              for k in ("", "_cpu")}}
row = make_row(TARGETS)
NAMES = ("x", "x_dot", "z", "z_dot", "theta", "theta_dot")


def _boxes(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    c = rng.uniform([-2, -2, 0, -2, -0.2, -1], [2, 2, 2, 2, 0.2, 1], (n, 6))
    w = rng.uniform(0, 1, (n, 6)) * np.array([0.1, 0.1, 0.1, 0.1, 0.02, 0.2])
    ulo = rng.uniform(-1, 0.9, (n, 2))
    return c - w / 2, c + w / 2, ulo, ulo + 0.1, c


def bench_model(n: int, repeats: int) -> dict[str, Any]:
    """Box-steps per second under input boxes, point inputs and the action table."""
    p = PlanarQuadrotorParams()
    model = planar_quadrotor_model(p)
    lo, hi, ulo, uhi, c = _boxes(n)
    a = np.random.default_rng(1).integers(0, model.n_actions, n)
    model.step_inputs(lo[:10], hi[:10], ulo[:10], uhi[:10])  # warm-up
    t_box = best_of(lambda: model.step_inputs(lo, hi, ulo, uhi), repeats)
    t_pt = best_of(lambda: model.step_inputs(lo, hi, ulo, ulo), repeats)
    t_arr = best_of(lambda: model.step_arrays(lo, hi, a), repeats)
    t_np = best_of(lambda: model.step_inputs_numpy(lo, hi, ulo, uhi), repeats)
    plo, phi = model.step_inputs(c, c, ulo, ulo)
    width = (phi - plo).mean(axis=0)
    return {"n_boxes": n, "input_box_s": t_box, "point_input_s": t_pt, "table_s": t_arr,
            "input_box_steps_per_s": n / t_box, "point_input_steps_per_s": n / t_pt,
            "table_steps_per_s": n / t_arr, "numpy_input_box_s": t_np,
            "numpy_input_box_steps_per_s": n / t_np,
            "point_width": dict(zip(NAMES, width.tolist(), strict=True))}


def bench_env(steps: int) -> dict[str, Any]:
    """Mean wall time of one env step (figure-8, hover-ish random thrusts)."""
    env = PlanarQuadrotorEnv()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    times = []
    for _ in range(steps):
        a = env.params.actions[4] + rng.uniform(-0.01, 0.01, 2)
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        times.append(time.perf_counter() - t0)
        if term or trunc:
            env.reset(seed=len(times))
    return {"steps": steps, "step_ms_mean": 1e3 * float(np.mean(times)),
            "step_ms_p99": 1e3 * float(np.percentile(times, 99))}


def bench_filters(episodes: int, steps: int,
                  names: tuple[str, ...] = FILTERS) -> dict[str, Any]:
    """Decision times, wall (``info["safety"]["decision_ms"]``) and CPU (ms of
    ``time.thread_time`` around the filter's ``decide``), fatal steps, stuck steps and
    fatal steps in mode ``stuck`` of each filter of :data:`FILTERS` (its preset) on the
    figure-8 under uniform-random proposals, env and agent seeds ``0 .. episodes-1``,
    ``steps`` periods each. A filter that ``make_filter`` refuses on this spec gets
    ``{"built": False, "reason": ...}``. ``names``: the filters measured (a subset of
    :data:`FILTERS`)."""
    from safe_explore.agents.continuous import ContinuousRandomAgent
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    out: dict[str, Any] = {}
    for name in names:
        env = PlanarQuadrotorEnv(max_steps=steps)
        spec = env.safety_spec()
        try:
            filt = make_filter(name, spec, seed=0)
        except (ValueError, MemoryError) as err:  # SpecError is a ValueError
            out[name] = {"built": False, "reason": str(err).split("\n")[0]}
            continue
        cpu: list[float] = []
        decide = filt.decide

        def timed(state: Any, proposal: Any, decide: Any = decide, cpu: list = cpu) -> Any:
            t0 = time.thread_time()
            result = decide(state, proposal)
            cpu.append(1e3 * (time.thread_time() - t0))
            return result

        filt.decide = timed  # type: ignore[method-assign]
        wrapped = SafetyFilterWrapper(env, filt)
        ms: list[float] = []
        fatal = stuck = fatal_stuck = violations = certified_starts = 0
        assert spec.input_box is not None  # the continuous figure-8
        for seed in range(episodes):
            agent = ContinuousRandomAgent(spec.input_box, seed=seed)
            obs, _ = wrapped.reset(seed=seed)
            certified_starts += bool(getattr(filt, "certified_start", False))
            done = False
            while not done:
                obs, _, term, trunc, info = wrapped.step(agent.act(obs))
                ms.append(float(info["safety"]["decision_ms"]))
                in_stuck = info["safety"]["mode"] == "stuck"
                stuck += in_stuck
                fatal += bool(info["fatal"])
                fatal_stuck += bool(info["fatal"]) and in_stuck
                violations += bool(info.get("constraint_violation", False))
                done = term or trunc
        out[name] = {"built": True, "decisions": len(ms), "fatal": fatal, "stuck": stuck,
                     "fatal_in_stuck": fatal_stuck, "violations": violations,
                     "episodes": episodes, "certified_starts": certified_starts,
                     "decision_ms_p50": float(np.percentile(ms, 50)),
                     "decision_ms_p99": float(np.percentile(ms, 99)),
                     "decision_ms_p50_cpu": float(np.percentile(cpu, 50)),
                     "decision_ms_p99_cpu": float(np.percentile(cpu, 99))}
    return out


COVERAGE_DRAWS = 100_000


def bench_invariant_coverage(draws: int) -> dict[str, Any]:
    """Share of the figure-8's start draws (``init_lo .. init_hi``, rng seed 0) inside the
    ``certified-invariant`` filter's certified set, overall, by ``|θ|`` band and for
    ``z > 1.9``."""
    from safe_explore.filters import make_filter

    env = PlanarQuadrotorEnv()
    poly = make_filter("certified-invariant", env.safety_spec()).certificate()
    p = env.params
    s = np.random.default_rng(0).uniform(p.init_lo, p.init_hi, (draws, 6))
    _, ok = poly.hold_points(s, np.zeros_like(s), s[:, [0, 2]])
    th = np.abs(s[:, 4])
    out: dict[str, Any] = {"all": float(ok.mean()), "rows": poly.n_rows}
    for a, b in ((0.0, 0.05), (0.05, 0.1), (0.1, 0.15), (0.15, 0.2)):
        m = (th >= a) & (th < b)
        out[f"theta_{a:g}_{b:g}"] = float(ok[m].mean())
    out["z_above_1.9"] = float(ok[s[:, 2] > 1.9].mean())
    return out


def bench_invariant_vertex_starts(rounds: int = 4, steps: int = 300) -> dict[str, Any]:
    """``certified-invariant`` from the env's own starts at the 16 vertex scenarios,
    ``rounds`` times (reset and agent seeds ``0 .. 16 rounds - 1``), uniform-random
    proposals: certified starts, fatal episodes, stuck and violation steps, and how many
    uncertified episodes ended with the state in the certified set."""
    from safe_explore.agents.continuous import ContinuousRandomAgent
    from safe_explore.envs.planar_quadrotor import planar_quadrotor_vertex_scenarios
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    out = dict.fromkeys(("episodes", "certified_starts", "fatal", "stuck", "violations",
                         "steps", "uncertified_entered"), 0)
    for k, scn in enumerate(planar_quadrotor_vertex_scenarios() * rounds):
        env = PlanarQuadrotorEnv(max_steps=steps)
        filt = make_filter("certified-invariant", env.safety_spec(), seed=k)
        wrapped = SafetyFilterWrapper(env, filt)
        assert env.input_box is not None
        agent = ContinuousRandomAgent(env.input_box, seed=k)
        obs, _ = wrapped.reset(seed=k, options={"scenario": scn})
        cert = bool(getattr(filt, "certified_start", False))
        done = fatal = False
        while not done:
            obs, _, term, trunc, info = wrapped.step(agent.act(obs))
            out["stuck"] += info["safety"]["mode"] == "stuck"
            out["violations"] += bool(info.get("constraint_violation", False))
            out["steps"] += 1
            fatal = fatal or bool(info["fatal"])
            done = term or trunc
        out["episodes"] += 1
        out["certified_starts"] += cert
        out["fatal"] += fatal
        out["uncertified_entered"] += (not cert) and getattr(filt, "hold", None) is not None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="~10x smaller sizes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    ap.add_argument("--vertex-starts", action="store_true",
                    help="also run certified-invariant from the env's starts at the 16 "
                         "vertex scenarios (64 episodes of 300 steps)")
    ap.add_argument("--filters", default=",".join(FILTERS), metavar="NAMES",
                    help="comma-separated filters to time (default: all of "
                         f"{', '.join(FILTERS)})")
    args = ap.parse_args(argv)
    names = tuple(n for n in args.filters.split(",") if n)
    unknown = [n for n in names if n not in FILTERS]
    if unknown or not names:
        ap.error(f"--filters: unknown filter(s) {unknown}; choose from {', '.join(FILTERS)}")
    div = 10 if args.quick else 1
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    m = bench_model(N_BOXES // div, REPEATS)
    e = bench_env(max(60, ENV_STEPS // div))
    f = bench_filters(max(1, FILTER_EPISODES // (4 if args.quick else 1)),
                      FILTER_STEPS // (3 if args.quick else 1), names)
    rows = [row("input_box_steps_per_s", m["input_box_steps_per_s"], "box-steps/s"),
            row("point_input_steps_per_s", m["point_input_steps_per_s"], "box-steps/s"),
            row("table_steps_per_s", m["table_steps_per_s"], "box-steps/s"),
            row("numpy_input_box_steps_per_s", m["numpy_input_box_steps_per_s"],
                "box-steps/s")]
    rows += [row(f"point_width_{k}", v, "state units") for k, v in m["point_width"].items()]
    rows += [row("env_step_ms_mean", e["step_ms_mean"], "ms"),
             row("env_step_ms_p99", e["step_ms_p99"], "ms")]
    not_built = []
    for name, r in f.items():
        if not r["built"]:
            not_built.append(f"{name}: not built: {r['reason']}")
            continue
        key = KEYS[name]
        rows += [row(f"{key}_decision_ms_{q}{k}", r[f"decision_ms_{q}{k}"],
                     "ms CPU" if k else "ms wall")
                 for q in ("p50", "p99") for k in ("", "_cpu")]
        rows += [row(f"{key}_stuck_steps", r["stuck"], f"of {r['decisions']}"),
                 row(f"{key}_fatal_steps", r["fatal"], f"of {r['decisions']}"),
                 row(f"{key}_fatal_steps_in_stuck", r["fatal_in_stuck"],
                     f"of {r['fatal']} fatal"),
                 row(f"{key}_violation_steps", r["violations"], f"of {r['decisions']}")]
        if name == "certified-invariant":
            rows.append(row(f"{key}_certified_starts", r["certified_starts"],
                            f"of {r['episodes']} episodes"))
    cov = bench_invariant_coverage(COVERAGE_DRAWS // div)
    rows += [row(f"certified_invariant_starts_certified_{k}", v, "share of draws")
             for k, v in cov.items() if k != "rows"]
    vtx = bench_invariant_vertex_starts() if args.vertex_starts else None
    if vtx is not None:
        rows += [row(f"certified_invariant_vertex_starts_{k}", v, "count")
                 for k, v in vtx.items()]
    print_table(rows)
    for line in not_built:
        print(line)
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return finish("bench_planar_quadrotor", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "load_average"),
                  {"model": m, "env": e, "filters": f, "invariant_coverage": cov,
                   "invariant_vertex_starts": vtx}, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
