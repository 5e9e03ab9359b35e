"""Benchmarks of the vertex classification (dissertation Ch. 6), on one core.

Graph: ``ClutteredMAV-v0``'s bounding model over the vertex-class filter's grid of
``(x, y, vx, vy)`` at the task's own speed limit (0.25 m × 0.125 m/s cells over the field
± 0.5 m × ±1.625 m/s: 44 × 44 × 26 × 26 = 1,308,736 vertices, 9 actions).

1. classification from scratch: the classifier's construction (the graph's reverse index,
   the base sweep truncated at the horizon, the base coefficients), then the static types
   (map, speed) and one collision type per obstacle of a disposition (each obstacle's
   cells as the filter would map them), timed apart and together; memory: tracemalloc
   (retained after construction and peak) and the classifier's array bytes per vertex;
2. update after a perception event: the filter's own updates (``update_ms``: obstacle
   individuation, beliefs and the incremental classification) along goal-policy episodes
   on several dispositions;
3. decision time: ``control`` (safest, goal) and ``decide`` on a random ranking in the same
   episodes;
4. the same on the ``mav-vc`` experiment's grid (1 m/s design speed limit: 44 × 44 × 18 ×
   18 vertices), rows ``exp_*`` (no targets).

Usage::

    python benchmarks/bench_vertex_class.py [--json results/bench_vertex_class.json]
        [--quick] [--check]

``--quick``: 0.5 m × 0.25 m/s cells (~2·10^4 vertices) and fewer episodes. Exit 0 even when
a target is missed (``MISSED``), unless ``--check``.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import finish, make_row, pin_threads, print_table  # noqa: E402

pin_threads()  # one core: must happen before numpy and numba are imported

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import gc  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.cluttered_mav import ClutteredMAVEnv  # noqa: E402
from safe_explore.filters.shields.vertex_class import (  # noqa: E402
    VertexClassConfig,
    VertexClassFilter,
    vertex_class_grid,
)
from safe_explore.geometry.grid import Grid  # noqa: E402
from safe_explore.graphs.classification import VertexClassifier  # noqa: E402
from safe_explore.graphs.hypergraph import generate_hypergraph  # noqa: E402
from safe_explore.graphs.pruning import build_reverse_index  # noqa: E402
from safe_explore.perception import fatal_cells_of  # noqa: E402

TARGETS: dict[str, tuple[str, float]] = {
    "graph_vertices": (">=", 1e6),
    "classification_s": ("<=", 2.0),
    "update_ms_p99": ("<=", 20.0),
    "decision_ms_median": ("<=", 0.5),
}
row = make_row(TARGETS)
MACHINE_FIELDS = ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                  "numba_threads")
FULL = {"map_bounds": (0.0, 10.0, 0.0, 10.0), "horizon": 8, "position_cell": 0.25,
        "velocity_cell": 0.125}
EXPERIMENT = {**FULL, "speed_limit": 1.0}
QUICK = {**FULL, "position_cell": 0.5, "velocity_cell": 0.25}


def _ms(a) -> dict[str, float]:
    a = np.asarray(a, dtype=float)
    return {"n": int(a.size), "median": float(np.median(a)) if a.size else float("nan"),
            "p99": float(np.percentile(a, 99)) if a.size else float("nan"),
            "max": float(a.max()) if a.size else float("nan")}


def classification(env: ClutteredMAVEnv, cfg: VertexClassConfig, graph, layout: int
                   ) -> dict[str, Any]:
    """Times and memory of a classification from scratch (module docstring, item 1)."""
    spec = env.safety_spec()
    probe = VertexClassFilter(spec, cfg, graph=graph)  # warm-up; its type masks and mapping
    static = {t.name: (t.kind, probe.classifier.cells(t.name)) for t in probe.classifier.types}
    env.reset(seed=0, options={"layout_seed": layout})
    obstacles = []
    for k in range(len(env.obstacles)):
        one = fatal_cells_of(env.map_grid, env.field, env.obstacles[k:k + 1]) & probe._interior
        obstacles.append(probe._vertex_ids(one))
    del probe
    gc.collect()
    c0, t0 = time.thread_time(), time.perf_counter()
    index = build_reverse_index(graph)
    t1 = time.perf_counter()
    vc = VertexClassifier(graph, cfg.horizon, index=index, capacity=16)
    t3 = time.perf_counter()
    for name, (kind, cells) in static.items():
        vc.add_type(name, kind, cells, static=True)
    t4 = time.perf_counter()
    for k, cells in enumerate(obstacles):
        vc.add_type(f"obstacle-{k}", "collision", cells)
    vc.materialize()  # every type's arrays written (the lazy fast path defers them)
    t5, c5 = time.perf_counter(), time.thread_time()
    del vc
    gc.collect()
    tracemalloc.start()  # memory in a second, identical run (tracing slows it down)
    vc = VertexClassifier(graph, cfg.horizon, index=index, capacity=16)
    for name, (kind, cells) in static.items():
        vc.add_type(name, kind, cells, static=True)
    for k, cells in enumerate(obstacles):
        vc.add_type(f"obstacle-{k}", "collision", cells)
    kept, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    per_obstacle = (t5 - t4) / max(1, len(obstacles))
    return {"index_s": t1 - t0, "construct_s": t3 - t1, "static_types_s": t4 - t3,
            "obstacle_types_s": t5 - t4, "obstacles": len(obstacles),
            "per_obstacle_s": per_obstacle, "total_s": t5 - t0, "total_cpu_s": c5 - c0,
            "tracemalloc_kept_bytes": int(kept), "tracemalloc_peak_bytes": int(peak),
            "array_bytes": vc.array_bytes(), "types": len(vc.types),
            "lookup_bytes": int(graph.lo.nbytes + graph.hi.nbytes + graph.out.nbytes)}


def closed_loop(env: ClutteredMAVEnv, filt: VertexClassFilter, episodes: int, seed: int
                ) -> dict[str, Any]:
    """Perception updates and decision times along episodes (items 2 and 3)."""
    rng = np.random.default_rng(seed)
    filt.update_ms.clear()
    dec: dict[str, list[float]] = {"safest": [], "goal": [], "filter": []}
    upd_cpu: list[float] = []
    dec_cpu: list[float] = []
    gc.disable()
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=ep, options={"layout_seed": 500 + ep})
            filt.reset(obs)
            filt.set_goal(env.goal.center)
            done, t = False, 0
            while not done:
                n, c0 = len(filt.update_ms), time.thread_time()
                filt.observe(info["sensor_reading"])
                if len(filt.update_ms) > n:
                    upd_cpu.append((time.thread_time() - c0) * 1e3)
                mode = ("goal", "safest", "filter")[t % 3]
                ranking = rng.permutation(9)
                c0 = time.thread_time()
                if mode == "filter":
                    a, d = filt.decide(obs, ranking)
                else:
                    a, d = filt.control(obs, mode)
                dec_cpu.append((time.thread_time() - c0) * 1e3)
                dec[mode].append(d.decision_ms)
                obs, _, term, trunc, info = env.step(a)
                done = term or trunc
                t += 1
    finally:
        gc.enable()
    return {"update_ms": _ms(filt.update_ms), "decide_ms": {k: _ms(v) for k, v in dec.items()},
            "decide_all_ms": _ms([x for v in dec.values() for x in v]),
            "update_cpu_ms": _ms(upd_cpu), "decide_cpu_ms": _ms(dec_cpu)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="~2·10^4 vertices, fewer episodes")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    args = ap.parse_args(argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()

    env = ClutteredMAVEnv(max_steps=300)
    spec = env.safety_spec()
    cfg = VertexClassConfig(**(QUICK if args.quick else FULL))
    tiny = Grid(np.array([0.0, 0.0, -1.0, -1.0]), np.array([1.0, 1.0, 0.5, 0.5]), (3, 3, 4, 4))
    VertexClassifier(generate_hypergraph(spec.model, tiny), 4)  # numba warm-up
    grid = vertex_class_grid(spec, cfg)
    t0 = time.perf_counter()
    graph = generate_hypergraph(spec.model, grid)
    gen_s = time.perf_counter() - t0
    cls = classification(env, cfg, graph, layout=3)
    filt = VertexClassFilter(spec, cfg, graph=graph)
    loop = closed_loop(env, filt, 3 if args.quick else 8, seed=1)
    del filt
    gc.collect()
    exp_cfg = VertexClassConfig(**({**QUICK, "speed_limit": 1.0} if args.quick else EXPERIMENT))
    exp_graph = generate_hypergraph(spec.model, vertex_class_grid(spec, exp_cfg))
    exp_cls = classification(env, exp_cfg, exp_graph, layout=3)
    exp_filt = VertexClassFilter(spec, exp_cfg, graph=exp_graph)
    exp_loop = closed_loop(env, exp_filt, 3 if args.quick else 8, seed=1)
    v = graph.n_vertices
    rows = [
        row("graph_vertices", v, f"vertices (grid {list(grid.shape)}, 9 actions)"),
        row("graph_build_s", gen_s, "s (accelerated generation, not classification)"),
        row("classification_s", cls["total_s"],
            f"s (index + base + map, speed + {cls['obstacles']} obstacles)"),
        row("classification_cpu_s", cls["total_cpu_s"], "s (thread CPU time)"),
        row("reverse_index_s", cls["index_s"], "s"),
        row("base_construct_s", cls["construct_s"], "s (base sweep + coefficients)"),
        row("static_types_s", cls["static_types_s"], "s (map, speed)"),
        row("per_obstacle_type_s", cls["per_obstacle_s"], "s (mean)"),
        row("classifier_bytes_per_vertex", cls["array_bytes"] / v,
            f"B ({cls['types']} types, 16 slots, index incl.)"),
        row("tracemalloc_kept_bytes_per_vertex", cls["tracemalloc_kept_bytes"] / v, "B"),
        row("tracemalloc_peak_bytes_per_vertex", cls["tracemalloc_peak_bytes"] / v, "B"),
        row("lookup_bytes_per_vertex", cls["lookup_bytes"] / v, "B (lo, hi, out)"),
        row("update_ms_median", loop["update_ms"]["median"], "ms (perception event)"),
        row("update_ms_p99", loop["update_ms"]["p99"], f"ms ({loop['update_ms']['n']} events)"),
        row("update_ms_max", loop["update_ms"]["max"], "ms"),
        row("update_cpu_ms_median", loop["update_cpu_ms"]["median"], "ms (thread CPU)"),
        row("update_cpu_ms_p99", loop["update_cpu_ms"]["p99"], "ms (thread CPU)"),
        row("decision_ms_median", loop["decide_all_ms"]["median"],
            f"ms ({loop['decide_all_ms']['n']} decisions)"),
        row("decision_ms_p99", loop["decide_all_ms"]["p99"], "ms"),
        row("decision_cpu_ms_median", loop["decide_cpu_ms"]["median"], "ms (thread CPU)"),
    ]
    for k, s in loop["decide_ms"].items():
        rows.append(row(f"decision_{k}_ms_median", s["median"], "ms"))
    rows += [
        row("exp_graph_vertices", exp_graph.n_vertices,
            f"vertices (grid {list(exp_graph.grid.shape)})"),
        row("exp_classification_s", exp_cls["total_s"], "s"),
        row("exp_classification_cpu_s", exp_cls["total_cpu_s"], "s (thread CPU)"),
        row("exp_update_ms_median", exp_loop["update_ms"]["median"], "ms"),
        row("exp_update_ms_p99", exp_loop["update_ms"]["p99"], "ms"),
        row("exp_update_cpu_ms_p99", exp_loop["update_cpu_ms"]["p99"], "ms (thread CPU)"),
        row("exp_decision_ms_median", exp_loop["decide_all_ms"]["median"], "ms"),
        row("exp_decision_ms_p99", exp_loop["decide_all_ms"]["p99"], "ms"),
    ]
    print_table(rows)
    return finish("bench_vertex_class", rows, args, argv, started, MACHINE_FIELDS,
                  {"classification": cls, "closed_loop": loop,
                   "experiment_grid": {"classification": exp_cls, "closed_loop": exp_loop},
                   "graph_build_s": gen_s}, t_start=t_start)


if __name__ == "__main__":
    sys.exit(main())
