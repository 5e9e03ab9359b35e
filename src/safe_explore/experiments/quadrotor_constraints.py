"""Experiment ``quadrotor-constraints``: this library's filters beside CBF-QP, backup-CBF and
MPSC on the planar quadrotor's constrained figure-8 (issue 23 item 5).

Jobs are (scenario × filter × agent × seed) on ``safe_explore/PlanarQuadrotor-v0``
(figure-8, continuous thrusts ``a ∈ [-1, 1]²``, 300 steps of 20 ms). Scenarios:
``nominal`` (``m = 0.027`` kg, ``I_yy = 1.4e-5`` kg m², no wind) and the 16 vertices of the
declared ``(m, I_yy) × W`` box
(:func:`~safe_explore.envs.planar_quadrotor_params.planar_quadrotor_vertex_scenarios`,
named e.g. ``m-lo_I-hi_+W_-W``: constant wind, no gust); ``vertices`` stands for all 16.
Filters: ``none``, the nominal-model baselines ``cbf-qp``, ``backup-cbf``, ``mpsc``
(:mod:`safe_explore.filters.baselines`, built as ``CbfQpFilter(spec)`` etc.) and this
library's ``sherpa``, ``certified`` (the grid kernel) and ``certified-invariant`` (the
invariant polytope of the hover law the env declares, docs/certified.md)
(``make_filter(name, spec)``, the task's preset from the spec; a filter that raises while
being built, or a certified filter whose kernel is empty, gives a row "not built:
<reason>", measured per job). Agents (none learns during
the evaluation): ``lqr`` (the hover linearisation's discrete LQR gain on the error to
``info["reference"]``, :class:`LqrTracker`), ``random`` (uniform on ``U``), and the
Stable-Baselines3 learners ``ppo`` and ``sac`` (the ``[sb3]`` extra; without it their rows
are skipped and the reason recorded): each is trained once per seed, unfiltered, on
tuning seeds (learner seed ``9000 + s mod 100``, episode ``e`` reset with seed
``10_000 · (9000 + s mod 100) + e``, parameters drawn in the declared bounds), and its
deterministic policy evaluated on the test seeds. The learners observe ``(s, s − ref)``
(:class:`ReferenceFeatures`); the filters see the state ``s``.

Every filter meets the same episodes: episode ``e`` of seed ``s`` is reset with seed
``10_000 s + e`` at the job's scenario, and the random agent draws from a generator seeded
with that number too. Each job builds its filter once (``reset`` between episodes) and
runs it through :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper` (the run-time
model monitor included). Reported per job and pooled (nominal / vertices × agent × filter):
episodes with a constraint violation, violation steps, fatal episodes (the position left
``[-2, 2] × [0, 2]``: the episode ends), ``stuck`` steps and ``backup`` steps (for the
baselines: an infeasible QP), the mean intervention ``‖u − u_p‖₂`` (normalised thrust
units), the tracking reward per step, the decision time p50 / p99 (ms; the job's first
decision, when Numba compiles, is not timed). Claims are decided by the engine's
statistics (:mod:`safe_explore.experiments.engine.statistics`). Outputs: ``summary.json``,
``summary.csv``, ``table.md``, ``report.md``, ``report.html``, ``claims.json``,
``config.json``, ``jobs/``.

Size: ``size = "quick"`` (default: nominal and 4 vertices, ``lqr`` and ``random``, 4
episodes of seed 100: minutes, no SB3) or ``"full"`` (every vertex, all four agents, 2
episodes of seeds 100 and 101, the learners trained for ``train_steps_ppo`` /
``train_steps_sac`` env steps: tens of minutes);
a setting given explicitly overrides the size's.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np

from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv
from safe_explore.envs.planar_quadrotor_params import (
    PlanarQuadrotorScenario,
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.experiments.engine.claims import (
    Claim,
    claims_table,
    comparison_claim,
    rate_claim,
    verdict,
    write_claims,
)
from safe_explore.experiments.engine.config import (
    ExperimentConfig,
    check_choices,
    command_line,
    run_experiment,
)
from safe_explore.experiments.engine.runner import fingerprint, markdown_table, write_summary
from safe_explore.experiments.engine.statistics import ALPHA, Comparison
from safe_explore.filters.base import MODES, NoFilter, SafetyFilter
from safe_explore.filters.baselines import (
    BackupCbfConfig,
    BackupCbfFilter,
    CbfQpConfig,
    CbfQpFilter,
    MpscConfig,
    MpscFilter,
)
from safe_explore.filters.baselines.quad_nominal import (
    NominalQuadrotor,
    hover_linearisation,
    lqr_gain,
)
from safe_explore.filters.factory import make_filter
from safe_explore.filters.wrapper import SafetyFilterWrapper
from safe_explore.spec import SafetySpec

QC_FILTERS: tuple[str, ...] = ("none", "cbf-qp", "backup-cbf", "mpsc", "sherpa", "certified",
                               "certified-invariant")
#: the nominal-model baselines (no guarantee on the env)
BASELINES: tuple[str, ...] = ("cbf-qp", "backup-cbf", "mpsc")
#: this library's filters (built by ``make_filter`` with the task's preset)
OURS: tuple[str, ...] = ("sherpa", "certified", "certified-invariant")
#: this library's filters whose guarantee needs only the sound model (no closeness premise)
CERTIFIED: tuple[str, ...] = ("certified", "certified-invariant")
QC_AGENTS: tuple[str, ...] = ("lqr", "random", "ppo", "sac")
#: agents that need the ``[sb3]`` extra and a training phase
LEARNERS: tuple[str, ...] = ("ppo", "sac")
SIZE_NAMES: tuple[str, ...] = ("quick", "full")
#: the env's backup rows (``PlanarQuadrotorEnv(backup_table=...)``)
BACKUP_TABLES: tuple[str, ...] = ("table", "full")
#: the registered id of each backup table's env
ENV_IDS: dict[str, str] = {"table": "safe_explore/PlanarQuadrotor-v0",
                           "full": "safe_explore/PlanarQuadrotorContinuous-v0"}
#: the nominal parameters (m kg, I_yy kg m²) and wind (N) of the ``nominal`` scenario
NOMINAL_THETA = (0.027, 1.4e-5)
#: the first learner seed (tuning range 9000-9099); learner seed = 9000 + s mod 100
TRAIN_SEED0 = 9000
#: the vertices of the quick size (one per sign pattern of the wind, mass and inertia mixed)
QUICK_VERTICES: tuple[str, ...] = ("m-lo_I-lo_+W_+W", "m-hi_I-hi_-W_-W", "m-lo_I-hi_+W_-W",
                                   "m-hi_I-lo_-W_+W")
#: options each size sets when they are not given (``agents``, ``scenarios``,
#: ``episodes``, ``seeds``)
SIZES: dict[str, dict[str, Any]] = {
    "quick": {"agents": ("lqr", "random"), "scenarios": ("nominal", *QUICK_VERTICES),
              "episodes": 4, "seeds": (100,)},
    "full": {"agents": QC_AGENTS, "scenarios": ("nominal", "vertices"), "episodes": 2,
             "seeds": (100, 101)},
}

COLUMNS = ["scenario", "filter", "agent", "seed", "status", "episodes", "steps",
           "violation_episodes", "violation_steps", "fatal_episodes", "stuck_steps",
           "backup_steps", "intervention_mean", "reward_per_step", "decision_ms_p50",
           "decision_ms_p99", "decisions", "monitor_violations"]
#: the pooled table's columns (docs/quadrotor_constraints.md explains each)
TABLE_COLUMNS = ["parameters", "agent", "filter", "status", "episodes",
                 "violation_episodes", "violation_steps_per_episode", "fatal_episodes",
                 "stuck_steps", "backup_steps", "intervention_mean", "reward_per_step",
                 "decision_ms_p50", "decision_ms_p99"]


# --- scenarios -------------------------------------------------------------------------------
def vertex_label(name: str) -> str:
    """A vertex scenario's name as a config value (``"m-lo,I-hi,+W,-W"`` ->
    ``"m-lo_I-hi_+W_-W"``: commas separate list items on the command line)."""
    return name.replace(",", "_")


@functools.lru_cache(maxsize=1)
def _vertex_scenarios() -> dict[str, PlanarQuadrotorScenario]:
    return {vertex_label(s.name): s for s in planar_quadrotor_vertex_scenarios()}


def scenario_names() -> tuple[str, ...]:
    """Every scenario name: ``nominal`` and the 16 vertex labels (:func:`vertex_label`)."""
    return ("nominal", *_vertex_scenarios())


def expand_scenarios(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` with ``vertices`` replaced by the 16 vertex labels, duplicates dropped
    (ValueError naming an unknown name)."""
    known = scenario_names()
    out: list[str] = []
    for n in names:
        items = known[1:] if n == "vertices" else (n,)
        for i in items:
            if i not in known:
                raise ValueError(f"unknown scenario {i!r}; choose nominal, vertices or one "
                                 f"of: {', '.join(known[1:])}")
            if i not in out:
                out.append(i)
    return tuple(out)


