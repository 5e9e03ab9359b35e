"""The maze agent's map: what it has sensed of a maze whose layout it does not know.

The maze's structure is known (rooms of ``room_size × room_size`` cells on an
``n_rooms`` grid); its walls and obstacles are not. Each observation ``(row, col, d_N,
d_E, d_S, d_W)`` of a four-direction range sensor of range ``R`` shows the agent's cell and
``d_k`` cells each way free, and the cell ``d_k + 1`` away blocked when ``d_k < R``
(:meth:`MazeMap.update`). Cells only ever go unknown → free or unknown → blocked.
"""

from __future__ import annotations

import numpy as np

UNKNOWN, FREE, BLOCKED = 0, 1, 2
_DR = (-1, 0, 1, 0)
_DC = (0, 1, 0, -1)


class MazeMap:
    """Unknown / free / blocked cells of a maze of ``n_rooms`` rooms of ``room_size`` cells."""

    def __init__(self, n_rooms: tuple[int, int], room_size: int, sensor_range: int) -> None:
        self.n_rooms = (int(n_rooms[0]), int(n_rooms[1]))
        if min(self.n_rooms) < 1 or int(room_size) < 3 or int(sensor_range) < 1:
            raise ValueError(f"bad maze map geometry: n_rooms {n_rooms}, room_size "
                             f"{room_size}, sensor_range {sensor_range}")
        self.room_size = int(room_size)
        self.sensor_range = int(sensor_range)
        self.shape = (self.n_rooms[0] * self.room_size, self.n_rooms[1] * self.room_size)
        self.status = np.zeros(self.shape, dtype=np.int8)

    def update(self, obs) -> None:
        """Record what observation ``obs`` shows (see the module docstring)."""
        r, c = int(obs[0]), int(obs[1])
        rows, cols = self.shape
        st = self.status
        st[r, c] = FREE
        for k in range(4):
            d = int(obs[2 + k])
            dr, dc = _DR[k], _DC[k]
            for i in range(1, d + 1):
                st[r + dr * i, c + dc * i] = FREE
            if d < self.sensor_range:
                rb, cb = r + dr * (d + 1), c + dc * (d + 1)
                if 0 <= rb < rows and 0 <= cb < cols:
                    st[rb, cb] = BLOCKED

    def room_of(self, row: int, col: int) -> tuple[int, int]:
        """The ``(room row, room column)`` holding map cell ``(row, col)``."""
        return row // self.room_size, col // self.room_size

    def side_closed(self, room: tuple[int, int], direction: int) -> bool:
        """Whether the map proves that no move crosses side ``direction`` (0..3 = N, E, S,
        W) of ``room``: the neighbour is outside the maze, or at every position along the
        side (corners excluded) the room's edge cell or the neighbour's facing cell is
        known blocked."""
        i, j = room
        ni, nj = i + _DR[direction], j + _DC[direction]
        if not (0 <= ni < self.n_rooms[0] and 0 <= nj < self.n_rooms[1]):
            return True
        s = self.room_size
        r0, c0 = i * s, j * s
        span = slice(1, s - 1)
        st = self.status
        if direction in (0, 2):
            edge = r0 if direction == 0 else r0 + s - 1
            face = edge - 1 if direction == 0 else edge + 1
            a = st[edge, c0:c0 + s][span]
            b = st[face, c0:c0 + s][span]
        else:
            edge = c0 + s - 1 if direction == 1 else c0
            face = edge + 1 if direction == 1 else edge - 1
            a = st[r0:r0 + s, edge][span]
            b = st[r0:r0 + s, face][span]
        return bool(((a == BLOCKED) | (b == BLOCKED)).all())
