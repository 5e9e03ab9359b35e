"""The on-disk graph cache: hits return identical matrices, any change of the inputs misses,
corrupt or foreign files are rebuilt, never trusted."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from safe_explore.geometry.grid import Grid
from safe_explore.graphs.anchor import double_integrator_model
from safe_explore.graphs.cache import (
    CACHE_ENV,
    cached_hypergraph,
    default_cache_dir,
    graph_cache_key,
    graph_cache_path,
)
from safe_explore.graphs.hypergraph import GraphSettings, generate_hypergraph
from safe_explore.graphs.io import read_metadata, save_graph


def _grid(n=12):
    return Grid(np.array([-1.0, -1.0]), np.array([2.0 / n, 2.0 / n]), (n, n))


def _same(a, b):
    assert a.n_actions == b.n_actions and a.dt == b.dt
    for name in ("lo", "hi", "out"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(a, name).dtype == getattr(b, name).dtype


def test_miss_then_hit_gives_the_generated_graph(tmp_path):
    model, grid = double_integrator_model(0.1), _grid()
    first = cached_hypergraph(model, grid, cache_dir=tmp_path, label="di")
    assert not first.hit and first.path.exists() and first.path.name.startswith("di-")
    second = cached_hypergraph(model, grid, cache_dir=tmp_path, label="di")
    assert second.hit and second.path == first.path
    _same(second.graph, generate_hypergraph(model, grid))
    assert read_metadata(second.path)["extra"]["cache_key"] == graph_cache_key(model, grid)
    # written with the umask's file mode (readable by others under the usual 022), not
    # the 0600 of a bare temporary file
    umask = os.umask(0o022)
    os.umask(umask)
    assert first.path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_change_of_model_grid_or_method_is_another_key(tmp_path):
    model, grid = double_integrator_model(0.1), _grid()
    key = graph_cache_key(model, grid)
    assert graph_cache_key(double_integrator_model(0.1), _grid()) == key  # deterministic
    other_grid = Grid(grid.origin, grid.cell_size * (1 + 1e-15), grid.shape)
    assert graph_cache_key(model, other_grid) != key
    assert graph_cache_key(model, _grid(13)) != key
    assert graph_cache_key(model, grid, GraphSettings("standard")) != key
    wider = type(model)(model.A_lo, model.A_hi, model.B_lo, model.B_hi, model.c_lo,
                        model.c_hi * 1.5 + 1e-3, model.actions, model.dt)
    assert graph_cache_key(wider, grid) != key
    # a changed model gets its own file, and its own (different) matrices
    a = cached_hypergraph(model, grid, cache_dir=tmp_path)
    b = cached_hypergraph(wider, grid, cache_dir=tmp_path)
    assert a.path != b.path and not b.hit
    _same(b.graph, generate_hypergraph(wider, grid))


@pytest.mark.parametrize("damage", ["bytes", "foreign"])
def test_corrupt_or_foreign_files_are_rebuilt(tmp_path, caplog, damage):
    model, grid = double_integrator_model(0.1), _grid()
    path = cached_hypergraph(model, grid, cache_dir=tmp_path).path
    if damage == "bytes":
        raw = bytearray(path.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        path.write_bytes(bytes(raw))
    else:  # a valid graph file of another grid under this name
        save_graph(path, generate_hypergraph(model, _grid(10)), extra={"cache_key": "x"})
    with caplog.at_level(logging.WARNING, logger="safe_explore.graphs.cache"):
        again = cached_hypergraph(model, grid, cache_dir=tmp_path)
    assert not again.hit and "rebuilding" in caplog.text
    _same(again.graph, generate_hypergraph(model, grid))
    assert cached_hypergraph(model, grid, cache_dir=tmp_path).hit


def test_cache_directory_and_bad_inputs(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    model = double_integrator_model(0.1)
    assert graph_cache_path(model, _grid(), label="a b/c").parent == tmp_path / "c"
    assert "/" not in graph_cache_path(model, _grid(), label="a b/c").name
    with pytest.raises(ValueError, match="BoundingModel"):
        graph_cache_key("model", _grid())
    with pytest.raises(ValueError, match="Grid"):
        graph_cache_key(model, (3, 3))
    with pytest.raises(ValueError, match="state dimension 2, grid has 1"):
        cached_hypergraph(model, Grid(np.zeros(1), np.ones(1), (4,)), cache_dir=tmp_path)


_KEY_SCRIPT = """
import numpy as np
from safe_explore.geometry.grid import Grid
from safe_explore.graphs.anchor import double_integrator_model
from safe_explore.graphs.cache import graph_cache_key
grid = Grid(np.array([-1.0, -1.0]), np.array([0.25, 0.25]), (8, 8))
print(graph_cache_key(double_integrator_model(0.1), grid))
"""


def _key_of_package(src: str) -> str:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _KEY_SCRIPT], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": src, "NUMBA_DISABLE_JIT": "1"},
                          timeout=300, check=True)
    return proc.stdout.strip().splitlines()[-1]


def test_a_changed_interval_constant_is_another_key(tmp_path):
    """A temporary copy of the package with the interval arithmetic's widening constant
    changed (a module the model's own file only imports) gives another key; the unchanged
    copy gives the same key as the installed source."""
    import shutil
    from pathlib import Path

    import safe_explore

    pkg = Path(safe_explore.__file__).parent
    copy_root = tmp_path / "src"
    shutil.copytree(pkg, copy_root / "safe_explore",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    same = _key_of_package(str(copy_root))
    assert same == _key_of_package(str(pkg.parent))
    interval = copy_root / "safe_explore" / "interval.py"
    text = interval.read_text()
    assert "REL_WIDEN = 4.0 * EPS" in text
    interval.write_text(text.replace("REL_WIDEN = 4.0 * EPS", "REL_WIDEN = 8.0 * EPS"))
    assert _key_of_package(str(copy_root)) != same
