"""Shared test cases for the graph tests: small random hypergraphs."""

import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.graphs import Hypergraph


def random_graph(rng: np.random.Generator, max_dim: int = 3, p_out: float = 0.05,
                 settings: dict | None = None) -> Hypergraph:
    """1–``max_dim`` D grids of 2–6 cells per axis, image boxes up to 3 cells wide, a share
    ``p_out`` of edges leaving the grid."""
    d = int(rng.integers(1, max_dim + 1))
    shape = tuple(int(x) for x in rng.integers(2, 7, size=d))
    grid = Grid(np.zeros(d), 1.0, shape)
    v, n_a = grid.n_cells, int(rng.integers(1, 4))
    top = np.asarray(shape) - 1
    c = rng.integers(0, np.asarray(shape), size=(v, n_a, d))
    w = rng.integers(0, 3, size=(v, n_a, d))
    lo = np.clip(c - w // 2, 0, top).astype(np.uint8)
    hi = np.clip(c + (w + 1) // 2, 0, top).astype(np.uint8)
    return Hypergraph(grid, n_a, lo, hi, rng.random((v, n_a)) < p_out, 0.1,
                      {} if settings is None else settings)
