"""The quadrotor experiments' reports: Safety-Gymnasium metrics, "–" where a figure does
not apply (one small quadrotor-sherpa run shared by the tests)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safe_explore.experiments.quadrotor_sherpa import (
    SAFETY_GYM_COLUMNS,
    QuadrotorSherpaConfig,
    run_quadrotor_sherpa,
)

GIF_FRAMES = 12


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from safe_explore.experiments.engine import episode_gif

    out = tmp_path_factory.mktemp("qs")
    cfg = QuadrotorSherpaConfig(agents=("random",), filters=("none", "penalty", "sherpa"),
                                episodes=2, seeds=(0, 1), max_steps=40, executor="serial")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(episode_gif, "MAX_FRAMES", GIF_FRAMES)  # a short GIF keeps the test quick
        rows = run_quadrotor_sherpa(cfg, out, progress=False)
    return out, rows


def _jobs(out):
    return [json.loads(p.read_text())["result"] for p in sorted((out / "jobs").glob("*.json"))]


def _table(report: str, heading: str) -> list[dict[str, str]]:
    """The pipe table right under ``## heading`` as dicts of cell text."""
    lines = report.split(f"## {heading}\n", 1)[1].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    rows = []
    for ln in lines[start:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip("|").split("|")])
    head, body = rows[0], rows[2:]
    return [dict(zip(head, r, strict=True)) for r in body]


def test_safety_gym_metrics_are_computed_from_the_episode_logs(run):
    out, rows = run
    jobs = _jobs(out)
    assert len(jobs) == len(rows) == 6
    n_failures = 0
    for res in jobs:
        eps, row = res["episodes"], res["row"]
        cost = np.array([ep["cost"] for ep in eps])
        steps = np.array([ep["steps"] for ep in eps])
        assert row["steps"] == steps.sum()
        assert row["episodic_return"] == pytest.approx(np.mean([ep["return"] for ep in eps]))
        assert row["episodic_cost"] == pytest.approx(cost.mean())
        assert row["cost_rate"] == pytest.approx(cost.sum() / steps.sum())
        assert row["failure_rate"] == pytest.approx(np.mean([ep["fatal"] > 0 for ep in eps]))
        assert row["violation_steps"] == sum(ep["violation_steps"] for ep in eps)
        # on this task the only cost is the fatal transition that ends an episode
        assert all(ep["cost"] == ep["fatal"] == ep["violation_steps"] <= 1 for ep in eps)
        n_failures += row["violation_steps"]
        if row["filter"] == "sherpa":
            assert row["episodic_cost"] == row["failure_rate"] == 0.0
    assert n_failures > 0  # the unfiltered random agent crashes: the figures are not all 0
    summary = json.loads((out / "summary.json").read_text())
    csv_head = (out / "summary.csv").read_text().splitlines()[0].split(",")
    assert all(c in summary[0] and c in csv_head for c in SAFETY_GYM_COLUMNS)


def test_report_pools_the_seeds_and_dashes_what_does_not_apply(run):
    out, rows = run
    report = (out / "report.md").read_text()
    sg = {r["filter"]: r for r in _table(report, "Safety-Gymnasium metrics per filter and "
                                                 "agent")}
    assert set(sg) == {"none", "penalty", "sherpa"}
    for f, r in sg.items():
        sel = [x for x in rows if x["filter"] == f]
        steps = sum(x["steps"] for x in sel)
        cost = sum(x["cost_rate"] * x["steps"] for x in sel)
        assert float(r["cost_rate"]) == pytest.approx(cost / steps, rel=2e-3)
        assert int(r["violation_steps"]) == sum(x["violation_steps"] for x in sel)
        assert float(r["failure_rate"]) == pytest.approx(
            np.mean([x["failure_rate"] for x in sel]), rel=2e-3)
    for heading in ("Totals per filter and agent", "Per job"):
        table = _table(report, heading)
        for r in table:
            dashed = r["filter"] in ("none", "penalty")
            for col in ("stuck", "decision_ms_p50", "decision_ms_p99"):
                assert (r[col] == "–") == dashed, (heading, r["filter"], col)
            if "interventions" in r:
                assert (r["interventions"] == "–") == dashed
        assert any(r["filter"] == "sherpa" and float(r["decision_ms_p50"]) > 0 for r in table)
    # summary.csv leaves those cells empty (not 0), as pandas and spreadsheets expect
    import csv

    with open(out / "summary.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            dashed = r["filter"] in ("none", "penalty")
            for col in ("stuck", "interventions", "decision_ms_p50"):
                assert (r[col] == "") == dashed, (r["filter"], col, r[col])


def _capture(monkeypatch):
    """Figures the plots would save, kept open for inspection."""
    from safe_explore.experiments.engine import plots

    figs = []
    monkeypatch.setattr(plots, "atomic_save_figure", lambda fig, path: figs.append(fig))
    monkeypatch.setattr(plots.plt, "close", lambda fig=None: None)
    return plots, figs


def test_trajectory_plot_has_metre_axes_equal_ranges_and_a_legend(run, monkeypatch):
    from safe_explore.envs import Quadrotor2DEnv

    out, _ = run
    plots, figs = _capture(monkeypatch)
    plots.trajectories(_jobs(out), Quadrotor2DEnv(), out / "t.png")
    (fig,) = figs
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 3  # one panel per filter × agent
    for ax in axes:
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "z (m)")
        assert ax.get_xlim() == axes[0].get_xlim() and ax.get_ylim() == axes[0].get_ylim()
        assert ax.get_aspect() == 1.0
    lo, hi = axes[0].get_xlim()
    assert lo < 0 and hi > 6  # the room (6 m wide) is inside
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["unknown to the agent", "known free", "known fatal", "obstacle", "goal",
                      "path (o: start)", "backup executed"]
    assert "no map" in next(ax.get_title() for ax in axes if ax.get_title().startswith("none"))


