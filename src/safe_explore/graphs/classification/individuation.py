"""Obstacle individuation (module docstring of :mod:`~safe_explore.graphs.classification`):
the perceived FATAL map cells split into connected components, each one collision type
whose cells are its *belief* (:func:`belief_cells`), tracked across an episode by
:class:`ObstacleTracker`."""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.perception.knowledge_map import FATAL, FREE


@nb.njit(cache=True)
def _label(fatal, shape, labels):
    """Connected components of ``fatal`` (flat, C order over ``shape``) with the full
    ``3^d - 1`` neighbourhood; ``labels`` -1 off ``fatal``, else 0..n-1 by first cell."""
    n = fatal.shape[0]
    d = shape.shape[0]
    strd = np.ones(d, dtype=np.int64)
    for k in range(d - 2, -1, -1):
        strd[k] = strd[k + 1] * shape[k + 1]
    for i in range(n):
        labels[i] = -1
    stack = np.empty(n, dtype=np.int64)
    idx = np.empty(d, dtype=np.int64)
    off = np.empty(d, dtype=np.int64)
    n_lab = 0
    for start in range(n):
        if not fatal[start] or labels[start] >= 0:
            continue
        labels[start] = n_lab
        top = 0
        stack[top] = start
        top += 1
        while top > 0:
            top -= 1
            u = stack[top]
            for k in range(d):
                idx[k] = (u // strd[k]) % shape[k]
                off[k] = -1
            while True:
                w = 0
                ok = True
                zero = True
                for k in range(d):
                    x = idx[k] + off[k]
                    if x < 0 or x >= shape[k]:
                        ok = False
                        break
                    if off[k] != 0:
                        zero = False
                    w += x * strd[k]
                if ok and not zero and fatal[w] and labels[w] < 0:
                    labels[w] = n_lab
                    stack[top] = w
                    top += 1
                k = d - 1
                while k >= 0:
                    if off[k] < 1:
                        off[k] += 1
                        break
                    off[k] = -1
                    k -= 1
                if k < 0:
                    break
        n_lab += 1
    return n_lab


def label_components(fatal: np.ndarray) -> tuple[np.ndarray, int]:
    """``(labels, n)``: connected components of a bool array (full neighbourhood); labels
    ``-1`` off the mask, ``0..n-1`` numbered by their first cell in C order."""
    f = np.ascontiguousarray(np.asarray(fatal, dtype=bool))
    labels = np.empty(f.size, dtype=np.int64)
    n = _label(f.reshape(-1), np.asarray(f.shape, dtype=np.int64), labels)
    return labels.reshape(f.shape), int(n)


def belief_cells(status: np.ndarray, component: np.ndarray, margin: int) -> np.ndarray:
    """The believed cells of one obstacle: the bounding box of ``component`` (bool, map
    shape) grown by ``margin`` cells per side (clipped to the map), minus FREE cells."""
    idx = np.nonzero(component)
    out = np.zeros(status.shape, dtype=bool)
    if not idx[0].size:
        return out
    sl = tuple(slice(max(0, int(i.min()) - margin), min(n, int(i.max()) + 1 + margin))
               for i, n in zip(idx, status.shape, strict=True))
    out[sl] = status[sl] != FREE
    return out


@dataclass
class ObstacleChange:
    """What one :meth:`ObstacleTracker.update` changed: obstacle ids that are ``new``,
    ``grown`` (belief a superset), ``rebuilt`` (belief lost cells seen free) and
    ``merged`` (``keep -> absorbed ids``)."""

    new: list[int]
    grown: list[int]
    rebuilt: list[int]
    merged: dict[int, list[int]]

    @property
    def any(self) -> bool:
        """Whether anything changed."""
        return bool(self.new or self.grown or self.rebuilt or self.merged)


class ObstacleTracker:
    """Individuates obstacles in a knowledge map's status (module docstring).

    :attr:`beliefs` maps a stable obstacle id to its believed map cells (bool, map shape);
    :attr:`components` to its perceived FATAL cells. Ids are never reused in an episode; a
    merge keeps the id of the component with the most FATAL cells (then the lowest id).
    """

    def __init__(self, map_grid: Grid, margin: int = 1, monotone: bool = True) -> None:
        if isinstance(margin, bool) or not isinstance(margin, int | np.integer) or margin < 0:
            raise ValueError(f"belief margin must be an integer >= 0, got {margin!r}")
        self.grid = map_grid
        self.margin = int(margin)
        self.monotone = bool(monotone)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: no obstacles, ids from 0."""
        self.beliefs: dict[int, np.ndarray] = {}
        self.components: dict[int, np.ndarray] = {}
        self._next = 0
        self._n_fatal = 0

    def update(self, status: np.ndarray) -> ObstacleChange:
        """Re-individuate from the map ``status`` (UNKNOWN/FREE/FATAL codes)."""
        st = np.asarray(status)
        if st.shape != tuple(self.grid.shape):
            raise ValueError(f"status must have the map shape {self.grid.shape}, got {st.shape}")
        fatal = st == FATAL
        change = ObstacleChange([], [], [], {})
        n_fatal = int(np.count_nonzero(fatal))
        if n_fatal == self._n_fatal:
            return change
        self._n_fatal = n_fatal
        labels, n = label_components(fatal)
        owners: dict[int, list[int]] = {}
        for oid, comp in self.components.items():
            lab = int(labels[comp][0])  # an old component lies in one new component
            owners.setdefault(lab, []).append(oid)
        comps: dict[int, np.ndarray] = {}
        beliefs: dict[int, np.ndarray] = {}
        for lab in range(n):
            comp = labels == lab
            olds = owners.get(lab, [])
            if not olds:
                oid = self._next
                self._next += 1
                change.new.append(oid)
            else:
                oid = max(olds, key=lambda o: (int(self.components[o].sum()), -o))
                others = sorted(o for o in olds if o != oid)
                if others:
                    change.merged[oid] = others
            b = belief_cells(st, comp, self.margin)
            if olds and oid not in change.new:
                prev = self.beliefs[oid]
                for o in change.merged.get(oid, []):
                    prev = prev | self.beliefs[o]
                if self.monotone:
                    b = b | prev
                if not np.array_equal(prev, b):
                    (change.grown if not (prev & ~b).any() else change.rebuilt).append(oid)
            comps[oid] = comp
            beliefs[oid] = b
        self.components = comps
        self.beliefs = beliefs
        return change
