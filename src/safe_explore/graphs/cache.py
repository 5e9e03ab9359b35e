"""On-disk cache of generated hypergraphs, keyed by everything the look-up matrices depend on.

Generating a graph of 10^6 vertices costs seconds to minutes; experiments build the same
graph in every job. :func:`cached_hypergraph` returns the graph of ``(model, grid,
settings)`` from ``cache_dir`` when a file for exactly that input exists and verifies, and
otherwise generates it and stores it (atomically, so parallel jobs racing to build the same
graph are harmless: the last complete file wins and every file is complete).

**Key** (:func:`graph_cache_key`): the SHA-256 of the canonical JSON of

* the model's :meth:`~safe_explore.models.base.BoundingModel.describe` (matrices, bounds,
  actions, ``dt``) and its class,
* the SHA-256 of the source files that compute the matrices: the model's class module, its
  ``dynamics`` function when it has one, and :data:`GRAPH_SOURCE_MODULES` (the interval
  arithmetic and its widening constants, boxes, the bounding models, grid, tiling and
  generation): a change of the code or of a constant invalidates the cache, not only a
  change of the numbers,
* the grid (origin, cell size and shape as exact ``float.hex`` strings),
* the generation method and the package version.

**Files**: ``<label>-<key[:20]>.npz`` written by :func:`~safe_explore.graphs.io.save_graph`
(``allow_pickle=False`` on read, a SHA-256 per array and over the metadata) with the full key
in the metadata's ``extra``. A file that fails verification, or whose recorded key differs,
is logged as a warning and rebuilt. The cache directory is ``cache_dir`` if given, else the
environment variable ``SAFE_EXPLORE_CACHE_DIR``, else ``$XDG_CACHE_HOME/safe_explore/graphs``
(``~/.cache/safe_explore/graphs``). Nothing is ever deleted; remove the directory to reclaim
space.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import os
import re
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from safe_explore import _version
from safe_explore.geometry.grid import Grid
from safe_explore.io import to_jsonable
from safe_explore.models.base import BoundingModel

from .hypergraph import GraphSettings, Hypergraph, generate_hypergraph
from .io import load_graph, read_metadata, save_graph

logger = logging.getLogger(__name__)

#: environment variable naming the cache directory
CACHE_ENV = "SAFE_EXPLORE_CACHE_DIR"
#: bump when the key's recipe changes
KEY_VERSION = 2
_LABEL = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class CachedGraph:
    """Result of :func:`cached_hypergraph`: the graph, its file, whether the file was reused
    (``hit``) and the seconds spent loading (hit) or generating and saving (miss)."""

    graph: Hypergraph
    path: Path
    hit: bool
    seconds: float


def default_cache_dir() -> Path:
    """``$SAFE_EXPLORE_CACHE_DIR``, else ``$XDG_CACHE_HOME/safe_explore/graphs`` (default
    ``~/.cache/safe_explore/graphs``)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "safe_explore" / "graphs"


@lru_cache(maxsize=64)
def _file_sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


#: the modules whose source decides a graph's matrices besides the model's own: the
#: interval arithmetic and its constants (REL_WIDEN, ABS_WIDEN, INDEX_TOL), boxes, the
#: bounding models, grids and tilings, and generation
GRAPH_SOURCE_MODULES: tuple[str, ...] = (
    "safe_explore.interval", "safe_explore.boxes", "safe_explore.models.base",
    "safe_explore.models.linear", "safe_explore.models.nonlinear",
    "safe_explore.models.monitor", "safe_explore.geometry.grid",
    "safe_explore.geometry.tiling", "safe_explore.graphs.hypergraph")


