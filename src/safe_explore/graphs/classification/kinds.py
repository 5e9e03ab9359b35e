"""Violation kinds and types of the vertex classification
(:mod:`~safe_explore.graphs.classification`), and the checks of its inputs (horizon, cells)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hypergraph import Hypergraph

#: violation kinds, most undesirable first
VIOLATION_KINDS: tuple[str, ...] = ("collision", "map", "speed")
#: undesirability rank of each kind (0 = the most undesirable)
UNDESIRABILITY: dict[str, int] = {k: i for i, k in enumerate(VIOLATION_KINDS)}
#: the label :meth:`~safe_explore.graphs.classification.VertexClassifier.edge_types` gives
#: an image leaving the grid
OUTSIDE = "outside-grid"
#: default horizon ``L`` (steps)
DEFAULT_HORIZON = 10


def check_kind(kind: str) -> str:
    """``kind`` if it is a known violation kind, else a ValueError naming them."""
    if kind not in UNDESIRABILITY:
        raise ValueError(f"unknown violation type kind {kind!r}; choose one of "
                         f"{', '.join(VIOLATION_KINDS)}")
    return kind


@dataclass(frozen=True)
class ViolationType:
    """A violation type: ``name`` (unique in a classifier), ``kind``
    (:data:`VIOLATION_KINDS`) and whether it is ``static`` (kept by
    :meth:`~safe_explore.graphs.classification.VertexClassifier.reset`: the map and speed
    limits) or perceived (obstacles)."""

    name: str
    kind: str
    static: bool = False

    def __post_init__(self) -> None:
        check_kind(self.kind)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a violation type needs a non-empty name, got {self.name!r}")

    @property
    def rank(self) -> int:
        """Undesirability rank (0 = the most undesirable kind)."""
        return UNDESIRABILITY[self.kind]


def _check_horizon(horizon) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) \
            or not 1 <= int(horizon) <= 1 << 20:
        raise ValueError(f"horizon must be an integer in 1..2^20, got {horizon!r}")
    return int(horizon)


def _as_cells(graph: Hypergraph, cells, name: str) -> np.ndarray:
    """Sorted unique int64 vertex ids from a bool ``(V,)`` / grid-shaped mask or ids."""
    c = np.asarray(cells)
    if c.dtype == np.bool_:
        if c.shape == tuple(graph.grid.shape):
            c = c.reshape(-1)
        if c.shape != (graph.n_vertices,):
            raise ValueError(f"cells of {name!r} must be a mask of shape ({graph.n_vertices},) "
                             f"or {graph.grid.shape}, got {c.shape}")
        return np.flatnonzero(c).astype(np.int64)
    if c.size and not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"cells of {name!r} must be a boolean mask or integer vertex ids, "
                         f"got dtype {c.dtype}")
    ids = c.reshape(-1).astype(np.int64, copy=False)
    if ids.size > 1 and not (ids[1:] > ids[:-1]).all():
        ids = np.unique(ids)
    if ids.size and (ids[0] < 0 or ids[-1] >= graph.n_vertices):
        raise ValueError(f"cells of {name!r}: vertex ids outside 0..{graph.n_vertices - 1}")
    return ids
