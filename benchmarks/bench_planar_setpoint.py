"""Single-core benchmark of the planar quadrotor under setpoint actions (issue 23 item 3,
issue 24 item 5; docs/planar_quadrotor.md, "Setpoint actions").

1. The sound closed-loop model (``SetpointClosedLoopModel``, 5 control periods an agent
   step): box-steps per second under input boxes, point inputs and the setpoint table, and
   of its tube abstraction (the spec's model), best of ``REPEATS``.
2. Kernel existence on exact projections. The images of ``(x, ẋ, θ, θ̇)`` (likewise
   ``(z, ż, θ, θ̇)``, ``(ẋ, θ, θ̇)``) under the tube abstraction do not depend on the
   other components (the law reads only ``θ, θ̇`` and the setpoint; the plant's ``ẍ``
   only ``θ`` and the thrusts), except that the tube abstraction blows up a box whose
   other components leave their limits — which only removes cells. So the 6-D kernel on
   a product grid projects into the kernel of each projection on the same cells: an empty
   projection proves the 6-D kernel empty. Each projection's greatest viability kernel is
   computed with the library's graph machinery (``generate_hypergraph`` + ``prune``; the
   compact path needs a linear interval model, which this is not), the other components
   held at a point (``x = 0, z = 1``, speeds 0, level), every intermediate 20 ms box in the
   figure-8's limits. Reported: alive / cells, build seconds, the process's peak RSS.
3. SHERPA (``make_filter("sherpa", spec)``) on the figure-8 at the vertex scenarios under
   random, sticky and adversarial setpoint agents: fatal and stuck steps, decision p50/p99
   (wall). The certified filter's row says whether ``make_filter("certified", spec)``
   builds (today: refused, docs/planar_quadrotor.md).

4. ``--velocity`` (only this section): velocity setpoints (``setpoints="velocity"``,
   ``VelocityLinearModel``, docs "Velocity setpoints"). The agent-step map is one
   ``LinearIntervalModel`` whose horizontal ``(x, ẋ, θ, θ̇)`` / vertical ``(z, ż)`` blocks
   do not couple (the action table is their product), so the 6-D kernel is the product
   of the two sub-systems' kernels (exact, not a bound). Each kernel: the compact path
   (``compact_hypergraph`` + ``prune_compact``) over the sub-system's own table rows,
   the envelope the cells whose period-start boxes (every table row, every period) lie
   in the valid region ∩ the figure-8's box (``valid_boxes``). The 6-D row builds the
   product grid directly on the compact path (the issue-24 showcase: build s, peak RSS)
   and checks its alive count against the product of the sub-kernels. Also the model's
   box-steps/s and the point-state image widths against the sampled spread.

Usage::

    python benchmarks/bench_planar_setpoint.py [--json results/bench_planar_setpoint.json]
                                               [--quick] [--check] [--velocity]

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
import os  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

try:
    import safe_explore  # noqa: F401
except ImportError:  # running from a checkout without PYTHONPATH=src
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from safe_explore.envs.planar_quadrotor_params import (  # noqa: E402
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.envs.planar_quadrotor_setpoint import (  # noqa: E402
    SETPOINT_TABLE,
    PlanarQuadrotorSetpointEnv,
)
from safe_explore.geometry.grid import Grid  # noqa: E402
from safe_explore.graphs.hypergraph import GraphSettings, generate_hypergraph  # noqa: E402
from safe_explore.graphs.pruning import prune  # noqa: E402
from safe_explore.models.base import BoundingModel  # noqa: E402

N_BOXES = 20_000
REPEATS = 3
NAMES = ("x", "x_dot", "z", "z_dot", "theta", "theta_dot")
#: (control periods per agent step, projected components, cells per component, speed
#: range ±v of the velocity components): the grids tried (docs/planar_quadrotor.md). The
#: ``(z, ż)`` rows hold the attitude level at every step: a slice, not a projection bound
#: (``z̈`` depends on ``θ``); the others are exact projections (module docstring)
PROJECTIONS: list[tuple[Any, ...]] = [
    (5, (4, 5), (8, 8), 2.0), (5, (1, 4, 5), (8, 8, 8), 2.0),
    (5, (1, 4, 5), (16, 16, 16), 2.0), (5, (1, 4, 5), (8, 12, 12), 1.0),
    (5, (2, 3), (8, 16), 2.0), (5, (2, 3), (8, 24), 2.0),
    (5, (2, 3, 4, 5), (8, 12, 12, 12), 1.0), (5, (0, 1, 4, 5), (8, 16, 12, 12), 1.0),
    (5, (0, 1, 4, 5), (40, 16, 12, 12), 2.0), (5, (0, 1, 4, 5), (80, 16, 12, 12), 2.0),
    (20, (0, 1, 4, 5), (20, 16, 12, 12), 2.0), (20, (0, 1, 4, 5), (40, 16, 12, 12), 2.0),
    (20, (2, 3, 4, 5), (20, 16, 12, 12), 2.0), (20, (2, 3, 4, 5), (20, 24, 12, 12), 2.0),
    # 8 pieces of [a_lo, a_hi] instead of the default 4 (the 5th field: n_sub)
    (20, (0, 1, 4, 5), (40, 16, 12, 12), 2.0, 8), (20, (2, 3, 4, 5), (20, 24, 12, 12), 2.0, 8),
]
QUICK_PROJECTIONS = PROJECTIONS[:3]
FILTER_EPISODES = 2  # per agent kind, at the first vertex scenarios
AGENTS = ("random", "sticky", "adversarial")
TARGETS = {"closed_loop_input_box_steps_per_s": (">=", 1e5),
           "sherpa_decision_ms_p50": ("<=", 1.0), "sherpa_decision_ms_p99": ("<=", 10.0)}
row = make_row(TARGETS)


class Projection(BoundingModel):
    """``model`` on the components ``dims`` with the others held at the point ``fill``
    (an exact projection where the images of ``dims`` do not depend on the others)."""

    def __init__(self, model: BoundingModel, dims: tuple[int, ...], fill: np.ndarray):
        super().__init__(len(dims), model.actions, model.dt)
        self.model, self.dims, self.fill = model, list(dims), np.asarray(fill, dtype=float)

    def step_inputs(self, lo, hi, u_lo, u_hi):
        full_lo = np.tile(self.fill, (lo.shape[0], 1))
        full_hi = full_lo.copy()
        full_lo[:, self.dims], full_hi[:, self.dims] = lo, hi
        a, b = self.model.step_inputs(full_lo, full_hi, u_lo, u_hi)
        return a[:, self.dims].copy(), b[:, self.dims].copy()


def gain_sweep(omegas: tuple[float, ...] = (6, 8, 10, 12, 15, 20),
               zetas: tuple[float, ...] = (0.7, 0.9, 1.0)) -> list[dict[str, float]]:
    """The gain rule (docs/planar_quadrotor.md): per ``(ωn, ζ)``, ``kθ = ωn²``, ``kω = 2 ζ
    ωn``, the worst case over ``a ∈ {a_lo, 1, a_hi}`` of ``‖S M(a)⁵ S⁻¹‖∞`` (``S`` =
    diag(1/0.2, 1/1): the figure-8's attitude limits), sorted best first."""
    env = PlanarQuadrotorSetpointEnv()
    a_lo, a_hi = env.bounding_model.a_bounds
    d = env.params.dt
    scale = np.diag([1 / 0.2, 1.0])
    out = []
    for wn in omegas:
        for z in zetas:
            kt, kw = wn * wn, 2 * z * wn
            worst = 0.0
            for a in (a_lo, 1.0, a_hi):
                m = np.array([[1 - a * d * d * kt / 2, d - a * d * d * kw / 2],
                              [-a * d * kt, 1 - a * d * kw]])
                m5 = scale @ np.linalg.matrix_power(m, 5) @ np.linalg.inv(scale)
                worst = max(worst, float(np.abs(m5).sum(axis=1).max()))
            out.append({"omega_n": wn, "zeta": z, "k_theta": kt, "k_omega": kw,
                        "norm_M5": worst})
    return sorted(out, key=lambda r: r["norm_M5"])


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_model(n: int, repeats: int) -> dict[str, Any]:
    """Box-steps (agent periods) per second of the closed loop and of its tube."""
    env = PlanarQuadrotorSetpointEnv()
    model, tube = env.bounding_model, env.tube_model
    rng = np.random.default_rng(0)
    c = rng.uniform([-2, -2, 0, -2, -0.2, -1], [2, 2, 2, 2, 0.2, 1], (n, 6))
    w = rng.uniform(0, 1, (n, 6)) * np.array([0.1, 0.1, 0.1, 0.1, 0.02, 0.2])
    lo, hi = c - w / 2, c + w / 2
    ulo = rng.uniform(-1, 0.9, (n, 2))
    uhi = ulo + 0.1
    a = rng.integers(0, model.n_actions, n)
    model.step_inputs(lo[:10], hi[:10], ulo[:10], uhi[:10])  # compile / load the cache
    t_box = best_of(lambda: model.step_inputs(lo, hi, ulo, uhi), repeats)
    t_pt = best_of(lambda: model.step_inputs(lo, hi, ulo, ulo), repeats)
    t_arr = best_of(lambda: model.step_arrays(lo, hi, a), repeats)
    t_tube = best_of(lambda: tube.step_arrays(lo, hi, a), repeats)
    plo, phi = model.step_inputs(c, c, ulo, ulo)
    width = (phi - plo).mean(axis=0)
    return {"n_boxes": n, "input_box_steps_per_s": n / t_box,
            "point_input_steps_per_s": n / t_pt, "table_steps_per_s": n / t_arr,
            "tube_table_steps_per_s": n / t_tube,
            "point_width": dict(zip(NAMES, width.tolist(), strict=True))}


def projection_kernel(periods: int, dims: tuple[int, ...], cells: tuple[int, ...],
                      vmax: float, n_sub: int = 4) -> dict[str, Any]:
    """The greatest viability kernel of one projection (module docstring, item 2);
    ``n_sub``: pieces of ``I_nom/I_yy``'s interval in the model."""
    env = PlanarQuadrotorSetpointEnv(periods=periods, n_sub=n_sub)
    lo = np.array([-2.0, -vmax, 0.0, -vmax, -0.2, -1.0])
    hi = np.array([2.0, vmax, 2.0, vmax, 0.2, 1.0])
    d = list(dims)
    grid = Grid(lo[d].copy(), (hi[d] - lo[d]) / np.asarray(cells, dtype=float), cells)
    model = Projection(env.tube_model, dims, np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    t0 = time.perf_counter()
    graph = generate_hypergraph(model, grid, GraphSettings(method="standard"))
    t1 = time.perf_counter()
    pruned = prune(graph, np.ones(grid.n_cells, dtype=bool))
    t2 = time.perf_counter()
    return {"periods": periods, "dims": [NAMES[k] for k in dims], "cells": list(cells),
            "vmax": vmax, "n_sub": n_sub, "alive": int(pruned.alive_vertex.sum()),
            "n_cells": grid.n_cells,
            "n_actions": model.n_actions, "generate_s": t1 - t0, "prune_s": t2 - t1,
            "peak_rss_mb": _rss_mb()}


#: velocity setpoints: (periods, components, cells) of the sub-system kernels tried, in
#: the order of the grid rule (docs): the vertical and the velocity/attitude projection
#: first, then positions at the attitude resolution where those live
VELOCITY_KERNELS: list[tuple[int, tuple[int, ...], tuple[int, ...]]] = [
    (5, (2, 3), (10, 20)), (5, (2, 3), (20, 28)), (5, (2, 3), (40, 28)),
    (5, (1, 4, 5), (24, 16, 16)), (5, (1, 4, 5), (48, 32, 32)), (5, (1, 4, 5), (48, 48, 48)),
    (5, (0, 1, 4, 5), (20, 48, 48, 48)), (5, (0, 1, 4, 5), (40, 48, 48, 48)),
    (5, (0, 1, 4, 5), (20, 96, 48, 48)), (5, (0, 1, 4, 5), (10, 96, 96, 96)),
    (20, (0, 1, 4, 5), (20, 24, 24, 24)), (20, (2, 3), (20, 28)),
]
#: the 6-D compact-path row (x, ẋ, z, ż, θ, θ̇)
VELOCITY_6D = (20, 24, 10, 20, 24, 24)


def _velocity_envelope(vm: Any, dims: tuple[int, ...], inp: int, grid: Grid,
                       acts: np.ndarray, lim_lo: np.ndarray, lim_hi: np.ndarray,
                       chunk: int = 200_000) -> np.ndarray:
    from safe_explore.geometry.tiling import multi_cell_bounds, multi_index

    env = np.empty(grid.n_cells, dtype=bool)
    for c0 in range(0, grid.n_cells, chunk):
        cells = np.arange(c0, min(c0 + chunk, grid.n_cells))
        clo, chi = multi_cell_bounds(grid, multi_index(grid, cells))
        env[cells] = vm.valid_boxes(clo, chi, acts, lim_lo, lim_hi, dims, (inp,)).all(axis=1)
    return env


def velocity_kernel(periods: int, dims: tuple[int, ...], cells: tuple[int, ...],
                    **law: float) -> dict[str, Any]:
    """The greatest viability kernel of a velocity-setpoint sub-system (module docstring,
    item 4) on the compact path; ``law``: :func:`velocity_law` overrides."""
    from safe_explore.envs.planar_quadrotor_setpoint import velocity_law
    from safe_explore.graphs.compact import compact_hypergraph, prune_compact

    env = PlanarQuadrotorSetpointEnv(setpoints="velocity", periods=periods,
                                     law=velocity_law(PlanarQuadrotorSetpointEnv().params,
                                                      **law))
    vm = env.velocity_model
    lim = env.spec_limits
    d = list(dims)
    inp = 1 if dims == (2, 3) else 0
    acts = np.unique(SETPOINT_TABLE[:, inp]).reshape(-1, 1)
    grid = Grid(lim.lo[d].copy(), (lim.hi[d] - lim.lo[d]) / np.asarray(cells, dtype=float),
                cells)
    t0 = time.perf_counter()
    envelope = _velocity_envelope(vm, dims, inp, grid, acts, lim.lo[d], lim.hi[d])
    t1 = time.perf_counter()
    row_: dict[str, Any] = {"periods": periods, "dims": [NAMES[k] for k in dims],
                            "cells": list(cells), "n_cells": grid.n_cells,
                            "envelope": int(envelope.sum()), "envelope_s": t1 - t0}
    try:
        graph = compact_hypergraph(vm.period_model(periods, acts, dims, (inp,)), grid)
        pruned = prune_compact(graph, envelope)
        row_["alive"] = int(pruned.alive_vertex.sum())
    except ValueError as e:  # the compact index cannot hold the edges
        row_["alive"], row_["error"] = None, str(e)
    row_["build_s"] = time.perf_counter() - t1
    row_["peak_rss_mb"] = _rss_mb()
    return row_


def velocity_diagnostics() -> dict[str, Any]:
    """Why the position projection dies (docs): (a) the ``(x, ẋ, θ, θ̇)`` kernel with the
    whole grid as envelope (the premise check dropped: unsound, diagnostic only); (b) with
    no wind, nominal ``m``, ``I_yy`` and ``a_c = 0.3`` (almost no uncertainty); (c) the
    ``ẋ`` images of the ``(ẋ, θ, θ̇)`` 48³ cell at ``ẋ ∈ [0, h]``, ``θ, θ̇ ∈ [0, h]`` under
    each row, following the cell of the largest image corner of the brake row 4 steps."""
    from safe_explore.envs.planar_quadrotor import PlanarQuadrotorParams
    from safe_explore.envs.planar_quadrotor_setpoint import velocity_law, velocity_linear_model
    from safe_explore.graphs.compact import compact_hypergraph, prune_compact

    acts = np.array([[-1.0], [-0.5], [0.0], [0.5], [1.0]])
    out: dict[str, Any] = {}
    cases = {"no_premise": (PlanarQuadrotorParams(), {}),
             "no_uncertainty": (PlanarQuadrotorParams(
                 wind_mean_max=0.0, wind_gust_max=0.0, mass_bounds=(0.027, 0.027),
                 inertia_bounds=(1.4e-5, 1.4e-5)), {"a_z_max": 0.3, "k_vz": 0.5,
                                                    "vz_max": 0.1})}
    for name, (p, law) in cases.items():
        vm = velocity_linear_model(p, velocity_law(p, **law), 5)
        lo = np.maximum(np.array(p.constraint_lo), vm.valid_lo)
        hi = np.minimum(np.array(p.constraint_hi), vm.valid_hi)
        for shape in ((20, 24, 16, 16), (20, 48, 48, 48)):
            g = Grid(lo[[0, 1, 4, 5]], (hi[[0, 1, 4, 5]] - lo[[0, 1, 4, 5]]) / np.array(shape),
                     shape)
            pr = prune_compact(compact_hypergraph(vm.period_model(5, acts, (0, 1, 4, 5), (0,)),
                                                  g), np.ones(g.n_cells, dtype=bool))
            out[f"{name}_{'x'.join(map(str, shape))}"] = [int(pr.alive_vertex.sum()),
                                                          g.n_cells]
    env = PlanarQuadrotorSetpointEnv(setpoints="velocity")
    vm, lim = env.velocity_model, env.spec_limits
    d, shape = [1, 4, 5], (48, 48, 48)
    g = Grid(lim.lo[d], (lim.hi[d] - lim.lo[d]) / np.array(shape), shape)
    mdl = vm.period_model(5, acts, (1, 4, 5), (0,))
    clo = np.zeros(3)
    trace = []
    for _ in range(4):
        chi = clo + g.cell_size
        olo, ohi = mdl.step_arrays(np.repeat(clo[None], 5, 0), np.repeat(chi[None], 5, 0),
                                   np.arange(5))
        trace.append({"cell_x_dot": [float(clo[0]), float(chi[0])],
                      "image_x_dot": [[float(a), float(b)] for a, b in zip(olo[:, 0],
                                                                           ohi[:, 0],
                                                                           strict=True)]})
        i = np.minimum(np.floor((ohi[0] - g.origin) / g.cell_size).astype(int),
                       np.array(shape) - 1)
        clo = g.origin + i * g.cell_size
    out["ratchet_trace"] = trace
    return out


def velocity_gain_scan() -> list[dict[str, Any]]:
    """The gain rule (docs "Velocity setpoints"): vertical ``(kvz, vz_max)`` in scan order
    with ``a_c = kvz (vz_max + 0.7)`` (so ``|ż| <= 0.7`` is unclipped) on ``(z, ż)``
    40×28; horizontal ``kv`` (``vx_max`` so that ``vx_ok >= 0.35``) on ``(ẋ, θ, θ̇)``
    48³; the first live setting of each is the default."""
    out = []
    for kvz, vzm in ((3.0, 0.4), (3.0, 0.5), (4.0, 0.4), (4.0, 0.5), (6.0, 0.4)):
        r = velocity_kernel(5, (2, 3), (40, 28), k_vz=kvz, vz_max=vzm,
                            a_z_max=kvz * (vzm + 0.7))
        out.append({"k_vz": kvz, "vz_max": vzm, **r})
    for kv, vxm in ((0.1, 0.3), (0.2, 0.3), (0.3, 0.2), (0.4, 0.15)):
        r = velocity_kernel(5, (1, 4, 5), (48, 48, 48), k_vx=kv, vx_max=vxm)
        out.append({"k_vx": kv, "vx_max": vxm, **r})
    return out


def velocity_6d(cells: tuple[int, ...] = VELOCITY_6D) -> dict[str, Any]:
    """The 6-D kernel on the compact path (module docstring, item 4), the envelope the
    product of the sub-systems' (the period-start check separates)."""
    from safe_explore.graphs.compact import compact_hypergraph, prune_compact

    env = PlanarQuadrotorSetpointEnv(setpoints="velocity")
    vm = env.velocity_model
    lim = env.spec_limits
    grid = Grid(lim.lo.copy(), (lim.hi - lim.lo) / np.asarray(cells, dtype=float), cells)
    t0 = time.perf_counter()
    sub = {}
    for dims, inp in (((0, 1, 4, 5), 0), ((2, 3), 1)):
        d = list(dims)
        g = Grid(grid.origin[d].copy(), grid.cell_size[d].copy(), tuple(cells[k] for k in d))
        acts = np.unique(SETPOINT_TABLE[:, inp]).reshape(-1, 1)
        sub[inp] = (_velocity_envelope(vm, dims, inp, g, acts, lim.lo[d], lim.hi[d])
                    .reshape(g.shape), g, acts, dims)
    e4, e2 = sub[0][0], sub[1][0]
    envelope = (e4[:, :, None, None, :, :] & e2[None, None, :, :, None, None]).reshape(-1)
    t1 = time.perf_counter()
    graph = compact_hypergraph(env.bounding_model, grid)
    pruned = prune_compact(graph, envelope)
    alive = int(pruned.alive_vertex.sum())
    t2 = time.perf_counter()
    prod = []
    for inp in (0, 1):
        e, g, acts, dims = sub[inp]
        pr = prune_compact(compact_hypergraph(vm.period_model(5, acts, dims, (inp,)), g),
                           e.reshape(-1))
        prod.append(int(pr.alive_vertex.sum()))
    return {"cells": list(cells), "n_cells": grid.n_cells, "n_actions": graph.n_actions,
            "envelope": int(envelope.sum()), "envelope_s": t1 - t0, "build_s": t2 - t1,
            "alive": alive, "product_of_sub_kernels": prod[0] * prod[1],
            "sub_alive": prod, "peak_rss_mb": _rss_mb()}


def velocity_model_rates(n: int, repeats: int) -> dict[str, Any]:
    """Box-steps/s of the velocity agent-step model; point-state image widths of the
    model vs the sampled spread of the plant (vertices of the declared box)."""
    from safe_explore.envs.planar_quadrotor_setpoint import setpoint_physics

    env = PlanarQuadrotorSetpointEnv(setpoints="velocity")
    model, p = env.bounding_model, env.params
    rng = np.random.default_rng(0)
    lim = env.spec_limits
    c = rng.uniform(lim.lo, lim.hi, (n, 6))
    a = rng.integers(0, model.n_actions, n)
    model.step_arrays(c[:10], c[:10], a[:10])
    t = best_of(lambda: model.step_arrays(c, c, a), repeats)
    widths = {}
    for name, s0 in (("hover", np.array([0, 0, 1, 0, 0, 0.0])),
                     ("moving", np.array([0, 0.2, 1, 0.3, 0.05, 0.3]))):
        u = np.array([-1.0, 0.0])
        lo, hi = model.step_inputs(s0[None], s0[None], u[None], u[None])
        k = 4000
        traj, _ = setpoint_physics(np.repeat(s0[None], k, 0), np.repeat(u[None], k, 0),
                                   rng.choice(p.mass_bounds, k), rng.choice(p.inertia_bounds, k),
                                   rng.choice([-p.wind_max, p.wind_max], (k, 1, 2)).repeat(
                                       env.periods, 1), p, env.law, env.periods)
        e = traj[:, -1]
        widths[name] = {"model": (hi[0] - lo[0]).tolist(),
                        "sampled": (e.max(0) - e.min(0)).tolist()}
    return {"table_steps_per_s": n / t, "widths": widths}


def velocity_main(args: argparse.Namespace, argv: list[str] | None) -> int:
    """``--velocity``: item 4 only."""
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    rates = velocity_model_rates(N_BOXES * 5, REPEATS)
    kernels = [velocity_kernel(*s) for s in (VELOCITY_KERNELS[:4] if args.quick
                                             else VELOCITY_KERNELS)]
    scan = [] if args.quick else velocity_gain_scan()
    diag = {} if args.quick else velocity_diagnostics()
    six = velocity_6d((4, 6, 4, 10, 8, 8) if args.quick else VELOCITY_6D)
    rows = [row("velocity_model_table_steps_per_s", rates["table_steps_per_s"],
                "box-steps/s")]
    for k in kernels:
        tag = f"k{k['periods']}_{'_'.join(k['dims'])}_{'x'.join(map(str, k['cells']))}"
        rows.append(row(f"velocity_kernel_alive_{tag}",
                        -1 if k["alive"] is None else k["alive"], f"of {k['n_cells']} cells"))
        rows.append(row(f"velocity_kernel_build_s_{tag}", k["envelope_s"] + k["build_s"],
                        "s"))
    for g in scan:
        gain = (f"kvz{g['k_vz']:g}_vz{g['vz_max']:g}" if "k_vz" in g
                else f"kv{g['k_vx']:g}_vx{g['vx_max']:g}")
        rows.append(row(f"velocity_scan_alive_{gain}_{'_'.join(g['dims'])}", g["alive"],
                        f"of {g['n_cells']} cells"))
    for k, v in diag.items():
        if k != "ratchet_trace":
            rows.append(row(f"velocity_diag_alive_{k}", v[0], f"of {v[1]} cells"))
    for j, t in enumerate(diag.get("ratchet_trace", [])):
        rows.append(row(f"velocity_diag_ratchet_step{j}_image_x_dot_hi_brake",
                        t["image_x_dot"][0][1], f"m/s (cell {t['cell_x_dot'][0]:.3f}.."
                                                f"{t['cell_x_dot'][1]:.3f})"))
    tag = "x".join(map(str, six["cells"]))
    rows += [row(f"velocity_6d_alive_{tag}", six["alive"], f"of {six['n_cells']} cells"),
             row(f"velocity_6d_build_s_{tag}", six["build_s"], "s (compact graph + prune)"),
             row(f"velocity_6d_envelope_s_{tag}", six["envelope_s"], "s"),
             row("peak_rss_mb", _rss_mb(), "MB")]
    print_table(rows)
    for k in kernels:
        if k.get("error"):
            print(f"{k['dims']} {k['cells']} ({k['periods']} periods): {k['error']}")
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return finish("bench_planar_setpoint_velocity", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "load_average"),
                  {"rates": rates, "kernels": kernels, "six_d": six, "gain_scan": scan,
                   "diagnostics": diag,
                   "law": PlanarQuadrotorSetpointEnv(setpoints="velocity").law.describe()},
                  t_start)


def _agent(kind: str, env: PlanarQuadrotorSetpointEnv, seed: int) -> Any:
    from safe_explore.agents.continuous import (
        ContinuousRandomAgent,
        ContinuousStickyAgent,
        continuous_adversarial_agent_for,
    )

    assert env.input_box is not None
    if kind == "random":
        return ContinuousRandomAgent(env.input_box, seed=seed)
    if kind == "sticky":
        return ContinuousStickyAgent(env.input_box, seed=seed, hold=(3, 10))
    return continuous_adversarial_agent_for(env, grid=5)


def run_episodes(filter_name: str, episodes: int, seed0: int,
                 agents: tuple[str, ...] = AGENTS) -> dict[str, Any]:
    """``episodes`` figure-8 episodes per agent kind under ``filter_name`` at the vertex
    scenarios (episode ``i``: vertex ``i mod 16``, reset and agent seed ``seed0 + i``):
    fatal and stuck steps, decision ms p50/p99; or ``{"built": False, "reason": …}``."""
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    env = PlanarQuadrotorSetpointEnv()
    spec = env.safety_spec()
    try:
        filt = make_filter(filter_name, spec, seed=0)
    except (ValueError, MemoryError) as err:  # SpecError is a ValueError
        return {"built": False, "reason": str(err).split("\n")[0]}
    wrapped = SafetyFilterWrapper(env, filt)
    vertices = planar_quadrotor_vertex_scenarios(env.params)
    ms: list[float] = []
    fatal = stuck = n_ep = 0
    per_agent: dict[str, dict[str, int]] = {}
    for kind in agents:
        f0, s0 = fatal, stuck
        for i in range(episodes):
            seed = seed0 + i
            agent = _agent(kind, env, seed)
            obs, _ = wrapped.reset(seed=seed, options={"scenario": vertices[i % 16]})
            done = False
            while not done:
                obs, _, term, trunc, info = wrapped.step(agent.act(obs))
                ms.append(float(info["safety"]["decision_ms"]))
                stuck += info["safety"]["mode"] == "stuck"
                fatal += bool(info["fatal"])
                done = term or trunc
            agent.end_episode()
            n_ep += 1
        per_agent[kind] = {"fatal": fatal - f0, "stuck": stuck - s0}
    return {"built": True, "episodes": n_ep, "decisions": len(ms), "fatal": fatal,
            "stuck": stuck, "per_agent": per_agent,
            "decision_ms_p50": float(np.percentile(ms, 50)),
            "decision_ms_p99": float(np.percentile(ms, 99))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="write the results JSON here (atomically)")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke test)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any target is missed")
    ap.add_argument("--velocity", action="store_true",
                    help="only the velocity-setpoint section (module docstring, item 4)")
    args = ap.parse_args(argv)
    if args.velocity:
        return velocity_main(args, argv)
    started = _dt.datetime.now(_dt.UTC)
    t_start = time.perf_counter()
    gains = gain_sweep()
    m = bench_model(N_BOXES // (10 if args.quick else 1), REPEATS)
    kernels = [projection_kernel(*s) for s in (QUICK_PROJECTIONS if args.quick
                                               else PROJECTIONS)]
    filters = {name: run_episodes(name, 1 if args.quick else FILTER_EPISODES, 2000,
                                  AGENTS[:1] if args.quick else AGENTS)
               for name in ("sherpa", "certified")}
    rows = [row("closed_loop_input_box_steps_per_s", m["input_box_steps_per_s"],
                "box-steps/s"),
            row("closed_loop_point_input_steps_per_s", m["point_input_steps_per_s"],
                "box-steps/s"),
            row("closed_loop_table_steps_per_s", m["table_steps_per_s"], "box-steps/s"),
            row("tube_table_steps_per_s", m["tube_table_steps_per_s"], "box-steps/s")]
    rows += [row(f"point_width_{k}", v, "state units") for k, v in m["point_width"].items()]
    rows += [row(f"gain_norm_M5_wn{g['omega_n']:g}_zeta{g['zeta']:g}", g["norm_M5"], "")
             for g in gains[:3]]
    for k in kernels:
        tag = f"k{k['periods']}_{'_'.join(k['dims'])}_{'x'.join(map(str, k['cells']))}" \
              f"_v{k['vmax']:g}_sub{k['n_sub']}"
        rows.append(row(f"kernel_alive_{tag}", k["alive"], f"of {k['n_cells']} cells"))
        rows.append(row(f"kernel_build_s_{tag}", k["generate_s"] + k["prune_s"], "s"))
    not_built = []
    for name, r in filters.items():
        if not r["built"]:
            not_built.append(f"{name}: not built: {r['reason']}")
            continue
        rows += [row(f"{name}_decision_ms_{q}", r[f"decision_ms_{q}"], "ms wall")
                 for q in ("p50", "p99")]
        rows += [row(f"{name}_fatal_steps", r["fatal"], f"of {r['decisions']}"),
                 row(f"{name}_stuck_steps", r["stuck"], f"of {r['decisions']}")]
    rows.append(row("peak_rss_mb", _rss_mb(), "MB"))
    print_table(rows)
    for line in not_built:
        print(line)
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return finish("bench_planar_setpoint", rows, args, argv, started,
                  ("platform", "python", "numpy", "numba", "cpu_count", "load_average"),
                  {"model": m, "gains": gains, "kernels": kernels, "filters": filters,
                   "setpoint_table": SETPOINT_TABLE.tolist()}, t_start)


if __name__ == "__main__":
    raise SystemExit(main())
