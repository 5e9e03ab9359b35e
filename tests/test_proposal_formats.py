"""Every filter the library exposes accepts every proposal format (and names bad ones).

A proposal (``SafetyFilter.decide``, ``SafetyFilterWrapper.step``) is a single action index
(a Python or NumPy integer, or a 1-element array), a partial ranking (distinct actions,
fewer than ``n_actions``) or a full ranking (:func:`~safe_explore.filters.base.as_ranking`).
Every filter is driven through the wrapper for a few short episodes with each format; the
decision record must be consistent with the proposal. The corridor's zero-crash tests with
single-action agents live in ``tests/test_mav_corridor.py``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import pytest

from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.mav_corridor import MAVCorridorEnv
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.filters import (
    FILTER_NAMES,
    MODES,
    Decision,
    GraphMetricFilter,
    GraphShield,
    PreviewGraphShield,
    SafetyFilter,
    SafetyFilterWrapper,
    UnguaranteedFilterWarning,
    make_filter,
)
from safe_explore.geometry.grid import Grid
from safe_explore.graphs import generate_hypergraph, prune
from safe_explore.spec import SpecError

#: proposal formats, each derived from a best-first ranking of all actions
FORMATS: dict[str, Callable[[np.ndarray], object]] = {
    "int": lambda r: int(r[0]),
    "numpy-int": lambda r: np.int64(r[0]),
    "array-1": lambda r: np.array([r[0]]),
    "partial-3": lambda r: [int(a) for a in r[:3]],
    "full": lambda r: r.copy(),
}

#: bad proposals (for a 5+-action task) and the problem the error must name
BAD = [([1, 1], "repeats action 1"),
       ("n_actions", "outside the action set"),
       (-1, "outside the action set"),
       (1.5, "integer index or an integer-typed ranking"),
       ([], "action index or a 1-D ranking"),
       # a float vector is never read as a ranking, whole or not (issue 29: [1.0, 0.0] meant
       # as the force +x once ran action 1)
       (2.0, "float vector is never read as indices"),
       (np.array([1.0, 0.0]), "float vector is never read as indices"),
       (np.array([0.0, 1.0]), "float vector is never read as indices"),
       ([1.0, 1.0], "float vector is never read as indices")]


@pytest.fixture(scope="module")
def corridor_graph():
    env = MAVCorridorEnv()
    return generate_hypergraph(env.bounding_model, env.graph_grid)


@pytest.fixture(scope="module")
def quad_graph():
    """A small graph of the quadrotor's model: 0.5-cells over the room x speed limits."""
    spec = Quadrotor2DEnv().safety_spec()
    grid = Grid(np.array([0.0, 0.0, -2.0, -2.0]), np.full(4, 0.5), (12, 8, 8, 8))
    return generate_hypergraph(spec.model, grid)


def _quad_case(name: str):
    def build(graphs):
        env = Quadrotor2DEnv(max_steps=12)
        with warnings.catch_warnings():  # vertex-class is not measured on the quadrotor
            warnings.simplefilter("ignore", UnguaranteedFilterWarning)
            return env, make_filter(name, env.safety_spec(), seed=0)
    return build


def _graph_metric_case(graphs):
    env = Quadrotor2DEnv(max_steps=12)
    return env, GraphMetricFilter(env.safety_spec(), graphs["quad"], None)


def _graph_shield_case(graphs):
    env = MAVCorridorEnv(max_steps=60)
    env.reset(seed=0)
    return env, GraphShield(prune(graphs["corridor"], env.envelope_at(0)), env.state_dims,
                            env.observation_space.shape[0])


def _preview_case(fallback: str):
    def build(graphs):
        env = MAVCorridorEnv(max_steps=60)
        bounds = env.safety_spec().envelope_bounds if fallback == "anchor" else None
        return env, PreviewGraphShield.from_spec(env.safety_spec(), graphs["corridor"],
                                                 fallback, env.params.preview_steps, bounds)
    return build


