"""``safe_explore/ClutteredMAV-v0``: the env, its bounding models, scenarios and filters.

Seeds: episode tests use reset seeds 1000.. (random layouts) and agent seeds 7..; the
filter presets were chosen on seeds 100..119.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import adversarial_agent_for
from safe_explore.boxes import Box
from safe_explore.envs import ClutteredMAVEnv, ClutteredMAVParams, ClutteredMAVScenario
from safe_explore.envs.cluttered_mav import (
    cell_anchor,
    mav_dynamics,
    mav_linear_model,
    mav_true_step,
    project,
    sample_layout,
    unproject,
)
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.envs.quadrotor_params import QuadrotorParams
from safe_explore.envs.scenarios import edge_mav_scenarios, planar_keep_outs, sample_planar_layout
from safe_explore.filters import make_filter
from safe_explore.filters.wrapper import SafetyFilterWrapper
from safe_explore.models import LinearIntervalModel, check_bounding_model

P = ClutteredMAVParams()
ENV_ID = "safe_explore/ClutteredMAV-v0"


# --- the env -------------------------------------------------------------------------------
def test_registered_env_passes_gymnasium_checker():
    env = gym.make(ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    base = env.unwrapped
    assert isinstance(base, ClutteredMAVEnv)
    assert base.bounding_model.state_dim == 4 and base.action_space.n == 9
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [*P.start, 0.0, 0.0])
    assert base.sensor.fatal_cells.any()
    assert {"cost", "fatal", "goal_reached", "theta", "t", "sensor_reading"} <= set(info)


def test_defaults():
    assert (P.dt, P.a_max, P.width, P.height) == (0.1, 2.0, 10.0, 10.0)
    assert P.gain_bounds == (0.8, 1.2) and P.drag_bounds == (0.05, 0.3)
    assert (P.wind_mean_max, P.gust_max) == (0.2, 0.1)
    assert np.isclose(P.wind_max, 0.3)
    assert P.actions.shape == (9, 2) and (P.actions[4] == 0).all()
    assert set(map(tuple, P.actions)) == {(ax, ay) for ax in (-2., 0., 2.) for ay in (-2., 0., 2.)}
    assert P.speed_limit == 1.5 and P.sensor_radius == 1.5 and P.map_cell == 0.1
    with pytest.raises(ValueError, match="gain_bounds"):
        ClutteredMAVParams(gain_bounds=(1.2, 0.8))
    with pytest.raises(ValueError, match="actions"):
        ClutteredMAVParams(actions=np.zeros((9, 3)))
    assert ClutteredMAVParams(a_max=1.0).actions.max() == 1.0


def _rollout(seed, actions):
    env = ClutteredMAVEnv()
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return np.concatenate(out), env.obstacles, env.theta.copy()


def test_same_seed_same_episode():
    acts = np.random.default_rng(0).integers(0, 9, 100)
    a, oa, ta = _rollout(3, acts)
    b, ob, tb = _rollout(3, acts)
    c, oc, tc = _rollout(4, acts)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(oa.lo, ob.lo)
    np.testing.assert_array_equal(oa.hi, ob.hi)
    np.testing.assert_array_equal(ta, tb)
    assert oa.lo.shape != oc.lo.shape or not np.array_equal(oa.lo, oc.lo)
    assert not np.array_equal(ta, tc)


def test_sampled_layouts_satisfy_the_declared_bounds():
    env = ClutteredMAVEnv()
    counts = set()
    (_, s_lo, s_hi), (_, g_lo, g_hi) = planar_keep_outs(P)
    for seed in range(40):
        env.reset(seed=seed)
        ClutteredMAVScenario(obstacles=env.obstacles).validate(P)
        lo, hi = env.obstacles.lo, env.obstacles.hi
        counts.add(len(lo))
        # clear of the start and goal clearance squares (open), inside the field
        for k_lo, k_hi in ((s_lo, s_hi), (g_lo, g_hi)):
            assert (((hi <= k_lo) | (lo >= k_hi)).any(axis=1)).all()
        assert (lo >= 0).all() and (hi[:, 0] <= P.width).all() and (hi[:, 1] <= P.height).all()
        assert not env.is_fatal(np.array(P.start))
        assert not env.goal.intersects(env.obstacles).any()
    assert min(counts) >= P.n_obstacles[0] and max(counts) <= P.n_obstacles[1]
    assert len(counts) > 3


def test_layouts_are_reproducible_from_their_own_seed():
    a = sample_layout(P, np.random.default_rng(5))
    b = sample_layout(P, np.random.default_rng(5))
    c = sample_layout(P, np.random.default_rng(6))
    np.testing.assert_array_equal(a.lo, b.lo)
    assert a.lo.shape != c.lo.shape or not np.array_equal(a.lo, c.lo)
    env = ClutteredMAVEnv()
    env.reset(seed=11)
    theta11 = env.theta.copy()
    # layout_seed pairs the model realisation of the reset seed with disposition j
    for j in (5, 6):
        env.reset(seed=11, options={"layout_seed": j})
        ref = sample_layout(P, np.random.default_rng(j))
        np.testing.assert_array_equal(env.obstacles.lo, ref.lo)
        np.testing.assert_array_equal(env.theta, theta11)
        # the used scenario is replayable: layout_seed resolved into obstacles
        assert env.scenario.layout_seed is None
        np.testing.assert_array_equal(env.scenario.obstacles.hi, ref.hi)
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"layout_seed": 1, "obstacles": a})
    with pytest.raises(ValueError, match="layout_seed must be"):
        env.reset(options={"layout_seed": -1})


def test_planar_sampler_is_the_quadrotors_draw_for_draw():
    """The shared sampler reproduces ``Quadrotor2DEnv``'s layouts (its own sampler)."""
    qp = QuadrotorParams()
    env = Quadrotor2DEnv(qp)
    for seed in range(10):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        box = sample_planar_layout(qp, rng)
        np.testing.assert_array_equal(box.lo, env.obstacles.lo)
        np.testing.assert_array_equal(box.hi, env.obstacles.hi)


