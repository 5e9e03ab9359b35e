"""SHERPA's decision-time work (issue 25 item 5, issue 23 item 6) keeps its decisions bit for
bit: the piecewise model's per-decision first boxes (:meth:`PiecewiseIntervalModel.
first_boxes`) and its leaner ``step_inputs`` give the same bits as the per-cell reference
path on many random inputs, and SHERPA's figure-8 decisions on ``PlanarQuadrotor-v0``
repeat the ones recorded before the work (``tests/data/sherpa_planar_decisions.json``,
recorded at the commit it names). Mutants: a first-boxes path that drops its rounding is
caught by the equality test, and a replay with the filter's backup test removed differs from
the record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safe_explore.filters.search import repeat_rows
from safe_explore.filters.sherpa import sherpa as sherpa_mod
from safe_explore.models import piecewise as pw
from safe_explore.models.inflated import InflatedModel
from safe_explore.models.piecewise import PiecewiseIntervalModel
from test_piecewise_compiled import _boxes, _random_model

RECORDS = Path(__file__).parent / "data" / "sherpa_planar_decisions.json"


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _same(a, b) -> bool:
    return all(x.shape == y.shape and (_bits(x) == _bits(y)).all()
               for x, y in zip(a, b, strict=True))


def _per_cell(model, lo, hi, u):
    """The reference: the per-cell path (``_image`` with each cell's own step_inputs)."""
    return model._image(lo, hi, lambda m, sl, sh, b: m.step_inputs(sl, sh, u[b], u[b]))


def _first_boxes_mismatches(model, n_boxes: int = 200, seed: int = 5) -> int:
    lo, hi = _boxes(model.base if isinstance(model, InflatedModel) else model, n_boxes, seed)
    rng = np.random.default_rng(seed + 1)
    bad = 0
    for q in range(n_boxes):
        k = int(rng.integers(1, 6))
        u = rng.uniform(-1.2, 1.2, (k, model.input_dim))
        first = sherpa_mod.first_boxes(model, lo[q], hi[q])
        got = first(u)
        base = model.base if isinstance(model, InflatedModel) else model
        blo, bhi = repeat_rows(lo[q], k), repeat_rows(hi[q], k)
        ref = _per_cell(base, blo, bhi, u)
        if isinstance(model, InflatedModel):
            ref = model.step_inputs(blo, bhi, u, u)  # the wrapper over the compiled path
            assert _same(model.base.step_inputs(blo, bhi, u, u), _per_cell(base, blo, bhi, u))
        bad += not (_same(got, ref) and _same(got, model.step_inputs(blo, bhi, u, u)))
    return bad


@pytest.mark.parametrize("which", ["random", "padded", "inflated", "rotorpy"])
def test_first_boxes_are_bit_identical_to_the_per_cell_path(which):
    if which == "rotorpy":
        from safe_explore.envs.rotorpy_room import rotorpy_model
        model = rotorpy_model()[0]
    else:
        model = _random_model(0 if which != "padded" else 1)
        if which == "padded":
            model = model.with_padding(np.full(3, 0.01), np.zeros(3))
        if which == "inflated":
            model = InflatedModel(model, np.full(3, 0.02), np.full(3, 0.01))
    base = model.base if isinstance(model, InflatedModel) else model
    assert base.first_boxes(base.domain.lo, base.domain.hi) is not None  # the fast path runs
    assert _first_boxes_mismatches(model) == 0
    # the draw meets several cells, an unknown cell and leaves the domain (random model)
    if which == "random":
        lo, hi = _boxes(model, 200, 5)
        met = [model.cells_meeting(a, b) for a, b in zip(lo, hi, strict=True)]
        assert any(len(c) > 1 and c[0] >= 0 for c in met)
        assert any(c[0] == -1 for c in met) and any(4 in c for c in met)


def test_a_first_boxes_mutant_without_outward_rounding_is_caught(monkeypatch):
    orig = pw._first_step_kernel

    def no_rounding(n_met, flat, pre_lo, pre_hi, slot, dlo, dhi, rel, absw, *rest):
        orig(n_met, flat, pre_lo, pre_hi, slot, dlo, dhi, 0.0, 0.0, *rest)

    monkeypatch.setattr(pw, "_first_step_kernel", no_rounding)
    assert _first_boxes_mismatches(_random_model(0), n_boxes=40) > 0


def test_first_boxes_fall_back_and_check_their_input():
    model = _random_model(0)
    with pytest.raises(ValueError, match="state box of shape"):
        model.first_boxes(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="inputs must have shape"):
        model.first_boxes(model.domain.lo, model.domain.hi)(np.zeros((2, 5)))

    class Own(PiecewiseIntervalModel):
        def step_inputs(self, lo, hi, u_lo, u_hi):
            return super().step_inputs(lo, hi, u_lo, u_hi)

    own = Own(model.dims, model.edges, model.cells, model.domain, model.actions, model.dt)
    assert own.first_boxes(model.domain.lo, model.domain.hi) is None  # its own step_inputs
    # ... and SHERPA's helper then uses step_inputs
    u = np.zeros((2, model.input_dim))
    lo = model.domain.lo + 0.1
    got = sherpa_mod.first_boxes(own, lo, lo)(u)
    assert _same(got, own.step_inputs(repeat_rows(lo, 2), repeat_rows(lo, 2), u, u))


def _replay(rec: dict, monkeypatch=None):
    """Re-run one recorded figure-8 episode (same env, filter seed, agent and reset seed as
    the recording): the executed inputs and modes."""
    from safe_explore.envs.planar_quadrotor import PlanarQuadrotorEnv
    from safe_explore.experiments import quadrotor_constraints as qc
    from safe_explore.filters import SafetyFilterWrapper

    cfg = qc.QuadrotorConstraintsConfig()
    env = PlanarQuadrotorEnv(max_steps=int(rec["max_steps"]))
    spec = env.safety_spec()
    seed = int(rec["seed"])
    w = SafetyFilterWrapper(env, qc.build_filter("sherpa", spec, cfg, seed))
    agent = qc.make_agent(rec["agent"], spec, cfg)
    obs, info = w.reset(seed=10_000 * seed, options={"scenario": qc.scenario(rec["scenario"])})
    agent.reset(10_000 * seed)
    executed, modes, done = [], [], False
    while not done:
        obs, _, term, trunc, info = w.step(np.asarray(agent.act(obs, info), dtype=np.float32))
        done = term or trunc
        d = info["safety"]
        executed.append([float(x) for x in np.asarray(d["executed"], dtype=np.float64).ravel()])
        modes.append(d["mode"])
    return executed, modes


def _records(n: int | None = None) -> list[dict]:
    recs = json.loads(RECORDS.read_text())["records"]
    return recs if n is None else recs[:n]


# a subset in the default suite (nominal and a vertex, LQR and random: every mode occurs);
# all 12 records in the slow one
_QUICK = [0, 2, 6, 9]


@pytest.mark.parametrize("k", _QUICK)
def test_planar_sherpa_decisions_repeat_the_record_bit_for_bit(k):
    rec = _records()[k]
    executed, modes = _replay(rec)
    assert modes == rec["modes"]
    assert executed == rec["executed"]  # floats compared exactly


def test_the_record_covers_every_mode_and_a_mutant_replay_differs(monkeypatch):
    recs = [_records()[k] for k in _QUICK]
    seen = {m for r in recs for m in r["modes"]}
    assert {"approved", "reproposed", "backup", "stuck"} <= seen
    # mutant: the backup test removed (every input's first box passes without a backup
    # search): the replay must differ from the record
    monkeypatch.setattr(sherpa_mod.Sherpa, "_backup_from",
                        lambda self, lo1, hi1: np.zeros(1, dtype=np.int64))
    rec = recs[0]
    executed, modes = _replay(rec)
    assert (modes, executed) != (rec["modes"], rec["executed"])


@pytest.mark.slow
def test_all_planar_records_repeat_bit_for_bit():
    for rec in _records():
        executed, modes = _replay(rec)
        assert modes == rec["modes"], (rec["scenario"], rec["agent"], rec["seed"])
        assert executed == rec["executed"], (rec["scenario"], rec["agent"], rec["seed"])
