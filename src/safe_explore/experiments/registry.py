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
from typing import Any


@dataclass(frozen=True)
class Experiment:
    """An experiment: its name, config class and run function (``module:attr`` paths)."""

    name: str
    module: str
    config: str
    run: str
    summary: str

    def config_cls(self) -> type:
        return getattr(importlib.import_module(self.module), self.config)

    def run_fn(self) -> Callable[..., list[dict[str, Any]]]:
        return getattr(importlib.import_module(self.module), self.run)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in [
        Experiment("quadrotor-sherpa", "safe_explore.experiments.quadrotor_sherpa",
                   "QuadrotorSherpaConfig", "run_quadrotor_sherpa",
                   "agents learning Quadrotor2D-v0 with and without SHERPA"),
        Experiment("quadrotor-compare", "safe_explore.experiments.quadrotor_compare",
                   "QuadrotorCompareConfig", "run_quadrotor_compare",
                   "none / penalty / fixed-backup / SHERPA / OptiSHERPA on Quadrotor2D-v0"),
        Experiment("elevator-optisherpa", "safe_explore.experiments.elevator_optisherpa",
                   "ElevatorConfig", "run_elevator_optisherpa",
                   "SHERPA vs OptiSHERPA on F16Altitude-v0 (linear and JSBSim plants)"),
        Experiment("mav-corridor", "safe_explore.experiments.mav_corridor", "MAVCorridorConfig",
                   "run_mav_corridor",
                   "Q-learning in MAVCorridor-v0 with and without the graph shield"),
    ]
}


def get_experiment(name: str) -> Experiment:
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of: "
                         f"{', '.join(sorted(EXPERIMENTS))}")
    return EXPERIMENTS[name]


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


def make_config(config_cls: type, options: Mapping[str, Any]) -> Any:
    """Build ``config_cls`` from ``options`` (unknown keys and bad types are errors)."""
    hints = typing.get_type_hints(config_cls)
    fields = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise ValueError(f"unknown setting {unknown[0]!r}; known settings: "
                         f"{', '.join(sorted(fields))}")
    return config_cls(**{k: _convert(k, v, hints[k]) for k, v in options.items()})


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Options from a ``.toml`` or ``.json`` file (a flat table of config fields)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read config file '{p}': {exc.strerror}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"malformed config file '{p}': {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file '{p}' must hold a table of settings")
    return data
