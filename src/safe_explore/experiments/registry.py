"""Registry of experiments and conversion of user options into typed configs.

Each experiment is a library function ``run(config, out, progress) -> rows`` taking a
frozen config dataclass; the CLI looks experiments up here by name. Options from the
command line or from a TOML/JSON config file are checked against the dataclass fields:
unknown keys and values of the wrong type raise ``ValueError`` naming the key.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safe_explore.io import CorruptFileError

if TYPE_CHECKING:
    from safe_explore.experiments.engine.config import ExperimentConfig


@dataclass(frozen=True)
class Experiment:
    """An experiment: its name, config class and run function (``module:attr`` paths)."""

    name: str
    module: str
    config: str
    run: str
    summary: str

    def config_cls(self) -> type[ExperimentConfig]:
        """The experiment's config class (imports its module)."""
        return getattr(importlib.import_module(self.module), self.config)

    def run_fn(self) -> Callable[..., list[dict[str, Any]]]:
        """The experiment's run function (imports its module)."""
        return getattr(importlib.import_module(self.module), self.run)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in [
        Experiment("quadrotor-sherpa", "safe_explore.experiments.quadrotor_sherpa",
                   "QuadrotorSherpaConfig", "run_quadrotor_sherpa",
                   "agents learning Quadrotor2D-v0 with and without SHERPA"),
        Experiment("quadrotor-sb3", "safe_explore.experiments.quadrotor_sb3",
                   "QuadrotorSB3Config", "run_quadrotor_sb3",
                   "Stable-Baselines3 DQN / PPO / MaskablePPO on Quadrotor2D-v0 (sparse "
                   "reward) with and without filters, learning from the executed action "
                   "(needs the [sb3] extra)"),
        Experiment("quadrotor-compare", "safe_explore.experiments.quadrotor_compare",
                   "QuadrotorCompareConfig", "run_quadrotor_compare",
                   "none / penalty / fixed-backup / SHERPA / OptiSHERPA on Quadrotor2D-v0"),
        Experiment("elevator-optisherpa", "safe_explore.experiments.elevator_optisherpa",
                   "ElevatorConfig", "run_elevator_optisherpa",
                   "SHERPA vs OptiSHERPA on F16Altitude-v0 (linear and JSBSim plants)"),
        Experiment("mav-corridor", "safe_explore.experiments.mav_corridor", "MAVCorridorConfig",
                   "run_mav_corridor",
                   "Q-learning in MAVCorridor-v0 with and without the graph shield"),
        Experiment("graph-metrics", "safe_explore.experiments.graph_metrics",
                   "GraphMetricsConfig", "run_graph_metrics",
                   "operative / proximity graph-metric filters vs SHERPA, OptiSHERPA on the "
                   "quadrotor and F-16 tasks"),
        Experiment("certified-compare", "safe_explore.experiments.certified_compare",
                   "CertifiedCompareConfig", "run_certified_compare",
                   "the certified filter vs SHERPA, OptiSHERPA on random and edge-of-bounds "
                   "quadrotor scenarios, discrete and continuous actions, with random, "
                   "sticky and adversarial agents"),
        Experiment("mav-vst", "safe_explore.experiments.mav_vst", "MAVVSTConfig",
                   "run_mav_vst",
                   "flat Q-learning vs a hierarchy with and without Virtual Safety Training "
                   "(and under SHERPA) in ClutteredMAV-v0"),
        Experiment("maze-vst", "safe_explore.experiments.maze_vst", "MazeVSTConfig",
                   "run_maze_vst",
                   "flat Q-learning vs a hierarchy with and without Virtual Safety Training "
                   "in ParrRussellMaze-v0 (classic and fatal collisions)"),
        Experiment("mav-vc", "safe_explore.experiments.mav_vc", "MAVVCConfig", "run_mav_vc",
                   "vertex-classification controllers (safest, goal-directed) on "
                   "ClutteredMAV-v0 over model realizations x obstacle dispositions"),
        Experiment("quadrotor-constraints", "safe_explore.experiments.quadrotor_constraints",
                   "QuadrotorConstraintsConfig", "run_quadrotor_constraints",
                   "none / CBF-QP / backup-CBF / MPSC / SHERPA / certified on the planar "
                   "quadrotor's constrained figure-8 (LQR, random, PPO and SAC agents; "
                   "nominal parameters and the vertices of the declared bounds)"),
        Experiment("rotorpy-room", "safe_explore.experiments.rotorpy_room",
                   "RotorpyRoomSACConfig", "run_rotorpy_sac",
                   "Stable-Baselines3 SAC learning in the rotorpy Crazyflie room "
                   "(RotorpyRoomContinuous-v0) under SHERPA and unfiltered, learning from "
                   "the executed setpoint (needs the [rotorpy] and [sb3] extras)"),
    ]
}


