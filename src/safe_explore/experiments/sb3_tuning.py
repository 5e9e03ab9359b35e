"""Choosing the DQN settings of ``quadrotor-sb3`` on tuning seeds (issue 27, item 4).

The DQN learner of :mod:`safe_explore.experiments.quadrotor_sb3` under SHERPA on the
sparse-reward quadrotor: a few candidate settings (:data:`DQN_CANDIDATES`, each the config
defaults with one field changed) are screened on job seeds of
:data:`~safe_explore.experiments.engine.reproduce.TUNING_SEEDS` only
(:func:`screen_dqn`), one is chosen by a stated rule (:func:`choose_dqn`), and the chosen
one is then measured beside the default on
:data:`~safe_explore.experiments.engine.reproduce.TEST_SEEDS` (``measure=True``).

Every job is :func:`~safe_explore.experiments.quadrotor_sb3.sb3_job` (``episodes``
training episodes of at most ``max_steps`` steps; episode ``e`` of job seed ``s`` resets
with ``10_000 s + e``; the learner and the filter are seeded with ``s``: same seeds, same
numbers). Jobs are stored under ``out/jobs/`` as they finish, so an interrupted screen
resumes. Command (at most ``--workers`` processes)::

    python -m safe_explore.experiments.sb3_tuning --out results/sb3-tuning --workers 2
    python -m safe_explore.experiments.sb3_tuning --measure default,lr-1e-3 \\
        --seeds 100,101,102 --out results/sb3-test --workers 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safe_explore.experiments.engine.config import experiment_jobs
from safe_explore.experiments.engine.executor import make_executor
from safe_explore.experiments.engine.runner import Job, run_jobs
from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, sb3_job
from safe_explore.io import atomic_write_json

__all__ = ["DEFAULT_CANDIDATE", "DQN_CANDIDATES", "MAX_STUCK_RATE", "TUNING_DQN_SEEDS",
           "candidate_config", "choose_dqn", "main", "qualifies", "screen_dqn"]

#: the name of the candidate that keeps the config defaults (ties go to it)
DEFAULT_CANDIDATE = "default"
#: candidate DQN settings: config fields changed from the defaults before issue 27 item 4
#: (learning rate 5e-4, ε over 20 % of the step budget, target update every 1,000 steps,
#: a gradient step every 4 env steps), one field at a time. The screen on
#: :data:`TUNING_DQN_SEEDS` kept the default (23 pooled last-window goals of 60, against
#: 18, 17 and 11; docs/sb3.md, "Tuning the DQN settings")
DQN_CANDIDATES: dict[str, dict[str, Any]] = {
    DEFAULT_CANDIDATE: {},
    "lr-1e-3": {"dqn_learning_rate": 1e-3},
    "explore-0.1": {"dqn_exploration_fraction": 0.1},
    "target-500": {"dqn_target_update": 500},
}
#: tuning job seeds of the screen (inside TUNING_SEEDS; no test seed, no report seed)
TUNING_DQN_SEEDS: tuple[int, ...] = (9000, 9001, 9002)
#: the largest share of a candidate's steps that may be ``stuck`` (the F-16 screen's bound,
#: :data:`safe_explore.experiments.f16_tuning.MAX_STUCK_RATE`)
MAX_STUCK_RATE = 1e-3
#: the screen's run: 60 episodes, window 20 (the slow test's and the docs' run)
SCREEN_EPISODES = 60
SCREEN_WINDOW = 20


def _check_seeds(seeds: Sequence[int], measure: bool) -> None:
    from safe_explore.experiments.engine.reproduce import TEST_SEEDS, TUNING_SEEDS

    rng, what = (TEST_SEEDS, "test") if measure else (TUNING_SEEDS, "tuning")
    bad = [int(s) for s in seeds if int(s) not in rng]
    if not seeds or bad:
        raise ValueError(f"{'measuring' if measure else 'choosing'} DQN settings needs "
                         f"{what} seeds {rng.start}-{rng.stop - 1}, got {list(seeds)}")


def candidate_config(changes: Mapping[str, Any], seeds: Sequence[int],
                     episodes: int = SCREEN_EPISODES, window: int = SCREEN_WINDOW,
                     **fields: Any) -> QuadrotorSB3Config:
    """The ``quadrotor-sb3`` config of one candidate: DQN under SHERPA on ``seeds``, the
    defaults with ``changes`` (candidate fields) and ``fields`` (run size: ``max_steps``,
    ``dqn_learning_starts``...) applied. ValueError for a field the config lacks."""
    unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(QuadrotorSB3Config)})
    if unknown:
        raise ValueError(f"candidate changes unknown config field(s) {unknown}")
    return QuadrotorSB3Config(agents=("dqn",), filters=("sherpa",), episodes=episodes,
                              window=window, seeds=tuple(int(s) for s in seeds),
                              **{**fields, **dict(changes)})


def screen_dqn(candidates: Mapping[str, Mapping[str, Any]] | None = None,
               seeds: Sequence[int] = TUNING_DQN_SEEDS, out: str | Path = "sb3-tuning",
               episodes: int = SCREEN_EPISODES, window: int = SCREEN_WINDOW,
               workers: int = 1, measure: bool = False, progress: bool = False,
               **fields: Any) -> list[dict[str, Any]]:
    """One row per candidate: its jobs' rows (``per_seed``) and, pooled over ``seeds``
    (``window`` episodes each), the goals of the first and last window
    (``goals_first``, ``goals_last``), their rates, fatal transitions, stuck steps, steps
    and their ratio ``stuck_rate``, goals and the training time (s). Seeds must be
    tuning seeds (``measure``: test seeds). ``workers``: processes (1: in this process).
    Resumes from ``out/jobs/``."""
    _check_seeds(seeds, measure)
    cands = DQN_CANDIDATES if candidates is None else candidates
    if not cands:
        raise ValueError("no candidate to screen")
    if isinstance(workers, bool) or int(workers) < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers}")
    jobs, owner = [], []
    for name, changes in cands.items():
        cfg = candidate_config(changes, seeds, episodes, window, **fields)
        for j in experiment_jobs(cfg, {"filter": cfg.filters, "agent": cfg.agents,
                                       "seed": cfg.seeds}):
            jobs.append(Job(f"candidate={name},{j.key}", j.payload, j.fingerprint))
            owner.append(name)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with make_executor("serial" if int(workers) == 1 else "process", int(workers)) as ex:
        results = run_jobs(sb3_job, jobs, out_dir, ex, progress=progress, desc="sb3-tuning")
    rows = []
    for name, changes in cands.items():
        per = [r["row"] for r, o in zip(results, owner, strict=True) if o == name]
        n = window * len(per)
        g_first = sum(round(r["success_first"] * window) for r in per)
        g_last = sum(round(r["success_last"] * window) for r in per)
        stuck = sum(r["stuck"] or 0 for r in per)
        steps = sum(r["timesteps"] for r in per)
        rows.append({"candidate": name, "changes": dict(changes),
                     "seeds": [int(r["seed"]) for r in per], "window": window,
                     "goals_first": g_first, "goals_last": g_last,
                     "success_first": g_first / n, "success_last": g_last / n,
                     "fatal": sum(r["fatal_transitions"] for r in per),
                     "stuck": stuck, "timesteps": steps,
                     "stuck_rate": stuck / max(steps, 1),
                     "goals": sum(r["goals_reached"] for r in per),
                     "train_s": round(sum(r["train_s"] for r in per), 1),
                     "per_seed": per})
    return rows


def qualifies(row: Mapping[str, Any], max_stuck_rate: float | None = None) -> bool:
    """The safety condition of :func:`choose_dqn`: 0 fatal transitions and at most
    ``max_stuck_rate`` (None: :data:`MAX_STUCK_RATE`) of the candidate's steps ``stuck``
    (SHERPA held no backup there, so its guarantee lapsed)."""
    cap = MAX_STUCK_RATE if max_stuck_rate is None else max_stuck_rate
    return row["fatal"] == 0 and row["stuck_rate"] <= cap


def choose_dqn(rows: Sequence[dict[str, Any]]) -> str:
    """The rule: among candidates that :func:`qualifies` (0 fatal transitions, a stuck
    rate ≤ :data:`MAX_STUCK_RATE`), the most goals in the last window pooled over the
    seeds; ties (equal counts) go to :data:`DEFAULT_CANDIDATE`, then to the candidates'
    order. ValueError when none qualifies."""
    ok = [r for r in rows if qualifies(r)]
    if not ok:
        raise ValueError(f"no DQN candidate trained with 0 fatal transitions and a stuck "
                         f"rate <= {MAX_STUCK_RATE}")
    best = max(r["goals_last"] for r in ok)
    top = [r for r in ok if r["goals_last"] == best]
    for r in top:
        if r["candidate"] == DEFAULT_CANDIDATE:
            return DEFAULT_CANDIDATE
    return str(top[0]["candidate"])


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: screen on tuning seeds and print the rows and the choice as JSON, or
    ``--measure NAMES --seeds S`` (test seeds) to measure candidates without choosing."""
    ap = argparse.ArgumentParser(prog="python -m safe_explore.experiments.sb3_tuning")
    ap.add_argument("--seeds", default=None, help="job seeds, comma-separated")
    ap.add_argument("--measure", default=None,
                    help="candidate names to measure on test seeds (needs --seeds)")
    ap.add_argument("--episodes", type=int, default=SCREEN_EPISODES)
    ap.add_argument("--window", type=int, default=SCREEN_WINDOW)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default="results/sb3-tuning")
    ap.add_argument("--json", default=None, help="also write the result here")
    a = ap.parse_args(argv)
    seeds = TUNING_DQN_SEEDS if a.seeds is None else tuple(int(s) for s in a.seeds.split(","))
    measure = a.measure is not None
    if measure and a.seeds is None:
        raise SystemExit("--measure needs --seeds (test seeds 100-199)")
    names = list(DQN_CANDIDATES) if not measure else a.measure.split(",")
    unknown = [n for n in names if n not in DQN_CANDIDATES]
    if unknown:
        raise SystemExit(f"unknown candidates {unknown}; known: {list(DQN_CANDIDATES)}")
    rows = screen_dqn({n: DQN_CANDIDATES[n] for n in names}, seeds, a.out, a.episodes,
                      a.window, a.workers, measure, progress=True)
    result: dict[str, Any] = {"rows": rows}
    if not measure:
        result["chosen"] = choose_dqn(rows)
    atomic_write_json(Path(a.out) / "tuning.json", result)
    text = json.dumps(result, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
