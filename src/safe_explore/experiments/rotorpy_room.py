"""Filtered episodes of ``safe_explore/RotorpyRoom-v0`` (docs/rotorpy.md).

:func:`run_rotorpy_episodes` flies episodes of the rotorpy Crazyflie room under a filter
with a random, sticky or adversarial agent (discrete or continuous) and counts fatal
episodes, ``stuck`` steps, interventions, monitor violations and the steps flown.
Needs the ``[rotorpy]`` extra. With ``record=True`` it also returns each episode's layout,
observations, proposals and the filter's executed actions and modes;
:func:`replay_rotorpy_episodes` replays such records through a filter without rotorpy
(:class:`RotorpyReplayEnv`: the recorded observations, the sensor rebuilt from the
layout), so decisions can be compared bit for bit and timed where rotorpy is missing.

Experiment ``rotorpy-room`` (:class:`RotorpyRoomSACConfig`, :func:`run_rotorpy_sac`;
needs the ``[rotorpy]`` and ``[sb3]`` extras): Stable-Baselines3 SAC learning on
``safe_explore/RotorpyRoomContinuous-v0`` through
:class:`~safe_explore.filters.wrapper.SafetyFilterWrapper` (the replay buffer holds the
executed setpoints: :class:`~safe_explore.agents.sb3.FilteredSAC`), under SHERPA (the
task's presets) and unfiltered in the same run, on the same reset seeds. Jobs are
(filter × agent × seed); episode ``e`` of seed ``s`` uses reset seed ``10_000 s + e``.
Reported per episode: fatal, goal, return, steps, ``stuck`` steps, interventions,
monitor violations, inner-step contacts; per job: the goal rate of the first and last
``window`` episodes. Outputs in ``out``: ``summary.json``, ``summary.csv``,
``episodes.csv``, ``learning_curve.png``, ``claims.json``, ``report.md``,
``config.json`` and ``jobs/`` (each written atomically; a rerun resumes).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.agents.continuous import (
    ContinuousRandomAgent,
    ContinuousStickyAgent,
    continuous_adversarial_agent_for,
)
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import StickyRandomAgent, adversarial_agent_for
from safe_explore.boxes import Box
from safe_explore.envs.rotorpy_room import (
    INSTALL_HINT,
    ROTORPY_FILTER_PRESETS,
    RotorpyRoomEnv,
    RotorpyRoomParams,
    room_sensor,
    rotorpy_safety_spec,
)
from safe_explore.experiments.engine.claims import Claim, verdict, write_claims
from safe_explore.experiments.engine.config import (
    ExperimentConfig,
    command_line,
    run_experiment,
    settings_field,
)
from safe_explore.experiments.engine.report_html import write_report
from safe_explore.experiments.engine.runner import markdown_table, write_summary
from safe_explore.filters import SafetyFilterWrapper, make_filter
from safe_explore.filters.certified.certified_hold_points import HoldPointConfig
from safe_explore.filters.sherpa.optisherpa import OptiSherpaConfig
from safe_explore.filters.sherpa.sherpa import SherpaConfig
from safe_explore.io import atomic_write_csv
from safe_explore.spec import INFO_READING, SafetySpec

__all__ = ["AGENTS", "SAC_COLUMNS", "SAC_EPISODE_COLUMNS", "RotorpyReplayEnv",
           "RotorpyRoomSACConfig", "make_agent", "replay_rotorpy_episodes",
           "rotorpy_sac_claims", "rotorpy_sac_job", "run_rotorpy_episodes", "run_rotorpy_sac"]

#: the agents :func:`run_rotorpy_episodes` takes
AGENTS = ("random", "sticky", "adversarial")


def make_agent(kind: str, env: RotorpyRoomEnv, seed: int) -> Any:
    """The ``kind`` agent (:data:`AGENTS`) for ``env``'s action space, seeded with
    ``seed`` (the adversaries aim at :meth:`RotorpyRoomEnv.nearest_hazard` through
    :meth:`RotorpyRoomEnv.nominal_next_positions`)."""
    if kind not in AGENTS:
        raise ValueError(f"agent must be one of {AGENTS}, got {kind!r}")
    if env.continuous:
        spec_box = env.safety_spec().input_box
        assert spec_box is not None
        if kind == "random":
            return ContinuousRandomAgent(spec_box, seed=seed)
        if kind == "sticky":
            return ContinuousStickyAgent(spec_box, seed=seed)
        return continuous_adversarial_agent_for(env)
    n = int(env.action_space.n)  # type: ignore[attr-defined]
    if kind == "random":
        return RandomAgent(n, seed=seed)
    if kind == "sticky":
        return StickyRandomAgent(n, seed=seed)
    return adversarial_agent_for(env, seed=seed)


def run_rotorpy_episodes(filter_name: str, agent: str, seeds: Iterable[int], *,
                         max_steps: int = 100, continuous: bool = False,
                         env: RotorpyRoomEnv | None = None, filter_seed: int = 0,
                         settings: Any = None, record: bool = False) -> dict[str, Any]:
    """Episodes (one per reset seed) under ``filter_name`` with ``agent``.

    Returns counts: ``episodes``, ``fatal`` (episodes that ended in the fatal set),
    ``contact_between`` (episodes with an inner-step contact), ``goals``, ``stuck``
    (steps), ``interventions`` (steps not approved), ``steps``, ``violations`` (monitor
    model violations), ``decision_ms`` (per-step filter times, list) and ``wall_s``.
    The agent of episode ``k`` is seeded with its reset seed; the filter with
    ``filter_seed``. ``env``: an env to reuse (its ``max_steps`` is set). ``record``:
    also ``records``, one dict per episode (``seed``, ``continuous``, ``obstacles_lo`` /
    ``obstacles_hi`` ``(k, 3)``, ``observations`` ``(T + 1, 9)``, ``proposals`` ``(T,)``
    rankings or ``(T, 3)`` setpoints, ``executed``, ``modes``, ``fatal``, ``goal``,
    ``contact``: lists, JSON-ready) for :func:`replay_rotorpy_episodes`.
    """
    base = env or RotorpyRoomEnv(max_steps=max_steps, continuous=continuous)
    base.max_steps = int(max_steps)
    f = make_filter(filter_name, base.safety_spec(), settings, seed=filter_seed)
    wrapped = SafetyFilterWrapper(base, f)
    out: dict[str, Any] = dict.fromkeys(("episodes", "fatal", "contact_between", "goals",
                                         "stuck", "interventions", "steps", "violations"), 0)
    times: list[float] = []
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for seed in seeds:
        act = make_agent(agent, base, int(seed))
        obs, _ = wrapped.reset(seed=int(seed))
        rec: dict[str, Any] = {
            "seed": int(seed), "continuous": base.continuous,
            "obstacles_lo": base.obstacles.lo.tolist(),
            "obstacles_hi": base.obstacles.hi.tolist(),
            "observations": [np.asarray(obs, dtype=np.float64).tolist()], "proposals": [],
            "executed": [], "modes": []}
        out["episodes"] += 1
        contact = False
        done = False
        while not done:
            proposal = act.act(obs) if base.continuous else act.rank_actions(obs)
            obs, _, term, trunc, info = wrapped.step(proposal)
            s = info["safety"]
            if record:
                rec["proposals"].append(np.asarray(proposal).tolist())
                rec["executed"].append(s["executed"])
                rec["modes"].append(s["mode"])
                rec["observations"].append(np.asarray(obs, dtype=np.float64).tolist())
            times.append(float(s.get("decision_ms", np.nan)))
            out["steps"] += 1
            out["stuck"] += s["mode"] == "stuck"
            out["interventions"] += s["mode"] != "approved"
            out["violations"] += info.get("model_violation") is not None
            contact |= bool(info["contact_between"])
            done = term or trunc
        out["fatal"] += bool(info["fatal"])
        out["goals"] += bool(info["goal_reached"])
        out["contact_between"] += contact
        rec.update(fatal=bool(info["fatal"]), goal=bool(info["goal_reached"]),
                   contact=contact)
        records.append(rec)
        if hasattr(act, "end_episode"):
            act.end_episode()
    out["wall_s"] = time.perf_counter() - t0
    out["decision_ms"] = times
    if record:
        out["records"] = records
    return out


class RotorpyReplayEnv(gym.Env):
    """One recorded episode of the room replayed, whatever the action (no rotorpy).

    Args:
        record: a record of :func:`run_rotorpy_episodes` (``record=True``).
        params: the task's constants the record was flown with (default
            :class:`RotorpyRoomParams`).

    ``reset`` returns the recorded first observation, step ``t`` the recorded
    observation ``t + 1`` (reward 0), with the reading of :func:`room_sensor` on the
    recorded layout and the recorded end flags. Only a filter that executes the recorded
    actions sees the episode it would have flown (:func:`replay_rotorpy_episodes` checks).
    """

    metadata = {"render_modes": []}

    def __init__(self, record: dict[str, Any], params: RotorpyRoomParams | None = None
                 ) -> None:
        self.params = params or RotorpyRoomParams()
        try:
            self.observations = np.asarray(record["observations"], dtype=np.float64)
            self.continuous = bool(record["continuous"])
            lo = np.asarray(record["obstacles_lo"], dtype=np.float64).reshape(-1, 3)
            hi = np.asarray(record["obstacles_hi"], dtype=np.float64).reshape(-1, 3)
            self.fatal, self.goal = bool(record["fatal"]), bool(record["goal"])
        except KeyError as exc:
            raise ValueError(f"not a rotorpy episode record: missing {exc}") from exc
        if self.observations.ndim != 2 or self.observations.shape[1] != 9 or \
                len(self.observations) < 2:
            raise ValueError(f"a record needs observations of shape (T + 1, 9) with T >= 1, "
                             f"got {self.observations.shape}")
        self.obstacles = Box(lo, hi)
        self.sensor = room_sensor(self.params, self.obstacles)
        self.action_space: spaces.Space[Any] = (
            spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32) if self.continuous
            else spaces.Discrete(len(self.params.actions)))
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(9,), dtype=np.float64)
        self._t = 0

    def safety_spec(self) -> SafetySpec:
        """:func:`rotorpy_safety_spec` for the record's action kind."""
        return rotorpy_safety_spec(self.params, self.continuous)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        obs = self.observations[0]
        return obs.copy(), {INFO_READING: self.sensor.read(obs)}

    def step(self, action):
        if self._t >= len(self.observations) - 1:
            raise RuntimeError("the recorded episode has ended: call reset()")
        self._t += 1
        obs = self.observations[self._t]
        last = self._t == len(self.observations) - 1
        fatal = last and self.fatal
        goal = last and self.goal
        info = {"fatal": fatal, "goal_reached": goal, "contact_between": False,
                INFO_READING: self.sensor.read(obs)}
        return obs.copy(), 0.0, fatal or goal, last and not (fatal or goal), info


