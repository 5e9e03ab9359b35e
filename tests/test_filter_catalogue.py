"""The filter catalogue says what each filter guarantees and needs, and it is true.

``needs``: removing any listed spec field makes the filter refuse with a ``SpecError``
naming it (so the catalogue cannot claim less than the code checks); ``measured``
filters warn on tasks they were never measured on and not on the one they were; the
guide's table lists every filter with its catalogue level.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

import pytest

from safe_explore.envs.cluttered_mav import ClutteredMAVEnv
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.filters import (
    FILTER_CATALOGUE,
    FILTER_NAMES,
    GUARANTEE_LEVELS,
    FilterCard,
    UnguaranteedFilterWarning,
    make_filter,
)
from safe_explore.spec import SpecError

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "guide.md"


def test_every_named_filter_has_a_card():
    assert tuple(FILTER_CATALOGUE) == FILTER_NAMES
    for name, card in FILTER_CATALOGUE.items():
        assert card.name == name and card.guarantee in GUARANTEE_LEVELS and card.premise
    with pytest.raises(ValueError, match="guarantee must be one of"):
        FilterCard("x", "proven", "…")


@pytest.mark.parametrize("name", [n for n in FILTER_NAMES if FILTER_CATALOGUE[n].needs])
def test_a_filter_refuses_a_spec_without_what_it_needs(name):
    spec = Quadrotor2DEnv().safety_spec()
    for field in FILTER_CATALOGUE[name].needs:
        if getattr(spec, field) is None:  # the quadrotor has no hold law
            bare = spec
        elif field == "map_grid":  # the spec ties the sensor's fields to the map
            bare = dataclasses.replace(spec, map_grid=None, perceived_dims=(),
                                       sensor_radius=None)
        else:
            bare = dataclasses.replace(spec, **{field: None})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnguaranteedFilterWarning)
            with pytest.raises(SpecError, match=field):
                make_filter(name, bare, seed=0)


def test_vertex_class_warns_off_its_measured_task_and_not_on_it():
    with pytest.warns(UnguaranteedFilterWarning, match=r"no formal guarantee.*Quadrotor2D"):
        make_filter("vertex-class", Quadrotor2DEnv().safety_spec(),
                    {"position_cell": 1.0, "velocity_cell": 0.5})
    spec = ClutteredMAVEnv().safety_spec()
    assert spec.name in FILTER_CATALOGUE["vertex-class"].measured_on
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnguaranteedFilterWarning)
        make_filter("vertex-class", spec, {"position_cell": 1.0, "velocity_cell": 0.5})
    for name in ("certified", "sherpa"):  # guaranteed filters never warn
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnguaranteedFilterWarning)
            make_filter(name, Quadrotor2DEnv().safety_spec(), seed=0)


def test_the_guides_table_is_the_catalogue():
    text = GUIDE.read_text()
    rows = dict(re.findall(r"^\| `([a-z-]+)` \| (certified|conditional|measured|none) \|",
                           text, flags=re.M))
    assert rows == {n: c.guarantee for n, c in FILTER_CATALOGUE.items()}
