"""Fatal episodes and stuck steps of filters on the continuous planar quadrotor's figure-8
under continuous stress proposals at the 16 vertices of the declared bounds
(docs/planar_quadrotor.md, "Continuous backups with the full table").

Usage: ``python benchmarks/measure_planar_continuous.py FILTER AGENT SEEDS [STEPS]
[TABLE] [SETTINGS]``: ``FILTER`` a ``make_filter`` name (``none`` unfiltered), ``AGENT``
``random``, ``sticky`` or ``adversarial`` (:mod:`safe_explore.agents.continuous`; the
adversary aims 10 periods ahead on a 5x5 input lattice) or ``lqr`` (``quadrotor-constraints``'
LQR tracker of the figure-8 reference), ``SEEDS`` e.g. ``100-103`` or
``9000``, ``STEPS`` per episode (default 300), ``TABLE`` the env's ``backup_table``
(default ``full``: ``safe_explore/PlanarQuadrotorContinuous-v0``), ``SETTINGS`` a Python
dict literal of preset overrides (e.g. ``"{'min_backup': 12}"``). One episode per vertex
and seed: reset seed ``10_000 · seed``, filter and agent seeded ``seed``. Prints one line:
episodes, fatal episodes, fatal steps outside ``stuck``, stuck steps, steps, mean
intervention ‖u − u_p‖₂ and decision ms p50 / p99 (wall, after each episode's first).
"""

from __future__ import annotations

import ast
import sys

import numpy as np

from safe_explore.agents.continuous import (
    ContinuousAdversarialAgent,
    ContinuousRandomAgent,
    ContinuousStickyAgent,
)
from safe_explore.envs.planar_quadrotor import (
    PlanarQuadrotorEnv,
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.experiments.quadrotor_constraints import LqrTracker
from safe_explore.filters.factory import make_filter
from safe_explore.filters.wrapper import SafetyFilterWrapper


def agent_for(kind: str, env: PlanarQuadrotorEnv, seed: int):
    """A continuous stress agent (module docstring)."""
    assert env.input_box is not None
    if kind == "random":
        return ContinuousRandomAgent(env.input_box, seed=seed)
    if kind == "sticky":
        return ContinuousStickyAgent(env.input_box, seed=seed)
    if kind == "adversarial":
        return ContinuousAdversarialAgent(env.input_box, env.nearest_hazard,
                                          lambda s, u: env.nominal_next_positions(s, u, 10),
                                          grid=5)
    if kind == "lqr":
        return LqrTracker(env.safety_spec())
    raise ValueError(f"unknown agent {kind!r}; choose random, sticky, adversarial or lqr")


def seeds_of(text: str) -> list[int]:
    """``"100-103"`` -> [100, 101, 102, 103]; ``"7,9"`` -> [7, 9]."""
    if "-" in text:
        a, b = (int(v) for v in text.split("-"))
        return list(range(a, b + 1))
    return [int(v) for v in text.split(",")]


def measure(filt: str, kind: str, seeds: list[int], steps: int = 300, table: str = "full",
            settings: dict | None = None) -> dict:
    """The counts of the module docstring over 16 vertices × ``seeds``."""
    tot = {"episodes": 0, "fatal": 0, "fatal_guarded": 0, "stuck": 0, "steps": 0}
    mag, ms = 0.0, []
    for scn in planar_quadrotor_vertex_scenarios():
        for seed in seeds:
            env = PlanarQuadrotorEnv(max_steps=steps, backup_table=table)
            spec = env.safety_spec()
            wrapped = SafetyFilterWrapper(env, make_filter(filt, spec, settings, seed=seed)
                                          if filt != "none" else make_filter("none", spec))
            agent = agent_for(kind, env, seed)
            obs, info = wrapped.reset(seed=10_000 * seed, options={"scenario": scn})
            done, fatal, first = False, False, True
            while not done:
                u = agent.act(obs, info) if kind == "lqr" else agent.act(obs)
                obs, _, term, trunc, info = wrapped.step(u)
                dec = info["safety"]
                if not first:
                    ms.append(float(dec["decision_ms"]))
                first = False
                mag += float(dec["intervention"])
                tot["steps"] += 1
                tot["stuck"] += dec["mode"] == "stuck"
                tot["fatal_guarded"] += bool(info["fatal"]) and dec["mode"] != "stuck"
                fatal = fatal or bool(info["fatal"])
                done = term or trunc
            tot["episodes"] += 1
            tot["fatal"] += int(fatal)
    tot["intervention_mean"] = round(mag / max(tot["steps"], 1), 4)
    tot["ms_p50"] = round(float(np.percentile(ms, 50)), 2) if ms else None
    tot["ms_p99"] = round(float(np.percentile(ms, 99)), 2) if ms else None
    return tot


def main(argv: list[str]) -> None:
    """Run the episodes named by ``argv`` (module docstring) and print one line."""
    filt, kind, seed_arg = argv[:3]
    steps = int(argv[3]) if len(argv) > 3 else 300
    table = argv[4] if len(argv) > 4 else "full"
    settings = ast.literal_eval(argv[5]) if len(argv) > 5 else None
    out = measure(filt, kind, seeds_of(seed_arg), steps, table, settings)
    print(filt, kind, seed_arg, steps, table, settings or "", out, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
