"""The documentation site (``make docs``: MkDocs + mkdocstrings, strict build) and the
docstring rule it relies on: every public name of ``safe_explore`` has a docstring."""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import os
import pkgutil
import subprocess
import sys
import types
from functools import cached_property
from pathlib import Path

import pytest

import safe_explore

ROOT = Path(__file__).resolve().parents[1]

# modules that need an optional extra: skipped (with the reason) when it is not installed
OPTIONAL_MODULES = {
    "safe_explore.agents.sb3": ("torch", "stable_baselines3"),
}


# --- the strict site build ----------------------------------------------------------------

def _skip_without_mkdocs() -> None:
    for dist in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers"):
        if importlib.util.find_spec(dist) is None:
            pytest.skip(f"{dist} is not installed (the [docs] or [test] extra)")


def build_site(config: Path, site: Path) -> tuple[int, str, list[str]]:
    """``mkdocs build --strict`` of ``config`` into ``site``: its exit status, its output and
    the output's WARNING lines (--strict aborts on most warnings, but not on every
    plugin's: griffe's docstring warnings were once hidden by --quiet, so the tests fail on
    any WARNING line)."""
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict",
         "--config-file", str(config), "--site-dir", str(site)],
        cwd=config.parent, capture_output=True, text=True, timeout=600,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    out = proc.stdout + proc.stderr
    return proc.returncode, out, [ln for ln in out.splitlines() if "WARNING" in ln]


def test_docs_site_builds_strict(tmp_path):
    """``mkdocs build --strict`` succeeds (no warning: broken links or anchors, unknown nav
    pages, pages missing from the nav, docstrings mkdocstrings cannot parse) and writes the
    key pages and the API reference."""
    _skip_without_mkdocs()
    site = tmp_path / "site"
    rc, out, warnings = build_site(ROOT / "mkdocs.yml", site)
    assert rc == 0, f"mkdocs build --strict failed:\n{out}"
    assert not warnings, "mkdocs build warned:\n" + "\n".join(warnings)
    # use_directory_urls: false, so that the site works opened from disk (file://)
    for page in ("index.html", "guide.html", "methods.html", "quadrotor.html",
                 "choices.html", "api/index.html", "api/boxes.html",
                 "api/filters.html", "api/experiments.html"):
        assert (site / page).is_file(), f"{page} missing from the built site"
    index = (site / "index.html").read_text(encoding="utf-8")
    assert 'href="guide.html"' in index, "the front page's links are not file links"
    # mkdocstrings rendered the modules' objects, not just the page's title (each filter
    # family has its page)
    api = (site / "api" / "filters_sherpa.html").read_text(encoding="utf-8")
    assert 'id="safe_explore.filters.sherpa.sherpa.Sherpa"' in api
    api = (site / "api" / "filters_certified.html").read_text(encoding="utf-8")
    assert 'id="safe_explore.filters.certified.certified.CertifiedFilter"' in api
    # every public module has its section on an API page (the hook lists new modules)
    rendered = "".join(p.read_text(encoding="utf-8") for p in (site / "api").rglob("*.html"))
    absent = [m for m in public_modules() if m != "safe_explore"
              and f'id="{m}"' not in rendered]
    assert not absent, f"public modules missing from the API reference: {absent}"
    assert not (site / "hooks").exists(), "the build hook was published as a page"


def test_a_planted_bad_docstring_fails_the_docs_check(tmp_path):
    """The check above can fail: the same build and warning check, on a site whose one page
    renders a temporary module with a docstring naming a parameter the function lacks
    (the kind of defect griffe reports and --strict does not abort on), reports it; the
    same site with the docstring mended passes."""
    _skip_without_mkdocs()
    src = tmp_path / "src"
    src.mkdir()
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text("# Planted\n\n::: planted_bad_doc\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text(
        "site_name: planted\nuse_directory_urls: false\nplugins:\n  - mkdocstrings:\n"
        "      default_handler: python\n      handlers:\n        python:\n"
        f"          paths: [{src}]\n          options:\n            docstring_style: google\n"
        "            docstring_options:\n              warn_unknown_params: true\n")
    body = ('"""A module."""\n\n\ndef hold(lo: float, hi: float) -> None:\n'
            '    """Hold.\n\n    Args:\n        {names}: the bounds.\n    """\n')
    (src / "planted_bad_doc.py").write_text(body.format(names="safe_lo, safe_hi"))
    rc, out, warnings = build_site(config, tmp_path / "site")
    assert warnings or rc != 0, f"the planted bad docstring was not reported:\n{out}"
    assert any("safe_lo, safe_hi" in w for w in warnings), warnings
    (src / "planted_bad_doc.py").write_text(
        body.format(names="lo").replace("        lo: the bounds.",
                                        "        lo: the lower bound.\n        hi: the upper."))
    rc, out, warnings = build_site(config, tmp_path / "site2")
    assert rc == 0 and not warnings, out


# --- every public name has a docstring ------------------------------------------------------

def _own_class_doc(cls: type) -> str:
    """The class's own docstring; the one ``dataclasses`` writes (its signature) is none."""
    doc = cls.__dict__.get("__doc__")
    if not isinstance(doc, str):
        return ""
    if dataclasses.is_dataclass(cls):
        try:
            generated = cls.__name__ + str(inspect.signature(cls)).replace(" -> None", "")
        except (TypeError, ValueError):
            generated = None
        if doc == generated:
            return ""
    return doc.strip()


def _is_function(obj: object) -> bool:
    # plain functions and numba dispatchers (``@njit``: their ``py_func`` carries the doc)
    return inspect.isfunction(obj) or inspect.isbuiltin(obj) or hasattr(obj, "py_func")


