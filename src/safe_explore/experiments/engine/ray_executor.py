"""Ray-backed :class:`~safe_explore.experiments.engine.executor.Executor` (``[distributed]`` extra).

``ray`` is imported only when a :class:`RayExecutor` is constructed, so importing this module
never requires ray.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from safe_explore.experiments.engine.executor_base import Executor, JobError, _check_n_workers

__all__ = ["RAY_MISSING_MESSAGE", "RayExecutor"]

logger = logging.getLogger(__name__)

RAY_MISSING_MESSAGE = (
    "the 'ray' executor needs the [distributed] extra: pip install 'safe-explore[distributed]'"
)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_MISSING_MESSAGE) from exc
    return ray


class RayExecutor(Executor):
    """Runs each job as a Ray task (one CPU each), yielding results via ``ray.wait``.

    If Ray is not initialised yet, a local Ray is started with ``num_cpus=n_workers``
    (all CPUs if None) and shut down again by :meth:`close`; an already running Ray (e.g. one
    connected to a cluster by the caller) is used as is and left running.
    """

    def __init__(self, n_workers: int | None = None) -> None:
        self._ray = _import_ray()
        self._requested = _check_n_workers(n_workers)
        self._owns_ray = False
        if not self._ray.is_initialized():
            self._ray.init(
                num_cpus=self._requested, include_dashboard=False, ignore_reinit_error=True
            )
            self._owns_ray = True

    @property
    def n_workers(self) -> int:
        """The requested worker count, else the CPUs Ray reports for the cluster."""
        if self._requested is not None:
            return self._requested
        if not self._ray.is_initialized():
            return 1
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def map_unordered(
        self, fn: Callable[[Any], Any], jobs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        if len(jobs) == 0:
            return
        ray = self._ray
        remote_fn = ray.remote(num_cpus=1)(fn)
        refs = [remote_fn.remote(job) for job in jobs]
        index_of = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    index = index_of[ref]
                    try:
                        result = ray.get(ref)
                    except Exception as exc:
                        err = JobError(f"job {index} failed: {type(exc).__name__}: {exc}", index)
                        raise err from exc
                    yield index, result
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)

    def close(self) -> None:
        if self._owns_ray and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns_ray = False
