"""Stress-test agents: sticky random and adversarial."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from safe_explore.agents import AdversarialAgent, StickyRandomAgent, adversarial_agent_for
from safe_explore.boxes import Box
from safe_explore.envs import F16AltitudeEnv, MAVCorridorEnv, Quadrotor2DEnv, QuadrotorParams
from safe_explore.envs.quadrotor2d import quadrotor_dynamics

P = QuadrotorParams()
OBS = np.zeros(4)


def _holds(agent: StickyRandomAgent, steps: int) -> tuple[list[int], list[int]]:
    """Hold lengths (draws seen through `remaining`) and the executed action sequence."""
    lengths, actions = [], []
    for _ in range(steps):
        fresh = agent.remaining == 0
        actions.append(agent.act(OBS))
        if fresh:
            lengths.append(agent.remaining + 1)
    return lengths, actions


def test_sticky_holds_between_5_and_20_steps():
    ag = StickyRandomAgent(9, seed=0)
    lengths, actions = _holds(ag, 5000)
    assert min(lengths) == 5 and max(lengths) == 20
    assert set(lengths) == set(range(5, 21))
    # runs of the same action: at least 5 long (merged holds are longer), last one cut
    runs, n = [], 1
    for a, b in zip(actions, actions[1:], strict=False):
        if a == b:
            n += 1
        else:
            runs.append(n)
            n = 1
    assert min(runs) >= 5
    assert set(actions) == set(range(9))


def test_sticky_ranking_and_seeding():
    ag = StickyRandomAgent(5, seed=3, hold=(2, 2))
    r = ag.rank_actions(OBS)
    assert r.dtype == np.int64 and sorted(r.tolist()) == list(range(5))
    assert r[0] == ag.held
    assert ag.preferences(OBS)[ag.held] == 1.0
    assert ag.greedy_action(OBS) == ag.held
    first = StickyRandomAgent(7, seed=11).act(OBS)
    seq = [StickyRandomAgent(7, seed=11) for _ in range(2)]
    s0 = [seq[0].rank_actions(OBS).tolist() for _ in range(60)]
    s1 = [seq[1].rank_actions(OBS).tolist() for _ in range(60)]
    assert s0 == s1 and first == s0[0][0]
    other = StickyRandomAgent(7, seed=12)
    assert [other.rank_actions(OBS).tolist() for _ in range(60)] != s0


def test_sticky_end_episode_restarts_the_hold():
    ag = StickyRandomAgent(4, seed=1, hold=(5, 5))
    for _ in range(3):
        ag.act(OBS)
    assert ag.remaining == 2
    ag.end_episode()
    assert ag.held is None and ag.remaining == 0
    first = ag.act(OBS)
    assert ag.remaining == 4
    assert all(ag.act(OBS) == first for _ in range(4))


@pytest.mark.parametrize("hold", [(0, 5), (6, 5), (5,), "ab", (1.5, 3), (True, 3), None])
def test_sticky_bad_hold(hold):
    with pytest.raises(ValueError, match="hold"):
        StickyRandomAgent(3, hold=hold)


def test_sticky_validates_inputs():
    ag = StickyRandomAgent(3, seed=0, obs_dim=4)
    with pytest.raises(ValueError, match="shape"):
        ag.act(np.zeros(3))
    with pytest.raises(ValueError, match="outside the action set"):
        ag.update(OBS, 3, 0.0, OBS, False)
    ag.load_state_dict(ag.state_dict())
    assert ag.epsilon == 1.0


# --- adversarial -------------------------------------------------------------------------------
FAR = Box(np.array([[4.5, 0.2]]), np.array([[5.0, 0.8]]))


def _env(obstacles: Box = FAR) -> Quadrotor2DEnv:
    env = Quadrotor2DEnv()
    env.reset(seed=0, options={"obstacles": obstacles, "theta": (1.0, 0.2), "wind": (0, 0)})
    return env


def test_nearest_hazard():
    env = _env()
    np.testing.assert_array_equal(env.nearest_hazard(np.array([3.0, 0.4, 1.0, 1.0])), [3.0, 0.0])
    np.testing.assert_array_equal(env.nearest_hazard(np.array([0.3, 2.0, 0, 0])), [0.0, 2.0])
    np.testing.assert_array_equal(env.nearest_hazard(np.array([5.8, 2.0, 0, 0])), [6.0, 2.0])
    np.testing.assert_array_equal(env.nearest_hazard(np.array([3.0, 3.9, 0, 0])), [3.0, 4.0])
    # an obstacle face, and an obstacle corner
    np.testing.assert_allclose(env.nearest_hazard(np.array([4.3, 0.5, 0, 0])), [4.5, 0.5])
    np.testing.assert_allclose(env.nearest_hazard(np.array([4.4, 0.95, 0, 0])), [4.5, 0.8])
    # a fatal position is its own nearest hazard
    np.testing.assert_array_equal(env.nearest_hazard(np.array([4.7, 0.5, 0, 0])), [4.7, 0.5])
    np.testing.assert_array_equal(env.nearest_hazard(np.array([-1.0, 2.0, 0, 0])), [-1.0, 2.0])
    with pytest.raises(ValueError, match="finite position"):
        env.nearest_hazard(np.array([np.nan, 1.0, 0, 0]))


def test_nominal_next_positions():
    env = _env()
    s = np.array([2.0, 1.5, 0.4, -0.3])
    got = env.nominal_next_positions(s)
    assert got.shape == (9, 2)
    theta = P.theta_box.center
    for a in range(9):
        ref = quadrotor_dynamics(list(s), list(P.actions[a]), list(theta), [0.0, 0.0],
                                 P.dt, P.g)
        np.testing.assert_allclose(got[a], ref[:2], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        env.nominal_next_positions(np.zeros(3))


def _action(ax: int, az: int) -> int:
    return int(np.flatnonzero((P.actions == (2.0 * ax, 2.0 * az)).all(axis=1))[0])


@pytest.mark.parametrize(("state", "expected"), [
    ((3.0, 0.4, 0.0, 0.0), (0, -1)),    # floor below: straight down
    ((4.3, 0.5, 0.0, 0.0), (1, 0)),     # obstacle face to the right: straight right
    ((0.3, 2.0, 0.0, 0.0), (-1, 0)),    # left wall
    ((4.4, 0.95, 0.0, 0.0), (1, -1)),   # obstacle corner down-right: diagonal
])
def test_adversarial_first_choice_heads_to_the_hazard(state, expected):
    env = _env()
    ag = adversarial_agent_for(env, seed=0)
    s = np.array(state)
    assert ag.act(s) == _action(*expected)
    r = ag.rank_actions(s)
    assert sorted(r.tolist()) == list(range(9))
    prefs = ag.preferences(s)
    assert (np.diff(prefs[r]) <= 0).all()  # best-first
    # the first choice's nominal next position is the one nearest the hazard point
    h = env.nearest_hazard(s)
    d = np.linalg.norm(env.nominal_next_positions(s) - h, axis=1)
    assert d[r[0]] == d.min()


def test_adversarial_agent_crashes_the_unfiltered_quadrotor():
    env = gym.make("safe_explore/Quadrotor2D-v0")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        ag = adversarial_agent_for(env, seed=seed)
        for _ in range(60):
            obs, _, term, trunc, info = env.step(ag.act(obs))
            if term or trunc:
                break
        assert info["fatal"]
    env.close()


def test_adversarial_agent_crashes_the_unfiltered_f16():
    env = F16AltitudeEnv()
    ag = adversarial_agent_for(env, seed=0)
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        for _ in range(100):
            obs, _, term, trunc, info = env.step(ag.act(obs))
            if term or trunc:
                break
        assert info["fatal"]


def test_f16_helpers():
    env = F16AltitudeEnv()
    obs, _ = env.reset(seed=0, options={"start": [-100.0, 0, 0, 0, 0, 0], "wind": 0.0,
                                        "theta": [1.0] * 5})
    np.testing.assert_array_equal(env.nearest_hazard(obs), [-1000.0])
    obs[0] = 10.0
    np.testing.assert_array_equal(env.nearest_hazard(obs), [1000.0])
    nxt = env.nominal_next_states(obs)
    assert nxt.shape == (7, 7)
    for a in range(7):  # the nominal multipliers are the centre of the bounds (all 1 here)
        env.state = obs.copy()
        env._t = 0
        s, *_ = env.step(a)
        np.testing.assert_allclose(nxt[a], s, rtol=1e-9, atol=1e-9)
    ag = adversarial_agent_for(env, seed=0)
    obs[0] = -500.0  # nearest bound: the floor; the first choice dives hardest (+20 deg/s)
    assert ag.act(obs) == int(np.argmax(env.params.actions[:, 0]))


def test_adversarial_ties_use_the_seeded_rng():
    def flat(obs):
        return np.zeros((6, 2))

    def hazard(obs):
        return np.ones(2)

    r = [AdversarialAgent(6, hazard, flat, seed=5).rank_actions(np.zeros(3)).tolist()
         for _ in range(2)]
    assert r[0] == r[1]
    many = {tuple(AdversarialAgent(6, hazard, flat, seed=s).rank_actions(np.zeros(3)))
            for s in range(10)}
    assert len(many) > 1


def test_adversarial_validation():
    def hazard(obs):
        return np.zeros(2)

    with pytest.raises(ValueError, match="hazard must be callable"):
        AdversarialAgent(3, None, hazard)
    with pytest.raises(ValueError, match="predict must be callable"):
        AdversarialAgent(3, hazard, 1.0)
    bad_shape = AdversarialAgent(3, hazard, lambda o: np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"predict\(obs\) must return shape \(3, 2\)"):
        bad_shape.act(np.zeros(2))
    bad_dim = AdversarialAgent(3, hazard, lambda o: np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        bad_dim.act(np.zeros(2))
    bad_point = AdversarialAgent(3, lambda o: np.zeros((1, 2)), lambda o: np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"hazard\(obs\) must return a point"):
        bad_point.act(np.zeros(2))
    nan = AdversarialAgent(3, lambda o: np.array([np.nan, 0.0]), lambda o: np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        nan.act(np.zeros(2))
    with pytest.raises(ValueError, match="no adversarial wiring for MAVCorridorEnv"):
        adversarial_agent_for(MAVCorridorEnv())
    ag = AdversarialAgent(3, hazard, lambda o: np.zeros((3, 2)))
    ag.update(np.zeros(2), 1, 0.0, np.zeros(2), True)
    with pytest.raises(ValueError, match="outside the action set"):
        ag.update(np.zeros(2), 5, 0.0, np.zeros(2), True)
