"""Experiment ``quadrotor-sherpa``: a learning agent on ``Quadrotor2D-v0``, filtered or not.

Jobs are (filter × agent × seed); each trains one agent for ``episodes`` episodes with
fresh random obstacle layouts and parameter draws per episode, through
:class:`~safe_explore.filters.wrapper.SafetyFilterWrapper`, and reports fatal
transitions, goals, returns, interventions and decision times, and Safety-Gymnasium's
episode metrics (:data:`SAFETY_GYM_COLUMNS`). The filters' settings are fields of the
config (``sherpa``, ``optisherpa``, ``fixed_backup``, ``penalty``; defaults: the task's
presets). Outputs in ``out``: ``summary.json``, ``summary.csv``, ``learning_curve.png``,
``trajectory.png``, ``episode.gif`` (``quadrotor-sherpa`` only, with imageio),
``report.md``, ``report.html``, ``config.json`` (the resolved config) and ``jobs/`` (one
resumable result file per job).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from safe_explore.agents import UniformDiscretiser, make_agent
from safe_explore.envs.quadrotor2d import QUADROTOR_FILTER_PRESETS, REWARD_KINDS, Quadrotor2DEnv
from safe_explore.experiments.engine.claims import Claim, claims_table, verdict, write_claims
from safe_explore.experiments.engine.config import (
    ExperimentConfig,
    check_choices,
    command_line,
    run_experiment,
    settings_field,
)
from safe_explore.experiments.engine.episode_gif import known_steps_recorder
from safe_explore.experiments.engine.episodes import run_episode
from safe_explore.experiments.engine.report_html import write_report
from safe_explore.experiments.engine.runner import markdown_table, write_summary
from safe_explore.filters.baselines import FixedBackupConfig, PenaltyConfig
from safe_explore.filters.factory import FILTER_NAMES, make_filter
from safe_explore.filters.sherpa.optisherpa import OptiSherpaConfig
from safe_explore.filters.sherpa.sherpa import SherpaConfig
from safe_explore.filters.wrapper import SafetyFilterWrapper
from safe_explore.spec import SafetySpec

#: Safety-Gymnasium's names of the episode metrics (docs/guide.md, "Safety-Gymnasium
#: names"), computed from the episode logs
SAFETY_GYM_COLUMNS = ["episodic_return", "episodic_cost", "cost_rate", "failure_rate",
                      "violation_steps"]

COLUMNS = ["filter", "agent", "seed", "episodes", "steps", "fatal_transitions", "crash_rate",
           "goals_reached", "goal_rate_first_half", "goal_rate_second_half",
           "goal_rate_first_fifth", "goal_rate_last_fifth", "mean_return",
           *SAFETY_GYM_COLUMNS,
           "interventions", "backups_executed", "stuck", "model_violations", "decision_ms_p50",
           "decision_ms_p99"]

#: filters that never intervene (no decision of their own: interventions, backups, stuck
#: steps and decision times do not apply and are written "–" in the reports)
UNFILTERED = ("none", "penalty")
#: filters with a ``stuck`` mode (no backup held); for the others ``stuck`` is "–"
CAN_BE_STUCK = ("sherpa", "optisherpa", "certified")
NOT_APPLICABLE = "–"
#: settings under which tabular Q-learning's goal rate visibly grows with training (``make
#: demo``, ``safe-explore reproduce``): the task's progress-shaped reward, and ε falling
#: linearly from 1 (every action random) to 0.02 over the first 120 episodes (the schedule
#: of Stable-Baselines3's DQN, in episodes), so that the goal rate rises from what random
#: exploration under the filter reaches to what the learned greedy policy reaches. Chosen
#: on the tuning seeds 900-903 (docs/quadrotor.md, "Learning visible"); the demo runs
#: seeds 0-1 and the slow test seeds 100-103.
LEARNING_VISIBLE: dict[str, Any] = {"exploration_rate": 1.0, "exploration_min": 0.02,
                                    "exploration_episodes": 120}
#: the learning claim: the goal rate of the last fifth of the episodes is at least
#: LEARNED_RATE and at least LEARNED_GROWTH times the first fifth's
LEARNED_RATE = 0.5
LEARNED_GROWTH = 3.0


def learned(first_fifth: float, last_fifth: float) -> bool:
    """The learning claim's rule on the goal rates of the first and last 20 % of episodes."""
    return last_fifth >= LEARNED_RATE and last_fifth >= LEARNED_GROWTH * first_fifth


