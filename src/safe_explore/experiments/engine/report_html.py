"""``report.html`` next to an experiment's ``report.md``: its text and every plot on one page.

The experiments write their reports in a small markdown subset, which
:func:`markdown_to_html` converts with no dependency: ATX headings (``#`` … ``######``),
paragraphs (consecutive lines), pipe tables (a header row, a ``| --- |`` row, body rows;
``\\|`` is a literal bar), ``-`` / ``*`` bullet lists, fenced code blocks (```` ``` ````),
and inline code spans, ``**bold**`` and ``*emphasis*``. Everything else is text, escaped.

:func:`write_report` is what the experiments call: it writes ``report.md`` and then
``report.html`` with every ``*.png`` of the folder embedded (relative ``<img>`` paths, each
with a caption), so the page can be opened from the folder, or the folder moved.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

from safe_explore.io import atomic_write_text

__all__ = ["CAPTIONS", "ensure_report_html", "markdown_to_html", "report_page", "write_report",
           "write_report_html"]

#: captions of the plots the experiments write (others are captioned by their file name)
CAPTIONS = {
    "learning_curve.png": "Learning curves: the task's figure per episode (moving average, "
                          "mean over seeds) and cumulative fatal transitions during learning.",
    "trajectory.png": "Last episode of the first seed of each filter × agent over the room "
                      "and the filter's knowledge map, with the backups executed.",
    "episode.gif": "One episode, step by step: the knowledge map growing and the backups "
                   "executed.",
}

_INLINE = re.compile(r"(`+)(.+?)\1|\*\*(.+?)\*\*|(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_SEPARATOR = re.compile(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")
_BULLET = re.compile(r"^\s*[-*]\s+(.*)$")


def _inline(text: str) -> str:
    """Escaped ``text`` with code spans, bold and emphasis as HTML."""
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[pos:m.start()]))
        if m.group(1):
            out.append(f"<code>{html.escape(m.group(2).strip())}</code>")
        elif m.group(3) is not None:
            out.append(f"<strong>{_inline(m.group(3))}</strong>")
        else:
            out.append(f"<em>{_inline(m.group(4))}</em>")
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def _cells(line: str) -> list[str]:
    """Cells of a pipe-table row (``\\|`` is a literal bar, not a separator)."""
    line = line.strip()
    line = line.removeprefix("|")
    if line.endswith("|") and not line.endswith("\\|"):
        line = line[:-1]
    cells = re.split(r"(?<!\\)\|", line)
    return [c.strip().replace("\\|", "|") for c in cells]


def _table(lines: list[str]) -> str:
    head = _cells(lines[0])
    rows = [_cells(ln) for ln in lines[2:]]
    parts = ["<table>", "<thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head)
             + "</tr></thead>", "<tbody>"]
    for r in rows:
        r = (r + [""] * len(head))[:len(head)]
        parts.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>")
    parts += ["</tbody>", "</table>"]
    return "\n".join(parts)


def markdown_to_html(text: str) -> str:
    """HTML body of the markdown subset the reports use (module docstring)."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if line.lstrip().startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].lstrip().startswith("```"):
                j += 1
            out.append("<pre><code>" + html.escape("\n".join(lines[i + 1:j])) + "</code></pre>")
            i = j + 1
            continue
        m = _HEADING.match(line)
        if m:
            level = len(m.group(1))
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
            i += 1
            continue
        if (line.lstrip().startswith("|") and i + 1 < len(lines)
                and _SEPARATOR.match(lines[i + 1].strip())):
            j = i + 2
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            out.append(_table(lines[i:j]))
            i = j
            continue
        if _BULLET.match(line):
            items: list[str] = []
            while i < len(lines) and lines[i].strip():
                b = _BULLET.match(lines[i])
                if b:
                    items.append(b.group(1))
                elif items:  # a continuation line of the item above
                    items[-1] += " " + lines[i].strip()
                i += 1
            out.append("<ul>\n" + "\n".join(f"<li>{_inline(t)}</li>" for t in items)
                       + "\n</ul>")
            continue
        para: list[str] = []
        while (i < len(lines) and lines[i].strip() and not _HEADING.match(lines[i])
               and not lines[i].lstrip().startswith(("|", "```")) and not
               (para and _BULLET.match(lines[i]))):
            para.append(lines[i].strip())
            i += 1
        out.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(out)


_STYLE = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
line-height:1.45;color:#222}table{border-collapse:collapse;margin:1em 0;font-size:0.85em;
display:block;overflow-x:auto}th,td{border:1px solid #ccc;padding:0.25em 0.5em;
text-align:right}th{background:#f2f2f2}td:first-child,th:first-child{text-align:left}
code{background:#f4f4f4;padding:0 0.2em}pre{background:#f4f4f4;padding:0.6em;overflow-x:auto}
figure{margin:1.5em 0}img{max-width:100%;border:1px solid #ddd}figcaption{font-size:0.9em;
color:#555}"""


def report_page(markdown: str, images: list[str], title: str = "report") -> str:
    """The whole page: ``markdown`` converted, then one captioned figure per image path."""
    figures = []
    for name in images:
        caption = CAPTIONS.get(Path(name).name, "")
        cap = f"<code>{html.escape(name)}</code>" + (f": {html.escape(caption)}" if caption
                                                      else "")
        figures.append(f'<figure><img src="{html.escape(name, quote=True)}" '
                       f'alt="{html.escape(name, quote=True)}">'
                       f"<figcaption>{cap}</figcaption></figure>")
    plots = ["<h2>Plots</h2>", *figures] if figures else []
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>", f"<style>{_STYLE}</style>", "</head>",
        "<body>", markdown_to_html(markdown), *plots, "</body>", "</html>", ""])


def write_report_html(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` from ``out_dir/report.md`` and the folder's ``*.png``
    (and ``*.gif``) files, sorted by name; returns its path."""
    out = Path(out_dir)
    text = (out / "report.md").read_text(encoding="utf-8")
    images = sorted(p.name for p in out.iterdir()
                    if p.suffix.lower() in (".png", ".gif") and p.is_file())
    m = re.search(r"^#\s+(.+)$", text, flags=re.M)
    return atomic_write_text(out / "report.html",
                             report_page(text, images, m.group(1) if m else out.name))


def write_report(out_dir: str | Path, text: str) -> Path:
    """Write ``out_dir/report.md`` (``text``) and then ``out_dir/report.html``; returns the
    markdown file's path. The experiments call this after their plots."""
    path = atomic_write_text(Path(out_dir) / "report.md", text)
    write_report_html(out_dir)
    return path


def ensure_report_html(out_dir: str | Path) -> Path | None:
    """``out_dir/report.html``, (re)written when ``report.md`` exists and the page is
    missing or older than it (an experiment that writes ``report.md`` itself; the CLI calls
    this after every run); None when the folder has no ``report.md``."""
    out = Path(out_dir)
    md, page = out / "report.md", out / "report.html"
    if not md.is_file():
        return None
    if not page.is_file() or page.stat().st_mtime_ns < md.stat().st_mtime_ns:
        write_report_html(out)
    return page
