"""State projections for Virtual Safety Training (docs/methods.md §8).

A projection ``P`` maps the agent's state and what it senses to a *relative*, local space
in which at least one component is independent of the others: here, the local obstacle
layout seen from the vehicle, in the frame of the option being executed. Policies learned
in the projected space apply wherever the same local layout is met, which is what lets
Virtual Safety Training train them offline, once per belief.

:class:`CrossProjection` is the projection of a four-direction range sensor (the maze's):
the sensed free distances rotated into the option's frame ``(ahead, right, behind, left)``.
Its *virtual space* is the cross of cells the sensor covers, centred on the agent.
"""

from __future__ import annotations

import numpy as np

#: relative actions of an option frame: ahead, right, behind, left (clockwise, like N E S W)
REL_AHEAD, REL_RIGHT, REL_BEHIND, REL_LEFT = 0, 1, 2, 3
#: (ahead, right) displacement of each relative action
REL_MOVES = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])


def check_observation(obs, n: int, what: str) -> np.ndarray:
    """``obs`` as a float64 ``(n,)`` array; ValueError naming ``what`` when it has another
    shape or holds NaN or inf."""
    try:
        x = np.asarray(obs, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: the observation is not numeric ({exc})") from None
    if x.shape != (n,):
        raise ValueError(f"{what}: the observation has {x.size} components, expected {n}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what}: the observation holds NaN or inf: {x.tolist()}")
    return x


def to_world(option_dir: int, rel_action: int) -> int:
    """World action (0..3 = N, E, S, W) of relative action ``rel_action`` in the frame of an
    option heading ``option_dir`` (a world direction)."""
    return (option_dir + rel_action) % 4


def to_relative(option_dir: int, world_action: int) -> int:
    """Inverse of :func:`to_world`."""
    return (world_action - option_dir) % 4


class CrossProjection:
    """Projection of a four-direction range sensor of range ``R`` into an option's frame.

    The projected state is the tuple of sensed free distances ``(ahead, right, behind,
    left)``, each in ``0..R``, numbered in base ``R + 1`` (``(R + 1)^4`` states). The
    virtual space has ``4R + 1`` cells: cell 0 is the agent's, cell ``1 + k·R + (i − 1)`` is
    the cell ``i`` steps along relative direction ``k``. A projected state's *mask* marks
    the cells that are not known free (blocked, or beyond the first blocked cell).
    """

    def __init__(self, sensor_range: int) -> None:
        if isinstance(sensor_range, bool) or int(sensor_range) != sensor_range or sensor_range < 1:
            raise ValueError(f"sensor_range must be a positive integer, got {sensor_range!r}")
        self.sensor_range = r = int(sensor_range)
        self.n_states = (r + 1) ** 4
        self.n_cells = 4 * r + 1
        pos = [(0, 0)] + [(int(REL_MOVES[k, 0]) * i, int(REL_MOVES[k, 1]) * i)
                          for k in range(4) for i in range(1, r + 1)]
        #: (ahead, right) offset of every virtual cell, int64 (n_cells, 2)
        self.cell_offsets = np.array(pos, dtype=np.int64)
        self._cell_at = {p: c for c, p in enumerate(pos)}
        self._weights = (r + 1) ** np.arange(4)
        digits = (np.arange(self.n_states)[:, None] // self._weights) % (r + 1)
        #: rotated distances of every projected state, int64 (n_states, 4)
        self.distances = digits
        i = np.arange(1, r + 1)
        #: not-known-free mask of every projected state, bool (n_states, n_cells)
        self.masks = np.concatenate(
            [np.zeros((self.n_states, 1), dtype=bool)]
            + [i[None, :] > digits[:, k:k + 1] for k in range(4)], axis=1)

    def cell_at(self, ahead: int, right: int) -> int:
        """Virtual cell at relative offset ``(ahead, right)``, or -1 outside the cross."""
        return self._cell_at.get((int(ahead), int(right)), -1)

    def rotate(self, world_distances, option_dir: int) -> np.ndarray:
        """Sensed distances ``(d_N, d_E, d_S, d_W)`` in the frame of an option heading
        ``option_dir``: ``(ahead, right, behind, left)``."""
        f = np.asarray(world_distances, dtype=np.float64).reshape(-1)
        if f.shape != (4,):
            raise ValueError(f"a cross sensor reading has 4 distances, got shape {f.shape}")
        if not np.isfinite(f).all() or (f != np.round(f)).any():
            raise ValueError(f"sensed distances must be whole numbers, got {f.tolist()}")
        d = f.astype(np.int64)
        if (d < 0).any() or (d > self.sensor_range).any():
            raise ValueError(f"sensed distances must lie in 0..{self.sensor_range}, got "
                             f"{d.tolist()}")
        return np.roll(d, -int(option_dir))

    def index(self, world_distances, option_dir: int) -> int:
        """Projected state number of a reading seen while heading ``option_dir``."""
        return int(self.rotate(world_distances, option_dir) @ self._weights)

    def index_fast(self, d_n: int, d_e: int, d_s: int, d_w: int, option_dir: int) -> int:
        """:meth:`index` without validation (the hot path of an agent's step)."""
        w = self.sensor_range + 1
        d = (d_n, d_e, d_s, d_w)
        o = option_dir
        return d[o] + w * (d[(o + 1) % 4] + w * (d[(o + 2) % 4] + w * d[(o + 3) % 4]))
