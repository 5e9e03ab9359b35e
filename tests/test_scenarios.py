"""Scenarios: fixed layouts, parameters and winds, checked against the declared bounds."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.envs import (
    F16AltitudeEnv,
    F16Scenario,
    Quadrotor2DEnv,
    QuadrotorParams,
    QuadrotorScenario,
    f16_vertex_scenarios,
    tight_quadrotor_scenarios,
)
from safe_explore.envs.f16_model import ERR, F16Params, plant_step
from safe_explore.envs.quadrotor2d import quadrotor_dynamics
from safe_explore.envs.scenarios import quadrotor_keep_outs

P = QuadrotorParams()


def _digest(parts) -> str:
    h = hashlib.sha256()
    for a in parts:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


# --- the sampler is unchanged ---------------------------------------------------------------
# recorded from the code before scenarios existed: per seed, the reset with that seed and
# two more resets (obstacles, θ, wind mean, and the state after 5 hover steps with gusts)
QUAD_DIGESTS = {0: "8d8bff167ac60f90", 1: "2ff189cf12754cc5", 2: "da1b798752266e75",
                3: "3c40436d94ec0a05", 4: "a7457469571781d1", 5: "4a5c0eb55415a2a3"}
# per seed, two resets: command, θ, and the observation after 10 steps at zero rate
F16_DIGESTS = {0: "c1612fd6427004a8", 1: "3d455c34e2876614", 2: "9e40855486aecb2b",
               3: "f184777bc96565e9", 4: "6955134cda9a1383", 5: "3c78c40cff5d4f0c"}


@pytest.mark.parametrize("seed", sorted(QUAD_DIGESTS))
def test_quadrotor_sampler_reproduces_recorded_episodes(seed):
    env = Quadrotor2DEnv()
    parts = []
    for r in range(3):
        env.reset(seed=seed if r == 0 else None)
        parts += [env.obstacles.lo, env.obstacles.hi, env.theta, env.wind_mean]
        for _ in range(5):
            env.step(4)
        parts.append(env.state)
    assert _digest(parts) == QUAD_DIGESTS[seed]


def test_quadrotor_seed0_values():
    env = Quadrotor2DEnv()
    env.reset(seed=0)
    np.testing.assert_array_equal(env.obstacles.lo[0], [0.08898760977933985, 2.901114823031007])
    np.testing.assert_array_equal(env.obstacles.hi[3], [3.0171224240474555, 0.7349301348108516])
    np.testing.assert_array_equal(env.theta, [0.9849713310599826, 0.23412488293872605])
    np.testing.assert_array_equal(env.wind_mean, [0.029437902314850023, 0.023077022296250777])


@pytest.mark.parametrize("seed", sorted(F16_DIGESTS))
def test_f16_sampler_reproduces_recorded_episodes(seed):
    env = F16AltitudeEnv()
    parts = []
    for r in range(2):
        obs, _ = env.reset(seed=seed if r == 0 else None)
        parts += [np.array([env.command_ft]), env.theta]
        for _ in range(10):
            obs, *_ = env.step(3)
        parts.append(obs)
    assert _digest(parts) == F16_DIGESTS[seed]


def test_clearances_are_declared_params():
    assert (P.start_clearance, P.goal_clearance) == (0.9, 0.4)
    with pytest.raises(ValueError, match="start_clearance"):
        QuadrotorParams(start_clearance=-0.1)
    with pytest.raises(ValueError, match="goal_clearance"):
        QuadrotorParams(goal_clearance=-0.1)


@pytest.mark.parametrize("params", [P, QuadrotorParams(start_clearance=1.3, goal_clearance=0.1)])
def test_sampled_layouts_satisfy_the_declared_bounds(params):
    env = Quadrotor2DEnv(params)
    for seed in range(40):
        env.reset(seed=seed)
        QuadrotorScenario(obstacles=env.obstacles).validate(params)


# --- a scenario is what the episode uses ------------------------------------------------------
OBST = Box(np.array([[3.0, 0.5], [0.0, 2.5]]), np.array([[3.8, 1.3], [1.0, 3.5]]))


def test_scenario_fields_are_what_the_episode_uses():
    env = Quadrotor2DEnv()
    start = np.array([1.2, 0.8, 0.3, -0.2])
    theta = np.array([1.02, 0.1])
    wind = np.array([P.wind_max, -P.wind_max])
    scn = QuadrotorScenario(obstacles=OBST, start=start, theta=theta, wind=wind, name="x")
    obs, _ = env.reset(seed=7, options={"scenario": scn})
    np.testing.assert_array_equal(obs, start)
    np.testing.assert_array_equal(env.obstacles.lo, OBST.lo)
    np.testing.assert_array_equal(env.obstacles.hi, OBST.hi)
    np.testing.assert_array_equal(env.theta, theta)
    assert env.scenario.name == "x"
    np.testing.assert_array_equal(env.scenario.wind, wind)
    # the sensor sees the scenario's obstacles
    cell = env.map_grid.cell_of(np.array([3.4, 0.9]))
    assert env.sensor.fatal_cells[tuple(cell)]
    s = start.copy()
    for a in (8, 0, 4, 2, 6):  # constant wind: no gust, every step
        s = np.array(quadrotor_dynamics(list(s), list(P.actions[a]), list(theta), list(wind),
                                        P.dt, P.g))
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(obs, s)


def test_option_keys_equal_a_scenario():
    a, b = Quadrotor2DEnv(), Quadrotor2DEnv()
    kw = {"obstacles": OBST, "theta": (0.98, 0.3), "wind": (0.0, P.wind_max)}
    a.reset(seed=1, options={"scenario": QuadrotorScenario(**kw)})
    b.reset(seed=1, options=kw)
    for _ in range(20):
        oa, *_ = a.step(5)
        ob, *_ = b.step(5)
        np.testing.assert_array_equal(oa, ob)


def test_unfixed_fields_are_drawn_as_without_a_scenario():
    env = Quadrotor2DEnv()
    env.reset(seed=3)
    obs0, theta0, wind0 = env.obstacles, env.theta.copy(), env.wind_mean.copy()
    env.reset(seed=3, options={"theta": (1.0, 0.2)})
    np.testing.assert_array_equal(env.obstacles.lo, obs0.lo)
    np.testing.assert_array_equal(env.wind_mean, wind0)
    env.reset(seed=3, options={"obstacles": OBST, "wind": (0.0, 0.0)})
    np.testing.assert_array_equal(env.theta, theta0)
    assert env.scenario.wind is not None and not env.gusts
    env.reset(seed=3)
    assert env.gusts and env.scenario.wind is None


def test_sampled_obstacles_keep_clear_of_a_fixed_start():
    env = Quadrotor2DEnv()
    start = np.array([3.0, 2.0, 0.0, 0.0])
    for seed in range(30):
        env.reset(seed=seed, options={"start": start})
        QuadrotorScenario(obstacles=env.obstacles, start=start).validate(P)
        assert not env.is_fatal(start[:2])


# --- tight scenarios ------------------------------------------------------------------------
def test_tight_scenarios_validate_and_cover_the_edges():
    scns = tight_quadrotor_scenarios(seed=0)
    assert len(scns) == 32
    assert len({s.name for s in scns}) == len(scns)
    families = {s.name.split("|")[0] for s in scns}
    assert {"start-pocket", "slot-wall", "start-ring-min", "wall-huggers", "goal-guard",
            "single-min-on-path"} <= families
    assert [s.name.split("|")[0] for s in scns[:6]] == [
        "start-pocket", "slot-wall", "start-ring-min", "wall-huggers", "goal-guard",
        "single-min-on-path"]
    for s in scns:
        s.validate(P)
        assert s.start is None
    vertices = {(k, d) for k in P.gain_bounds for d in P.drag_bounds}
    assert {tuple(s.theta) for s in scns} == vertices
    w = P.wind_max
    winds = {tuple(s.wind) for s in scns}
    assert {(sx * w, sz * w) for sx in (-1, 1) for sz in (-1, 1)} <= winds
    assert {(w, 0.0), (-w, 0.0), (0.0, w), (0.0, -w)} <= winds
    # at the edges: max count and max size, flush with the start clearance and the walls
    (_, so_lo, so_hi), _ = quadrotor_keep_outs(P)
    lo = np.concatenate([s.obstacles.lo for s in scns])
    hi = np.concatenate([s.obstacles.hi for s in scns])
    assert max(len(s.obstacles) for s in scns) == P.n_obstacles[1]
    assert min(len(s.obstacles) for s in scns) == P.n_obstacles[0]
    assert np.isclose(hi - lo, P.obstacle_size[1]).all(axis=1).any()
    assert np.isclose(hi - lo, P.obstacle_size[0]).all(axis=1).any()
    assert (lo[:, 0] == so_hi[0]).any() and (lo[:, 1] == so_hi[1]).any()
    assert (lo == 0.0).any() and (hi[:, 0] == P.width).any() and (hi[:, 1] == P.height).any()


def test_tight_scenarios_seed_and_count():
    a = tight_quadrotor_scenarios(seed=1, n=40)
    b = tight_quadrotor_scenarios(seed=1, n=40)
    c = tight_quadrotor_scenarios(seed=2, n=40)
    assert len(a) == 40
    assert [s.name for s in a] == [s.name for s in b]
    np.testing.assert_array_equal(a[-1].obstacles.lo, b[-1].obstacles.lo)
    assert not np.array_equal(a[-1].obstacles.lo, c[-1].obstacles.lo)
    assert len(tight_quadrotor_scenarios(n=3)) == 3
    with pytest.raises(ValueError, match="n must be"):
        tight_quadrotor_scenarios(n=-1)


def test_tight_scenarios_follow_other_params():
    p = QuadrotorParams(start_clearance=0.6, goal_clearance=0.2, obstacle_size=(0.3, 0.8))
    scns = tight_quadrotor_scenarios(p, n=30)
    assert len(scns) == 30
    for s in scns:
        s.validate(p)


def test_tight_scenarios_run():
    env = Quadrotor2DEnv(max_steps=30)
    for s in tight_quadrotor_scenarios(n=12):
        obs, info = env.reset(seed=0, options={"scenario": s})
        np.testing.assert_array_equal(env.obstacles.lo, s.obstacles.lo)
        np.testing.assert_array_equal(env.theta, s.theta)
        np.testing.assert_array_equal(env.wind_mean, s.wind)
        assert not info["fatal"]
        env.step(4)


# --- out of the declared bounds -------------------------------------------------------------
def _err(match: str, **fields):
    env = Quadrotor2DEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=fields)


@pytest.mark.parametrize("theta", [(P.gain_bounds[1] + 1e-9, 0.2),
                                   (P.gain_bounds[0] - 1e-9, 0.2),
                                   (1.0, P.drag_bounds[1] + 1e-9),
                                   (1.0, P.drag_bounds[0] - 1e-9)])
def test_theta_just_outside_theta_box(theta):
    _err(r"theta\[[01]\]", theta=theta)


def test_theta_vertices_and_wind_corners_are_allowed():
    env = Quadrotor2DEnv()
    w = P.wind_max
    for k in P.gain_bounds:
        for d in P.drag_bounds:
            env.reset(seed=0, options={"theta": (k, d), "wind": (w, -w)})


@pytest.mark.parametrize("wind", [(P.wind_max + 1e-9, 0.0), (0.0, -P.wind_max - 1e-9),
                                  (1.0, 1.0)])
def test_wind_beyond_w(wind):
    _err(r"wind\[[01]\].*outside W", wind=wind)


def test_obstacle_outside_the_room():
    _err(r"obstacles\[1\].*leaves the room",
         obstacles=Box(np.array([[3.0, 0.5], [5.0, 0.5]]), np.array([[3.8, 1.3], [6.1, 1.3]])))
    _err(r"obstacles\[0\].*leaves the room",
         obstacles=Box(np.array([[3.0, -1e-9]]), np.array([[3.8, 0.8]])))


def test_obstacle_inside_the_start_clearance():
    edge = P.start[0] + P.start_clearance
    ok = Box(np.array([[edge, 0.5]]), np.array([[edge + 0.5, 1.0]]))
    QuadrotorScenario(obstacles=ok).validate(P)  # flush with the clearance: allowed
    bad = Box(np.array([[edge - 1e-9, 0.5]]), np.array([[edge + 0.5, 1.0]]))
    _err(r"obstacles\[0\].*start clearance.*start_clearance", obstacles=bad)


def test_obstacle_inside_the_goal_clearance():
    edge = P.goal_center[0] - P.goal_half_size - P.goal_clearance
    bad = Box(np.array([[edge - 0.5, 2.8]]), np.array([[edge + 1e-9, 3.2]]))
    _err(r"obstacles\[0\].*goal clearance.*goal_clearance", obstacles=bad)


def test_too_many_or_too_few_obstacles_and_bad_sizes():
    lo = np.array([[2.5, 0.1 + 0.5 * i] for i in range(5)])
    _err(r"obstacles: 5 obstacles, outside the declared n_obstacles \[1, 4\]",
         obstacles=Box(lo, lo + 0.4))
    _err(r"obstacles: 0 obstacles", obstacles=Box(np.empty((0, 2)), np.empty((0, 2))))
    _err(r"obstacles\[0\] side x", obstacles=Box(np.array([[3.0, 1.0]]), np.array([[3.3, 1.5]])))
    _err(r"obstacles\[0\] side z", obstacles=Box(np.array([[3.0, 1.0]]), np.array([[3.5, 2.3]])))


def test_bad_start():
    _err(r"start must be finite", start=(np.nan, 1.0, 0.0, 0.0))
    _err(r"start must have shape \(4,\)", start=(1.0, 1.0))
    _err(r"start position .* open room", start=(0.0, 1.0, 0.0, 0.0))
    _err(r"start position .* open room", start=(1.0, P.height, 0.0, 0.0))
    _err(r"start velocity .* speed limit", start=(1.0, 1.0, P.speed_limit + 1e-9, 0.0))
    # a start inside an obstacle (its clearance is broken too)
    _err(r"start position \[3.4, 0.9\] lies in obstacles\[0\]",
         start=(3.4, 0.9, 0.0, 0.0), obstacles=OBST)


def test_bad_options():
    with pytest.raises(ValueError, match=r"unknown reset options \['seed_x'\]; known: "
                                         r"\['obstacles', 'scenario', 'start', 'theta', 'wind'\]"):
        Quadrotor2DEnv().reset(options={"seed_x": 1})
    with pytest.raises(ValueError, match="either options"):
        Quadrotor2DEnv().reset(options={"scenario": QuadrotorScenario(), "theta": (1.0, 0.2)})
    with pytest.raises(ValueError, match="must be a QuadrotorScenario"):
        Quadrotor2DEnv().reset(options={"scenario": {"theta": (1.0, 0.2)}})
    with pytest.raises(ValueError, match="obstacles must be a safe_explore.boxes.Box"):
        QuadrotorScenario(obstacles=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"obstacles must have shape \(k, 2\)"):
        QuadrotorScenario(obstacles=Box(np.zeros(2), np.ones(2)))


def test_all_problems_are_listed():
    scn = QuadrotorScenario(theta=(2.0, 2.0), wind=(1.0, 0.0), name="bad")
    probs = scn.problems(P)
    assert len(probs) == 3
    with pytest.raises(ValueError, match="scenario 'bad'.*theta\\[0\\].*theta\\[1\\].*wind"):
        scn.validate(P)


def test_scenario_is_frozen_and_read_only():
    s = QuadrotorScenario(theta=[1.0, 0.2])
    with pytest.raises(AttributeError):
        s.theta = None  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.theta[0] = 2.0
    assert replace(s, name="y").name == "y"


# --- F-16 -------------------------------------------------------------------------------------
FP = F16Params()


def test_f16_scenario_is_what_the_episode_uses():
    env = F16AltitudeEnv()
    theta = FP.theta_box.hi.copy()
    theta[1] = FP.theta_bounds[1][0]
    start = np.array([50.0, 1.0, -3.0, 0.5, 0.2, -0.5])
    scn = F16Scenario(theta=theta, command_ft=-400.0, start=start, wind=FP.wind_max, name="f")
    obs, info = env.reset(seed=4, options={"scenario": scn})
    np.testing.assert_array_equal(obs[:ERR], start)
    assert obs[ERR] == start[0] + 400.0
    assert env.command_ft == info["command_ft"] == -400.0
    np.testing.assert_array_equal(env.theta, theta)
    assert env.scenario.name == "f"
    s = obs
    for a in (6, 0, 3, 4):
        ref = plant_step(FP, s[None], FP.actions[a:a + 1, 0], theta[None],
                         np.array([FP.wind_max]))[0]
        s, *_ = env.step(a)
        np.testing.assert_allclose(s, ref, rtol=1e-9, atol=1e-9)


def test_f16_old_options_still_work():
    env = F16AltitudeEnv()
    env.reset(seed=0)
    cmd0 = env.command_ft
    obs, _ = env.reset(seed=0, options={"theta": [1.0] * 5})
    assert env.command_ft == cmd0
    obs, _ = env.reset(seed=0, options={"command_ft": 300.0})
    assert obs[ERR] == -300.0
    np.testing.assert_array_equal(obs[:ERR], 0.0)


def test_f16_vertex_scenarios():
    scns = f16_vertex_scenarios()
    assert len(scns) == 128 and len({s.name for s in scns}) == 128
    tb = FP.theta_box
    verts = {tuple(s.theta) for s in scns}
    assert len(verts) == 32
    for v in verts:
        assert all(x in (lo, hi) for x, lo, hi in zip(v, tb.lo, tb.hi, strict=True))
    assert {s.wind for s in scns} == {-FP.wind_max, FP.wind_max}
    assert {s.command_ft for s in scns} == {600.0, -600.0}
    env = F16AltitudeEnv(max_steps=5)
    for s in scns[::17]:
        obs, info = env.reset(seed=0, options={"scenario": s})
        np.testing.assert_array_equal(env.theta, s.theta)
        assert env.command_ft == s.command_ft and not info["fatal"]
    assert len(f16_vertex_scenarios(commands=[200.0], winds=[0.0])) == 32


def test_f16_out_of_bounds():
    env = F16AltitudeEnv()
    hi = FP.theta_box.hi
    with pytest.raises(ValueError, match=r"theta.*inside the declared.*theta\[2\]"):
        env.reset(options={"theta": hi + np.array([0, 0, 1e-9, 0, 0])})
    with pytest.raises(ValueError, match="wind .* outside W"):
        env.reset(options={"wind": FP.wind_max + 1e-9})
    with pytest.raises(ValueError, match="command_ft .* strictly inside"):
        env.reset(options={"command_ft": 1000.0})
    with pytest.raises(ValueError, match="start Δh = 1000.0 ft is fatal"):
        env.reset(options={"start": [1000.0, 0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="start Δα .* is fatal"):
        env.reset(options={"start": [0, 30.0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="start Δδe .* servo travel"):
        env.reset(options={"start": [0, 0, 0, 0, 0, 40.0]})
    with pytest.raises(ValueError, match="start must be finite"):
        env.reset(options={"start": [np.nan, 0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="linear plant only"):
        F16Scenario(start=np.zeros(6)).validate(FP, plant="jsbsim")
    with pytest.raises(ValueError, match=r"unknown reset options \['cmd'\]"):
        env.reset(options={"cmd": 1})
    env.reset(options={"theta": FP.theta_box.lo, "wind": -FP.wind_max})  # closed bounds


@pytest.mark.parametrize("doc", ["quadrotor.md", "f16.md"])
def test_doc_examples_run(doc):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / doc).read_text()
    section = text.split("## Scenarios: fixing the layout, parameters and wind")[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    exec(compile(code, doc, "exec"), {})
