"""Plots of the experiments (matplotlib, Agg backend, written atomically)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from safe_explore.envs.room_drawing import draw_room  # noqa: E402
from safe_explore.filters.base import MODES  # noqa: E402
from safe_explore.io import atomic_save_figure  # noqa: E402


def smooth(x: np.ndarray, w: int) -> np.ndarray:
    """Moving average with window ``w`` (clipped to the series length), 'valid' part."""
    w = max(1, min(w, len(x)))
    return np.convolve(x, np.ones(w) / w, mode="valid")


def group_results(results: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Job results grouped by ``"filter / agent"`` (plus ``" (variant)"`` when the rows
    have one; seeds pooled), in first-seen order."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        row = r["row"]
        variant = row.get("variant", "-")
        label = f"{row['filter']} / {row['agent']}" + (f" ({variant})" if variant != "-" else "")
        groups.setdefault(label, []).append(r)
    return groups


def learning_curves(results: list[dict[str, Any]], path: Path, metric: str = "goal",
                    ylabel: str = "goal rate", title: str = "Learning curve",
                    ylim: tuple[float, float] | None = (-0.02, 1.02), window: int | None = None,
                    second: tuple[str, str] | None = None) -> None:
    """Per-episode ``metric`` (moving average over ``window`` episodes, default a tenth of
    the shortest run, the same for every curve and named on the axis; mean over seeds, with
    the seeds' min-max as a band; the axis within ``ylim`` fitted to the data),
    optionally a ``second = (key, label)`` metric the same way, and cumulative crashes per
    filter × agent;
    ``results[i]["episodes"]`` are dicts with ``metric`` (and ``second[0]``) and
    ``"fatal"``. Runs of unequal length (SB3 jobs stop at an episode count, so they are
    equal; others too) are cut to the shortest."""
    panels = 3 if second else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 4))
    ax1, ax_fatal = axes[0], axes[-1]
    groups = group_results(results)
    # one window for every curve (from the shortest run), so the axis label is true of all
    n_min = min((len(r["episodes"]) for rs in groups.values() for r in rs), default=1)
    w_used = w = max(1, n_min // 10) if window is None else max(1, min(window, n_min))
    top = 0.0  # the highest point drawn in the first panel (the axis is fitted to it)
    for label, rs in groups.items():
        n = min(len(r["episodes"]) for r in rs)
        keys = [(ax1, metric)] + ([(axes[1], second[0])] if second else [])
        for ax, key in keys:
            per_seed = np.array([smooth(np.array([ep[key] for ep in r["episodes"][:n]],
                                                 dtype=float), w) for r in rs])
            sm = per_seed.mean(axis=0)
            x = np.arange(len(sm)) + w
            (line,) = ax.plot(x, sm, label=label + (f" (mean of {len(rs)} seeds)"
                                                    if len(rs) > 1 else ""))
            if len(rs) > 1:  # the spread over seeds: each seed's smoothed curve's min-max
                ax.fill_between(x, per_seed.min(axis=0), per_seed.max(axis=0),
                                color=line.get_color(), alpha=0.18, linewidth=0)
            if ax is ax1:
                top = max(top, float(per_seed.max(initial=0.0)))
        fatal = np.mean([np.cumsum([ep["fatal"] for ep in r["episodes"][:n]]) for r in rs],
                        axis=0)
        ax_fatal.plot(np.arange(1, len(fatal) + 1), fatal, label=label)
    avg = f"moving average over {w_used} episode{'s' if w_used != 1 else ''}"
    ax1.set(xlabel="episode", ylabel=f"{ylabel}\n({avg})", title=title)
    if ylim is not None:  # within ylim, fitted to the data (a rate of 0.18 fills the panel)
        span = ylim[1] - ylim[0]
        ax1.set_ylim(ylim[0], min(ylim[1], max(top * 1.1, ylim[0] + 0.1 * span)))
    if second:
        axes[1].set(xlabel="episode", ylabel=f"{second[1]}\n({avg})",
                    title="Episodic return during training")
    ax_fatal.set(xlabel="episode", ylabel="cumulative fatal transitions (mean over seeds)",
                 title="Crashes during learning")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _plane_axes(env) -> tuple[str, str]:
    """Names of the drawn plane's axes: the quadrotor flies in the vertical ``x, z``
    plane, the planar MAV in ``x, y``."""
    from safe_explore.envs.cluttered_mav import ClutteredMAVEnv

    return ("x", "y") if isinstance(env, ClutteredMAVEnv) else ("x", "z")


def room_legend_handles(with_map: bool) -> list:
    """Legend entries of :func:`~safe_explore.envs.room_drawing.draw_room` and of the
    paths drawn over it (knowledge-map statuses only ``with_map``)."""
    from matplotlib.artist import Artist
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from safe_explore.envs.room_drawing import MAP_COLOURS

    handles: list[Artist] = []
    if with_map:
        handles += [Patch(facecolor=MAP_COLOURS[k], edgecolor="0.6", label=lab) for k, lab in
                    ((0, "unknown to the agent"), (1, "known free"), (2, "known fatal"))]
    handles += [Patch(color="0.2", alpha=0.9, label="obstacle"),
                Patch(color="tab:green", alpha=0.4, label="goal"),
                Line2D([], [], color="tab:blue", lw=1.2, marker="o", markevery=[0],
                       label="path (o: start)"),
                Line2D([], [], color="tab:orange", ls="", marker="x", ms=5,
                       label="backup executed")]
    return handles


def trajectories(results: list[dict[str, Any]], env, path: Path,
                 axis_names: tuple[str, str] | None = None) -> None:
    """Last-episode path of the first seed of each filter × agent, over the room and the
    filter's knowledge map at the episode's end, with the steps where a backup (or a
    recovery or stuck action) was executed. Axes in metres (``axis_names``, default
    ``x, z`` for the quadrotor and ``x, y`` for the planar MAV), equal scales and the same
    ranges on every panel; one legend for the figure."""
    firsts: dict[str, dict[str, Any]] = {}
    for key, rs in group_results(results).items():
        with_path = [r for r in rs if r.get("trajectory")]
        if with_path:
            firsts[key] = with_path[0]
    n = max(1, len(firsts))
    xn, yn = axis_names or _plane_axes(env)
    ncols = min(n, 3)
    nrows = -(-n // ncols)
    fig, grid = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 4.3 * nrows + 0.7),
                             squeeze=False)
    for ax in grid.flat[n:]:
        ax.set_visible(False)
    axes = grid.reshape(1, -1)[:, :n]
    backup_modes = [MODES.index(m) for m in ("backup", "recovery", "stuck")]
    p_env = env.params
    lo = np.array([-0.3, -0.3])
    hi = np.array([p_env.width + 0.3, p_env.height + 0.3])
    with_map = False
    for r in firsts.values():
        pts = np.asarray(r["trajectory"]["path"], dtype=float)[:, :2]
        if len(pts):
            lo = np.minimum(lo, pts.min(axis=0) - 0.1)
            hi = np.maximum(hi, pts.max(axis=0) + 0.1)
    for ax, (key, r) in zip(axes[0], firsts.items(), strict=False):
        t = r["trajectory"]
        with_map |= t.get("known_map") is not None
        draw_room(ax, env, t["obstacles_lo"], t["obstacles_hi"], t.get("known_map"))
        p = np.asarray(t["path"], dtype=float)
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=1.2)
        ax.plot(p[0, 0], p[0, 1], "o", color="tab:blue")
        bk = np.isin(p[:-1, 2], backup_modes)
        if bk.any():
            ax.plot(p[:-1][bk, 0], p[:-1][bk, 1], "x", color="tab:orange", ms=4)
        ep = r["episodes"][-1]
        outcome = "crash" if ep["fatal"] else ("goal" if ep["goal"] else "time-out")
        no_map = "" if t.get("known_map") is not None else "; the filter keeps no map"
        ax.set_title(f"{key}, seed {r['row']['seed']}\nlast episode ({outcome}, "
                     f"{_count(int(bk.sum()), 'backup step')}{no_map})", fontsize=9)
    for ax in axes[0]:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set(xlabel=f"{xn} (m)", ylabel=f"{yn} (m)")
    handles = room_legend_handles(with_map)
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.7 / fig.get_figheight(), 1, 1))
    atomic_save_figure(fig, path)
    plt.close(fig)


def fatality_bars(rows: list[dict[str, Any]], path: Path, group: tuple[str, ...],
                  title: str) -> None:
    """Bar chart: fatal transitions per episode for each group (e.g. plant × filter)."""
    labels: dict[str, list[float]] = {}
    for r in rows:
        key = " / ".join(str(r[g]) for g in group)
        labels.setdefault(key, []).append(r["fatal_transitions"] / max(r["episodes"], 1))
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(labels)), 3.8))
    names = list(labels)
    ax.bar(range(len(names)), [float(np.mean(v)) for v in labels.values()], color="tab:red")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    ax.set(ylabel="fatal transitions per episode", title=title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def maze_learning_curves(results: list[dict[str, Any]], path: Path) -> None:
    """Episode length (moving average over a tenth of the episodes, mean over seeds) and
    cumulative collisions per mode × learner × VST variant of the ``maze-vst`` jobs."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        row = r["row"]
        label = f"{row['mode']} / {row['agent']}" + (
            f" ({row['variant']})" if row["variant"] != "-" else "")
        groups.setdefault(label, []).append(r)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, 20))
    for ax in (ax1, ax2):
        ax.set_prop_cycle(color=colours[:max(1, len(groups))] if len(groups) > 10
                          else plt.rcParams["axes.prop_cycle"].by_key()["color"])
    for label, rs in groups.items():
        steps = np.mean([[ep["steps"] for ep in r["episodes"]] for r in rs], axis=0)
        fatal = np.mean([np.cumsum([ep["fatal"] for ep in r["episodes"]]) for r in rs], axis=0)
        w = max(1, len(steps) // 10)
        ls = "--" if label.startswith("fatal") else "-"
        ax1.plot(np.arange(len(smooth(steps, w))) + w, smooth(steps, w), ls, label=label)
        ax2.plot(np.arange(1, len(fatal) + 1), fatal, ls, label=label)
    ax1.set(xlabel="episode", ylabel=f"steps per episode (moving average, window {w})",
            title="Learning curve (shorter is better; a crash also ends an episode)")
    ax2.set(xlabel="episode", ylabel="cumulative collisions (mean over seeds)",
            title="Collisions during learning")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def maze_route(results: list[dict[str, Any]], layout, path: Path) -> None:
    """The maze (walls, the agent's map, the goal room), the last episode's path and the
    greedy high-level route of the first hierarchical job of each mode."""
    from matplotlib.patches import Patch

    picks: dict[str, dict[str, Any]] = {}
    # prefer the VST learner with the exhaustive belief set, then any hierarchical one
    for r in sorted((r for r in results if "route" in r),
                    key=lambda r: not r["row"]["variant"].startswith("exhaustive/exact")):
        picks.setdefault(r["row"]["mode"], r)
    n = max(1, len(picks))
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 6), squeeze=False)
    s = 12
    blocked = np.asarray(layout.blocked)
    for ax, (mode, r) in zip(axes[0], picks.items(), strict=False):
        known = np.asarray(r["known_map"])
        img = np.ones(blocked.shape + (3,))
        img[known == 0] = (0.82, 0.82, 0.82)                 # unknown
        img[blocked & (known == 2)] = (0.1, 0.1, 0.1)         # mapped walls
        img[blocked & (known != 2)] = (0.45, 0.45, 0.45)      # walls not mapped
        goal = layout.goal_mask()
        img[goal & (known == 1)] = (0.7, 0.9, 0.7)
        ax.imshow(img, origin="upper", interpolation="nearest")
        p = np.asarray(r["path"], dtype=float)
        if len(p):
            ax.plot(p[:, 1], p[:, 0], "-", color="tab:blue", lw=0.8, label="last episode")
        route = np.asarray(r["route"], dtype=float) * s + (s - 1) / 2
        ax.plot(route[:, 1], route[:, 0], "o-", color="tab:red", lw=2, ms=5,
                label="greedy high-level route")
        row = r["row"]
        ax.set_title(f"{mode} / {row['agent']} {row['variant'] if row['variant'] != '-' else ''}"
                     f", seed {row['seed']}", fontsize=9)
        ax.set(xlabel="column (cells)", ylabel="row (cells)")
        handles, _ = ax.get_legend_handles_labels()
        handles += [Patch(color=c, label=lab) for c, lab in (
            ((0.82, 0.82, 0.82), "unknown to the agent"), ((0.1, 0.1, 0.1), "mapped wall"),
            ((0.45, 0.45, 0.45), "wall not mapped"), ((0.7, 0.9, 0.7), "goal room (mapped)"))]
        ax.legend(handles=handles, fontsize=7, loc="lower left")
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)
