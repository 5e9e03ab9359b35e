"""The "Your own system" chapter's example (examples/own_system.py, docs/own_system.md) runs
as the chapter says, in a short version: the hand-written model is sound by sampling, the
sensor matches the true geometry, too little data warns and enough does not, and random
rankings through the filters (half the episodes at the extremes of friction and wind) give
crashes without a filter and none with SHERPA or the certified filter (hand-written and
identified model, default settings); stuck decisions are counted and reported."""

from __future__ import annotations

import re
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from safe_explore import Box
from safe_explore.models import check_bounding_model
from safe_explore.models.identification import IdentificationWarning
from safe_explore.perception import check_sensor

ROOT = Path(__file__).resolve().parents[1]
CHAPTER = ROOT / "docs" / "own_system.md"
sys.path.insert(0, str(ROOT / "examples"))
try:
    import own_system as ex
finally:
    sys.path.pop(0)

EPISODES = 5
REGION = Box(np.array([0.0, 0.0, -ex.V_MAX, -ex.V_MAX]),
             np.array([ex.ARENA, ex.ARENA, ex.V_MAX, ex.V_MAX]))
THETA = Box(np.array([ex.MU[0]]), np.array([ex.MU[1]]))
W = Box(np.full(2, -ex.WIND), np.full(2, ex.WIND))


def _blocks(marker: str) -> list[str]:
    return re.findall(rf"<!-- {marker} -->\s*```python\n(.*?)```", CHAPTER.read_text(),
                      flags=re.S)


@pytest.fixture(scope="module")
def chapter():
    """The chapter's tested blocks, run in order in the example's namespace (no warning);
    the namespace afterwards (``res``: the identified model of 8,000 transitions)."""
    blocks = _blocks("tested: own system")
    assert len(blocks) >= 3, "docs/own_system.md lost its tested blocks"
    ns = dict(vars(ex))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for code in blocks:
            exec(compile(code, str(CHAPTER), "exec"), ns)  # noqa: S102 - the chapter's code
    return ns


@pytest.fixture(scope="module")
def identified(chapter):
    """The chapter's identified model: 8,000 transitions, margin 0.25."""
    return chapter["res"]


def test_the_chapter_quotes_the_example_word_for_word():
    source = (ROOT / "examples" / "own_system.py").read_text()
    excerpts = _blocks("from the example")
    assert len(excerpts) >= 5
    stale = [code.splitlines()[0] for code in excerpts if code not in source]
    assert not stale, f"docs/own_system.md quotes code the example no longer has: {stale}"


def test_the_chapter_blocks_give_the_figures_it_quotes(chapter):
    assert chapter["rep"].n_escapes == 0 and chapter["rep"].n_samples == 600_000
    assert chapter["sc"].n_missed == 0 and chapter["sc"].n_fatal_points == 62_616


def test_hand_model_is_sound_and_the_sensor_matches_the_geometry():
    rep = check_bounding_model(ex.hand_model(), ex.true_step, REGION, THETA, W, n_boxes=500,
                               states_per_box=50, steps=3)
    assert rep.sound, rep
    sc = check_sensor(ex.make_sensor(), ex.is_fatal, samples_per_cell=16)
    assert sc.ok and sc.n_fatal_points > 0
    # the check is not vacuous: a plant with twice the declared wind escapes
    loud = check_bounding_model(ex.hand_model(), lambda s, a, th, w: ex.true_step(s, a, th, 2 * w),
                                REGION, THETA, W, n_boxes=500, states_per_box=50)
    assert not loud.sound


def test_too_little_data_warns_enough_does_not(identified):
    with pytest.warns(IdentificationWarning, match="held-out transitions escape.*from 600 "
                                                   "transitions"):
        few = ex.identified_model(600, 0.1)
    assert few.n_escapes > 0
    assert identified.n_escapes == 0 and identified.n_fit == 8000
    assert identified.n_validation == 4000
    rep = check_bounding_model(identified.model, ex.true_step, REGION, THETA, W,
                               n_boxes=500, states_per_box=50)
    assert rep.sound, rep


@pytest.mark.parametrize("name,model", [("none", "hand"), ("sherpa", "hand"),
                                        ("certified", "hand"), ("certified", "identified")])
def test_filters_on_the_point_mass(name, model, identified, capsys):
    m = None if model == "hand" else identified.model
    out = ex.run_filter(name, model=m, episodes=EPISODES, max_steps=150)
    with capsys.disabled():
        print(f"\n{name} ({model} model): {out}")
    assert out["steps"] > 0
    if name == "none":
        assert out["fatal"] > 0  # random forces hit a wall or the disc
        return
    assert out["fatal"] == 0, out
    assert out["monitor"]["violations"] == 0, out  # the model held on every step
    if name == "certified":
        assert out["stuck"] == 0, out  # a certified start: never stuck
