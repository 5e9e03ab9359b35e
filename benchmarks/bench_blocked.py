"""Benchmark of pruning in blocks, out of core (issue 24 items 3, 4): peak RSS and time of
pruning the 4-D quadrotor graph (9 actions, ``dt = 0.3``, the case of ``bench_graphs``)
in memory vs from a chunked block store on disk, on one core.

Each measurement runs in a fresh interpreter, so that its ``ru_maxrss`` is its own:

* ``inmem``: generate the graph (accelerated) and :func:`prune` it: peak RSS over the
  baseline (imports + numba warm-up), per vertex;
* ``write``: generate the graph and write it as a block store (not measured: the graph
  must fit here; :func:`generate_block_store` writes one that does not, block by block);
* ``store``: :func:`prune_blocks` from the store (memory-mapped chunks, one block solved at
  a time): peak RSS over the baseline, time, rounds, block solves, and whether the levels
  and alive edges equal the in-memory run's bit for bit.

Usage::

    python benchmarks/bench_blocked.py [--json results/bench_blocked.json] [--quick] [--check]
    python benchmarks/bench_blocked.py --full     # adds n = 56 (9.8e6 vertices) and 72 (2.7e7)
    python benchmarks/bench_blocked.py --ray      # adds the store pruned by Ray tasks (local)

Generated blocks (issue 24 item 4; nothing stored, the driver holds 6 B per vertex)::

    python benchmarks/bench_blocked.py --generated --n 56 --compare   # 9.8e6, vs prune
    python benchmarks/bench_blocked.py --generated --n 100 [--ray --workers 2] [--spill DIR]
    python benchmarks/bench_blocked.py --generated --n 178 --probe    # one block of 1e9
    # SLOW (hours; a cluster job): 10^9 vertices, resumable from its checkpoint (saved every
    # --checkpoint-every s, default 600, in the halo pass and within rounds; rerun to resume)
    python benchmarks/bench_blocked.py --generated --vertices 1e9 --ray --address auto
        --checkpoint DIR --json results/bench_blocked_1e9.json   # (one command line)

Sizes: ``n^4`` vertices, ``n = 32`` (1.05e6) by default, ``--quick`` ``n = 18``; ``--full``
also 56 and 72 (minutes; several GB for the in-memory row). 10^9 vertices is a cluster
job (``ray start --head`` on the head node, ``ray start --address=HEAD:6379`` on each
worker, then the ``--generated --vertices 1e9 --ray --address auto`` command above): do
not run it on a shared 2-core machine (about 1 hour of one core there when quiet, 2 loaded).
The script exits 0 even when a target is missed, unless ``--check``.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)  # benchmarks/, for _common
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from _common import finish, make_row, pin_threads, print_table  # noqa: E402

pin_threads()

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs import QuadrotorParams, quadrotor_linear_model  # noqa: E402
from safe_explore.geometry.grid import Grid  # noqa: E402
from safe_explore.graphs import envelope_from_predicate, generate_hypergraph, prune  # noqa: E402
from safe_explore.graphs.block_generate import block_envelope  # noqa: E402
from safe_explore.graphs.block_solve import Block  # noqa: E402
from safe_explore.graphs.block_store import BlockStore, write_block_store  # noqa: E402
from safe_explore.graphs.blocked import prune_blocks  # noqa: E402

#: the out-of-core peak must stay below the in-memory one (ratio of peaks over baseline)
TARGETS = {"store_rss_ratio_n32": ("<=", 0.5), "identical_all": (">=", 1)}
row = make_row(TARGETS)
MACHINE_FIELDS = ("platform", "python", "numpy", "numba", "cpu_count", "load_average",
                  "numba_threads")


def quad_grid(n: int) -> Grid:
    """Room 6 m x 4 m, speeds in [-2, 2] m/s, ``n`` cells per axis (bench_graphs's grid)."""
    return Grid(np.array([0.0, 0.0, -2.0, -2.0]),
                np.array([6.0 / n, 4.0 / n, 4.0 / n, 4.0 / n]), (n, n, n, n))


def blocks_for(n: int) -> tuple[int, int, int, int]:
    """Blocks along the two position axes, about 8 cells wide (halo boxes stay small)."""
    b = max(2, n // 8)
    return (b, b, 1, 1)


def _speed_predicate(c: np.ndarray) -> np.ndarray:
    """The envelope: speed below 1.8 m/s (on cell centres ``(m, 4)``)."""
    return np.hypot(c[:, 2], c[:, 3]) < 1.8


def _envelope(grid: Grid) -> np.ndarray:
    return envelope_from_predicate(grid, _speed_predicate)


def _rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _warm_up() -> int:
    """Compile the kernels on a tiny graph (in memory and in blocks); the baseline RSS."""
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    g = generate_hypergraph(model, quad_grid(4))
    prune(g, np.ones(g.n_vertices, bool))
    from safe_explore.graphs.blocked import GraphBlocks

    prune_blocks(GraphBlocks(g, (2, 1, 1, 1)), np.ones(g.n_vertices, bool))
    return _rss()


def _row(kind: str, n: int, work: str, ray: bool = False) -> dict[str, Any]:
    base = _warm_up()
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = quad_grid(n)
    env = _envelope(grid)
    out: dict[str, Any] = {"kind": kind, "n": n, "vertices": grid.n_cells,
                           "baseline_rss_bytes": base}
    if kind == "inmem":
        t0 = time.perf_counter()
        g = generate_hypergraph(model, grid)
        out["generate_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        p = prune(g, env)
        out["prune_s"] = time.perf_counter() - t0
        np.save(Path(work) / "level.npy", p.level)
        np.save(Path(work) / "alive_edge.npy", p.alive_edge)
        out["alive"] = p.n_alive
    elif kind == "write":
        g = generate_hypergraph(model, grid)
        t0 = time.perf_counter()
        write_block_store(Path(work) / "store", g, blocks_for(n))
        out["write_s"] = time.perf_counter() - t0
    else:
        store = BlockStore(Path(work) / "store")
        if ray:
            import ray as _ray

            _ray.init(num_cpus=2, include_dashboard=False)
        t0 = time.perf_counter()
        res = prune_blocks(store, env, ray=ray)
        out["prune_s"] = time.perf_counter() - t0
        if ray:
            _ray.shutdown()
        out["rounds"], out["solves"] = res.rounds, res.solves
        out["blocks"] = list(store.counts)
        out["alive"] = int(res.alive_vertex.sum())
        peak_solve = _rss()
        ref_level = np.load(Path(work) / "level.npy")
        ref_edge = np.load(Path(work) / "alive_edge.npy")
        out["identical"] = bool(np.array_equal(res.level, ref_level)
                                and np.array_equal(res.alive_edge(store.n_actions), ref_edge))
        out["peak_rss_bytes"] = peak_solve
    out.setdefault("peak_rss_bytes", _rss())
    out["peak_rss_bytes_per_vertex"] = (out["peak_rss_bytes"] - base) / grid.n_cells
    return out


def generated_blocks_for(n: int) -> tuple[int, int, int, int]:
    """Layout of the ``--generated`` rows: about 22 cells per block along the positions and
    44 along the speeds (halo boxes 4-8 times the block at ``dt = 0.3``; about 1e6
    vertices and a 1.5 GB local graph per block at ``n = 178``)."""
    p, v = max(2, round(n / 22)), max(1, round(n / 44))
    return (p, p, v, v)


def _generated_row(n: int, work: str, opts: dict[str, Any]) -> dict[str, Any]:
    """Prune the ``n^4`` graph in blocks generated inside each solve (nothing stored):
    time, rounds, solves, the driver's peak RSS (bytes per vertex over the baseline)."""
    from safe_explore.graphs.block_generate import GeneratedBlocks

    base = _warm_up()
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = quad_grid(n)
    blocks = tuple(opts.get("blocks") or generated_blocks_for(n))
    src = GeneratedBlocks(model, grid, blocks, spill_dir=opts.get("spill"))
    ray = bool(opts.get("ray"))
    if ray:
        import ray as _ray

        if opts.get("address"):
            _ray.init(address=opts["address"], include_dashboard=False)
        else:
            _ray.init(num_cpus=int(opts.get("workers") or 2), include_dashboard=False)
    t0 = time.perf_counter()
    every = opts.get("checkpoint_every")
    res = prune_blocks(src, _speed_predicate, ray=ray, checkpoint=opts.get("checkpoint"),
                       checkpoint_every=600.0 if every is None else float(every))
    prune_s = time.perf_counter() - t0
    cpus = None
    if ray:
        cpus = int(_ray.cluster_resources().get("CPU", 0))
        _ray.shutdown()
    peak = _rss()
    halo_cells = sum(int(np.prod(np.subtract(*src.halo(b.index)[::-1]))) for b in src.blocks)
    out: dict[str, Any] = {
        "kind": "generated", "n": n, "vertices": grid.n_cells, "blocks": list(blocks),
        "n_blocks": len(src.blocks), "ray": ray, "ray_cpus": cpus, "prune_s": prune_s,
        "rounds": res.rounds, "solves": res.solves, "generated_in_driver": src.generated,
        "spill_reads_in_driver": src.spill_reads, "halo_ratio": halo_cells / grid.n_cells,
        "alive": int(np.count_nonzero(res.level == -1)), "baseline_rss_bytes": base,
        "peak_rss_bytes": peak,
        "driver_state_bytes_per_vertex": (res.level.itemsize
                                          + res.alive.itemsize * res.alive.shape[1]),
        "us_per_vertex": prune_s / grid.n_cells * 1e6}
    if opts.get("compare"):
        ref_level = np.load(Path(work) / "level.npy")
        ref_edge = np.load(Path(work) / "alive_edge.npy")
        out["identical"] = bool(np.array_equal(res.level, ref_level)
                                and np.array_equal(res.alive_edge(model.n_actions), ref_edge))
    out["peak_rss_bytes_per_vertex"] = (peak - base) / grid.n_cells
    return out


def _probe_row(n: int, opts: dict[str, Any]) -> dict[str, Any]:
    """One block of the ``n`` layout, generated and solved once on the initial state (the
    first round's work per block), for extrapolating sizes too large to run here."""
    from safe_explore.graphs.block_generate import GeneratedBlocks
    from safe_explore.graphs.block_solve import TOP, solve_block

    _warm_up()
    model = quadrotor_linear_model(QuadrotorParams(dt=0.3))
    grid = quad_grid(n)
    blocks = tuple(opts.get("blocks") or generated_blocks_for(n))
    src = GeneratedBlocks(model, grid, blocks)
    b = src.blocks[len(src.blocks) // 2]  # an inner block (largest halo)
    t0 = time.perf_counter()
    lo, hi, out = src.arrays(b.index)
    gen_s = time.perf_counter() - t0
    h0, h1 = src.block_halo(b.index)
    hshape = tuple(int(y - x) for x, y in zip(h0, h1, strict=True))
    hb = Block(0, h0, h1)
    halo = np.where(block_envelope(grid, hb, _speed_predicate).reshape(hshape),
                    np.int32(TOP), np.int32(0))
    env = block_envelope(grid, b, _speed_predicate)
    t0 = time.perf_counter()
    solve_block(lo, hi, out, env, b.start, b.stop, h0, halo)
    solve_s = time.perf_counter() - t0
    return {"kind": "probe", "n": n, "vertices": grid.n_cells, "blocks": list(blocks),
            "n_blocks": len(src.blocks), "block_cells": b.n_cells,
            "halo_cells": int(np.prod(hshape)), "generate_s": gen_s, "solve_s": solve_s,
            "peak_rss_bytes": _rss()}


def _run(kind: str, n: int, work: str, ray: bool = False,
         opts: dict[str, Any] | None = None) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--row", kind, str(n), work] + (["--ray"] if ray else [])
    if opts is not None:
        cmd += ["--opts", json.dumps(opts)]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"row {kind} n={n} failed:\n{res.stderr[-4000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_size(n: int, ray: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench_blocked_") as work:
        inmem = _run("inmem", n, work)
        _run("write", n, work)
        store = _run("store", n, work)
        out = {"n": n, "vertices": n ** 4, "inmem": inmem, "store": store}
        if ray:
            out["ray"] = _run("store", n, work, ray=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="n = 18 only (1.0e5 vertices)")
    ap.add_argument("--full", action="store_true", help="also n = 56 and 72 (slow, GBs)")
    ap.add_argument("--ray", action="store_true", help="also the store pruned by Ray tasks")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    ap.add_argument("--generated", action="store_true",
                    help="only the rows of blocks generated inside each solve (nothing "
                         "stored): --n/--vertices, --ray, --workers, --address, --spill, "
                         "--checkpoint, --compare, --probe")
    ap.add_argument("--n", type=int, help="--generated: cells per axis (n^4 vertices)")
    ap.add_argument("--vertices", type=float,
                    help="--generated: about this many vertices (n = round(V^(1/4)))")
    ap.add_argument("--blocks", help="--generated: block counts, e.g. 8,8,4,4 "
                                     "(default: generated_blocks_for(n))")
    ap.add_argument("--workers", type=int, default=2, help="--ray: local Ray CPUs")
    ap.add_argument("--address", help="--ray: connect to this cluster (e.g. auto)")
    ap.add_argument("--spill", metavar="DIR", help="--generated: spill blocks here")
    ap.add_argument("--checkpoint", metavar="DIR",
                    help="--generated: checkpoint here (the halo pass and the rounds, "
                         "mid-round too); rerun the same command to resume from it")
    ap.add_argument("--checkpoint-every", type=float, metavar="S",
                    help="--checkpoint: seconds between saves in the halo pass and within "
                         "a round (default 600; each round's end is always saved)")
    ap.add_argument("--compare", action="store_true",
                    help="--generated: also prune in memory and compare bit for bit")
    ap.add_argument("--probe", action="store_true",
                    help="--generated: only time one block's generation and first solve")
    ap.add_argument("--row", nargs=3, metavar=("KIND", "N", "DIR"), help=argparse.SUPPRESS)
    ap.add_argument("--opts", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.row is not None:
        kind, n, work = args.row[0], int(args.row[1]), args.row[2]
        opts = json.loads(args.opts) if args.opts else {}
        if kind == "generated":
            print(json.dumps(_generated_row(n, work, opts)))
        elif kind == "probe":
            print(json.dumps(_probe_row(n, opts)))
        else:
            print(json.dumps(_row(kind, n, work, args.ray)))
        return 0
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    if args.generated:
        return _main_generated(args, argv, started, t_start)
    sizes = [18] if args.quick else [32] + ([56, 72] if args.full else [])
    results = [bench_size(n, args.ray) for n in sizes]
    rows = []
    identical = True
    for r in results:
        n, im, st = r["n"], r["inmem"], r["store"]
        rows.append(row(f"inmem_peak_rss_B_per_vertex_n{n}", im["peak_rss_bytes_per_vertex"],
                        "B"))
        rows.append(row(f"store_peak_rss_B_per_vertex_n{n}", st["peak_rss_bytes_per_vertex"],
                        "B"))
        rows.append(row(f"store_rss_ratio_n{n}", (st["peak_rss_bytes"] - st["baseline_rss_bytes"])
                        / (im["peak_rss_bytes"] - im["baseline_rss_bytes"]), "x"))
        rows.append(row(f"inmem_prune_s_n{n}", im["prune_s"], "s"))
        rows.append(row(f"store_prune_s_n{n}", st["prune_s"], "s"))
        rows.append(row(f"store_rounds_n{n}", st["rounds"], f"solves {st['solves']}"))
        identical &= st["identical"]
        if "ray" in r:
            rows.append(row(f"ray_prune_s_n{n}", r["ray"]["prune_s"], "s"))
            identical &= r["ray"]["identical"]
    rows.append(row("identical_all", int(identical), "bool"))
    print_table(rows)
    return finish("bench_blocked", rows, args, argv, started, MACHINE_FIELDS,
                  {"sizes": results}, t_start=t_start)


def _main_generated(args: Any, argv: list[str] | None, started: Any, t_start: float) -> int:
    if args.n is not None and args.vertices is not None:
        raise SystemExit("give --n or --vertices, not both")
    n = args.n if args.n is not None else (round(args.vertices ** 0.25) if args.vertices
                                           else (18 if args.quick else 32))
    if n < 4:
        raise SystemExit(f"--n must be >= 4, got {n}")
    blocks = [int(x) for x in args.blocks.split(",")] if args.blocks else None
    opts = {"blocks": blocks, "ray": bool(args.ray), "workers": args.workers,
            "address": args.address, "spill": args.spill, "checkpoint": args.checkpoint,
            "checkpoint_every": args.checkpoint_every, "compare": bool(args.compare)}
    rows = []
    details: dict[str, Any] = {"n": n, "vertices": n ** 4, "options": opts}
    with tempfile.TemporaryDirectory(prefix="bench_blocked_") as work:
        if args.probe:
            p = _run("probe", n, work, opts=opts)
            details["probe"] = p
            rows.append(row(f"probe_generate_s_n{n}", p["generate_s"],
                            f"s for {p['block_cells']:.3g} cells"))
            rows.append(row(f"probe_solve_s_n{n}", p["solve_s"],
                            f"s, halo box {p['halo_cells']:.3g} cells"))
        else:
            if args.compare:
                details["inmem"] = _run("inmem", n, work)
            g = _run("generated", n, work, opts=opts)
            details["generated"] = g
            tag = ("ray" if args.ray else "local") + f"_n{n}"
            rows.append(row(f"generated_prune_s_{tag}", g["prune_s"], "s"))
            rows.append(row(f"generated_us_per_vertex_{tag}", g["us_per_vertex"], "us"))
            rows.append(row(f"generated_rounds_{tag}", g["rounds"], f"solves {g['solves']}"))
            rows.append(row(f"generated_driver_peak_rss_B_per_vertex_{tag}",
                            g["peak_rss_bytes_per_vertex"], "B"))
            rows.append(row(f"generated_halo_ratio_{tag}", g["halo_ratio"], "x"))
            if "identical" in g:
                rows.append(row("identical_all", int(g["identical"]), "bool"))
    print_table(rows)
    return finish("bench_blocked", rows, args, argv, started, MACHINE_FIELDS, details,
                  t_start=t_start)


if __name__ == "__main__":
    raise SystemExit(main())