def replay_rotorpy_episodes(filter_name: str, records: Sequence[dict[str, Any]], *,
                            filter_seed: int = 0, settings: Any = None,
                            params: RotorpyRoomParams | None = None) -> dict[str, Any]:
    """Replay recorded episodes (:class:`RotorpyReplayEnv`) through a fresh
    ``filter_name`` filter per record (seeded with ``filter_seed``, the monitor on, as in
    :func:`run_rotorpy_episodes`) with the recorded proposals.

    Returns ``executed`` and ``modes`` (per episode, lists), ``decision_ms`` (wall, the
    filter's own) and ``decision_cpu_ms`` (``time.thread_time_ns`` around ``decide``),
    lists over all steps, and ``identical``: whether every executed action and mode
    equals the record's (floats compared exactly, bit for bit)."""
    out: dict[str, Any] = {"executed": [], "modes": [], "decision_ms": [],
                           "decision_cpu_ms": [], "identical": True}
    for rec in records:
        env = RotorpyReplayEnv(rec, params)
        f = make_filter(filter_name, env.safety_spec(), settings, seed=filter_seed)
        decide = f.decide
        cpu: list[float] = []

        def timed(state: Any, proposal: Any, decide: Any = decide, cpu: list = cpu) -> Any:
            t = time.thread_time_ns()
            res = decide(state, proposal)
            cpu.append((time.thread_time_ns() - t) / 1e6)
            return res

        f.decide = timed  # type: ignore[method-assign]
        wrapped = SafetyFilterWrapper(env, f)
        wrapped.reset(seed=int(rec.get("seed", 0)))
        executed, modes = [], []
        for proposal in rec["proposals"]:
            prop = np.asarray(proposal, dtype=np.float64) if env.continuous else \
                np.asarray(proposal, dtype=np.int64)
            _, _, _, _, info = wrapped.step(prop)
            s = info["safety"]
            executed.append(s["executed"])
            modes.append(s["mode"])
            out["decision_ms"].append(float(s["decision_ms"]))
        out["decision_cpu_ms"].extend(cpu)
        out["executed"].append(executed)
        out["modes"].append(modes)
        out["identical"] &= executed == list(rec["executed"]) and modes == list(rec["modes"])
    return out


