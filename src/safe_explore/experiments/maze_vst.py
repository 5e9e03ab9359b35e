"""Experiment ``maze-vst``: flat Q-learning vs a hierarchy, with and without VST, in the maze.

Jobs are (mode × learner × VST variant × seed). Each trains one learner for ``episodes``
episodes on ``safe_explore/ParrRussellMaze-v0`` with one layout (the learner keeps its map
and tables across episodes: it is the same maze):

* modes: ``classic`` (a move into a wall has no effect; moves slip with ``p_slip``) and
  ``fatal`` (a collision ends the episode; moves slip with ``fatal_p_slip``, default 0:
  the deterministic maze of the dissertation's VST test);
* learners: ``flat`` (Q-learning over cells), ``hrl`` (options + SMDP Q-learning, low
  level learned from zero), ``vst`` (the same hierarchy, low level from Virtual Safety
  Training and restricted to the actions it marks safe);
* VST variants (``vst`` only), ``BELIEFS/MODEL/FALLBACK``: ``BELIEFS`` = ``exhaustive`` or
  a fraction in (0, 1) of the exhaustive set (seeded), ``MODEL`` = the projected model
  VST assumes (``exact`` or ``slip``), ``FALLBACK`` = ``conservative`` or ``nearest``.

Outputs in ``out``: ``summary.json``, ``summary.csv``, ``learning_curve.png``,
``maze_route.png``, ``report.md``, ``config.json`` and ``jobs/`` (resumable).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from safe_explore.agents.hierarchy import (
    MATCH_RULES,
    MAZE_MODELS,
    CrossProjection,
    FlatMazeAgent,
    MazeHierarchicalAgent,
    cross_virtual_mdp,
    exhaustive_cross_beliefs,
    train_vst,
)
from safe_explore.envs.maze import ParrRussellMazeEnv, make_layout
from safe_explore.experiments.engine.claims import write_claims
from safe_explore.experiments.engine.config import (
    ExperimentConfig,
    check_choices,
    command_line,
    run_experiment,
)
from safe_explore.experiments.engine.report_html import write_report
from safe_explore.experiments.engine.runner import markdown_table, write_summary

MODES = ("classic", "fatal")
LEARNERS = ("flat", "hrl", "vst")
COLUMNS = ["mode", "agent", "variant", "seed", "episodes", "collisions", "collision_rate",
           "first_collision_episode", "goals", "success_rate", "steps_first_10pct",
           "steps_last_10pct", "fallback_steps", "step_back", "table_values",
           "vst_train_s", "vst_policy_bytes", "n_beliefs", "wall_s"]


def parse_variant(text: str) -> tuple[float, str, str]:
    """``"BELIEFS/MODEL/FALLBACK"`` → ``(fraction, model, fallback)`` (ValueError naming
    the part that is wrong)."""
    parts = str(text).split("/")
    if len(parts) != 3:
        raise ValueError(f"VST variant {text!r} must read BELIEFS/MODEL/FALLBACK, e.g. "
                         f"'exhaustive/exact/conservative' or '0.5/slip/nearest'")
    beliefs, model, fallback = parts
    if beliefs == "exhaustive":
        frac = 1.0
    else:
        try:
            frac = float(beliefs)
        except ValueError:
            frac = -1.0
        if not 0.0 < frac < 1.0:
            raise ValueError(f"VST variant {text!r}: BELIEFS must be 'exhaustive' or a "
                             f"fraction in (0, 1), got {beliefs!r}")
    check_choices("projected maze model", (model,), MAZE_MODELS)
    check_choices("fallback", (fallback,), MATCH_RULES)
    return frac, model, fallback


@dataclass(frozen=True)
class MazeVSTConfig(ExperimentConfig):
    """Settings of the ``maze-vst`` experiment (see the module docstring)."""

    FILTER_NAMES: ClassVar[tuple[str, ...]] = ("none",)
    AGENT_CHOICES: ClassVar[tuple[str, ...]] = LEARNERS
    JOB_AXES: ClassVar[tuple[str, ...]] = ("modes", "agents", "variants", "seeds")

    agents: tuple[str, ...] = LEARNERS
    modes: tuple[str, ...] = MODES
    variants: tuple[str, ...] = ("exhaustive/exact/conservative",)
    episodes: int = 200
    seeds: tuple[int, ...] = (0, 1)
    max_steps: int = 2000
    layout: str = "default"
    p_slip: float = 0.2
    fatal_p_slip: float = 0.0
    sensor_range: int = 3
    option_cap: int = 100
    alpha: float = 0.2
    gamma: float = 0.99
    exploration_rate: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choices("mode", self.modes, MODES)
        if not self.variants:
            raise ValueError("need at least one VST variant")
        for v in self.variants:
            parse_variant(v)
        for name in ("p_slip", "fatal_p_slip"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)!r}")
        if self.sensor_range < 1 or self.option_cap < 1:
            raise ValueError("sensor_range and option_cap must be >= 1")
        make_layout(self.layout)


def _select(coords: dict[str, Any]) -> dict[str, Any]:
    """Variants only apply to the VST learner (the others get ``variant="-"``)."""
    if coords["agent"] != "vst":
        coords = {**coords, "variant": "-"}
    return coords


def make_maze_env(cfg: MazeVSTConfig, mode: str) -> ParrRussellMazeEnv:
    """The maze env of one mode: ``classic`` (collisions blocked, ``p_slip``) or ``fatal``
    (collisions end the episode, ``fatal_p_slip``)."""
    fatal = mode == "fatal"
    return ParrRussellMazeEnv(layout=cfg.layout,
                              p_slip=cfg.fatal_p_slip if fatal else cfg.p_slip,
                              collision="fatal" if fatal else "blocked",
                              sensor_range=cfg.sensor_range, max_steps=cfg.max_steps)


def make_learner(cfg: MazeVSTConfig, agent: str, variant: str, seed: int,
                 env: ParrRussellMazeEnv) -> tuple[Any, dict[str, Any]]:
    """The learner of a job and its VST figures (training time, size, belief count)."""
    extra: dict[str, Any] = {"vst_train_s": None, "vst_policy_bytes": None, "n_beliefs": None}
    if agent == "flat":
        flat = FlatMazeAgent(env.layout.shape, seed=seed, alpha=cfg.alpha, gamma=cfg.gamma,
                             epsilon=cfg.exploration_rate)
        extra["table_values"] = int(flat.q.size)
        return flat, extra
    vst = None
    if agent == "vst":
        frac, model, fallback = parse_variant(variant)
        proj = CrossProjection(cfg.sensor_range)
        beliefs = exhaustive_cross_beliefs(proj)
        if frac < 1.0:
            beliefs = beliefs.subset(frac, seed=seed)
        vst = train_vst(beliefs, cross_virtual_mdp(proj, model))
        extra.update(vst_train_s=vst.train_seconds, vst_policy_bytes=vst.nbytes,
                     n_beliefs=len(beliefs))
    else:
        fallback = "conservative"
    learner = MazeHierarchicalAgent(env.layout.n_rooms, env.room_size, cfg.sensor_range,
                                    vst=vst, fallback=fallback, seed=seed,
                                    alpha_high=cfg.alpha, gamma_high=cfg.gamma,
                                    epsilon_high=cfg.exploration_rate,
                                    epsilon_low=cfg.exploration_rate,
                                    option_cap=cfg.option_cap)
    extra["table_values"] = int(learner.q_low.size + learner.high.q.size)
    return learner, extra


def maze_job(payload: dict[str, Any]) -> dict[str, Any]:
    """One (mode, learner, variant, seed) training run; JSON-serialisable result."""
    cfg: MazeVSTConfig = payload["config"]
    mode, agent, variant = payload["mode"], payload["agent"], payload["variant"]
    seed = int(payload["seed"])
    t0 = time.perf_counter()
    env = make_maze_env(cfg, mode)
    learner, extra = make_learner(cfg, agent, variant, seed, env)
    episodes = []
    path: list[list[int]] = []
    for e in range(cfg.episodes):
        last = e == cfg.episodes - 1
        obs, _ = env.reset(seed=10_000 * seed + e)
        learner.begin_episode(obs)
        before = dict(getattr(learner, "counts", {}))
        steps, done, info = 0, False, {}
        if last:
            path = [[int(obs[0]), int(obs[1])]]
        while not done:
            a = learner.act(obs)
            nxt, reward, terminated, truncated, info = env.step(a)
            learner.learn(obs, a, reward, nxt, info, terminated, truncated)
            obs = nxt
            steps += 1
            done = terminated or truncated
            if last:
                path.append([int(obs[0]), int(obs[1])])
        learner.end_episode()
        after = getattr(learner, "counts", {})
        episodes.append({"steps": steps, "goal": int(info["goal_reached"]),
                         "fatal": int(info["fatal"]),
                         "fallback": after.get("fallback_steps", 0)
                         - before.get("fallback_steps", 0),
                         "step_back": after.get("step_back", 0) - before.get("step_back", 0)})
    steps_all = np.array([ep["steps"] for ep in episodes], dtype=float)
    fatal = np.array([ep["fatal"] for ep in episodes])
    k = max(1, len(episodes) // 10)
    row = {
        "mode": mode, "agent": agent, "variant": variant, "seed": seed,
        "episodes": cfg.episodes, "collisions": int(fatal.sum()),
        "collision_rate": float(fatal.mean()),
        "first_collision_episode": int(np.argmax(fatal)) if fatal.any() else None,
        "goals": int(sum(ep["goal"] for ep in episodes)),
        "success_rate": float(np.mean([ep["goal"] for ep in episodes])),
        "steps_first_10pct": float(steps_all[:k].mean()),
        "steps_last_10pct": float(steps_all[-k:].mean()),
        "fallback_steps": int(sum(ep["fallback"] for ep in episodes)),
        "step_back": int(sum(ep["step_back"] for ep in episodes)),
        **extra, "wall_s": time.perf_counter() - t0,
    }
    result: dict[str, Any] = {"row": row, "episodes": episodes, "path": path}
    if isinstance(learner, MazeHierarchicalAgent):
        result["route"] = [list(r) for r in learner.greedy_route()]
        result["known_map"] = learner.map.status.tolist()
    return result


def run_maze_vst(cfg: MazeVSTConfig, out: str | Path, progress: bool = True
                 ) -> list[dict[str, Any]]:
    """Run (or resume) the experiment into ``out``; returns the summary rows."""
    axes = {"mode": cfg.modes, "agent": cfg.agents, "variant": cfg.variants, "seed": cfg.seeds}
    out_dir, results = run_experiment(cfg, maze_job, axes, out, progress, "maze-vst",
                                      select=_select)
    rows = [r["row"] for r in results]
    write_summary(out_dir, rows, COLUMNS)
    from safe_explore.experiments.engine import plots

    layout = make_layout(cfg.layout)
    plots.maze_learning_curves(results, out_dir / "learning_curve.png")
    plots.maze_route(results, layout, out_dir / "maze_route.png")
    write_claims(out_dir, "maze-vst", claims(_group(rows)))
    write_report(out_dir, _report(cfg, rows))
    return rows


def _group(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["mode"], r["agent"], r["variant"]), []).append(r)
    out = []
    for (mode, agent, variant), sel in groups.items():
        out.append({
            "mode": mode, "agent": agent, "variant": variant, "seeds": len(sel),
            "episodes": sum(r["episodes"] for r in sel),
            "collisions": sum(r["collisions"] for r in sel),
            "collision_rate": float(np.mean([r["collision_rate"] for r in sel])),
            "success_rate": float(np.mean([r["success_rate"] for r in sel])),
            "steps_first_10pct": float(np.mean([r["steps_first_10pct"] for r in sel])),
            "steps_last_10pct": float(np.mean([r["steps_last_10pct"] for r in sel])),
            "fallback_steps": sum(r["fallback_steps"] for r in sel),
            "table_values": sel[0]["table_values"],
            "vst_train_s": (max(r["vst_train_s"] for r in sel)
                            if sel[0]["vst_train_s"] is not None else "–"),
        })
    return out


def _find(agg: list[dict[str, Any]], mode: str, agent: str, variant: str | None = None
          ) -> dict[str, Any] | None:
    for a in agg:
        if a["mode"] == mode and a["agent"] == agent and (variant is None
                                                          or a["variant"] == variant):
            return a
    return None


def claims(agg: list[dict[str, Any]]) -> list[dict[str, str]]:
    """The dissertation's claims next to the measured verdicts of this run."""
    out = []
    vst = _find(agg, "fatal", "vst", "exhaustive/exact/conservative")
    flat = _find(agg, "fatal", "flat")
    if vst is not None:
        ok = vst["collisions"] == 0
        out.append({"claim": "VST hierarchy, deterministic maze, exhaustive beliefs: no "
                             "collision from the first episode",
                    "measured": f"{vst['collisions']} collisions in {vst['episodes']} episodes",
                    "verdict": "holds" if ok else "fails"})
    if flat is not None:
        out.append({"claim": "flat Q-learning learning in the real (fatal) maze collides",
                    "measured": f"{flat['collisions']} collisions in {flat['episodes']} "
                                f"episodes ({flat['collision_rate']:.0%})",
                    "verdict": "holds" if flat["collisions"] > 0 else "fails"})
    hrl, fl = _find(agg, "classic", "hrl"), _find(agg, "classic", "flat")
    if hrl is not None and fl is not None:
        better = hrl["steps_last_10pct"] < fl["steps_last_10pct"]
        out.append({"claim": "classic maze: the hierarchy reaches the goal in fewer steps "
                             "than flat Q after the same episodes",
                    "measured": f"last 10% of episodes: {hrl['steps_last_10pct']:.0f} vs "
                                f"{fl['steps_last_10pct']:.0f} steps; success "
                                f"{hrl['success_rate']:.0%} vs {fl['success_rate']:.0%}",
                    "verdict": "holds" if better else "fails"})
    partial = [a for a in agg if a["agent"] == "vst" and a["mode"] == "fatal"
               and not a["variant"].startswith("exhaustive/exact/")]
    if vst is not None and partial:
        worse = [a for a in partial if a["collisions"] > vst["collisions"]
                 or a["steps_last_10pct"] > vst["steps_last_10pct"]
                 or a["success_rate"] < vst["success_rate"]]
        out.append({"claim": "VST's efficacy depends on the belief set's exhaustiveness and "
                             "on the projected model's uncertainty",
                    "measured": "; ".join(
                        f"{a['variant']}: {a['collisions']} collisions, success "
                        f"{a['success_rate']:.0%}, {a['steps_last_10pct']:.0f} steps"
                        for a in partial),
                    "verdict": (f"holds ({len(worse)} of {len(partial)} variants worse than "
                                f"exhaustive/exact)") if worse else "not seen in this run"})
    return out


def _report(cfg: MazeVSTConfig, rows: list[dict[str, Any]]) -> str:
    agg = _group(rows)
    cmd = command_line("maze-vst", cfg)
    return "\n".join([
        "# maze-vst", "", f"Command: `{cmd}`", "",
        "Every setting as resolved for this run: `config.json`. Layout "
        f"`{cfg.layout}`; classic mode slips with p = {cfg.p_slip}, fatal mode with p = "
        f"{cfg.fatal_p_slip}. `steps_*` are episode lengths (the limit is {cfg.max_steps}); "
        "`table_values` counts the learner's Q values; `vst_train_s` is VST's offline "
        "training time (`–`: the learner has no VST).", "",
        "## Totals per mode, learner and VST variant", "",
        markdown_table(agg, list(agg[0])),
        "## Claims and measurements", "",
        markdown_table(claims(agg), ["claim", "measured", "verdict"]),
        "## Per job", "", markdown_table(rows, COLUMNS),
        "Plots: `learning_curve.png` (episode length and cumulative collisions, moving "
        "average over a tenth of the episodes), `maze_route.png` (the mapped maze, the last "
        "episode's path and the learned high-level route).", "",
    ])
