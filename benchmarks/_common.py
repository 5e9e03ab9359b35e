"""Helpers shared by the benchmark scripts of this folder (not a benchmark itself).

The scripts are run as ``python benchmarks/bench_x.py``, so this folder is ``sys.path[0]``
and they import this file as the top-level module ``_common`` (each script also puts its own
folder on ``sys.path`` first, so the import works however the script is started).

This module imports neither numpy nor numba at import time: a script imports it, calls
:func:`pin_threads`, and only then imports numpy, numba and the package under test.
"""

from __future__ import annotations

import gc
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

#: thread-count variables set to 1 by :func:`pin_threads` (and reported by ``thread_env``)
THREAD_ENV_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                   "MKL_NUM_THREADS")

#: metric name -> (comparison ``">="`` or ``"<="``, bound)
Targets = Mapping[str, tuple[str, float]]
Row = dict[str, Any]


def pin_threads(xla: bool = False) -> None:
    """One core: numba, OpenMP, OpenBLAS and MKL limited to one thread.

    Must be called before numpy (and numba) are imported. With ``xla``, also single-threaded
    XLA on the CPU for JAX (``setdefault``: a value already in the environment is kept).
    """
    for var in THREAD_ENV_VARS:
        os.environ[var] = "1"
    if xla:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                              "intra_op_parallelism_threads=1")
        os.environ.setdefault("JAX_PLATFORMS", "cpu")


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    """Best wall time (s) of ``repeats`` calls of ``fn``, with the garbage collector off."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    finally:
        if was_enabled:
            gc.enable()
    return min(times)


# --- results table ----------------------------------------------------------------------------
def fmt_value(v: float) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, int) or (float(v).is_integer() and abs(v) < 1e15):
        return f"{int(v):,}"
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    return f"{v:.4g}"


def row(name: str, value: float, unit: str, targets: Targets) -> Row:
    """One metric: ``{"metric", "value", "unit", "target", "met"}``; ``met`` is None when
    ``name`` has no entry in ``targets``."""
    target = targets.get(name)
    met: bool | None = None
    if target is not None:
        op, bound = target
        met = bool(value >= bound) if op == ">=" else bool(value <= bound)
    return {"metric": name, "value": value, "unit": unit,
            "target": None if target is None else f"{target[0]} {fmt_value(target[1])}",
            "met": met}


def make_row(targets: Targets) -> Callable[[str, float, str], Row]:
    """``row`` bound to a script's ``targets``: ``make_row(TARGETS)(name, value, unit)``."""
    def bound_row(name: str, value: float, unit: str) -> Row:
        return row(name, value, unit, targets)

    return bound_row


def print_table(rows: list[Row]) -> None:
    """Print ``metric | value | unit | target | met`` (``yes``, ``MISSED`` or ``-``)."""
    header = ("metric", "value", "unit", "target", "met")
    cells = [header] + [
        (r["metric"], fmt_value(r["value"]), r["unit"], r["target"] or "-",
         "-" if r["met"] is None else ("yes" if r["met"] else "MISSED")) for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(header))]
    for i, c in enumerate(cells):
        print(" | ".join(s.ljust(w) if j != 1 else s.rjust(w)
                         for j, (s, w) in enumerate(zip(c, widths, strict=True))))
        if i == 0:
            print("-+-".join("-" * w for w in widths))


# --- machine info -----------------------------------------------------------------------------
def _cpus_available() -> int | None:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def _numpy_version() -> str:
    import numpy

    return numpy.__version__


def _numba_version() -> str:
    import numba

    return numba.__version__


def _numba_threads() -> int:
    import numba

    return numba.config.NUMBA_NUM_THREADS


def _jsbsim_version() -> str | None:
    try:
        import jsbsim
    except ImportError:
        return None
    return jsbsim.__version__


def _load_average() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


#: the fields :func:`machine_info` can report, each computed when asked for
MACHINE_FIELDS: dict[str, Callable[[], Any]] = {
    "platform": platform.platform,
    "machine": platform.machine,
    "processor": platform.processor,
    "python": platform.python_version,
    "python_implementation": platform.python_implementation,
    "numpy": _numpy_version,
    "numba": _numba_version,
    "jsbsim": _jsbsim_version,
    "cpu_count": os.cpu_count,
    "cpus_available": _cpus_available,
    "load_average": _load_average,
    "numba_threads": _numba_threads,
    "thread_env": lambda: {k: os.environ.get(k) for k in THREAD_ENV_VARS},
}


def machine_info(fields: Iterable[str]) -> dict[str, Any]:
    """The ``machine`` entry of a results JSON: the named ``MACHINE_FIELDS``, in that order."""
    return {name: MACHINE_FIELDS[name]() for name in fields}


def finish(benchmark: str, rows: list[Row], args: Any, argv: list[str] | None,
           started: Any, machine_fields: Iterable[str], details: dict[str, Any],
           t_start: float | None = None) -> int:
    """Report missed targets, write the results JSON (``--json``), return the exit code.

    ``started``: the run's start ``datetime``; ``t_start``: its ``perf_counter`` value
    (adds ``elapsed_s``). Exit code 1 only with ``--check`` and a missed target.
    """
    import sys
    from pathlib import Path

    from safe_explore.io import atomic_write_json

    missed = [r["metric"] for r in rows if r["met"] is False]
    if missed:
        print("targets missed: " + ", ".join(missed))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        record: dict[str, Any] = {
            "benchmark": benchmark, "timestamp": started.isoformat(timespec="seconds"),
            "quick": bool(args.quick), "argv": sys.argv[1:] if argv is None else list(argv),
            "machine": machine_info(machine_fields), "metrics": rows,
            "all_targets_met": not missed, "details": details}
        if t_start is not None:
            record["elapsed_s"] = time.perf_counter() - t_start
        atomic_write_json(out, record)
        print(f"results written to {out}")
    return 1 if (args.check and missed) else 0