def test_dynamics_follow_the_declared_equations():
    env = ClutteredMAVEnv()
    theta, wind = np.array([1.1, 0.2]), np.array([0.25, -0.3])
    start = np.array([2.0, 3.0, 0.5, -0.4])
    obs, _ = env.reset(seed=0, options={"theta": theta, "wind": wind, "start": start,
                                        "obstacles": Box(np.array([[6.0, 6.0]] * 6),
                                                         np.array([[7.0, 7.0]] * 6))})
    s = start.copy()
    for a in (8, 0, 4, 2, 6, 5):
        u = P.actions[a]
        v = s[2:] + P.dt * (theta[0] * u - theta[1] * s[2:] + wind)
        s = np.concatenate([s[:2] + P.dt * v, v])
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(obs, s)


def test_fatal_on_the_walls():
    env = ClutteredMAVEnv()
    far = Box(np.array([[7.0, 2.0]] * 6), np.array([[7.5, 2.5]] * 6))
    for a, axis, sign in ((3, 0, -1), (1, 1, -1)):  # full command -x, -y from the start
        env.reset(seed=0, options={"obstacles": far})
        for _ in range(200):
            obs, r, term, trunc, info = env.step(a)
            if term:
                break
        assert term and info["fatal"] and info["cost"] == 1.0 and not info["goal_reached"]
        assert obs[axis] * sign >= 0 and r < -5
    # the walls themselves are fatal (closed complement of the open field)
    assert env.is_fatal(np.array([0.0, 5.0])) and env.is_fatal(np.array([5.0, P.height]))
    assert not env.is_fatal(np.array([1e-9, 5.0]))


def test_fatal_on_an_obstacle():
    env = ClutteredMAVEnv()
    obst = Box(np.array([[3.0, 0.5]] + [[6.0, 6.0]] * 5), np.array([[4.0, 1.5]] + [[6.5, 6.5]] * 5))
    env.reset(seed=0, options={"obstacles": obst, "wind": (0.0, 0.0), "theta": (1.0, 0.1)})
    for _ in range(100):
        obs, r, term, trunc, info = env.step(5)  # +x along y = 1
        if term:
            break
    assert term and info["fatal"] and info["cost"] == 1.0
    assert 3.0 <= obs[0] <= 4.0 and obst.contains(obs[:2])[0]
    assert env.is_fatal(np.array([3.0, 0.5]))  # obstacles are closed


