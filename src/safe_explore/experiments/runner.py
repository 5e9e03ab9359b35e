"""Resumable job runner shared by all experiments.

Each :class:`Job` has a unique string key (e.g. ``"filter=sherpa,agent=qlearning,seed=3"``)
and a picklable payload. :func:`run_jobs` stores each job's result atomically as
``out_dir/jobs/<encoded key>.json`` (``{"key": ..., "result": ...}``) the moment it arrives,
and skips jobs whose result file already exists and is valid, so an interrupted run can be
restarted and only recomputes unfinished jobs.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np
from tqdm.auto import tqdm

from safe_explore.experiments.executor import Executor, JobError
from safe_explore.io import (
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    dumps_json,
    ensure_writable_dir,
)

__all__ = [
    "JOBS_SUBDIR",
    "Job",
    "job_filename",
    "key_from_filename",
    "markdown_table",
    "run_jobs",
    "write_summary",
]

logger = logging.getLogger(__name__)

JOBS_SUBDIR = "jobs"

_SAFE_CHARS = re.compile(r"[A-Za-z0-9=.,_-]")
_MAX_STEM = 200  # bytes; keeps "<stem>.json" and its temp-file name within NAME_MAX (255)


@dataclass(frozen=True)
class Job:
    """One unit of work: a unique, human-readable ``key`` and a picklable ``payload``."""

    key: str
    payload: Any


def job_filename(key: str) -> str:
    """Filesystem-safe file name ``<stem>.json`` for a job key.

    Characters outside ``[A-Za-z0-9=.,_-]`` are percent-encoded (UTF-8), so the mapping is
    injective and :func:`key_from_filename` inverts it. Stems longer than 200 bytes are
    truncated and suffixed with ``~`` plus a hash of the key (``~`` never appears otherwise);
    the key stored inside the file disambiguates in that case.
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"job key must be a non-empty string, got {key!r}")
    parts = []
    for ch in key:
        if _SAFE_CHARS.fullmatch(ch):
            parts.append(ch)
        else:
            parts.append("".join(f"%{b:02X}" for b in ch.encode("utf-8")))
    stem = "".join(parts)
    if stem.startswith("."):  # avoid hidden files (and "." / ".." lookalikes)
        stem = "%2E" + stem[1:]
    if len(stem) > _MAX_STEM:
        digest = hashlib.sha256(key.encode("utf-8")).hexdigest()[:16]
        stem = stem[: _MAX_STEM - 17] + "~" + digest
    return stem + ".json"


def key_from_filename(name: str) -> str:
    """Inverse of :func:`job_filename` for names that were not truncated (no ``~``)."""
    stem = name[:-5] if name.endswith(".json") else name
    if "~" in stem:
        raise ValueError(f"job file name {name!r} was truncated; read the key from the file")
    return unquote(stem, errors="strict")


