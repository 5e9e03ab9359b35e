"""safe-explore: safe online robust exploration for RL control of UAVs.

Implements the methods of Mannucci (2017), as specified in ``docs/methods.md``: bounding
models over boxes, risk perception, safety filters (SHERPA, OptiSHERPA, graph shields), and
the dissertation's tasks as Gymnasium environments.

Importing the package is cheap: the names below load on first use, and the environments
are registered with Gymnasium (as ``safe_explore/…``) when :mod:`safe_explore.envs` is
imported (``import safe_explore.envs`` or ``gymnasium.make("safe_explore.envs:safe_explore/
Quadrotor2D-v0")``), so that the geometry, model and graph layers never pull in Gymnasium.
"""

from __future__ import annotations

import importlib
from typing import Any

from safe_explore._version import __version__

#: public name -> module that defines it (loaded lazily, PEP 562)
_LAZY = {
    "Box": "safe_explore.boxes",
    "Interval": "safe_explore.interval",
    "Grid": "safe_explore.geometry",
    "BoundingModel": "safe_explore.models",
    "IntervalArithmeticModel": "safe_explore.models",
    "LinearIntervalModel": "safe_explore.models",
    "check_bounding_model": "safe_explore.models",
    "KnowledgeMap": "safe_explore.perception",
    "RangeSensor": "safe_explore.perception",
    "SafetySpec": "safe_explore.spec",
}

__all__ = [*sorted(_LAZY), "__version__"]


#: subpackages reachable as attributes (``safe_explore.envs`` after ``import safe_explore``)
_SUBPACKAGES = ("agents", "envs", "experiments", "filters", "geometry", "graphs", "models",
                "perception")


def __getattr__(name: str) -> Any:
    if name in _SUBPACKAGES:
        return importlib.import_module(f"safe_explore.{name}")
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'safe_explore' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
