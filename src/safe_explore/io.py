"""Atomic output helpers for experiment results, and validated reading of JSON files.

Every writer here writes to a temporary file in the destination directory, flushes and
fsyncs it, then renames it over the destination with :func:`os.replace`. A reader therefore
sees either the old complete file or the new complete file, never a partial one, even if
the process is killed mid-write. Temporary files are removed if writing fails.

Every file the project reads back is validated on load (docs/reliability.md): a truncated,
malformed or modified file is a :class:`CorruptFileError` whose message starts with the
file's path. JSON records carry a SHA-256 of their canonical content
(:func:`with_checksum`, verified by :func:`read_json_file`); nothing is ever unpickled.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "CHECKSUM_KEY",
    "CorruptFileError",
    "OutputDirError",
    "atomic_save_figure",
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_json",
    "atomic_write_text",
    "atomic_write_with",
    "dumps_json",
    "ensure_writable_dir",
    "json_sha256",
    "read_json_file",
    "to_jsonable",
    "verify_checksum",
    "with_checksum",
]

logger = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# Read once at import: os.umask can only be read by setting it, which is racy with threads.
_FILE_MODE = 0o666 & ~_current_umask()


class OutputDirError(ValueError):
    """An output directory cannot be created or written to."""


class CorruptFileError(ValueError):
    """A file the project reads is truncated, malformed, incomplete or was modified.

    ``path`` is the file, ``problem`` what is wrong; the message is ``"<path>: <problem>"``.
    """

    def __init__(self, path: PathLike, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{os.fspath(path)}: {problem}")


#: key of a JSON record's own checksum (:func:`with_checksum`)
CHECKSUM_KEY = "sha256"


def json_sha256(obj: Any) -> str:
    """SHA-256 of the canonical JSON of ``obj`` as it reads back from a JSON file.

    ``obj`` goes through :func:`to_jsonable` and one JSON round trip (so int mapping keys
    become strings, tuples lists, exactly as a reader sees them), then is written with
    sorted keys, no whitespace, ASCII, non-finite floats as ``NaN``/``Infinity``.
    """
    plain = json.loads(json.dumps(to_jsonable(obj), allow_nan=True))
    text = json.dumps(plain, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def with_checksum(record: Mapping[str, Any]) -> dict[str, Any]:
    """``record`` plus :data:`CHECKSUM_KEY`: the :func:`json_sha256` of the rest."""
    body = {k: v for k, v in record.items() if k != CHECKSUM_KEY}
    return {**body, CHECKSUM_KEY: json_sha256(body)}


def verify_checksum(record: Any, path: PathLike, what: str = "file") -> dict[str, Any]:
    """``record`` (a JSON object read from ``path``) if its checksum verifies, else a
    :class:`CorruptFileError` (no checksum, or one that does not match the content)."""
    if not isinstance(record, dict):
        raise CorruptFileError(path, f"{what} must hold a JSON object, got "
                                     f"{type(record).__name__}")
    stored = record.get(CHECKSUM_KEY)
    if not isinstance(stored, str):
        raise CorruptFileError(path, f"{what} has no {CHECKSUM_KEY!r} checksum (written by "
                                     "an older version, or modified)")
    body = {k: v for k, v in record.items() if k != CHECKSUM_KEY}
    if json_sha256(body) != stored:
        raise CorruptFileError(path, f"{what} does not match its {CHECKSUM_KEY} checksum "
                                     "(the file was modified or is corrupt)")
    return record


def read_json_file(path: PathLike, what: str = "file", checksum: bool = False) -> Any:
    """The JSON document in ``path``, validated.

    A missing file is ``FileNotFoundError``; an unreadable, non-UTF-8, truncated or
    malformed one a :class:`CorruptFileError` naming it (and, for malformed JSON, the line
    and column). ``checksum=True``: the document must be an object whose
    :data:`CHECKSUM_KEY` verifies (:func:`verify_checksum`).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise CorruptFileError(p, f"cannot read {what}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CorruptFileError(p, f"{what} is not UTF-8 text (byte {exc.start})") from None
    if not text.strip():
        raise CorruptFileError(p, f"{what} is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        end = " (the file is truncated)" if exc.pos >= len(text.rstrip()) else ""
        raise CorruptFileError(p, f"{what} is not valid JSON: {exc.msg} at line {exc.lineno} "
                                  f"column {exc.colno}{end}") from None
    except RecursionError:
        raise CorruptFileError(p, f"{what} nests too deeply to be read") from None
    if checksum:
        verify_checksum(data, p, what)
    return data


def _fsync_dir(directory: Path) -> None:
    """Best-effort fsync of a directory so that a rename in it is durable."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_with(path: PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(fh)`` on a temporary binary file next to ``path``, then fsync it, give it
    the umask's file mode and rename it in place; return the path. The parent must exist."""
    dest = Path(path)
    directory = dest.parent
    # Truncate the name in the prefix so the temp name stays within NAME_MAX.
    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=f".{dest.name[:100]}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp_name, _FILE_MODE)
        os.replace(tmp_name, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    _fsync_dir(directory)
    return dest


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Atomically write ``data`` to ``path``; return the path. The parent directory must exist."""
    def write(fh: IO[bytes]) -> None:
        fh.write(data)

    return atomic_write_with(path, write)


def atomic_write_text(path: PathLike, text: str) -> Path:
    """Atomically write ``text`` (UTF-8, newlines untranslated) to ``path``; return the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj: Any) -> Any:
    """Recursively convert numpy scalars/arrays, tuples, sets and paths to plain JSON types.

    Mapping keys are converted with ``str`` unless they are already str/int/float/bool/None.
    Anything else unknown is returned unchanged (``json`` will then reject it).
    """
    if obj is None or isinstance(obj, str | bool | int | float):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Mapping):
        out: dict[Any, Any] = {}
        for key, value in obj.items():
            if isinstance(key, np.generic):
                key = key.item()
            if not (key is None or isinstance(key, str | bool | int | float)):
                key = str(key)
            out[key] = to_jsonable(value)
        return out
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, set | frozenset):
        return [to_jsonable(v) for v in sorted(obj, key=repr)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def dumps_json(obj: Any) -> str:
    """Serialise ``obj`` as JSON (indent=2, sorted keys, trailing newline) after
    :func:`to_jsonable`. Raises ``TypeError`` for objects that are not JSON-serialisable."""
    return json.dumps(to_jsonable(obj), indent=2, sort_keys=True) + "\n"


def atomic_write_json(path: PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as JSON (indent=2, sort_keys=True) to ``path``; return the path.

    Numpy scalars and arrays are converted to Python numbers and lists first. The object is
    serialised before the file is touched, so an unserialisable object leaves no trace.
    """
    return atomic_write_text(path, dumps_json(obj))


def _csv_cell(value: Any) -> Any:
    value = to_jsonable(value)
    if value is None:
        return ""
    if isinstance(value, list | dict):
        return json.dumps(value, sort_keys=True)
    return value


def _union_columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for row in rows:
        for key in row:
            seen.setdefault(str(key), None)
    return list(seen)


def atomic_write_csv(
    path: PathLike, rows: list[dict[str, Any]], columns: list[str] | None = None
) -> Path:
    """Atomically write ``rows`` as CSV (header line, ``\\n`` line endings) to ``path``.

    ``columns`` selects and orders the columns; keys of a row not in ``columns`` are ignored
    and missing ones are written empty. If ``columns`` is None, the union of the rows' keys in
    order of first appearance is used. Lists/dicts in cells are written as JSON.
    """
    cols = _union_columns(rows) if columns is None else [str(c) for c in columns]
    if len(set(cols)) != len(cols):
        raise ValueError(f"duplicate CSV column names in {cols!r}")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        writer.writerow([_csv_cell(row.get(c)) for c in cols])
    return atomic_write_text(path, buf.getvalue())


def atomic_save_figure(fig: Figure, path: PathLike, dpi: int = 120) -> Path:
    """Atomically save a matplotlib figure to ``path``; the format comes from the suffix.

    Works headless (no display needed): rendering goes through matplotlib's file-format
    printers (Agg for raster formats), whatever the interactive backend is. An unknown or
    missing suffix falls back to PNG.
    """
    dest = Path(path)
    fmt = dest.suffix[1:].lower() or "png"
    supported = fig.canvas.get_supported_filetypes()
    if fmt not in supported:
        raise ValueError(
            f"cannot save figure to '{dest}': unsupported format {fmt!r} "
            f"(supported: {', '.join(sorted(supported))})"
        )
    return atomic_write_with(dest, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi))


def ensure_writable_dir(path: PathLike) -> Path:
    """Create directory ``path`` (with parents) if needed and check it is writable.

    Writability is checked by creating and deleting a probe file. Returns the path.
    Raises :class:`OutputDirError` naming the path and the reason on failure.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputDirError(
            f"cannot write to output directory '{p}': it exists and is not a directory"
        )
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:  # e.g. a dangling symlink or a file created meanwhile
        raise OutputDirError(
            f"cannot write to output directory '{p}': {exc.strerror or exc}"
        ) from exc
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if isinstance(exc, NotADirectoryError):
            reason = f"{reason} (a parent of it is a file)"
        raise OutputDirError(f"cannot write to output directory '{p}': {reason}") from exc
    try:
        fd, probe = tempfile.mkstemp(dir=p, prefix=".write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputDirError(
            f"cannot write to output directory '{p}': {exc.strerror or exc}"
        ) from exc
    return p
