"""Bounding models: sound box over-approximations of uncertain dynamics (docs/methods.md §2)."""

from safe_explore.models.base import BoundingModel
from safe_explore.models.check import BoundingCheckReport, check_bounding_model
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.nonlinear import IntervalArithmeticModel

__all__ = [
    "BoundingCheckReport",
    "BoundingModel",
    "IntervalArithmeticModel",
    "LinearIntervalModel",
    "check_bounding_model",
]