# --- experiment rotorpy-room: SAC learning under SHERPA and unfiltered ------------------------
#: summary columns of ``rotorpy-room`` (one row per job)
SAC_COLUMNS = ["filter", "agent", "seed", "episodes", "timesteps", "fatal_episodes",
               "goals", "goal_first", "goal_last", "return_first", "return_last", "stuck",
               "interventions", "replaced_actions", "violations", "contact_episodes",
               "decision_ms_p50", "decision_ms_p99", "train_s"]
#: ``episodes.csv`` columns (one row per episode of every job)
SAC_EPISODE_COLUMNS = ["filter", "agent", "seed", "episode", "reset_seed", "fatal", "goal",
                       "return", "steps", "stuck", "interventions", "backup", "violations",
                       "contact_between", "timesteps"]


@dataclass(frozen=True)
class RotorpyRoomSACConfig(ExperimentConfig):
    """Settings of ``rotorpy-room``: SAC on ``RotorpyRoomContinuous-v0`` (``Box(-1, 1,
    (3,))`` normalised velocity setpoints, 0.5 s each) under the listed filters.

    ``episodes`` per job (the learner stops after that many), each at most ``max_steps``
    control periods; ``window``: episodes of the first / last window compared in the report
    (goal rate, return). ``sac_*``: Stable-Baselines3 SAC's learning rate, replay buffer
    size, env steps of uniform random setpoints before learning (``learning_starts``),
    minibatch, env steps between updates (``train_freq``), gradient steps per update,
    soft-update rate and n-step return; ``net_arch``: hidden layers of actor and critics.
    ``learning_starts``, ``train_freq`` and ``episodes`` were compared on tuning seeds
    9000-9002 (docs/rotorpy.md, "SAC in the room"). ``sherpa`` / ``optisherpa`` /
    ``certified_hold_points``: the filters' settings, default the task's presets
    (:data:`ROTORPY_FILTER_PRESETS`; none for ``certified-hold-points``: its defaults).
    """

    FILTER_NAMES: ClassVar[tuple[str, ...]] = ("none", "sherpa", "optisherpa",
                                               "certified-hold-points")
    AGENT_CHOICES: ClassVar[tuple[str, ...] | None] = ("sac",)

    agents: tuple[str, ...] = ("sac",)
    filters: tuple[str, ...] = ("none", "sherpa")
    episodes: int = 20
    seeds: tuple[int, ...] = (0,)
    max_steps: int = 60
    gamma: float = 0.99
    window: int = 5
    net_arch: tuple[int, ...] = (64, 64)
    sac_learning_rate: float = 1e-3
    sac_buffer: int = 50_000
    sac_learning_starts: int = 200
    sac_batch_size: int = 128
    sac_train_freq: int = 1
    sac_gradient_steps: int = 1
    sac_tau: float = 0.005
    sac_n_steps: int = 1
    #: torch threads per job (1: jobs run in parallel processes)
    torch_threads: int = 1
    sherpa: SherpaConfig = settings_field("sherpa", ROTORPY_FILTER_PRESETS)
    optisherpa: OptiSherpaConfig = settings_field("optisherpa", ROTORPY_FILTER_PRESETS)
    certified_hold_points: HoldPointConfig = settings_field("certified-hold-points",
                                                            ROTORPY_FILTER_PRESETS)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= self.window <= self.episodes:
            raise ValueError(f"window must lie in 1..episodes ({self.episodes}), got "
                             f"{self.window}")
        if not self.net_arch or min(self.net_arch) < 1:
            raise ValueError("net_arch needs at least one layer of >= 1 units")
        for name in ("sac_buffer", "sac_batch_size", "sac_train_freq", "sac_gradient_steps",
                     "sac_n_steps", "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.sac_learning_starts, bool) or self.sac_learning_starts < 0:
            raise ValueError(f"sac_learning_starts must be an integer >= 0 (env steps of "
                             f"random setpoints), got {self.sac_learning_starts!r}")
        if not self.sac_learning_rate > 0:
            raise ValueError(f"sac_learning_rate must be > 0, got {self.sac_learning_rate}")
        if not 0.0 < self.sac_tau <= 1.0:
            raise ValueError(f"sac_tau must lie in (0, 1], got {self.sac_tau}")

    def task_spec(self) -> SafetySpec:
        """The continuous room's spec (the stored model; no rotorpy needed), against which
        the filter settings are checked before any job starts."""
        return rotorpy_safety_spec(None, continuous=True)

    def make_env(self) -> RotorpyRoomEnv:
        """The continuous room with this config's step limit (needs rotorpy)."""
        return RotorpyRoomEnv(max_steps=self.max_steps, continuous=True)

    def learner_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the SAC constructor."""
        return {"learning_rate": self.sac_learning_rate, "gamma": self.gamma,
                "buffer_size": self.sac_buffer, "learning_starts": self.sac_learning_starts,
                "batch_size": self.sac_batch_size, "train_freq": self.sac_train_freq,
                "gradient_steps": self.sac_gradient_steps, "tau": self.sac_tau,
                "n_steps": self.sac_n_steps,
                "policy_kwargs": {"net_arch": list(self.net_arch)}}


def _room_recorder(max_episodes: int, first_seed: int) -> Any:
    """An :class:`~safe_explore.agents.sb3.EpisodeRecorder` that also counts each episode's
    monitor violations and inner-step contacts and notes its reset seed."""
    from safe_explore.agents.sb3 import EpisodeRecorder

    class RoomRecorder(EpisodeRecorder):
        def __init__(self) -> None:
            super().__init__(max_episodes=max_episodes)
            self._violations, self._contact = 0, False

        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            self._violations += info.get("model_violation") is not None
            self._contact |= bool(info.get("contact_between", False))
            n = len(self.episodes)
            go_on = super()._on_step()
            if len(self.episodes) > n:
                self.episodes[-1].update(violations=int(self._violations),
                                         contact_between=int(self._contact),
                                         reset_seed=first_seed + n)
                self._violations, self._contact = 0, False
            return go_on

    return RoomRecorder()


def _window_mean(values: np.ndarray, w: int, last: bool) -> float:
    part = values[-w:] if last else values[:w]
    return float(part.mean()) if len(part) else float("nan")


def rotorpy_sac_job(payload: dict[str, Any]) -> dict[str, Any]:
    """One (filter, agent, seed) training run of SAC in the room; a JSON-ready dict with
    the job's ``row`` and its ``episodes`` (one dict each: ``fatal``, ``goal`` (0/1),
    ``return``, ``steps``, ``stuck``, ``interventions``, ``backup``, ``violations``,
    ``contact_between``, ``reset_seed``, ``timesteps``)."""
    import torch

    from safe_explore.agents.sb3 import SB3_LEARNERS, make_filtered_vec_env

    cfg: RotorpyRoomSACConfig = payload["config"]
    seed, name, agent = int(payload["seed"]), payload["filter"], payload["agent"]
    torch.set_num_threads(cfg.torch_threads)
    first_seed = 10_000 * seed
    venv = make_filtered_vec_env(cfg.make_env, lambda spec: make_filter(
        name, spec, cfg.filter_config(name), seed=seed), first_seed=first_seed,
        info_keywords=("cost", "goal_reached"))
    model = SB3_LEARNERS[agent]("MlpPolicy", venv, seed=seed, device="cpu", verbose=0,
                                **cfg.learner_kwargs())
    rec = _room_recorder(cfg.episodes, first_seed)
    t0 = time.perf_counter()
    # an upper bound on the steps: the recorder stops the run after `episodes` episodes
    model.learn(total_timesteps=cfg.episodes * cfg.max_steps, callback=rec)
    train_s = time.perf_counter() - t0
    venv.close()
    eps = rec.episodes
    w = cfg.window
    goals = np.array([e["goal"] for e in eps], dtype=float)
    rets = np.array([e["return"] for e in eps], dtype=float)
    t = np.asarray(rec.decision_ms, dtype=float)
    filtered = name != "none"
    row = {
        "filter": name, "agent": agent, "seed": seed, "episodes": len(eps),
        "timesteps": int(model.num_timesteps),
        "fatal_episodes": int(sum(e["fatal"] for e in eps)), "goals": int(goals.sum()),
        "goal_first": _window_mean(goals, w, False), "goal_last": _window_mean(goals, w, True),
        "return_first": _window_mean(rets, w, False),
        "return_last": _window_mean(rets, w, True),
        # figures that do not apply to the unfiltered agent are None ("–" in the report)
        "stuck": int(sum(e["stuck"] for e in eps)) if filtered else None,
        "interventions": int(sum(e["interventions"] for e in eps)),
        "replaced_actions": int(model.n_replaced),
        "violations": int(sum(e["violations"] for e in eps)),
        "contact_episodes": int(sum(e["contact_between"] for e in eps)),
        "decision_ms_p50": float(np.median(t)) if filtered and len(t) else None,
        "decision_ms_p99": float(np.percentile(t, 99)) if filtered and len(t) else None,
        "train_s": float(train_s),
    }
    return {"row": row, "episodes": eps}


def run_rotorpy_sac(cfg: RotorpyRoomSACConfig, out: str | Path,
                    progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) ``rotorpy-room`` into ``out`` (a progress bar over the jobs when
    ``progress``); returns the summary rows (one per job, :data:`SAC_COLUMNS`)."""
    import safe_explore.agents.sb3  # noqa: F401 - fail early, naming the [sb3] extra

    try:  # fail early, naming the [rotorpy] extra
        import rotorpy  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"rotorpy-room needs rotorpy: {INSTALL_HINT}") from exc
    axes = {"filter": cfg.filters, "agent": cfg.agents, "seed": cfg.seeds}
    out_dir, results = run_experiment(cfg, rotorpy_sac_job, axes, out, progress,
                                      "rotorpy-room")
    rows = [r["row"] for r in results]
    write_summary(out_dir, rows, SAC_COLUMNS)
    per_episode = [{"filter": r["row"]["filter"], "agent": r["row"]["agent"],
                    "seed": r["row"]["seed"], "episode": k, **e}
                   for r in results for k, e in enumerate(r["episodes"])]
    atomic_write_csv(out_dir / "episodes.csv", per_episode, SAC_EPISODE_COLUMNS)
    from safe_explore.experiments.engine import plots

    plots.learning_curves(results, out_dir / "learning_curve.png", window=cfg.window,
                          second=("return", "episodic return (env reward)"),
                          title="SAC in the rotorpy room: goal rate during training")
    write_claims(out_dir, "rotorpy-room", rotorpy_sac_claims(cfg, rows))
    write_report(out_dir, _sac_report(cfg, rows))
    return rows


