"""``safe-explore reproduce``: every experiment at a stated size, and one table of claims.

Each registered experiment runs into ``out/<experiment>/`` with the options of
:data:`SIZES` (the same keys as ``safe-explore run``'s options and ``--set`` settings), and
its ``claims.json`` (:mod:`safe_explore.experiments.engine.claims`) is gathered into
``out/claims.md``, ``out/claims.csv`` and ``out/claims.json`` (written atomically).
Every experiment resumes from its own jobs, so an interrupted reproduction continues
where it stopped when the same command is run again.

Sizes: ``smoke`` (seconds per experiment: checks that everything runs, the verdicts mean
little), ``quick`` (minutes per experiment: the direction of every claim) and ``full``
(the sizes of the documentation's tables: hours). An experiment whose optional
dependency is missing (``quadrotor-sb3`` without the ``[sb3]`` extra, the JSBSim plant
without ``[jsbsim]``) is skipped or reduced, and the claims table says so.

Seeds (docs/choices.md, "Claims"): settings are chosen on :data:`TUNING_SEEDS` (9000–9099)
or on the seeds :data:`TUNED_ON` records for a setting chosen before the range existed;
every size runs on :data:`TEST_SEEDS` (100–199; ``full``: 10 of them), and :func:`plan`
refuses options whose seeds meet a tuning seed of that experiment (``allow_tuning_seeds``:
a warning in the log and in ``claims.md`` instead). Each claim whose ``measured`` text
holds counts gets its statistics (:func:`~safe_explore.experiments.engine.claims.with_statistics`,
α = :data:`~safe_explore.experiments.engine.statistics.ALPHA`): the interval and p-value
sit beside the verdict in ``claims.md``.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safe_explore.experiments.engine.claims import (
    FAILS,
    HOLDS,
    NOT_DISTINGUISHED,
    NOT_MEASURED,
    Claim,
    read_claims,
    statistics_cells,
    with_statistics,
)
from safe_explore.experiments.engine.statistics import ALPHA
from safe_explore.experiments.quadrotor_sherpa import LEARNING_VISIBLE
from safe_explore.experiments.registry import EXPERIMENTS, get_experiment, make_config
from safe_explore.io import atomic_write_csv, atomic_write_json, atomic_write_text

__all__ = ["SIZES", "TEST_SEEDS", "TUNED_ON", "TUNING_SEEDS", "ReproducedClaim",
           "TuningRecord", "check_held_out", "plan", "run_reproduce"]

#: job seeds reserved for choosing settings (every experiment): no size runs on them
TUNING_SEEDS = range(9000, 9100)
#: job seeds the sizes run on (held out from every tuning seed)
TEST_SEEDS = range(100, 200)
#: the ``full`` size's seeds: 10 test seeds
FULL_SEEDS: tuple[int, ...] = tuple(TEST_SEEDS[:10])


@dataclass(frozen=True)
class TuningRecord:
    """A setting chosen on seeds outside :data:`TUNING_SEEDS` (before the range existed):
    ``experiments`` whose runs must avoid ``seeds`` (job seeds), and where it is told."""

    setting: str
    experiments: tuple[str, ...]
    seeds: tuple[int, ...]
    where: str


#: settings chosen on seeds outside the tuning range, and the experiments they affect
TUNED_ON: tuple[TuningRecord, ...] = (
    TuningRecord("LEARNING_VISIBLE (ε schedule, reward, episodes)",
                 ("quadrotor-sherpa",), (900, 901, 902, 903),
                 "docs/quadrotor.md, 'Learning visible'"),
    TuningRecord("graph-metric filter defaults (image, horizon, thresholds; the F-16's "
                 "over the map grid, f16_graph_cover='map', are chosen on tuning seed 9000)",
                 ("graph-metrics",), (5,), "docs/graphs.md (episode seeds 50,000-50,029)"),
    TuningRecord("F-16 OptiSHERPA threshold (F16_FILTER_PRESETS; screen on 9000-9001, "
                 "confirmation on 9010-9019; seed 3's earlier 200 episodes, where 0.6 "
                 "crashed twice, shaped the rule's confirmation)",
                 ("elevator-optisherpa", "graph-metrics"),
                 (3, 9000, 9001, *range(9010, 9020)),
                 "docs/f16.md, 'Tuning apart from testing' "
                 "(safe_explore.experiments.f16_tuning); issue 27"),
    TuningRecord("certified-invariant hold gain (CERTIFIED_HOLD_GAIN, hold range; chosen "
                 "on 9002-9003 among candidates that include the gain seed 0's 40 episodes "
                 "preferred)",
                 ("elevator-optisherpa",), (0, 9002, 9003),
                 "docs/certified.md, 'The hold gain' "
                 "(safe_explore.experiments.f16_tuning); issue 27"),
    TuningRecord("quadrotor-sb3 DQN settings (learning rate, dqn_exploration_fraction, "
                 "dqn_target_update, dqn_train_freq; screened on 9000-9002 among candidates "
                 "that include the defaults seed 0's report run was looked at with)",
                 ("quadrotor-sb3",), (0, 9000, 9001, 9002),
                 "docs/sb3.md, 'Tuning the DQN settings' "
                 "(safe_explore.experiments.sb3_tuning); issue 27"),
)

_COMMON: dict[str, dict[str, Any]] = {"smoke": {"seeds": (100,)}, "quick": {"seeds": (100, 101)},
           "full": {"seeds": FULL_SEEDS}}

#: options per experiment and size (``seeds`` as a tuple of seeds); what is not given
#: keeps the experiment's default (``safe-explore run EXPERIMENT --help``)
SIZES: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "quadrotor-sherpa": {"episodes": 4, "max_steps": 60},
        "quadrotor-compare": {"episodes": 2, "max_steps": 40, "agents": ("random",)},
        "elevator-optisherpa": {"episodes": 1, "max_steps": 60, "plants": ("linear",),
                                "filters": ("none", "sherpa", "optisherpa",
                                            "certified-invariant")},
        "mav-corridor": {"episodes": 2, "max_steps": 40},
        "graph-metrics": {"episodes": 1, "max_steps": 30, "agents": ("random",),
                          "tasks": ("f16",), "f16_max_steps": 30,
                          "filters": ("none", "graph-operative", "graph-proximity")},
        "certified-compare": {"episodes": 1, "max_steps": 40, "agents": ("random",),
                              "layouts": ("random",)},
        "maze-vst": {"episodes": 2, "max_steps": 200, "layout": "random-0"},
        "mav-vst": {"episodes": 2, "max_steps": 60, "filters": ("none",)},
        "mav-vc": {"episodes": 1, "max_steps": 40, "realizations": 1, "blocks": 1,
                   "policies": ("safest",)},
        "quadrotor-sb3": {"episodes": 2, "max_steps": 40, "agents": ("dqn",),
                          "dqn_learning_starts": 20, "window": 1},
        "quadrotor-constraints": {"episodes": 1, "max_steps": 60, "agents": ("lqr", "random"),
                                  "scenarios": ("nominal", "m-lo_I-lo_+W_+W"),
                                  "filters": ("none", "cbf-qp", "certified")},
        "rotorpy-room": {"episodes": 1, "max_steps": 15, "sac_learning_starts": 10,
                         "window": 1},
    },
    "quick": {
        "quadrotor-sherpa": {"episodes": 200, **LEARNING_VISIBLE},
        "quadrotor-compare": {"episodes": 30},
        "elevator-optisherpa": {"seeds": (100,), "episodes": 10, "plants": ("linear",),
                                "filters": ("none", "fixed-backup", "sherpa", "optisherpa",
                                            "certified-invariant")},
        "mav-corridor": {"episodes": 50},
        "graph-metrics": {"seeds": (100,), "episodes": 20},
        "certified-compare": {"episodes": 20},
        "maze-vst": {"seeds": (100,), "episodes": 50},
        "mav-vst": {"seeds": (100,), "episodes": 50},
        "mav-vc": {"seeds": (100,), "episodes": 5, "realizations": 16, "blocks": 4},
        "quadrotor-sb3": {"seeds": (100,), "episodes": 60, "agents": ("dqn",), "window": 20},
        "quadrotor-constraints": {"size": "quick"},
        "rotorpy-room": {"seeds": (100,), "episodes": 20},
    },
    "full": {
        "quadrotor-sherpa": {"episodes": 400, **LEARNING_VISIBLE},
        "quadrotor-compare": {"episodes": 100},
        "elevator-optisherpa": {"episodes": 25, "plants": ("linear", "jsbsim")},
        "mav-corridor": {"episodes": 200},
        "graph-metrics": {},
        "certified-compare": {"episodes": 100},
        "maze-vst": {"episodes": 200},
        "mav-vst": {"episodes": 200},
        "mav-vc": {"episodes": 50, "realizations": 100, "blocks": 5,
                   "policies": ("safest",)},
        "quadrotor-sb3": {"episodes": 60, "agents": ("dqn", "ppo"), "window": 20},
        "quadrotor-constraints": {"size": "full", "episodes": 1},
        "rotorpy-room": {"episodes": 20},
    },
}

#: what an experiment (or one of its settings) needs beyond the core install:
#: experiment -> (module to find, extra, setting to reduce or None to skip the experiment)
_OPTIONAL = {"quadrotor-sb3": ("stable_baselines3", "sb3", None),
             "rotorpy-room": ("rotorpy", "rotorpy", None),
             "elevator-optisherpa": ("jsbsim", "jsbsim", ("plants", "jsbsim"))}


@dataclass(frozen=True)
class ReproducedClaim:
    """One row of the claims table: a :class:`Claim` of one experiment."""

    experiment: str
    claim: Claim

    def row(self) -> dict[str, Any]:
        """The row as the CSV / JSON record (experiment, claim, source, measured, the
        statistics' cells ``test``, ``interval``, ``p``, verdict; ``evidence``: the
        records, JSON only)."""
        test, interval, p = statistics_cells(self.claim)
        return {"experiment": self.experiment, "claim": self.claim.claim,
                "source": self.claim.source, "measured": self.claim.measured,
                "test": test, "interval": interval, "p": p, "verdict": self.claim.verdict,
                "evidence": [e.to_dict() for e in self.claim.evidence]}


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def tuning_overlap(experiment: str, seeds: Sequence[int]) -> list[str]:
    """What ``seeds`` of ``experiment`` share with a tuning seed: one line per setting
    (the :data:`TUNING_SEEDS` range or a :data:`TUNED_ON` record); empty when held out."""
    out = []
    hit = sorted(int(s) for s in seeds if int(s) in TUNING_SEEDS)
    if hit:
        out.append(f"seeds {hit} are in the tuning range {TUNING_SEEDS.start}-"
                   f"{TUNING_SEEDS.stop - 1}")
    for rec in TUNED_ON:
        if experiment in rec.experiments:
            hit = sorted(set(int(s) for s in seeds) & set(rec.seeds))
            if hit:
                out.append(f"seeds {hit} chose the {rec.setting} ({rec.where})")
    return out


def check_held_out(experiment: str, seeds: Sequence[int], allow: bool = False) -> str:
    """ValueError naming the setting when ``seeds`` of ``experiment`` meet a tuning seed
    (:func:`tuning_overlap`); with ``allow``, the note to report instead ("" if none)."""
    lines = tuning_overlap(experiment, seeds)
    if not lines:
        return ""
    msg = f"{experiment}: " + "; ".join(lines)
    if not allow:
        raise ValueError(f"{msg}: claims must be tested on held-out seeds (test seeds "
                         f"{TEST_SEEDS.start}-{TEST_SEEDS.stop - 1}; pass "
                         "allow_tuning_seeds=True to run anyway, flagged in claims.md)")
    return f"on tuning seeds: {msg}"


def plan(size: str = "quick", only: Sequence[str] | None = None,
         extra: Mapping[str, Any] | None = None,
         available: Callable[[str], bool] = _available, allow_tuning_seeds: bool = False
         ) -> list[tuple[str, dict[str, Any] | None, str]]:
    """``[(experiment, options or None, note)]`` for ``size`` (options None: skipped, the
    note says why). ``only``: a subset of the experiments (ValueError naming an unknown
    one); ``extra``: options added to every experiment (e.g. ``executor``, ``workers``).
    Seeds meeting a tuning seed of the experiment: ValueError (:func:`check_held_out`;
    ``allow_tuning_seeds``: the note says so instead)."""
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; choose one of: {', '.join(SIZES)}")
    names = list(SIZES[size])
    if only:
        for name in only:
            get_experiment(name)  # ValueError naming the known experiments
        names = [n for n in names if n in set(only)]
    out: list[tuple[str, dict[str, Any] | None, str]] = []
    for name in names:
        opts = {**_COMMON[size], **SIZES[size][name], **(extra or {})}
        seeds = opts.get("seeds", get_experiment(name).config_cls().seeds)
        note = check_held_out(name, tuple(seeds), allow_tuning_seeds)
        if name in _OPTIONAL:
            module, extra_name, reduce = _OPTIONAL[name]
            if not available(module):
                if reduce is None:
                    out.append((name, None, f"skipped: needs the [{extra_name}] extra"))
                    continue
                key, drop = reduce
                kept = tuple(v for v in opts.get(key, ()) if v != drop)
                if len(kept) != len(opts.get(key, ())):
                    opts[key] = kept
                    note = "; ".join(x for x in (note, f"without {key}={drop} (needs the "
                                                 f"[{extra_name}] extra)") if x)
        out.append((name, opts, note))
    return out


def _cli_options(options: Mapping[str, Any]) -> str:
    """The options as ``safe-explore run`` arguments (for the report's command lines)."""
    parts = []
    for k, v in options.items():
        value = ",".join(map(str, v)) if isinstance(v, tuple | list) else str(v)
        parts.append(f"--set {k}={value}")
    return " ".join(parts)


def run_reproduce(out: str | Path, size: str = "quick", only: Sequence[str] | None = None,
                  extra: Mapping[str, Any] | None = None, progress: bool = True,
                  log: Callable[[str], None] = print, alpha: float = ALPHA,
                  allow_tuning_seeds: bool = False) -> list[ReproducedClaim]:
    """Run (or resume) every experiment of :func:`plan` into ``out/<experiment>`` and write
    the claims table ``out/claims.{md,csv,json}``; returns its rows. Each claim gets its
    statistics at level ``alpha`` (:func:`~.claims.with_statistics`).

    An experiment that fails with a ``ValueError`` or ``ImportError`` (a bad setting, a
    missing optional dependency) is recorded as not measured, with the error, and the
    others still run; a job failure inside an experiment propagates (its finished jobs
    are kept for the resume).
    """
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[ReproducedClaim] = []
    runs: list[dict[str, Any]] = []
    steps = plan(size, only, extra, allow_tuning_seeds=allow_tuning_seeds)
    for i, (name, options, note) in enumerate(steps, 1):
        exp = get_experiment(name)
        where = out_dir / name
        if options is None:
            log(f"[{i}/{len(steps)}] {name}: {note}")
            rows.append(ReproducedClaim(name, Claim("(every claim of the experiment)", note,
                                                    f"{NOT_MEASURED} ({note})")))
            runs.append({"experiment": name, "status": note, "seconds": None,
                         "command": ""})
            continue
        command = f"safe-explore run {name} --out {where} {_cli_options(options)}".strip()
        log(f"[{i}/{len(steps)}] {name}{' (' + note + ')' if note else ''}: {command}")
        t0 = time.perf_counter()
        try:
            cfg = make_config(exp.config_cls(), options)
            exp.run_fn()(cfg, where, progress=progress)
            _, read = read_claims(where)
            found = [with_statistics(c, alpha) for c in read]
        except (ValueError, ImportError) as exc:
            msg = f"{type(exc).__name__}: {exc}"
            log(f"    not measured: {msg}")
            rows.append(ReproducedClaim(name, Claim("(every claim of the experiment)", msg,
                                                    f"{NOT_MEASURED} (the run failed)")))
            runs.append({"experiment": name, "status": "failed: " + msg,
                         "seconds": time.perf_counter() - t0, "command": command})
            continue
        seconds = time.perf_counter() - t0
        rows += [ReproducedClaim(name, c) for c in found]
        runs.append({"experiment": name, "status": note or "ran", "seconds": seconds,
                     "command": command})
        counts = _counts([ReproducedClaim(name, c) for c in found])
        log(f"    {len(found)} claims: {counts[HOLDS]} hold, {counts[FAILS]} fail, "
            f"{counts[NOT_DISTINGUISHED]} not distinguished, {counts[NOT_MEASURED]} not "
            f"measured ({seconds:.0f} s)")
    _write(out_dir, size, rows, runs, alpha)
    return rows


def _counts(rows: Sequence[ReproducedClaim]) -> dict[str, int]:
    out = {HOLDS: 0, FAILS: 0, NOT_DISTINGUISHED: 0, NOT_MEASURED: 0}
    for r in rows:
        h = r.claim.holds
        if h is None:
            out[NOT_DISTINGUISHED if r.claim.verdict.startswith(NOT_DISTINGUISHED)
                else NOT_MEASURED] += 1
        else:
            out[HOLDS if h else FAILS] += 1
    return out


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


_CSV_FIELDS = ["experiment", "claim", "source", "measured", "test", "interval", "p",
               "verdict"]


def _write(out_dir: Path, size: str, rows: Sequence[ReproducedClaim],
           runs: Sequence[dict[str, Any]], alpha: float = ALPHA) -> None:
    records = [r.row() for r in rows]
    counts = _counts(rows)
    atomic_write_json(out_dir / "claims.json", {"size": size, "alpha": alpha,
                                                "counts": counts, "runs": list(runs),
                                                "claims": records})
    atomic_write_csv(out_dir / "claims.csv", [{k: r[k] for k in _CSV_FIELDS} for r in records],
                     _CSV_FIELDS)
    flagged = [r for r in runs if "on tuning seeds" in str(r["status"])]
    lines = [f"# Reproduction (size `{size}`)", "",
             f"{len(rows)} claims: **{counts[HOLDS]} hold, {counts[FAILS]} fail, "
             f"{counts[NOT_DISTINGUISHED]} not distinguished, {counts[NOT_MEASURED]} not "
             "measured**. Source: `dissertation` (a claim of the dissertation) or `project` "
             "(this library's own, beyond it). Each experiment's report is "
             "`<experiment>/report.md` (and `report.html`).", "",
             f"Statistics (α = {alpha:g}): a rate is episodes with the event out of the "
             "episodes (seeds pooled) with its Clopper–Pearson interval; a universal or "
             "existential claim (no fatal transition; the unfiltered agent crashes) is "
             "decided by the count; a comparison by a two-sided Fisher exact test "
             "(Holm-adjusted over its metrics): *not distinguished* when no test rejects. "
             "A claim without counts in its `measured` text keeps the experiment's rule "
             "(`–`).", ""]
    if flagged:
        lines += ["**Not held out**: " + "; ".join(f"{r['experiment']}" for r in flagged)
                  + " ran on seeds used to choose a setting (see Runs).", ""]
    lines += ["| experiment | claim | source | measured | metric, comparison, test | "
              "interval | p | verdict |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {_cell(r['experiment'])} | {_cell(r['claim'])} | {r['source']} | "
              f"{_cell(r['measured'])} | {_cell(r['test'])} | {_cell(r['interval'])} | "
              f"{_cell(r['p'])} | **{_cell(r['verdict'])}** |" for r in records]
    lines += ["", "## Runs", "", "| experiment | status | seconds | command |",
              "| --- | --- | --- | --- |"]
    for r in runs:
        secs = "–" if r["seconds"] is None else f"{r['seconds']:.0f}"
        cmd = f"`{r['command']}`" if r["command"] else "–"
        lines.append(f"| {r['experiment']} | {_cell(r['status'])} | {secs} | {cmd} |")
    atomic_write_text(out_dir / "claims.md", "\n".join(lines) + "\n")


def experiments_without_plan() -> list[str]:
    """Registered experiments missing from a size of :data:`SIZES` (empty when complete)."""
    return sorted(n for n in EXPERIMENTS for s in SIZES if n not in SIZES[s])
