"""Tests for safe_explore.agents: discretisation, tabular learners, ranking, validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_explore.agents import (
    AGENT_NAMES,
    Agent,
    QLearningAgent,
    RandomAgent,
    SarsaAgent,
    TileCoder,
    UniformDiscretiser,
    make_agent,
)

# --------------------------------------------------------------------------- helpers


def grid_2d() -> UniformDiscretiser:
    # x in [0, 4) with 4 bins (width 1), y in [-1, 1] with 2 bins (width 1).
    return UniformDiscretiser(low=[0.0, -1.0], high=[4.0, 1.0], bins=[4, 2])


def chain_discretiser() -> UniformDiscretiser:
    return UniformDiscretiser(low=[0.0], high=[1.0], bins=[2])


CHAIN_OBS = (np.array([0.25]), np.array([0.75]))


def chain_step(state: int, action: int) -> tuple[int, float, bool]:
    """Tiny 2-state chain: action 1 moves right (reward 1 on leaving state 1, terminal);
    action 0 resets to state 0 with reward 0."""
    if action == 1:
        if state == 1:
            return 1, 1.0, True
        return 1, 0.0, False
    return 0, 0.0, False


def train_on_chain(agent: Agent, episodes: int, on_policy: bool) -> None:
    for _ in range(episodes):
        s = 0
        a = agent.act(CHAIN_OBS[s])
        for _ in range(30):
            s2, r, term = chain_step(s, a)
            a2 = agent.act(CHAIN_OBS[s2])
            agent.update(CHAIN_OBS[s], a, r, CHAIN_OBS[s2], term, a2 if on_policy else None)
            if term:
                break
            s, a = s2, a2
        agent.end_episode()


# --------------------------------------------------------------------------- discretiser


def test_discretiser_hand_cases() -> None:
    d = grid_2d()
    assert d.n_states == 8
    assert d.dim == 2
    # C-order ravel: index = ix * 2 + iy
    assert d.index([0.0, -1.0]) == 0
    assert d.index([0.5, 0.5]) == 1
    assert d.index([1.0, -0.5]) == 2  # left edge of bin 1 belongs to bin 1
    assert d.index([3.99, 0.0]) == 7  # y = 0.0 is the lower edge of y-bin 1
    assert d.index([4.0, 1.0]) == 7  # upper bound belongs to the last bin


def test_discretiser_clips_outside_box() -> None:
    d = grid_2d()
    assert d.index([-100.0, -5.0]) == 0
    assert d.index([100.0, 5.0]) == 7
    assert d.index([2.5, 50.0]) == 2 * 2 + 1
    assert d.index([np.inf, -np.inf]) == 3 * 2 + 0


def test_discretiser_one_bin_maps_everything_to_zero() -> None:
    d = UniformDiscretiser(low=[0.0, 0.0], high=[1.0, 1.0], bins=[1, 1])
    assert d.n_states == 1
    assert d.index([0.3, 7.0]) == 0


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-10, 10, allow_nan=False), st.floats(-3, 3, allow_nan=False)),
        min_size=1,
        max_size=40,
    )
)
def test_batched_indices_equal_per_item(points: list[tuple[float, float]]) -> None:
    d = grid_2d()
    batch = np.array(points, dtype=np.float64)
    got = d.indices(batch)
    assert got.dtype == np.int64
    assert got.shape == (len(points),)
    np.testing.assert_array_equal(got, [d.index(p) for p in batch])
    assert np.all((got >= 0) & (got < d.n_states))


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"low": [0.0, 0.0], "high": [1.0], "bins": [2, 2]}, "shapes disagree"),
        ({"low": [0.0, 1.0], "high": [1.0, 1.0], "bins": [2, 2]}, "low must be < high"),
        ({"low": [0.0], "high": [1.0], "bins": [0]}, "bins must be >= 1"),
        ({"low": [0.0], "high": [1.0], "bins": [1.5]}, "bins must be integers"),
    ],
)
def test_discretiser_validation(kwargs: dict, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        UniformDiscretiser(**kwargs)


def test_discretiser_rejects_bad_obs() -> None:
    d = grid_2d()
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(2,\)"):
        d.index([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        d.index([np.nan, 0.0])
    with pytest.raises(ValueError, match="expected"):
        d.indices(np.zeros((3, 3)))


def test_tile_coder() -> None:
    tc = TileCoder(low=[0.0, 0.0], high=[1.0, 1.0], bins=[4, 4], n_tilings=3, rng_offsets_seed=7)
    per_tiling = 5 * 5
    assert tc.n_features == 3 * per_tiling
    act = tc.active([0.3, 0.9])
    assert act.dtype == np.int64
    assert act.shape == (3,)
    for t, f in enumerate(act):
        assert t * per_tiling <= f < (t + 1) * per_tiling
    # tiling 0 is unshifted: (0.3, 0.9) -> cell (1, 3) in a 5x5 grid
    assert act[0] == 1 * 5 + 3
    # deterministic given the seed
    tc2 = TileCoder(low=[0.0, 0.0], high=[1.0, 1.0], bins=[4, 4], n_tilings=3, rng_offsets_seed=7)
    np.testing.assert_array_equal(tc2.active([0.3, 0.9]), act)
    np.testing.assert_array_equal(tc2.offsets, tc.offsets)
    assert np.all((tc.offsets >= 0) & (tc.offsets < 1))
    # clipping keeps features in range
    far = tc.active([-50.0, 50.0])
    assert np.all((far >= 0) & (far < tc.n_features))
    with pytest.raises(ValueError, match="n_tilings"):
        TileCoder(low=[0.0], high=[1.0], bins=[2], n_tilings=0)


# --------------------------------------------------------------------------- learning


def test_qlearning_single_update_value() -> None:
    agent = QLearningAgent(discretiser=chain_discretiser(), n_actions=2, alpha=0.5, gamma=0.9)
    agent.q[1] = [2.0, 4.0]
    agent.update(CHAIN_OBS[0], 1, 1.0, CHAIN_OBS[1], False)
    assert agent.q[0, 1] == pytest.approx(0.5 * (1.0 + 0.9 * 4.0))
    agent.update(CHAIN_OBS[0], 0, 1.0, CHAIN_OBS[1], True)  # terminal: no bootstrap
    assert agent.q[0, 0] == pytest.approx(0.5)


def test_sarsa_single_update_values() -> None:
    agent = SarsaAgent(
        discretiser=chain_discretiser(), n_actions=2, alpha=0.5, gamma=0.9, epsilon=0.2
    )
    agent.q[1] = [2.0, 4.0]
    agent.update(CHAIN_OBS[0], 1, 1.0, CHAIN_OBS[1], False, next_action=0)
    assert agent.q[0, 1] == pytest.approx(0.5 * (1.0 + 0.9 * 2.0))
    # expected-SARSA fallback: (1 - eps) * max + eps * mean = 0.8 * 4 + 0.2 * 3 = 3.8
    agent.update(CHAIN_OBS[0], 0, 0.0, CHAIN_OBS[1], False, next_action=None)
    assert agent.q[0, 0] == pytest.approx(0.5 * 0.9 * 3.8)


@pytest.mark.parametrize(("cls", "on_policy"), [(QLearningAgent, False), (SarsaAgent, True)])
def test_converges_on_chain(cls: type, on_policy: bool) -> None:
    agent = cls(
        discretiser=chain_discretiser(), n_actions=2, epsilon=0.3, epsilon_decay=1.0, seed=3
    )
    train_on_chain(agent, episodes=300, on_policy=on_policy)
    for obs in CHAIN_OBS:
        q = agent.preferences(obs)
        assert q[1] > q[0], q
        assert agent.greedy_action(obs) == 1
    # values approach the discounted optimum: Q(s1, 1) -> 1, Q(s0, 1) -> gamma
    assert agent.q[1, 1] == pytest.approx(1.0, abs=0.05)
    assert agent.q[0, 1] == pytest.approx(0.98, abs=0.1)


def test_sarsa_expected_fallback_converges() -> None:
    agent = SarsaAgent(
        discretiser=chain_discretiser(), n_actions=2, epsilon=0.3, epsilon_decay=1.0, seed=5
    )
    train_on_chain(agent, episodes=300, on_policy=False)
    assert all(agent.greedy_action(o) == 1 for o in CHAIN_OBS)


def test_epsilon_decay_floor() -> None:
    agent = QLearningAgent(
        discretiser=chain_discretiser(),
        n_actions=2,
        epsilon=0.1,
        epsilon_min=0.05,
        epsilon_decay=0.5,
    )
    agent.end_episode()
    assert agent.epsilon == pytest.approx(0.05)
    agent.end_episode()
    assert agent.epsilon == pytest.approx(0.05)
    low = QLearningAgent(discretiser=chain_discretiser(), n_actions=2, epsilon=0.0)
    low.end_episode()
    assert low.epsilon == 0.0  # never raised to epsilon_min


# --------------------------------------------------------------------------- ranking


@pytest.mark.parametrize("name", AGENT_NAMES)
def test_rank_actions_is_permutation(name: str) -> None:
    agent = make_agent(name, n_actions=9, discretiser=grid_2d(), seed=0)
    for i in range(50):
        r = agent.rank_actions([i % 4 + 0.5, 0.0])
        assert r.dtype == np.int64
        assert sorted(r.tolist()) == list(range(9))


def test_greedy_order_when_epsilon_zero() -> None:
    agent = QLearningAgent(discretiser=grid_2d(), n_actions=5, epsilon=0.0, seed=1)
    obs = [0.5, 0.5]
    agent.q[agent.state_index(obs)] = [0.1, 3.0, -1.0, 2.0, 0.5]
    for _ in range(10):
        np.testing.assert_array_equal(agent.rank_actions(obs), [1, 3, 4, 0, 2])
        assert agent.act(obs) == 1


def test_ties_broken_randomly() -> None:
    agent = QLearningAgent(discretiser=grid_2d(), n_actions=4, epsilon=0.0, seed=2)
    obs = [0.5, 0.5]
    agent.q[agent.state_index(obs)] = [1.0, 5.0, 5.0, 0.0]
    firsts = set()
    for _ in range(60):
        r = agent.rank_actions(obs)
        assert set(r[:2].tolist()) == {1, 2}
        assert r[2] == 0 and r[3] == 3
        firsts.add(int(r[0]))
    assert firsts == {1, 2}


def test_act_is_first_of_ranking_for_same_rng_state() -> None:
    a = QLearningAgent(discretiser=grid_2d(), n_actions=6, epsilon=0.5, seed=11)
    b = QLearningAgent(discretiser=grid_2d(), n_actions=6, epsilon=0.5, seed=11)
    a.q[:] = b.q[:] = np.random.default_rng(0).normal(size=a.q.shape)
    for i in range(100):
        obs = [i % 4 + 0.1, -0.5 + (i % 2)]
        assert a.act(obs) == int(b.rank_actions(obs)[0])


def test_epsilon_one_explores_all_actions() -> None:
    agent = QLearningAgent(discretiser=grid_2d(), n_actions=4, epsilon=1.0, seed=0)
    agent.q[:, 0] = 10.0
    assert {agent.act([0.5, 0.5]) for _ in range(200)} == {0, 1, 2, 3}


# --------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("name", AGENT_NAMES)
def test_same_seed_same_actions(name: str) -> None:
    def run(seed: int) -> list[int]:
        agent = make_agent(name, n_actions=2, discretiser=chain_discretiser(), seed=seed)
        out: list[int] = []
        s = 0
        for _ in range(200):
            a = agent.act(CHAIN_OBS[s])
            out.append(a)
            s2, r, term = chain_step(s, a)
            agent.update(CHAIN_OBS[s], a, r, CHAIN_OBS[s2], term)
            s = 0 if term else s2
            if term:
                agent.end_episode()
        return out

    assert run(42) == run(42)
    assert run(42) != run(43)


def test_no_global_seeding_dependency() -> None:
    np.random.seed(0)  # noqa: NPY002 - deliberately perturb global state
    a = RandomAgent(5, seed=9)
    seq_a = [a.act([0.0]) for _ in range(30)]
    np.random.seed(123)  # noqa: NPY002
    b = RandomAgent(5, seed=9)
    seq_b = [b.act([0.0]) for _ in range(30)]
    assert seq_a == seq_b


# --------------------------------------------------------------------------- validation


@pytest.fixture
def qagent() -> QLearningAgent:
    return QLearningAgent(discretiser=grid_2d(), n_actions=9, seed=0)


def test_nan_and_inf_obs_rejected(qagent: QLearningAgent) -> None:
    with pytest.raises(ValueError, match="observation contains NaN"):
        qagent.act([np.nan, 0.0])
    with pytest.raises(ValueError, match="observation contains inf"):
        qagent.rank_actions([np.inf, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        qagent.update([0.0, 0.0], 0, 0.0, [0.0, np.nan], False)


def test_wrong_shape_obs_rejected(qagent: QLearningAgent) -> None:
    with pytest.raises(ValueError, match=r"observation has shape \(3,\), expected \(2,\)"):
        qagent.act([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        qagent.update([[0.0, 0.0]], 0, 0.0, [0.0, 0.0], False)
    with pytest.raises(ValueError, match="shape"):
        RandomAgent(3, seed=0).act(np.zeros((2, 2)))


@pytest.mark.parametrize("bad", [11, -1, 9])
def test_out_of_range_action_rejected(qagent: QLearningAgent, bad: int) -> None:
    with pytest.raises(ValueError, match=rf"action {bad} outside the action set 0\.\.8"):
        qagent.update([0.0, 0.0], bad, 0.0, [0.0, 0.0], False)


def test_non_integer_action_rejected(qagent: QLearningAgent) -> None:
    with pytest.raises(ValueError, match="action must be an integer"):
        qagent.update([0.0, 0.0], 1.0, 0.0, [0.0, 0.0], False)
    with pytest.raises(ValueError, match="next_action 9 outside"):
        SarsaAgent(discretiser=grid_2d(), n_actions=9).update(
            [0.0, 0.0], 1, 0.0, [0.0, 0.0], False, next_action=9
        )
    with pytest.raises(ValueError, match="action 3 outside"):
        RandomAgent(3).update([0.0], 3, 0.0, [0.0], False)


def test_numpy_integer_action_accepted(qagent: QLearningAgent) -> None:
    qagent.update([0.0, 0.0], np.int64(3), 1.0, [0.0, 0.0], True)
    s = qagent.state_index([0.0, 0.0])
    assert s == 1  # x-bin 0, y = 0.0 is in y-bin 1
    assert qagent.q[s, 3] == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("param", "value"),
    [
        ("alpha", 0.0),
        ("alpha", 1.5),
        ("gamma", -0.1),
        ("gamma", 1.01),
        ("epsilon", 1.2),
        ("epsilon", -0.5),
        ("epsilon_decay", 0.0),
        ("q_init", float("nan")),
    ],
)
def test_bad_hyperparameters(param: str, value: float) -> None:
    with pytest.raises(ValueError, match=param):
        QLearningAgent(discretiser=grid_2d(), n_actions=3, **{param: value})


def test_bad_reward_rejected(qagent: QLearningAgent) -> None:
    with pytest.raises(ValueError, match="reward"):
        qagent.update([0.0, 0.0], 0, float("nan"), [0.0, 0.0], False)


def test_unknown_agent_name() -> None:
    with pytest.raises(
        ValueError, match="unknown agent 'foo'; choose one of: qlearning, random, sarsa"
    ):
        make_agent("foo", n_actions=3, discretiser=grid_2d(), seed=0)


def test_factory() -> None:
    q = make_agent("qlearning", n_actions=3, discretiser=grid_2d(), seed=0, alpha=0.5)
    assert isinstance(q, QLearningAgent) and q.alpha == 0.5
    s = make_agent("SARSA", n_actions=3, discretiser=grid_2d(), seed=0, gamma=0.9)
    assert isinstance(s, SarsaAgent) and s.gamma == 0.9
    r = make_agent("random", n_actions=3, discretiser=None, seed=0, alpha=0.5)
    assert isinstance(r, RandomAgent)
    with pytest.raises(ValueError, match="needs a discretiser"):
        make_agent("sarsa", n_actions=3, discretiser=None, seed=0)
    with pytest.raises(ValueError, match="unknown hyper-parameter.*lr"):
        make_agent("qlearning", n_actions=3, discretiser=grid_2d(), seed=0, lr=0.1)
    with pytest.raises(ValueError, match="n_actions"):
        make_agent("qlearning", n_actions=0, discretiser=grid_2d(), seed=0)


# --------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("cls", [QLearningAgent, SarsaAgent])
def test_state_dict_round_trip(cls: type) -> None:
    a = cls(discretiser=chain_discretiser(), n_actions=2, epsilon=0.5, epsilon_decay=0.9, seed=0)
    train_on_chain(a, episodes=20, on_policy=True)
    d = a.state_dict()
    assert set(d) == {"q", "epsilon"}
    assert isinstance(d["q"], np.ndarray) and isinstance(d["epsilon"], float)
    d_before = a.q.copy()
    assert np.any(d_before != 0.0)  # training actually changed the table

    b = cls(discretiser=chain_discretiser(), n_actions=2, seed=99)
    b.load_state_dict(d)
    np.testing.assert_array_equal(b.q, d_before)
    assert b.epsilon == a.epsilon
    for obs in CHAIN_OBS:
        np.testing.assert_array_equal(b.preferences(obs), a.preferences(obs))

    d["q"][:] = 123.0
    np.testing.assert_array_equal(a.q, d_before)  # state_dict returned a copy
    np.testing.assert_array_equal(b.q, d_before)  # load_state_dict copied too


def test_load_state_dict_validation() -> None:
    a = QLearningAgent(discretiser=chain_discretiser(), n_actions=2)
    with pytest.raises(ValueError, match="shape"):
        a.load_state_dict({"q": np.zeros((3, 2)), "epsilon": 0.1})
    with pytest.raises(ValueError, match="missing key 'q'"):
        a.load_state_dict({"epsilon": 0.1})
    with pytest.raises(ValueError, match="epsilon"):
        a.load_state_dict({"q": np.zeros((2, 2)), "epsilon": 2.0})
