"""The experiments' config base: common fields, checks, filter settings and fingerprints.

Every experiment config is a frozen dataclass derived from :class:`ExperimentConfig`. It
holds the settings of each of its filters as a typed field named after the filter
(``sherpa``, ``optisherpa``, ``fixed_backup``, ``penalty``; see :func:`settings_field`),
whose default is the task's preset, so that ``--set sherpa.horizon=30`` reaches it and the
resolved config (written to ``config.json`` with the results) records it.

A job's *fingerprint* (:meth:`ExperimentConfig.job_fingerprint`) covers exactly what
decides its result: the job's own coordinates (filter, agent, seed, …), the settings of its
filter and every other field except :data:`NOT_IN_FINGERPRINT`, the job axes and the
settings of the other filters. Resuming reuses a stored job only when its fingerprint
matches (:func:`~safe_explore.experiments.engine.runner.run_jobs`).
"""

from __future__ import annotations

import dataclasses
import itertools
import shlex
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

from safe_explore.experiments.engine.executor import EXECUTOR_NAMES, make_executor
from safe_explore.experiments.engine.runner import ON_MISMATCH_CHOICES, Job, fingerprint, run_jobs
from safe_explore.filters.factory import (
    FILTER_CONFIGS,
    filter_settings,
    make_filter,
    settings_field_name,
)
from safe_explore.io import atomic_write_json, ensure_writable_dir
from safe_explore.spec import SafetySpec

#: fields that decide how jobs run, not what they compute
NOT_IN_FINGERPRINT: tuple[str, ...] = ("executor", "workers", "on_mismatch")


def check_choices(kind: str, values: Sequence[str], known: Iterable[str]) -> None:
    """Every value is known and there is at least one (``ValueError`` naming the culprit)."""
    known = tuple(known)
    if not values:
        raise ValueError(f"need at least one {kind}")
    for v in values:
        if v not in known:
            raise ValueError(f"unknown {kind} {v!r}; choose one of: {', '.join(known)}")


