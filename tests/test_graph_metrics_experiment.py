"""The ``graph-metrics`` experiment: a short run of each task in the default suite, the
200-episode counts as slow tests, and bad settings named before any job runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safe_explore.experiments.graph_metrics import (
    GM_FILTER_NAMES,
    GRAPH_FILTERS,
    GraphMetricsConfig,
    aggregate,
    run_graph_metrics,
    verdicts,
)
from safe_explore.experiments.registry import get_experiment, make_config


def _small(tmp_path, **kw) -> GraphMetricsConfig:
    base = dict(episodes=3, seeds=(0,), max_steps=60, f16_max_steps=60,
                agents=("random", "qlearning"), quadrotor_graph=(12, 8, 8, 8),
                graph_cache=str(tmp_path / "cache"), executor="serial")
    base.update(kw)
    return GraphMetricsConfig(**base)


#: ``{(filter, agent, seed, episode): stuck steps}`` of SHERPA / OptiSHERPA measured in the short
#: runs below (seed 0, 3 episodes, 60 quadrotor / 150 F-16 steps); every other episode has
#: none. Both are guaranteed safe only while not stuck (closeness premise). On the F-16
#: SHERPA with the random agent finds no backup for 83 steps of episode 1 and does not
#: crash there: that episode's zero fatal transitions are not covered by the guarantee.
SHORT_RUN_STUCK = {"quadrotor": {}, "f16": {("sherpa", "random", 0, 1): 83}}


def _stuck_episodes(out):
    """``{(filter, agent, seed, episode): stuck steps}`` of the SHERPA / OptiSHERPA episodes with
    a stuck step, and their crashed episodes without any (there must be none: a fatal
    transition ends its episode, so a crash after a stuck step is in an episode with one)."""
    stuck, unexplained = {}, []
    for job in sorted((out / "jobs").glob("*.json")):
        res = json.loads(job.read_text())["result"]
        f, agent, seed = res["row"]["filter"], res["row"]["agent"], res["row"]["seed"]
        if f in ("sherpa", "optisherpa"):
            for e, ep in enumerate(res["episodes"]):
                if ep["stuck"]:
                    stuck[(f, agent, seed, e)] = ep["stuck"]
                elif ep["fatal"]:
                    unexplained.append((job.name, e))
    return stuck, unexplained


def _check_rows(rows, cfg):
    by = {(r["task"], r["filter"], r["agent"]): r for r in rows}
    assert len(by) == len(cfg.tasks) * len(cfg.filters) * len(cfg.agents)
    for (task, f, _), r in by.items():
        assert r["episodes"] == cfg.episodes
        if f in ("sherpa", "optisherpa"):  # zero fatal; stuck: see the test
            print(f"{task} {f} {r['agent']}: {r['fatal_transitions']} fatal transitions, "
                  f"{r['stuck']} stuck steps")
            assert r["fatal_transitions"] == 0, r
        if f in GRAPH_FILTERS:
            assert r["graph_vertices"] > 0 and r["graph_mb"] > 0
            assert r["decision_ms_p50"] > 0 and r["metric_updates"] >= 0
        if f == "none":
            assert r["decision_ms_p50"] is None and r["update_ms_p50"] is None
        if task == "quadrotor":
            assert r["goals_reached"] is not None and r["mean_abs_error_ft"] is None
        else:
            assert r["goals_reached"] is None and r["mean_abs_error_ft"] > 0
    return by


@pytest.mark.parametrize("task", ["quadrotor", "f16"])
def test_short_run_writes_report_plots_and_verdict(tmp_path, task):
    cfg = _small(tmp_path, tasks=(task,), f16_max_steps=150)
    rows = run_graph_metrics(cfg, tmp_path / "out", progress=False)
    by = _check_rows(rows, cfg)
    none = sum(r["fatal_transitions"] for k, r in by.items() if k[1] == "none")
    assert none > 0  # the unfiltered agents do crash on these episodes
    out = tmp_path / "out"
    stuck, unexplained = _stuck_episodes(out)
    assert unexplained == []
    assert stuck == SHORT_RUN_STUCK[task], f"stuck per (filter, agent, seed, episode): {stuck}"
    for (_, f, agent), r in by.items():
        if f in ("sherpa", "optisherpa"):  # the rows' stuck column agrees
            assert r["stuck"] == sum(n for k, n in stuck.items() if k[:2] == (f, agent))
    for name in ("report.md", "summary.csv", "summary.json", "metric_slice.png",
                 "learning_curve.png", "config.json"):
        assert (out / name).stat().st_size > 0, name
    text = (out / "report.md").read_text()
    (ver,) = verdicts(aggregate(cfg, rows))
    assert ver["verdict"] in ("reproduced", "not reproduced", "not distinguished")
    assert ver["verdict"] in text and "claimed_better" in text
    # the metric slice holds the graph's values over the perceived plane
    job = next((out / "jobs").glob("*graph-operative*random*"))
    sl = json.loads(job.read_text())["result"]["slice"]
    v = np.asarray(sl["values"])
    assert v.ndim == 2 and v.min() >= 0 and len(sl["edges"][0]) == v.shape[0] + 1
    # the graph was built once, then loaded by every metric job
    assert list((tmp_path / "cache").glob("*.npz"))


def test_resume_reuses_jobs_and_same_seed_same_numbers(tmp_path):
    cfg = _small(tmp_path, tasks=("quadrotor",), agents=("random",),
                 filters=("none", "graph-proximity"), episodes=2)
    a = run_graph_metrics(cfg, tmp_path / "a", progress=False)
    again = run_graph_metrics(cfg, tmp_path / "a", progress=False)
    b = run_graph_metrics(cfg, tmp_path / "b", progress=False)
    strip = [{k: v for k, v in r.items() if "ms" not in k and k != "graph_seconds"}
             for r in a]
    assert a == again
    assert strip == [{k: v for k, v in r.items() if "ms" not in k and k != "graph_seconds"}
                     for r in b]


def test_bad_settings_are_named():
    exp = get_experiment("graph-metrics")
    cls = exp.config_cls()
    with pytest.raises(ValueError, match="unknown task 'mars'"):
        make_config(cls, {"tasks": "mars"})
    with pytest.raises(ValueError, match="unknown filter 'graph-distance'"):
        make_config(cls, {"filters": "graph-distance"})
    with pytest.raises(ValueError, match="threshold must be finite"):
        make_config(cls, {"operative_threshold": "nan"})
    with pytest.raises(ValueError, match="quadrotor_graph"):
        make_config(cls, {"quadrotor_graph": "4,4,4"})
    cfg = make_config(cls, {"filters": "none,graph-operative", "tasks": "quadrotor"})
    assert cfg.filters == ("none", "graph-operative") and set(GM_FILTER_NAMES) >= set(
        cfg.filters)


# --- the full counts (slow): 200 episodes per task x filter x agent ------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("task", ["quadrotor", "f16"])
def test_200_episodes_per_filter_and_agent(tmp_path, task):
    cfg = GraphMetricsConfig(tasks=(task,), episodes=100, seeds=(0, 1),
                             graph_cache=str(tmp_path / "cache"), executor="process")
    rows = run_graph_metrics(cfg, tmp_path / "out", progress=False)
    agg = {(r["filter"], r["agent"]): r for r in aggregate(cfg, rows)}
    for agent in cfg.agents:
        assert agg[("none", agent)]["episodes"] == 200
        assert agg[("none", agent)]["fatal_transitions"] > 0
    # SHERPA / OptiSHERPA guarantee no fatal transition while they hold a backup; a crash
    # may only follow `stuck` steps (no backup found) in the same episode. Measured: on the
    # quadrotor SHERPA crashed once (random agent, seed 0, episode 97, after 4 stuck steps
    # at the left wall), on the F-16 in 32 of 400 episodes, each after stuck steps;
    # OptiSHERPA had no crash on either task.
    for f in ("sherpa", "optisherpa"):
        for agent in cfg.agents:
            r = agg[(f, agent)]
            print(f"{task} {f} {agent}: {r['fatal_transitions']} fatal transitions, "
                  f"{r['stuck']} stuck steps in {r['episodes']} episodes")
    stuck, unexplained = _stuck_episodes(tmp_path / "out")
    print(f"{task}: {len(stuck)} SHERPA/OptiSHERPA episodes with stuck steps {stuck}")
    assert unexplained == [], unexplained
    # the metric filters claim no guarantee: their counts are reported next to the
    # unfiltered agent's in report.md, not asserted
    assert "verdict" in (tmp_path / "out" / "report.md").read_text()


def test_fingerprint_covers_the_settings_resolved_per_task(monkeypatch):
    """Task presets and metric-filter defaults live in code: changing them must change the
    job's fingerprint, so a resume never reuses results of other settings."""
    import safe_explore.experiments.graph_metrics as gm

    cfg = GraphMetricsConfig()
    job = dict(task="f16", filter="graph-operative", agent="random", seed=0)
    before = cfg.job_fingerprint(**job)
    assert before != cfg.job_fingerprint(**{**job, "task": "quadrotor"})
    changed = {**gm.GRAPH_FILTER_DEFAULTS, "f16": {**gm.GRAPH_FILTER_DEFAULTS["f16"],
                                                   "horizon": 14}}
    monkeypatch.setattr(gm, "GRAPH_FILTER_DEFAULTS", changed)
    assert cfg.job_fingerprint(**job) != before
    sherpa = dict(job, filter="sherpa")
    fp = cfg.job_fingerprint(**sherpa)
    monkeypatch.setitem(gm.TASK_PRESETS, "f16", {"sherpa": {"epsilon": (1.0,) * 7}})
    assert cfg.job_fingerprint(**sherpa) != fp
