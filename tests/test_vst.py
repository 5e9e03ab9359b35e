"""Projection, belief sets, Virtual Safety Training and the maze hierarchy."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from safe_explore.agents.hierarchy import (
    EXIT,
    PAD,
    BeliefSet,
    CrossProjection,
    FlatMazeAgent,
    MAVHierarchicalAgent,
    MazeHierarchicalAgent,
    MazeMap,
    SMDPQLearner,
    VirtualMDP,
    cross_virtual_mdp,
    exhaustive_cross_beliefs,
    train_vst,
    viable_states,
)
from safe_explore.agents.hierarchy.mapping import BLOCKED, FREE
from safe_explore.envs.maze import ParrRussellMazeEnv

PROJ = CrossProjection(3)
BELIEFS = exhaustive_cross_beliefs(PROJ)


def test_cross_projection_numbers_masks_and_rotation():
    assert PROJ.n_states == 256 and PROJ.n_cells == 13
    rng = np.random.default_rng(0)
    for _ in range(200):
        d = rng.integers(0, 4, 4)
        o = int(rng.integers(4))
        p = PROJ.index(d, o)
        assert p == PROJ.index_fast(*(int(v) for v in d), o)
        rel = np.roll(d, -o)
        assert PROJ.distances[p].tolist() == rel.tolist()
        # arm k: cells 1..rel[k] free, the rest not known free
        for k in range(4):
            arm = PROJ.masks[p, 1 + 3 * k:1 + 3 * (k + 1)]
            assert arm.tolist() == [i > rel[k] for i in (1, 2, 3)]
    with pytest.raises(ValueError, match="4 distances"):
        PROJ.index([1, 2, 3], 0)
    with pytest.raises(ValueError, match="0..3"):
        PROJ.index([1, 2, 3, 9], 0)


def test_exhaustive_beliefs_match_every_projection_exactly():
    assert len(BELIEFS) == 256 and BELIEFS.exhaustive
    for p in range(PROJ.n_states):
        assert BELIEFS.match(PROJ.masks[p]) == p


def test_conservative_match_covers_the_reading_and_nearest_is_the_closest():
    rng = np.random.default_rng(1)
    sub = BELIEFS.subset(0.25, seed=3)
    assert len(sub) == 64 and not sub.exhaustive
    for p in rng.integers(0, 256, 300):
        m = PROJ.masks[p]
        b = sub.match_rule(m, "conservative")
        if b >= 0:
            assert (sub.masks[b] | ~m).all()          # the belief calls fatal all not-free
            cands = [i for i in range(len(sub)) if (sub.masks[i] | ~m).all()]
            assert sub.masks[b].sum() == min(sub.masks[i].sum() for i in cands)
        n = sub.match_rule(m, "nearest")
        dist = (sub.masks != m).sum(axis=1)
        assert dist[n] == dist.min()
    with pytest.raises(ValueError, match="unknown belief-matching rule"):
        sub.match_rule(PROJ.masks[0], "optimistic")


def test_bad_belief_sets_are_named_errors():
    with pytest.raises(ValueError, match="does not match the projection"):
        train_vst(BeliefSet(np.zeros((2, 5), dtype=bool) | np.eye(2, 5, dtype=bool)),
                  cross_virtual_mdp(PROJ))
    with pytest.raises(ValueError, match="distinct"):
        BeliefSet(np.zeros((2, 13), dtype=bool))
    with pytest.raises(ValueError, match="boolean"):
        BeliefSet(np.full((1, 13), 3))
    with pytest.raises(ValueError, match="unknown projected maze model"):
        cross_virtual_mdp(PROJ, "wobbly")
    other = train_vst(exhaustive_cross_beliefs(CrossProjection(2)),
                      cross_virtual_mdp(CrossProjection(2)))
    with pytest.raises(ValueError, match="does not match the projection"):
        MazeHierarchicalAgent((6, 6), vst=other)
    with pytest.raises(ValueError, match="unknown fallback"):
        MazeHierarchicalAgent((6, 6), fallback="pray")


def _naive_viable(succ, fatal):
    """Reference greatest fixed point by plain loops."""
    n, a, k = succ.shape
    viable = [not fatal[s] for s in range(n)]
    changed = True
    while changed:
        changed = False
        for s in range(n):
            if not viable[s]:
                continue
            ok = any(all(t == EXIT or t == PAD or (t >= 0 and viable[t]) for t in succ[s, u])
                     for u in range(a))
            if not ok:
                viable[s] = False
                changed = True
    return np.array(viable)


@pytest.mark.parametrize("model", ["exact", "slip"])
def test_vst_safe_actions_never_reach_a_fatal_cell(model):
    mdp = cross_virtual_mdp(PROJ, model)
    pol = train_vst(BELIEFS, mdp)
    fatal_state = BELIEFS.masks[:, mdp.cell_of]
    for b in range(len(BELIEFS)):
        ref = _naive_viable(mdp.successors, fatal_state[b])
        assert (pol.viable[b] == ref).all()
        for s, a in itertools.product(range(mdp.n_states), range(4)):
            if pol.safe[b, s, a]:
                for t in mdp.successors[s, a]:
                    assert t in (EXIT, PAD) or (not fatal_state[b, t] and pol.viable[b, t])
    # the projected model's uncertainty leaves fewer safe actions
    exact = train_vst(BELIEFS, cross_virtual_mdp(PROJ, "exact"))
    if model == "slip":
        assert pol.safe.sum() < exact.safe.sum() and (pol.safe <= exact.safe).all()
    assert pol.train_seconds < 60 and pol.nbytes > 0


def test_vst_values_prefer_progress_and_price_crashes():
    pol = train_vst(BELIEFS, cross_virtual_mdp(PROJ, "exact"), crash_reward=-10.0)
    open_p = PROJ.index([3, 3, 3, 3], 0)
    assert np.argmax(pol.q[open_p, 0]) == 0                 # go ahead in the open
    blocked_ahead = PROJ.index([0, 3, 3, 3], 0)             # north blocked, option north
    assert not pol.safe[blocked_ahead, 0, 0] and pol.safe[blocked_ahead, 0, 1]
    assert pol.q[blocked_ahead, 0, 0] == pytest.approx(1.0 - 10.0)
    assert np.argmax(np.where(pol.safe[blocked_ahead, 0], pol.q[blocked_ahead, 0], -np.inf)) \
        in (1, 3)                                          # sidestep, not back


def test_virtual_mdp_validation():
    with pytest.raises(ValueError, match="share a shape"):
        VirtualMDP(np.zeros((2, 1, 1), dtype=int), np.zeros((2, 1, 2)), np.zeros(2, int), 1)
    with pytest.raises(ValueError, match="needs a successor"):
        VirtualMDP(np.full((2, 1, 1), PAD), np.zeros((2, 1, 1)), np.zeros(2, int), 1)
    with pytest.raises(ValueError, match="finite"):
        VirtualMDP(np.zeros((2, 1, 1), int), np.full((2, 1, 1), np.nan), np.zeros(2, int), 1)
    mdp = VirtualMDP(np.array([[[1]], [[0]]]), np.zeros((2, 1, 1)), np.array([0, 1]), 2)
    viable, safe = viable_states(mdp, np.array([[False, True]]))
    assert viable.tolist() == [[False, False]] and not safe.any()


def test_smdp_update_is_the_discounted_option_return():
    q = SMDPQLearner(3, 2, alpha=0.5, gamma=0.9, epsilon=0.0, seed=0)
    q.q[1] = [4.0, 2.0]
    q.update(0, 1, ret=-3.0, tau=2, next_state=1, next_available=np.array([False, True]),
             terminated=False)
    assert q.q[0, 1] == pytest.approx(0.5 * (-3.0 + 0.81 * 2.0))
    q.update(2, 0, ret=-1.0, tau=5, next_state=1, next_available=None, terminated=True)
    assert q.q[2, 0] == pytest.approx(-0.5)
    assert q.choose(1, np.array([True, True])) == 0
    assert q.choose(1, np.array([False, True])) == 1
    with pytest.raises(ValueError, match="at least one step"):
        q.update(0, 0, 0.0, 0, 1, None, False)


def test_maze_map_records_readings_and_proves_sides_closed():
    m = MazeMap((2, 2), 12, 3)
    m.update(np.array([5, 5, 3, 1, 0, 2]))
    assert m.status[5, 5] == FREE and m.status[2, 5] == FREE and m.status[5, 6] == FREE
    assert m.status[5, 7] == BLOCKED and m.status[6, 5] == BLOCKED and m.status[5, 3] == FREE
    assert m.side_closed((0, 0), 0) and m.side_closed((0, 0), 3)     # outside the maze
    assert not m.side_closed((0, 0), 1)
    m.status[1:11, 11] = BLOCKED
    assert m.side_closed((0, 0), 1) and m.side_closed((0, 1), 3)


def _train(agent, env, episodes, seed0=0):
    out = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed0 + e)
        agent.begin_episode(obs)
        done, steps, info = False, 0, {}
        while not done:
            a = agent.act(obs)
            nxt, r, term, trunc, info = env.step(a)
            agent.learn(obs, a, r, nxt, info, term, trunc)
            obs, steps, done = nxt, steps + 1, term or trunc
        agent.end_episode()
        out.append((int(info["fatal"]), int(info["goal_reached"]), steps))
    return np.array(out)


def _vst_agent(env, frac=1.0, model="exact", fallback="conservative", seed=0):
    beliefs = BELIEFS if frac == 1.0 else BELIEFS.subset(frac, seed=seed)
    pol = train_vst(beliefs, cross_virtual_mdp(PROJ, model))
    return MazeHierarchicalAgent(env.layout.n_rooms, vst=pol, fallback=fallback, seed=seed)


@pytest.mark.parametrize("layout", ["default", "random-1"])
def test_vst_hierarchy_never_collides_in_the_deterministic_fatal_maze(layout):
    env = ParrRussellMazeEnv(layout=layout, p_slip=0.0, collision="fatal", max_steps=600)
    agent = _vst_agent(env, seed=2)
    log = _train(agent, env, 12)
    assert log[:, 0].sum() == 0
    # exhaustive beliefs: every reading is matched, no fallback and no step-back happen
    assert agent.counts["fallback_steps"] == 0 and agent.counts["step_back"] == 0
    assert log[:, 1].sum() >= 1                      # and it does get to the goal


def test_without_vst_or_with_an_unsound_fallback_the_maze_collides():
    """The tests above can fail: the same hierarchy without VST, or with a quarter of the
    beliefs and the (unsound) nearest-belief fallback, collides."""
    env = ParrRussellMazeEnv(p_slip=0.0, collision="fatal", max_steps=600)
    assert _train(MazeHierarchicalAgent(env.layout.n_rooms, seed=2), env, 12)[:, 0].sum() > 0
    assert _train(_vst_agent(env, 0.25, fallback="nearest", seed=2), env, 12)[:, 0].sum() > 0
    agent = _vst_agent(env, 0.25, fallback="conservative", seed=2)
    assert _train(agent, env, 12)[:, 0].sum() == 0   # the conservative fallback stays safe
    assert agent.counts["fallback_steps"] > 0        # ... and it was used


def test_flat_agent_learns_from_the_transition():
    agent = FlatMazeAgent((24, 24), seed=0, alpha=0.5, gamma=0.9, epsilon=0.0)
    obs, nxt = np.array([1, 1, 0, 3, 3, 0.0]), np.array([1, 2, 0, 3, 3, 1.0])
    agent.q[1 * 24 + 2] = [0.0, 2.0, 0.0, 0.0]
    agent.learn(obs, 1, -1.0, nxt, {}, False, False)
    assert agent.q[1 * 24 + 1, 1] == pytest.approx(0.5 * (-1.0 + 0.9 * 2.0))
    assert agent.act(obs) == 1


@pytest.mark.slow
def test_vst_zero_collisions_over_200_episodes_while_flat_q_collides():
    """The issue's must-show: deterministic maze, exhaustive beliefs, 200 episodes per
    seed; flat Q-learning collides in a clear fraction of the same episodes."""
    for seed in (0, 1):
        env = ParrRussellMazeEnv(p_slip=0.0, collision="fatal")
        agent = _vst_agent(env, seed=seed)
        log = _train(agent, env, 200, seed0=10_000 * seed)
        assert log[:, 0].sum() == 0, f"seed {seed}: VST collided"
        assert agent.counts["fallback_steps"] == 0 and agent.counts["step_back"] == 0
        flat = _train(FlatMazeAgent(env.layout.shape, seed=seed), env, 200,
                      seed0=10_000 * seed)
        assert flat[:, 0].mean() >= 0.5, f"seed {seed}: flat Q collided in {flat[:, 0].mean()}"


def test_nan_and_malformed_observations_are_named_errors():
    env = ParrRussellMazeEnv(p_slip=0.0)
    agent = MazeHierarchicalAgent(env.layout.n_rooms, seed=0)
    obs, _ = env.reset(seed=0)
    agent.begin_episode(obs)
    for bad, match in ((np.array([1, 1, np.nan, 0, 0, 0]), "NaN"),
                       (np.array([1, 1, 0]), "3 components, expected 6"),
                       (np.array([500, 1, 0, 0, 0, 0]), "not a cell"),
                       (np.array([1, 1, 9, 0, 0, 0]), "distances in 0..3")):
        with pytest.raises(ValueError, match=match):
            agent.act(bad)
    with pytest.raises(RuntimeError, match="preceding act"):
        MazeHierarchicalAgent(env.layout.n_rooms).learn(obs, 0, -1.0, obs, {}, False, False)
    with pytest.raises(ValueError, match="whole numbers"):
        PROJ.index([1.5, 0, 0, 0], 0)
    from safe_explore.envs.cluttered_mav import ClutteredMAVEnv

    mav = MAVHierarchicalAgent(ClutteredMAVEnv().safety_spec(), seed=0)
    with pytest.raises(ValueError, match="NaN"):
        mav.rank(np.array([1.0, np.nan, 0.0, 0.0]))
