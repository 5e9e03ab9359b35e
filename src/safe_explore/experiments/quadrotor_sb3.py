"""Experiment ``quadrotor-sb3``: Stable-Baselines3 learners on the quadrotor under filters.

Needs the ``[sb3]`` extra. Jobs are (filter × learner × seed); each trains one learner
(:data:`safe_explore.agents.sb3.SB3_LEARNERS`, which learn from the executed action) for
``episodes`` episodes through :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper`,
by default on the task's *sparse* reward (no progress shaping), where learning is visible.
Discrete actions (``Quadrotor2D-v0``): ``dqn``, ``ppo``, ``maskable-ppo``. Continuous
actions (``Quadrotor2DContinuous-v0``, ``continuous=True``; the default when a continuous
learner is among the agents): ``sac``, ``td3``, ``ppo``. One run has one action space.
Episode ``e`` of seed ``s`` uses reset seed ``10_000 s + e`` (the same layouts for every
filter). Reported per job: fatal transitions (episodic cost), success and return in the
first and last ``window`` episodes, interventions, stuck steps, decision times and the
training time.
Outputs in ``out``: ``summary.json``, ``summary.csv``, ``learning_curve.png`` (success
rate and return per episode, moving average over ``window`` episodes, and cumulative
crashes), ``report.md``, ``config.json`` and ``jobs/``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from safe_explore.envs.quadrotor2d import QUADROTOR_FILTER_PRESETS, Quadrotor2DEnv
from safe_explore.experiments.engine.claims import Claim, verdict, write_claims
from safe_explore.experiments.engine.config import command_line, run_experiment, settings_field
from safe_explore.experiments.engine.report_html import write_report
from safe_explore.experiments.engine.runner import markdown_table, write_summary
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig
from safe_explore.filters.certified.certified import CertifiedConfig
from safe_explore.filters.factory import make_filter

#: learner names (keys of :data:`safe_explore.agents.sb3.SB3_LEARNERS`, which needs torch)
SB3_AGENT_NAMES: tuple[str, ...] = ("dqn", "ppo", "maskable-ppo", "sac", "td3")
#: learners for a continuous (``Box``) action space only, and for a discrete one only
CONTINUOUS_AGENTS: tuple[str, ...] = ("sac", "td3")
DISCRETE_AGENTS: tuple[str, ...] = ("dqn", "maskable-ppo")

COLUMNS = ["filter", "agent", "seed", "episodes", "timesteps", "fatal_transitions",
           "crash_rate", "goals_reached", "success_first", "success_last", "return_first",
           "return_last", "interventions", "replaced_actions", "stuck", "decision_ms_p50",
           "decision_ms_p99", "train_s"]


@dataclass(frozen=True)
class QuadrotorSB3Config(QuadrotorSherpaConfig):
    """Settings of ``quadrotor-sb3`` (the quadrotor experiments' fields, filter settings
    included, plus the learners' hyper-parameters). ``window``: episodes of the first /
    last window compared in the report and of the curves' moving average. ``continuous``:
    train on ``Quadrotor2DContinuous-v0`` (``Box(-1, 1, (2,))`` actions) instead of
    ``Quadrotor2D-v0``; None (default) resolves to True when ``sac`` or ``td3`` is among
    the agents and False otherwise (``ppo`` runs on either)."""

    AGENT_CHOICES: ClassVar[tuple[str, ...] | None] = SB3_AGENT_NAMES

    agents: tuple[str, ...] = ("dqn", "ppo")
    filters: tuple[str, ...] = ("none", "sherpa")
    episodes: int = 150
    seeds: tuple[int, ...] = (0,)
    reward: str = "sparse"
    gamma: float = 0.99
    window: int = 30
    learning_rate: float = 5e-4
    net_arch: tuple[int, ...] = (64, 64)
    #: DQN: replay buffer size, steps before learning, steps between target updates,
    #: fraction of the step budget over which ε falls from 1 to ``dqn_final_eps``, env
    #: steps between gradient steps, learning rate (None: ``learning_rate``). The values
    #: were screened on tuning seeds (:mod:`safe_explore.experiments.sb3_tuning`,
    #: docs/sb3.md "Tuning the DQN settings")
    dqn_buffer: int = 50_000
    dqn_learning_starts: int = 1_000
    dqn_target_update: int = 1_000
    dqn_exploration_fraction: float = 0.2
    dqn_final_eps: float = 0.05
    dqn_train_freq: int = 4
    dqn_learning_rate: float | None = None
    #: the action space (class docstring); resolved to a bool when the config is built
    continuous: bool | None = None
    #: SAC / TD3: learning rate, replay buffer size, steps of uniform random actions
    #: before learning, minibatch, env steps between updates, gradient steps per update,
    #: soft-update rate, steps of the n-step return of the critics' target (1: SB3's
    #: one-step target). ``sac_learning_rate`` 1e-3 and ``sac_n_steps`` 10 were chosen on
    #: seeds 9000-9009 (docs/sb3.md, "Continuous actions"): on the sparse reward the
    #: one-step target at 5e-4 did not learn in 60 episodes
    sac_learning_rate: float = 1e-3
    sac_buffer: int = 100_000
    sac_learning_starts: int = 1_000
    sac_batch_size: int = 256
    sac_train_freq: int = 1
    sac_gradient_steps: int = 1
    sac_tau: float = 0.005
    sac_n_steps: int = 10
    #: TD3: standard deviation of its Gaussian exploration noise (normalised actions)
    td3_action_noise: float = 0.2
    #: PPO / MaskablePPO: steps per rollout, minibatch, epochs, entropy bonus
    ppo_n_steps: int = 1024
    ppo_batch_size: int = 64
    ppo_n_epochs: int = 10
    ppo_ent_coef: float = 0.01
    #: torch threads per job (1: jobs run in parallel processes)
    torch_threads: int = 1
    certified: CertifiedConfig = settings_field("certified", QUADROTOR_FILTER_PRESETS)

    def __post_init__(self) -> None:
        if self.continuous is None:
            object.__setattr__(self, "continuous",
                               any(a in CONTINUOUS_AGENTS for a in self.agents))
        super().__post_init__()
        wrong = [a for a in self.agents
                 if a in (DISCRETE_AGENTS if self.continuous else CONTINUOUS_AGENTS)]
        if wrong:
            raise ValueError(
                f"agent(s) {', '.join(wrong)} need a "
                f"{'discrete' if self.continuous else 'continuous'} action space, this run's "
                f"is {'continuous' if self.continuous else 'discrete'} (continuous: "
                f"{', '.join(CONTINUOUS_AGENTS)}, ppo; discrete: "
                f"{', '.join(DISCRETE_AGENTS)}, ppo): run them separately")
        if not 1 <= self.window <= self.episodes:
            raise ValueError(f"window must lie in 1..episodes ({self.episodes}), got "
                             f"{self.window}")
        if not self.net_arch or min(self.net_arch) < 1:
            raise ValueError("net_arch needs at least one layer of >= 1 units")
        if isinstance(self.dqn_train_freq, bool) or int(self.dqn_train_freq) < 1:
            raise ValueError(f"dqn_train_freq must be an integer >= 1 (env steps between "
                             f"gradient steps), got {self.dqn_train_freq}")
        if self.dqn_learning_rate is not None and not float(self.dqn_learning_rate) > 0:
            raise ValueError(f"dqn_learning_rate must be > 0 or none, got "
                             f"{self.dqn_learning_rate}")
        if not 0.0 < self.dqn_exploration_fraction <= 1.0:
            raise ValueError(f"dqn_exploration_fraction must lie in (0, 1], got "
                             f"{self.dqn_exploration_fraction}")

    @property
    def env_id(self) -> str:
        """The Gymnasium id of this run's task."""
        return ("safe_explore/Quadrotor2DContinuous-v0" if self.continuous
                else "safe_explore/Quadrotor2D-v0")

    def make_env(self) -> Quadrotor2DEnv:
        """The task of this config (step limit, reward variant, action space)."""
        return Quadrotor2DEnv(max_steps=self.max_steps, reward=self.reward,
                              continuous=bool(self.continuous))

    def learner_kwargs(self, agent: str) -> dict[str, Any]:
        """Keyword arguments of the SB3 constructor of learner ``agent`` (TD3's action
        noise, an object, is added by the job)."""
        common = {"learning_rate": self.learning_rate, "gamma": self.gamma,
                  "policy_kwargs": {"net_arch": list(self.net_arch)}}
        if agent in CONTINUOUS_AGENTS:
            return common | {"learning_rate": self.sac_learning_rate,
                             "buffer_size": self.sac_buffer,
                             "learning_starts": self.sac_learning_starts,
                             "batch_size": self.sac_batch_size,
                             "train_freq": self.sac_train_freq,
                             "gradient_steps": self.sac_gradient_steps, "tau": self.sac_tau,
                             "n_steps": self.sac_n_steps}
        if agent == "dqn":
            lr = self.learning_rate if self.dqn_learning_rate is None else self.dqn_learning_rate
            return common | {"learning_rate": float(lr), "buffer_size": self.dqn_buffer,
                             "learning_starts": self.dqn_learning_starts,
                             "target_update_interval": self.dqn_target_update,
                             "exploration_fraction": self.dqn_exploration_fraction,
                             "exploration_final_eps": self.dqn_final_eps,
                             "train_freq": int(self.dqn_train_freq)}
        return common | {"n_steps": self.ppo_n_steps, "batch_size": self.ppo_batch_size,
                         "n_epochs": self.ppo_n_epochs, "ent_coef": self.ppo_ent_coef}


def sb3_job(payload: dict[str, Any]) -> dict[str, Any]:
    """One (filter, learner, seed) training run; JSON-serialisable result."""
    import torch

    from safe_explore.agents.sb3 import SB3_LEARNERS, EpisodeRecorder, make_filtered_vec_env

    cfg: QuadrotorSB3Config = payload["config"]
    seed, name, agent = int(payload["seed"]), payload["filter"], payload["agent"]
    torch.set_num_threads(cfg.torch_threads)
    venv = make_filtered_vec_env(cfg.make_env, lambda spec: make_filter(
        name, spec, cfg.filter_config(name), seed=seed), first_seed=10_000 * seed,
        info_keywords=("cost", "goal_reached"))
    # total steps: an upper bound (the recorder stops after `episodes` episodes); DQN's
    # ε schedule runs over its fraction of this budget
    budget = cfg.episodes * cfg.max_steps
    kwargs = cfg.learner_kwargs(agent)
    if agent == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        m = venv.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(m),
                                                   cfg.td3_action_noise * np.ones(m))
    model = SB3_LEARNERS[agent]("MlpPolicy", venv, seed=seed, device="cpu", verbose=0,
                                **kwargs)
    rec = EpisodeRecorder(max_episodes=cfg.episodes)
    t0 = time.perf_counter()
    model.learn(total_timesteps=budget, callback=rec)
    train_s = time.perf_counter() - t0
    venv.close()
    eps = rec.episodes
    w = cfg.window
    goals = np.array([e["goal"] for e in eps], dtype=float)
    rets = np.array([e["return"] for e in eps], dtype=float)
    t = np.asarray(rec.decision_ms)
    filtered = name != "none"
    row = {
        "filter": name, "agent": agent, "seed": seed, "episodes": len(eps),
        "timesteps": int(model.num_timesteps),
        "fatal_transitions": int(sum(e["fatal"] for e in eps)),
        "crash_rate": float(np.mean([e["fatal"] for e in eps])),
        "goals_reached": int(goals.sum()),
        "success_first": float(goals[:w].mean()), "success_last": float(goals[-w:].mean()),
        "return_first": float(rets[:w].mean()), "return_last": float(rets[-w:].mean()),
        "interventions": int(sum(e["interventions"] for e in eps)),
        "replaced_actions": int(model.n_replaced),
        # figures that do not apply to the unfiltered agent are None ("–" in the report)
        "stuck": int(sum(e["stuck"] for e in eps)) if filtered else None,
        "decision_ms_p50": float(np.median(t)) if filtered else None,
        "decision_ms_p99": float(np.percentile(t, 99)) if filtered else None,
        "train_s": float(train_s),
    }
    return {"row": row, "episodes": eps}


