"""safe-explore: safe online robust exploration for RL control of UAVs.

Implements the methods of Mannucci (2017), as specified in ``docs/methods.md``: bounding
models over boxes, risk perception, the SHERPA safety filter, and the dissertation's tasks
as Gymnasium environments (registered on import under ``safe_explore/…``).
"""

from safe_explore import envs  # noqa: F401  (registers the environments)
from safe_explore.boxes import Box
from safe_explore.interval import Interval
from safe_explore.models import (
    BoundingModel,
    IntervalArithmeticModel,
    LinearIntervalModel,
    check_bounding_model,
)
from safe_explore.perception import Grid, KnowledgeMap, RangeSensor

__version__ = "0.1.0"

__all__ = [
    "BoundingModel",
    "Box",
    "Grid",
    "Interval",
    "IntervalArithmeticModel",
    "KnowledgeMap",
    "LinearIntervalModel",
    "RangeSensor",
    "__version__",
    "check_bounding_model",
]
