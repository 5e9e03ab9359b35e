"""MkDocs hook (``hooks:`` in mkdocs.yml): a line ``<!-- api-submodules: PACKAGE -->`` on a
page becomes one mkdocstrings block ``::: PACKAGE.module`` per public module of PACKAGE
(not its subpackages; sorted), found on disk under src/ without importing anything, so a
new module is on its package's API page without editing the page."""

from __future__ import annotations

import pkgutil
import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"
MARKER = re.compile(r"^<!-- api-submodules: ([\w.]+) -->$", re.MULTILINE)


def public_submodules(package: str) -> list[str]:
    """The modules of ``package`` (dotted name) whose names do not start with ``_``."""
    path = SRC.joinpath(*package.split("."))
    if not (path / "__init__.py").is_file():
        raise ValueError(f"api-submodules: no package {package} under {SRC}")
    return sorted(f"{package}.{m.name}" for m in pkgutil.iter_modules([str(path)])
                  if not m.ispkg and not m.name.startswith("_"))


def on_page_markdown(markdown: str, **kwargs) -> str:
    """Expand the ``api-submodules`` markers of a page."""
    return MARKER.sub(
        lambda m: "\n\n".join(f"::: {name}" for name in public_submodules(m.group(1))),
        markdown)
