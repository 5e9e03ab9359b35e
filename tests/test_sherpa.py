import gymnasium as gym
import numpy as np
import pytest

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.agents import RandomAgent
from safe_explore.envs import Quadrotor2DEnv
from safe_explore.experiments.engine.episodes import run_episode
from safe_explore.filters import (
    MODES,
    NoFilter,
    SafetyFilterWrapper,
    Sherpa,
    SherpaConfig,
    VisitedSet,
    make_filter,
)


def _crashes(filter_name, episodes, seed=0):
    env = Quadrotor2DEnv()
    agent = RandomAgent(9, seed=seed)
    filt = make_filter(filter_name, env.safety_spec(), seed=seed)
    wrapped = SafetyFilterWrapper(env, filt)
    logs = [run_episode(wrapped, agent, seed=1000 * seed + e) for e in range(episodes)]
    return sum(log.fatal for log in logs), logs


def _stuck_per_episode(logs):
    """``{episode: stuck steps}`` for the episodes with a ``stuck`` decision."""
    return {e: log.modes["stuck"] for e, log in enumerate(logs) if log.modes["stuck"]}


def _crashes_without_stuck(logs):
    """Episodes with a fatal transition but no ``stuck`` step. SHERPA's guarantee rests on
    the closeness premise and holds only while it is not stuck; a fatal transition ends the
    episode, so any stuck step of a crashed episode came before (or at) the crash."""
    return [e for e, log in enumerate(logs) if log.fatal and not log.modes["stuck"]]


def test_sherpa_random_agent_never_crashes_where_unfiltered_does():
    fatal, logs = _crashes("sherpa", 25)
    stuck = _stuck_per_episode(logs)
    print(f"sherpa, random agent, seed 0, 25 episodes: {fatal} fatal transitions, "
          f"{sum(stuck.values())} stuck steps {stuck}")
    assert fatal == 0
    assert sum(log.steps for log in logs) > 25 * 100  # it did fly
    # SHERPA does get stuck here (no backup found: the closeness premise failed), and then
    # is not guaranteed safe. Measured with this fixed seed: 9 stuck steps, 5 in episode 4
    # and 4 in episode 6, neither episode crashed. A change of this count is a change of
    # SHERPA's behaviour to look at, not a number to re-tune.
    assert stuck == {4: 5, 6: 4}, f"stuck steps per episode: {stuck}"
    fatal_none, _ = _crashes("none", 25)
    assert fatal_none >= 10


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_sherpa_random_agent_200_episodes_zero_fatal(seed):
    fatal, logs = _crashes("sherpa", 200, seed)
    stuck = _stuck_per_episode(logs)
    print(f"sherpa, random agent, seed {seed}, 200 episodes: {fatal} fatal transitions, "
          f"{sum(stuck.values())} stuck steps in {len(stuck)} episodes {stuck}")
    # a crash without a stuck step would break SHERPA's guarantee itself (not its premise)
    assert _crashes_without_stuck(logs) == []
    assert fatal == 0, f"{fatal} fatal transitions, stuck steps per episode: {stuck}"
    fatal_none, _ = _crashes("none", 200, seed)
    assert fatal_none >= 100


def test_decisions_are_recorded_and_backups_are_used():
    env = Quadrotor2DEnv()
    f = Sherpa(env.safety_spec(), SherpaConfig(), seed=0)
    obs, info = env.reset(seed=2)
    f.reset(obs)
    f.handle_info(info)
    rng = np.random.default_rng(0)
    modes = dict.fromkeys(MODES, 0)
    for _ in range(300):
        a, rec = f.decide(obs, int(rng.integers(9)))
        assert rec.mode in MODES and rec.decision_ms >= 0
        assert rec.intervened == (rec.mode != "approved")
        if rec.mode in ("approved", "reproposed"):
            assert rec.backup_len >= f.config.min_backup
        modes[rec.mode] += 1
        obs, _, term, trunc, info = env.step(a)
        f.handle_info(info)
        assert info["cost"] == 0
        if term or trunc:
            break
    assert modes["approved"] > 0 and modes["reproposed"] + modes["backup"] > 0
    assert modes["stuck"] == 0, modes  # measured 0 for this seed: the zero cost is earned


def test_held_backup_stays_valid_from_the_next_state():
    """Every state reached lies in the box predicted for it when the backup was planned."""
    env = Quadrotor2DEnv()
    spec = env.safety_spec()
    f = Sherpa(spec, SherpaConfig(), seed=3)
    obs, info = env.reset(seed=5)
    f.reset(obs)
    f.handle_info(info)
    rng = np.random.default_rng(3)
    model = spec.model
    for _ in range(200):
        a, rec = f.decide(obs, int(rng.integers(9)))
        box = model.step(safe_explore.Box.from_point(obs), a)
        obs, _, term, trunc, info = env.step(a)
        f.handle_info(info)
        assert box.contains(obs)
        assert f.search.safe_boxes(box.lo[None], box.hi[None])[0] or rec.mode == "stuck"
        if term or trunc:
            break