def check_run_size(episodes: int, max_steps: int, seeds: Sequence[int]) -> None:
    """Positive episode count and step limit, at least one seed."""
    if not seeds:
        raise ValueError("need at least one seed")
    for name, value in (("episodes", episodes), ("max_steps", max_steps)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")


def settings_field(filter_name: str, presets: Mapping[str, Mapping[str, Any]]) -> Any:
    """A dataclass field holding filter ``filter_name``'s settings, default: the preset."""
    return dataclasses.field(default_factory=partial(filter_settings, filter_name, presets))


@dataclass(frozen=True)
class ExperimentConfig:
    """Fields every experiment has; subclasses set ``FILTER_NAMES`` (and ``JOB_AXES``, the
    list-valued fields whose product makes the jobs) and may redeclare fields to change
    their defaults (``bins`` is the agent's discretisation, ``exploration_rate`` its ε).

    ``on_mismatch``: what a rerun into a results folder holding jobs of other settings
    does, ``"refuse"`` (default) or ``"rerun"`` them.
    """

    FILTER_NAMES: ClassVar[tuple[str, ...]] = ()
    #: filters that always run with each task's preset (no settings field; for experiments
    #: over several tasks, whose presets differ)
    TASK_PRESET_FILTERS: ClassVar[tuple[str, ...]] = ()
    JOB_AXES: ClassVar[tuple[str, ...]] = ("filters", "agents", "seeds")
    #: agent names this experiment accepts (None: :data:`safe_explore.agents.AGENT_NAMES`)
    AGENT_CHOICES: ClassVar[tuple[str, ...] | None] = None

    agents: tuple[str, ...] = ("qlearning",)
    filters: tuple[str, ...] = ("none",)
    episodes: int = 200
    seeds: tuple[int, ...] = (0, 1)
    max_steps: int = 400
    bins: tuple[int, ...] = ()
    alpha: float = 0.2
    gamma: float = 0.98
    exploration_rate: float = 0.2
    #: factor applied to ε after each episode, and the floor it decays to
    exploration_decay: float = 0.995
    exploration_min: float = 0.02
    #: if set, ε instead falls linearly from ``exploration_rate`` to ``exploration_min``
    #: over this many episodes (``exploration_decay`` unused)
    exploration_episodes: int | None = None
    executor: str = "process"
    workers: int | None = None
    on_mismatch: str = "refuse"

    def __post_init__(self) -> None:
        from safe_explore.agents import AGENT_NAMES

        check_choices("agent", self.agents, self.AGENT_CHOICES or AGENT_NAMES)
        check_choices("filter", self.filters, self.FILTER_NAMES)
        check_run_size(self.episodes, self.max_steps, self.seeds)
        check_choices("on_mismatch value", (self.on_mismatch,), ON_MISMATCH_CHOICES)
        if not 0.0 <= self.exploration_rate <= 1.0:
            raise ValueError(f"exploration_rate must lie in [0, 1], got {self.exploration_rate}")
        if not 0.0 < self.exploration_decay <= 1.0:
            raise ValueError(f"exploration_decay must lie in (0, 1], got {self.exploration_decay}")
        if not 0.0 <= self.exploration_min <= 1.0:
            raise ValueError(f"exploration_min must lie in [0, 1], got {self.exploration_min}")
        if self.exploration_episodes is not None and int(self.exploration_episodes) < 1:
            raise ValueError("exploration_episodes must be >= 1 or none, got "
                             f"{self.exploration_episodes}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha (learning rate) must lie in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma (discount) must lie in [0, 1], got {self.gamma}")
        if any(int(b) < 1 for b in self.bins):
            raise ValueError(f"bins must be >= 1 per axis, got {self.bins}")
        if any(int(s) < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {self.seeds}")
        check_choices("executor", (self.executor,), EXECUTOR_NAMES)
        if self.workers is not None and (isinstance(self.workers, bool) or self.workers < 1):
            raise ValueError(f"workers must be a positive integer or None, got {self.workers}")
        for name in self.filters:
            settings = self.filter_config(name)
            if name in self.TASK_PRESET_FILTERS:
                continue
            if name in FILTER_CONFIGS and not isinstance(settings, FILTER_CONFIGS[name]):
                raise ValueError(f"filter {name!r} needs settings: this experiment's config "
                                 f"has no field {settings_field_name(name)!r}")

    def tabular_hyper(self) -> dict[str, Any]:
        """The tabular agents' learning settings: α, γ and the ε schedule (ε starts at
        ``exploration_rate`` and is multiplied by ``exploration_decay`` after each episode,
        down to ``exploration_min``, or falls linearly over ``exploration_episodes``)."""
        return {"alpha": self.alpha, "gamma": self.gamma, "epsilon": self.exploration_rate,
                "epsilon_decay": self.exploration_decay, "epsilon_min": self.exploration_min,
                "epsilon_linear_episodes": self.exploration_episodes}

    def exploration_text(self) -> str:
        """The ε schedule in words, for reports ("ε 1 → 0.02 linearly over 120 episodes")."""
        if self.exploration_episodes is not None:
            how = f"→ {self.exploration_min:g} linearly over {self.exploration_episodes} episodes"
        else:
            how = f"× {self.exploration_decay:g} per episode down to {self.exploration_min:g}"
        return f"ε {self.exploration_rate:g} {how}"

    def filter_config(self, name: str) -> Any:
        """The settings object of filter ``name`` (None for a filter without settings or
        one of :attr:`TASK_PRESET_FILTERS`: ``make_filter`` then uses the task's preset)."""
        if name not in FILTER_CONFIGS or name in self.TASK_PRESET_FILTERS:
            return None
        return getattr(self, settings_field_name(name), None)

    def task_spec(self) -> SafetySpec | None:
        """The task's spec, against which the filter settings are checked before any job
        starts (None: nothing to check)."""
        return None

    def check_filters(self) -> None:
        """Build every filter of the run once from :meth:`task_spec` (``ValueError`` naming
        the filter, e.g. an ε of the wrong length), so bad settings fail before any job."""
        spec = self.task_spec()
        if spec is None:
            return
        for name in self.filters:
            if name not in FILTER_CONFIGS:
                continue
            try:
                make_filter(name, spec, self.filter_config(name), seed=0)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"settings of filter {name!r} do not fit the task: "
                                 f"{exc}") from exc

    def _settings_fields(self) -> set[str]:
        return {settings_field_name(n) for n in FILTER_CONFIGS}

    def job_fingerprint(self, **job: Any) -> str:
        """Fingerprint of the job at ``job`` (its coordinates, e.g. ``filter=..., seed=...``)."""
        skip = set(NOT_IN_FINGERPRINT) | set(self.JOB_AXES) | self._settings_fields()
        common = {k: v for k, v in asdict(self).items() if k not in skip}
        settings = self.filter_config(job["filter"]) if "filter" in job else None
        return fingerprint({"experiment": type(self).__name__, "job": job, "config": common,
                            "filter_settings": asdict(settings) if settings else None})

    def resolved(self) -> dict[str, Any]:
        """The config as plain data (filter settings included), as saved in ``config.json``."""
        return {"experiment_config": type(self).__name__, **asdict(self)}


def experiment_jobs(cfg: ExperimentConfig, axes: Mapping[str, Sequence[Any]],
                    select: Callable[[dict[str, Any]], dict[str, Any] | None] | None = None
                    ) -> list[Job]:
    """One job per combination of the ``axes`` values (first axis outermost).

    Key ``"filter=sherpa,agent=qlearning,seed=3"``; payload: the coordinates plus
    ``"config"`` (the config object itself); fingerprint: :meth:`ExperimentConfig.job_fingerprint`.
    ``select(coords)`` (optional) returns the coordinates to use (e.g. with an axis that
    does not apply to this combination set to ``"-"``) or None to drop the combination;
    combinations that map to coordinates already taken are dropped.
    """
    names = list(axes)
    jobs = []
    seen: set[str] = set()
    for values in itertools.product(*(axes[n] for n in names)):
        coords: dict[str, Any] = dict(zip(names, values, strict=True))
        if select is not None:
            picked = select(coords)
            if picked is None:
                continue
            coords = picked
        key = ",".join(f"{n}={v}" for n, v in coords.items())
        if key in seen:
            continue
        seen.add(key)
        jobs.append(Job(key, {**coords, "config": cfg}, cfg.job_fingerprint(**coords)))
    return jobs


def run_experiment(cfg: ExperimentConfig, fn: Callable[[dict[str, Any]], dict[str, Any]],
                   axes: Mapping[str, Sequence[Any]], out: str | Path, progress: bool,
                   desc: str,
                   select: Callable[[dict[str, Any]], dict[str, Any] | None] | None = None
                   ) -> tuple[Path, list[dict[str, Any]]]:
    """Run (or resume) the jobs of ``axes`` (``select``: see :func:`experiment_jobs`) into
    ``out`` with ``cfg``'s executor.

    Returns the results folder and the job results in job order; writes the resolved
    config to ``config.json`` once every job has a result.
    """
    cfg.check_filters()
    out_dir = ensure_writable_dir(out)
    jobs = experiment_jobs(cfg, axes, select)
    with make_executor(cfg.executor, cfg.workers) as ex:
        results = run_jobs(fn, jobs, out_dir, ex, progress=progress, desc=desc,
                           on_mismatch=cfg.on_mismatch)  # type: ignore[arg-type]
    atomic_write_json(out_dir / "config.json", cfg.resolved())
    return out_dir, results


#: config field -> ``safe-explore run`` option, for the fields :func:`command_line` always
#: writes (the rest, when they differ from the defaults, as ``--set KEY=VALUE``)
COMMAND_OPTIONS: dict[str, str] = {"agents": "--agent", "filters": "--filters",
                                   "episodes": "--episodes", "seeds": "--seeds"}


def _cli_value(value: Any, one_item_comma: bool = False) -> str:
    """``value`` as ``safe-explore run`` reads it back: lists comma-joined (with
    ``one_item_comma``, a list of one item gets a trailing comma, ``--seeds 5,``: the seed 5,
    not a count), None as ``none``, booleans as ``true``/``false``."""
    if isinstance(value, (tuple, list)):
        items = [_cli_value(v) for v in value]
        return ",".join(items) + ("," if one_item_comma and len(items) == 1 else "")
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def command_line(name: str, cfg: ExperimentConfig) -> str:
    """The ``safe-explore run`` command that reruns ``cfg`` (experiment ``name``): the
    agents, filters, episodes and seeds always, and every other setting that differs from
    the experiment's defaults, a filter's as ``--set filter.field=VALUE``. Only how the run
    is executed (:data:`NOT_IN_FINGERPRINT`) and the results folder are left out; the same
    command gives the same results (``tests/test_report_command.py`` reruns one)."""
    default = type(cfg)()
    parts = [f"safe-explore run {name}"]
    parts += [f"{opt} {shlex.quote(_cli_value(getattr(cfg, f), f == 'seeds'))}"
              for f, opt in COMMAND_OPTIONS.items()]
    for f in dataclasses.fields(cfg):
        if f.name in COMMAND_OPTIONS or f.name in NOT_IN_FINGERPRINT:
            continue
        value, base = getattr(cfg, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            for g in dataclasses.fields(value):
                v = getattr(value, g.name)
                if v != getattr(base, g.name):
                    parts.append(f"--set {shlex.quote(f'{f.name}.{g.name}={_cli_value(v)}')}")
        elif value != base:
            parts.append(f"--set {shlex.quote(f'{f.name}={_cli_value(value)}')}")
    return " ".join(parts)
