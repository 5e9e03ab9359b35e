"""Serial, process and Ray runs of one sweep give identical numbers, whatever the worker
count (timing fields aside): the summary and every stored job result."""

from __future__ import annotations

import pytest

import sweep_cases as sc
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig, run_quadrotor_sherpa


def _run(out, executor: str, workers: int | None):
    run_quadrotor_sherpa(QuadrotorSherpaConfig(**sc.config_kwargs(executor, workers)), out,
                         progress=False)
    return sc.summary_numbers(out), sc.job_numbers(out)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = sc.reference_run(tmp_path_factory)
    return sc.summary_numbers(out), sc.job_numbers(out)


@pytest.mark.slow
def test_serial_runs_are_repeatable(tmp_path, serial):
    assert _run(tmp_path / "again", "serial", None) == serial


@pytest.mark.slow  # the default suite's process-vs-serial check: tests/test_experiment.py
def test_process_executor_matches_serial(tmp_path, serial):
    summary, jobs = _run(tmp_path / "p3", "process", 3)
    assert len(jobs) == sc.N_JOBS
    assert summary == serial[0]
    assert jobs == serial[1]


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2, 4, None])
def test_process_executor_matches_serial_any_worker_count(tmp_path, serial, workers):
    assert _run(tmp_path / f"p{workers}", "process", workers) == serial


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2, 3])
def test_ray_executor_matches_serial_any_worker_count(tmp_path, serial, workers):
    pytest.importorskip("ray")
    assert _run(tmp_path / f"r{workers}", "ray", workers) == serial


@pytest.mark.slow
def test_the_comparison_sees_a_different_run(tmp_path, serial):
    """Not vacuous: another seed set gives other numbers."""
    kw = sc.config_kwargs("serial") | {"seeds": (4, 5, 6)}
    run_quadrotor_sherpa(QuadrotorSherpaConfig(**kw), tmp_path / "other", progress=False)
    assert sc.summary_numbers(tmp_path / "other") != serial[0]
