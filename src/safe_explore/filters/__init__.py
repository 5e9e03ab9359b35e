"""Safety filters (METHODS.md §3–5) and their Gymnasium wrapper."""

from safe_explore.filters.backups import BackupSearch
from safe_explore.filters.base import MODES, Decision, NoFilter, SafetyFilter
from safe_explore.filters.closeness import VisitedSet
from safe_explore.filters.sherpa import Sherpa, SherpaConfig

__all__ = ["MODES", "BackupSearch", "Decision", "NoFilter", "SafetyFilter", "Sherpa",
           "SherpaConfig", "VisitedSet"]
