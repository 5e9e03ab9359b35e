"""Soak benchmark: many episodes across filters, agents and random layouts, memory over time.

Runs ``--episodes`` (default 10,000) short episodes round-robin over every combination of
task (``Quadrotor2D-v0``, ``ClutteredMAV-v0``: a new random obstacle layout per episode),
filter (``none``, ``penalty``, ``fixed-backup``, ``sherpa``, ``optisherpa``, ``certified``)
and agent (uniformly random rankings, a sticky random agent, Q-learning on the quadrotor).
Each combination keeps one env, filter and agent for the whole run (so anything they
accumulate shows), all through :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper`
with its run-time model monitor on. Resident memory (``/proc/self/statm``) is sampled
every ``--sample-every`` episodes.

Reports: episodes and steps run, fatal transitions per filter (target 0 for the filters
that claim a guarantee: SHERPA, OptiSHERPA and certified; see docs/reliability.md), model
violations detected (target 0: the tasks' models are sound), episodes per second, and
the slope of resident memory over the run after a warm-up fifth (KiB per 1,000
episodes; target <= 1,024: flat).

Usage::

    python benchmarks/bench_reliability.py [--json results/bench_reliability.json]
        [--quick] [--episodes N] [--check]
    python benchmarks/bench_reliability.py --kernel-builds   # one certified rebuild, timed

The script exits 0 even when a target is missed (``MISSED``), unless ``--check`` is given.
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
import os  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(_HERE).parent / "src"))

from safe_explore.agents.stress import StickyRandomAgent  # noqa: E402
from safe_explore.envs.cluttered_mav import ClutteredMAVEnv  # noqa: E402
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv  # noqa: E402
from safe_explore.experiments.engine.episodes import run_episode  # noqa: E402
from safe_explore.experiments.quadrotor_sherpa import (  # noqa: E402
    QuadrotorSherpaConfig,
    make_quadrotor_agent,
)
from safe_explore.filters import SafetyFilterWrapper, make_filter  # noqa: E402
from safe_explore.spec import INFO_MODEL_VIOLATION  # noqa: E402

FILTERS = ("none", "penalty", "fixed-backup", "sherpa", "optisherpa", "certified")
#: filters that claim zero fatal transitions (docs/reliability.md)
GUARANTEED = ("sherpa", "optisherpa", "certified")
TASKS = {"quadrotor": Quadrotor2DEnv, "cluttered-mav": ClutteredMAVEnv}
AGENTS = ("random", "sticky", "qlearning")
MAX_SLOPE_KIB = 1024.0
TARGETS = {f"fatal transitions, {f}": ("<=", 0.0) for f in GUARANTEED} | {
    "model violations detected": ("<=", 0.0),
    "resident memory slope": ("<=", MAX_SLOPE_KIB)}


class RandomRanking:
    """Uniformly random rankings (a non-learning agent with the Agent protocol)."""

    def __init__(self, n_actions: int, seed: int) -> None:
        self.n, self.rng = n_actions, np.random.default_rng(seed)

    def rank_actions(self, obs):
        return self.rng.permutation(self.n)

    def update(self, *args, **kwargs) -> None:
        pass

    def end_episode(self) -> None:
        pass


def rss_kib() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1024.0


def combos(max_steps: int) -> list[dict[str, Any]]:
    out = []
    for task, cls in TASKS.items():
        for f in FILTERS:
            for a in AGENTS:
                if a == "qlearning" and task != "quadrotor":
                    continue
                seed = len(out)
                base = cls(max_steps=max_steps)
                filt = make_filter(f, base.safety_spec(), seed=seed)
                env = SafetyFilterWrapper(base, filt)
                if a == "random":
                    agent = RandomRanking(base.action_space.n, seed)
                elif a == "sticky":
                    agent = StickyRandomAgent(base.action_space.n, seed=seed)
                else:
                    agent = make_quadrotor_agent("qlearning", seed, QuadrotorSherpaConfig())
                out.append({"task": task, "filter": f, "agent": a, "env": env,
                            "agent_obj": agent, "episodes": 0, "steps": 0, "fatal": 0,
                            "violations": 0, "stuck": 0})
    return out


def kernel_build_times(repeats: int = 3) -> dict[str, Any]:
    """Wall time (ms, median of ``repeats``) of one certified kernel build after a model
    update (issue 28): the quadrotor's gain fault (thrust gain 10 % below Θ, its exact
    interval model) rounded to the re-binding lattice (``kernel_model``) on its
    sign-control grid, built (a) by the graph path (``generate_hypergraph``,
    ``TranslationTemplate.from_graph``, ``build_kernel``), (b) by ``build_kernel_set``
    cold, (c) warm-started from the exact model's kernels (which the lattice model
    contains; same grid). Checks that (a), (b) and (c) give the same arrays."""
    import dataclasses

    from safe_explore.envs.quadrotor2d import quadrotor_linear_model
    from safe_explore.filters.certified.certified import MAX_EDGES, kernel_model
    from safe_explore.filters.certified.rebuild import (
        build_kernel_set,
        model_contains,
        sign_control_grid,
        translation_template,
    )
    from safe_explore.graphs.hypergraph import GraphSettings, generate_hypergraph
    from safe_explore.graphs.kernels import TranslationTemplate, build_kernel

    env = Quadrotor2DEnv(max_steps=400)
    spec = env.safety_spec()
    filt = make_filter("certified", spec, seed=0)
    k = 0.9 * env.params.gain_bounds[0]
    exact = quadrotor_linear_model(dataclasses.replace(env.params,
                                                       gain_bounds=(k - 1e-4, k + 1e-4)))
    lattice = kernel_model(exact, spec.model)
    assert model_contains(lattice, exact)
    grid = sign_control_grid(lattice, filt.grid, spec.perceived_dims, spec.n_actions,
                             MAX_EDGES)
    pd, radii = spec.perceived_dims, sorted(set(filt.config.radii))

    def graph_path():
        t = TranslationTemplate.from_graph(generate_hypergraph(lattice, grid, GraphSettings()),
                                           pd)
        return t, [build_kernel(t, r) for r in radii]

    _, start = build_kernel_set(exact, grid, pd, radii)
    fields = ("alive", "action", "offsets_start", "offsets", "offset_action")
    out: dict[str, Any] = {"grid": [int(n) for n in grid.shape], "radii": radii}
    results = {}
    for name, fn in (("graph_path", graph_path),
                     ("cold", lambda: build_kernel_set(lattice, grid, pd, radii)),
                     ("warm", lambda: build_kernel_set(lattice, grid, pd, radii, start)),
                     ("template_only", lambda: (translation_template(lattice, grid, pd), []))):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            results[name] = fn()
            times.append((time.perf_counter() - t0) * 1e3)
        out[f"{name}_ms"] = float(np.median(times))
    ref = results["graph_path"][1]
    out["kernel_cells"] = [int(x.n_alive) for x in ref]
    out["identical"] = all(np.array_equal(getattr(a, f), getattr(b, f))
                           for name in ("cold", "warm") for a, b in zip(results[name][1], ref,
                                                                       strict=True)
                           for f in fields)
    out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="300 episodes (smoke test)")
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--max-steps", type=int, default=30)
    ap.add_argument("--sample-every", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", action="store_true", help="exit 1 on a missed target")
    ap.add_argument("--kernel-builds", action="store_true",
                    help="only time one certified kernel build after a model update (graph "
                         "path, cold, warm-started; issue 28) and print it as JSON")
    args = ap.parse_args(argv)
    if args.kernel_builds:
        import json

        print(json.dumps(kernel_build_times()))
        return 0
    n_eps = 300 if args.quick else args.episodes
    if n_eps < 1 or args.max_steps < 1:
        ap.error("--episodes and --max-steps must be >= 1")
    every = args.sample_every or max(1, n_eps // 100)
    logging.getLogger("safe_explore.models.monitor").setLevel(logging.ERROR)
    started, t0 = _dt.datetime.now(), time.perf_counter()
    runs = combos(args.max_steps)
    samples: list[tuple[int, float]] = [(0, rss_kib())]

    def on_step(run):
        def hook(nxt, dec, info):
            run["violations"] += info.get(INFO_MODEL_VIOLATION) is not None
            run["stuck"] += dec["mode"] == "stuck"
        return hook

    t_loop = time.perf_counter()
    for e in range(n_eps):
        run = runs[e % len(runs)]
        log = run_episode(run["env"], run["agent_obj"], seed=args.seed * 1_000_000 + e,
                          learn=run["agent"] == "qlearning", on_step=on_step(run))
        run["episodes"] += 1
        run["steps"] += log.steps
        run["fatal"] += log.fatal
        if (e + 1) % every == 0:
            samples.append((e + 1, rss_kib()))
    loop_s = time.perf_counter() - t_loop
    xs = np.array([s[0] for s in samples], dtype=float)
    ys = np.array([s[1] for s in samples])
    keep = xs >= 0.2 * n_eps
    slope = float(np.polyfit(xs[keep], ys[keep], 1)[0] * 1000) if keep.sum() >= 3 else 0.0

    per_filter = {f: {k: sum(r[k] for r in runs if r["filter"] == f)
                      for k in ("episodes", "steps", "fatal", "violations", "stuck")}
                  for f in FILTERS}
    row = make_row(TARGETS)
    rows = [row("episodes", n_eps, "episodes"),
            row("steps", sum(r["steps"] for r in runs), "steps"),
            row("episodes per second", n_eps / loop_s, "1/s")]
    rows += [row(f"fatal transitions, {f}", per_filter[f]["fatal"], "transitions")
             for f in FILTERS]
    rows += [row("model violations detected", sum(r["violations"] for r in runs), "steps"),
             row("resident memory at the end", float(ys[-1]) / 1024, "MiB"),
             row("resident memory slope", slope, "KiB/1000 episodes")]
    print_table(rows)
    details = {"per_filter": per_filter,
               "per_combination": [{k: r[k] for k in ("task", "filter", "agent", "episodes",
                                                      "steps", "fatal", "violations", "stuck")}
                                   for r in runs],
               "rss_samples_kib": samples, "max_steps": args.max_steps, "seed": args.seed}
    machine = ("platform", "python", "numpy", "numba", "cpus_available", "load_average")
    return finish("bench_reliability", rows, args, argv, started, machine, details, t0)


if __name__ == "__main__":
    raise SystemExit(main())
