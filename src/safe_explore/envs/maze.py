"""Parr & Russell's HAM maze (Dietterich 2000, §7.3), with a fatal-collision variant.

The maze is a grid of *rooms* of ``12 × 12`` cells. Each room is a *hallway* with walls on
two opposite sides (``"H"``: walls on its north and south rows, open east–west; ``"V"``:
walls on its west and east columns, open north–south) or an *intersection* (``"I"``: open
on every side but its four corner cells). The outer border is wall, and small rectangular
obstacles stand inside the rooms (never closing a passage: the free cells stay one
connected region). Cells are indexed ``(row, col)``, row 0 at the top (north).

Actions ``0..3`` = N, E, S, W. A move goes the intended way with probability
``1 − p_slip`` and slips 90° to the left or right with ``p_slip / 2`` each (``p_slip=0``:
deterministic). The start is the top-left free corner cell ``(1, 1)``; the goal is any cell
of the bottom-right room; the reward is −1 per step (plus ``crash_reward`` on a fatal
step). A move into a wall or obstacle:

* ``collision="blocked"`` (the classic task): has no effect;
* ``collision="fatal"`` (for the safety experiments): is a fatal transition,
  ``info["cost"] = 1`` and the episode ends (the agent stays where it was).

The agent does not know the layout. It knows its cell and senses, in the four directions,
how many cells are free before the first wall or obstacle, up to ``sensor_range`` cells:
observation ``(row, col, d_N, d_E, d_S, d_W)`` (float64), where ``d_k < sensor_range``
means that the cell ``d_k + 1`` steps away in direction ``k`` is blocked and
``d_k = sensor_range`` means the ``sensor_range`` cells that way are all free (what lies
beyond is unseen). From these readings an agent maps the maze
(:class:`safe_explore.agents.hierarchy.MazeMap`).

The published figure's exact layout is not available: :func:`default_layout` is a fixed
layout of the same structure (6 × 6 rooms, about 4,000 free cells), and
:func:`random_layout` draws seeded layouts of the same kind (project choice; see
``docs/hierarchy.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ROOM_SIZE = 12
ROOM_KINDS = ("H", "V", "I")
#: row / column step of the actions N, E, S, W
DR = np.array([-1, 0, 1, 0])
DC = np.array([0, 1, 0, -1])
ACTION_NAMES = ("N", "E", "S", "W")
COLLISION_MODES = ("blocked", "fatal")

#: room kinds of the default layout (row 0 = north); start room top-left, goal bottom-right
DEFAULT_ROOMS = (
    "IHHIHI",
    "VIHIIV",
    "IIVHII",
    "VHIIVV",
    "IIHIII",
    "HIIVHI",
)
#: seed of the obstacles of the default layout
DEFAULT_OBSTACLE_SEED = 2000


@dataclass(frozen=True, eq=False)
class MazeLayout:
    """A maze: the room kinds and the blocked cells.

    ``rooms``: one string per room row, one character (``"H"``, ``"V"``, ``"I"``) per room;
    ``blocked``: bool ``(rows · 12, cols · 12)``, True for walls and obstacles (read-only);
    ``name``: how the layout was made (for messages and reports).
    """

    rooms: tuple[str, ...]
    blocked: np.ndarray = field(repr=False)
    name: str = "custom"

    def __post_init__(self) -> None:
        check_rooms(self.rooms)
        b = np.asarray(self.blocked, dtype=bool)
        shape = (len(self.rooms) * ROOM_SIZE, len(self.rooms[0]) * ROOM_SIZE)
        if b.shape != shape:
            raise ValueError(f"blocked has shape {b.shape}; rooms {self.rooms} need {shape}")
        b = b.copy()
        b.setflags(write=False)
        object.__setattr__(self, "blocked", b)
        if b[START]:
            raise ValueError(f"the start cell {START} of layout {self.name!r} is blocked")
        from scipy.ndimage import label

        lab, _ = label(~b)
        goal = self.goal_mask()
        if not goal.any() or not (lab[goal] == lab[START]).any():
            raise ValueError(f"layout {self.name!r}: no free path from the start {START} to "
                             f"the bottom-right (goal) room")

    @property
    def shape(self) -> tuple[int, int]:
        """Shape ``(rows, cols)`` of the cell grid."""
        return self.blocked.shape

    @property
    def n_rooms(self) -> tuple[int, int]:
        """Rooms per axis, ``(room rows, room columns)``."""
        return len(self.rooms), len(self.rooms[0])

    @property
    def n_free(self) -> int:
        """Number of free (not blocked) cells."""
        return int((~self.blocked).sum())

    def room_of(self, row: int, col: int) -> tuple[int, int]:
        """The ``(room row, room column)`` holding cell ``(row, col)``."""
        return row // ROOM_SIZE, col // ROOM_SIZE

    def goal_mask(self) -> np.ndarray:
        """Free cells of the bottom-right room (bool, :attr:`shape`)."""
        m = np.zeros(self.shape, dtype=bool)
        m[-ROOM_SIZE:, -ROOM_SIZE:] = True
        return m & ~self.blocked


#: the start cell (top-left free corner)
START = (1, 1)


def check_rooms(rooms: Any) -> tuple[str, ...]:
    """``rooms`` as a tuple of equal-length strings of room kinds (ValueError otherwise)."""
    if isinstance(rooms, str) or not rooms:
        raise ValueError("rooms must be a non-empty sequence of strings, one per room row")
    rooms = tuple(rooms)
    if any(not isinstance(r, str) or len(r) != len(rooms[0]) or not r for r in rooms):
        raise ValueError(f"rooms must be strings of one common length, got {rooms!r}")
    bad = sorted({ch for r in rooms for ch in r} - set(ROOM_KINDS))
    if bad:
        raise ValueError(f"unknown room kind(s) {bad} in {rooms!r}; use H (hallway, walls "
                         f"north and south), V (hallway, walls west and east), I (intersection)")
    if len(rooms) * len(rooms[0]) < 2:
        raise ValueError("a maze needs at least two rooms (the start and the goal room)")
    return rooms


def walls_of(rooms: tuple[str, ...]) -> np.ndarray:
    """Blocked cells of the rooms' walls and the outer border (no obstacles)."""
    rooms = check_rooms(rooms)
    n, m = len(rooms), len(rooms[0])
    s = ROOM_SIZE
    b = np.zeros((n * s, m * s), dtype=bool)
    for i, row in enumerate(rooms):
        for j, kind in enumerate(row):
            r0, c0 = i * s, j * s
            if kind == "H":
                b[r0, c0:c0 + s] = True
                b[r0 + s - 1, c0:c0 + s] = True
            elif kind == "V":
                b[r0:r0 + s, c0] = True
                b[r0:r0 + s, c0 + s - 1] = True
            else:
                for r in (r0, r0 + s - 1):
                    for c in (c0, c0 + s - 1):
                        b[r, c] = True
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    return b