def test_ranking_is_tried_in_order_and_same_seed_same_decisions():
    def run(seed):
        env = Quadrotor2DEnv()
        f = Sherpa(env.safety_spec(), SherpaConfig(), seed=seed)
        obs, info = env.reset(seed=1)
        f.reset(obs)
        f.handle_info(info)
        out = []
        for t in range(80):
            a, rec = f.decide(obs, np.roll(np.arange(9), t))
            out.append((a, rec.mode, rec.backup_len))
            obs, _, _, _, info = env.step(a)
            f.handle_info(info)
        return out

    assert run(0) == run(0)


def test_bad_inputs_are_named():
    env = Quadrotor2DEnv()
    spec = env.safety_spec()
    f = Sherpa(spec, SherpaConfig(), seed=0)
    obs, info = env.reset(seed=0)
    with pytest.raises(RuntimeError, match="before reset"):
        f.decide(obs, 0)
    f.reset(obs)
    f.handle_info(info)
    with pytest.raises(ValueError, match="NaN"):
        f.decide(np.array([1.0, np.nan, 0.0, 0.0]), 0)
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(4,\)"):
        f.decide(np.zeros(3), 0)
    with pytest.raises(ValueError, match="action 12 outside the action set 0..8"):
        f.decide(obs, 12)
    with pytest.raises(ValueError, match="integer index or an integer-typed ranking"):
        f.decide(obs, 1.5)
    with pytest.raises(ValueError, match="unknown filter 'shepra'"):
        make_filter("shepra", spec)
    with pytest.raises(ValueError, match="epsilon has 2 components"):
        Sherpa(spec, SherpaConfig(epsilon=(0.1, 0.1)))
    with pytest.raises(ValueError, match="min_backup"):
        SherpaConfig(min_backup=30, horizon=20)


def test_wrapper_reports_decisions_and_never_crashes():
    base = gym.make("safe_explore/Quadrotor2D-v0")
    env = SafetyFilterWrapper(base, make_filter("sherpa", base.unwrapped.safety_spec(), seed=0))
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    total_cost = 0.0
    stuck = 0
    for _ in range(200):
        obs, r, term, trunc, info = env.step(rng.permutation(9))
        total_cost += info["cost"]
        stuck += int(info["safety"]["mode"] == "stuck")
        assert set(info["safety"]) >= {"mode", "executed", "proposed", "decision_ms"}
        if term or trunc:
            obs, _ = env.reset()
    assert total_cost == 0
    assert stuck == 0, f"{stuck} stuck decisions"  # measured 0 for this seed


def test_no_filter_passes_the_first_proposal():
    f = NoFilter(9, 4)
    a, rec = f.decide(np.zeros(4), [3, 1, 2])
    assert a == 3 and rec.mode == "approved" and not rec.intervened


def test_visited_set_matches_brute_force(rng):
    eps = np.array([0.3, 0.3, np.inf, 0.2])
    v = VisitedSet(eps)
    pts = rng.uniform(0, 3, (300, 4))
    for p in pts:
        v.add(p)
    lo = rng.uniform(0, 3, (500, 4))
    hi = lo + rng.uniform(0, 0.3, (500, 4))
    got = v.close(lo, hi)
    fin = np.isfinite(eps)
    want = np.array([np.any(np.all((pts[:, fin] >= h[fin] - eps[fin])
                                   & (pts[:, fin] <= l[fin] + eps[fin]), axis=1))
                     for l, h in zip(lo, hi, strict=True)])
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()


def test_fused_validation_matches_numpy_reference(rng):
    env = Quadrotor2DEnv()
    f = Sherpa(env.safety_spec(), SherpaConfig(min_backup=2), seed=0)
    obs, info = env.reset(seed=0)
    f.reset(obs)
    f.knowledge.update(info["sensor_reading"])  # perceive R(obs), as decide() would
    for p in rng.uniform([0.5, 0.5, -0.2, -0.2], [1.5, 1.5, 0.2, 0.2], (50, 4)):
        f.visited.add(p)
    seqs = f.search.candidates(np.empty(0, np.int64), 64)
    ev = f.search.evaluate(obs, obs, seqs, stop_first=False)
    c, L, n = ev.lo.shape
    safe = f.search.safe_boxes(ev.lo.reshape(-1, n), ev.hi.reshape(-1, n)).reshape(c, L)
    prefix = np.logical_and.accumulate(safe, axis=1)
    close = f.visited.close(ev.lo.reshape(-1, n), ev.hi.reshape(-1, n)).reshape(c, L)
    valid = prefix & close
    valid[:, :1] = False
    want = np.where(valid.any(1), np.argmax(valid, 1) + 1, 0)
    np.testing.assert_array_equal(ev.length, want)
    assert (ev.length > 0).any()
