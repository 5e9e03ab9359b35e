"""Benchmarks of the graph methods (docs/methods.md §6), on one core.

1. hypergraph generation, hyperedges per second, standard vs accelerated, on the 4-D
   quadrotor linear model (and a check that both give identical look-up matrices);
2. pruning time and peak scratch memory (tracemalloc, bytes per hyperedge beyond the
   look-up matrices) for 10^4, 10^5, 10^6 and 10^7 vertices x 9 actions, with the log-log
   slope of time against vertices: a 4-D graph (quadrotor, 2-D position + 2-D velocity)
   and a 2-D graph (double integrator with 9 actions);
3. incremental re-pruning on corridor-like moving envelopes (2-D position + 2-D velocity
   grid): a position band shifting by one cell per update, and a local wall bump moving
   along the corridor; each update is checked against pruning from scratch;
4. the double-integrator anchor (pruned set vs the analytic viability kernel) and, when
   ``hj_reachability`` (with a CPU ``jax``) is importable, its viability kernel on the
   same grid: wall time of each and agreement. The pruned graph is sound by construction
   (an inner approximation); the HJ grid solution is a numerical approximation, not sound.

Usage::

    python benchmarks/bench_graphs.py [--json results/bench_graphs.json] [--quick] [--check]
    python benchmarks/bench_graphs.py --corridor-only   # section 3 only (auto vs incremental)
    python benchmarks/bench_graphs.py --memory 32 56    # peak RSS per vertex, 4-D graph n^4
    python benchmarks/bench_graphs.py --memory 32 100 --path both --case 4d  # both paths

``--quick`` stops the pruning series at 10^5 vertices and uses smaller grids elsewhere.
The script exits 0 even when a target is missed (``MISSED``), unless ``--check``.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import best_of, finish, make_row, pin_threads, print_table  # noqa: E402

# one core (and single-threaded XLA for jax): must happen before numpy, numba, jax are imported
pin_threads(xla=True)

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

from safe_explore.envs import QuadrotorParams, quadrotor_linear_model  # noqa: E402
from safe_explore.geometry.grid import Grid  # noqa: E402
from safe_explore.geometry.tiling import cell_centers  # noqa: E402
from safe_explore.graphs import (  # noqa: E402
    GraphSettings,
    OnlinePruner,
    double_integrator_grid,
    double_integrator_kernel_study,
    double_integrator_model,
    double_integrator_pruned,
    envelope_from_predicate,
    generate_hypergraph,
    in_kernel,
    prune,
)

TARGETS: dict[str, tuple[str, float]] = {
    "gen_standard_edges_per_s": (">=", 1e6),
    "gen_accelerated_edges_per_s": (">=", 1e7),
    "gen_identical": (">=", 1.0),
    "prune4d_1e6_s": ("<=", 2.0),
    "prune4d_slope": ("<=", 1.15),
    "prune4d_bytes_per_edge": ("<=", 16.0),
    "prune2d_1e6_s": ("<=", 2.0),
    "prune2d_slope": ("<=", 1.15),
    "prune2d_bytes_per_edge": ("<=", 16.0),
    "corridor_shift_update_ms_median": ("<=", 10.0),
    "corridor_bump_update_ms_median": ("<=", 20.0),
    "mav_task_update_ms_p99": ("<=", 20.0),
    "online_mismatches": ("<=", 0.0),
    "anchor_violations": ("<=", 0.0),
}
row = make_row(TARGETS)  # row(name, value, unit), checked against TARGETS
# the JSON's "machine" entry (see _common.MACHINE_FIELDS)
MACHINE_FIELDS = ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                  "numba_threads")


def quad_grid(n_pos: tuple[int, int], n_vel: int) -> Grid:
    """Room 6 m x 4 m (positions), speeds in [-2, 2] m/s (velocities)."""
    nx, nz = n_pos
    return Grid(np.array([0.0, 0.0, -2.0, -2.0]),
                np.array([6.0 / nx, 4.0 / nz, 4.0 / n_vel, 4.0 / n_vel]), (nx, nz, n_vel, n_vel))


# --- 1. generation ----------------------------------------------------------------------------
def bench_generation(quick: bool) -> dict[str, Any]:
    model = quadrotor_linear_model(QuadrotorParams())
    grid = quad_grid((12, 8), 12) if quick else quad_grid((24, 16), 24)
    std_s = GraphSettings(method="standard")
    acc_s = GraphSettings(method="accelerated")
    generate_hypergraph(model, quad_grid((3, 3), 3), std_s)  # warm-up (numba)
    generate_hypergraph(model, quad_grid((3, 3), 3), acc_s)
    std = generate_hypergraph(model, grid, std_s)
    acc = generate_hypergraph(model, grid, acc_s)
    same = bool(np.array_equal(std.lo, acc.lo) and np.array_equal(std.hi, acc.hi)
                and np.array_equal(std.out, acc.out))
    t_std = best_of(lambda: generate_hypergraph(model, grid, std_s), 2 if not quick else 3)
    t_acc = best_of(lambda: generate_hypergraph(model, grid, acc_s), 5)
    return {"grid": list(grid.shape), "vertices": grid.n_cells, "edges": std.n_edges,
            "standard_s": t_std, "accelerated_s": t_acc,
            "standard_edges_per_s": std.n_edges / t_std,
            "accelerated_edges_per_s": acc.n_edges / t_acc, "identical": same,
            "accelerated_used": acc.model_description["generation"]}


# --- 2. pruning scaling -----------------------------------------------------------------------
def _measure_prune(graph, env, repeats: int) -> dict[str, Any]:
    prune(graph, env)  # warm-up at this size (page faults of fresh arrays)
    t = best_of(lambda: prune(graph, env), repeats)
    gc.collect()
    tracemalloc.start()
    p = prune(graph, env)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    lut = graph.lo.nbytes + graph.hi.nbytes + graph.out.nbytes
    return {"vertices": graph.n_vertices, "edges": graph.n_edges, "seconds": t,
            "peak_bytes": peak, "bytes_per_edge": peak / graph.n_edges,
            "lookup_bytes_per_edge": lut / graph.n_edges, "alive": p.n_alive,
            "envelope": int(env.sum()), "max_level": p.max_level}


def _slope(rows: list[dict[str, Any]]) -> float:
    v = np.log([r["vertices"] for r in rows])
    t = np.log([r["seconds"] for r in rows])
    return float(np.polyfit(v, t, 1)[0]) if len(rows) > 1 else float("nan")


def bench_prune_4d(quick: bool) -> dict[str, Any]:
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    sizes = (10, 18) if quick else (10, 18, 32, 56)
    rows = []
    for n in sizes:
        grid = quad_grid((n, n), n)
        graph = generate_hypergraph(model, grid)
        env = envelope_from_predicate(grid, lambda c: np.hypot(c[:, 2], c[:, 3]) < 1.8)
        rows.append(_measure_prune(graph, env, 1 if grid.n_cells > 2_000_000 else 3) | {"n": n})
        del graph, env
        gc.collect()
    return {"rows": rows, "slope": _slope(rows)}


def bench_prune_2d(quick: bool) -> dict[str, Any]:
    sizes = (100, 316) if quick else (100, 316, 1000, 3162)
    rows = []
    for n in sizes:
        grid = double_integrator_grid(n)
        model = double_integrator_model(1.5 * float(np.sqrt(grid.cell_size[0])), n_actions=9)
        graph = generate_hypergraph(model, grid)
        env = np.ones(grid.n_cells, dtype=bool)
        rows.append(_measure_prune(graph, env, 1 if grid.n_cells > 2_000_000 else 3) | {"n": n})
        del graph, env
        gc.collect()
    return {"rows": rows, "slope": _slope(rows)}


def _row_at(rows: list[dict[str, Any]], vertices: float) -> dict[str, Any]:
    return min(rows, key=lambda r: abs(np.log(r["vertices"] / vertices)))


# --- 3. corridor re-pruning -------------------------------------------------------------------
CORRIDOR_GRIDS = {"small": (12, 20, 10, 8), "medium": (16, 24, 12, 9)}


def bench_corridor(size: str) -> dict[str, Any]:
    """Lateral position band (z) shifting by one cell; then a moving wall bump."""
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    nx, nz, nv, width = CORRIDOR_GRIDS[size]
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]),
                np.array([9.0 / nx, 8.0 / nz, 4.0 / nv, 4.0 / nv]), (nx, nz, nv, nv))
    graph = generate_hypergraph(model, grid)
    c = cell_centers(grid)
    ix = np.floor((c[:, 0] - grid.origin[0]) / grid.cell_size[0]).astype(int)
    iz = np.floor((c[:, 1] - grid.origin[1]) / grid.cell_size[1]).astype(int)

    def band(k: int) -> np.ndarray:
        return (iz >= k) & (iz < k + width)

    def bump(j: int, k0: int = 2) -> np.ndarray:  # upper wall one cell lower over 3 x-cells
        lower = (ix >= j) & (ix < j + 3) & (iz == k0 + width - 1)
        return band(k0) & ~lower

    out: dict[str, Any] = {"grid": list(grid.shape), "vertices": grid.n_cells,
                           "edges": graph.n_edges, "band_cells": width,
                           "control_period_s": model.dt}
    mismatches = 0
    for name, seq, start in (
            ("shift", [*range(3, nz - width), *range(nz - width - 2, 1, -1)], band(2)),
            ("bump", [*range(0, nx - 3), *range(nx - 5, -1, -1)], bump(0))):
        make = band if name == "shift" else bump
        op = OnlinePruner(graph, start)  # strategy "auto": falls back on large changes
        inc = OnlinePruner(graph, start, strategy="incremental")  # always incremental
        times, inc_times, scratch = [], [], []
        for k in seq:
            env = make(k)
            times.append(op.update(env))
            inc_times.append(inc.update(env))
            t0 = time.perf_counter()
            ref = prune(graph, env)
            scratch.append(time.perf_counter() - t0)
            for p in (op.pruned, inc.pruned):
                mismatches += int(not (np.array_equal(ref.alive_vertex, p.alive_vertex)
                                       and np.array_equal(ref.alive_edge, p.alive_edge)
                                       and np.array_equal(ref.level, p.level)))
        t = np.asarray(times) * 1e3
        out[name] = {"updates": len(seq), "update_ms_median": float(np.median(t)),
                     "update_ms_p95": float(np.percentile(t, 95)), "update_ms_max": float(t.max()),
                     "fallbacks": op.n_fallbacks,
                     "incremental_ms_median": float(np.median(inc_times) * 1e3),
                     "scratch_ms_median": float(np.median(scratch) * 1e3),
                     "alive_last": op.pruned.n_alive, "envelope_last": int(op.envelope.sum()),
                     "last_stats": op.last_stats}
    out["mismatches"] = mismatches
    return out


def six_d_model(dt: float = 0.3):
    """The 6-D case of the memory/time rows: three decoupled double integrators
    ``(x, y, z, vx, vy, vz)`` (``p' = p + dt·v + dt²/2·u``, ``v' = (1 - c·dt)·v + dt·u``,
    drag ``c ∈ [0, 0.1]``, an interval wind ``±0.05`` m/s² per axis), 7 actions: hold and
    ``±1`` m/s² along each axis."""
    from safe_explore.models.linear import LinearIntervalModel

    f_lo, f_hi = 1.0 - 0.1 * dt, 1.0
    a_lo, a_hi = np.eye(6), np.eye(6)
    for k in range(3):
        a_lo[k, 3 + k], a_hi[k, 3 + k] = dt * f_lo, dt * f_hi
        a_lo[3 + k, 3 + k], a_hi[3 + k, 3 + k] = f_lo, f_hi
    b = np.zeros((6, 3))
    for k in range(3):
        b[k, k], b[3 + k, k] = 0.5 * dt * dt, dt
    w = 0.05 * np.array([0.5 * dt * dt] * 3 + [dt] * 3)
    acts = np.vstack([np.zeros(3), np.eye(3), -np.eye(3)])
    return LinearIntervalModel(a_lo, a_hi, b, b, -w, w, acts, dt)


def six_d_grid(n: int) -> Grid:
    """Room 6 m x 6 m x 6 m, speeds in [-2, 2] m/s, ``n`` cells per axis."""
    return Grid(np.array([0.0, 0.0, 0.0, -2.0, -2.0, -2.0]),
                np.array([6.0 / n] * 3 + [4.0 / n] * 3), (n,) * 6)


def bench_memory(n: int, path: str = "compact", case: str = "4d") -> dict[str, Any]:
    """Peak RSS of generating and pruning the 4-D 9-action graph of ``n^4`` vertices
    (:func:`bench_prune_4d`'s case; ``case="6d"``: :func:`six_d_model` on ``n^6``) in a
    fresh interpreter (``--memory-row``), so that the process's peak (``ru_maxrss``) is
    this case's alone; the baseline is the peak after the imports and a numba warm-up on
    a tiny grid. ``path="lut"``: ``generate_hypergraph`` + ``prune`` (look-up matrices);
    ``"compact"``: ``compact_hypergraph`` + ``build_compact_index`` + ``prune_compact``."""
    import json
    import subprocess

    res = subprocess.run([sys.executable, __file__, "--memory-row", str(n), "--path", path,
                          "--case", case], check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _speed_env(c: np.ndarray) -> np.ndarray:
    d = c.shape[1] // 2
    return np.sqrt(np.sum(c[:, d:] ** 2, axis=1)) < 1.8


def _speed_envelope(grid: Grid) -> np.ndarray:
    """``envelope_from_predicate(grid, _speed_env)`` (speed < 1.8 m/s at the cell centre)
    from the velocity axes alone: the predicate on the velocity sub-grid's centres (the same
    floats), repeated over the position cells (the velocity axes are the trailing, fastest
    ones in flat C order). ``_memory_row`` checks it against the predicate on the ``n = 5``
    grid first; bool ``(V,)``."""
    d = grid.ndim // 2
    vel = Grid(grid.origin[d:], grid.cell_size[d:], tuple(grid.shape[d:]))
    ev = envelope_from_predicate(vel, lambda c: np.sqrt(np.sum(c ** 2, axis=1)) < 1.8)
    return np.tile(ev, int(np.prod(grid.shape[:d])))


def _memory_row(n: int, path: str, case: str) -> None:
    import json
    import resource

    from safe_explore.graphs.compact import (
        build_compact_index,
        compact_hypergraph,
        prune_compact,
    )

    if case == "4d":
        model, make_grid = quadrotor_linear_model(QuadrotorParams(dt=0.3)), \
            (lambda m: quad_grid((m, m), m))
    else:
        model, make_grid = six_d_model(), six_d_grid
    small = make_grid(3)
    ones = np.ones(small.n_cells, bool)
    prune(generate_hypergraph(model, small), ones)  # numba warm-up
    check = make_grid(5)  # large enough for the block-separable build (numba warm-up)
    prune_compact(compact_hypergraph(model, check), np.ones(check.n_cells, bool))
    if not np.array_equal(_speed_envelope(check), envelope_from_predicate(check, _speed_env)):
        raise AssertionError("the velocity-only envelope differs from the predicate's")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    grid = make_grid(n)
    c0 = time.process_time()
    t0 = time.perf_counter()
    if path == "lut":
        graph = generate_hypergraph(model, grid)
        lut = (graph.lo.nbytes + graph.hi.nbytes + graph.out.nbytes) / grid.n_cells
        word = "lut"
        c_graph = None
        n_index = -1  # counted after the timings
    else:
        graph = compact_hypergraph(model, grid)
        c_graph = time.process_time() - c0
        index = build_compact_index(graph)
        lut = 0.0
        word = str(index.words.dtype)
        n_index = int(index.words.shape[0])
    t_gen = time.perf_counter() - t0
    c_gen = time.process_time() - c0
    gen_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    c0 = time.process_time()
    t0 = time.perf_counter()
    env = (envelope_from_predicate(grid, _speed_env) if path == "lut"
           else _speed_envelope(grid))
    t_env = time.perf_counter() - t0
    c_env = time.process_time() - c0
    c0 = time.process_time()
    t0 = time.perf_counter()
    if path == "lut":
        p = prune(graph, env)
        alive, max_level = p.n_alive, p.max_level
    else:
        cp = prune_compact(graph, env, index=index)
        del index
        alive, max_level = cp.n_alive, cp.max_level
    t_prune = time.perf_counter() - t0
    c_prune = time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    v = grid.n_cells
    if path == "lut":  # the in-grid edges, without a (V, A) temporary
        n_index = int(graph.n_edges - np.count_nonzero(graph.out))
    print(json.dumps({"n": n, "case": case, "path": path, "vertices": v,
                      "actions": model.n_actions, "generate_s": t_gen, "envelope_s": t_env,
                      "prune_s": t_prune, "total_s": t_gen + t_env + t_prune,
                      "generate_cpu_s": c_gen, "graph_cpu_s": c_graph,
                      "envelope_cpu_s": c_env, "prune_cpu_s": c_prune,
                      "total_cpu_s": c_gen + c_env + c_prune,
                      "baseline_rss_bytes": base, "generate_peak_rss_bytes": gen_peak,
                      "peak_rss_bytes": peak,
                      "peak_rss_bytes_per_vertex": (peak - base) / v,
                      "lookup_bytes_per_vertex": lut, "index_word": word,
                      "in_grid_edges": n_index, "edges_per_vertex": n_index / v,
                      "alive": alive, "max_level": max_level,
                      "load_average": list(__import__("os").getloadavg())}))


def bench_mav_task(seeds: int) -> dict[str, Any]:
    """Re-pruning on the MAV corridor *task* itself (``MAVCorridor-v0``): the updates the
    shield makes, replayed without an agent (``replay_envelope_changes``)."""
    from safe_explore.envs.mav_corridor import MAVCorridorEnv
    from safe_explore.experiments.mav_corridor import replay_envelope_changes

    env = MAVCorridorEnv()
    env.reset(seed=0)
    graph = generate_hypergraph(env.bounding_model, env.graph_grid)
    rec = replay_envelope_changes(graph, range(seeds))
    t = rec["seconds"] * 1e3
    return {"seeds": seeds, "vertices": graph.n_vertices, "updates": int(t.size),
            "control_period_ms": env.params.dt * 1e3,
            "update_ms_median": float(np.median(t)), "update_ms_p99": float(np.percentile(t, 99)),
            "update_ms_max": float(t.max())}


# --- 4. anchor and HJ reachability ------------------------------------------------------------
def bench_hj(ns: tuple[int, ...]) -> dict[str, Any]:
    try:
        import hj_reachability as hj
        import jax
        import jax.numpy as jnp
    except Exception as exc:  # noqa: BLE001 - any import problem means: skip with a note
        return {"skipped": f"hj_reachability not importable ({type(exc).__name__}: {exc}); "
                           "pip install hj-reachability jax to run this row"}

    class DoubleIntegrator(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self, u_max: float = 1.0) -> None:
            super().__init__("max", "min", hj.sets.Box(jnp.array([-u_max]), jnp.array([u_max])),
                             hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

        def open_loop_dynamics(self, state, time):
            return jnp.array([state[1], 0.0])

        def control_jacobian(self, state, time):
            return jnp.array([[0.0], [1.0]])

        def disturbance_jacobian(self, state, time):
            return jnp.array([[0.0], [0.0]])

    rows = []
    for n in ns:
        t0 = time.perf_counter()
        pruned, tm = double_integrator_pruned(n)
        graph_s = time.perf_counter() - t0
        grid = pruned.graph.grid
        h = grid.cell_size
        m = max(4, n // 8)  # HJ nodes at the cell centres, domain padded by m nodes per side
        lo = grid.origin + h / 2 - m * h
        hi = grid.origin + (np.asarray(grid.shape) - 0.5 + m) * h
        hgrid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
            hj.sets.Box(jnp.array(lo), jnp.array(hi)), tuple(np.asarray(grid.shape) + 2 * m))
        l0 = jnp.minimum(1.0 - jnp.abs(hgrid.states[..., 0]), 1.5 - jnp.abs(hgrid.states[..., 1]))
        settings = hj.SolverSettings.with_accuracy(
            "high", hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
        times = []
        for _ in range(2):  # the first call includes JIT compilation
            t0 = time.perf_counter()
            v = hj.step(settings, DoubleIntegrator(), hgrid, 0.0, l0, -5.0, progress_bar=False)
            v = np.asarray(jax.block_until_ready(v))
            times.append(time.perf_counter() - t0)
        hj_viable = (v[m:-m, m:-m] >= 0).reshape(-1)
        kern = in_kernel(cell_centers(grid))
        alive = pruned.alive_vertex
        rows.append({"n": n, "graph_s": graph_s, "graph_generate_s": tm["generate_s"],
                     "graph_prune_s": tm["prune_s"], "hj_first_call_s": times[0],
                     "hj_s": times[1], "agreement": float(np.mean(hj_viable == alive)),
                     "hj_vs_analytic": float(np.mean(hj_viable == kern)),
                     "graph_vs_analytic": float(np.mean(alive == kern)),
                     "hj_viable_outside_kernel": int((hj_viable & ~kern).sum()),
                     "graph_alive_outside_kernel": int((alive & ~kern).sum()),
                     "hj_horizon_s": 5.0, "hj_accuracy": "high"})
    return {"rows": rows, "note": "pruned graph: sound by construction (inner approximation "
            "of the kernel); HJ grid solution: numerical approximation, not sound"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (pruning up to 10^5)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    ap.add_argument("--skip-hj", action="store_true", help="skip the hj_reachability row")
    ap.add_argument("--corridor-only", action="store_true",
                    help="only the re-pruning rows: synthetic corridors (auto vs "
                         "incremental) and the MAV corridor task")
    ap.add_argument("--memory", metavar="N", type=int, nargs="*",
                    help="only the peak-RSS rows: generate + prune the 4-D graph of N^4 "
                         "vertices, each in a fresh process")
    ap.add_argument("--memory-row", metavar="N", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--path", choices=("lut", "compact", "both"), default="compact",
                    help="--memory rows: look-up matrices + prune ('lut', the code before "
                         "issue 24 item 1), the compact path, or both")
    ap.add_argument("--case", choices=("4d", "6d"), default="4d",
                    help="--memory rows: the 4-D quadrotor graph (N^4) or the 6-D triple "
                         "double integrator (N^6)")
    args = ap.parse_args(argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    if args.memory_row is not None:
        _memory_row(args.memory_row, args.path, args.case)
        return 0
    if args.memory is not None:
        paths = ("lut", "compact") if args.path == "both" else (args.path,)
        mem = [bench_memory(n, p, args.case) for n in (args.memory or [32, 56]) for p in paths]
        rows = []
        for r in mem:
            tag = f"mem{r['case']}_{r['path']}_V{r['vertices']}"
            rows.append(row(f"{tag}_peak_rss_B_per_vertex", r["peak_rss_bytes_per_vertex"], "B"))
            rows.append(row(f"{tag}_lookup_B_per_vertex", r["lookup_bytes_per_vertex"], "B"))
            rows.append(row(f"{tag}_generate_s", r["generate_s"], "s"))
            rows.append(row(f"{tag}_prune_s", r["prune_s"], "s"))
            rows.append(row(f"{tag}_total_s", r["total_s"], "s"))
            rows.append(row(f"{tag}_total_cpu_s", r["total_cpu_s"], "s (process CPU)"))
            rows.append(row(f"{tag}_edges_per_vertex", r["edges_per_vertex"], "in-grid"))
        for p in paths:
            sel = [r for r in mem if r["path"] == p]
            if len(sel) > 1:
                rows.append(row(f"mem{args.case}_{p}_slope", _slope(
                    [{"vertices": r["vertices"], "seconds": r["total_s"]} for r in sel]),
                    "log-log (wall)"))
                rows.append(row(f"mem{args.case}_{p}_cpu_slope", _slope(
                    [{"vertices": r["vertices"], "seconds": r["total_cpu_s"]} for r in sel]),
                    "log-log (CPU)"))
                # the in-grid edges against the vertices: a time proportional to the edges
                # has this slope (images near the grid's faces leave it; fewer at larger N)
                rows.append(row(f"mem{args.case}_{p}_edge_slope", _slope(
                    [{"vertices": r["vertices"], "seconds": r["in_grid_edges"]} for r in sel]),
                    "log-log (edges)"))
        print_table(rows)
        return finish("bench_graphs", rows, args, argv, started, MACHINE_FIELDS,
                      {"memory_4d": mem}, t_start=t_start)
    if args.corridor_only:
        rows = []
        res = {}
        for size in ("medium", "small"):
            c = res[size] = bench_corridor(size)
            for name in ("shift", "bump"):
                tag = f"corridor_{name}" if size == "medium" else f"corridor_small_{name}"
                rows.append(row(f"{tag}_update_ms_median", c[name]["update_ms_median"], "ms"))
                rows.append(row(f"{tag}_incremental_ms_median",
                                c[name]["incremental_ms_median"], "ms"))
                rows.append(row(f"{tag}_scratch_ms_median", c[name]["scratch_ms_median"], "ms"))
                rows.append(row(f"{tag}_fallbacks", c[name]["fallbacks"],
                                f"of {c[name]['updates']} updates"))
        rows.append(row("online_mismatches", sum(c["mismatches"] for c in res.values()),
                        "updates"))
        mav = bench_mav_task(2 if args.quick else 20)
        rows.append(row("mav_task_update_ms_median", mav["update_ms_median"], "ms"))
        rows.append(row("mav_task_update_ms_p99", mav["update_ms_p99"], "ms"))
        rows.append(row("mav_task_update_ms_max", mav["update_ms_max"], "ms"))
        print_table(rows)
        return finish("bench_graphs", rows, args, argv, started, MACHINE_FIELDS,
                      {"corridor": res["medium"], "corridor_small": res["small"],
                       "mav_task": mav}, t_start=t_start)

    gen = bench_generation(args.quick)
    p4 = bench_prune_4d(args.quick)
    p2 = bench_prune_2d(args.quick)
    cor = bench_corridor("small" if args.quick else "medium")
    cor_small = cor if args.quick else bench_corridor("small")
    mav = bench_mav_task(2 if args.quick else 20)
    anchor = double_integrator_kernel_study((51, 101) if args.quick else (51, 101, 201, 401))
    hj_res = ({"skipped": "--skip-hj given"} if args.skip_hj
              else bench_hj((51,) if args.quick else (51, 101)))

    rows = [
        row("gen_standard_edges_per_s", gen["standard_edges_per_s"], "hyperedges/s"),
        row("gen_accelerated_edges_per_s", gen["accelerated_edges_per_s"], "hyperedges/s"),
        row("gen_identical", float(gen["identical"]), "bool"),
    ]
    for tag, res in (("prune4d", p4), ("prune2d", p2)):
        for r in res["rows"]:
            rows.append(row(f"{tag}_V{r['vertices']}_s", r["seconds"], "s"))
        for r in res["rows"]:
            rows.append(row(f"{tag}_V{r['vertices']}_bytes_per_edge", r["bytes_per_edge"], "B"))
        if not args.quick:
            rows.append(row(f"{tag}_1e6_s", _row_at(res["rows"], 1e6)["seconds"], "s"))
        rows.append(row(f"{tag}_slope", res["slope"], "log-log"))
        rows.append(row(f"{tag}_bytes_per_edge", max(r["bytes_per_edge"] for r in res["rows"]),
                        "B (max)"))
    for name in ("shift", "bump"):
        c = cor[name]
        rows.append(row(f"corridor_{name}_update_ms_median", c["update_ms_median"], "ms"))
        rows.append(row(f"corridor_{name}_update_ms_max", c["update_ms_max"], "ms"))
        rows.append(row(f"corridor_{name}_scratch_ms_median", c["scratch_ms_median"], "ms"))
        rows.append(row(f"corridor_{name}_incremental_ms_median", c["incremental_ms_median"],
                        "ms"))
        rows.append(row(f"corridor_{name}_fallbacks", c["fallbacks"], "updates"))
    if not args.quick:
        for name in ("shift", "bump"):
            rows.append(row(f"corridor_small_{name}_update_ms_median",
                            cor_small[name]["update_ms_median"], "ms"))
            rows.append(row(f"corridor_small_{name}_update_ms_max",
                            cor_small[name]["update_ms_max"], "ms"))
    rows.append(row("mav_task_update_ms_median", mav["update_ms_median"], "ms"))
    rows.append(row("mav_task_update_ms_p99", mav["update_ms_p99"], "ms"))
    rows.append(row("mav_task_update_ms_max", mav["update_ms_max"], "ms"))
    rows.append(row("online_mismatches", cor["mismatches"] + (
        0 if args.quick else cor_small["mismatches"]), "updates"))
    for r in anchor:
        rows.append(row(f"anchor_fraction_{r['n']}", r["fraction"], "of kernel area"))
    rows.append(row("anchor_violations", sum(r["violations"] for r in anchor), "cells"))
    for r in hj_res.get("rows", []):
        n = r["n"]
        rows.append(row(f"hj_{n}_graph_s", r["graph_s"], "s (generate+prune)"))
        rows.append(row(f"hj_{n}_hj_s", r["hj_s"], "s (after JIT)"))
        rows.append(row(f"hj_{n}_agreement", r["agreement"], "cell fraction"))
        rows.append(row(f"hj_{n}_hj_vs_analytic", r["hj_vs_analytic"], "cell fraction"))
        rows.append(row(f"hj_{n}_graph_vs_analytic", r["graph_vs_analytic"], "cell fraction"))
    print_table(rows)
    print(f"\ngeneration grid {gen['grid']} ({gen['edges']:,} hyperedges), accelerated path: "
          f"{gen['accelerated_used']}")
    for c in (cor, cor_small) if not args.quick else (cor,):
        print(f"corridor grid {c['grid']} ({c['vertices']:,} vertices, {c['edges']:,} edges), "
              f"band {c['band_cells']} cells, control period {c['control_period_s']} s "
              "(synthetic stress test: the whole band moves every update)")
    print(f"MAV corridor task: {mav['vertices']:,} vertices, {mav['updates']} envelope changes "
          f"over {mav['seeds']} corridors, control period {mav['control_period_ms']:.0f} ms")
    if "skipped" in hj_res:
        print(f"hj_reachability row skipped: {hj_res['skipped']}")
    else:
        print(f"hj_reachability: {hj_res['note']}")
    return finish("bench_graphs", rows, args, argv, started, MACHINE_FIELDS,
                  {"generation": gen, "prune_4d": p4, "prune_2d": p2, "corridor": cor,
                   "mav_task": mav, "corridor_small": cor_small, "anchor": anchor,
                   "hj_reachability": hj_res}, t_start=t_start)


if __name__ == "__main__":
    sys.exit(main())
