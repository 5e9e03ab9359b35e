"""Graph methods (METHODS.md §6): hypergraphs of a bounding model over a tiling, pruning
against an operational envelope, online re-pruning, the graph shield, and the double
integrator correctness anchor. See ``docs/graphs.md``."""

from safe_explore.graphs.anchor import (
    double_integrator_grid,
    double_integrator_kernel_study,
    double_integrator_model,
    double_integrator_pruned,
    in_kernel,
    kernel_area,
)
from safe_explore.graphs.checker import CheckReport, check_pruned_graph
from safe_explore.graphs.hypergraph import GraphSettings, Hypergraph, generate_hypergraph
from safe_explore.graphs.io import load_graph, save_graph
from safe_explore.graphs.preview_shield import PreviewGraphShield
from safe_explore.graphs.pruning import (
    LEVEL_ALIVE,
    PrunedGraph,
    envelope_from_boxes,
    envelope_from_predicate,
    prune,
)
from safe_explore.graphs.repruning import OnlinePruner
from safe_explore.graphs.shield import GraphShield
from safe_explore.graphs.tiling import (
    cell_boxes,
    cell_centers,
    flat_index,
    locate,
    multi_index,
)

__all__ = [
    "LEVEL_ALIVE",
    "CheckReport",
    "GraphSettings",
    "GraphShield",
    "Hypergraph",
    "OnlinePruner",
    "PreviewGraphShield",
    "PrunedGraph",
    "cell_boxes",
    "cell_centers",
    "check_pruned_graph",
    "double_integrator_grid",
    "double_integrator_kernel_study",
    "double_integrator_model",
    "double_integrator_pruned",
    "envelope_from_boxes",
    "envelope_from_predicate",
    "flat_index",
    "generate_hypergraph",
    "in_kernel",
    "kernel_area",
    "load_graph",
    "locate",
    "multi_index",
    "prune",
    "save_graph",
]