def rotorpy_sac_claims(cfg: RotorpyRoomSACConfig, rows: list[dict[str, Any]]) -> list[Claim]:
    """The run's claims: no fatal episode under each filter (and ``stuck`` counted), the
    unfiltered learner crashes, and whether the goal rate grew (first vs last window)."""
    out = []
    for f in cfg.filters:
        sel = [r for r in rows if r["filter"] == f]
        fatal = sum(r["fatal_episodes"] for r in sel)
        eps = sum(r["episodes"] for r in sel)
        if f == "none":
            out.append(Claim("unfiltered SAC crashes in the room",
                             f"{fatal} fatal in {eps} episodes", verdict(fatal > 0),
                             "project"))
        else:
            stuck = sum(r["stuck"] or 0 for r in sel)
            out.append(Claim(f"SAC learns under `{f}` without a fatal episode",
                             f"{fatal} fatal in {eps} episodes, {stuck} stuck steps",
                             verdict(fatal == 0), "project"))
        first = float(np.mean([r["goal_first"] for r in sel]))
        last = float(np.mean([r["goal_last"] for r in sel]))
        out.append(Claim(f"SAC under `{f}`: the goal rate grows over training",
                         f"goal rate {first:.2f} → {last:.2f} (first → last {cfg.window} "
                         f"episodes)", verdict(last > first), "project"))
    return out


