"""Drawing of the quadrotor's room (walls, obstacles, goal, knowledge map) with matplotlib.

Used by ``Quadrotor2DEnv.render`` and by the experiment plots; matplotlib is imported
only when this module is.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

#: colours of the knowledge-map statuses (unknown, free, fatal)
MAP_COLOURS = np.array([[0.85, 0.85, 0.85], [1.0, 1.0, 1.0], [0.95, 0.55, 0.55]])


def draw_room(ax, env, obstacles_lo, obstacles_hi, known_map=None) -> None:
    """Room walls, obstacles, goal and (optionally) the knowledge map."""
    p = env.params
    if known_map is not None:
        g = env.map_grid
        status = np.asarray(known_map, dtype=int)
        lo = g.origin
        hi = g.origin + np.asarray(g.shape) * g.cell_size
        ax.imshow(MAP_COLOURS[status].transpose(1, 0, 2), origin="lower",
                  extent=(lo[0], hi[0], lo[1], hi[1]), interpolation="nearest", alpha=0.8)
    ax.add_patch(Rectangle((0, 0), p.width, p.height, fill=False, lw=2, color="k"))
    for lo, hi in zip(obstacles_lo, obstacles_hi, strict=True):
        ax.add_patch(Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color="0.2", alpha=0.9))
    gl, gh = env.goal.lo, env.goal.hi
    ax.add_patch(Rectangle(gl, *(gh - gl), color="tab:green", alpha=0.4))
    ax.set_xlim(-0.3, p.width + 0.3)
    ax.set_ylim(-0.3, p.height + 0.3)
    ax.set_aspect("equal")


def render_room_rgb(env) -> np.ndarray:
    """RGB frame of the env's room and the vehicle (for ``render_mode="rgb_array"``)."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=80)
    draw_room(ax, env, env.obstacles.lo, env.obstacles.hi)
    ax.plot(env.state[0], env.state[1], "o", color="tab:blue")
    fig.canvas.draw()
    canvas = cast("FigureCanvasAgg", fig.canvas)  # the Agg backend, chosen above
    frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame
