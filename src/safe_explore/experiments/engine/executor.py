"""Executors: how experiment jobs run, behind one small interface.

Experiments only call :meth:`Executor.map_unordered`, so the same experiment code runs
in-process (:class:`SerialExecutor`), on local worker processes (:class:`ProcessExecutor`),
or on a Ray cluster (``RayExecutor``, optional ``[distributed]`` extra).

Job functions must be module-level (picklable) functions ``fn(payload) -> result``; payloads
and results must be picklable. A job that raises is reported as :class:`JobError` (with the
job index in the message and the original exception as ``__cause__``).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = [
    "EXECUTOR_NAMES",
    "Executor",
    "JobError",
    "ProcessExecutor",
    "SerialExecutor",
    "available_cpus",
    "default_start_method",
    "make_executor",
]

from safe_explore.experiments.engine.executor_base import (
    Executor,
    JobError,
    _check_n_workers,
    _job_failed,
    available_cpus,
)

logger = logging.getLogger(__name__)

EXECUTOR_NAMES: tuple[str, ...] = ("serial", "process", "ray")


class SerialExecutor(Executor):
    """Runs jobs one after the other in the calling process, in order (debugging, tests)."""

    @property
    def n_workers(self) -> int:
        return 1

    def map_unordered(
        self, fn: Callable[[Any], Any], jobs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        for index, job in enumerate(jobs):
            try:
                result = fn(job)
            except Exception as exc:
                raise _job_failed(index, exc) from exc
            yield index, result


def default_start_method() -> str:
    """``"forkserver"`` on Linux (where available), else ``"spawn"``.

    Plain ``fork`` is avoided: forking a parent that already runs threads (numba's threading
    layer, BLAS, tqdm's monitor) can deadlock the child.
    """
    methods = multiprocessing.get_all_start_methods()
    if sys.platform.startswith("linux") and "forkserver" in methods:
        return "forkserver"
    return "spawn"


#: seconds between a worker's checks that the process which started the pool is alive
PARENT_POLL_S = 0.5


def _parent_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else (pid reused): treat as gone
        return False
    return True


def _exit_with_parent(pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Worker initializer: a daemon thread ends this worker (``os._exit``) as soon as the
    process that started the pool is gone, so a killed run (``kill -9``) leaves no workers
    computing a job nobody will collect (the forkserver would otherwise keep them alive)."""

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if not _parent_alive(pid):
                os._exit(1)

    threading.Thread(target=watch, name="safe-explore-parent-watch", daemon=True).start()


class ProcessExecutor(Executor):
    """Runs jobs on a pool of local worker processes (``concurrent.futures``).

    ``n_workers=None`` sizes the pool per call as ``min(len(jobs), available CPUs)``; the pool
    is created lazily and reused across calls (re-created larger if a later call needs more
    workers). Workers are started with ``start_method`` (default
    :func:`default_start_method`), never by forking the parent, so numba-compiled code and
    threads in the parent are safe. Each worker exits within :data:`PARENT_POLL_S` seconds
    of the parent's death (:func:`_exit_with_parent`).
    """

    def __init__(self, n_workers: int | None = None, start_method: str | None = None) -> None:
        self._requested = _check_n_workers(n_workers)
        method = start_method or default_start_method()
        if method not in multiprocessing.get_all_start_methods():
            raise ValueError(
                f"unknown start method {method!r}; "
                f"available: {multiprocessing.get_all_start_methods()}"
            )
        self._context = multiprocessing.get_context(method)
        self._pool: cf.ProcessPoolExecutor | None = None
        self._pool_size = 0

    @property
    def start_method(self) -> str:
        """The multiprocessing start method the workers are started with."""
        return self._context.get_start_method()

    @property
    def n_workers(self) -> int:
        """The requested worker count, or the available CPUs if sized per call."""
        return self._requested if self._requested is not None else available_cpus()

    def _get_pool(self, n_jobs: int) -> cf.ProcessPoolExecutor:
        if self._requested is not None:
            size = self._requested
        else:
            size = max(1, min(n_jobs, available_cpus()))
        if self._pool is not None and self._pool_size < size and self._requested is None:
            self._shutdown()
        if self._pool is None:
            logger.debug("starting %d worker processes (%s)", size, self.start_method)
            self._pool = cf.ProcessPoolExecutor(max_workers=size, mp_context=self._context,
                                                initializer=_exit_with_parent,
                                                initargs=(os.getpid(),))
            self._pool_size = size
        return self._pool

    def _shutdown(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._pool_size = 0

    def map_unordered(
        self, fn: Callable[[Any], Any], jobs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        if len(jobs) == 0:
            return
        pool = self._get_pool(len(jobs))
        futures: dict[cf.Future[Any], int] = {}
        try:
            for index, job in enumerate(jobs):
                futures[pool.submit(fn, job)] = index
            for future in cf.as_completed(futures):
                index = futures.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool as exc:
                    self._pool = None  # unusable; a later call starts a fresh pool
                    self._pool_size = 0
                    err = JobError(
                        f"job {index} failed: worker process died unexpectedly ({exc})", index
                    )
                    raise err from exc
                except Exception as exc:
                    raise _job_failed(index, exc) from exc
                yield index, result
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        self._shutdown()


def make_executor(name: str = "process", n_workers: int | None = None) -> Executor:
    """Build an executor by name: ``"serial"``, ``"process"`` (default) or ``"ray"``.

    ``n_workers`` is ignored by ``"serial"``. ``"ray"`` needs the ``[distributed]`` extra and
    raises ``ImportError`` saying so if ray is not installed.
    """
    n_workers = _check_n_workers(n_workers)
    if name == "serial":
        return SerialExecutor()
    if name == "process":
        return ProcessExecutor(n_workers=n_workers)
    if name == "ray":
        from safe_explore.experiments.engine.ray_executor import RayExecutor

        return RayExecutor(n_workers=n_workers)
    raise ValueError(f"unknown executor {name!r}; known executors: {', '.join(EXECUTOR_NAMES)}")
