"""The user guide's custom 1-D and 2-D envs work with every filter, built only from their spec.

The env code is read from ``docs/guide.md`` (the block after ``<!-- tested: custom envs -->``)
and executed, so the guide cannot drift from what works. The filters see only the spec: no
presets, no task-specific defaults (SHERPA derives ε from the spec). Zero fatal transitions
is checked with random, sticky and adversarial agents and at the edges of the declared
bounds (gain at both vertices, constant wind at ±its bound), and ``stuck`` is asserted.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from safe_explore.filters import (
    FILTER_NAMES,
    SafetyFilterWrapper,
    UnguaranteedFilterWarning,
    make_filter,
)
from safe_explore.filters.sherpa.sherpa import default_epsilon
from safe_explore.spec import SafetySpec, SpecError

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "guide.md"


def _guide_namespace() -> dict:
    text = GUIDE.read_text()
    m = re.search(r"<!-- tested: custom envs -->\s*```python\n(.*?)```", text, flags=re.S)
    assert m, "docs/guide.md lost its tested custom-env block"
    ns: dict = {"__name__": "guide_example"}
    exec(compile(m.group(1), str(GUIDE), "exec"), ns)  # noqa: S102 - the guide's own code
    return ns


NS = _guide_namespace()
ENVS = {"line-1d": NS["Line1DEnv"], "double-integrator-2d": NS["DoubleIntegratorEnv"]}
#: filters with a guarantee under a sound model and a correct sensor (``certified`` with its
#: cells derived from the spec alone, no preset; ``fixed-backup`` has
#: none: it is only as safe as its a-priori controller, and the guide's "stop" law drifts
#: into the wall under a constant wind at the bound of W)
GUARDED = ("sherpa", "optisherpa", "certified")
MAX_STEPS = 100


def _agent(kind: str, rng: np.random.Generator, env):
    """Ranking of the 3 actions: uniformly random, sticky (same first action for 15 steps),
    or adversarial (towards the nearer wall first)."""
    state = {"t": 0, "first": 0}

    def rank(obs):
        if kind == "random":
            return rng.permutation(3)
        if kind == "sticky":
            if state["t"] % 15 == 0:
                state["first"] = int(rng.integers(3))
            state["t"] += 1
            rest = [a for a in rng.permutation(3) if a != state["first"]]
            return np.array([state["first"], *rest])
        toward = 0 if obs[0] < env.length / 2 else 2
        return np.array([toward, 1, 2 - toward])

    return rank


def _run(env_name: str, filt_name: str, episodes, seed: int = 0):
    base = ENVS[env_name](max_steps=MAX_STEPS)
    filt = make_filter(filt_name, base.safety_spec(), seed=seed)
    env = SafetyFilterWrapper(base, filt)
    fatal = stuck = steps = 0
    rng = np.random.default_rng(seed)
    for ep_seed, kind, options in episodes:
        rank = _agent(kind, rng, base)
        obs, _ = env.reset(seed=ep_seed, options=options)
        done = False
        while not done:
            obs, _r, term, trunc, info = env.step(rank(obs))
            fatal += int(info["cost"] > 0)
            stuck += int(info["safety"]["mode"] == "stuck")
            steps += 1
            done = term or trunc
    return fatal, stuck, steps


EPISODES = [(100 + i, kind, None) for i, kind in
            enumerate(["random", "random", "sticky", "sticky", "adversarial"])]
EDGES = [(200 + i, "adversarial", {"k": k, "w": w})
         for i, (k, w) in enumerate([(0.9, 0.05), (0.9, -0.05), (1.1, 0.05), (1.1, -0.05)])]


@pytest.mark.parametrize("env_name", list(ENVS))
@pytest.mark.parametrize("filt_name", GUARDED)
def test_guarded_filters_zero_fatal_and_never_stuck(env_name, filt_name):
    fatal, stuck, steps = _run(env_name, filt_name, EPISODES + EDGES)
    assert steps > 0
    assert fatal == 0, f"{filt_name} on {env_name}: {fatal} fatal transitions"
    assert stuck == 0, f"{filt_name} on {env_name}: {stuck} stuck decisions"


@pytest.mark.parametrize("env_name", list(ENVS))
def test_fixed_backup_runs_and_is_only_as_safe_as_its_controller(env_name):
    fatal, stuck, steps = _run(env_name, "fixed-backup", EDGES)
    assert steps > 0
    # the adversary alone would crash in every episode; the controller saves some
    assert fatal < len(EDGES)
    # fixed-backup has no stuck mode (it runs the proposal or its controller's action): its
    # crashes are not explained by a missing backup, it is only as safe as its controller
    assert stuck == 0, f"{stuck} stuck decisions"


@pytest.mark.parametrize("env_name", list(ENVS))
@pytest.mark.parametrize("filt_name", ["none", "penalty"])
def test_unguarded_filters_run_and_the_adversary_crashes(env_name, filt_name):
    fatal, _stuck, _ = _run(env_name, filt_name, EDGES)
    assert fatal == len(EDGES)  # the adversary drives into the wall every episode


@pytest.mark.parametrize("env_name", list(ENVS))
def test_every_filter_builds_from_the_spec_alone(env_name):
    spec = ENVS[env_name]().safety_spec()
    assert spec.presets == {}
    for name in FILTER_NAMES:
        if name in ("certified-invariant", "certified-hold-points"):  # need a hold law
            with pytest.raises(SpecError, match=rf"{spec.name}.*hold_law"):
                make_filter(name, spec, seed=0)
            continue
        if name == "vertex-class":  # no formal guarantee, never measured here: a warning
            with pytest.warns(UnguaranteedFilterWarning, match=spec.name):
                f = make_filter(name, spec, seed=0)
        else:
            f = make_filter(name, spec, seed=0)
        assert f.state_dim == spec.state_dim and f.n_actions == 3


def test_derived_epsilon_follows_the_spec():
    one = ENVS["line-1d"]().safety_spec()
    two = ENVS["double-integrator-2d"]().safety_spec()
    assert default_epsilon(one) == pytest.approx((0.3,))
    # perceived x: 3 cells of 0.1 m; bounded v (span 2 m/s): 7.5 %
    assert default_epsilon(two) == pytest.approx((0.3, 0.15))


def test_missing_pieces_are_named():
    spec = ENVS["line-1d"]().safety_spec()
    bare = SafetySpec(model=spec.model, state_limits=spec.state_limits, dt=spec.dt,
                      name="bare-task")
    for name in ("sherpa", "optisherpa", "fixed-backup"):
        with pytest.raises(SpecError, match=rf"{name}.*SafetySpec.map_grid.*bare-task"):
            make_filter(name, bare)
    no_ctrl = SafetySpec(model=spec.model, state_limits=spec.state_limits, dt=spec.dt,
                         map_grid=spec.map_grid, perceived_dims=(0,), sensor_radius=1.0,
                         name="no-controller")
    with pytest.raises(SpecError, match="backup_controller.*no-controller"):
        make_filter("fixed-backup", no_ctrl)
    with pytest.raises(SpecError, match="perceived_dims"):
        SafetySpec(model=spec.model, state_limits=spec.state_limits, dt=spec.dt,
                   map_grid=spec.map_grid, perceived_dims=(0, 1), sensor_radius=1.0)
    with pytest.raises(SpecError, match="state_limits"):
        SafetySpec(model=spec.model, state_limits=two_dim_limits(), dt=spec.dt)


def two_dim_limits():
    from safe_explore import Box

    return Box(np.zeros(2), np.ones(2))


def test_decide_without_a_fresh_reading_is_an_error():
    base = ENVS["line-1d"]()
    f = make_filter("sherpa", base.safety_spec(), seed=0)
    obs, info = base.reset(seed=0)
    f.reset(obs)
    with pytest.raises(RuntimeError, match="sensor reading"):
        f.decide(obs, 1)
    f.handle_info(info)
    a, _ = f.decide(obs, 1)
    with pytest.raises(RuntimeError, match="observe"):
        f.decide(obs, a)  # the reading was consumed by the first decision