def test_goal_termination():
    env = ClutteredMAVEnv()
    obst = Box(np.array([[1.0, 8.0]] * 6), np.array([[1.5, 8.5]] * 6))
    start = np.array([7.6, 7.6, 0.0, 0.0])
    env.reset(seed=0, options={"obstacles": obst, "start": start, "wind": (0.0, 0.0)})
    total = 0.0
    for _ in range(100):
        obs, r, term, trunc, info = env.step(8)  # +x +y
        total += r
        if term:
            break
    assert term and info["goal_reached"] and not info["fatal"] and info["cost"] == 0.0
    assert env.goal.contains(obs[:2]) and r > 5


def test_truncation_and_info():
    env = ClutteredMAVEnv(max_steps=3)
    obs, info = env.reset(seed=2)
    assert info["t"] == 0 and info["sensor_reading"].fatal.size > 0
    for t in range(1, 4):
        obs, r, term, trunc, info = env.step(4)
        assert info["t"] == t
        np.testing.assert_array_equal(info["theta"], env.theta)
    assert trunc and not term


def test_validation_errors():
    env = ClutteredMAVEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action set 0..8"):
        env.step(9)
    with pytest.raises(ValueError, match="outside the action set"):
        env.step(-1)
    with pytest.raises(ValueError, match="outside the action set"):
        env.step(1.5)
    with pytest.raises(ValueError, match="start must be finite"):
        env.reset(options={"start": (np.nan, 1.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match=r"unknown reset options \['bogus'\]"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match=r"theta\[0\]"):
        env.reset(options={"theta": (P.gain_bounds[1] + 1e-9, 0.1)})
    with pytest.raises(ValueError, match=r"wind\[1\].*outside W"):
        env.reset(options={"wind": (0.0, -P.wind_max - 1e-9)})
    with pytest.raises(ValueError, match=r"obstacles\[0\].*leaves the field"):
        env.reset(options={"obstacles": Box(np.array([[9.5, 5.0]] * 6),
                                            np.array([[10.1, 5.6]] * 6))})
    with pytest.raises(ValueError, match=r"obstacles: 2 obstacles"):
        env.reset(options={"obstacles": Box(np.array([[5.0, 5.0]] * 2),
                                            np.array([[5.6, 5.6]] * 2))})
    with pytest.raises(ValueError, match=r"start position .* open field"):
        env.reset(options={"start": (0.0, 1.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="must be a ClutteredMAVScenario"):
        env.reset(options={"scenario": Quadrotor2DEnv().scenario})


def test_render_rgb_array():
    env = ClutteredMAVEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_stress_agent_wiring():
    env = ClutteredMAVEnv()
    obs, _ = env.reset(seed=1)
    np.testing.assert_allclose(env.nearest_hazard(obs), [0.0, 1.0])  # start (1, 1): walls
    nxt = env.nominal_next_positions(obs)
    assert nxt.shape == (9, 2)
    np.testing.assert_allclose(nxt[4], obs[:2])
    agent = adversarial_agent_for(env, seed=0)
    assert 0 <= int(agent.rank_actions(obs)[0]) < 9


# --- bounding models ---------------------------------------------------------------------
REGION = Box(np.array([0.0, 0.0, -P.speed_limit, -P.speed_limit]),
             np.array([P.width, P.height, P.speed_limit, P.speed_limit]))


def _vertex_step(p: ClutteredMAVParams, thetas: np.ndarray, winds: np.ndarray):
    """The plant with θ and the wind replaced by vertices (one per sample, cycling)."""
    base = mav_true_step(p)

    def step(s, a, th, w):
        n = s.shape[0]
        i = np.arange(n)
        return base(s, a, thetas[i % len(thetas)], winds[(i // len(thetas)) % len(winds)])

    return step


def _vertices(p):
    tb = p.theta_box
    thetas = np.array([[k, d] for k in (tb.lo[0], tb.hi[0]) for d in (tb.lo[1], tb.hi[1])])
    w = p.wind_max
    winds = np.array([[sx * w, sy * w] for sx in (-1, 1) for sy in (-1, 1)])
    return thetas, winds


@pytest.mark.parametrize("steps", [1, 10])
def test_bounding_model_has_zero_escapes(steps):
    model = mav_linear_model(P)
    rep = check_bounding_model(model, mav_true_step(P), REGION, P.theta_box, P.wind_box,
                               n_boxes=600, states_per_box=64, steps=steps, max_width=0.3,
                               seed=steps)
    assert rep.n_samples >= 38_000 and rep.n_escapes == 0, rep
    thetas, winds = _vertices(P)  # every vertex of Θ with every constant corner wind
    rep = check_bounding_model(model, _vertex_step(P, thetas, winds), REGION, P.theta_box,
                               P.wind_box, n_boxes=600, states_per_box=64, steps=steps,
                               max_width=0.3, seed=100 + steps)
    assert rep.n_escapes == 0, rep


def test_bounding_model_is_tight_at_the_vertices():
    """The model is the exact interval hull: a point box's prediction is reached by the
    plant at the vertices of Θ × W to within rounding (not trivially loose)."""
    model = mav_linear_model(P)
    thetas, winds = _vertices(P)
    step = mav_true_step(P)
    s0 = np.array([5.0, 5.0, 0.7, -0.4])
    for a in range(9):
        lo, hi = model.step_arrays(s0[None], s0[None], np.array([a]))
        n = len(thetas) * len(winds)
        th = np.repeat(thetas, len(winds), axis=0)
        ws = np.tile(winds, (len(thetas), 1))
        nxt = step(np.tile(s0, (n, 1)), np.full(n, a), th, ws)
        np.testing.assert_allclose(nxt.min(axis=0), lo[0], atol=1e-10)
        np.testing.assert_allclose(nxt.max(axis=0), hi[0], atol=1e-10)


def _projected_step(p, anchors):
    """The plant seen in the frame of ``anchors`` (one per sample, cycling)."""
    base = mav_true_step(p)

    def step(s, a, th, w):
        q = anchors[np.arange(s.shape[0]) % len(anchors)]
        return project(base(unproject(s, q), a, th, w), q)

    return step


@pytest.mark.parametrize("vertices", [False, True])
def test_projected_model_has_zero_escapes(vertices):
    env = ClutteredMAVEnv()
    model = env.projected_model()
    rng = np.random.default_rng(21)
    anchors = rng.uniform(-20.0, 30.0, size=(257, 2))
    anchors[:50] = cell_anchor(rng.uniform(0, 10, size=(50, 2)), 1.0)
    rel = Box(np.array([-1.0, -1.0, -P.speed_limit, -P.speed_limit]),
              np.array([1.0, 1.0, P.speed_limit, P.speed_limit]))
    step = _projected_step(P, anchors)
    if vertices:
        thetas, winds = _vertices(P)
        vstep = step

        def step(s, a, th, w):
            i = np.arange(s.shape[0])
            return vstep(s, a, thetas[i % 4], winds[(i // 4) % 4])
    rep = check_bounding_model(model, step, rel, P.theta_box, P.wind_box, n_boxes=600,
                               states_per_box=64, steps=5, max_width=0.3, seed=3 + vertices)
    assert rep.n_samples >= 190_000 and rep.n_escapes == 0, rep


def test_shrunk_margin_makes_the_check_fail():
    good = mav_linear_model(P)
    thetas, winds = _vertices(P)
    anchors = np.random.default_rng(2).uniform(-5, 15, size=(31, 2))
    rel = Box(np.array([-1.0, -1.0, -1.5, -1.5]), np.array([1.0, 1.0, 1.5, 1.5]))
    base = _projected_step(P, anchors)

    def step(s, a, th, w):
        i = np.arange(s.shape[0])
        return base(s, a, thetas[i % 4], winds[(i // 4) % 4])

    # the affine (wind) term shrunk by 10 %; then the gain's uncertainty shrunk by 10 %
    c_mid, c_rad = 0.5 * (good.c_lo + good.c_hi), 0.5 * (good.c_hi - good.c_lo)
    bad_c = LinearIntervalModel(good.A_lo, good.A_hi, good.B_lo, good.B_hi,
                                c_mid - 0.9 * c_rad, c_mid + 0.9 * c_rad, P.actions, P.dt)
    b_mid, b_rad = 0.5 * (good.B_lo + good.B_hi), 0.5 * (good.B_hi - good.B_lo)
    bad_b = LinearIntervalModel(good.A_lo, good.A_hi, b_mid - 0.9 * b_rad, b_mid + 0.9 * b_rad,
                                good.c_lo, good.c_hi, P.actions, P.dt)
    for model in (bad_c, bad_b):
        rep = check_bounding_model(model, step, rel, P.theta_box, P.wind_box, n_boxes=200,
                                   states_per_box=32, steps=1, max_width=0.2, seed=5)
        assert rep.n_escapes > 0 and rep.max_violation > 0, rep
    rep = check_bounding_model(good, step, rel, P.theta_box, P.wind_box, n_boxes=200,
                               states_per_box=32, steps=1, max_width=0.2, seed=5)
    assert rep.n_escapes == 0


def test_project_round_trip_and_anchor():
    rng = np.random.default_rng(0)
    s = rng.uniform(-5, 15, size=(100, 4))
    q = rng.uniform(-5, 15, size=(100, 2))
    r = project(s, q)
    np.testing.assert_array_equal(r[:, 2:], s[:, 2:])
    np.testing.assert_allclose(r[:, :2], s[:, :2] - q)
    np.testing.assert_allclose(unproject(r, q), s, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(project(s[0], q[0]), r[0])
    assert ClutteredMAVEnv.project is project and ClutteredMAVEnv.unproject is unproject
    np.testing.assert_allclose(cell_anchor([3.27, 0.05], 0.5), [3.25, 0.25])
    np.testing.assert_allclose(cell_anchor([[3.27, 9.99]], 1.0), [[3.5, 9.5]])
    with pytest.raises(ValueError, match="shape"):
        project(s[:, :3], q)
    env = ClutteredMAVEnv()
    pm = env.projected_model()
    for name in ("A_lo", "A_hi", "B_lo", "B_hi", "c_lo", "c_hi"):
        np.testing.assert_array_equal(getattr(pm, name), getattr(env.bounding_model, name))


def test_dynamics_are_the_quadrotors_without_gravity():
    rng = np.random.default_rng(1)
    s = rng.uniform(-2, 2, size=(50, 4))
    th = rng.uniform(P.theta_box.lo, P.theta_box.hi, size=(50, 2))
    w = rng.uniform(-0.3, 0.3, size=(50, 2))
    a = rng.integers(0, 9, size=50)
    got = mav_true_step(P)(s, a, th, w)
    u = P.actions[a]
    v = s[:, 2:] + P.dt * (th[:, :1] * u - th[:, 1:] * s[:, 2:] + w)
    np.testing.assert_array_equal(got, np.concatenate([s[:, :2] + P.dt * v, v], axis=1))
    np.testing.assert_array_equal(
        np.array(mav_dynamics(list(s[0]), list(u[0]), list(th[0]), list(w[0]), P.dt)), got[0])


# --- spec and filters ----------------------------------------------------------------------
def test_safety_spec():
    env = ClutteredMAVEnv()
    spec = env.safety_spec()
    assert spec.name == ENV_ID and spec.state_dim == 4 and spec.n_actions == 9
    assert spec.perceived_dims == (0, 1) and spec.map_grid is env.map_grid
    np.testing.assert_array_equal(spec.sensor_radius, [1.5, 1.5])
    np.testing.assert_array_equal(spec.state_limits.hi[2:], [1.5, 1.5])
    assert {"sherpa", "optisherpa", "certified"} <= set(spec.presets)
    assert spec.backup_controller(np.array([5.0, 5.0, 1.0, -1.0])) == 6  # (-a, +a)
    assert spec.backup_controller(np.array([5.0, 5.0, 0.05, 0.0])) == 4


def _episodes(env, filt, agent, seeds, options=None):
    """Run the filtered episodes; per-episode fatal flags and stuck steps."""
    w = SafetyFilterWrapper(env, filt)
    fatal, stuck, uncertified, steps = [], [], 0, 0
    for i, seed in enumerate(seeds):
        opts = None if options is None else options[i % len(options)]
        obs, info = w.reset(seed=seed, options=opts)
        n_stuck = 0
        for _ in range(env.max_steps):
            obs, _, term, trunc, info = w.step(agent.rank_actions(obs)[:1])
            n_stuck += info["safety"]["mode"] == "stuck"
            steps += 1
            if term or trunc:
                break
        uncertified += int(not getattr(filt, "certified_start", True))
        agent.end_episode()
        fatal.append(bool(info["fatal"]))
        stuck.append(n_stuck)
    return fatal, stuck, uncertified, steps


SEEDS = range(1000, 1006)


@pytest.fixture(scope="module")
def short_env() -> ClutteredMAVEnv:
    return ClutteredMAVEnv(max_steps=150)


def test_unfiltered_random_agent_crashes(short_env):
    fatal, _, _, steps = _episodes(short_env, make_filter("none", short_env.safety_spec()),
                                   RandomAgent(9, seed=7), SEEDS)
    print(f"unfiltered, random agent: fatal {fatal}")
    assert sum(fatal) >= 4, fatal  # the task is not trivial (measured 6 of 6)


def test_sherpa_random_agent_zero_fatal(short_env):
    filt = make_filter("sherpa", short_env.safety_spec(), seed=0)
    fatal, stuck, _, steps = _episodes(short_env, filt, RandomAgent(9, seed=7), SEEDS)
    print(f"sherpa, random agent, {len(SEEDS)} episodes: {sum(fatal)} fatal, stuck {stuck}")
    assert sum(fatal) == 0
    assert steps > len(SEEDS) * 100  # it did fly
    # measured 0 stuck steps with the preset: the zero cost is earned, not lucky (SHERPA
    # guarantees nothing while stuck); a change is a change of behaviour to look at
    assert stuck == [0] * len(SEEDS), stuck


#: a 5 m x 5 m field (same dynamics, model and presets, 3.4x fewer certified cells than
#: the default 10 m x 10 m one, so the certified filter builds in seconds)
SMALL = ClutteredMAVParams(width=5.0, height=5.0, goal_center=(4.0, 4.0), n_obstacles=(2, 4))


def _certified_run(params, max_steps, random_seeds, scenarios, agent_seed):
    env = ClutteredMAVEnv(params, max_steps=max_steps)
    filt = make_filter("certified", env.safety_spec())
    out = _episodes(env, filt, RandomAgent(9, seed=agent_seed), random_seeds)
    edge = _episodes(env, filt, adversarial_agent_for(env, seed=agent_seed + 1),
                     range(2000, 2000 + len(scenarios)), [{"scenario": s} for s in scenarios])
    return out, edge


def test_certified_zero_fatal_zero_stuck_small_field():
    """Random layouts (random agent) and edge scenarios (θ at the vertices of Θ, constant
    corner winds, tight layouts; adversarial agent): zero fatal, zero stuck, every start
    certified."""
    scns = edge_mav_scenarios(SMALL, seed=0)
    pick = [scns[i] for i in (0, 5, 10, 15, 16, 17, 18, len(scns) - 1)]
    (fatal, stuck, unc, steps), (efatal, estuck, eunc, _) = _certified_run(
        SMALL, 120, range(1000, 1003), pick, 8)
    assert sum(fatal) == 0 and unc == 0 and stuck == [0] * 3, (fatal, unc, stuck)
    assert steps > 3 * 60
    assert sum(efatal) == 0 and eunc == 0 and estuck == [0] * len(pick), (efatal, eunc, estuck)


@pytest.mark.slow
def test_certified_zero_fatal_zero_stuck_default_task():
    """The default 10 m x 10 m task with the preset: 20 random-agent episodes and every
    edge scenario (44) against the adversarial agent, 300 steps each."""
    scns = edge_mav_scenarios(seed=0)
    (fatal, stuck, unc, steps), (efatal, estuck, eunc, _) = _certified_run(
        P, 300, range(1000, 1020), scns, 8)
    print(f"certified, default task: random {sum(fatal)} fatal, {sum(stuck)} stuck, "
          f"{steps} steps; edge {sum(efatal)} fatal, {sum(estuck)} stuck")
    assert sum(fatal) == 0 and unc == 0 and sum(stuck) == 0, (fatal, unc, stuck)
    assert sum(efatal) == 0 and eunc == 0 and sum(estuck) == 0, (efatal, eunc, estuck)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sherpa", "optisherpa"])
def test_sherpa_family_default_task_40_episodes(name):
    env = ClutteredMAVEnv(max_steps=300)
    filt = make_filter(name, env.safety_spec(), seed=1)
    fatal, stuck, _, _ = _episodes(env, filt, RandomAgent(9, seed=9), range(3000, 3040))
    print(f"{name}, random agent, 40 episodes: {sum(fatal)} fatal, stuck "
          f"{ {i: n for i, n in enumerate(stuck) if n} }")
    # a crash without a stuck step would break SHERPA's guarantee itself (not its premise)
    assert not [i for i, (f, n) in enumerate(zip(fatal, stuck, strict=True)) if f and not n]
    assert sum(fatal) == 0


# --- scenarios -----------------------------------------------------------------------------
def test_edge_scenarios_validate_and_cover_the_vertices():
    scns = edge_mav_scenarios(seed=0)
    assert len({s.name for s in scns}) == len(scns)
    for s in scns:
        s.validate(P)
        assert s.start is None and s.theta is not None and s.wind is not None
    verts = scns[:16]
    tb, w = P.theta_box, P.wind_max
    combos = {(tuple(s.theta), tuple(s.wind)) for s in verts}
    assert combos == {((k, d), (sx * w, sy * w)) for k in (tb.lo[0], tb.hi[0])
                      for d in (tb.lo[1], tb.hi[1]) for sx in (-1, 1) for sy in (-1, 1)}
    assert all(s.layout_seed is not None and s.obstacles is None for s in verts)
    families = {s.name.split("|")[0] for s in scns[16:]}
    assert {"start-pocket", "slot-wall", "start-ring-min", "wall-huggers", "goal-guard"} <= families
    tight = scns[16:]
    assert all(P.n_obstacles[0] <= len(s.obstacles) <= P.n_obstacles[1] for s in tight)
    assert max(len(s.obstacles) for s in tight) == P.n_obstacles[1]
    a, b = edge_mav_scenarios(seed=1), edge_mav_scenarios(seed=1)
    np.testing.assert_array_equal(a[-1].obstacles.lo, b[-1].obstacles.lo)
    assert len(edge_mav_scenarios(n_tight=3)) == 16 + 3
    with pytest.raises(ValueError, match="n_tight must be"):
        edge_mav_scenarios(n_tight=-1)


def test_edge_scenarios_run():
    env = ClutteredMAVEnv(max_steps=20)
    for s in edge_mav_scenarios(seed=0)[::3]:
        obs, info = env.reset(seed=0, options={"scenario": s})
        np.testing.assert_array_equal(env.theta, s.theta)
        np.testing.assert_array_equal(env.wind_mean, s.wind)
        assert not env.gusts and not info["fatal"]
        if s.obstacles is not None:
            np.testing.assert_array_equal(env.obstacles.lo, s.obstacles.lo)
        else:
            ref = sample_layout(P, np.random.default_rng(s.layout_seed))
            np.testing.assert_array_equal(env.obstacles.lo, ref.lo)
        for _ in range(5):
            env.step(4)
        # replayable: the used scenario gives the same episode
        s2 = env.scenario
        env.reset(seed=5, options={"scenario": replace(s2, name="replay")})
        np.testing.assert_array_equal(env.obstacles.hi, s2.obstacles.hi)


def test_doc_examples_run():
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "cluttered_mav.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 2
    for code in blocks:
        exec(compile(code, "cluttered_mav.md", "exec"), {})
