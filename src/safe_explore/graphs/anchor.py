"""Correctness anchor: the double integrator's viability kernel (docs/methods.md §6).

``x'' = u``, ``|u| ≤ u_max``, envelope ``|x| ≤ 1``, ``|v| ≤ v_max``. The continuous-time
viability kernel inside the box is

    K = { (x, v) : -1 ≤ x + v|v| / (2 u_max) ≤ 1 }

(brake at full thrust towards the wall you are moving to). docs/methods.md §6 writes the second
inequality as ``x − v|v|/(2 u_max) ≥ −1``, which is a sign slip: it would exclude, e.g.,
``x = −1, v > 0`` (moving away from the left wall), which is plainly viable, and the
pruned graph would then not be an inner approximation. This module uses the form above.

Area of ``K`` (with ``V = min(v_max, 2 sqrt(u_max))``): ``2 (2 V − V³ / (6 u_max))``.

Discretisation margin. The graph checks the envelope at sample times only. A trajectory
whose samples stay in ``|x| ≤ 1`` can peak between two samples by at most
``u_max dt² / 8`` above the nearest sample (at the peak ``v = 0`` and ``|x''| ≤ u_max``),
and the smallest possible peak from ``(x, v)`` is ``x + v|v| / (2 u_max)``. Hence every
state from which the sampled constraint can be kept forever satisfies
``|x + v|v|/(2 u_max)| ≤ 1 + u_max dt² / 8`` (velocity is monotone between samples, so
``|v| ≤ v_max`` needs no margin). A surviving cell centre outside this inflated kernel is
a *violation* (there must be none: the pruned graph is an inner approximation).

Grids and time steps (project choice): the graph's over-approximation costs about one
cell per step, so the time step must shrink more slowly than the cells for the pruned set
to converge: ``dt = dt_scale · sqrt(h_x)`` by default.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import cell_centers
from safe_explore.interval import widen
from safe_explore.models.linear import LinearIntervalModel

from .hypergraph import GraphSettings, Method, generate_hypergraph
from .pruning import PrunedGraph, envelope_from_predicate, prune


def double_integrator_model(dt: float, u_max: float = 1.0, n_actions: int = 5,
                            disturbance: float = 0.0) -> LinearIntervalModel:
    """Exact discretisation ``x' = x + dt v + dt²/2 u``, ``v' = v + dt u`` (+ ``[-w, w]``).

    Actions: ``n_actions`` evenly spaced values in ``[-u_max, u_max]`` (both ends included).
    The interval matrices contain the real ``dt`` and ``dt²/2``; ``disturbance`` ``w`` adds
    ``[-w, w]`` to both components (acceleration disturbance integrated over a step is
    ``dt²/2·w, dt·w``: pass ``w`` already scaled if you mean that).
    """
    if not dt > 0 or not u_max > 0:
        raise ValueError("dt and u_max must be positive")
    if n_actions < 2:
        raise ValueError("n_actions must be >= 2 (the actions include -u_max and u_max)")
    if disturbance < 0:
        raise ValueError("disturbance must be non-negative")
    d_lo, d_hi = widen(np.array(dt), np.array(dt))
    q_lo, q_hi = widen(np.array(0.5 * dt * dt), np.array(0.5 * dt * dt))
    A_lo = np.array([[1.0, d_lo], [0.0, 1.0]])
    A_hi = np.array([[1.0, d_hi], [0.0, 1.0]])
    B_lo = np.array([[q_lo], [d_lo]])
    B_hi = np.array([[q_hi], [d_hi]])
    c = np.full(2, float(disturbance))
    actions = np.linspace(-u_max, u_max, n_actions).reshape(-1, 1)
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, -c, c, actions, dt)


def kernel_area(u_max: float = 1.0, v_max: float = 1.5) -> float:
    """Area of the analytic kernel ``K`` inside ``|x| ≤ 1, |v| ≤ v_max``."""
    vv = min(v_max, 2.0 * np.sqrt(u_max))
    return float(2.0 * (2.0 * vv - vv ** 3 / (6.0 * u_max)))


def in_kernel(points: np.ndarray, u_max: float = 1.0, v_max: float = 1.5,
              margin: float = 0.0) -> np.ndarray:
    """Whether points ``(N, 2)`` (x, v) lie in ``K`` inflated by ``margin`` in ``x``."""
    x, v = points[:, 0], points[:, 1]
    s = x + v * np.abs(v) / (2.0 * u_max)
    return (np.abs(s) <= 1.0 + margin) & (np.abs(x) <= 1.0) & (np.abs(v) <= v_max)


def double_integrator_grid(n: int, v_max: float = 1.5) -> Grid:
    """``n × n`` cells exactly covering ``[-1, 1] × [-v_max, v_max]``."""
    if n < 2:
        raise ValueError("grid needs at least 2 cells per axis")
    return Grid(np.array([-1.0, -v_max]), np.array([2.0 / n, 2.0 * v_max / n]), (n, n))


def double_integrator_pruned(n: int, u_max: float = 1.0, v_max: float = 1.5,
                             n_actions: int = 5, dt: float | None = None,
                             dt_scale: float = 1.5, disturbance: float = 0.0,
                             method: Method = "accelerated"
                             ) -> tuple[PrunedGraph, dict[str, Any]]:
    """Build and prune the anchor graph on an ``n × n`` grid; returns ``(pruned, timings)``."""
    grid = double_integrator_grid(n, v_max)
    if dt is None:
        dt = dt_scale * float(np.sqrt(grid.cell_size[0]))
    model = double_integrator_model(dt, u_max, n_actions, disturbance)
    t0 = time.perf_counter()
    graph = generate_hypergraph(model, grid, GraphSettings(method=method))
    t1 = time.perf_counter()
    # envelope |x| <= 1, |v| <= v_max is the whole grid (the grid covers it exactly)
    env = envelope_from_predicate(grid, lambda c: np.ones(c.shape[0], dtype=bool))
    pruned = prune(graph, env)
    t2 = time.perf_counter()
    return pruned, {"dt": dt, "generate_s": t1 - t0, "prune_s": t2 - t1}


def double_integrator_kernel_study(grids: Sequence[int] = (51, 101, 201, 401),
                                   u_max: float = 1.0, v_max: float = 1.5,
                                   n_actions: int = 5, dt_scale: float = 1.5,
                                   disturbance: float = 0.0) -> list[dict[str, Any]]:
    """Pruned set vs the analytic kernel for each ``n × n`` grid (docs/methods.md §6 anchor).

    Per grid: ``fraction`` = surviving cell area / kernel area; ``kernel_cells_fraction`` =
    share of the cells whose centre is in ``K`` that survive; ``violations`` = surviving
    cell centres outside ``K`` inflated by the discretisation margin ``u_max dt²/8``
    (module docstring; must be 0); plus sizes, ``dt`` and wall times.
    """
    rows = []
    area = kernel_area(u_max, v_max)
    for n in grids:
        pruned, tm = double_integrator_pruned(int(n), u_max, v_max, n_actions,
                                              dt_scale=dt_scale, disturbance=disturbance)
        grid = pruned.graph.grid
        centres = cell_centers(grid)
        alive = pruned.alive_vertex
        margin = u_max * tm["dt"] ** 2 / 8.0
        inside = in_kernel(centres, u_max, v_max)
        viol = alive & ~in_kernel(centres, u_max, v_max, margin=margin + 1e-12)
        cell_area = float(np.prod(grid.cell_size))
        rows.append({
            "n": int(n), "cells": grid.n_cells, "dt": tm["dt"], "n_actions": n_actions,
            "kernel_area": area, "pruned_area": float(alive.sum() * cell_area),
            "fraction": float(alive.sum() * cell_area / area),
            "kernel_cells_fraction": float((alive & inside).sum() / max(1, inside.sum())),
            "surviving": int(alive.sum()), "violations": int(viol.sum()),
            "margin": margin, "max_level": pruned.max_level,
            "generate_s": tm["generate_s"], "prune_s": tm["prune_s"],
        })
    return rows