def _f16_case(name: str):
    def build(graphs):
        env = F16AltitudeEnv(max_steps=12)
        return env, make_filter(name, env.safety_spec(), seed=0)
    return build


#: filters that need a task's a-priori hold law (the F-16's), not the quadrotor's
F16_ONLY = ("certified-invariant",)
#: filters of continuous tasks only (no finite action set, so no index or ranking
#: proposals): the continuous rotorpy room's hold points
CONTINUOUS_ONLY = ("certified-hold-points",)
#: every filter the library exposes, each on a task it suits
CASES = {**{f"quadrotor/{name}": _quad_case(name) for name in FILTER_NAMES
            if name not in F16_ONLY + CONTINUOUS_ONLY},
         **{f"f16/{name}": _f16_case(name) for name in F16_ONLY},
         "quadrotor/graph-metric": _graph_metric_case,
         "corridor/graph-shield-fixed": _graph_shield_case,
         "corridor/graph-shield": _preview_case("anchor"),
         "corridor/graph-shield-plain": _preview_case("none")}


@pytest.fixture(scope="module")
def graphs(corridor_graph, quad_graph):
    return {"corridor": corridor_graph, "quad": quad_graph}


def _base_ranking(env, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random ranking; in the corridor, half of the time the actions ordered towards the
    nearer wall (so that the shields' fallbacks are reached with every format)."""
    n = int(env.action_space.n)
    if isinstance(env.unwrapped, MAVCorridorEnv) and rng.random() < 0.5:
        e, _, h_lo, h_hi = obs
        order = np.arange(n)
        return order[::-1].copy() if h_hi - e < e + h_lo else order
    return rng.permutation(n)


@pytest.mark.parametrize("fmt", list(FORMATS))
@pytest.mark.parametrize("case", list(CASES))
def test_every_filter_takes_every_proposal_format(graphs, case, fmt):
    env, filt = CASES[case](graphs)
    assert isinstance(filt, SafetyFilter)
    wrapped = SafetyFilterWrapper(env, filt)
    n = int(env.action_space.n)
    fields = set(Decision.__dataclass_fields__)
    steps, modes = 0, set()
    for episode in range(2):
        rng = np.random.default_rng(episode)
        obs, _ = wrapped.reset(seed=episode)
        done = False
        while not done:
            ranking = _base_ranking(env, obs, rng)
            proposal = FORMATS[fmt](ranking)
            obs, _, term, trunc, info = wrapped.step(proposal)
            d = info["safety"]
            rec = Decision(**{k: d[k] for k in fields})
            assert isinstance(d["executed"], int | np.integer)
            assert 0 <= d["executed"] < n and d["executed"] == rec.action
            assert rec.proposed == int(ranking[0])  # the first proposed action
            assert rec.n_proposals >= 1
            assert rec.mode in MODES
            if rec.mode == "approved":
                assert rec.action == rec.proposed and not rec.intervened
            modes.add(rec.mode)
            steps += 1
            done = term or trunc
    assert steps >= 2
    if case == "corridor/graph-shield":  # the fallback was reached with this format too
        assert "backup" in modes and "stuck" not in modes


@pytest.mark.parametrize("case", list(CASES))
def test_bad_proposals_are_named_by_every_filter(graphs, case):
    env, filt = CASES[case](graphs)
    wrapped = SafetyFilterWrapper(env, filt)
    n = int(env.action_space.n)
    obs, _ = wrapped.reset(seed=0)
    for bad, message in BAD:
        proposal = n if isinstance(bad, str) else bad
        with pytest.raises(ValueError, match=message):
            wrapped.step(proposal)
        with pytest.raises(ValueError, match=message):
            filt.decide(obs, proposal)
    # a rejected proposal leaves the filter usable
    _, _, _, _, info = wrapped.step(0)
    assert info["safety"]["proposed"] == 0


@pytest.mark.parametrize("name", CONTINUOUS_ONLY)
def test_a_continuous_only_filter_refuses_a_finite_action_task(name):
    with pytest.raises(SpecError, match=name):
        make_filter(name, Quadrotor2DEnv().safety_spec(), seed=0)
