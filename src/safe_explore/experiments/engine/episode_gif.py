"""Animated GIF of one recorded episode: the knowledge map growing, the path, the backups.

Optional: needs ``imageio`` (``pip install imageio``); without it :func:`episode_gif`
writes nothing and returns a note saying so. The episode is a job result's
``trajectory`` (``path`` rows ``(x, z, mode index)``, the obstacles, the final
``known_map`` and ``known_step``: per map cell, the step after which it was first known,
-1 if never), as ``quadrotor-sherpa`` records for the last episode of every job.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from safe_explore.filters.base import MODES
from safe_explore.io import atomic_write_bytes

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

__all__ = ["MAX_FRAMES", "episode_gif", "first_filtered", "known_steps_recorder"]

#: at most this many frames (a longer episode is sampled evenly; its last step is kept)
MAX_FRAMES = 60


class known_steps_recorder:  # noqa: N801 - used as a callback factory, reads as a verb
    """``on_step`` callback for :func:`~safe_explore.experiments.engine.episodes.run_episode`:
    ``known_step[c]`` = the step (1-based) after which map cell ``c`` was first known
    (-1: never). Reads ``knowledge.status`` (a filter's map) after every step."""

    def __init__(self, knowledge) -> None:
        self.knowledge = knowledge
        self.known_step = np.full(knowledge.status.shape, -1, dtype=np.int32)
        self.t = 0

    def __call__(self, next_obs, decision, info) -> None:
        self.t += 1
        new = (self.known_step < 0) & (self.knowledge.status != 0)
        self.known_step[new] = self.t


def first_filtered(results: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The first job (in the results' order) whose filter keeps a knowledge map and whose
    last episode was recorded with ``known_step``; None if there is none."""
    for r in results:
        t = r.get("trajectory") or {}
        if t.get("known_map") is not None and t.get("known_step") is not None:
            return r
    return None


def _frame_steps(n_steps: int, max_frames: int) -> list[int]:
    if n_steps <= max_frames:
        return list(range(1, n_steps + 1))
    return sorted({int(round(x)) for x in np.linspace(1, n_steps, max_frames)})


def episode_gif(result: dict[str, Any], env, path: Path, max_frames: int | None = None,
                fps: float = 8.0) -> str:
    """Write the GIF of ``result``'s recorded episode to ``path`` (at most ``max_frames``
    frames, default :data:`MAX_FRAMES`); returns a line for the report (what was written,
    or why not)."""
    try:
        import imageio.v3 as iio
    except ImportError:
        return f"`{Path(path).name}` not written: it needs imageio (`pip install imageio`)."
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safe_explore.envs.room_drawing import MAP_COLOURS, draw_room
    from safe_explore.experiments.engine.plots import room_legend_handles

    t = result["trajectory"]
    p = np.asarray(t["path"], dtype=float)
    final = np.asarray(t["known_map"], dtype=int)
    known_step = np.asarray(t["known_step"], dtype=int)
    n_steps = len(p) - 1
    backup_modes = [MODES.index(m) for m in ("backup", "recovery", "stuck")]
    row = result["row"]
    frames = []
    fig, ax = plt.subplots(figsize=(6.4, 5.0), dpi=64)
    # static drawing once (room, obstacles, goal, legend); per frame only the map image,
    # the path, the backups and the title change
    draw_room(ax, env, t["obstacles_lo"], t["obstacles_hi"], np.zeros_like(final))
    (image,) = ax.images
    (path_line,) = ax.plot([], [], "-", color="tab:blue", lw=1.2)
    (start,) = ax.plot(p[0, 0], p[0, 1], "o", color="tab:blue")
    (now,) = ax.plot([], [], "o", color="tab:blue", ms=7, mfc="white")
    (backups,) = ax.plot([], [], "x", color="tab:orange", ms=5, ls="")
    ax.set(xlabel="x (m)", ylabel="z (m)")
    def caption(k: int, n_backups: int) -> str:
        return (f"{row['filter']} / {row['agent']}, seed {row['seed']}, last episode\n"
                f"step {k} of {n_steps}, {n_backups} backup step"
                + ("" if n_backups == 1 else "s"))

    title = ax.set_title(caption(n_steps, n_steps), fontsize=9)  # the layout's widest
    fig.legend(handles=room_legend_handles(True), loc="lower center", ncol=4, fontsize=7,
               frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 0.97))
    # blitting: axes, ticks and legend drawn once; per frame the map, the patches over it,
    # the lines and the title (drawing text is most of a full redraw's time)
    moving = [image, *ax.patches, path_line, start, now, backups, title]
    for a in moving:
        a.set_animated(True)
    canvas = cast("FigureCanvasAgg", fig.canvas)  # the Agg backend, chosen above
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for k in _frame_steps(n_steps, MAX_FRAMES if max_frames is None else max_frames):
        status = np.where((known_step >= 0) & (known_step <= k), final, 0)
        image.set_data(MAP_COLOURS[status].transpose(1, 0, 2))
        path_line.set_data(p[:k + 1, 0], p[:k + 1, 1])
        now.set_data([p[k, 0]], [p[k, 1]])
        bk = np.isin(p[:k, 2], backup_modes)
        backups.set_data(p[:k][bk, 0], p[:k][bk, 1])
        title.set_text(caption(k, int(bk.sum())))
        canvas.restore_region(background)
        for a in moving:
            ax.draw_artist(a)
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    data = iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                       duration=int(1000 / fps), loop=0)
    atomic_write_bytes(path, data)
    return (f"`{Path(path).name}`: the last episode of {row['filter']} / {row['agent']}, "
            f"seed {row['seed']} ({len(frames)} frames of {n_steps} steps).")