def _code_hashes(model: BoundingModel) -> dict[str, str]:
    """SHA-256 of the source that decides the matrices (missing sources are named as such):
    the model's module and every module of :data:`GRAPH_SOURCE_MODULES`."""
    import importlib

    out: dict[str, str] = {}
    objs: list[tuple[str, Any]] = [("model_module", type(model))]
    for name in GRAPH_SOURCE_MODULES:
        try:
            objs.append((name, importlib.import_module(name)))
        except ImportError:
            out[name] = "unavailable"
    for name, obj in objs:
        try:
            out[name] = _file_sha256(str(inspect.getsourcefile(obj)))
        except (TypeError, OSError):
            out[name] = "unavailable"
    dyn = getattr(model, "dynamics", None)
    if callable(dyn):
        try:
            out["dynamics"] = hashlib.sha256(inspect.getsource(dyn).encode()).hexdigest()
        except (TypeError, OSError):
            code = getattr(dyn, "__code__", None)
            out["dynamics"] = (hashlib.sha256(code.co_code).hexdigest() if code is not None
                               else f"unavailable:{getattr(dyn, '__qualname__', repr(dyn))}")
    return out


def graph_cache_key(model: BoundingModel, grid: Grid,
                    settings: GraphSettings | None = None) -> str:
    """Hex SHA-256 identifying the graph of ``model`` over ``grid`` (module docstring)."""
    if not isinstance(model, BoundingModel):
        raise ValueError(f"graph cache needs a BoundingModel, got {type(model).__name__}")
    if not isinstance(grid, Grid):
        raise ValueError(f"graph cache needs a Grid, got {type(grid).__name__}")
    settings = settings or GraphSettings()
    doc = {
        "key_version": KEY_VERSION,
        "package_version": _version.__version__,
        "model_class": f"{type(model).__module__}.{type(model).__qualname__}",
        "model": to_jsonable(model.describe()),
        "code": _code_hashes(model),
        "grid": {"origin": [float(x).hex() for x in grid.origin],
                 "cell_size": [float(x).hex() for x in grid.cell_size],
                 "shape": [int(n) for n in grid.shape]},
        "method": settings.method,
    }
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def graph_cache_path(model: BoundingModel, grid: Grid, settings: GraphSettings | None = None,
                     cache_dir: str | os.PathLike | None = None, label: str = "graph") -> Path:
    """Where :func:`cached_hypergraph` keeps the graph of these inputs."""
    key = graph_cache_key(model, grid, settings)
    stem = _LABEL.sub("_", label).strip("_") or "graph"
    base = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return base / f"{stem[:80]}-{key[:20]}.npz"


def cached_hypergraph(model: BoundingModel, grid: Grid, settings: GraphSettings | None = None,
                      cache_dir: str | os.PathLike | None = None,
                      label: str = "graph") -> CachedGraph:
    """The hypergraph of ``model`` over ``grid``, from the cache when possible.

    ``label`` only names the file (e.g. the task). Equivalent to
    :func:`~safe_explore.graphs.hypergraph.generate_hypergraph` (identical arrays) except
    for the time it takes. Raises ValueError on bad inputs (as ``generate_hypergraph``) and
    ``OSError`` when the cache directory cannot be created or written.
    """
    settings = settings or GraphSettings()
    key = graph_cache_key(model, grid, settings)
    path = graph_cache_path(model, grid, settings, cache_dir, label)
    t0 = time.perf_counter()
    if path.exists():
        try:
            meta = read_metadata(path)
            recorded = meta.get("extra", {}).get("cache_key")
            if recorded != key:
                raise ValueError(f"{path}: recorded key {str(recorded)[:20]}… is not "
                                 f"{key[:20]}…")
            graph = load_graph(path)
            if not isinstance(graph, Hypergraph):
                raise ValueError(f"{path}: holds a pruned graph, not a hypergraph")
            return CachedGraph(graph, path, True, time.perf_counter() - t0)
        except (ValueError, OSError, KeyError, EOFError) as exc:
            logger.warning("graph cache: %s; rebuilding it", exc)
    if model.state_dim != grid.ndim:  # the same error generate_hypergraph raises, early
        raise ValueError(f"model has state dimension {model.state_dim}, grid has "
                         f"{grid.ndim} dimensions")
    graph = generate_hypergraph(model, grid, settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_graph(path, graph, extra={"cache_key": key, "label": label})
    logger.info("graph cache: stored %s (%d vertices)", path, graph.n_vertices)
    return CachedGraph(graph, path, False, time.perf_counter() - t0)

