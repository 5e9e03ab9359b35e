"""``SafetySpec.goal`` and ``preview_steps``: what filters used to read from the env (issue
21) is declared in the spec, validated and read-only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safe_explore import Box
from safe_explore.envs.cluttered_mav import ClutteredMAVEnv
from safe_explore.spec import SpecError


def test_the_goal_is_declared_validated_and_read_only():
    env = ClutteredMAVEnv()
    spec = env.safety_spec()
    np.testing.assert_array_equal(spec.goal.lo, env.goal.lo)
    with pytest.raises(ValueError, match="read-only"):
        spec.goal.lo[0] = 0.0
    with pytest.raises(SpecError, match=r"goal must be a bounded Box over the perceived"):
        dataclasses.replace(spec, goal=Box(np.zeros(3), np.ones(3)))
    with pytest.raises(SpecError, match="goal must be a bounded Box"):
        dataclasses.replace(spec, goal=Box(np.zeros(2), np.array([1.0, np.inf])))


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "4"])
def test_preview_steps_must_be_a_positive_integer(bad):
    spec = ClutteredMAVEnv().safety_spec()
    with pytest.raises(SpecError, match="preview_steps must be an integer >= 1"):
        dataclasses.replace(spec, preview_steps=bad)
    assert dataclasses.replace(spec, preview_steps=np.int64(7)).preview_steps == 7
