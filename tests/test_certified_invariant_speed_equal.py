"""The ``certified-invariant`` filter's decision-time work on the planar quadrotor (issue 23
item 6) keeps its decisions bit for bit: seeded episodes (nominal and 4 vertex scenarios;
random, sticky and LQR proposals) repeat the executed inputs, modes and hold values recorded
before the work (``tests/data/certified_invariant_planar_decisions.json``, recorded at the
commit it names). Mutant: a replay with the polytope's rows removed from the hold test
differs from the record.

Record again (only for a deliberate behaviour change, saying so):
``.venv/bin/python tests/test_certified_invariant_speed_equal.py --record``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

RECORDS = Path(__file__).parent / "data" / "certified_invariant_planar_decisions.json"
SCENARIOS = ("nominal", "m-lo_I-lo_+W_+W", "m-hi_I-hi_-W_-W", "m-lo_I-hi_+W_-W",
             "m-hi_I-lo_-W_+W")
AGENTS = ("random", "sticky", "lqr")
SEEDS = (100,)
MAX_STEPS = 80
STICKY_HOLD = 6  # steps a sticky proposal is held


class _Sticky:
    """A uniform draw on ``U = [-1, 1]²`` held for :data:`STICKY_HOLD` steps (seeded)."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.u = np.zeros(2)
        self.t = 0

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.t = 0

    def act(self, obs, info) -> np.ndarray:
        if self.t % STICKY_HOLD == 0:
            self.u = self.rng.uniform(-1.0, 1.0, 2)
        self.t += 1
        return self.u


@cache
def _spec(max_steps: int):
    from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv
    return PlanarQuadrotorEnv(max_steps=max_steps).safety_spec()


def _run(rec: dict[str, Any]) -> tuple[list[list[float]], list[str], list[list[float]]]:
    """Re-run one episode (env, filter seed, agent and reset seed of ``rec``): the executed
    inputs, the modes and the filter's hold values after each decision."""
    from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv
    from safe_explore.experiments import quadrotor_constraints as qc
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    env = PlanarQuadrotorEnv(max_steps=int(rec["max_steps"]))
    spec = env.safety_spec()
    seed = int(rec["seed"])
    f = make_filter("certified-invariant", spec, seed=seed)
    w = SafetyFilterWrapper(env, f)
    agent: Any = (_Sticky() if rec["agent"] == "sticky"
                  else qc.make_agent(rec["agent"], spec, qc.QuadrotorConstraintsConfig()))
    obs, info = w.reset(seed=10_000 * seed, options={"scenario": qc.scenario(rec["scenario"])})
    agent.reset(10_000 * seed)
    executed, modes, holds, done = [], [], [], False
    while not done:
        obs, _, term, trunc, info = w.step(np.asarray(agent.act(obs, info), dtype=np.float32))
        done = term or trunc
        d = info["safety"]
        executed.append([float(x) for x in np.asarray(d["executed"], dtype=np.float64).ravel()])
        modes.append(d["mode"])
        holds.append([] if f.hold is None
                     else [float(x) for x in np.atleast_1d(np.asarray(f.hold, np.float64))])
    return executed, modes, holds


def _records() -> list[dict]:
    return json.loads(RECORDS.read_text())["records"]


def _same(rec: dict) -> bool:
    executed, modes, holds = _run(rec)
    return (modes, executed, holds) == (rec["modes"], rec["executed"], rec["holds"])


# a subset in the default suite (each agent, nominal and vertices); every record in the slow one
_QUICK = [0, 4, 8, 9, 13]


@pytest.mark.parametrize("k", _QUICK)
def test_certified_invariant_decisions_repeat_the_record_bit_for_bit(k):
    rec = _records()[k]
    executed, modes, holds = _run(rec)
    assert modes == rec["modes"]
    assert executed == rec["executed"]  # floats compared exactly
    assert holds == rec["holds"]


def test_the_record_covers_the_search_and_mutant_replays_differ(monkeypatch):
    from safe_explore.filters.certified import invariant_set as inv
    recs = [_records()[k] for k in _QUICK]
    seen = {m for r in recs for m in r["modes"]}
    assert {"approved", "reproposed"} <= seen
    assert not any(m == "stuck" for r in recs for m in r["modes"])
    # mutant: the polytope's rows dropped from the hold test (only the hold box is checked)
    rows = inv.InvariantPolytope._box_rows

    def no_rows(self):
        V, absV, h, touch, lo, hi = rows.fget(self)
        return V[:0], absV[:0], h[:0], touch[:0], lo, hi

    monkeypatch.setattr(inv.InvariantPolytope, "_box_rows", property(no_rows))
    assert not all(_same(r) for r in recs)


@pytest.mark.slow
def test_all_certified_invariant_records_repeat_bit_for_bit():
    for rec in _records():
        assert _same(rec), (rec["scenario"], rec["agent"], rec["seed"])


def _record() -> None:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent, check=True).stdout.strip()
    recs = []
    for scn in SCENARIOS:
        for agent in AGENTS:
            for seed in SEEDS:
                rec: dict[str, Any] = {"scenario": scn, "agent": agent, "seed": seed,
                                       "max_steps": MAX_STEPS}
                rec["executed"], rec["modes"], rec["holds"] = _run(rec)
                recs.append(rec)
    RECORDS.write_text(json.dumps({
        "commit": commit,
        "note": "certified-invariant on PlanarQuadrotor-v0 figure-8 (executed inputs, modes, "
                "hold values), recorded before the decision-time work of issue 23 item 6; "
                "tests/test_certified_invariant_speed_equal.py replays them",
        "records": recs}))


if __name__ == "__main__":
    if sys.argv[1:] == ["--record"]:
        _record()
