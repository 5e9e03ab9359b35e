"""``kill -9`` a sweep mid-way, resume it, and nothing is lost (real processes).

The killed sweep runs through the CLI in its own process (process and local Ray
executors). After the kill, the stored results are a strict, non-empty subset of the jobs;
the resumed run computes exactly the missing ones (none lost, none duplicated: the files
stored before the kill are byte-identical afterwards) and its summary is identical, timing
fields aside, to that of an uninterrupted serial run. A partial temporary file, as a kill
during a write leaves it, is never read as a result.
"""

from __future__ import annotations

import json
import sys

import pytest

import sweep_cases as sc
from safe_explore.experiments.engine.runner import job_filename
from safe_explore.experiments.quadrotor_sherpa import QuadrotorSherpaConfig, run_quadrotor_sherpa

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="needs kill -9 and process sessions")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return sc.reference_run(tmp_path_factory)


def _check_resumed(out, reference, before: dict[str, bytes], proc) -> None:
    n_before = len(before)
    assert 0 < n_before < sc.N_JOBS, f"the kill did not land mid-way ({n_before} stored)"
    assert f"resumed {n_before} of {sc.N_JOBS} jobs" in proc.stderr
    after = sc.job_files(out)
    assert len(after) == sc.N_JOBS  # none lost
    for name, data in before.items():  # none recomputed, none overwritten
        assert after[name] == data, f"{name} changed on resume"
    jobs = sc.job_numbers(out)  # every file a complete result; no key twice
    assert len(jobs) == sc.N_JOBS
    assert jobs == sc.job_numbers(reference)
    assert sc.summary_numbers(out) == sc.summary_numbers(reference)


def test_process_sweep_killed_midway_resumes_to_the_same_summary(tmp_path, reference):
    out = tmp_path / "killed"
    sc.kill_midway(out, "process", workers=2)
    before = sc.job_files(out)
    assert not (out / "summary.json").exists()
    proc = sc.run_cli(out, "process", workers=2)
    _check_resumed(out, reference, before, proc)


@pytest.mark.slow  # two local Ray start-ups: ~50 s on a loaded 2-core machine
def test_ray_sweep_killed_midway_resumes_to_the_same_summary(tmp_path, reference):
    pytest.importorskip("ray")
    out = tmp_path / "killed"
    sc.kill_midway(out, "ray", workers=2)
    before = sc.job_files(out)
    proc = sc.run_cli(out, "ray", workers=2)
    _check_resumed(out, reference, before, proc)


def test_partial_files_left_by_a_kill_are_never_read_as_results(tmp_path, reference, capsys):
    """What a kill during a write can leave: the atomic writer's temporary file (a prefix
    of a result) next to a missing result. Resuming ignores it and computes the job."""
    out = tmp_path / "partial"
    jobs_dir = out / "jobs"
    jobs_dir.mkdir(parents=True)
    ref_files = sc.job_files(reference)
    names = sorted(ref_files)
    for name in names[:3]:  # three finished jobs
        (jobs_dir / name).write_bytes(ref_files[name])
    victim = names[3]
    partial = ref_files[victim][: len(ref_files[victim]) // 2]
    (jobs_dir / f".{victim}.k1ll3d.tmp").write_bytes(partial)  # atomic_write_with's name
    run_quadrotor_sherpa(QuadrotorSherpaConfig(**sc.config_kwargs("serial")), out,
                         progress=False)
    assert f"resumed 3 of {sc.N_JOBS} jobs" in capsys.readouterr().err
    assert sc.job_numbers(out) == sc.job_numbers(reference)
    assert sc.summary_numbers(out) == sc.summary_numbers(reference)
    assert json.loads((jobs_dir / victim).read_text())["key"] in sc.job_numbers(reference)


def test_job_file_names_cover_the_sweep(reference):
    keys = set(sc.job_numbers(reference))
    assert len(keys) == sc.N_JOBS
    assert {job_filename(k) for k in keys} == set(sc.job_files(reference))