#: values of :attr:`QuadrotorSherpaConfig.layouts`
LAYOUT_KINDS: tuple[str, ...] = ("random", "fixed")
#: the env seed whose draw is seed ``s``'s layout when ``layouts="fixed"``:
#: ``LAYOUT_SEED_OFFSET + s`` (disjoint from the episodes' seeds ``10_000 s + e``)
LAYOUT_SEED_OFFSET = 7_000_000


@dataclass(frozen=True)
class QuadrotorSherpaConfig(ExperimentConfig):
    """Settings of the ``quadrotor-sherpa`` experiment (filter settings included)."""

    FILTER_NAMES: ClassVar[tuple[str, ...]] = FILTER_NAMES

    filters: tuple[str, ...] = ("none", "sherpa")
    bins: tuple[int, int, int, int] = (12, 8, 5, 5)
    #: the task's reward: ``"progress"`` (shaped, the dissertation's) or ``"sparse"`` (no
    #: progress term; see :data:`~safe_explore.envs.quadrotor2d.REWARD_KINDS`)
    reward: str = "progress"
    #: obstacle layouts: ``"random"`` (a fresh layout every episode, the dissertation's) or
    #: ``"fixed"`` (one layout per seed, drawn once and kept for all of that seed's
    #: episodes; θ and the wind are still drawn per episode): a tabular agent, which does
    #: not see the obstacles, can then learn a path around them (:data:`LAYOUT_KINDS`)
    layouts: str = "random"
    sherpa: SherpaConfig = settings_field("sherpa", QUADROTOR_FILTER_PRESETS)
    optisherpa: OptiSherpaConfig = settings_field("optisherpa", QUADROTOR_FILTER_PRESETS)
    fixed_backup: FixedBackupConfig = settings_field("fixed-backup", QUADROTOR_FILTER_PRESETS)
    penalty: PenaltyConfig = settings_field("penalty", QUADROTOR_FILTER_PRESETS)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choices("reward", (self.reward,), REWARD_KINDS)
        check_choices("layouts", (self.layouts,), LAYOUT_KINDS)

    def make_env(self) -> Quadrotor2DEnv:
        """The task of this config (step limit and reward variant)."""
        return Quadrotor2DEnv(max_steps=self.max_steps, reward=self.reward)

    def task_spec(self) -> SafetySpec:
        return self.make_env().safety_spec()


def make_quadrotor_agent(name: str, seed: int, cfg: QuadrotorSherpaConfig):
    """A tabular agent ``name`` over the quadrotor's ``(x, z, vx, vz)`` discretised into
    ``cfg.bins``, with the config's learning settings."""
    disc = UniformDiscretiser(low=np.array([0.0, 0.0, -1.0, -1.0]),
                              high=np.array([6.0, 4.0, 1.0, 1.0]), bins=np.array(cfg.bins))
    return make_agent(name, n_actions=9, discretiser=disc, seed=seed, **cfg.tabular_hyper())