def get_experiment(name: str) -> Experiment:
    """The registered experiment ``name`` (ValueError naming the known ones)."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of: "
                         f"{', '.join(sorted(EXPERIMENTS))}")
    return EXPERIMENTS[name]


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is tuple:
        return f"list of {_type_name(args[0]) if args else 'str'}"
    if origin is typing.Union or (origin is not None and type(None) in args):
        inner = [a for a in args if a is not type(None)]
        return f"{_type_name(inner[0])} or none"
    return getattr(annotation, "__name__", str(annotation))


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) if value else "(empty)"
    return "none" if value is None else str(value)


def experiment_help(name: str) -> str:
    """What ``safe-explore run NAME --help`` prints after the common options: the
    experiment's summary, its filters and agents, and every setting with its type and
    default (a filter's settings as ``filter.field``), as ``--set KEY=VALUE`` takes them."""
    exp = get_experiment(name)
    cls = exp.config_cls()
    cfg = cls()
    from safe_explore.agents import AGENT_NAMES

    doc = (importlib.import_module(exp.module).__doc__ or "").strip().split("\n\n")[0]
    lines = [f"{exp.name}: {exp.summary}", "", doc, "",
             f"filters (--filters): {', '.join(cls.FILTER_NAMES)}",
             f"agents (--agent): {', '.join(cls.AGENT_CHOICES or AGENT_NAMES)}",
             f"jobs: one per combination of {', '.join(cls.JOB_AXES)}", "",
             "settings (--set KEY=VALUE, or a --config file), with their defaults:"]
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            sub_hints = typing.get_type_hints(type(value))
            for g in dataclasses.fields(value):
                lines.append(f"  {f.name}.{g.name} ({_type_name(sub_hints[g.name])}) = "
                             f"{_show(getattr(value, g.name))}")
        else:
            lines.append(f"  {f.name} ({_type_name(hints[f.name])}) = {_show(value)}")
    return "\n".join(lines) + "\n"


def _convert(key: str, value: Any, annotation: Any) -> Any:
    """Coerce a CLI string or a parsed file value to the field's annotated type."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Union or (origin is not None and type(None) in args):
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(key, value, inner[0])
    if origin is tuple:
        items = value.split(",") if isinstance(value, str) else value
        if isinstance(value, str) and len(items) > 1 and items[-1].strip() == "":
            items = items[:-1]  # "5," is the list of the one item 5
        if not isinstance(items, list | tuple):
            raise ValueError(f"setting {key!r} expects a list, got {value!r}")
        elem = args[0] if args else str
        return tuple(_convert(key, v.strip() if isinstance(v, str) else v, elem) for v in items)
    try:
        if annotation is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                return value.lower() in ("true", "1", "yes")
            return bool(value)
        if annotation is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        if annotation is float:
            return float(value)
        if annotation is str:
            if not isinstance(value, str):
                raise ValueError
            return value
    except (TypeError, ValueError):
        name = getattr(annotation, "__name__", str(annotation))
        raise ValueError(f"setting {key!r} expects {name}, got {value!r}") from None
    return value


def _nested_default(config_cls: type, name: str) -> Any:
    """Default value of the dataclass-typed field ``name`` of ``config_cls``."""
    f = next(f for f in dataclasses.fields(config_cls) if f.name == name)
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _build(cls: type, options: Mapping[str, Any], base: Any, prefix: str) -> Any:
    """``cls`` from ``options`` (over the instance ``base`` when given), keys named with
    ``prefix`` in errors; dataclass-typed fields take nested options."""
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    nested_fields = {k for k in fields if dataclasses.is_dataclass(hints[k])}
    flat: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in options.items():
        head, dot, rest = str(key).partition(".")
        head = head.replace("-", "_") if head.replace("-", "_") in nested_fields else head
        if head not in fields:
            known = ", ".join(sorted(fields))
            raise ValueError(f"unknown setting {prefix + head!r}; known settings: {known}")
        if dot or (head in nested_fields and isinstance(value, Mapping)):
            if head not in nested_fields:
                raise ValueError(f"setting {prefix + head!r} has no sub-settings "
                                 f"(got {prefix + str(key)!r})")
            nested.setdefault(head, {}).update({rest: value} if dot else dict(value))
        elif head in nested_fields:
            raise ValueError(f"setting {prefix + head!r} is a table of settings: set its "
                             f"fields as {prefix + head}.NAME=VALUE")
        else:
            flat[head] = _convert(prefix + head, value, hints[head])
    for head, sub in nested.items():
        sub_base = getattr(base, head) if base is not None else _nested_default(cls, head)
        flat[head] = _build(hints[head], sub, sub_base, f"{prefix}{head}.")
    try:
        if base is not None:
            return dataclasses.replace(base, **flat)
        return cls(**flat)
    except (TypeError, ValueError) as exc:
        where = f" {prefix[:-1]!r}" if prefix else ""
        raise ValueError(f"bad setting{where}: {exc}") from None


def make_config(config_cls: type, options: Mapping[str, Any]) -> Any:
    """Build ``config_cls`` from ``options`` (unknown keys and bad types are errors).

    Dataclass-typed fields (a filter's settings) take dotted keys (``"sherpa.horizon"``,
    ``"fixed-backup.horizon"``) or a nested table (TOML ``[sherpa]``); unset fields keep
    their defaults (the task's preset). Every check runs here, before any job starts.
    """
    return _build(config_cls, options, None, "")


#: config file suffixes :func:`load_config_file` reads
CONFIG_SUFFIXES = (".toml", ".json")


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Options from a ``.toml`` or ``.json`` file (a table of config fields; a filter's
    settings as a sub-table, e.g. ``[sherpa]`` with ``horizon = 30``).

    Every problem is a ``ValueError`` naming the file (a
    :class:`~safe_explore.io.CorruptFileError` for a file that is truncated, malformed,
    not UTF-8 or not a table): unreadable, another suffix, bad syntax.
    """
    p = Path(path)
    if p.suffix.lower() not in CONFIG_SUFFIXES:
        raise ValueError(f"config file '{p}': unknown type {p.suffix or '(no suffix)'!r}; "
                         f"use one of {', '.join(CONFIG_SUFFIXES)}")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read config file '{p}': {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CorruptFileError(p, f"config file is not UTF-8 text (byte {exc.start})"
                               ) from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CorruptFileError(p, f"malformed config file: {exc}") from None
    except RecursionError:
        raise CorruptFileError(p, "malformed config file: nests too deeply") from None
    if not isinstance(data, dict):
        raise CorruptFileError(p, "config file must hold a table of settings")
    return data
