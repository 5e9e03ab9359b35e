"""report.html: the markdown subset as HTML, every plot embedded (parsed with html.parser)."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

from safe_explore.experiments.engine.report_html import markdown_to_html, write_report
from safe_explore.experiments.engine.runner import markdown_table


class Page(HTMLParser):
    """Tables (rows of cell texts), images (src), headings, code spans and tag balance."""

    VOID = {"img", "meta", "br", "hr"}

    def __init__(self):
        super().__init__()
        self.tables, self.images, self.headings, self.codes = [], [], [], []
        self.stack, self._cell, self._text = [], None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "img":
            self.images.append(a["src"])
        elif tag in ("h1", "h2", "h3", "code"):
            self._text = ""

    def handle_endtag(self, tag):
        assert self.stack and self.stack.pop() == tag, f"unbalanced </{tag}>"
        if tag in ("td", "th"):
            self.tables[-1][-1].append(self._cell)
            self._cell = None
        elif tag in ("h1", "h2", "h3"):
            self.headings.append(self._text)
            self._text = None
        elif tag == "code":
            self.codes.append(self._text)
            self._text = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data
        if self._text is not None:
            self._text += data


def parse(text: str) -> Page:
    p = Page()
    p.feed(text)
    p.close()
    assert not p.stack, f"unclosed tags {p.stack}"
    return p


def test_markdown_subset_converts():
    md = "\n".join([
        "# Title <x>", "", "A paragraph with `a | b` code", "on two lines & **bold**.", "",
        "## Table", "", markdown_table([{"a": 1, "b": "x|y"}, {"a": 2.5, "b": "–"}], ["a", "b"]),
        "- item one", "- item `two`", "", "```", "raw <b> text", "```", ""])
    html = markdown_to_html(md)
    page = parse(html)
    assert page.headings == ["Title <x>", "Table"]
    assert page.tables == [[["a", "b"], ["1", "x|y"], ["2.5", "–"]]]
    assert "<p>A paragraph with <code>a | b</code> code on two lines &amp; " \
           "<strong>bold</strong>.</p>" in html
    assert "<li>item <code>two</code></li>" in html
    assert "<pre><code>raw &lt;b&gt; text</code></pre>" in html
    assert page.codes[0] == "a | b"


def test_write_report_embeds_every_picture(tmp_path):
    import matplotlib.pyplot as plt

    for name in ("b.png", "a.png"):
        fig, ax = plt.subplots()
        ax.plot([0, 1])
        fig.savefig(tmp_path / name)
        plt.close(fig)
    write_report(tmp_path, "# exp\n\n| x |\n| --- |\n| 1 |\n")
    assert (tmp_path / "report.md").read_text().startswith("# exp")
    page = parse((tmp_path / "report.html").read_text())
    assert page.images == ["a.png", "b.png"] and page.tables == [[["x"], ["1"]]]


def test_experiment_folder_gets_a_page_with_its_tables_and_plots(tmp_path):
    """The quadrotor-sherpa run writes report.html: every table of report.md, every png of
    the folder referenced by a relative path that exists."""
    from safe_explore.experiments.quadrotor_sherpa import (
        QuadrotorSherpaConfig,
        run_quadrotor_sherpa,
    )

    cfg = QuadrotorSherpaConfig(agents=("random",), filters=("none",), episodes=1,
                                seeds=(0,), max_steps=30, executor="serial")
    run_quadrotor_sherpa(cfg, tmp_path, progress=False)
    md = (tmp_path / "report.md").read_text()
    page = parse((tmp_path / "report.html").read_text())
    n_tables = sum(1 for ln in md.splitlines() if ln.startswith("| ---"))
    assert len(page.tables) == n_tables == 4  # totals, Safety-Gymnasium, per job, claims
    pngs = sorted(p.name for p in tmp_path.iterdir() if p.suffix in (".png", ".gif"))
    assert pngs and sorted(page.images) == pngs
    for src in page.images:
        assert not Path(src).is_absolute() and (tmp_path / src).is_file()
    assert page.headings[0] == "quadrotor-sherpa"
    head, row = page.tables[2][0], page.tables[2][1]  # the per-job table
    # one episode: no first half (NaN in summary.json), and `none` has no decision time
    assert row[head.index("goal_rate_first_half")] == "–"
    assert row[head.index("decision_ms_p50")] == "–"


def _calls(fn, name: str, depth: int = 2) -> bool:
    """Whether ``fn`` calls the global ``name``, itself or through a function of this
    package it calls (up to ``depth`` levels)."""
    code = fn.__code__
    names = set(code.co_names)
    if name in names:
        return True
    if depth == 0:
        return False
    for n in names:
        g = fn.__globals__.get(n)
        if callable(g) and hasattr(g, "__code__") and getattr(g, "__module__", "").startswith(
                "safe_explore.experiments") and _calls(g, name, depth - 1):
            return True
    return False


def test_every_experiment_writes_its_page_after_its_report():
    from safe_explore.experiments.registry import EXPERIMENTS

    missing = {name for name, e in EXPERIMENTS.items()
               if not _calls(e.run_fn(), "write_report")}
    assert not missing, f"these experiments write report.md without report.html: {missing}"


def test_ensure_report_html_writes_a_missing_or_stale_page(tmp_path):
    import os

    from safe_explore.experiments.engine.report_html import ensure_report_html

    assert ensure_report_html(tmp_path) is None and not (tmp_path / "report.html").exists()
    (tmp_path / "report.md").write_text("# one\n")
    page = ensure_report_html(tmp_path)
    assert parse(page.read_text()).headings == ["one"]
    (tmp_path / "report.md").write_text("# two\n")
    os.utime(page, ns=(0, 0))  # the page is older than the report
    assert parse(ensure_report_html(tmp_path).read_text()).headings == ["two"]


def test_cli_writes_the_page_of_an_experiment_that_writes_only_report_md(tmp_path, capsys,
                                                                          monkeypatch):
    from safe_explore import cli
    from safe_explore.experiments import quadrotor_sherpa, registry

    def only_md(cfg, out, progress=True):
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "report.md").write_text("# fake\n\n| a |\n| --- |\n| 1 |\n")
        return []

    monkeypatch.setattr(quadrotor_sherpa, "only_md", only_md, raising=False)
    exp = registry.EXPERIMENTS["quadrotor-sherpa"]
    monkeypatch.setitem(registry.EXPERIMENTS, "quadrotor-sherpa",
                        registry.Experiment(exp.name, exp.module, exp.config, "only_md",
                                            exp.summary))
    out = tmp_path / "o"
    assert cli.main(["run", "quadrotor-sherpa", "--out", str(out), "--episodes", "1"]) == 0
    assert f"page: {out}/report.html" in capsys.readouterr().out
    assert parse((out / "report.html").read_text()).tables == [[["a"], ["1"]]]