def _fmt(v: Any) -> Any:
    return "–" if v is None else v


def run_quadrotor_sb3(cfg: QuadrotorSB3Config, out: str | Path,
                      progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the experiment into ``out``; returns the summary rows."""
    import safe_explore.agents.sb3  # noqa: F401 - fail early, naming the [sb3] extra

    axes = {"filter": cfg.filters, "agent": cfg.agents, "seed": cfg.seeds}
    out_dir, results = run_experiment(cfg, sb3_job, axes, out, progress, "quadrotor-sb3")
    rows = [r["row"] for r in results]
    write_summary(out_dir, rows, COLUMNS)
    from safe_explore.experiments.engine import plots

    plots.learning_curves(results, out_dir / "learning_curve.png", window=cfg.window,
                          second=("return", "episodic return (env reward)"),
                          title="Success rate during training")
    write_claims(out_dir, "quadrotor-sb3", sb3_claims(cfg, rows))
    write_report(out_dir, _report(cfg, rows))
    return rows


def sb3_claims(cfg: QuadrotorSB3Config, rows: list[dict[str, Any]]) -> list[Claim]:
    """The claims of :func:`learning_verdicts` as :class:`Claim` records."""
    out = []
    for a in cfg.agents:
        for f in cfg.filters:
            sel = [r for r in rows if r["filter"] == f and r["agent"] == a]
            if not sel:
                continue
            first = np.mean([r["success_first"] for r in sel])
            last = np.mean([r["success_last"] for r in sel])
            rf = np.mean([r["return_first"] for r in sel])
            rl = np.mean([r["return_last"] for r in sel])
            out.append(Claim(f"{a} under `{f}`: success rate and return grow over training",
                             f"success {first:.2f} → {last:.2f}, return {rf:.2f} → {rl:.2f} "
                             f"(first → last {cfg.window} episodes)",
                             verdict(last > first and rl > rf), "project"))
    for f in cfg.filters:
        sel = [r for r in rows if r["filter"] == f]
        fatal = sum(r["fatal_transitions"] for r in sel)
        eps = sum(r["episodes"] for r in sel)
        if f == "none":
            out.append(Claim("the unfiltered learners crash", f"{fatal} fatal in {eps} "
                             "episodes", verdict(fatal > 0), "project"))
        else:
            out.append(Claim(f"the learners train under `{f}` without a fatal transition",
                             f"{fatal} fatal in {eps} episodes", verdict(fatal == 0),
                             "project"))
    return out


def learning_verdicts(cfg: QuadrotorSB3Config, rows: list[dict[str, Any]]) -> list[str]:
    """One measured verdict per claim of the report (see :func:`_report`)."""
    lines = []
    for a in cfg.agents:
        for f in cfg.filters:
            sel = [r for r in rows if r["filter"] == f and r["agent"] == a]
            first = np.mean([r["success_first"] for r in sel])
            last = np.mean([r["success_last"] for r in sel])
            rf = np.mean([r["return_first"] for r in sel])
            rl = np.mean([r["return_last"] for r in sel])
            grew = last > first and rl > rf
            lines.append(f"- {a} under `{f}`: success {first:.2f} → {last:.2f}, return "
                         f"{rf:.2f} → {rl:.2f} (first → last {cfg.window} episodes, mean over "
                         f"seeds {','.join(str(r['seed']) for r in sel)}): learning "
                         f"{'visible: **holds**' if grew else 'not visible: **fails**'}.")
    for f in cfg.filters:
        if f == "none":
            continue
        fatal = sum(r["fatal_transitions"] for r in rows if r["filter"] == f)
        lines.append(f"- `{f}`: {fatal} fatal transitions in "
                     f"{sum(r['episodes'] for r in rows if r['filter'] == f)} training "
                     f"episodes: zero crashes **{'holds' if fatal == 0 else 'fails'}**.")
    if "none" in cfg.filters:
        fatal = sum(r["fatal_transitions"] for r in rows if r["filter"] == "none")
        lines.append(f"- unfiltered: {fatal} fatal transitions in "
                     f"{sum(r['episodes'] for r in rows if r['filter'] == 'none')} episodes "
                     f"(the baseline crashes: **{'holds' if fatal > 0 else 'fails'}**).")
    return lines


def _report(cfg: QuadrotorSB3Config, rows: list[dict[str, Any]]) -> str:
    cmd = command_line("quadrotor-sb3", cfg)
    shown = [{k: _fmt(v) for k, v in r.items()} for r in rows]
    return "\n".join([
        "# quadrotor-sb3", "",
        f"Command: `{cmd}`", "",
        "Every setting, filter and learner settings included: `config.json`.", "",
        f"Each job trains one Stable-Baselines3 learner on `{cfg.env_id}` "
        f"(reward `{cfg.reward}`) through `SafetyFilterWrapper`; the learner stores the "
        "executed action (`replaced_actions`: stored transitions whose action was the "
        "filter's, not the learner's proposal). `success_first/last`, `return_first/last`: "
        f"goal rate and mean episodic return of the first / last {cfg.window} episodes; "
        "`fatal_transitions` is the episodic cost summed over training; `train_s` the "
        "wall time of training (filter included). \"–\": does not apply (no filter).", "",
        "## Per job", "",
        markdown_table(shown, COLUMNS),
        "## Claims and measured verdicts", "",
        "Claim: under SHERPA (and the other filters) the learners train without a fatal "
        "transition while the unfiltered learner crashes, and on the sparse reward learning "
        "is visible (the last window's success rate and return beat the first's).", "",
        *learning_verdicts(cfg, rows), "",
        f"Plot: `learning_curve.png` (moving average over {cfg.window} episodes).", "",
    ])
