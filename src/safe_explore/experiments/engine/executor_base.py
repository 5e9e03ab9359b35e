"""The executor interface and its errors (shared by the local and Ray executors).

Job functions must be module-level (picklable) functions ``fn(payload) -> result``. A job
that raises is reported as :class:`JobError` (with the job index in the message and the
original exception as ``__cause__``).
"""

from __future__ import annotations

import abc
import os
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any

__all__ = ["Executor", "JobError", "available_cpus"]


class JobError(RuntimeError):
    """A job function raised (or its worker died). ``index`` is the job's position in the
    sequence given to the executor; ``key`` is set by callers that know a job key."""

    def __init__(self, message: str, index: int, key: str | None = None) -> None:
        super().__init__(message)
        self.index = index
        self.key = key


def _job_failed(index: int, exc: BaseException) -> JobError:
    err = JobError(f"job {index} failed: {type(exc).__name__}: {exc}", index)
    err.__cause__ = exc
    return err


def available_cpus() -> int:
    """Number of CPUs this process may run on (affinity-aware where supported), at least 1."""
    if hasattr(os, "process_cpu_count"):  # Python >= 3.13
        n = os.process_cpu_count()
    elif hasattr(os, "sched_getaffinity"):
        n = len(os.sched_getaffinity(0))
    else:
        n = os.cpu_count()
    return max(1, n or 1)


def _check_n_workers(n_workers: int | None) -> int | None:
    if n_workers is None:
        return None
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ValueError(f"n_workers must be a positive integer or None, got {n_workers!r}")
    return n_workers


class Executor(abc.ABC):
    """Runs a function over a sequence of jobs and yields results as they finish."""

    @abc.abstractmethod
    def map_unordered(
        self, fn: Callable[[Any], Any], jobs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(jobs[index]))`` for every job, in completion order.

        Raises :class:`JobError` as soon as a job fails; jobs not yet started are cancelled.
        Closing the iterator early cancels jobs not yet started.
        """

    @property
    @abc.abstractmethod
    def n_workers(self) -> int:
        """Maximum number of jobs run concurrently."""

    def close(self) -> None:  # noqa: B027 - optional hook, no-op by default
        """Release workers/resources. Idempotent."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
