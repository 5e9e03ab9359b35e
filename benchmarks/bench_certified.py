"""Single-core benchmark of the certified filter on the quadrotor (docs/methods.md §10).

Measures, on one core (numba, OpenMP and OpenBLAS limited to one thread), with the
``Quadrotor2D-v0`` preset (70 × 50 × 20 × 20 cells, kernel radii 2–12):

1. build: hypergraph generation, translation template and kernels (s), and their bytes;
2. closed loop, after a warm-up episode: decision time (median, p99) with a random ranking,
   a single random action and the adversarial agent; growth of the certified set after a
   map change (median, p99, max); fatal transitions and ``stuck`` steps (expected 0);
3. certificate: materialisation and independent check of an episode's certified set (s);
4. with ``--kernels`` (or only that, ``--only-kernels``): the kernel set built **in memory**
   vs **in blocks** (``build_kernel_set(..., blocks=n)``, blocks generated per solve) vs in
   blocks through a **chunk store** on disk (``store=DIR``), each in a fresh process: build
   time (s), peak RSS above the process's RSS before the build (MB, ``VmHWM`` after
   ``clear_refs``) and the process's peak RSS, and whether the blocked arrays equal the
   in-memory ones (SHA-256 of every template and kernel array). Cases: the preset
   (``quadrotor``, 70 × 50 × 20 × 20, separable: its template needs no graph), the preset
   model on velocity cells of 0.05 m/s (``quadrotor-fine``, 70 × 50 × 40 × 40, 5.6e6
   cells) and an :class:`InflatedModel` of it (``inflated-fine``: a generic model, whose
   whole graph the in-memory build generates) on that grid; ``--quick`` runs the first.

Usage::

    python benchmarks/bench_certified.py [--json results/bench_certified.json] [--quick]
                                         [--check] [--kernels | --only-kernels]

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
import hashlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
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


#: kernel-build cases: name -> (velocity cell factor, inflated, blocks)
KERNEL_CASES = {"quadrotor": (1, False, 16), "quadrotor-fine": (2, False, 64),
                "inflated-fine": (2, True, 64)}
KERNEL_MODES = ("memory", "blocked", "store")


def _status_bytes(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"{key} not in /proc/self/status")


def kernel_child(case: str, mode: str) -> int:
    """One kernel build in this (fresh) process; prints a JSON line: build_s, peak_mb (peak
    RSS above the RSS before the build), peak_rss_mb, sha256 of the arrays, cells."""
    from safe_explore.filters.certified.rebuild import build_kernel_set
    from safe_explore.geometry.grid import Grid
    from safe_explore.models.inflated import InflatedModel

    factor, inflated, blocks = KERNEL_CASES[case]
    spec = Quadrotor2DEnv().safety_spec()
    cfg = certified_mod.CertifiedConfig(**spec.preset("certified"))
    g0 = certified_mod.certified_grid(spec, cfg)
    h = g0.cell_size.copy()
    h[2:] /= factor
    grid = Grid(g0.origin, h, tuple(int(n) * (factor if k >= 2 else 1)
                                    for k, n in enumerate(g0.shape)))
    model = spec.model
    if inflated:
        model = InflatedModel(model, np.full(4, 1e-3), np.full(4, 1e-3))
    small = Grid(g0.origin, g0.cell_size, (8, 8, 6, 6))  # load the compiled code first
    for m in (spec.model, InflatedModel(spec.model, np.full(4, 1e-3), np.full(4, 1e-3))):
        build_kernel_set(m, small, spec.perceived_dims, (2,))
        build_kernel_set(m, small, spec.perceived_dims, (2,), blocks=2)
    with tempfile.TemporaryDirectory() as tmp:
        kw: dict[str, Any] = {} if mode == "memory" else {"blocks": blocks}
        if mode == "store":
            kw["store"] = tmp
        rss0 = _status_bytes("VmRSS")
        with open("/proc/self/clear_refs", "w") as fh:  # resets VmHWM to the current RSS
            fh.write("5")
        t0 = time.perf_counter()
        template, kernels = build_kernel_set(model, grid, spec.perceived_dims, cfg.radii, **kw)
        build_s = time.perf_counter() - t0
        peak = _status_bytes("VmHWM")
    sha = hashlib.sha256()
    for a in (template.lo, template.hi, template.usable, template.bad_position):
        sha.update(np.ascontiguousarray(a).tobytes())
    for k in kernels:
        for a in (k.alive, k.action, k.offsets_start, k.offsets, k.offset_action):
            sha.update(str((a.dtype.str, a.shape)).encode())
            sha.update(np.ascontiguousarray(a).tobytes())
    print(json.dumps({"case": case, "mode": mode, "grid": list(grid.shape), "blocks": blocks,
                      "build_s": build_s, "peak_mb": (peak - rss0) / 1e6,
                      "peak_rss_mb": peak / 1e6, "sha256": sha.hexdigest(),
                      "cells": int(sum(k.n_alive for k in kernels))}))
    return 0


def kernel_rows(cases: list[str]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The in-memory vs blocked kernel builds of ``cases``, each mode in a fresh process."""
    rows, runs = [], []
    for case in cases:
        got = {}
        for mode in KERNEL_MODES:
            proc = subprocess.run([sys.executable, __file__, "--kernel-child", case, mode],
                                  capture_output=True, text=True, check=False,
                                  env=dict(os.environ))
            if proc.returncode != 0:
                raise RuntimeError(f"kernel build {case}/{mode} failed:\n{proc.stderr}")
            got[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
            runs.append(got[mode])
        ref = got["memory"]
        for mode in KERNEL_MODES:
            r = got[mode]
            rows += [row(f"kernels_{case}_{mode}_build_s", r["build_s"], "s"),
                     row(f"kernels_{case}_{mode}_peak_mb", r["peak_mb"], "MB"),
                     row(f"kernels_{case}_{mode}_peak_rss_mb", r["peak_rss_mb"], "MB")]
            if mode != "memory":
                rows.append(row(f"kernels_{case}_{mode}_equal",
                                int(r["sha256"] == ref["sha256"]), "bool"))
    return rows, runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results JSON here")
    ap.add_argument("--quick", action="store_true", help="fewer episodes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 on a missed target")
    ap.add_argument("--kernels", action="store_true",
                    help="also compare kernel builds in memory and in blocks")
    ap.add_argument("--only-kernels", action="store_true",
                    help="only the kernel-build comparison (no closed loop)")
    ap.add_argument("--kernel-child", nargs=2, metavar=("CASE", "MODE"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.kernel_child:
        return kernel_child(*args.kernel_child)
    started = _dt.datetime.now()
    t_start = time.perf_counter()
    if args.kernels or args.only_kernels:
        cases = ["quadrotor"] if args.quick else list(KERNEL_CASES)
        krows, kruns = kernel_rows(cases)
        if args.only_kernels:
            print_table(krows)
            return finish("bench_certified", krows, args, argv, started,
                          ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                           "thread_env"), {"kernel_builds": kruns}, t_start)
    else:
        krows, kruns = [], []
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
    rows += krows
    print_table(rows)
    details = {"episodes_per_run": episodes, "max_steps": env.max_steps,
               "radii": list(filt.config.radii), "grid_shape": list(filt.grid.shape),
               "kernel_builds": kruns}
    return finish("bench_certified", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                   "thread_env"), details, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
