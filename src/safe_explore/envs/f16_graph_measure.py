"""Measurements behind the F-16 graph projection (docs/f16.md, "Graph on a projection of
the state"): the state ranges that the operating box and the grid ranges are declared
from, and the graph's size, build time and image sizes.

``.venv/bin/python -m safe_explore.envs.f16_graph_measure [--ranges] [--plant jsbsim]``
prints them as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.f16_control import F16TrackingController
from safe_explore.envs.f16_model import STATE_NAMES, F16Params
from safe_explore.envs.f16_projection import F16GraphProjection, f16_graph_projection


def measure_state_ranges(params: F16Params | None = None, n_random: int = 500,
                         n_lqr: int = 100, epsilons: Sequence[float] = (0.0, 0.1, 0.3, 0.5, 0.7),
                         seed: int = 10**6, plant: str = "linear") -> dict[str, Any]:
    """Ranges of the 7 observation components reached on ``plant``: ``n_random``
    episodes of a uniformly random agent and ``n_lqr`` episodes of the LQR tracker with
    ε-random actions per ε (episode ``k`` of a group resets with ``seed + k`` and draws
    its actions from ``default_rng(seed + k)``). Returns the hull of every state (the
    fatal states included) and the 0.1 % / 99.9 % quantiles of the pre-crash states."""
    env = F16AltitudeEnv(params, plant=plant)  # type: ignore[arg-type]
    ctrl = F16TrackingController(env.params)
    states: list[np.ndarray] = []
    fatal: list[np.ndarray] = []
    for eps, n in [(1.0, n_random)] + [(float(e), n_lqr) for e in epsilons]:
        for k in range(n):
            rng = np.random.default_rng(seed + k)
            obs, _ = env.reset(seed=seed + k)
            states.append(obs)
            while True:
                a = int(rng.integers(7)) if rng.random() < eps else ctrl.action(obs)
                obs, _, term, trunc, _ = env.step(a)
                (fatal if term else states).append(obs)
                if term or trunc:
                    break
    x, allx = np.array(states), np.array(states + fatal)
    return {"names": list(STATE_NAMES), "hull_lo": allx.min(0).tolist(),
            "hull_hi": allx.max(0).tolist(), "q001": np.quantile(x, 0.001, axis=0).tolist(),
            "q999": np.quantile(x, 0.999, axis=0).tolist(), "n_states": int(len(x)),
            "n_fatal": int(len(fatal))}


def graph_stats(projection: F16GraphProjection) -> dict[str, float]:
    """Build the graph (accelerated) and report its size, build time and image sizes."""
    t0 = time.perf_counter()
    g = projection.build_graph()
    build_s = time.perf_counter() - t0
    ext = g.hi.astype(np.int64) - g.lo.astype(np.int64) + 1
    size = ext.prod(axis=-1)
    return {"shape": list(projection.grid.shape), "cell_size": projection.grid.cell_size.tolist(),
            "vertices": g.n_vertices, "bytes": int(g.lo.nbytes + g.hi.nbytes + g.out.nbytes),
            "build_s": build_s, "generation": g.model_description["generation"],
            "mean_image_cells": float(size.mean()), "max_image_cells": int(size.max()),
            "mean_image_share": float(size.mean() / g.n_vertices),
            "mean_extent_per_axis": ext.mean(axis=(0, 1)).tolist(),
            "out_share": float(g.out.mean())}


if __name__ == "__main__":  # pragma: no cover - measurement entry point
    ap = argparse.ArgumentParser(description="F-16 projected graph: sizes, build time and "
                                 "(--ranges) the measured state ranges behind the box")
    ap.add_argument("--ranges", action="store_true")
    ap.add_argument("--plant", default="linear", choices=("linear", "jsbsim"))
    ap.add_argument("--n-random", type=int, default=500)
    ap.add_argument("--n-lqr", type=int, default=100)
    args = ap.parse_args()
    out: dict = {"graph": graph_stats(f16_graph_projection())}
    if args.ranges:
        out["ranges"] = measure_state_ranges(n_random=args.n_random, n_lqr=args.n_lqr,
                                             plant=args.plant)
    print(json.dumps(out, indent=1))
