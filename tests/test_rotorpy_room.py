"""``safe_explore/RotorpyRoom-v0`` (issue 25 item 3): rotorpy's Crazyflie under its SE3
controller in a 3-D room of box obstacles, the stored piecewise identified model of the
closed loop, and SHERPA on it. Tests that fly need the ``[rotorpy]`` extra (skipped
without it); the install-hint tests run without it."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.boxes import Box
from safe_explore.envs.rotorpy_room import (
    INSTALL_HINT,
    ROTORPY_CONTINUOUS_ENV_ID,
    ROTORPY_ENV_ID,
    RotorpyRoomParams,
    model_domain,
    rotorpy_model,
)

BLOCK_ROTORPY = ("import sys\n"
                 "for k in ('rotorpy', 'rotorpy.vehicles', 'rotorpy.vehicles.multirotor',\n"
                 "          'rotorpy.vehicles.crazyflie_params', 'rotorpy.controllers',\n"
                 "          'rotorpy.controllers.quadrotor_control'):\n"
                 "    sys.modules[k] = None\n")


def needs_rotorpy():
    return pytest.importorskip("rotorpy")


# --- without rotorpy ------------------------------------------------------------------------
def test_core_imports_and_gym_make_names_the_extra_without_rotorpy():
    code = BLOCK_ROTORPY + (
        "import gymnasium as gym\n"
        "import safe_explore.envs.rotorpy_room as m\n"
        "from safe_explore.envs.rotorpy_room import rotorpy_model\n"
        "model, val = rotorpy_model()\n"      # the stored model needs no rotorpy
        "try:\n"
        "    gym.make('safe_explore/RotorpyRoom-v0')\n"
        "except ImportError as e:\n"
        "    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ERR" in out.stdout and INSTALL_HINT in out.stdout, out.stdout


def test_stored_model_and_its_validation_record():
    model, val = rotorpy_model()
    p = RotorpyRoomParams()
    assert model.state_dim == 9 and model.input_dim == 3
    np.testing.assert_array_equal(model.actions, p.actions)
    assert model.dims == (3, 4, 5)
    dom = model_domain(p)
    np.testing.assert_array_equal(model.domain.lo, dom.lo)
    np.testing.assert_array_equal(model.domain.hi, dom.hi)
    assert val["n_validation"] > 0 and val["n_fit"] > 0
    assert val["validation"] == "given"
    assert 0 < val["coverage"] <= 1
    # the held-out figures the docs quote are the file's
    assert val["n_escapes"] == sum(c["n_escapes"] for c in val["cells"])


def test_params_reject_bad_values():
    with pytest.raises(ValueError, match="v_cmd"):
        RotorpyRoomParams(v_cmd=(0.5, -1.0, 0.3))
    with pytest.raises(ValueError, match="multiple of inner_dt"):
        RotorpyRoomParams(dt=0.1, inner_dt=0.03)
    with pytest.raises(ValueError, match="n_obstacles"):
        RotorpyRoomParams(n_obstacles=(4, 2))


# --- with rotorpy -----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", [ROTORPY_ENV_ID, ROTORPY_CONTINUOUS_ENV_ID])
def test_check_env_spaces_and_spec(env_id):
    needs_rotorpy()
    from gymnasium.utils.env_checker import check_env

    from safe_explore.filters import make_filter

    env = gym.make(env_id, max_steps=10)
    check_env(env.unwrapped)
    base = env.unwrapped
    spec = base.safety_spec()
    assert spec.name == env_id and spec.perceived_dims == (0, 1, 2)
    assert spec.map_grid.ndim == 3
    if env_id == ROTORPY_ENV_ID:
        assert env.action_space.n == 27 and spec.input_box is None
    else:
        assert env.action_space.shape == (3,) and spec.continuous
        with pytest.raises(ValueError, match=r"in\s+\[-1, 1\]"):
            base.step(np.full(3, 1.5))
    make_filter("sherpa", spec, seed=0)  # builds


def test_seeded_episodes_repeat_and_options_are_checked():
    needs_rotorpy()
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv

    env = RotorpyRoomEnv(max_steps=5)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=123)
        traj = [obs]
        for a in (26, 13, 0, 5, 21):
            traj.append(env.step(a)[0])
        runs.append((np.array(traj), env.obstacles.lo.copy(), env.wind.copy()))
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    env.reset(seed=124)
    assert not np.array_equal(env.obstacles.lo, runs[0][1]) or \
        not np.array_equal(env.wind, runs[0][2])
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"theta": 1})
    with pytest.raises(ValueError, match="wind"):
        env.reset(seed=0, options={"wind": (1.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="start"):
        env.reset(seed=0, options={"start": (0.05, 1.0, 1.0, 0, 0, 0)})
    with pytest.raises(ValueError, match="obstacles"):
        env.reset(seed=0, options={"obstacles": Box(np.zeros((1, 2)), np.ones((1, 2)))})
    with pytest.raises(ValueError, match="outside the action set"):
        env.step(27)


def test_sensor_marks_every_fatal_point_and_a_centre_only_mask_fails():
    needs_rotorpy()
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv
    from safe_explore.perception import check_fatal_cells, check_sensor

    env = RotorpyRoomEnv()
    env.reset(seed=7)
    rep = check_sensor(env.sensor, env.fatal_points, samples_per_cell=8)
    assert rep.n_fatal_points > 10_000 and rep.n_missed == 0
    # mutant: mark only the cells whose centre is fatal -> points are missed
    g = env.map_grid
    idx = np.stack(np.unravel_index(np.arange(g.n_cells), g.shape), axis=-1)
    centre = env.fatal_points(g.origin + (idx + 0.5) * g.cell_size).reshape(g.shape)
    assert check_fatal_cells(g, centre, env.fatal_points, samples_per_cell=8).n_missed > 0


def _sherpa_run(env, agent, seeds, max_steps):
    from safe_explore.experiments.rotorpy_room import run_rotorpy_episodes

    return run_rotorpy_episodes("sherpa", agent, seeds, max_steps=max_steps, env=env)


def _push_to_corner(env, steps):
    """SHERPA with a proposal ranking that always puts the setpoint (-1, -1, 0) (towards the
    start's corner, 0.5 m from two walls) first; counts like :func:`_sherpa_run`."""
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    env.max_steps = steps
    wrapped = SafetyFilterWrapper(env, make_filter("sherpa", env.safety_spec(), seed=0))
    p = env.params
    first = int(np.flatnonzero((p.actions == (-1.0, -1.0, 0.0)).all(axis=1))[0])
    ranking = np.array([first] + [k for k in range(len(p.actions)) if k != first])
    wrapped.reset(seed=100)
    fatal = stuck = 0
    done = False
    while not done:
        _, _, term, trunc, info = wrapped.step(ranking)
        fatal += bool(info["fatal"])
        stuck += info["safety"]["mode"] == "stuck"
        done = term or trunc
    return fatal, stuck


def test_sherpa_keeps_the_crazyflie_off_the_obstacles_and_a_blind_map_crashes():
    needs_rotorpy()
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv

    env = RotorpyRoomEnv()
    # a test seed (outside the tuning range 9000-9099); the adversary steers at the
    # nearest wall or obstacle face
    res = _sherpa_run(env, "adversarial", [100], 12)
    assert res["fatal"] == 0 and res["stuck"] == 0, res
    assert res["interventions"] > 0
    # an agent that always pushes into the corner: SHERPA holds it off the walls ...
    assert _push_to_corner(RotorpyRoomEnv(), 10) == (0, 0)
    # ... mutant: the same filter on a sensor that reports nothing fatal lets it crash
    blind = RotorpyRoomEnv()
    real_reset = blind.reset

    def reset_blind(**kw):
        out = real_reset(**kw)
        blind.sensor.fatal_cells[...] = False
        return out

    blind.reset = reset_blind
    assert _push_to_corner(blind, 10)[0] == 1


def test_continuous_sherpa_random_agent_zero_fatal():
    needs_rotorpy()
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv

    env = RotorpyRoomEnv(continuous=True)
    res = _sherpa_run(env, "random", [101], 8)
    assert res["fatal"] == 0 and res["stuck"] == 0, res


@pytest.mark.slow
def test_sherpa_many_episodes():
    """≥ 200 episodes: random, sticky and adversarial agents, discrete and continuous,
    reset seeds 1000.. (outside the tuning range)."""
    needs_rotorpy()
    from safe_explore.envs.rotorpy_room import RotorpyRoomEnv

    total = {"episodes": 0, "fatal": 0, "stuck": 0}
    rows = []
    for continuous in (False, True):
        env = RotorpyRoomEnv(continuous=continuous)
        for k, agent in enumerate(("random", "sticky", "adversarial")):
            seeds = range(1000 + 100 * k + 50 * continuous, 1000 + 100 * k + 50 * continuous
                          + 34)
            res = _sherpa_run(env, agent, seeds, 30)
            rows.append((continuous, agent, res["episodes"], res["fatal"], res["stuck"],
                         res["steps"], res["violations"], res["contact_between"]))
            for key in total:
                total[key] += res[key]
    print(rows)
    assert total["episodes"] >= 200
    assert total["fatal"] == 0, rows
    assert total["stuck"] == 0, rows


def test_gif_example_writes_an_animated_gif(tmp_path):
    needs_rotorpy()
    import importlib.util
    from pathlib import Path

    from PIL import Image

    path = Path(__file__).resolve().parents[1] / "examples" / "rotorpy_room_gif.py"
    spec = importlib.util.spec_from_file_location("rotorpy_room_gif", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "ep.gif"
    res = mod.write_gif(out, seed=100, steps=4, agent="random", every=1)
    assert res["steps"] == 4 and res["frames"] == 5 and not res["fatal"]
    with Image.open(out) as im:
        assert im.n_frames == 5


# --- recorded episodes: decisions bit for bit (no rotorpy needed) ---------------------------
def _recorded():
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parent / "data" / "rotorpy_sherpa_episodes.json"
    return json.loads(path.read_text())["records"]


def test_replayed_sherpa_decisions_are_bit_identical_to_the_recorded_ones():
    """6 SHERPA episodes (discrete and continuous; random, sticky, adversarial; seeds
    100-103, 20 steps, one monitor violation) recorded under rotorpy before the compiled
    piecewise rollout: replayed, every executed action (floats exactly) and mode repeats.
    Mutant: a shorter minimum backup (another filter) changes some decisions, so the
    comparison can fail."""
    from safe_explore.experiments.rotorpy_room import replay_rotorpy_episodes

    recs = _recorded()
    assert len(recs) == 6 and {r["continuous"] for r in recs} == {False, True}
    assert sum(len(r["proposals"]) for r in recs) == 120
    rep = replay_rotorpy_episodes("sherpa", recs)
    assert rep["identical"], [(a == r["executed"], m == r["modes"]) for a, m, r in
                              zip(rep["executed"], rep["modes"], recs, strict=True)]
    assert "stuck" not in {m for ms in rep["modes"] for m in ms}
    assert len(rep["decision_ms"]) == len(rep["decision_cpu_ms"]) == 120
    mutant = replay_rotorpy_episodes("sherpa", recs[:2], settings={"min_backup": 1})
    assert not mutant["identical"]


def test_replay_env_rejects_bad_records():
    from safe_explore.experiments.rotorpy_room import RotorpyReplayEnv

    rec = dict(_recorded()[0])
    with pytest.raises(ValueError, match="missing"):
        RotorpyReplayEnv({k: v for k, v in rec.items() if k != "observations"})
    with pytest.raises(ValueError, match=r"\(T \+ 1, 9\)"):
        RotorpyReplayEnv(rec | {"observations": rec["observations"][:1]})
    env = RotorpyReplayEnv(rec)
    env.reset()
    for _ in range(len(rec["proposals"])):
        env.step(0)
    with pytest.raises(RuntimeError, match="ended"):
        env.step(0)
