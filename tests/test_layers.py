"""Architecture checks: the layering of ``safe_explore`` and its import graph.

Layers, bottom to top (an import may only point to the same or a lower layer)::

    0 base         interval, boxes, geometry (and submodules), io
    1 models       models.*
    2 perception   perception.*
    3 graphs       graphs.*
    4 spec         spec (and submodules, if it becomes a package)
    5 filters      filters.*
    6 agents       agents.*
    7 envs         envs.*
    8 experiments  experiments.*
    9 top          cli, and the package ``safe_explore/__init__.py`` itself

The checks are static (``ast``): every ``import``/``from ... import`` of ``safe_explore`` in a
file counts, at module level or inside a function (a lazy import upward is still an upward
arrow) or under ``if TYPE_CHECKING``. Strings passed to ``importlib`` are not imports.
A last check imports the low layers in a fresh interpreter and asserts that they do not load
Gymnasium or SciPy.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections import deque
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PKG = "safe_explore"

#: module (or package prefix) -> layer; a module's layer is its longest matching prefix
LAYERS: dict[str, int] = {
    "safe_explore._version": 0,
    "safe_explore.interval": 0,
    "safe_explore.boxes": 0,
    "safe_explore.geometry": 0,
    "safe_explore.io": 0,
    "safe_explore.models": 1,
    "safe_explore.perception": 2,
    "safe_explore.graphs": 3,
    "safe_explore.spec": 4,
    "safe_explore.filters": 5,
    "safe_explore.agents": 6,
    "safe_explore.envs": 7,
    "safe_explore.experiments": 8,
    "safe_explore.cli": 9,
}
#: exact matches only (the package itself, not everything under it)
EXACT_LAYERS: dict[str, int] = {"safe_explore": 9}
LAYER_NAMES = ["base", "models", "perception", "graphs", "spec", "filters", "agents", "envs",
               "experiments", "top"]

#: imported in a fresh interpreter, these must not load any of FORBIDDEN
LOW_LAYER_IMPORTS = ["safe_explore", "safe_explore.boxes", "safe_explore.interval",
                     "safe_explore.geometry", "safe_explore.geometry.tiling", "safe_explore.io",
                     "safe_explore.models", "safe_explore.perception", "safe_explore.graphs"]
FORBIDDEN = ("gymnasium", "scipy")
#: numba's own ``__init__`` imports bare ``scipy`` (and these private helpers) to check its
#: version whenever SciPy is installed; what must never load is a SciPy *subpackage*
#: (optimize, ndimage, linalg, ...), which only the layers using them may pull in
ALLOWED = ("scipy", "scipy.version", "scipy.__config__")
ALLOWED_PREFIX = "scipy._"
ENV_ID = "safe_explore/Quadrotor2D-v0"

Graph = Mapping[str, Iterable[str]]


# --------------------------------------------------------------------------- static graph


def module_name(path: Path, src: Path = SRC) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve_relative(module: str, is_package: bool, level: int, target: str | None) -> str:
    """Absolute name of ``from <level dots><target> import ...`` written in ``module``."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if level - 1 > len(base) - 1:
        raise ImportError(f"{module}: relative import beyond the top-level package")
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, *([target] if target else [])])


