"""The Ray path, on a local Ray instance (skipped when the [distributed] extra is absent)."""

import json

import pytest

ray = pytest.importorskip("ray")

from safe_explore.experiments.engine.executor import make_executor  # noqa: E402
from safe_explore.experiments.quadrotor_sherpa import (  # noqa: E402
    QuadrotorSherpaConfig,
    run_quadrotor_sherpa,
)


def test_ray_executor_matches_serial_on_a_small_experiment(tmp_path):
    cfg = dict(agents=("qlearning",), filters=("none", "sherpa"), episodes=3, seeds=(0,))
    run_quadrotor_sherpa(QuadrotorSherpaConfig(executor="serial", **cfg), tmp_path / "s",
                         progress=False)
    run_quadrotor_sherpa(QuadrotorSherpaConfig(executor="ray", workers=2, **cfg),
                         tmp_path / "r", progress=False)

    def numbers(p):
        rows = json.loads((p / "summary.json").read_text())
        return [{k: v for k, v in r.items() if not k.startswith("decision_ms")} for r in rows]

    assert numbers(tmp_path / "s") == numbers(tmp_path / "r")
    assert not ray.is_initialized()  # the executor shut down the Ray it started


def test_make_executor_ray_runs_jobs():
    with make_executor("ray", 2) as ex:
        out = dict(ex.map_unordered(lambda x: x * x, [-1, -2, 3]))
    assert out == {0: 1, 1: 4, 2: 9}
