"""Graph methods (docs/methods.md §6): hypergraphs of a bounding model over a tiling, pruning
against an operational envelope, online re-pruning and the double integrator correctness anchor (the
shields built on them are filters: :mod:`safe_explore.filters`). See ``docs/graphs.md``."""

from safe_explore.graphs.anchor import (
    double_integrator_grid,
    double_integrator_kernel_study,
    double_integrator_model,
    double_integrator_pruned,
    in_kernel,
    kernel_area,
)
from safe_explore.graphs.block_generate import GeneratedBlocks
from safe_explore.graphs.block_store import BlockStore, generate_block_store, write_block_store
from safe_explore.graphs.blocked import prune_blocked, prune_blocks
from safe_explore.graphs.cache import CachedGraph, cached_hypergraph, graph_cache_key
from safe_explore.graphs.checker import CheckReport, check_pruned_graph
from safe_explore.graphs.compact import (
    CompactHypergraph,
    CompactPrunedGraph,
    build_compact_index,
    compact_hypergraph,
    prune_compact,
)
from safe_explore.graphs.hypergraph import GraphSettings, Hypergraph, generate_hypergraph
from safe_explore.graphs.io import load_graph, save_graph
from safe_explore.graphs.pruning import (
    LEVEL_ALIVE,
    PrunedGraph,
    envelope_from_boxes,
    envelope_from_predicate,
    prune,
)
from safe_explore.graphs.repruning import OnlinePruner

__all__ = [
    "BlockStore",
    "CachedGraph",
    "LEVEL_ALIVE",
    "CheckReport",
    "CompactHypergraph",
    "CompactPrunedGraph",
    "GeneratedBlocks",
    "GraphSettings",
    "Hypergraph",
    "OnlinePruner",
    "PrunedGraph",
    "build_compact_index",
    "cached_hypergraph",
    "check_pruned_graph",
    "compact_hypergraph",
    "double_integrator_grid",
    "double_integrator_kernel_study",
    "double_integrator_model",
    "double_integrator_pruned",
    "envelope_from_boxes",
    "envelope_from_predicate",
    "generate_block_store",
    "generate_hypergraph",
    "graph_cache_key",
    "in_kernel",
    "kernel_area",
    "load_graph",
    "prune",
    "prune_blocked",
    "prune_compact",
    "prune_blocks",
    "save_graph",
    "write_block_store",
]
from .metrics import OperativeMetric, ProximityMetric, fatal_vertices, graph_metric  # noqa: E402,F401