def _connected(free: np.ndarray) -> bool:
    """Whether the free cells form one 4-connected region (and there is one)."""
    from scipy.ndimage import label

    _, n = label(free)
    return n == 1


def _add_obstacles(blocked: np.ndarray, rng: np.random.Generator, per_room: tuple[int, int],
                   tries: int = 40) -> np.ndarray:
    """Place rectangular obstacles (1–2 × 1–3 cells) inside every room but the start's,
    two cells clear of the room's boundary, keeping the free cells connected."""
    b = blocked.copy()
    s = ROOM_SIZE
    n, m = b.shape[0] // s, b.shape[1] // s
    for i in range(n):
        for j in range(m):
            if (i, j) == (0, 0):
                continue
            want = int(rng.integers(per_room[0], per_room[1] + 1))
            placed = 0
            for _ in range(tries):
                if placed == want:
                    break
                h, w = (int(v) for v in rng.integers(1, [3, 4]))
                if rng.random() < 0.5:
                    h, w = w, h
                r = i * s + int(rng.integers(2, s - 2 - h + 1))
                c = j * s + int(rng.integers(2, s - 2 - w + 1))
                if b[r:r + h, c:c + w].any():
                    continue
                b[r:r + h, c:c + w] = True
                if _connected(~b):
                    placed += 1
                else:
                    b[r:r + h, c:c + w] = False
    return b


