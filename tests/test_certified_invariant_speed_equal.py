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
        V, absV, VT, absVT, h, touch, lo, hi = rows.fget(self)
        return V[:0], absV[:0], VT[:, :0], absVT[:, :0], h[:0], touch[:0], lo, hi

    monkeypatch.setattr(inv.InvariantPolytope, "_box_rows", property(no_rows))
    assert not all(_same(r) for r in recs)


def _reference_hold_box(V, h, touches, axes, lo, hi, c, r, prefer):
    """The hold test row by row in plain Python floats (the kernel before the blocked
    products): the hold value ``(p,)`` or None."""
    p = len(axes)
    a, b = list(lo), list(hi)
    mixed = []
    for j in range(V.shape[0]):
        vc = 0.0
        vr = 0.0
        for q in range(V.shape[1]):
            vc += float(V[j, q]) * float(c[q])
            vr += abs(float(V[j, q])) * float(r[q])
        slack = h[j] - vr - 1e-12 * (h[j] + vr + abs(vc))
        if slack < 0.0:
            return None
        t = touches[j]
        if t == -1:
            if abs(vc) > slack:
                return None
            continue
        if t == -2:
            mixed.append((j, slack, vc))
            continue
        ve = float(V[j, axes[t]])
        t1, t2 = sorted(((vc - slack) / ve, (vc + slack) / ve))
        a[t], b[t] = max(a[t], t1), min(b[t], t2)
        if a[t] > b[t]:
            return None
    for attempt in range(2):
        cand = [min(max(float(prefer[k]), a[k]), b[k]) if attempt == 0 else 0.5 * (a[k] + b[k])
                for k in range(p)]
        fits = True
        for j, slack, vc in mixed:
            ve = 0.0
            for k in range(p):
                ve += float(V[j, axes[k]]) * cand[k]
            if abs(vc - ve) > slack - 1e-12 * (abs(vc) + abs(ve)):
                fits = False
                break
        if fits:
            return cand
    return None


def test_the_blocked_hold_kernel_equals_the_row_by_row_test_bit_for_bit():
    from safe_explore.filters.certified import invariant_set as inv
    rng = np.random.default_rng(7)
    J, n = 77, 5  # not a multiple of the block: a partial last block
    V = rng.normal(size=(J, n))
    V[rng.random((J, n)) < 0.3] = 0.0
    V[:n] = np.eye(n)
    h = np.abs(V) @ np.ones(n) * rng.uniform(0.3, 1.0, J)
    axes = np.array([0, 2], dtype=np.int64)
    nz = V[:, axes] != 0.0
    touches = np.where(nz.sum(1) == 0, -1, np.where(nz.sum(1) > 1, -2,
                                                    np.argmax(nz, 1))).astype(np.int64)
    lo, hi = np.array([-0.5, -0.4]), np.array([0.5, 0.6])
    K = 400
    C = rng.uniform(-0.6, 0.6, (K, n))
    R = rng.uniform(0.0, 0.5, (K, n)) * (rng.random((K, 1)) < 0.7)
    pref = rng.uniform(-0.7, 0.7, (K, 2))
    out = np.empty((K, 2))
    ok = np.empty(K, dtype=np.bool_)
    absV = np.abs(V)
    inv._hold_box_kernel(V, absV, np.ascontiguousarray(V.T), np.ascontiguousarray(absV.T), h,
                         touches, axes, lo, hi, C, R, pref, out, ok)
    n_ok = 0
    for i in range(K):
        ref = _reference_hold_box(V, h, touches, axes, lo, hi, C[i], R[i], pref[i])
        assert bool(ok[i]) == (ref is not None), i
        if ref is not None:
            n_ok += 1
            assert out[i].tolist() == ref, i  # floats compared exactly
    assert 0.1 * K < n_ok < 0.9 * K  # both verdicts occur
    assert (touches == -2).any() and (touches == -1).any()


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