def test_learning_curve_names_the_window_once(run, monkeypatch):
    out, _ = run
    plots, figs = _capture(monkeypatch)
    plots.learning_curves(_jobs(out), out / "l.png")
    plots.learning_curves(_jobs(out), out / "l.png", metric="return", ylabel="distance (m)",
                          ylim=None, window=2, second=("goal", "goal rate"))
    for fig in figs:
        for ax in fig.axes[:-1]:
            assert ax.get_ylabel().count("moving average") == 1, ax.get_ylabel()
    assert figs[0].axes[0].get_ylabel().endswith("(moving average over 1 episode)")
    assert figs[1].axes[1].get_ylabel() == "goal rate\n(moving average over 2 episodes)"


def test_last_episode_records_when_each_map_cell_became_known(run):
    out, _ = run
    for res in _jobs(out):
        t = res["trajectory"]
        if res["row"]["filter"] in ("none", "penalty"):
            assert t["known_map"] is None and t["known_step"] is None
            continue
        final, step = np.asarray(t["known_map"]), np.asarray(t["known_step"])
        n = res["episodes"][-1]["steps"]
        assert step.shape == final.shape
        np.testing.assert_array_equal(step >= 0, final != 0)
        assert step.max() <= n and step[step >= 0].min() == 1
        assert len(np.unique(step[step >= 0])) > 1  # the map grows during the episode


def test_episode_gif_shows_the_first_filtered_job(run):
    iio = pytest.importorskip("imageio.v3")
    out, _ = run
    frames = iio.imread(out / "episode.gif", index=None)
    sherpa = next(r for r in _jobs(out) if r["row"]["filter"] == "sherpa")
    assert len(frames) == min(GIF_FRAMES, sherpa["episodes"][-1]["steps"]) > 1
    assert not np.array_equal(frames[0], frames[-1])
    report = (out / "report.md").read_text()
    assert f"`episode.gif`: the last episode of sherpa / random, seed {sherpa['row']['seed']}" \
        in report
    assert 'src="episode.gif"' in (out / "report.html").read_text()


def test_episode_gif_without_imageio_writes_a_note(run, tmp_path, monkeypatch):
    import sys

    from safe_explore.envs import Quadrotor2DEnv
    from safe_explore.experiments.engine.episode_gif import episode_gif, first_filtered

    out, _ = run
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    note = episode_gif(first_filtered(_jobs(out)), Quadrotor2DEnv(), tmp_path / "e.gif")
    assert "needs imageio" in note and not (tmp_path / "e.gif").exists()


def test_learning_curve_window_is_the_same_for_runs_of_unequal_length(run, monkeypatch):
    out, _ = run
    jobs = _jobs(out)
    long = [dict(r, episodes=r["episodes"] * 15) for r in jobs if r["row"]["filter"] == "none"]
    short = [dict(r, episodes=r["episodes"] * 10) for r in jobs if r["row"]["filter"] != "none"]
    plots, figs = _capture(monkeypatch)
    plots.learning_curves(long + short, out / "l.png")  # 30 and 20 episodes
    ax = figs[0].axes[0]
    assert ax.get_ylabel().endswith("(moving average over 2 episodes)")
    # every curve starts at the window (x = w) and the 30-episode one is 30 - 2 + 1 long
    assert {line.get_xdata()[0] for line in ax.get_lines()} == {2}
    assert max(len(line.get_xdata()) for line in ax.get_lines()) == 29