def imports_of(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """``safe_explore`` modules imported anywhere in ``tree`` (the source of ``module``).

    ``from pkg import name`` counts as importing ``pkg.name`` where that is a known module,
    and as importing ``pkg`` for every other name.
    """
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                target = _resolve_relative(module, is_package, node.level, node.module)
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.add(sub if sub in known else target)
    return {m for m in out if (m == PKG or m.startswith(PKG + ".")) and m != module}


def build_graph(src: Path = SRC) -> dict[str, set[str]]:
    """module -> the ``safe_explore`` modules it imports (statically)."""
    files = {module_name(p, src): p for p in sorted((src / PKG).rglob("*.py"))}
    known = set(files)
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[mod] = imports_of(tree, mod, path.name == "__init__.py", known)
    return graph


# --------------------------------------------------------------------------- checkers


def layer_of(module: str) -> int | None:
    if module in EXACT_LAYERS:
        return EXACT_LAYERS[module]
    best = None
    for prefix, layer in LAYERS.items():
        if (module == prefix or module.startswith(prefix + ".")) and (
                best is None or len(prefix) > len(best[0])):
            best = (prefix, layer)
    return None if best is None else best[1]


def unlayered(graph: Graph) -> list[str]:
    """Modules (importers or imported) that the layer table does not cover."""
    mods = set(graph) | {m for targets in graph.values() for m in targets}
    return sorted(m for m in mods if layer_of(m) is None)


def upward_imports(graph: Graph) -> list[str]:
    """``importer -> imported (layer a -> layer b)`` for every import pointing upward."""
    out = []
    for importer in sorted(graph):
        a = layer_of(importer)
        for imported in sorted(graph[importer]):
            b = layer_of(imported)
            if a is not None and b is not None and b > a:
                out.append(f"{importer} -> {imported} "
                           f"(layer {a} {LAYER_NAMES[a]} -> layer {b} {LAYER_NAMES[b]})")
    return out


def strongly_connected(graph: Graph) -> list[list[str]]:
    """Tarjan's SCCs (iterative) of the graph restricted to its own nodes."""
    succ = {v: sorted(w for w in graph[v] if w in graph) for v in sorted(graph)}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    sccs: list[list[str]] = []
    counter = 0
    for root in succ:
        if root in index:
            continue
        work = [(root, iter(succ[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(succ[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    sccs.append(sorted(comp))
    return sccs


def _shortest_cycle(graph: Graph, start: str, members: set[str]) -> list[str] | None:
    """Shortest chain ``start -> ... -> start`` inside ``members`` (BFS)."""
    parent: dict[str, str] = {}
    queue = deque([start])
    seen = {start}
    while queue:
        v = queue.popleft()
        for w in sorted(graph[v]):
            if w == start:
                chain = [v]
                while chain[-1] != start:
                    chain.append(parent[chain[-1]])
                return [*reversed(chain), start]
            if w in members and w not in seen:
                seen.add(w)
                parent[w] = v
                queue.append(w)
    return None


def import_cycles(graph: Graph) -> list[str]:
    """Import cycles as chains ``a -> b -> ... -> a`` (the shortest through each module)."""
    out = []
    for comp in strongly_connected(graph):
        members = set(comp)
        if len(comp) == 1 and comp[0] not in graph[comp[0]]:
            continue
        seen: set[tuple[str, ...]] = set()
        for start in comp:
            cycle = _shortest_cycle(graph, start, members)
            if cycle is None:
                continue
            ring = cycle[:-1]
            i = ring.index(min(ring))
            key = tuple(ring[i:] + ring[:i])
            if key not in seen:
                seen.add(key)
                out.append(" -> ".join([*key, key[0]]))
    return out


# --------------------------------------------------------------------------- tests


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return build_graph()


def test_every_module_has_a_layer(graph):
    missing = unlayered(graph)
    assert not missing, ("modules not in the layer table of tests/test_layers.py "
                         "(each must be given a layer):\n  " + "\n  ".join(missing))


def test_no_upward_imports(graph):
    bad = upward_imports(graph)
    assert not bad, "upward imports:\n  " + "\n  ".join(bad)


def test_no_import_cycles(graph):
    bad = import_cycles(graph)
    assert not bad, "import cycles:\n  " + "\n  ".join(bad)


#: inside ``filters``: the families sit between the shared interface (``base``) and the one
#: path (``wrapper``, ``factory``, the package ``__init__``); a family imports ``base``, its
#: own modules and the families listed here (the baselines reuse SHERPA's backup search)
FILTER_FAMILIES = ("sherpa", "certified", "shields", "baselines")
FAMILY_MAY_IMPORT = {"baselines": ("sherpa",)}


def filter_family_violations(graph: Graph) -> list[str]:
    """``a -> b`` imports inside ``safe_explore.filters`` that break the family layering."""
    pre = f"{PKG}.filters"
    top = {f"{pre}", f"{pre}.wrapper", f"{pre}.factory"}

    def family(mod: str) -> str | None:
        parts = mod[len(pre) + 1:].split(".") if mod.startswith(pre + ".") else []
        return parts[0] if parts and parts[0] in FILTER_FAMILIES else None

    bad = []
    for mod, targets in graph.items():
        if not mod.startswith(pre):
            continue
        for t in sorted(x for x in targets if x.startswith(pre)):
            fam, tfam = family(mod), family(t)
            if mod == f"{pre}.base" and t != mod:
                bad.append(f"{mod} -> {t} (base imports nothing of filters)")
            elif fam is not None and t in top:
                bad.append(f"{mod} -> {t} (a family imports no wrapper, factory or package)")
            elif (fam is not None and tfam is not None and tfam != fam
                  and tfam not in FAMILY_MAY_IMPORT.get(fam, ())):
                bad.append(f"{mod} -> {t} (family {fam} imports family {tfam})")
    return bad


def test_filter_families_are_layered(graph):
    fams = {m.split(".")[2] for m in graph if m.startswith(f"{PKG}.filters.")}
    assert set(FILTER_FAMILIES) <= fams, f"filter families missing: {fams}"
    bad = filter_family_violations(graph)
    assert not bad, "filter family imports:\n  " + "\n  ".join(bad)
    # the checker can fail
    fake = {f"{PKG}.filters.sherpa.sherpa": {f"{PKG}.filters.certified.certified"},
            f"{PKG}.filters.certified.certified": {f"{PKG}.filters.wrapper"},
            f"{PKG}.filters.base": {f"{PKG}.filters.sherpa.sherpa"}}
    assert len(filter_family_violations(fake)) == 3


def test_graph_sees_relative_lazy_and_submodule_imports():
    """The parser resolves relative imports and ``from pkg import submodule``."""
    known = {"safe_explore.a", "safe_explore.a.b", "safe_explore.a.c", "safe_explore.d"}
    src = ("from . import c\nfrom .b import x\nfrom .. import d\nfrom ..d import y\n"
           "import numpy\nfrom safe_explore.a import b, name\n"
           "def f():\n    import safe_explore.d\n")
    got = imports_of(ast.parse(src), "safe_explore.a", True, known)
    assert got == {"safe_explore.a.b", "safe_explore.a.c", "safe_explore.d"}
    got = imports_of(ast.parse("from . import c\nfrom .b import x\nfrom safe_explore.a import z"),
                     "safe_explore.a.e", False, known)
    assert got == {"safe_explore.a.c", "safe_explore.a.b", "safe_explore.a"}


def test_checkers_can_fail():
    """Self-test: the upward-import and cycle checkers report a synthetic violation."""
    up = {"safe_explore.boxes": {"safe_explore.filters.base"}, "safe_explore.filters.base": set()}
    assert upward_imports(up) == [
        "safe_explore.boxes -> safe_explore.filters.base (layer 0 base -> layer 5 filters)"]
    assert import_cycles(up) == []
    assert unlayered({"safe_explore.nowhere": {"safe_explore.boxes"}}) == ["safe_explore.nowhere"]
    assert layer_of("safe_explore") == 9 and layer_of("safe_explore.geometry.tiling") == 0
    assert layer_of("safe_explore.spec") == 4 and layer_of("safe_explore.cli") == 9

    cyc = {"safe_explore.graphs": {"safe_explore.graphs.io"},
           "safe_explore.graphs.io": {"safe_explore.graphs.pruning"},
           "safe_explore.graphs.pruning": {"safe_explore.graphs", "safe_explore.boxes"},
           "safe_explore.boxes": {"safe_explore.interval"},
           "safe_explore.interval": {"safe_explore.boxes"}}
    assert sorted(import_cycles(cyc)) == [
        "safe_explore.boxes -> safe_explore.interval -> safe_explore.boxes",
        "safe_explore.graphs -> safe_explore.graphs.io -> safe_explore.graphs.pruning"
        " -> safe_explore.graphs"]
    assert upward_imports(cyc) == []


# --------------------------------------------------------------------------- runtime


def _python(code: str, *flags: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), *filter(None, [env.get("PYTHONPATH")])])
    return subprocess.run([sys.executable, *flags, "-c", code], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=300)


def _importtime_culprits(code: str, limit: int = 30) -> str:
    """Lines of ``-X importtime`` that load a forbidden module, with their importers."""
    lines = [ln for ln in _python(code, "-X", "importtime").stderr.splitlines()
             if ln.startswith("import time:") and ln.count("|") == 2]
    rows = []
    for ln in lines:
        field = ln.split("|", 2)[2]
        name = field.strip()
        depth = (len(field) - len(field.lstrip()) - 1) // 2
        rows.append((depth, name, ln))

    def forbidden(name: str) -> bool:
        return name.split(".")[0] in FORBIDDEN

    # importtime prints children before their parent: the parent of row i is the next row
    # with a smaller depth
    keep: list[int] = []
    for i, (depth, name, _) in enumerate(rows):
        if not forbidden(name):
            continue
        j, d = i + 1, depth
        while j < len(rows) and rows[j][0] >= d:
            j += 1
        if j < len(rows) and forbidden(rows[j][1]):
            continue  # inside a forbidden package already: the outer one is reported
        keep.append(i)
        while j < len(rows):
            if rows[j][0] < d:
                keep.append(j)
                d = rows[j][0]
            j += 1
    out = [rows[i][2] for i in sorted(set(keep))]
    if len(out) > limit:
        out = out[:limit] + [f"... ({len(out) - limit} more lines)"]
    return "\n".join(out)


def test_low_layers_do_not_load_gymnasium_or_scipy():
    code = (f"import importlib, json, sys\n"
            f"for m in {LOW_LAYER_IMPORTS!r}:\n"
            f"    importlib.import_module(m)\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r}\n"
            f"             and m not in {ALLOWED!r} and not m.startswith({ALLOWED_PREFIX!r}))\n"
            f"print(json.dumps({{'file': sys.modules['safe_explore'].__file__, 'bad': bad}}))\n")
    proc = _python(code)
    assert proc.returncode == 0, f"importing the low layers failed:\n{proc.stderr[-3000:]}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert Path(result["file"]).resolve().is_relative_to(SRC), result["file"]
    bad = result["bad"]
    if bad:
        tops = sorted({m.split(".")[0] for m in bad})
        pytest.fail(f"importing {', '.join(LOW_LAYER_IMPORTS)} loads {', '.join(tops)} "
                    f"({len(bad)} modules, e.g. {', '.join(bad[:8])}).\n"
                    f"python -X importtime (forbidden modules and who imported them; "
                    f"children are printed above their parent):\n"
                    f"{_importtime_culprits(code)}")


def test_envs_register_with_gymnasium():
    code = ("import safe_explore.envs\n"
            "from gymnasium.envs.registration import registry\n"
            f"print({ENV_ID!r} in registry)\n")
    proc = _python(code)
    assert proc.returncode == 0, f"import safe_explore.envs failed:\n{proc.stderr[-3000:]}"
    assert proc.stdout.strip().splitlines()[-1] == "True", (
        f"{ENV_ID} is not in gymnasium's registry after import safe_explore.envs")