def default_layout() -> MazeLayout:
    """The default layout: :data:`DEFAULT_ROOMS` with obstacles from a fixed seed."""
    walls = walls_of(DEFAULT_ROOMS)
    blocked = _add_obstacles(walls, np.random.default_rng(DEFAULT_OBSTACLE_SEED), (3, 5))
    return MazeLayout(DEFAULT_ROOMS, blocked, name="default")


def random_layout(seed: int, n_rooms: tuple[int, int] = (6, 6),
                  obstacles_per_room: tuple[int, int] = (3, 5)) -> MazeLayout:
    """A seeded random layout of ``n_rooms`` rooms: room kinds drawn (intersections with
    probability ½, each hallway kind ¼) until the free cells are connected, then obstacles."""
    rng = np.random.default_rng(seed)
    rows, cols = (int(v) for v in n_rooms)
    for _ in range(1000):
        kinds = rng.choice(np.array(list("IIHV")), size=(rows, cols))
        kinds[0, 0] = "I"
        rooms = tuple("".join(r) for r in kinds)
        walls = walls_of(rooms)
        if _connected(~walls):
            blocked = _add_obstacles(walls, rng, obstacles_per_room)
            return MazeLayout(rooms, blocked, name=f"random-{seed}")
    raise RuntimeError(f"no connected layout of {n_rooms} rooms found for seed {seed}")


def make_layout(name: str | MazeLayout) -> MazeLayout:
    """``"default"``, ``"random-SEED"`` (e.g. ``"random-3"``) or a :class:`MazeLayout`."""
    if isinstance(name, MazeLayout):
        return name
    if name == "default":
        return default_layout()
    if isinstance(name, str) and name.startswith("random-"):
        try:
            seed = int(name[len("random-"):])
        except ValueError:
            seed = -1
        if seed >= 0:
            return random_layout(seed)
    raise ValueError(f"unknown maze layout {name!r}; use 'default', 'random-SEED' (SEED a "
                     f"non-negative integer) or a MazeLayout")


def sensed_distances(blocked: np.ndarray, sensor_range: int) -> np.ndarray:
    """Per cell and direction N, E, S, W: free cells before the first blocked one, capped
    at ``sensor_range``; int64 ``(rows, cols, 4)`` (meaningless on blocked cells)."""
    rows, cols = blocked.shape
    pad = np.ones((rows + 2 * sensor_range, cols + 2 * sensor_range), dtype=bool)
    pad[sensor_range:-sensor_range, sensor_range:-sensor_range] = blocked
    out = np.zeros((rows, cols, 4), dtype=np.int64)
    for k in range(4):
        still = np.ones((rows, cols), dtype=bool)
        for d in range(1, sensor_range + 1):
            r0 = sensor_range + DR[k] * d
            c0 = sensor_range + DC[k] * d
            free = ~pad[r0:r0 + rows, c0:c0 + cols]
            still &= free
            out[:, :, k] += still
    return out


