"""Drawing of the rotorpy room (``RotorpyRoomEnv.render``): a top view ``(x, y)`` and a side
view ``(x, z)`` with the obstacles, the goal and the path flown. matplotlib is imported
only when this module is."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

__all__ = ["render_rotorpy_room"]


def render_rotorpy_room(env: Any) -> np.ndarray:
    """RGB frame ``(H, W, 3)`` uint8 of ``env`` (a ``RotorpyRoomEnv``): obstacles grey
    (darker where taller in the top view), goal green, path blue, vehicle a dot."""
    p = env.params
    W, D, H = p.size
    path = np.array(env.trajectory) if env.trajectory else env.state[None]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), dpi=80,
                             gridspec_kw={"width_ratios": [D, H * 1.0]})
    for ax, (i, j), (wi, wj), title in ((axes[0], (0, 1), (W, D), "top (x, y)"),
                                        (axes[1], (0, 2), (W, H), "side (x, z)")):
        ax.add_patch(Rectangle((0, 0), wi, wj, fill=False, lw=2, color="k"))
        for lo, hi in zip(env.obstacles.lo, env.obstacles.hi, strict=True):
            shade = 0.55 - 0.35 * hi[2] / H if j == 1 else 0.35
            ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j],
                                   color=str(max(shade, 0.1)), alpha=0.8))
        gl, gh = env.goal.lo, env.goal.hi
        ax.add_patch(Rectangle((gl[i], gl[j]), gh[i] - gl[i], gh[j] - gl[j],
                               color="tab:green", alpha=0.4))
        ax.plot(path[:, i], path[:, j], "-", color="tab:blue", lw=1)
        ax.plot(env.state[i], env.state[j], "o", color="tab:blue")
        ax.set_xlim(-0.2, wi + 0.2)
        ax.set_ylim(-0.2, wj + 0.2)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"t = {env._t * p.dt:.1f} s", fontsize=9)
    fig.canvas.draw()
    canvas = cast("FigureCanvasAgg", fig.canvas)  # the Agg backend, chosen above
    frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame
