"""Benchmarks of the graph safety metrics and the graph-metric filter, on one core.

Quadrotor task (``Quadrotor2DEnv().safety_spec()``): the hypergraph of ``spec.model`` over a
grid of the room (6 m x 4 m) x the speed limits (+-2 m/s), envelope = every cell.

1. graph build time (accelerated generation) and memory: bytes of the look-up matrices
   ``lo``/``hi``/``out`` plus the bytes each metric object keeps (tracemalloc, retained after
   construction), divided by ``V*A`` hyperedges;
2. per metric (``operative``, ``proximity``): from-scratch time (the module's
   ``*_from_scratch`` functions, against the fatal set of the last event), cold (the call
   builds the graph's reverse index: what a user pays, the figure the target is judged on)
   and with the index reused (``index=``: it depends on the graph only, so one build serves
   every envelope, fatal set and episode; its build time is reported on its own), and the
   incremental ``metric.update`` time after one perception event: the env's sensor reading
   along random-agent trajectories over random layouts, merged into a knowledge map and
   mapped with ``fatal_vertices`` (readings that add no fatal map cell are not events);
   the last event of each layout (up to 5) is checked against from scratch. Update times
   are wall times (the targets) and, next to them, the thread's CPU time (less sensitive to
   other processes on a shared machine);
3. ``GraphMetricFilter.decide`` time in closed loop (reset / handle_info / decide / step)
   with a random agent;
4. the F-16 task's graph on its state projection: build time, bytes per hyperedge, each
   metric from scratch and the filter's decision time at the ``graph-metrics`` settings
   (rows ``f16_*``, no targets).

Usage::

    python benchmarks/bench_metrics.py [--json results/bench_metrics.json] [--quick] [--check]

``--quick`` uses a ~10^4-vertex grid and fewer events/decisions. The script exits 0 even
when a target is missed (``MISSED``), unless ``--check``.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import best_of, finish, make_row, pin_threads, print_table  # noqa: E402

pin_threads()  # one core: must happen before numpy and numba are imported

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import gc  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.quadrotor2d import Quadrotor2DEnv  # noqa: E402
from safe_explore.filters.shields.graph_metric import GraphMetricConfig, GraphMetricFilter  # noqa: E402
from safe_explore.geometry.grid import Grid  # noqa: E402
from safe_explore.graphs.hypergraph import GraphSettings, generate_hypergraph  # noqa: E402
from safe_explore.graphs.metrics import (  # noqa: E402
    METRIC_KINDS,
    fatal_vertices,
    graph_metric,
    operative_from_scratch,
    proximity_from_scratch,
)
from safe_explore.graphs.pruning import build_reverse_index  # noqa: E402
from safe_explore.perception.knowledge_map import FATAL, KnowledgeMap  # noqa: E402

TARGETS: dict[str, tuple[str, float]] = {
    "graph_vertices": (">=", 1e6),
    "operative_update_ms_p99": ("<=", 10.0),
    "proximity_update_ms_p99": ("<=", 10.0),
    "operative_scratch_s": ("<=", 1.0),
    "proximity_scratch_s": ("<=", 1.0),
    "operative_bytes_per_edge": ("<=", 16.0),
    "proximity_bytes_per_edge": ("<=", 16.0),
    "operative_decide_ms_median": ("<=", 0.2),
    "operative_decide_ms_p99": ("<=", 2.0),
    "proximity_decide_ms_median": ("<=", 0.2),
    "proximity_decide_ms_p99": ("<=", 2.0),
    "incremental_mismatches": ("<=", 0.0),
}
row = make_row(TARGETS)
MACHINE_FIELDS = ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                  "numba_threads")
SCRATCH = {"operative": operative_from_scratch, "proximity": proximity_from_scratch}
#: (nx, nz, n_vx, n_vz) of the graph grid
GRID_FULL = (60, 40, 21, 21)  # 1,058,400 vertices
GRID_QUICK = (12, 8, 10, 10)  # 9,600 vertices


def room_grid(shape: tuple[int, int, int, int], width: float, height: float,
              vmax: float) -> Grid:
    nx, nz, nvx, nvz = shape
    return Grid(np.array([0.0, 0.0, -vmax, -vmax]),
                np.array([width / nx, height / nz, 2 * vmax / nvx, 2 * vmax / nvz]), shape)


def _ms_stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=float)
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def _rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # Linux: KiB


# --- perception events --------------------------------------------------------------------
def collect_events(env: Quadrotor2DEnv, graph, n_events: int, seed: int) -> list[dict]:
    """Cumulative fatal masks after each reading that adds fatal map cells, along random-
    agent trajectories (a fresh random layout per episode, at most 10 events each)."""
    rng = np.random.default_rng(seed)
    kmap = KnowledgeMap(env.map_grid)
    dims = env.perceived_dims
    events: list[dict] = []
    episode = 0
    while len(events) < n_events:
        _, info = env.reset(seed=int(rng.integers(2**31)))
        kmap.reset()
        n_fatal, n_here, done, t = 0, 0, False, 0
        while not done and n_here < 10 and len(events) < n_events:
            kmap.update(info["sensor_reading"])
            nf = int(np.count_nonzero(kmap.status == FATAL))
            if nf != n_fatal:
                n_fatal = nf
                t0 = time.perf_counter()
                mask = fatal_vertices(graph, kmap, dims)
                map_ms = (time.perf_counter() - t0) * 1e3
                events.append({"episode": episode, "t": t, "mask": mask, "map_ms": map_ms,
                               "fatal_cells": nf, "fatal_vertices": int(mask.sum())})
                n_here += 1
            _, _, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
            done = term or trunc
            t += 1
        episode += 1
    for i, e in enumerate(events):  # last event of its episode
        e["last"] = i + 1 == len(events) or events[i + 1]["episode"] != e["episode"]
    return events


def bench_metric(kind: str, graph, envelope, events: list[dict], lut_bytes: int,
                 quick: bool) -> dict[str, Any]:
    e = graph.n_edges
    warm = graph_metric(graph, envelope, kind)  # warm-up (numba): construction and update
    warm.update(events[0]["mask"])
    del warm
    gc.collect()
    tracemalloc.start()
    m = graph_metric(graph, envelope, kind)
    kept, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    t0 = time.perf_counter()
    m2 = graph_metric(graph, envelope, kind)
    build_s = time.perf_counter() - t0
    del m2
    gc.collect()
    upd_ms, cpu_ms, changed, checks, mismatches = [], [], [], 0, 0
    prev_ep = None
    for ev in events:
        if ev["episode"] != prev_ep:
            m.reset()
            prev_ep = ev["episode"]
        gc.disable()
        t0, c0 = time.perf_counter(), time.thread_time()
        n = m.update(ev["mask"])
        upd_ms.append((time.perf_counter() - t0) * 1e3)
        cpu_ms.append((time.thread_time() - c0) * 1e3)
        gc.enable()
        changed.append(int(n))
        if ev["last"] and checks < 5:
            ref = SCRATCH[kind](graph, envelope, m.fatal)
            mismatches += int(np.count_nonzero(ref != m.values))
            checks += 1
    last_fatal = m.fatal.copy()
    scratch_s = best_of(lambda: SCRATCH[kind](graph, envelope, last_fatal), 3 if quick else 2)
    index = m.index
    reused_s = best_of(lambda: SCRATCH[kind](graph, envelope, last_fatal, index=index),
                       3 if quick else 2)
    return {"metric_kept_bytes": int(kept), "metric_construct_peak_bytes": int(peak),
            "metric_bytes_per_edge": kept / e, "bytes_per_edge": (lut_bytes + kept) / e,
            "construct_s": build_s, "scratch_s": scratch_s, "scratch_reused_index_s": reused_s,
            "update_ms": _ms_stats(upd_ms), "update_cpu_ms": _ms_stats(cpu_ms),
            "changed_median": float(np.median(changed)), "changed_max": int(max(changed)),
            "checks": checks, "mismatches": mismatches}


def bench_filter(kind: str, spec, graph, n_decisions: int, seed: int) -> dict[str, Any]:
    env = Quadrotor2DEnv()
    filt = GraphMetricFilter(spec, graph, None, GraphMetricConfig(metric=kind))
    rng = np.random.default_rng(seed)
    dec_ms, info_ms, modes = [], [], {}
    gc.disable()
    try:
        while len(dec_ms) < n_decisions:
            obs, info = env.reset(seed=int(rng.integers(2**31)))
            filt.reset(obs)
            done = False
            while not done and len(dec_ms) < n_decisions:
                t0 = time.perf_counter()
                filt.handle_info(info)
                t1 = time.perf_counter()
                action, dec = filt.decide(obs, int(rng.integers(env.action_space.n)))
                t2 = time.perf_counter()
                info_ms.append((t1 - t0) * 1e3)
                dec_ms.append((t2 - t1) * 1e3)
                modes[dec.mode] = modes.get(dec.mode, 0) + 1
                obs, _, term, trunc, info = env.step(action)
                done = term or trunc
    finally:
        gc.enable()
    return {"decide_ms": _ms_stats(dec_ms), "handle_info_ms": _ms_stats(info_ms),
            "modes": modes, "n_stuck": filt.n_stuck, "n_below": filt.n_below}


#: cells of the F-16 projected graph (dh, dalpha, dtheta, q, delevator) with --quick
F16_GRID_QUICK = (8, 8, 6, 6, 6)


def bench_f16(quick: bool, n_decisions: int, seed: int) -> dict[str, Any]:
    """The F-16 task's graph on its state projection (``F16AltitudeEnv.graph_projection``):
    build time and size, each metric from scratch, and the metric filter's decision time
    in closed loop with a random agent, at the ``graph-metrics`` experiment's settings
    (state image, 15-step horizon, threshold 2)."""
    from safe_explore.envs.f16 import F16AltitudeEnv
    from safe_explore.experiments.graph_metrics import GRAPH_FILTER_DEFAULTS

    env = F16AltitudeEnv(plant="linear", max_steps=300)
    spec = env.safety_spec()
    proj = env.graph_projection(**({"shape": F16_GRID_QUICK} if quick else {}))
    settings = GraphSettings(method="accelerated")
    gen_s = best_of(lambda: generate_hypergraph(proj.model, proj.grid, settings), 3)
    graph = generate_hypergraph(proj.model, proj.grid, settings)
    lut = graph.lo.nbytes + graph.hi.nbytes + graph.out.nbytes
    envelope = np.ones(graph.n_vertices, dtype=bool)
    out: dict[str, Any] = {"grid": list(proj.grid.shape), "vertices": graph.n_vertices,
                           "edges": graph.n_edges, "build_s": gen_s,
                           "lookup_bytes_per_edge": lut / graph.n_edges}
    d = GRAPH_FILTER_DEFAULTS["f16"]
    for kind in METRIC_KINDS:
        # best of 2: the first call may compile kernels for a 5-D grid
        out[f"{kind}_scratch_s"] = best_of(lambda k=kind: SCRATCH[k](graph, envelope), 2)
        filt = GraphMetricFilter(spec, graph, None,
                                 GraphMetricConfig(kind, d[f"{kind}_threshold"], d["image"],
                                                   d["horizon"]),
                                 dims=proj.dims, project_model=proj.project_model,
                                 domain=proj.in_domain)
        rng = np.random.default_rng(seed)
        dec_ms: list[float] = []
        while len(dec_ms) < n_decisions:
            obs, info = env.reset(seed=int(rng.integers(2**31)))
            filt.reset(obs)
            done = False
            while not done and len(dec_ms) < n_decisions:
                filt.handle_info(info)
                t0 = time.perf_counter()
                action, _ = filt.decide(obs, int(rng.integers(env.action_space.n)))
                dec_ms.append((time.perf_counter() - t0) * 1e3)
                obs, _, term, trunc, info = env.step(action)
                done = term or trunc
        out[f"{kind}_decide_ms"] = _ms_stats(dec_ms)
        out[f"{kind}_bytes_per_edge"] = (lut + filt.metric.array_bytes()) / graph.n_edges
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="~10^4-vertex grid, fewer events")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()

    env = Quadrotor2DEnv()
    spec = env.safety_spec()
    p = env.params
    shape = GRID_QUICK if args.quick else GRID_FULL
    grid = room_grid(shape, p.width, p.height, p.speed_limit)
    settings = GraphSettings(method="accelerated")
    generate_hypergraph(spec.model, room_grid((3, 3, 3, 3), p.width, p.height, p.speed_limit),
                        settings)  # warm-up (numba)
    gen_s = best_of(lambda: generate_hypergraph(spec.model, grid, settings), 3)
    graph = generate_hypergraph(spec.model, grid, settings)
    lut = graph.lo.nbytes + graph.hi.nbytes + graph.out.nbytes
    envelope = np.ones(graph.n_vertices, dtype=bool)
    index_s = best_of(lambda: build_reverse_index(graph), 3)
    index_bytes = build_reverse_index(graph).nbytes
    gen = {"grid": list(grid.shape), "vertices": graph.n_vertices, "edges": graph.n_edges,
           "accelerated_s": gen_s, "lookup_bytes": lut, "lookup_bytes_per_edge":
           lut / graph.n_edges, "index_dtype": str(graph.lo.dtype),
           "generation": graph.model_description.get("generation"),
           "reverse_index_s": index_s, "reverse_index_bytes": index_bytes}

    n_events = 20 if args.quick else 50
    events = collect_events(env, graph, n_events, seed=1)
    map_ms = _ms_stats([e["map_ms"] for e in events])
    res = {k: bench_metric(k, graph, envelope, events, lut, args.quick) for k in METRIC_KINDS}
    del events
    gc.collect()
    n_dec = 300 if args.quick else 2000
    filt = {k: bench_filter(k, spec, graph, n_dec, seed=2) for k in METRIC_KINDS}
    f16 = bench_f16(args.quick, 300 if args.quick else 1000, seed=3)
    gc.collect()
    rss = _rss_bytes()

    rows = [
        row("graph_vertices", graph.n_vertices, "vertices"),
        row("graph_edges", graph.n_edges, "hyperedges"),
        row("graph_build_s", gen_s, "s (accelerated)"),
        row("lookup_bytes_per_edge", lut / graph.n_edges, "B (lo+hi+out)"),
        row("reverse_index_build_s", index_s, "s (graph only: shared by all sweeps)"),
        row("reverse_index_bytes_per_edge", index_bytes / graph.n_edges, "B"),
        row("fatal_map_ms_median", map_ms["median"], "ms (fatal_vertices)"),
        row("fatal_map_ms_p99", map_ms["p99"], "ms (fatal_vertices)"),
    ]
    for k in METRIC_KINDS:
        r, f = res[k], filt[k]
        rows += [
            row(f"{k}_metric_bytes_per_edge", r["metric_bytes_per_edge"], "B (kept by metric)"),
            row(f"{k}_bytes_per_edge", r["bytes_per_edge"], "B (lookup + metric)"),
            row(f"{k}_scratch_s", r["scratch_s"], "s (builds the index)"),
            row(f"{k}_scratch_reused_index_s", r["scratch_reused_index_s"], "s (index reused)"),
            row(f"{k}_construct_s", r["construct_s"], "s (graph_metric)"),
            row(f"{k}_update_ms_median", r["update_ms"]["median"], "ms"),
            row(f"{k}_update_ms_p99", r["update_ms"]["p99"], "ms"),
            row(f"{k}_update_ms_max", r["update_ms"]["max"], "ms"),
            row(f"{k}_update_cpu_ms_median", r["update_cpu_ms"]["median"], "ms (thread CPU)"),
            row(f"{k}_update_cpu_ms_p99", r["update_cpu_ms"]["p99"], "ms (thread CPU)"),
            row(f"{k}_changed_max", r["changed_max"], "vertices (one update)"),
            row(f"{k}_decide_ms_median", f["decide_ms"]["median"], "ms"),
            row(f"{k}_decide_ms_p99", f["decide_ms"]["p99"], "ms"),
            row(f"{k}_handle_info_ms_p99", f["handle_info_ms"]["p99"], "ms"),
        ]
    rows += [
        row("f16_graph_vertices", f16["vertices"], "vertices (projected state)"),
        row("f16_graph_build_s", f16["build_s"], "s (accelerated)"),
        row("f16_lookup_bytes_per_edge", f16["lookup_bytes_per_edge"], "B (lo+hi+out)"),
    ]
    for k in METRIC_KINDS:
        rows += [
            row(f"f16_{k}_bytes_per_edge", f16[f"{k}_bytes_per_edge"], "B (lookup + metric)"),
            row(f"f16_{k}_scratch_s", f16[f"{k}_scratch_s"], "s (builds the index)"),
            row(f"f16_{k}_decide_ms_median", f16[f"{k}_decide_ms"]["median"],
                "ms (state image, 15-step horizon)"),
            row(f"f16_{k}_decide_ms_p99", f16[f"{k}_decide_ms"]["p99"], "ms"),
        ]
    rows.append(row("incremental_mismatches", sum(r["mismatches"] for r in res.values()),
                    "vertices"))
    rows.append(row("peak_rss_bytes", rss, "B"))
    print_table(rows)
    print(f"\ngraph grid {gen['grid']} ({gen['vertices']:,} vertices, {gen['edges']:,} "
          f"hyperedges, index dtype {gen['index_dtype']}), generation: {gen['generation']}")
    print(f"{map_ms['n']} perception events; checks against from scratch: "
          + ", ".join(f"{k} {res[k]['checks']}" for k in METRIC_KINDS))
    for k in METRIC_KINDS:
        print(f"{k} filter: {filt[k]['decide_ms']['n']} decisions, modes {filt[k]['modes']}")
    return finish("bench_metrics", rows, args, argv, started, MACHINE_FIELDS,
                  {"generation": gen, "fatal_map_ms": map_ms, "metrics": res, "filter": filt,
                   "f16": f16, "peak_rss_bytes": rss}, t_start=t_start)


if __name__ == "__main__":
    sys.exit(main())
