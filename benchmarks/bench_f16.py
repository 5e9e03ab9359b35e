"""Single-core throughput of the F16Altitude-v0 plants and of its bounding model.

Measures (numba, OpenMP and OpenBLAS limited to one thread):

1. ``linear_env_steps_per_s``: ``F16AltitudeEnv()`` (linear plant) stepped with uniformly
   random actions, resetting on termination (a random agent crashes every ~40 steps, so
   resets are included): target ≥ 50,000 steps/s;
2. ``linear_env_hold_steps_per_s``: the same with the hold action (no crash, no resets);
3. ``box_steps_per_s``: ``bounding_model.step_arrays`` on random boxes;
4. ``model_build_s``: building the sound interval enclosure (cache cleared);
5. ``jsbsim_env_steps_per_s`` / ``jsbsim_realtime_factor`` / ``jsbsim_reset_ms``: the
   JSBSim plant flown by the LQR tracker (skipped when ``jsbsim`` is not installed).

Usage::

    python benchmarks/bench_f16.py [--json results/bench_f16.json] [--quick] [--check]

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
import importlib.util  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.f16 import F16AltitudeEnv  # noqa: E402
from safe_explore.envs.f16_control import F16TrackingController  # noqa: E402
from safe_explore.envs.f16_model import F16Params, f16_linear_model  # noqa: E402

TARGETS: dict[str, tuple[str, float]] = {"linear_env_steps_per_s": (">=", 50_000.0)}
row = make_row(TARGETS)  # row(name, value, unit), checked against TARGETS
# the JSON's "machine" entry (see _common.MACHINE_FIELDS)
MACHINE_FIELDS = ("platform", "python", "numpy", "cpu_count", "jsbsim")


def bench_linear(n_steps: int, repeats: int) -> dict[str, Any]:
    env = F16AltitudeEnv()
    acts = np.random.default_rng(0).integers(0, env.action_space.n, n_steps).tolist()
    counts = {"resets": 0}

    def random_run() -> None:
        env.reset(seed=0)
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
                counts["resets"] += 1

    def hold_run() -> None:
        env.reset(seed=0)
        for _ in range(n_steps):
            _, _, term, trunc, _ = env.step(3)
            if term or trunc:
                env.reset()

    random_run()  # warm-up
    counts["resets"] = 0
    best = best_of(random_run, repeats)
    resets = counts["resets"] // repeats
    hold = best_of(hold_run, repeats)
    return {"n_steps": n_steps, "repeats": repeats, "best_s": best, "resets_per_run": resets,
            "steps_per_s": n_steps / best, "hold_best_s": hold, "hold_steps_per_s": n_steps / hold}


def bench_model(n_boxes: int, repeats: int) -> dict[str, Any]:
    f16_linear_model.cache_clear()
    t0 = time.perf_counter()
    model = f16_linear_model(F16Params())
    build = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    lo = rng.uniform([-900, -5, -50, -10, -10, -20, -1500], [900, 15, 50, 10, 10, 20, 1500],
                     size=(n_boxes, 7))
    hi = lo + rng.uniform(0, 1, size=(n_boxes, 7)) * np.array([20, 0.5, 2, 0.5, 1, 0.5, 20])
    a = rng.integers(0, model.n_actions, n_boxes)
    model.step_arrays(lo[:10], hi[:10], a[:10])  # numba compile
    best = best_of(lambda: model.step_arrays(lo, hi, a), repeats)
    return {"n_boxes": n_boxes, "best_s": best, "box_steps_per_s": n_boxes / best,
            "model_build_s": build}


def bench_jsbsim(n_steps: int) -> dict[str, Any] | None:
    if importlib.util.find_spec("jsbsim") is None:
        return None
    try:
        env = F16AltitudeEnv(plant="jsbsim")
    except ImportError:
        return None
    ctrl = F16TrackingController(env.params)
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    resets = [reset_s]
    done = 0
    t_step = 0.0
    while done < n_steps:
        acts_t0 = time.perf_counter()
        obs, _, term, trunc, _ = env.step(ctrl.action(obs))
        t_step += time.perf_counter() - acts_t0
        done += 1
        if term or trunc:
            t0 = time.perf_counter()
            obs, _ = env.reset(seed=done)
            resets.append(time.perf_counter() - t0)
    rate = done / t_step
    return {"n_steps": done, "step_s_total": t_step, "steps_per_s": rate,
            "realtime_factor": rate * env.params.dt, "reset_ms_median":
            float(np.median(resets) * 1e3), "violations": env.monitor.n_violations,
            "frames_per_step": env._jsb.n_frames}


def bench_filters(episodes: int) -> dict[str, Any]:
    """SHERPA, OptiSHERPA and certified-invariant decision time on the linear plant
    (random rankings).

    Settings: the F-16 presets (``safe_explore.envs.f16.F16_FILTER_PRESETS``, carried by
    ``env.safety_spec()``); OptiSHERPA evaluates 8 candidates (proposal, 6 neighbours,
    backup action) × 64 backups × horizon 20. The filter is driven standalone: ``reset`` and
    ``handle_info`` after each env reset, ``decide`` then ``handle_info`` per step (the
    sensor reading reaches it through ``info``). Episode 0 is a warm-up (Numba
    compilation) and is not timed.
    """
    from safe_explore.filters import make_filter

    out: dict[str, Any] = {}
    from safe_explore.filters.certified.certified_invariant import _CACHE
    from safe_explore.filters.certified.invariant_check import check_invariant_polytope

    for name in ("sherpa", "optisherpa", "certified-invariant"):
        env = F16AltitudeEnv()
        _CACHE.clear()
        t0 = time.perf_counter()
        f = make_filter(name, env.safety_spec(), seed=0)
        build_s = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        times, fatal = [], 0
        for ep in range(episodes + 1):
            obs, info = env.reset(seed=ep)
            f.reset(obs)
            f.handle_info(info)
            done = False
            while not done:
                a, rec = f.decide(obs, rng.permutation(env.action_space.n))
                obs, _, term, trunc, info = env.step(a)
                f.handle_info(info)
                fatal += int(info["cost"] > 0)
                if ep:
                    times.append(rec.decision_ms)
                done = term or trunc
        t = np.asarray(times)
        out[name] = {"episodes": episodes, "decisions": int(t.size), "fatal_transitions": fatal,
                     "decision_ms_median": float(np.median(t)),
                     "decision_ms_p99": float(np.percentile(t, 99)), "build_s": build_s}
        if name == "certified-invariant":
            t0 = time.perf_counter()
            ok = check_invariant_polytope(f.certificate(), env.bounding_model).ok
            out[name].update(check_s=time.perf_counter() - t0, check_ok=ok,
                             rows=f.certificate().n_rows, stuck=f.n_stuck)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="~10x smaller sizes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    div = 10 if args.quick else 1
    started = _dt.datetime.now(_dt.UTC)
    lin = bench_linear(200_000 // div, 3)
    mod = bench_model(1_000_000 // div, 3)
    jsb = bench_jsbsim(6_000 // div)
    filt = bench_filters(1 if args.quick else 5)
    rows = [row("linear_env_steps_per_s", lin["steps_per_s"], "steps/s (random, w/ resets)"),
            row("linear_env_hold_steps_per_s", lin["hold_steps_per_s"], "steps/s (no resets)"),
            row("box_steps_per_s", mod["box_steps_per_s"], "box-steps/s"),
            row("model_build_s", mod["model_build_s"], "s"),
            row("sherpa_decision_ms_median", filt["sherpa"]["decision_ms_median"], "ms"),
            row("sherpa_decision_ms_p99", filt["sherpa"]["decision_ms_p99"], "ms"),
            row("optisherpa_decision_ms_median", filt["optisherpa"]["decision_ms_median"], "ms"),
            row("optisherpa_decision_ms_p99", filt["optisherpa"]["decision_ms_p99"], "ms")]
    ci = filt["certified-invariant"]
    rows += [row("certified_invariant_decision_ms_median", ci["decision_ms_median"], "ms"),
             row("certified_invariant_decision_ms_p99", ci["decision_ms_p99"], "ms"),
             row("certified_invariant_build_s", ci["build_s"], "s (synthesis + check)"),
             row("certified_invariant_check_s", ci["check_s"], "s")]
    if jsb is not None:
        rows += [row("jsbsim_env_steps_per_s", jsb["steps_per_s"], "steps/s (LQR)"),
                 row("jsbsim_realtime_factor", jsb["realtime_factor"], "x real time"),
                 row("jsbsim_reset_ms", jsb["reset_ms_median"], "ms")]
    print_table(rows)
    if jsb is None:
        print("\njsbsim not installed: JSBSim plant not measured (pip install "
              "safe-explore[jsbsim])")
    return finish("bench_f16", rows, args, argv, started, MACHINE_FIELDS,
                  {"linear": lin, "model": mod, "jsbsim": jsb, "filters": filt})


if __name__ == "__main__":
    sys.exit(main())
