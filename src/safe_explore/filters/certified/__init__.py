"""The certified family (docs/methods.md §10): the graph-certified filter, its saved
certificate and checker, and the invariant-polytope filter with its synthesis and checker."""
