"""Graph shields: the pruned-graph shield, the moving-envelope preview shield, the
graph-metric filter (Ch.5) and Vertex Classification (Ch.6)."""