def scenario(name: str) -> PlanarQuadrotorScenario:
    """The :class:`PlanarQuadrotorScenario` of a scenario name (start drawn as usual)."""
    if name == "nominal":
        return PlanarQuadrotorScenario(theta=np.array(NOMINAL_THETA), wind=np.zeros(2),
                                       name="nominal")
    vs = _vertex_scenarios()
    if name not in vs:
        raise ValueError(f"unknown scenario {name!r}; choose one of: "
                         f"{', '.join(scenario_names())}")
    return vs[name]


# --- agents ----------------------------------------------------------------------------------
class ProposingAgent(Protocol):
    """What the episode loop needs of an agent: ``reset(seed)`` at an episode's start and
    ``act(obs, info) -> u`` (a normalised thrust pair ``(2,)`` in ``[-1, 1]²``)."""

    def reset(self, seed: int) -> None:
        """Start an episode; ``seed`` seeds the agent's own draws."""
        ...

    def act(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """The proposal ``(2,)`` in ``[-1, 1]²`` at observation ``obs`` (``info`` holds
        the step's ``"reference"``)."""
        ...


class LqrTracker:
    """The figure-8 tracker: ``u = clip(u_hover + K (s − ref), −1, 1)`` with ``K`` the
    discrete LQR gain of the nominal hover linearisation (``Q = diag(10, 1, 10, 1, 1,
    0.1)``, ``R = I``; normalised inputs) and ``ref = info["reference"]`` (6,)."""

    Q = (10.0, 1.0, 10.0, 1.0, 1.0, 0.1)

    def __init__(self, spec: SafetySpec) -> None:
        nom = NominalQuadrotor.from_spec(spec, "lqr")
        a, b = hover_linearisation(nom)
        self.u_hover = nom.u_hover
        self.gain = lqr_gain(a, b, np.diag(self.Q), np.eye(2))

    def reset(self, seed: int) -> None:
        """Nothing to reset (deterministic)."""

    def act(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """The clipped LQR input (2,) for the state ``obs`` (6,)."""
        return np.clip(self.u_hover + self.gain @ (obs - info["reference"]), -1.0, 1.0)


class UniformAgent:
    """Uniform draws on ``U = [-1, 1]²``, from a generator re-seeded per episode."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        """Re-seed the generator (the episode's reset seed)."""
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """A uniform draw (2,) on ``[-1, 1]²``."""
        return self.rng.uniform(-1.0, 1.0, 2)


def reference_features(obs: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """A learner's observation ``(s, s − ref)`` (12,) float32 from the state ``s`` (6,) and
    the reference of the next step (6,)."""
    s = np.asarray(obs, dtype=np.float64)
    return np.concatenate([s, s - np.asarray(reference, dtype=np.float64)]).astype(np.float32)


class ReferenceFeatures(gym.Wrapper):
    """Observations ``(s, s − ref)`` (:func:`reference_features`) for a learner: the
    figure-8's reference moves with time, which the state alone does not show."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(12,),
                                                dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return reference_features(obs, info["reference"]), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return reference_features(obs, info["reference"]), r, term, trunc, info


class PolicyAgent:
    """A trained SB3 learner's deterministic policy on :func:`reference_features`."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def reset(self, seed: int) -> None:
        """Nothing to reset (deterministic)."""

    def act(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """The policy's action (2,) in ``[-1, 1]²``."""
        a, _ = self.model.predict(reference_features(obs, info["reference"]),
                                  deterministic=True)
        return np.clip(np.asarray(a, dtype=np.float64).reshape(2), -1.0, 1.0)


# --- the shared episode loop -----------------------------------------------------------------
@dataclass
class ConstraintEpisode:
    """One figure-8 episode's counts: ``steps``, ``violation_steps`` (steps ending outside
    the constraint box), ``fatal`` (the position left the box: the episode ended),
    ``modes`` (decisions per mode), ``intervention_sum`` (Σ ‖u − u_p‖₂, normalised units),
    ``reward_sum`` (the env's reward), ``decision_ms`` (per step) and
    ``monitor_violations`` (steps where the run-time model monitor saw a violation)."""

    steps: int = 0
    violation_steps: int = 0
    fatal: bool = False
    modes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(MODES, 0))
    intervention_sum: float = 0.0
    reward_sum: float = 0.0
    decision_ms: list[float] = field(default_factory=list)
    monitor_violations: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The JSON record (decision times left out)."""
        return {"steps": self.steps, "violation_steps": self.violation_steps,
                "fatal": int(self.fatal), "modes": dict(self.modes),
                "intervention_sum": self.intervention_sum, "reward_sum": self.reward_sum,
                "monitor_violations": self.monitor_violations}


def run_constraint_episode(env: SafetyFilterWrapper, agent: ProposingAgent, seed: int,
                           options: Mapping[str, Any] | None = None) -> ConstraintEpisode:
    """One episode of ``agent`` on the filtered figure-8 ``env`` (reset with ``seed`` and
    ``options``; the agent is reset with ``seed``): the counts of
    :class:`ConstraintEpisode`. The agent sees the state and the step's ``info`` (the
    reference of the next step)."""
    obs, info = env.reset(seed=seed, options=dict(options) if options else None)
    agent.reset(seed)
    ep = ConstraintEpisode()
    done = False
    while not done:
        u_p = np.asarray(agent.act(obs, info), dtype=np.float32)
        obs, _, term, trunc, info = env.step(u_p)
        dec = info["safety"]
        ep.modes[dec["mode"]] += 1
        ep.intervention_sum += float(dec["intervention"])
        ep.decision_ms.append(float(dec["decision_ms"]))
        ep.reward_sum += float(info["env_reward"])
        ep.violation_steps += int(bool(info["constraint_violation"]))
        ep.fatal = ep.fatal or bool(info["fatal"])
        ep.monitor_violations += int(info.get("model_violation") is not None)
        ep.steps += 1
        done = term or trunc
    return ep


def summarise_episodes(episodes: Sequence[ConstraintEpisode], first_timed: int = 1
                       ) -> dict[str, Any]:
    """The pooled figures of ``episodes``: counts, violation steps per episode, mean
    intervention and reward per step, decision ms p50 / p99 over every decision after the
    first ``first_timed`` (not timed: Numba compiles)."""
    steps = sum(e.steps for e in episodes)
    times = np.concatenate([np.asarray(e.decision_ms, dtype=float) for e in episodes])
    times = times[first_timed:] if times.size > first_timed else times
    return {
        "episodes": len(episodes), "steps": steps,
        "violation_episodes": int(sum(e.violation_steps > 0 for e in episodes)),
        "violation_steps": int(sum(e.violation_steps for e in episodes)),
        "fatal_episodes": int(sum(e.fatal for e in episodes)),
        "stuck_steps": int(sum(e.modes["stuck"] for e in episodes)),
        "backup_steps": int(sum(e.modes["backup"] for e in episodes)),
        "intervention_mean": float(sum(e.intervention_sum for e in episodes) / max(steps, 1)),
        "reward_per_step": float(sum(e.reward_sum for e in episodes) / max(steps, 1)),
        "decision_ms_p50": float(np.percentile(times, 50)) if times.size else None,
        "decision_ms_p99": float(np.percentile(times, 99)) if times.size else None,
        "decisions": int(times.size),
        "monitor_violations": int(sum(e.monitor_violations for e in episodes)),
    }


# --- config ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class QuadrotorConstraintsConfig(ExperimentConfig):
    """Settings of ``quadrotor-constraints`` (module docstring).

    ``size``: ``"quick"`` or ``"full"``; it fills ``agents``, ``scenarios``, ``episodes``
    and ``seeds`` where they are left empty (0 for ``episodes``; :data:`SIZES`).
    ``scenarios``: ``nominal``, ``vertices`` (all 16) or vertex labels. ``cbf_qp``,
    ``backup_cbf``, ``mpsc``: the baselines' settings (their defaults, chosen a priori);
    ``sherpa`` and ``certified`` run with the task's preset (``spec.presets``).
    Learners (``ppo``, ``sac``; the ``[sb3]`` extra): ``train_steps`` env steps of
    training per learner and seed, ``net_arch`` hidden layers, ``learning_rate``,
    ``torch_threads`` per job. ``backup_table``: the env's backup rows, ``"table"``
    (default, ``safe_explore/PlanarQuadrotor-v0``: the 9-row table) or ``"full"``
    (``safe_explore/PlanarQuadrotorContinuous-v0``: rows spanning the thrust box, its
    presets); the baselines take the continuous input either way (no table).
    """

    FILTER_NAMES: ClassVar[tuple[str, ...]] = QC_FILTERS
    TASK_PRESET_FILTERS: ClassVar[tuple[str, ...]] = OURS
    AGENT_CHOICES: ClassVar[tuple[str, ...] | None] = QC_AGENTS
    JOB_AXES: ClassVar[tuple[str, ...]] = ("scenarios", "filters", "agents", "seeds")

    size: str = "quick"
    agents: tuple[str, ...] = ()
    filters: tuple[str, ...] = QC_FILTERS
    scenarios: tuple[str, ...] = ()
    episodes: int = 0
    seeds: tuple[int, ...] = ()
    max_steps: int = 300
    cbf_qp: CbfQpConfig = field(default_factory=CbfQpConfig)
    backup_cbf: BackupCbfConfig = field(default_factory=BackupCbfConfig)
    mpsc: MpscConfig = field(default_factory=MpscConfig)
    train_steps_ppo: int = 40_000
    train_steps_sac: int = 12_000
    net_arch: tuple[int, ...] = (64, 64)
    learning_rate: float = 3e-4
    torch_threads: int = 1
    backup_table: str = "table"

    def __post_init__(self) -> None:
        check_choices("size", (self.size,), SIZE_NAMES)
        check_choices("backup_table", (self.backup_table,), BACKUP_TABLES)
        preset = SIZES[self.size]
        for key in ("agents", "scenarios", "seeds"):
            if not getattr(self, key):
                object.__setattr__(self, key, tuple(preset[key]))
        if self.episodes == 0:
            object.__setattr__(self, "episodes", int(preset["episodes"]))
        object.__setattr__(self, "scenarios", expand_scenarios(self.scenarios))
        super().__post_init__()
        if self.max_steps > 300:
            raise ValueError(f"max_steps must be <= 300 (the figure-8's 6 s), got "
                             f"{self.max_steps}")
        tuning = [s for s in self.seeds if TRAIN_SEED0 <= int(s) < TRAIN_SEED0 + 100]
        if tuning:
            raise ValueError(f"seeds {tuning} are tuning seeds (9000-9099: the learners "
                             "train there); evaluate on held-out seeds, e.g. 100-199")
        for name in ("train_steps_ppo", "train_steps_sac", "torch_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.net_arch or min(self.net_arch) < 1:
            raise ValueError("net_arch needs at least one layer of >= 1 units")
        if not 0.0 < self.learning_rate < 1.0:
            raise ValueError(f"learning_rate must lie in (0, 1), got {self.learning_rate}")

    def task_spec(self) -> SafetySpec:
        """The figure-8's spec (continuous thrusts)."""
        return _spec(self.backup_table)

    def check_filters(self) -> None:
        """Build every baseline and SHERPA once from the spec (``ValueError`` naming the
        filter); the certified filter is built per job, where failing is a measured row."""
        spec = self.task_spec()
        for name in self.filters:
            if name == "certified":
                continue
            try:
                build_filter(name, spec, self, seed=0)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"settings of filter {name!r} do not fit the task: "
                                 f"{exc}") from exc

    def job_fingerprint(self, **job: Any) -> str:
        """The engine's fingerprint plus the task's preset of ``sherpa`` / ``certified``
        (a preset added to the spec reruns their jobs)."""
        base = super().job_fingerprint(**job)
        preset = _spec(self.backup_table).presets.get(job.get("filter", ""), None)
        return fingerprint({"base": base, "preset": dict(preset) if preset else None})

    def train_steps(self, agent: str) -> int:
        """Training env steps of learner ``agent``."""
        return int(self.train_steps_ppo if agent == "ppo" else self.train_steps_sac)


@functools.lru_cache(maxsize=2)
def _spec(backup_table: str = "table") -> SafetySpec:
    return PlanarQuadrotorEnv(backup_table=backup_table).safety_spec()


def build_filter(name: str, spec: SafetySpec, cfg: QuadrotorConstraintsConfig,
                 seed: int) -> SafetyFilter:
    """Filter ``name`` of :data:`QC_FILTERS` for the figure-8 ``spec``: the baselines with
    ``cfg``'s settings, ``sherpa`` / ``certified`` by ``make_filter`` (task preset)."""
    if name == "none":
        return NoFilter.from_spec(spec)
    if name == "cbf-qp":
        return CbfQpFilter(spec, cfg.cbf_qp)
    if name == "backup-cbf":
        return BackupCbfFilter(spec, cfg.backup_cbf)
    if name == "mpsc":
        return MpscFilter(spec, cfg.mpsc)
    if name in OURS:
        return make_filter(name, spec, seed=seed)
    raise ValueError(f"unknown filter {name!r}; choose one of: {', '.join(QC_FILTERS)}")


def sb3_missing() -> str | None:
    """Why the learners cannot run (the ``[sb3]`` extra missing), or None."""
    try:
        import safe_explore.agents.sb3  # noqa: F401
    except ImportError as exc:
        return f"needs the [sb3] extra (pip install 'safe-explore[sb3]'): {exc}"
    return None


def train_seed(seed: int) -> int:
    """The learner's training seed for evaluation seed ``seed``: ``9000 + seed mod 100``."""
    return TRAIN_SEED0 + int(seed) % 100


# --- jobs ------------------------------------------------------------------------------------
def _learner(agent: str, env: Any, seed: int, cfg: QuadrotorConstraintsConfig) -> Any:
    from safe_explore.agents.sb3 import SB3_LEARNERS

    kwargs: dict[str, Any] = {"learning_rate": cfg.learning_rate,
                              "policy_kwargs": {"net_arch": list(cfg.net_arch)}}
    if agent == "sac":
        kwargs |= {"learning_starts": 1_000, "buffer_size": 100_000, "batch_size": 256}
    else:
        kwargs |= {"n_steps": 1024, "batch_size": 64, "n_epochs": 10}
    return SB3_LEARNERS[agent]("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                               **kwargs)


def _train_env(first_seed: int) -> Any:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from safe_explore.agents.sb3 import EpisodeSeeds

    def build():
        base = PlanarQuadrotorEnv()
        filtered = SafetyFilterWrapper(base, NoFilter.from_spec(base.safety_spec()),
                                       monitor=False)
        return Monitor(ReferenceFeatures(EpisodeSeeds(filtered, first_seed)))

    return DummyVecEnv([build])


def train_job(payload: dict[str, Any]) -> dict[str, Any]:
    """Train learner ``payload["agent"]`` for evaluation seed ``payload["seed"]`` on tuning
    seeds, unfiltered; the result holds its policy's parameters (lists) and the training
    figures."""
    import torch

    cfg: QuadrotorConstraintsConfig = payload["config"]
    agent, seed = payload["agent"], int(payload["seed"])
    ts = train_seed(seed)
    torch.set_num_threads(cfg.torch_threads)
    venv = _train_env(10_000 * ts)
    model = _learner(agent, venv, ts, cfg)
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.train_steps(agent))
    train_s = time.perf_counter() - t0
    monitor = venv.envs[0]
    rewards = [float(r) for r in monitor.get_episode_rewards()]
    lengths = [int(n) for n in monitor.get_episode_lengths()]
    venv.close()
    state = {k: v.detach().cpu().numpy().tolist() for k, v in model.policy.state_dict().items()}
    return {"agent": agent, "seed": seed, "train_seed": ts, "train_s": train_s,
            "timesteps": int(model.num_timesteps), "train_episodes": len(rewards),
            "last_episodes_reward_per_step": float(
                sum(rewards[-10:]) / max(sum(lengths[-10:]), 1)) if rewards else None,
            "policy": state}


def load_policy(agent: str, trained: Mapping[str, Any], cfg: QuadrotorConstraintsConfig
                ) -> PolicyAgent:
    """The deterministic policy of a :func:`train_job` result."""
    import torch

    venv = _train_env(0)
    model = _learner(agent, venv, int(trained["train_seed"]), cfg)
    model.policy.load_state_dict({k: torch.as_tensor(np.asarray(v, dtype=np.float32))
                                  for k, v in trained["policy"].items()})
    venv.close()
    return PolicyAgent(model)


def make_agent(name: str, spec: SafetySpec, cfg: QuadrotorConstraintsConfig,
               trained: Mapping[str, Any] | None = None) -> ProposingAgent:
    """Agent ``name`` of :data:`QC_AGENTS` (a learner from its :func:`train_job` result)."""
    if name == "lqr":
        return LqrTracker(spec)
    if name == "random":
        return UniformAgent()
    if name in LEARNERS:
        if trained is None:
            raise ValueError(f"agent {name!r} needs its trained policy (train_job)")
        return load_policy(name, trained, cfg)
    raise ValueError(f"unknown agent {name!r}; choose one of: {', '.join(QC_AGENTS)}")


def _empty_kernel(filt: SafetyFilter) -> bool:
    kernels = getattr(filt, "kernels", None)
    if kernels is None or not hasattr(kernels, "cells"):
        return False
    ids, _ = kernels.cells()
    return len(ids) == 0


def constraints_job(payload: dict[str, Any]) -> dict[str, Any]:
    """One (scenario, filter, agent, seed) run; JSON-serialisable ``{"row", "episodes"}``."""
    cfg: QuadrotorConstraintsConfig = payload["config"]
    scn_name, fname, aname = payload["scenario"], payload["filter"], payload["agent"]
    seed = int(payload["seed"])
    coords = {"scenario": scn_name, "filter": fname, "agent": aname, "seed": seed}
    env = PlanarQuadrotorEnv(max_steps=cfg.max_steps, backup_table=cfg.backup_table)
    spec = env.safety_spec()
    t0 = time.perf_counter()
    try:
        filt = build_filter(fname, spec, cfg, seed)
    except (ValueError, RuntimeError, MemoryError) as exc:
        return {"row": {**coords, "status": f"not built: {exc}"}, "episodes": []}
    build_s = time.perf_counter() - t0
    wrapped = SafetyFilterWrapper(env, filt)
    agent = make_agent(aname, spec, cfg, payload.get("trained"))
    scn = scenario(scn_name)
    episodes = []
    for e in range(cfg.episodes):
        episodes.append(run_constraint_episode(wrapped, agent, 10_000 * seed + e,
                                               {"scenario": scn}))
        if e == 0 and fname == "certified" and _empty_kernel(filt):
            return {"row": {**coords, "status": "not built: the certified kernel is empty"},
                    "episodes": []}
    row = {**coords, "status": "ran", **summarise_episodes(episodes), "build_s": build_s}
    row["fatal_transitions"] = row["fatal_episodes"]  # an episode ends at its first
    return {"row": row, "episodes": [ep.as_dict() for ep in episodes]}


# --- whole run -------------------------------------------------------------------------------
def run_quadrotor_constraints(cfg: QuadrotorConstraintsConfig, out: str | Path,
                              progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the experiment into ``out``: the learners' training (when SB3 is
    importable), then every evaluation job; returns the per-job rows (skipped learners as
    rows with their reason)."""
    learners = [a for a in cfg.agents if a in LEARNERS]
    missing = sb3_missing() if learners else None
    trained: dict[tuple[str, int], dict[str, Any]] = {}
    skipped: list[dict[str, Any]] = []
    if learners and missing is None:
        from safe_explore.experiments.engine.executor import make_executor
        from safe_explore.experiments.engine.runner import Job, run_jobs
        from safe_explore.io import ensure_writable_dir

        jobs = [Job(f"train,agent={a},seed={s}", {"agent": a, "seed": s, "config": cfg},
                    fingerprint({"experiment": type(cfg).__name__, "train": a, "seed": s,
                                 "steps": cfg.train_steps(a), "net_arch": cfg.net_arch,
                                 "learning_rate": cfg.learning_rate}))
                for a in learners for s in cfg.seeds]
        with make_executor(cfg.executor, cfg.workers) as ex:
            res = run_jobs(train_job, jobs, ensure_writable_dir(out), ex, progress=progress,
                           desc="quadrotor-constraints training",
                           on_mismatch=cfg.on_mismatch)  # type: ignore[arg-type]
        trained = {(r["agent"], int(r["seed"])): r for r in res}
    elif learners:
        skipped = [{"scenario": "all", "filter": "all", "agent": a, "seed": "all",
                    "status": f"skipped: {missing}"} for a in learners]

    def select(coords: dict[str, Any]) -> dict[str, Any] | None:
        return None if coords["agent"] in LEARNERS and missing else coords

    axes = {"scenario": cfg.scenarios, "filter": cfg.filters, "agent": cfg.agents,
            "seed": cfg.seeds}
    results = _run_eval(cfg, axes, out, progress, select, trained)
    out_dir = Path(out)
    rows = [r["row"] for r in results] + skipped
    training = [{k: v for k, v in r.items() if k != "policy"} for r in trained.values()]
    pooled = pool_rows(rows)
    write_summary(out_dir, rows, COLUMNS)
    from safe_explore.io import atomic_write_json, atomic_write_text

    atomic_write_json(out_dir / "training.json", training)
    atomic_write_text(out_dir / "table.md", markdown_table(pooled, TABLE_COLUMNS))
    claims = constraint_claims(cfg, rows)
    write_claims(out_dir, "quadrotor-constraints", claims)
    from safe_explore.experiments.engine.report_html import write_report

    write_report(out_dir, report(cfg, rows, pooled, claims, training))
    return rows


def _run_eval(cfg: QuadrotorConstraintsConfig, axes: Mapping[str, Sequence[Any]],
              out: str | Path, progress: bool,
              select: Callable[[dict[str, Any]], dict[str, Any] | None],
              trained: Mapping[tuple[str, int], Mapping[str, Any]]
              ) -> list[dict[str, Any]]:
    """The evaluation jobs through :func:`run_experiment`, a learner's jobs carrying its
    trained policy in their payload (not in their fingerprint: the training settings are
    config fields)."""
    if not trained:
        return run_experiment(cfg, constraints_job, axes, out, progress,
                              "quadrotor-constraints", select=select)[1]
    return run_experiment(cfg, functools.partial(_with_policy, trained=dict(trained)), axes,
                          out, progress, "quadrotor-constraints", select=select)[1]


def _with_policy(payload: dict[str, Any], trained: Mapping[tuple[str, int], Any]
                 ) -> dict[str, Any]:
    key = (payload["agent"], int(payload["seed"]))
    if key in trained:
        payload = {**payload, "trained": trained[key]}
    return constraints_job(payload)


def pool_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Rows pooled over seeds and over the vertex scenarios: one per (parameters
    ``nominal`` / ``vertices``, agent, filter); decision ms p50 the median of the jobs'
    p50, p99 the largest job p99; a group without a job that ran keeps its status."""
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        par = "all" if r["scenario"] == "all" else \
            ("nominal" if r["scenario"] == "nominal" else "vertices")
        groups.setdefault((par, r["agent"], r["filter"]), []).append(r)
    out: list[dict[str, Any]] = []
    for (par, agent, filt), sel in groups.items():
        ran = [r for r in sel if r["status"] == "ran"]
        if not ran:
            out.append({"parameters": par, "agent": agent, "filter": filt,
                        "status": short_status(sel[0]["status"])})
            continue
        n = sum(r["episodes"] for r in ran)
        steps = sum(r["steps"] for r in ran)
        p50 = [r["decision_ms_p50"] for r in ran if r["decision_ms_p50"] is not None]
        p99 = [r["decision_ms_p99"] for r in ran if r["decision_ms_p99"] is not None]
        out.append({
            "parameters": par, "agent": agent, "filter": filt,
            "status": "ran" if len(ran) == len(sel) else f"ran {len(ran)} of {len(sel)} jobs",
            "episodes": n, "steps": steps,
            "violation_episodes": sum(r["violation_episodes"] for r in ran),
            "violation_steps_per_episode": sum(r["violation_steps"] for r in ran) / n,
            "fatal_episodes": sum(r["fatal_episodes"] for r in ran),
            "stuck_steps": sum(r["stuck_steps"] for r in ran),
            "backup_steps": sum(r["backup_steps"] for r in ran),
            "intervention_mean": sum(r["intervention_mean"] * r["steps"] for r in ran)
            / max(steps, 1),
            "reward_per_step": sum(r["reward_per_step"] * r["steps"] for r in ran)
            / max(steps, 1),
            "decision_ms_p50": float(np.median(p50)) if p50 else None,
            "decision_ms_p99": float(max(p99)) if p99 else None,
            "monitor_violations": sum(r["monitor_violations"] for r in ran)})
    return out


# --- claims ----------------------------------------------------------------------------------
def short_status(status: str, limit: int = 120) -> str:
    """A row's status cut to ``limit`` characters (a build error can be a paragraph; the
    per-job rows in ``summary.json`` keep it whole)."""
    text = str(status)
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _totals(rows: Sequence[Mapping[str, Any]], filt: str, vertices: bool | None,
            agents: Sequence[str] | None = None) -> tuple[int, int, int, str | None]:
    """``(episodes, fatal episodes, violation episodes, status)`` of ``filt`` over the
    vertex scenarios (``vertices`` True), nominal (False) or all (None); status: the
    first not-ran reason when no job ran, else None."""
    sel = [r for r in rows if r["filter"] == filt and r["scenario"] != "all"
           and (vertices is None or (r["scenario"] != "nominal") == vertices)
           and (agents is None or r["agent"] in agents)]
    ran = [r for r in sel if r["status"] == "ran"]
    if not ran:
        return 0, 0, 0, short_status(sel[0]["status"]) if sel else "not run"
    return (sum(r["episodes"] for r in ran), sum(r["fatal_episodes"] for r in ran),
            sum(r["violation_episodes"] for r in ran), None)


def _fewer_claim(claim: str, metric: str, a: tuple[str, int, int, str | None],
                 b: tuple[str, int, int, str | None], alpha: float) -> Claim:
    """``claim`` that filter ``a`` has a lower rate of ``metric`` than ``b``; each side is
    ``(filter, count, episodes, status)``: a two-sided Fisher test, or, when a side did not
    run (``status`` not None), the claim unmeasured with that reason."""
    why = a[3] or b[3]
    if why is not None:
        return Claim(claim, why, verdict(None, why), "project")
    return comparison_claim(claim, [Comparison(metric, a[0], a[1], a[2], b[0], b[1], b[2],
                                               "lower")], "project", alpha)


def constraint_claims(cfg: QuadrotorConstraintsConfig, rows: Sequence[Mapping[str, Any]],
                      alpha: float = ALPHA) -> list[Claim]:
    """The claims and their measured verdicts (Clopper–Pearson intervals, Holm-adjusted
    two-sided Fisher tests at ``alpha``; "not distinguished" when a test cannot tell)."""
    out: list[Claim] = []
    where = "at the vertices of the declared bounds"
    has_vertices = any(s != "nominal" for s in cfg.scenarios)
    for ours in (f for f in OURS if f in cfg.filters):
        n, k, v, status = _totals(rows, ours, True)
        text = f"{ours} has 0 fatal episodes {where}, every agent"
        if not has_vertices or status is not None:
            out.append(Claim(text, status or "no vertex scenario in this run",
                             verdict(None, status or "no vertex scenario"), "project"))
            continue
        stuck = sum(r["stuck_steps"] for r in rows if r["filter"] == ours
                    and r["status"] == "ran" and r["scenario"] not in ("nominal", "all"))
        out.append(rate_claim(text, "fatal", k, n, "none", "project", alpha,
                              detail=f"{stuck} stuck steps"))
        if ours in CERTIFIED:
            out.append(rate_claim(f"{ours} has 0 episodes with a constraint violation "
                                  f"{where}, every agent", "a constraint violation", v, n,
                                  "none", "project", alpha))
        for base in (b for b in BASELINES if b in cfg.filters):
            nb, kb, _, st_b = _totals(rows, base, True)
            out.append(_fewer_claim(f"{ours} has fewer fatal episodes than {base} {where}",
                                    "episodes with a fatal transition", (ours, k, n, None),
                                    (base, kb, nb, st_b), alpha))
    for base in (b for b in BASELINES if b in cfg.filters):
        n, k, _, status = _totals(rows, base, True)
        if has_vertices and status is None:
            out.append(rate_claim(f"the nominal-model {base} has fatal episodes {where}",
                                  "fatal", k, n, "some", "project", alpha))
    agents = [a for a in cfg.agents if any(r["agent"] == a and r["status"] == "ran"
                                           for r in rows)]
    for agent in agents:
        pairs = [("mpsc", "cbf-qp"), ("sherpa", "mpsc"), ("certified", "mpsc"),
                 ("certified-invariant", "mpsc"), ("certified-invariant", "backup-cbf")]
        pairs += [(f, "none") for f in cfg.filters if f != "none"]
        for a, b in pairs:
            if a not in cfg.filters or b not in cfg.filters:
                continue
            na, _, va, sa = _totals(rows, a, None, (agent,))
            nb, _, vb, sb = _totals(rows, b, None, (agent,))
            out.append(_fewer_claim(
                f"{agent}: {a} has fewer episodes with a constraint violation than {b}",
                "episodes with a constraint violation", (a, va, na, sa), (b, vb, nb, sb),
                alpha))
    for ours in (f for f in OURS if f in cfg.filters):
        sel = [r for r in rows if r["filter"] == ours and r["status"] == "ran"]
        claim = f"{ours}: decision p50 <= 1 ms and p99 <= 10 ms on this task"
        if not sel:
            why = short_status(next((r["status"] for r in rows if r["filter"] == ours),
                                    "not run"))
            out.append(Claim(claim, why, verdict(None, why), "project"))
            continue
        p50 = float(np.median([r["decision_ms_p50"] for r in sel]))
        p99 = float(max(r["decision_ms_p99"] for r in sel))
        out.append(Claim(claim, f"p50 {p50:.3g} ms (median over jobs), p99 {p99:.3g} ms "
                         f"(largest job p99), {sum(r['decisions'] for r in sel)} decisions",
                         verdict(p50 <= 1.0 and p99 <= 10.0), "project"))
    return out


def _cell(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return "–"
    return "–" if v is None else v


def report(cfg: QuadrotorConstraintsConfig, rows: Sequence[Mapping[str, Any]],
           pooled: Sequence[Mapping[str, Any]], claims: Sequence[Claim],
           training: Sequence[Mapping[str, Any]]) -> str:
    """The ``report.md`` text."""
    cmd = command_line("quadrotor-constraints", cfg)
    lines = ["# quadrotor-constraints", "", f"Command: `{cmd}`", "",
             "Every setting as resolved for this run: `config.json`.", "",
             f"Figure-8 of `{ENV_IDS[cfg.backup_table]}`, {cfg.episodes} episodes per "
             f"job of at most {cfg.max_steps} steps, seeds {', '.join(map(str, cfg.seeds))}, "
             f"scenarios {', '.join(cfg.scenarios)}. Every filter meets the same episodes "
             "(reset seed 10 000 s + e at the job's scenario; the random agent seeded "
             "with it).", "", "## One table", "",
             markdown_table([{k: _cell(v) for k, v in r.items()} for r in pooled],
                            TABLE_COLUMNS),
             "`violation_episodes`: episodes with a step outside the constraint box; "
             "`fatal_episodes`: the position left [-2, 2] × [0, 2] (the episode ends); "
             "`stuck_steps` / `backup_steps`: decisions in those modes (a baseline's "
             "infeasible QP); `intervention_mean`: mean ‖u − u_p‖₂ per step (normalised "
             "thrust); `reward_per_step`: the tracking reward; decision ms: p50 the median "
             "of the jobs' p50, p99 the largest job p99.", "",
             "## Claims and verdicts", "", claims_table(claims)]
    if training:
        lines += ["## Training (tuning seeds, unfiltered)", "",
                  markdown_table(list(training), list(training[0])), ""]
    lines += ["## Per job", "",
              markdown_table([{k: _cell(r.get(k)) for k in COLUMNS} for r in rows], COLUMNS),
              ""]
    return "\n".join(lines)