def _sac_report(cfg: RotorpyRoomSACConfig, rows: list[dict[str, Any]]) -> str:
    cmd = command_line("rotorpy-room", cfg)
    shown = [{k: ("–" if v is None else v) for k, v in r.items()} for r in rows]
    claims = rotorpy_sac_claims(cfg, rows)
    return "\n".join([
        "# rotorpy-room", "",
        f"Command: `{cmd}`", "",
        "Every setting, the filters' included: `config.json`; every episode: "
        "`episodes.csv`.", "",
        "Each job trains Stable-Baselines3 SAC on `safe_explore/RotorpyRoomContinuous-v0` "
        f"(at most {cfg.max_steps} control periods of 0.5 s per episode) through "
        "`SafetyFilterWrapper`; the replay buffer holds the executed setpoints "
        "(`replaced_actions`: transitions whose stored action was the filter's). Episode "
        "`e` of seed `s` is reset with seed `10000 s + e`, the same layouts and winds for "
        f"every filter. `goal_first/last`, `return_first/last`: the first / last "
        f"{cfg.window} episodes; `violations`: monitor violations (identified-model "
        "escapes); `contact_episodes`: episodes with an inner (10 ms) step in the fatal "
        "set. \"–\": does not apply (no filter).", "",
        "## Per job", "",
        markdown_table(shown, SAC_COLUMNS),
        "## Claims and measured verdicts", "",
        *[f"- {c.claim}: {c.measured}: **{c.verdict}**" for c in claims], "",
        f"Plot: `learning_curve.png` (moving average over {cfg.window} episodes).", "",
    ])