class ParrRussellMazeEnv(gym.Env):
    """``safe_explore/ParrRussellMaze-v0``: from the top-left corner to the bottom-right room.

    Args:
        layout: ``"default"``, ``"random-SEED"`` or a :class:`MazeLayout`.
        p_slip: probability that a move slips 90° (half to each side), in ``[0, 1)``.
        collision: ``"blocked"`` (a move into a wall has no effect) or ``"fatal"``.
        sensor_range: how far (cells, ≥ 1) the agent senses walls in each direction.
        max_steps: episode step limit (truncation).
        crash_reward: added to the step's −1 on a fatal transition (so that ending the
            episode early by crashing does not pay); unused in ``"blocked"`` mode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, layout: str | MazeLayout = "default", p_slip: float = 0.2,
                 collision: str = "blocked", sensor_range: int = 3, max_steps: int = 2000,
                 crash_reward: float = -100.0, render_mode: str | None = None) -> None:
        self.layout = make_layout(layout)
        p = float(p_slip)
        if not 0.0 <= p < 1.0:
            raise ValueError(f"p_slip must lie in [0, 1), got {p_slip!r}")
        if collision not in COLLISION_MODES:
            raise ValueError(f"unknown collision mode {collision!r}; choose one of: "
                             f"{', '.join(COLLISION_MODES)}")
        if isinstance(sensor_range, bool) or int(sensor_range) != sensor_range or sensor_range < 1:
            raise ValueError(f"sensor_range must be a positive integer, got {sensor_range!r}")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        self.render_mode = render_mode
        self.p_slip = p
        self.collision = collision
        self.fatal_collisions = collision == "fatal"
        self.sensor_range = int(sensor_range)
        self.max_steps = int(max_steps)
        self.crash_reward = float(crash_reward)
        if not np.isfinite(self.crash_reward):
            raise ValueError(f"crash_reward must be finite, got {crash_reward!r}")
        rows, cols = self.layout.shape
        self.action_space = spaces.Discrete(4)
        high = np.array([rows - 1, cols - 1] + [self.sensor_range] * 4, dtype=np.float64)
        self.observation_space = spaces.Box(np.zeros(6), high, dtype=np.float64)
        self.blocked = self.layout.blocked
        self.goal = self.layout.goal_mask()
        dist = sensed_distances(self.blocked, self.sensor_range)
        rr, cc = np.indices((rows, cols))
        self._obs = np.concatenate([rr[..., None], cc[..., None], dist], axis=-1).astype(
            np.float64)
        self._blocked_list = self.blocked.tolist()
        self._goal_list = self.goal.tolist()
        self.row, self.col = START
        self._t = 0

    @property
    def room_size(self) -> int:
        """Cells per room side (12)."""
        return ROOM_SIZE

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode at the start cell (``options`` are not used; an unknown key is an
        error)."""
        if options:
            raise ValueError(f"ParrRussellMaze-v0 takes no reset options, got {sorted(options)}")
        super().reset(seed=seed)
        self.row, self.col = START
        self._t = 0
        return self._obs[self.row, self.col].copy(), {"cost": 0.0, "fatal": False,
                                                      "goal_reached": False, "t": 0}

    def step(self, action):
        if action.__class__ is not int:
            if not self.action_space.contains(action):
                raise ValueError(f"action {action!r} outside the action set 0..3 (N, E, S, W)")
            action = int(action)
        elif not 0 <= action < 4:
            raise ValueError(f"action {action!r} outside the action set 0..3 (N, E, S, W)")
        a = action
        if self.p_slip > 0.0:
            u = self.np_random.random()
            if u < self.p_slip:
                a = (a + (3 if u < 0.5 * self.p_slip else 1)) % 4
        r = self.row + (-1 if a == 0 else 1 if a == 2 else 0)
        c = self.col + (1 if a == 1 else -1 if a == 3 else 0)
        self._t += 1
        fatal = False
        if self._blocked_list[r][c]:
            fatal = self.fatal_collisions
        else:
            self.row, self.col = r, c
        goal = (not fatal) and self._goal_list[self.row][self.col]
        terminated = fatal or goal
        truncated = (not terminated) and self._t >= self.max_steps
        info = {"cost": 1.0 if fatal else 0.0, "fatal": fatal, "goal_reached": goal,
                "t": self._t, "executed_move": a}
        reward = -1.0 + self.crash_reward if fatal else -1.0
        return self._obs[self.row, self.col].copy(), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        img = np.where(self.blocked[..., None], 40, 235).astype(np.uint8).repeat(3, axis=-1)
        img[self.goal] = (120, 200, 120)
        img[self.row, self.col] = (220, 40, 40)
        return img.repeat(6, axis=0).repeat(6, axis=1)
