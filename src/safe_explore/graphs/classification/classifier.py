"""The vertex classifier (:mod:`~safe_explore.graphs.classification`): the public class
over the layers :class:`~safe_explore.graphs.classification.planes.TypeSlots` (state),
:class:`~safe_explore.graphs.classification.updates.TypeUpdates` (updates) and
:class:`~safe_explore.graphs.classification.queries.TypeQueries` (queries), and
:func:`classify`."""

from __future__ import annotations

from collections.abc import Mapping

from ..hypergraph import Hypergraph
from ..pruning import ReverseIndex
from .kinds import DEFAULT_HORIZON, ViolationType
from .queries import TypeQueries


class VertexClassifier(TypeQueries):
    """Levels and coefficients of every vertex for every violation type, kept up to date as
    types are added, grown, merged or removed (the package docstring of
    :mod:`~safe_explore.graphs.classification`).

    Args:
        graph: the hypergraph.
        horizon: ``L``, the cap of the levels in the scores (steps, ``>= 1``).
        index: the graph's :class:`~safe_explore.graphs.pruning.ReverseIndex` to share
            (None builds one).
        capacity: type slots allocated at first (grown by doubling).
        structured: use the bitplane fast path (:mod:`~safe_explore.graphs.structured_levels`)
            when the graph is translation invariant along its first axes (checked exactly
            on every edge): None (default) when detected, False never. The results are the
            same either way (tested).

    State per type slot: raw levels (``int32``), the engine's alive-action bitmask and
    witness per vertex, and a coefficient count (``uint8``): 8 bytes per vertex for 9
    actions. Shared: the reverse index, the engine scratch, the base state.
    """

    def __init__(self, graph: Hypergraph, horizon: int = DEFAULT_HORIZON,
                 index: ReverseIndex | None = None, capacity: int = 4,
                 structured: bool | None = None) -> None:
        super().__init__(graph, horizon, index, capacity, structured)

    @property
    def types(self) -> tuple[ViolationType, ...]:
        """The types in insertion order (the order of :meth:`edge_scores`' intensities)."""
        return tuple(self._types.values())

    @property
    def type_names(self) -> tuple[str, ...]:
        """Names of the current violation types, in the order they were added."""
        return tuple(self._types)

    def ordered_types(self) -> tuple[ViolationType, ...]:
        """The types by undesirability (most undesirable first; ties by name)."""
        return tuple(sorted(self._types.values(), key=lambda t: (t.rank, t.name)))

    def __contains__(self, name: str) -> bool:
        return name in self._types


def classify(graph: Hypergraph, violations: Mapping[str, tuple[str, object]],
             horizon: int = DEFAULT_HORIZON, index: ReverseIndex | None = None
             ) -> VertexClassifier:
    """A :class:`VertexClassifier` with the static types ``{name: (kind, cells)}``."""
    vc = VertexClassifier(graph, horizon, index, capacity=max(1, len(violations)))
    for name, (kind, cells) in violations.items():
        vc.add_type(name, kind, cells, static=True)
    return vc
