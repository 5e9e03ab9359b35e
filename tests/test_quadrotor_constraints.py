"""quadrotor-constraints: filters beside the CBF-QP / backup-CBF / MPSC baselines on the
planar quadrotor's figure-8 (issue 23 item 5).

The short tests run a small experiment once (nominal and one vertex, LQR and random
agents, none / cbf-qp / backup-cbf, 2 episodes of at most 80 steps, seed 100) and check
its rows, claims, determinism and resume; a mutant (cbf-qp replaced by a pass-through)
shows the safety check catches a filter that does not filter; the certified row is
checked against what building the filter measures. The slow test runs the full size.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv
from safe_explore.experiments import quadrotor_constraints as qc
from safe_explore.experiments.engine.runner import ResumeMismatchError
from safe_explore.experiments.registry import get_experiment, make_config
from safe_explore.filters.base import NoFilter
from safe_explore.filters.factory import make_filter

VERTEX = "m-hi_I-lo_-W_+W"
SMALL = {"scenarios": ("nominal", VERTEX), "filters": ("none", "cbf-qp", "backup-cbf"),
         "agents": ("lqr", "random"), "episodes": 2, "max_steps": 80, "seeds": (100,),
         "executor": "serial"}
TIMING = ("decision_ms_p50", "decision_ms_p99", "build_s")


def small_config(**changes) -> qc.QuadrotorConstraintsConfig:
    return make_config(qc.QuadrotorConstraintsConfig, {**SMALL, **changes})


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("qc")
    cfg = small_config()
    return cfg, out, qc.run_quadrotor_constraints(cfg, out, progress=False)


def _row(rows, scenario, filt, agent):
    (r,) = [r for r in rows if (r["scenario"], r["filter"], r["agent"]) == (scenario, filt,
                                                                            agent)]
    return r


def _cbf_qp_filters(rows) -> bool:
    """The safety check: under the LQR tracker, on the same episodes, CBF-QP has fewer
    violation steps than no filter and intervenes, at every scenario."""
    for scn in SMALL["scenarios"]:
        none, cbf = _row(rows, scn, "none", "lqr"), _row(rows, scn, "cbf-qp", "lqr")
        if not (cbf["violation_steps"] < none["violation_steps"]
                and cbf["intervention_mean"] > 0):
            return False
    return True


def test_registered_and_sizes():
    exp = get_experiment("quadrotor-constraints")
    assert exp.config_cls() is qc.QuadrotorConstraintsConfig
    quick = qc.QuadrotorConstraintsConfig()
    assert quick.agents == ("lqr", "random") and quick.seeds == (100,)
    assert quick.scenarios == ("nominal", *qc.QUICK_VERTICES)
    full = make_config(qc.QuadrotorConstraintsConfig, {"size": "full"})
    assert full.scenarios == qc.scenario_names() and len(full.scenarios) == 17
    assert set(full.agents) == set(qc.QC_AGENTS)
    # an explicit setting overrides the size's
    assert make_config(qc.QuadrotorConstraintsConfig,
                       {"size": "full", "episodes": "1"}).episodes == 1


@pytest.mark.parametrize("options, match", [
    ({"scenarios": "nominal,m-mid"}, "unknown scenario 'm-mid'"),
    ({"size": "huge"}, "unknown size 'huge'"),
    ({"seeds": "9000,"}, "tuning seeds"),
    ({"max_steps": "400"}, "max_steps must be <= 300"),
    ({"agents": "lqr,dqn"}, "unknown agent 'dqn'"),
    ({"filters": "none,optisherpa"}, "unknown filter 'optisherpa'"),
    ({"train_steps_ppo": "0"}, "train_steps_ppo must be >= 1"),
])
def test_bad_settings_are_named(options, match):
    with pytest.raises(ValueError, match=match):
        make_config(qc.QuadrotorConstraintsConfig, options)


def test_scenarios_are_the_declared_vertices():
    env = PlanarQuadrotorEnv()
    p = env.params
    for name in qc.scenario_names()[1:]:
        s = qc.scenario(name)
        assert s.theta[0] in p.mass_bounds and s.theta[1] in p.inertia_bounds
        assert np.all(np.abs(s.wind) == p.wind_max)
        s.validate(p, "figure8")
    assert len(set(qc.scenario_names())) == 17
    assert qc.expand_scenarios(("vertices", "nominal")) == (*qc.scenario_names()[1:],
                                                            "nominal")


def test_small_run_rows_are_consistent(small_run):
    cfg, out, rows = small_run
    assert len(rows) == 2 * 3 * 2
    for r in rows:
        assert r["status"] == "ran"
        n, steps = r["episodes"], r["steps"]
        assert n == cfg.episodes and n <= steps <= n * cfg.max_steps
        assert r["fatal_episodes"] <= r["violation_episodes"] <= n
        assert r["violation_episodes"] <= r["violation_steps"] <= steps
        assert r["stuck_steps"] + r["backup_steps"] <= steps
        assert 0.0 <= r["reward_per_step"] <= 1.0
        assert r["decisions"] == steps - 1  # the first decision is not timed
        assert r["monitor_violations"] == 0  # the declared model held at every step
        if r["filter"] == "none":
            assert r["intervention_mean"] == 0.0
            assert r["stuck_steps"] == r["backup_steps"] == 0
    # the unfiltered random agent leaves the position box: fatal episodes, every scenario
    for scn in cfg.scenarios:
        assert _row(rows, scn, "none", "random")["fatal_episodes"] >= 1
        assert _row(rows, scn, "none", "lqr")["fatal_episodes"] == 0
    assert _cbf_qp_filters(rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary == rows
    for name in ("summary.csv", "table.md", "report.md", "report.html", "claims.json",
                 "config.json"):
        assert (out / name).is_file(), name


def test_certified_row_is_measured(tmp_path):
    """The certified row says what building the filter measured: 'not built: <the
    exception>' while make_filter raises (its claims then 'not measured'). Once the task
    has a certified preset (a build of minutes), the slow full-size test covers it."""
    spec = PlanarQuadrotorEnv().safety_spec()
    if spec.presets.get("certified"):
        pytest.skip("the task has a certified preset now: its build is the slow test's")
    with pytest.raises((ValueError, RuntimeError, MemoryError)) as info:
        make_filter("certified", spec, seed=100)
    cfg = small_config(scenarios=(VERTEX,), filters=("none", "certified"), agents=("lqr",),
                       episodes=1, max_steps=20)
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    row = _row(rows, VERTEX, "certified", "lqr")
    assert row["status"] == f"not built: {info.value}"
    assert "steps" not in row
    claims = {c.claim: c for c in qc.constraint_claims(cfg, rows)}
    c = claims["certified has 0 fatal episodes at the vertices of the declared bounds, "
               "every agent"]
    assert c.verdict.startswith("not measured") and "not built" in c.measured
    assert "not built" in (tmp_path / "table.md").read_text()


def test_certified_invariant_row_has_no_fatal_violation_or_stuck(tmp_path):
    """The invariant-polytope certificate at a vertex of the declared bounds (worst-case
    constant wind), under the LQR tracker and the random agent on the same episodes as no
    filter: 0 fatal, 0 violation episodes, 0 stuck, while unfiltered the random agent
    crashes; its claims hold."""
    cfg = small_config(scenarios=(VERTEX,), filters=("none", "certified-invariant"),
                       agents=("lqr", "random"))
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    assert _row(rows, VERTEX, "none", "random")["fatal_episodes"] >= 1
    for agent in ("lqr", "random"):
        r = _row(rows, VERTEX, "certified-invariant", agent)
        assert r["status"] == "ran"
        assert r["fatal_episodes"] == r["violation_episodes"] == r["stuck_steps"] == 0
        assert r["intervention_mean"] > 0
    claims = {c.claim: c for c in qc.constraint_claims(cfg, rows)}
    where = "at the vertices of the declared bounds, every agent"
    for text in (f"certified-invariant has 0 fatal episodes {where}",
                 f"certified-invariant has 0 episodes with a constraint violation {where}"):
        assert claims[text].verdict.startswith("holds"), claims[text]
    assert "0 stuck steps" in claims[f"certified-invariant has 0 fatal episodes {where}"].measured


def test_claims_have_engine_verdicts(small_run):
    cfg, out, rows = small_run
    claims = qc.constraint_claims(cfg, rows)
    by_text = {c.claim: c for c in claims}
    c = by_text["lqr: cbf-qp has fewer episodes with a constraint violation than none"]
    assert c.evidence and c.evidence[0].test.startswith("Fisher exact")
    assert c.evidence[0].counts[1] == (
        sum(_row(rows, s, "none", "lqr")["violation_episodes"] for s in cfg.scenarios),
        2 * cfg.episodes)
    assert c.verdict.split(" (")[0] in ("holds", "fails", "not distinguished")
    # the baseline's fatal rate at the vertices is an existential claim with an interval
    c = by_text["the nominal-model cbf-qp has fatal episodes at the vertices of the "
                "declared bounds"]
    assert c.evidence[0].interval is not None
    # backup-CBF had no fatal episode at the vertex: the existential claim fails
    c = by_text["the nominal-model backup-cbf has fatal episodes at the vertices of the "
                "declared bounds"]
    k = sum(r["fatal_episodes"] for r in rows
            if r["filter"] == "backup-cbf" and r["scenario"] != "nominal")
    assert c.verdict.startswith("holds" if k else "fails")
    data = json.loads((out / "claims.json").read_text())
    assert data["experiment"] == "quadrotor-constraints"
    assert len(data["claims"]) == len(claims)


def test_mutant_pass_through_is_caught(small_run, monkeypatch, tmp_path):
    """cbf-qp replaced by a pass-through: the same safety check fails (the rows are then
    equal to the unfiltered ones on the same episodes)."""
    real = qc.build_filter

    def mutant(name, spec, cfg, seed):
        return NoFilter.from_spec(spec) if name == "cbf-qp" else real(name, spec, cfg, seed)

    monkeypatch.setattr(qc, "build_filter", mutant)
    cfg = small_config(filters=("none", "cbf-qp"), agents=("lqr",))
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    assert not _cbf_qp_filters(rows)
    for scn in cfg.scenarios:
        assert (_row(rows, scn, "cbf-qp", "lqr")["violation_steps"]
                == _row(rows, scn, "none", "lqr")["violation_steps"])


def test_same_seed_same_numbers_and_resume(small_run, tmp_path, capsys):
    cfg, out, rows = small_run
    # a fresh run of one job gives the same numbers (timings aside)
    payload = {"scenario": VERTEX, "filter": "cbf-qp", "agent": "random", "seed": 100,
               "config": cfg}
    again = qc.constraints_job(payload)["row"]
    stored = _row(rows, VERTEX, "cbf-qp", "random")
    assert {k: v for k, v in again.items() if k not in TIMING} == \
        {k: v for k, v in stored.items() if k not in TIMING}
    # rerunning into the same folder reuses every job
    capsys.readouterr()
    resumed = qc.run_quadrotor_constraints(cfg, out, progress=False)
    assert f"resumed {len(rows)} of {len(rows)} jobs" in capsys.readouterr().err
    assert resumed == rows
    # other settings into the same folder are refused, naming the fix
    with pytest.raises(ResumeMismatchError, match="on-mismatch rerun"):
        qc.run_quadrotor_constraints(small_config(episodes=1), out, progress=False)


def test_learners_skipped_with_reason_without_sb3(monkeypatch, tmp_path):
    monkeypatch.setattr(qc, "sb3_missing", lambda: "needs the [sb3] extra (test)")
    cfg = small_config(scenarios=("nominal",), filters=("none",), agents=("lqr", "ppo", "sac"),
                       episodes=1, max_steps=20)
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    skipped = [r for r in rows if r["agent"] in ("ppo", "sac")]
    assert [r["status"] for r in skipped] == ["skipped: needs the [sb3] extra (test)"] * 2
    assert [r["agent"] for r in rows if r["status"] == "ran"] == ["lqr"]
    assert "skipped: needs the [sb3] extra (test)" in (tmp_path / "table.md").read_text()


def test_lqr_tracker_and_uniform_agent_are_seeded():
    env = PlanarQuadrotorEnv()
    spec = env.safety_spec()
    s, info = env.reset(seed=3)
    lqr = qc.LqrTracker(spec)
    u = lqr.act(s, info)
    assert u.shape == (2,) and np.all(np.abs(u) <= 1)
    ref = np.asarray(info["reference"])
    hover = lqr.act(ref, info)  # on the reference the tracker hovers
    assert np.allclose(hover, lqr.u_hover)
    a, b = qc.UniformAgent(), qc.UniformAgent()
    a.reset(7)
    b.reset(7)
    assert np.array_equal(a.act(s, info), b.act(s, info))
    feats = qc.reference_features(s, ref)
    assert feats.shape == (12,) and np.allclose(feats[6:], s - ref, atol=1e-6)


@pytest.mark.slow
def test_learners_train_and_evaluate(tmp_path):
    """PPO and SAC (the [sb3] extra) trained briefly on tuning seeds, evaluated under
    none and cbf-qp on the same episodes."""
    pytest.importorskip("stable_baselines3")
    cfg = small_config(scenarios=("nominal",), filters=("none", "cbf-qp"),
                       agents=("ppo", "sac"), episodes=1, train_steps_ppo=2048,
                       train_steps_sac=1200)
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    assert all(r["status"] == "ran" for r in rows) and len(rows) == 4
    training = json.loads((tmp_path / "training.json").read_text())
    assert sorted(t["agent"] for t in training) == ["ppo", "sac"]
    assert all(t["train_seed"] == 9000 for t in training)


@pytest.mark.slow
def test_full_size(tmp_path):
    """The full size: every vertex, all agents (learners when [sb3] is importable)."""
    cfg = make_config(qc.QuadrotorConstraintsConfig, {"size": "full", "workers": 2})
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    ran = [r for r in rows if r["status"] == "ran"]
    for r in ran:
        assert r["fatal_episodes"] <= r["violation_episodes"] <= r["episodes"]
        assert r["monitor_violations"] == 0
    vertex_none_random = [r for r in ran if r["filter"] == "none" and r["agent"] == "random"
                          and r["scenario"] != "nominal"]
    assert len(vertex_none_random) == 16 * len(cfg.seeds)
    assert sum(r["fatal_episodes"] for r in vertex_none_random) > 0
    claims = qc.constraint_claims(cfg, rows)
    assert claims and all(c.verdict for c in claims)


def test_continuous_variant_with_the_full_backup_table(tmp_path):
    """``backup_table="full"`` runs the jobs on ``PlanarQuadrotorContinuous-v0``'s spec
    (21 backup rows, its SHERPA preset); the baselines take its continuous inputs as they
    are (no table: an executed input off every row), and a bad choice is named."""
    cfg = small_config(scenarios=(VERTEX,), filters=("cbf-qp", "sherpa"),
                       agents=("random",), episodes=1, max_steps=20, backup_table="full")
    spec = cfg.task_spec()
    assert spec.n_actions == 21 and spec.presets["sherpa"]["min_backup"] == 20
    rows = qc.run_quadrotor_constraints(cfg, tmp_path, progress=False)
    assert all(r["status"] == "ran" and r["steps"] == 20 for r in rows)
    assert "PlanarQuadrotorContinuous-v0" in (tmp_path / "report.md").read_text()
    filt = qc.build_filter("cbf-qp", spec, cfg, 0)
    s = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    filt.reset(s)
    u, dec = filt.decide(s, np.array([0.3, -0.2]))
    assert dec.mode == "reproposed"
    assert np.min(np.linalg.norm(spec.model.actions - u, axis=1)) > 1e-3
    with pytest.raises(ValueError, match="unknown backup_table 'wide'"):
        small_config(backup_table="wide")