def _load_result(path: Path, key: str) -> dict[str, Any] | None:
    """The stored result for ``key`` at ``path``, or None if missing, corrupt or mismatched."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        logger.warning("ignoring unreadable job file %s: %s", path, exc)
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        logger.warning("ignoring corrupt job file %s (%s); recomputing", path, exc)
        return None
    if not isinstance(data, dict) or not isinstance(data.get("result"), dict):
        logger.warning("ignoring malformed job file %s; recomputing", path)
        return None
    if data.get("key") != key:
        logger.warning(
            "job file %s holds key %r, expected %r; recomputing", path, data.get("key"), key
        )
        return None
    return data["result"]


def run_jobs(
    fn: Callable[[Any], dict[str, Any]],
    jobs: list[Job],
    out_dir: Path,
    executor: Executor,
    progress: bool = True,
    desc: str = "jobs",
) -> list[dict[str, Any]]:
    """Run ``fn(job.payload)`` for every job not already finished in ``out_dir``; resumable.

    ``fn`` must be a module-level (picklable) function returning a JSON-serialisable dict
    (numpy scalars/arrays allowed; they are stored as plain numbers/lists). Results are
    written to ``out_dir/jobs/`` as each job finishes. Returns the results in the order of
    ``jobs``, always as read back from JSON (so fresh and resumed runs return equal values).

    Raises ``ValueError`` for duplicate keys, :class:`~safe_explore.io.OutputDirError`
    if the directory is not writable, and :class:`JobError` (naming the job's index in ``jobs``
    and its key) if a job fails or returns a non-dict; results finished before that are kept.
    """
    seen: set[str] = set()
    for job in jobs:
        if not isinstance(job, Job):
            raise TypeError(f"expected Job instances, got {type(job).__name__}")
        if job.key in seen:
            raise ValueError(f"duplicate job key {job.key!r}")
        seen.add(job.key)
    paths = [Path(out_dir) / JOBS_SUBDIR / job_filename(job.key) for job in jobs]
    if len(set(paths)) != len(paths):  # only possible via truncated names colliding
        raise ValueError("job keys map to colliding file names; shorten the keys")
    ensure_writable_dir(Path(out_dir) / JOBS_SUBDIR)

    results: list[dict[str, Any] | None] = [
        _load_result(p, job.key) for p, job in zip(paths, jobs, strict=True)
    ]
    todo = [i for i, r in enumerate(results) if r is None]
    n_done = len(jobs) - len(todo)
    if n_done:
        logger.info("%s: %d of %d jobs already finished in %s", desc, n_done, len(jobs), out_dir)

    with tqdm(
        total=len(jobs),
        initial=n_done,
        desc=desc,
        unit="job",
        disable=None if progress else True,
        dynamic_ncols=True,
    ) as bar:
        if todo:
            payloads = [jobs[i].payload for i in todo]
            finished = executor.map_unordered(fn, payloads)
            try:
                while True:
                    try:
                        sub_index, result = next(finished)
                    except StopIteration:
                        break
                    except JobError as exc:
                        raise _with_job_key(exc, todo, jobs) from (exc.__cause__ or exc)
                    i = todo[sub_index]
                    results[i] = _store_result(paths[i], jobs[i].key, i, result)
                    bar.update(1)
            finally:
                close = getattr(finished, "close", None)
                if close is not None:
                    close()  # cancels jobs not yet started if we stop early

    missing = [jobs[i].key for i, r in enumerate(results) if r is None]
    if missing:
        raise RuntimeError(f"executor returned no result for jobs {missing!r}")
    return [r for r in results if r is not None]


def _with_job_key(exc: JobError, todo: list[int], jobs: list[Job]) -> JobError:
    """Re-index an executor's JobError (index into ``todo``) to the job's index and key."""
    i = todo[exc.index]
    key = jobs[i].key
    detail = str(exc).removeprefix(f"job {exc.index} failed: ")
    return JobError(f"job {i} (key={key!r}) failed: {detail}", i, key)


def _store_result(path: Path, key: str, index: int, result: Any) -> dict[str, Any]:
    if not isinstance(result, Mapping):
        raise JobError(
            f"job {index} (key={key!r}) returned {type(result).__name__}, expected a dict",
            index,
            key,
        )
    try:
        text = dumps_json({"key": key, "result": result})
    except (TypeError, ValueError) as exc:
        err = JobError(f"job {index} (key={key!r}) returned a non-JSON result: {exc}", index, key)
        raise err from exc
    atomic_write_text(path, text)
    return json.loads(text)["result"]


def write_summary(out_dir: Path, rows: list[dict[str, Any]], columns: list[str]) -> None:
    """Write ``out_dir/summary.json`` (all rows, all keys) and ``out_dir/summary.csv``
    (``columns`` only, in that order), both atomically."""
    out = ensure_writable_dir(out_dir)
    atomic_write_json(out / "summary.json", list(rows))
    atomic_write_csv(out / "summary.csv", list(rows), columns)


def _md_cell(value: Any, float_fmt: str) -> str:
    if value is None:
        return ""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        text = float_fmt.format(value)
    else:
        text = str(value)
    return text.replace("|", "\\|").replace("\r\n", " ").replace("\n", " ")


def markdown_table(
    rows: Sequence[Mapping[str, Any]], columns: Sequence[str], float_fmt: str = "{:.3g}"
) -> str:
    """GitHub-markdown table of ``rows`` restricted to ``columns`` (ends with a newline).

    Floats (incl. numpy floats) use ``float_fmt``; missing values and None are empty cells;
    ``|`` is escaped and newlines become spaces.
    """
    if not columns:
        raise ValueError("markdown_table needs at least one column")
    lines = [
        "| " + " | ".join(_md_cell(c, float_fmt) for c in columns) + " |",
        "| " + " | ".join("---" for _ in columns) + " |",
    ]
    for row in rows:
        lines.append("| " + " | ".join(_md_cell(row.get(c), float_fmt) for c in columns) + " |")
    return "\n".join(lines) + "\n"
