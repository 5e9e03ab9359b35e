"""Experiment ``quadrotor-compare``: SHERPA and OptiSHERPA against the competitors.

Filters ``none, penalty, fixed-backup, sherpa, optisherpa`` with Q-learning and random
agents over the same seeds and obstacle layouts (episode ``e`` of seed ``s`` uses layout
seed ``10000·s + e`` for every filter). Same outputs as ``quadrotor-sherpa``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safe_explore.experiments.quadrotor_sherpa import (
    QuadrotorSherpaConfig,
    run_quadrotor_experiment,
)

CLAIMS = """Dissertation's claims (Ch.2): SHERPA is more effective than a competitor method
(a fixed a-priori backup, Hans et al. 2008) on the quadrotor task: it avoids fatal
transitions without a predefined backup policy. Learning from a crash penalty alone does
not prevent crashes during learning. Compare the `fatal_transitions` column with these
claims; `stuck` counts steps where a SHERPA-family filter held no backup."""


@dataclass(frozen=True)
class QuadrotorCompareConfig(QuadrotorSherpaConfig):
    """``quadrotor-sherpa`` settings with every filter and both agents by default."""

    agents: tuple[str, ...] = ("qlearning", "random")
    filters: tuple[str, ...] = ("none", "penalty", "fixed-backup", "sherpa", "optisherpa")
    episodes: int = 100


def run_quadrotor_compare(cfg: QuadrotorCompareConfig, out: str | Path,
                          progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the comparison into ``out``; returns the summary rows."""
    return run_quadrotor_experiment(cfg, out, progress, "quadrotor-compare", CLAIMS)
