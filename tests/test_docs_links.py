"""The docs stay true: every relative link and image in README.md, CHANGELOG.md and
docs/*.md names a file that exists, and README's library example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("**/*.md"))]
#: a Markdown link or image target: ](target) or ](target "title")
LINK = re.compile(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _targets(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code is not a link
    return [t for t in LINK.findall(text)
            if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_exist(page):
    missing = [t for t in _targets(page)
               if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


def test_the_link_check_can_fail(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("see [the guide](guide.md) and ![x](img/none.png), not [w](https://x.y)")
    assert _targets(page) == ["guide.md", "img/none.png"]


def test_code_paths_named_in_docs_exist():
    """Paths of the repository written in backticks (`docs/x.md`, `benchmarks/y.py`,
    `examples/z.py`) in README and docs name files that exist."""
    missing = []
    for page in PAGES:
        for t in re.findall(r"`((?:docs|benchmarks|examples|tests)/[\w./-]+\.(?:md|py|png))`",
                            page.read_text()):
            if not (ROOT / t).exists():
                missing.append((page.name, t))
    src = ROOT / "src" / "safe_explore"
    for py in src.rglob("*.py"):
        for t in re.findall(r"\bdocs/[\w-]+\.md\b", py.read_text()):
            if not (ROOT / t).exists():
                missing.append((str(py.relative_to(ROOT)), t))
    assert not missing, missing


def test_readme_library_example_runs():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has no python example"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
