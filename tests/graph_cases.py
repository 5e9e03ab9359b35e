"""Shared test cases for the graph tests: small random hypergraphs."""

import numpy as np

from safe_explore.geometry.grid import Grid
from safe_explore.graphs import Hypergraph


def random_graph(rng: np.random.Generator) -> Hypergraph:
    """1–3 D grids of 2–6 cells per axis, image boxes up to 3 cells wide, ~5 % out edges."""
    d = int(rng.integers(1, 4))
    shape = tuple(int(x) for x in rng.integers(2, 7, size=d))
    grid = Grid(np.zeros(d), 1.0, shape)
    v, n_a = grid.n_cells, int(rng.integers(1, 4))
    top = np.asarray(shape) - 1
    c = rng.integers(0, np.asarray(shape), size=(v, n_a, d))
    w = rng.integers(0, 3, size=(v, n_a, d))
    lo = np.clip(c - w // 2, 0, top).astype(np.uint8)
    hi = np.clip(c + (w + 1) // 2, 0, top).astype(np.uint8)
    return Hypergraph(grid, n_a, lo, hi, rng.random((v, n_a)) < 0.05, 0.1, {})
