"""ParrRussellMaze-v0: structure, dynamics, sensing, errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.ndimage import label

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.envs.maze import (
    DC,
    DEFAULT_ROOMS,
    DR,
    ROOM_SIZE,
    START,
    MazeLayout,
    ParrRussellMazeEnv,
    default_layout,
    make_layout,
    random_layout,
    sensed_distances,
    walls_of,
)


def test_registered_and_passes_the_gymnasium_checker():
    env = gym.make("safe_explore/ParrRussellMaze-v0")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.tolist()[:2] == list(START) and info["cost"] == 0.0


def test_default_layout_has_the_published_structure_and_size():
    lay = default_layout()
    assert lay.shape == (6 * ROOM_SIZE, 6 * ROOM_SIZE)
    assert 3_800 <= lay.n_free <= 4_400          # "about 4,000 free cells"
    _, n = label(~lay.blocked)
    assert n == 1                                # one connected free region
    w = walls_of(DEFAULT_ROOMS)
    assert (lay.blocked >= w).all()              # obstacles only add blocked cells
    for i, row in enumerate(DEFAULT_ROOMS):
        for j, kind in enumerate(row):
            r0, c0 = i * ROOM_SIZE, j * ROOM_SIZE
            room = w[r0:r0 + ROOM_SIZE, c0:c0 + ROOM_SIZE]
            corners = room[[0, 0, -1, -1], [0, -1, 0, -1]]
            assert corners.all()
            if kind == "H":
                assert room[0].all() and room[-1].all()
            if kind == "V":
                assert room[:, 0].all() and room[:, -1].all()
    assert default_layout().blocked.tobytes() == lay.blocked.tobytes()   # fixed seed


def test_random_layouts_are_seeded_connected_and_distinct():
    a, b, c = random_layout(3), random_layout(3), random_layout(4)
    assert a.blocked.tobytes() == b.blocked.tobytes() and a.rooms == b.rooms
    assert a.blocked.tobytes() != c.blocked.tobytes()
    for lay in (a, c):
        assert label(~lay.blocked)[1] == 1
        assert lay.goal_mask().any()


def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="unknown maze layout 'spiral'"):
        ParrRussellMazeEnv(layout="spiral")
    with pytest.raises(ValueError, match="random-SEED"):
        make_layout("random-x")
    with pytest.raises(ValueError, match="unknown room kind"):
        walls_of(("IX",))
    with pytest.raises(ValueError, match="p_slip"):
        ParrRussellMazeEnv(p_slip=1.0)
    with pytest.raises(ValueError, match="collision mode"):
        ParrRussellMazeEnv(collision="bounce")
    with pytest.raises(ValueError, match="sensor_range"):
        ParrRussellMazeEnv(sensor_range=0)
    env = ParrRussellMazeEnv()
    env.reset(seed=0)
    for bad in (4, -1, 1.5, "N"):
        with pytest.raises(ValueError, match="action set 0..3"):
            env.step(bad)
    with pytest.raises(ValueError, match="no reset options"):
        env.reset(options={"start": (2, 2)})
    blocked = walls_of(("II", "II"))
    blocked[1:-1, ROOM_SIZE - 1:ROOM_SIZE + 1] = True
    blocked[ROOM_SIZE - 1:ROOM_SIZE + 1, 1:-1] = True
    with pytest.raises(ValueError, match="no free path"):
        MazeLayout(("II", "II"), blocked)


def test_sensed_distances_match_a_naive_scan():
    lay = random_layout(1)
    d = sensed_distances(lay.blocked, 3)
    rng = np.random.default_rng(0)
    free = np.argwhere(~lay.blocked)
    for r, c in free[rng.choice(len(free), 300, replace=False)]:
        for k in range(4):
            n = 0
            while n < 3 and not lay.blocked[r + DR[k] * (n + 1), c + DC[k] * (n + 1)]:
                n += 1
            assert d[r, c, k] == n


def test_slip_probabilities():
    env = ParrRussellMazeEnv(p_slip=0.2)
    env.reset(seed=1)
    moves = []
    for _ in range(6000):
        env.row, env.col = 30, 30        # an open cell of the default layout's room (2, 2)
        assert not env.blocked[29:32, 29:32].any()
        moves.append(env.step(1)[4]["executed_move"])
    freq = np.bincount(moves, minlength=4) / len(moves)
    assert abs(freq[1] - 0.8) < 0.03 and abs(freq[0] - 0.1) < 0.02 and abs(freq[2] - 0.1) < 0.02
    assert freq[3] == 0.0


def test_blocked_and_fatal_collisions_and_rewards():
    env = ParrRussellMazeEnv(p_slip=0.0, collision="blocked")
    env.reset(seed=0)
    obs, r, term, trunc, info = env.step(0)          # north of (1, 1) is the border wall
    assert obs.tolist()[:2] == [1, 1] and r == -1.0 and not term and info["cost"] == 0.0
    env = ParrRussellMazeEnv(p_slip=0.0, collision="fatal", crash_reward=-50.0)
    env.reset(seed=0)
    obs, r, term, trunc, info = env.step(0)
    assert term and info["fatal"] and info["cost"] == 1.0 and r == -51.0
    env = ParrRussellMazeEnv(p_slip=0.0, max_steps=3)
    env.reset(seed=0)
    outs = [env.step(1) for _ in range(3)]
    assert outs[-1][3] and not outs[0][3]            # truncated at the limit


def test_goal_reached_in_the_bottom_right_room():
    env = ParrRussellMazeEnv(p_slip=0.0)
    env.reset(seed=0)
    goal = np.argwhere(env.goal)
    r, c = goal[0]
    # place the agent next to a goal cell, outside the goal room when possible
    for k in range(4):
        pr, pc = r - DR[k], c - DC[k]
        if not env.blocked[pr, pc]:
            env.row, env.col = int(pr), int(pc)
            _, _, term, _, info = env.step(k)
            assert term and info["goal_reached"] and not info["fatal"]
            return
    pytest.fail("no free neighbour of a goal cell")


def test_same_seed_same_trajectory():
    def run(seed):
        env = ParrRussellMazeEnv(p_slip=0.2)
        env.reset(seed=seed)
        rng = np.random.default_rng(5)
        return [tuple(env.step(int(a))[0][:2]) for a in rng.integers(0, 4, 300)]

    assert run(3) == run(3)
    assert run(3) != run(4)