def _method_doc(cls: type, name: str, attr: object) -> str | None:
    """The docstring of a public method/property defined on ``cls`` (``None``: not a method).
    An override without its own docstring inherits the documented base method's."""
    if isinstance(attr, staticmethod | classmethod):
        attr = attr.__func__
    elif isinstance(attr, property):
        attr = attr.fget
    elif isinstance(attr, cached_property):
        attr = attr.func
    elif not inspect.isfunction(attr):
        return None
    doc = inspect.getdoc(attr)
    if not doc:
        for base in cls.__mro__[1:]:
            if name in base.__dict__:
                doc = inspect.getdoc(getattr(base, name, None))
                if doc:
                    break
    return (doc or "").strip()


def missing_docstrings(module: types.ModuleType) -> list[str]:
    """The public names of ``module`` without a docstring, as ``module.qualname``: the
    classes and functions in ``__all__`` (where the module has one, else those not starting
    with ``_`` that the module defines) and the public methods and properties of those
    classes."""
    modname = module.__name__
    if hasattr(module, "__all__"):
        names = list(module.__all__)
        owned = False
    else:
        names = [n for n in vars(module) if not n.startswith("_")]
        owned = True
    missing = []
    if not (module.__doc__ or "").strip():
        missing.append(modname)
    for name in names:
        obj = getattr(module, name, None)
        if owned and getattr(obj, "__module__", None) != modname:
            continue
        if isinstance(obj, type):
            if not _own_class_doc(obj):
                missing.append(_where(obj))
            for attr_name, attr in vars(obj).items():
                if attr_name.startswith("_"):
                    continue
                doc = _method_doc(obj, attr_name, attr)
                if doc is not None and not doc:
                    missing.append(f"{_where(obj)}.{attr_name}")
        elif _is_function(obj):
            if not (inspect.getdoc(obj) or "").strip():
                missing.append(_where(obj))
    return list(dict.fromkeys(missing))


def _where(obj: object) -> str:
    """Where ``obj`` is defined, ``module.qualname`` (a re-export is reported once)."""
    return f"{obj.__module__}.{getattr(obj, '__qualname__', getattr(obj, '__name__', '?'))}"


def public_modules() -> list[str]:
    """Every module of ``safe_explore`` whose dotted name has no part starting with ``_``."""
    names = [safe_explore.__name__]
    for info in pkgutil.walk_packages(safe_explore.__path__, prefix="safe_explore."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def test_public_modules_are_walked():
    mods = public_modules()
    for name in ("safe_explore.boxes", "safe_explore.filters.sherpa.sherpa",
                 "safe_explore.agents.hierarchy.vst", "safe_explore.experiments.engine.runner"):
        assert name in mods
    assert "safe_explore._version" not in mods


def test_every_public_name_has_a_docstring():
    offenders: list[str] = []
    skipped: list[str] = []
    for name in public_modules():
        needs = OPTIONAL_MODULES.get(name, ())
        absent = [dep for dep in needs if importlib.util.find_spec(dep) is None]
        if absent:
            skipped.append(f"{name} (needs {', '.join(absent)})")
            continue
        offenders += missing_docstrings(importlib.import_module(name))
    offenders = sorted(set(offenders))
    assert not offenders, (f"{len(offenders)} public names without a docstring"
                           f" (skipped: {skipped or 'none'}):\n  " + "\n  ".join(offenders))


# the check itself can fail: a synthetic module with one documented and several undocumented
# public names

_SYNTHETIC = '''
"""A module."""
import dataclasses

def documented():
    """Has one."""

def undocumented():
    pass

def _private():
    pass

class Documented:
    """Has one."""

    def method(self):
        """Has one."""

    def bare_method(self):
        pass

    @property
    def bare_property(self):
        return 1

    @staticmethod
    def bare_static():
        pass

    def _private(self):
        pass

class Child(Documented):
    """Has one."""

    def method(self):  # inherits the base's docstring
        return 2

class Bare:
    pass

@dataclasses.dataclass
class BareData:
    x: int = 0
'''


def _synthetic(name: str, source: str, all_names: list[str] | None = None) -> types.ModuleType:
    module = types.ModuleType(name)
    sys.modules[name] = module
    try:
        exec(compile(source, name, "exec"), module.__dict__)
    finally:
        del sys.modules[name]
    if all_names is not None:
        module.__all__ = all_names
    return module


def test_docstring_check_detects_missing_docstrings():
    module = _synthetic("_docs_synthetic", _SYNTHETIC)
    assert sorted(missing_docstrings(module)) == sorted([
        "_docs_synthetic.undocumented",
        "_docs_synthetic.Documented.bare_method",
        "_docs_synthetic.Documented.bare_property",
        "_docs_synthetic.Documented.bare_static",
        "_docs_synthetic.Bare",
        "_docs_synthetic.BareData",
    ])
    # names imported from elsewhere are not the module's own (unless in __all__) ...
    module.imported = inspect.getdoc
    module.foreign = Path
    assert "_docs_synthetic.foreign" not in missing_docstrings(module)
    # ... and with __all__, exactly the names listed are checked
    module = _synthetic("_docs_synthetic", _SYNTHETIC, ["documented", "Bare"])
    assert missing_docstrings(module) == ["_docs_synthetic.Bare"]
    # a module without a docstring is an offender too
    module = _synthetic("_docs_synthetic", "def f():\n    '''Doc.'''\n")
    assert missing_docstrings(module) == ["_docs_synthetic"]
