"""Safety filters (SHERPA, OptiSHERPA, baselines, graph shields) and their Gymnasium wrapper."""

from safe_explore.filters.base import MODES, Decision, NoFilter, SafetyFilter
from safe_explore.filters.baselines import (
    FixedBackupConfig,
    FixedBackupFilter,
    PenaltyConfig,
    PenaltyFilter,
)
from safe_explore.filters.catalogue import (
    FILTER_CATALOGUE,
    GUARANTEE_LEVELS,
    FilterCard,
    UnguaranteedFilterWarning,
)
from safe_explore.filters.factory import (
    CONTINUOUS_FILTER_NAMES,
    FILTER_CONFIGS,
    FILTER_NAMES,
    filter_settings,
    make_filter,
)
from safe_explore.filters.sherpa.backups import BackupSearch
from safe_explore.filters.sherpa.closeness import VisitedSet
from safe_explore.filters.sherpa.metrics import MarginMetric
from safe_explore.filters.sherpa.optisherpa import OptiSherpa, OptiSherpaConfig
from safe_explore.filters.sherpa.sherpa import Sherpa, SherpaConfig
from safe_explore.filters.shields.graph_metric import GraphMetricConfig, GraphMetricFilter
from safe_explore.filters.shields.graph_shield import GraphShield
from safe_explore.filters.shields.preview_shield import PreviewGraphShield
from safe_explore.filters.wrapper import SafetyFilterWrapper

__all__ = [
    "FILTER_CATALOGUE",
    "FilterCard",
    "GUARANTEE_LEVELS",
    "UnguaranteedFilterWarning",
    "CONTINUOUS_FILTER_NAMES",
    "FILTER_CONFIGS",
    "FixedBackupConfig",
    "PenaltyConfig",
    "filter_settings",
    "BackupSearch",
    "Decision",
    "FILTER_NAMES",
    "FixedBackupFilter",
    "GraphMetricConfig",
    "GraphMetricFilter",
    "GraphShield",
    "MODES",
    "MarginMetric",
    "NoFilter",
    "OptiSherpa",
    "OptiSherpaConfig",
    "PenaltyFilter",
    "PreviewGraphShield",
    "SafetyFilter",
    "SafetyFilterWrapper",
    "Sherpa",
    "SherpaConfig",
    "VisitedSet",
    "make_filter",
]
