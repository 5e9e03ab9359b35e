"""The compact index's words when the source prediction is poor (graphs/compact.py): an
ill-conditioned mid-point map makes the residuals span so many cells that their codes
overflow a 64-bit word ("hyperedge codes too large"); the index then stores the source's own
indices (``Π shape · A`` codes) and prunes exactly as ``prune``."""

import numpy as np
import pytest

from safe_explore.geometry.grid import Grid
from safe_explore.geometry.tiling import strides
from safe_explore.graphs import check_pruned_graph, generate_hypergraph, prune
from safe_explore.graphs import compact as cx
from safe_explore.models.linear import LinearIntervalModel


def near_singular(eps: float) -> LinearIntervalModel:
    """Two 2-D blocks ``0.45 [[1, 1 - eps], [1, 1]]`` (determinant ``0.2 eps``: ``M⁻¹``
    entries ``~1/eps`` cells, condition ``~4/eps``), 3 actions."""
    blk = 0.45 * np.array([[1.0, 1.0 - eps], [1.0, 1.0]])
    m = np.zeros((4, 4))
    m[:2, :2] = blk
    m[2:, 2:] = blk
    r = 1e-3 * np.abs(m)
    b = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    acts = np.array([[0.0, 0.0], [0.05, 0.0], [0.0, -0.05]])
    return LinearIntervalModel(m - r, m + r, b, b, -0.01 * np.ones(4), 0.01 * np.ones(4),
                               acts, 0.1)


GRID = Grid(-np.ones(4), np.full(4, 0.2), (10, 10, 10, 10))


def predicted_stats(cg: cx.CompactHypergraph) -> np.ndarray:
    """The row build's first pass with the model's own predictor: ``stats`` rows (largest
    extent - 1, least and largest residual, least extent - 1 per axis)."""
    minv, bpred = cx._predictor(cg)
    d = cg.ndim
    stats = np.zeros((4, d), dtype=np.int64)
    big = np.int64(1) << 62
    stats[1], stats[2], stats[3] = big, -big, big
    empty = np.zeros(d, dtype=np.int64)
    adt, nw = cx.alive_dtype(cg.n_actions)
    cx._cx_build(0, cg.params(), strides(cg.grid), minv, bpred, empty, empty, 0, empty, empty,
                 np.zeros(cg.n_vertices + 1, np.int64), np.zeros(0, np.uint16),
                 np.empty((cg.n_vertices, nw), adt), stats)
    return stats


def test_residual_codes_beyond_64_bits_fall_back_to_the_source_index():
    """The case that raised: the predictor's residual codes need more than 2^63 words
    (asserted); the index is built on the source's indices (predictor zero, ``uint16``:
    10^4 cells x 3 actions), the row and block builds agree byte for byte, and the sweep
    gives ``prune``'s levels and edges, which the independent checker accepts."""
    cg = cx.compact_hypergraph(near_singular(1e-4), GRID)
    stats = predicted_stats(cg)
    with pytest.raises(ValueError, match=r"exceed the 2\^63 of a 64-bit word"):
        cx._word_layout(stats[2] - stats[1] + 1, stats[0] - stats[3] + 1, cg.n_actions)
    rows = cx.build_compact_index(cg, _path="rows")
    assert rows.words.dtype == np.uint16 and not rows.minv.any() and not rows.bpred.any()
    blocks = cx.build_compact_index(cg, _path="blocks")
    for name in rows.__dataclass_fields__:
        x, y = getattr(rows, name), getattr(blocks, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        else:
            assert x == y, name
    g = generate_hypergraph(near_singular(1e-4), GRID)
    env = np.random.default_rng(5).random(GRID.n_cells) < 0.995
    p = prune(g, env)
    cp = cx.prune_compact(cg, env, index=rows)
    assert np.array_equal(cp.level, p.level) and np.array_equal(cp.alive_edge, p.alive_edge)
    assert 0 < p.n_alive < env.sum()  # a kernel that is neither empty nor the envelope
    assert check_pruned_graph(cp.to_pruned(g)).ok
    # mutant: the safety check removed (no edge dies) on the same index fails the checker
    assert not check_pruned_graph(cx.prune_compact(cg, env, index=rows, _mutant=2)
                                  .to_pruned(g)).ok


def test_a_wider_predicted_word_gives_way_to_the_source_index():
    """A milder ill-conditioning (``eps = 1e-3``): the residuals would fit ``uint64`` only;
    the source's indices fit ``uint16`` and are taken (a quarter of the memory), the same
    pruning. A well-conditioned model keeps its residual words (the benchmark graphs)."""
    cg = cx.compact_hypergraph(near_singular(1e-3), GRID)
    stats = predicted_stats(cg)
    wide = cx._word_layout(stats[2] - stats[1] + 1, stats[0] - stats[3] + 1, cg.n_actions)
    assert np.dtype(wide[4]).itemsize > 2
    ix = cx.build_compact_index(cg)
    assert ix.words.dtype == np.uint16 and not ix.minv.any()
    env = np.random.default_rng(6).random(GRID.n_cells) < 0.995
    p = prune(generate_hypergraph(near_singular(1e-3), GRID), env)
    cp = cx.prune_compact(cg, env, index=ix)
    assert np.array_equal(cp.level, p.level) and np.array_equal(cp.alive_edge, p.alive_edge)
    assert 0 < p.n_alive < env.sum()
    good = cx.compact_hypergraph(near_singular(0.5), GRID)
    assert cx.build_compact_index(good).minv.any()  # the prediction kept where it is better


def test_word_dtype_names_the_overflow():
    assert cx._word_dtype(1 << 16) == np.uint16 and cx._word_dtype(1 << 63) == np.uint64
    with pytest.raises(ValueError, match=r"hyperedge codes too large .*about 2\^64.* 64-bit word"):
        cx._word_dtype((1 << 64) + 1)
