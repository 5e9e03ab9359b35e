"""Resumable job runner shared by all experiments; resume cannot silently reuse stale results.

Each :class:`Job` has a unique string key (e.g. ``"filter=sherpa,agent=qlearning,seed=3"``),
a picklable payload and a settings *fingerprint* (by default :func:`fingerprint` of the
payload: a SHA-256 of its canonical JSON together with the package version).
:func:`run_jobs` stores each job's result atomically as ``out_dir/jobs/<encoded key>.json``
(``{"key": ..., "fingerprint": ..., "package_version": ..., "result": ..., "sha256": ...}``,
the last a checksum of the rest) the moment it arrives, so an interrupted run can be
restarted and only recomputes unfinished jobs.

A stored result is reused only when both its key and its fingerprint match the job. A stored
file with another fingerprint, or with none (written by an older version), is a *mismatch*:
by default (``on_mismatch="refuse"``) :func:`run_jobs` raises :class:`ResumeMismatchError`
before running anything; with ``on_mismatch="rerun"`` the mismatched jobs are recomputed and
their files overwritten. Truncated, malformed or modified files (checksum mismatch) are
never read as results: they are named in a warning and recomputed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from urllib.parse import unquote

import numpy as np
from tqdm.auto import tqdm

from safe_explore import _version
from safe_explore.experiments.engine.executor import Executor, JobError
from safe_explore.io import (
    CHECKSUM_KEY,
    CorruptFileError,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    dumps_json,
    ensure_writable_dir,
    read_json_file,
    to_jsonable,
    verify_checksum,
    with_checksum,
)

__all__ = [
    "JOBS_SUBDIR",
    "ON_MISMATCH_CHOICES",
    "Job",
    "ResumeMismatchError",
    "fingerprint",
    "job_filename",
    "key_from_filename",
    "markdown_table",
    "run_jobs",
    "write_summary",
]

logger = logging.getLogger(__name__)

JOBS_SUBDIR = "jobs"

#: allowed values of ``run_jobs(on_mismatch=...)``
ON_MISMATCH_CHOICES: tuple[str, ...] = ("refuse", "rerun")
OnMismatch = Literal["refuse", "rerun"]

_SHOW_KEYS = 3  # mismatched keys named in a ResumeMismatchError

_SAFE_CHARS = re.compile(r"[A-Za-z0-9=.,_-]")
_MAX_STEM = 200  # bytes; keeps "<stem>.json" and its temp-file name within NAME_MAX (255)


class ResumeMismatchError(ValueError):
    """A results folder holds stored job results computed with other settings."""


@dataclass(frozen=True)
class Job:
    """One unit of work: a unique, human-readable ``key`` and a picklable ``payload``.

    ``fingerprint`` identifies the settings the result depends on; None (the default) means
    :func:`fingerprint` of ``payload``. Set it explicitly when the payload is not JSON-able or
    holds things the result does not depend on (e.g. the number of workers).
    """

    key: str
    payload: Any
    fingerprint: str | None = None


def _canonical(obj: Any) -> Any:
    """``obj`` (already :func:`to_jsonable`) with every mapping key a str, as JSON writes it."""
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for key, value in obj.items():
            name = key if isinstance(key, str) else json.dumps(key)
            if name in out:
                raise ValueError(f"settings hold two keys that both read {name!r} in JSON")
            out[name] = _canonical(value)
        return out
    if isinstance(obj, list):
        return [_canonical(v) for v in obj]
    return obj


def fingerprint(obj: Any) -> str:
    """SHA-256 hex digest of the settings ``obj`` together with the package version.

    The digest is taken over the canonical JSON (sorted keys, no whitespace, ASCII) of
    ``{"package_version": _version.__version__, "settings": obj}`` after
    :func:`~safe_explore.io.to_jsonable` (numpy scalars/arrays become numbers/lists, tuples
    lists, paths strings, non-str mapping keys their JSON spelling). Non-finite floats are
    written as the tokens ``NaN``, ``Infinity`` and ``-Infinity`` (as :func:`dumps_json` and
    ``json`` do), so they are deterministic and distinct from the strings ``"nan"``/``"inf"``.
    Note that ``1`` and ``1.0`` (and ``0.0`` and ``-0.0``) give different digests.
    Raises ``TypeError`` if ``obj`` is not JSON-serialisable.
    """
    doc = _canonical(
        to_jsonable({"package_version": _version.__version__, "settings": obj})
    )
    text = json.dumps(
        doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True
    )
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def _job_fingerprint(index: int, job: Job) -> str:
    if job.fingerprint is not None:
        if not isinstance(job.fingerprint, str) or not job.fingerprint:
            raise TypeError(
                f"job {index} (key={job.key!r}): fingerprint must be a non-empty str or None, "
                f"got {job.fingerprint!r}"
            )
        return job.fingerprint
    try:
        return fingerprint(job.payload)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"job {index} (key={job.key!r}): cannot fingerprint its payload ({exc}); "
            "give the Job an explicit fingerprint=..."
        ) from exc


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


def _load_result(path: Path, key: str, job_fingerprint: str
                 ) -> tuple[dict[str, Any], Any] | None:
    """``(result, stored fingerprint)`` for ``key`` at ``path``, or None if missing, corrupt
    or holding another key. The fingerprint is None for files written before fingerprints.

    A file that is not a complete, well-formed job record, or whose checksum does not
    match its content, is never read as a result: it is reported by name (warning and a
    stderr line) and the job recomputed. A record without a checksum is accepted only as a
    legacy file (then its fingerprint decides, and one claiming the job's current settings
    without a checksum counts as modified).
    """
    try:
        data = read_json_file(path, "job result file")
    except FileNotFoundError:
        return None
    except CorruptFileError as exc:
        _report_corrupt(exc)
        return None
    problem = None
    if not isinstance(data, dict) or not isinstance(data.get("result"), dict):
        problem = "is not a job record (no 'result' object): malformed"
    elif CHECKSUM_KEY in data:
        try:
            verify_checksum(data, path, "job result file")
        except CorruptFileError as exc:
            problem = exc.problem
    elif data.get("fingerprint") == job_fingerprint:
        problem = ("claims the job's current settings but has no checksum: the file was "
                   "modified")
    if problem is not None:
        _report_corrupt(CorruptFileError(path, problem))
        return None
    if data.get("key") != key:
        logger.warning(
            "job file %s holds key %r, expected %r; recomputing", path, data.get("key"), key
        )
        return None
    return data["result"], data.get("fingerprint")


def _report_corrupt(exc: CorruptFileError) -> None:
    logger.warning("ignoring corrupt job file %s; recomputing the job", exc)
    print(f"warning: {exc}; not read, the job is recomputed", file=sys.stderr, flush=True)


def _mismatch_message(
    desc: str, jobs_dir: Path, mismatched: list[str], n_legacy: int, n_jobs: int
) -> str:
    shown = ", ".join(repr(k) for k in mismatched[:_SHOW_KEYS])
    if len(mismatched) > _SHOW_KEYS:
        shown += f", and {len(mismatched) - _SHOW_KEYS} more"
    legacy = ""
    if n_legacy:
        legacy = f" ({n_legacy} of them have no fingerprint: written by an older version)"
    return (
        f"{desc}: {len(mismatched)} of {n_jobs} jobs have stored results in {jobs_dir} that "
        f"were computed with other settings{legacy}: {shown}. The results folder holds "
        "results of other settings, so they are not reused. To recompute these jobs and "
        "overwrite their stored results, pass --on-mismatch rerun (CLI) or "
        'on_mismatch="rerun" (Python); or choose another --out folder.'
    )


def run_jobs(
    fn: Callable[[Any], dict[str, Any]],
    jobs: list[Job],
    out_dir: Path,
    executor: Executor,
    progress: bool = True,
    desc: str = "jobs",
    on_mismatch: OnMismatch = "refuse",
) -> list[dict[str, Any]]:
    """Run ``fn(job.payload)`` for every job not already finished in ``out_dir``; resumable.

    ``fn`` must be a module-level (picklable) function returning a JSON-serialisable dict
    (numpy scalars/arrays allowed; they are stored as plain numbers/lists). Results are
    written to ``out_dir/jobs/`` as each job finishes, with the job's fingerprint
    (``job.fingerprint``, or :func:`fingerprint` of its payload) and the package version.
    Returns the results in the order of ``jobs``, always as read back from JSON (so fresh and
    resumed runs return equal values).

    A stored result is reused only if its key and fingerprint both match. Stored results with
    another fingerprint (or none) are mismatches: ``on_mismatch="refuse"`` (default) raises
    :class:`ResumeMismatchError` before any job runs; ``"rerun"`` recomputes them and
    overwrites their files. When results are reused, ``"{desc}: resumed N of M jobs from
    {out_dir}"`` is printed to stderr (whatever ``progress`` is).

    Raises ``ValueError`` for duplicate keys or an unknown ``on_mismatch``, ``TypeError`` for
    a payload that cannot be fingerprinted (set ``Job.fingerprint``),
    :class:`~safe_explore.io.OutputDirError` if the directory is not writable, and
    :class:`JobError` (naming the job's index in ``jobs`` and its key) if a job fails or
    returns a non-dict; results finished before that are kept.
    """
    if on_mismatch not in ON_MISMATCH_CHOICES:
        raise ValueError(
            f"on_mismatch must be one of {', '.join(map(repr, ON_MISMATCH_CHOICES))}, "
            f"got {on_mismatch!r}"
        )
    seen: set[str] = set()
    for job in jobs:
        if not isinstance(job, Job):
            raise TypeError(f"expected Job instances, got {type(job).__name__}")
        if job.key in seen:
            raise ValueError(f"duplicate job key {job.key!r}")
        seen.add(job.key)
    fingerprints = [_job_fingerprint(i, job) for i, job in enumerate(jobs)]
    jobs_dir = Path(out_dir) / JOBS_SUBDIR
    paths = [jobs_dir / job_filename(job.key) for job in jobs]
    if len(set(paths)) != len(paths):  # only possible via truncated names colliding
        raise ValueError("job keys map to colliding file names; shorten the keys")
    ensure_writable_dir(jobs_dir)

    results: list[dict[str, Any] | None] = [None] * len(jobs)
    mismatched: list[int] = []
    n_legacy = 0
    n_stored = 0
    for i, (path, job) in enumerate(zip(paths, jobs, strict=True)):
        loaded = _load_result(path, job.key, fingerprints[i])
        if loaded is None:
            continue
        n_stored += 1
        result, stored_fp = loaded
        if stored_fp == fingerprints[i]:
            results[i] = result
        else:
            mismatched.append(i)
            n_legacy += stored_fp is None
    if mismatched:
        keys = [jobs[i].key for i in mismatched]
        if on_mismatch == "refuse":
            raise ResumeMismatchError(
                _mismatch_message(desc, jobs_dir, keys, n_legacy, len(jobs))
            )
        logger.warning(
            "%s: rerunning %d jobs whose stored results in %s have other settings: %s",
            desc, len(mismatched), jobs_dir, keys,
        )
        print(
            f"{desc}: {len(mismatched)} of {n_stored} stored jobs had other settings; "
            "rerunning them",
            file=sys.stderr,
            flush=True,
        )
    todo = [i for i, r in enumerate(results) if r is None]
    n_done = len(jobs) - len(todo)
    if n_done:
        logger.info("%s: %d of %d jobs already finished in %s", desc, n_done, len(jobs), out_dir)
        print(
            f"{desc}: resumed {n_done} of {len(jobs)} jobs from {out_dir}",
            file=sys.stderr,
            flush=True,
        )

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
                    results[i] = _store_result(paths[i], jobs[i].key, i, result, fingerprints[i])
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


def _store_result(
    path: Path, key: str, index: int, result: Any, job_fingerprint: str
) -> dict[str, Any]:
    if not isinstance(result, Mapping):
        raise JobError(
            f"job {index} (key={key!r}) returned {type(result).__name__}, expected a dict",
            index,
            key,
        )
    try:
        text = dumps_json(
            with_checksum(
                {
                    "key": key,
                    "fingerprint": job_fingerprint,
                    "package_version": _version.__version__,
                    "result": result,
                }
            )
        )
    except (TypeError, ValueError) as exc:
        err = JobError(f"job {index} (key={key!r}) returned a non-JSON result: {exc}", index, key)
        raise err from exc
    atomic_write_text(path, text)
    return json.loads(text)["result"]


def write_summary(out_dir: Path, rows: list[dict[str, Any]], columns: list[str],
                  csv_rows: list[dict[str, Any]] | None = None) -> None:
    """Write ``out_dir/summary.json`` (all rows, all keys) and ``out_dir/summary.csv``
    (``columns`` only, in that order; from ``csv_rows`` when given, e.g. with an empty cell
    where a figure does not apply), both atomically."""
    out = ensure_writable_dir(out_dir)
    atomic_write_json(out / "summary.json", list(rows))
    atomic_write_csv(out / "summary.csv", list(rows if csv_rows is None else csv_rows),
                     columns)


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