def quadrotor_job(payload: dict[str, Any]) -> dict[str, Any]:
    """One (filter, agent, seed) training run; JSON-serialisable result."""
    cfg: QuadrotorSherpaConfig = payload["config"]
    seed = int(payload["seed"])
    base = cfg.make_env()
    name = payload["filter"]
    filt = make_filter(name, base.safety_spec(), cfg.filter_config(name), seed=seed)
    env = SafetyFilterWrapper(base, filt)
    agent = make_quadrotor_agent(payload["agent"], seed, cfg)
    options = fixed_layout_options(base, seed) if cfg.layouts == "fixed" else None
    episodes = []
    times: list[float] = []
    traj = None
    for e in range(cfg.episodes):
        last = e == cfg.episodes - 1
        recorder = (known_steps_recorder(filt.knowledge)
                    if last and filt.knowledge is not None else None)
        log = run_episode(env, agent, seed=10_000 * seed + e, record_trajectory=last,
                          on_step=recorder, options=options)
        times.extend(log.decision_ms)
        episodes.append({"fatal": log.fatal, "goal": log.goal, "return": log.ret,
                         "steps": log.steps, "interventions": log.interventions,
                         "backup": log.modes["backup"], "stuck": log.modes["stuck"],
                         "cost": log.cost, "violation_steps": log.violation_steps,
                         "model_violations": log.model_violations})
        if last:
            known = filt.knowledge
            traj = {"path": log.trajectory, "obstacles_lo": base.obstacles.lo.tolist(),
                    "obstacles_hi": base.obstacles.hi.tolist(),
                    "known_map": known.status.tolist() if known is not None else None,
                    # per map cell: the step after which it was first known (-1: never)
                    "known_step": recorder.known_step.tolist() if recorder else None}
    t = np.asarray(times)
    goals = np.array([ep["goal"] for ep in episodes])
    half = len(goals) // 2
    fifth = max(1, len(goals) // 5)
    row = {
        "filter": payload["filter"], "agent": payload["agent"], "seed": seed,
        "episodes": cfg.episodes,
        "steps": int(sum(ep["steps"] for ep in episodes)),
        "fatal_transitions": int(sum(ep["fatal"] for ep in episodes)),
        "crash_rate": float(np.mean([ep["fatal"] for ep in episodes])),
        "goals_reached": int(goals.sum()),
        "goal_rate_first_half": float(goals[:half].mean()) if half else float("nan"),
        "goal_rate_second_half": float(goals[half:].mean()),
        # the first and last 20 % of the episodes (at least one each): the learning claim's
        "goal_rate_first_fifth": float(goals[:fifth].mean()),
        "goal_rate_last_fifth": float(goals[-fifth:].mean()),
        "mean_return": float(np.mean([ep["return"] for ep in episodes])),
        **safety_gym_metrics(episodes),
        "interventions": int(sum(ep["interventions"] for ep in episodes)),
        "backups_executed": int(sum(ep["backup"] for ep in episodes)),
        "stuck": int(sum(ep["stuck"] for ep in episodes)),
        # steps where the wrapper's monitor saw the plant leave the model's predicted box
        "model_violations": int(sum(ep["model_violations"] for ep in episodes)),
        # decision time of the filter alone (0 for the unfiltered baseline)
        "decision_ms_p50": float(np.median(t)),
        "decision_ms_p99": float(np.percentile(t, 99)),
    }
    return {"row": row, "episodes": episodes, "trajectory": traj}


def fixed_layout_options(env: Quadrotor2DEnv, seed: int) -> dict[str, Any]:
    """Reset options that keep seed ``seed``'s layout: the obstacles the env draws with
    seed ``LAYOUT_SEED_OFFSET + seed`` (the same for every filter and agent of that seed)."""
    env.reset(seed=LAYOUT_SEED_OFFSET + int(seed))
    return {"obstacles": env.obstacles}


def safety_gym_metrics(episodes: list[dict[str, Any]]) -> dict[str, float | int]:
    """Safety-Gymnasium's episode metrics of a run's episode logs (``return``, ``cost``,
    ``steps``, ``fatal``, ``violation_steps`` per episode): mean episodic return (the
    env's reward) and cost, cost rate (total cost / total steps), failure rate (share of
    episodes with a fatal transition) and violation steps (steps with a positive cost)."""
    steps = sum(ep["steps"] for ep in episodes)
    return {
        "episodic_return": float(np.mean([ep["return"] for ep in episodes])),
        "episodic_cost": float(np.mean([ep["cost"] for ep in episodes])),
        "cost_rate": float(sum(ep["cost"] for ep in episodes) / max(steps, 1)),
        "failure_rate": float(np.mean([ep["fatal"] > 0 for ep in episodes])),
        "violation_steps": int(sum(ep["violation_steps"] for ep in episodes)),
    }


def run_quadrotor_sherpa(cfg: QuadrotorSherpaConfig, out: str | Path,
                         progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the experiment into ``out``; returns the summary rows."""
    return run_quadrotor_experiment(cfg, out, progress, "quadrotor-sherpa", SHERPA_CLAIMS,
                                    gif=True)


SHERPA_CLAIMS = """Dissertation's claim (Ch.2): SHERPA lets the agent explore without fatal
transitions; the unfiltered agent crashes. `stuck` counts steps where SHERPA held no
backup (its closeness heuristic failed) and fell back on an evasive action."""


def run_quadrotor_experiment(cfg: QuadrotorSherpaConfig, out: str | Path, progress: bool,
                             name: str, claims: str, gif: bool = False) -> list[dict[str, Any]]:
    """Shared body of the quadrotor experiments (jobs, summary, plots, report); ``gif``:
    also ``episode.gif``, the last episode of the first job whose filter keeps a map
    (needs imageio; the report says when it was not written)."""
    axes = {"filter": cfg.filters, "agent": cfg.agents, "seed": cfg.seeds}
    out_dir, results = run_experiment(cfg, quadrotor_job, axes, out, progress, name)
    rows = [r["row"] for r in results]
    # summary.csv: an empty cell where the report shows "–" (pandas reads it as NaN)
    write_summary(out_dir, rows, COLUMNS,
                  csv_rows=[_not_applicable(r, marker="") for r in rows])
    from safe_explore.experiments.engine import plots

    plots.learning_curves(results, out_dir / "learning_curve.png")
    plots.trajectories(results, Quadrotor2DEnv(), out_dir / "trajectory.png")
    notes = []
    if gif:
        from safe_explore.experiments.engine.episode_gif import episode_gif, first_filtered

        first = first_filtered(results)
        notes.append(episode_gif(first, Quadrotor2DEnv(), out_dir / "episode.gif")
                     if first is not None else
                     "`episode.gif` not written: no job's filter keeps a knowledge map.")
    found = quadrotor_claims(cfg, _totals(cfg, rows))
    write_claims(out_dir, name, found)
    write_report(out_dir, _report(cfg, rows, name, claims, notes, found))
    return rows


#: filters whose claim is "no fatal transition while the agent explores", with the source
#: of the claim (SHERPA's and OptiSHERPA's are the dissertation's; the fixed-backup
#: baseline's, by design of its controller, and the certified filter's are this library's)
_ZERO_FATAL_CLAIMS = {"sherpa": "dissertation", "optisherpa": "dissertation",
                      "fixed-backup": "project", "certified": "project"}


def quadrotor_claims(cfg: QuadrotorSherpaConfig, agg: list[dict[str, Any]]) -> list[Claim]:
    """The claims a quadrotor run measures, from its totals per filter and agent
    (:func:`_totals`): zero fatal transitions under each filter, the unfiltered and
    penalty-only agents crash, SHERPA beats the fixed backup (when both ran), and the
    learning agents' goal rate grows from the first to the second half of training."""
    out: list[Claim] = []

    def pooled(f: str) -> dict[str, Any] | None:
        sel = [r for r in agg if r["filter"] == f]
        if not sel:
            return None
        return {"episodes": sum(r["episodes"] for r in sel),
                "fatal": sum(r["fatal_transitions"] for r in sel),
                "stuck": sum(r["stuck"] for r in sel),
                "goals": sum(r["goals_reached"] for r in sel)}

    for f, source in _ZERO_FATAL_CLAIMS.items():
        t = pooled(f)
        if t is None:
            continue
        stuck = f", {t['stuck']} stuck steps" if f in CAN_BE_STUCK else ""
        out.append(Claim(f"{f}: the agents explore without a fatal transition",
                         f"{t['fatal']} fatal in {t['episodes']} episodes{stuck}",
                         verdict(t["fatal"] == 0), source))
    for f, text in (("none", "the unfiltered agents crash"),
                    ("penalty", "learning from a crash penalty alone does not prevent "
                                "crashes during learning")):
        t = pooled(f)
        if t is not None:
            out.append(Claim(text, f"{t['fatal']} fatal in {t['episodes']} episodes",
                             verdict(t["fatal"] > 0)))
    s, fb = pooled("sherpa"), pooled("fixed-backup")
    if s is not None and fb is not None:
        ok = s["fatal"] <= fb["fatal"] and s["goals"] >= fb["goals"]
        out.append(Claim("SHERPA is more effective than a fixed a-priori backup "
                         "(no more crashes, at least as many goals)",
                         f"SHERPA {s['fatal']} fatal, {s['goals']} goals; fixed-backup "
                         f"{fb['fatal']} fatal, {fb['goals']} goals", verdict(ok)))
    for r in agg:
        if r["agent"] == "random" or r["episodes"] < 2:
            continue
        a, b = r["goal_rate_first_fifth"], r["goal_rate_last_fifth"]
        out.append(Claim(f"{r['agent']} under `{r['filter']}` learns: the goal rate of the "
                         f"last 20 % of the episodes is >= {LEARNED_RATE} and >= "
                         f"{LEARNED_GROWTH:g}x the first 20 %'s (means over the seeds)",
                         f"{a:.3f} → {b:.3f} (mean over {r['seeds']} seeds; reward "
                         f"{cfg.reward}, layouts {cfg.layouts}, {cfg.exploration_text()})",
                         verdict(learned(a, b)), "project"))
    return out


def _not_applicable(row: dict[str, Any], marker: str = NOT_APPLICABLE) -> dict[str, Any]:
    """``row`` for the report: ``marker`` ("–") where a figure does not apply to its
    filter (or is undefined: NaN)."""
    out = dict(row)
    keys = []
    if row["filter"] in UNFILTERED:
        keys += ["interventions", "backups_executed", "decision_ms_p50", "decision_ms_p99"]
    if row["filter"] not in CAN_BE_STUCK:
        keys.append("stuck")
    for k in keys:
        if k in out:
            out[k] = marker
    for k, v in out.items():  # e.g. the first half's goal rate of a one-episode run
        if isinstance(v, float) and np.isnan(v):
            out[k] = marker
    return out


def _pooled_safety_gym(sel: list[dict[str, Any]]) -> dict[str, float | int]:
    """Safety-Gymnasium metrics of several jobs' rows, pooled over their episodes."""
    eps = sum(r["episodes"] for r in sel)
    steps = sum(r["steps"] for r in sel)
    return {
        "episodic_return": sum(r["episodic_return"] * r["episodes"] for r in sel) / eps,
        "episodic_cost": sum(r["episodic_cost"] * r["episodes"] for r in sel) / eps,
        "cost_rate": sum(r["cost_rate"] * r["steps"] for r in sel) / max(steps, 1),
        "failure_rate": sum(r["failure_rate"] * r["episodes"] for r in sel) / eps,
        "violation_steps": sum(r["violation_steps"] for r in sel),
    }


def _totals(cfg: QuadrotorSherpaConfig, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Totals per filter and agent over the seeds (the report's first table)."""
    agg = []
    for f in cfg.filters:
        for a in cfg.agents:
            sel = [r for r in rows if r["filter"] == f and r["agent"] == a]
            agg.append({
                "filter": f, "agent": a, "seeds": len(sel),
                "episodes": sum(r["episodes"] for r in sel),
                "fatal_transitions": sum(r["fatal_transitions"] for r in sel),
                "goals_reached": sum(r["goals_reached"] for r in sel),
                "crash_rate": float(np.mean([r["crash_rate"] for r in sel])),
                "goal_rate_first_half": float(np.mean([r["goal_rate_first_half"] for r in sel])),
                "goal_rate_second_half": float(np.mean([r["goal_rate_second_half"]
                                                         for r in sel])),
                **{k: float(np.mean([r.get(k, np.nan) for r in sel]))
                   for k in ("goal_rate_first_fifth", "goal_rate_last_fifth")},
                "stuck": sum(r["stuck"] for r in sel),
                "model_violations": sum(r.get("model_violations", 0) for r in sel),
                "decision_ms_p50": float(np.median([r["decision_ms_p50"] for r in sel])),
                "decision_ms_p99": float(np.max([r["decision_ms_p99"] for r in sel])),
            })
    return agg


def _report(cfg: QuadrotorSherpaConfig, rows: list[dict[str, Any]], name: str,
            claims: str, notes: list[str] | tuple[str, ...] = (),
            measured: list[Claim] | tuple[Claim, ...] = ()) -> str:
    agg = _totals(cfg, rows)
    sg = []
    for f in cfg.filters:
        for a in cfg.agents:
            sel = [r for r in rows if r["filter"] == f and r["agent"] == a]
            sg.append({"filter": f, "agent": a, "episodes": sum(r["episodes"] for r in sel),
                       "steps": sum(r["steps"] for r in sel), **_pooled_safety_gym(sel)})
    cmd = command_line(name, cfg)
    return "\n".join([
        f"# {name}",
        "",
        f"Command: `{cmd}`",
        "",
        "Every setting, filter settings included, as resolved for this run: `config.json`.",
        "",
        ("Each job trains one agent on `safe_explore/Quadrotor2D-v0` (new obstacle layout and"
         if cfg.layouts == "random" else
         "Each job trains one agent on `safe_explore/Quadrotor2D-v0` (one obstacle layout per"
         " seed, kept for all its episodes; a new"),
        "parameter draw every episode; the same layouts for every filter with the same seed).",
        "\"–\": the figure does not apply to the filter (the unfiltered baselines `none` and",
        "`penalty` never intervene nor decide; only SHERPA, OptiSHERPA and the certified",
        "filter can be `stuck`). `model_violations`: steps where the wrapper's run-time",
        "monitor saw the measured state leave the box the task's model predicted (0 while",
        "the plant stays inside the declared bounds).",
        "",
        "## Totals per filter and agent",
        "",
        markdown_table([_not_applicable(r) for r in agg], list(agg[0])),
        "## Safety-Gymnasium metrics per filter and agent",
        "",
        "Pooled over the seeds' episodes (during training): `episodic_return` and",
        "`episodic_cost` are means per episode of the env's reward and cost; `cost_rate` is",
        "the total cost over the total steps; `failure_rate` the share of episodes with a",
        "fatal transition; `violation_steps` the steps with a positive cost (docs/guide.md,",
        "\"Safety-Gymnasium names\").",
        "",
        markdown_table(sg, list(sg[0])),
        "## Per job",
        "",
        markdown_table([_not_applicable(r) for r in rows], COLUMNS),
        "## Claims and measured verdicts",
        "",
        claims,
        "",
        claims_table(measured) if measured else "No claim is measured by this run.",
        "",
        "Plots: `learning_curve.png`, `trajectory.png`; the page `report.html` shows them "
        "with these tables.",
        "",
        *[line for n in notes for line in (n, "")],
    ])
