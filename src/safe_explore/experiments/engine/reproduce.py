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
    NOT_MEASURED,
    Claim,
    read_claims,
)
from safe_explore.experiments.quadrotor_sherpa import LEARNING_VISIBLE
from safe_explore.experiments.registry import EXPERIMENTS, get_experiment, make_config
from safe_explore.io import atomic_write_csv, atomic_write_json, atomic_write_text

__all__ = ["SIZES", "ReproducedClaim", "plan", "run_reproduce"]

_COMMON = {"smoke": {"seeds": (0,)}, "quick": {}, "full": {}}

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
    },
    "quick": {
        "quadrotor-sherpa": {"episodes": 200, "seeds": (0, 1), **LEARNING_VISIBLE},
        "quadrotor-compare": {"episodes": 30, "seeds": (0, 1)},
        "elevator-optisherpa": {"episodes": 10, "seeds": (0,), "plants": ("linear",),
                                "filters": ("none", "fixed-backup", "sherpa", "optisherpa",
                                            "certified-invariant")},
        "mav-corridor": {"episodes": 50, "seeds": (0, 1)},
        "graph-metrics": {"episodes": 20, "seeds": (0,)},
        "certified-compare": {"episodes": 20, "seeds": (0, 1)},
        "maze-vst": {"episodes": 50, "seeds": (0,)},
        "mav-vst": {"episodes": 50, "seeds": (0,)},
        "mav-vc": {"episodes": 5, "realizations": 16, "blocks": 4},
        "quadrotor-sb3": {"episodes": 60, "seeds": (0,), "agents": ("dqn",),
                          "window": 20},
    },
    "full": {
        "quadrotor-sherpa": {"episodes": 400, "seeds": (0, 1, 2, 3), **LEARNING_VISIBLE},
        "quadrotor-compare": {"episodes": 100, "seeds": (0, 1)},
        "elevator-optisherpa": {"episodes": 25, "seeds": (0, 1),
                                "plants": ("linear", "jsbsim")},
        "mav-corridor": {"episodes": 200, "seeds": (0, 1)},
        "graph-metrics": {},
        "certified-compare": {"episodes": 100, "seeds": (0, 1)},
        "maze-vst": {"episodes": 200, "seeds": (0, 1)},
        "mav-vst": {"episodes": 200, "seeds": (0,)},
        "mav-vc": {"episodes": 50, "realizations": 100, "blocks": 50,
                   "policies": ("safest",)},
        "quadrotor-sb3": {"episodes": 60, "seeds": (0,), "agents": ("dqn", "ppo"),
                          "window": 20},
    },
}

#: what an experiment (or one of its settings) needs beyond the core install:
#: experiment -> (module to find, extra, setting to reduce or None to skip the experiment)
_OPTIONAL = {"quadrotor-sb3": ("stable_baselines3", "sb3", None),
             "elevator-optisherpa": ("jsbsim", "jsbsim", ("plants", "jsbsim"))}


@dataclass(frozen=True)
class ReproducedClaim:
    """One row of the claims table: a :class:`Claim` of one experiment."""

    experiment: str
    claim: Claim

    def row(self) -> dict[str, str]:
        """The row as the CSV / JSON record (experiment, claim, source, measured, verdict)."""
        return {"experiment": self.experiment, "claim": self.claim.claim,
                "source": self.claim.source, "measured": self.claim.measured,
                "verdict": self.claim.verdict}


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def plan(size: str = "quick", only: Sequence[str] | None = None,
         extra: Mapping[str, Any] | None = None,
         available: Callable[[str], bool] = _available
         ) -> list[tuple[str, dict[str, Any] | None, str]]:
    """``[(experiment, options or None, note)]`` for ``size`` (options None: skipped, the
    note says why). ``only``: a subset of the experiments (ValueError naming an unknown
    one); ``extra``: options added to every experiment (e.g. ``executor``, ``workers``)."""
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
        note = ""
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
                    note = f"without {key}={drop} (needs the [{extra_name}] extra)"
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
                  log: Callable[[str], None] = print) -> list[ReproducedClaim]:
    """Run (or resume) every experiment of :func:`plan` into ``out/<experiment>`` and write
    the claims table ``out/claims.{md,csv,json}``; returns its rows.

    An experiment that fails with a ``ValueError`` or ``ImportError`` (a bad setting, a
    missing optional dependency) is recorded as not measured, with the error, and the
    others still run; a job failure inside an experiment propagates (its finished jobs
    are kept for the resume).
    """
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[ReproducedClaim] = []
    runs: list[dict[str, Any]] = []
    steps = plan(size, only, extra)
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
            _, found = read_claims(where)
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
            f"{counts[NOT_MEASURED]} not measured ({seconds:.0f} s)")
    _write(out_dir, size, rows, runs)
    return rows


def _counts(rows: Sequence[ReproducedClaim]) -> dict[str, int]:
    out = {HOLDS: 0, FAILS: 0, NOT_MEASURED: 0}
    for r in rows:
        h = r.claim.holds
        out[NOT_MEASURED if h is None else HOLDS if h else FAILS] += 1
    return out


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _write(out_dir: Path, size: str, rows: Sequence[ReproducedClaim],
           runs: Sequence[dict[str, Any]]) -> None:
    records = [r.row() for r in rows]
    counts = _counts(rows)
    atomic_write_json(out_dir / "claims.json", {"size": size, "counts": counts,
                                                "runs": list(runs), "claims": records})
    atomic_write_csv(out_dir / "claims.csv", records,
                     ["experiment", "claim", "source", "measured", "verdict"])
    lines = [f"# Reproduction (size `{size}`)", "",
             f"{len(rows)} claims: **{counts[HOLDS]} hold, {counts[FAILS]} fail, "
             f"{counts[NOT_MEASURED]} not measured**. Source: `dissertation` (a claim of the "
             "dissertation) or `project` (this library's own, beyond it). Each experiment's "
             "report is `<experiment>/report.md` (and `report.html`).", "",
             "| experiment | claim | source | measured | verdict |",
             "| --- | --- | --- | --- | --- |"]
    lines += [f"| {_cell(r.experiment)} | {_cell(r.claim.claim)} | {r.claim.source} | "
              f"{_cell(r.claim.measured)} | **{_cell(r.claim.verdict)}** |" for r in rows]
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
