"""Competitor baselines with the filter interface: the crash-penalty learner
(:mod:`.penalty`) and the a-priori backup controller (:mod:`.fixed_backup`)."""

from safe_explore.filters.baselines.fixed_backup import FixedBackupConfig, FixedBackupFilter
from safe_explore.filters.baselines.penalty import PenaltyConfig, PenaltyFilter

__all__ = ["FixedBackupConfig", "FixedBackupFilter", "PenaltyConfig", "PenaltyFilter"]
