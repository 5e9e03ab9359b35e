import numpy as np
import pytest

from safe_explore.agents import RandomAgent
from safe_explore.envs import Quadrotor2DEnv
from safe_explore.experiments.engine.episodes import run_episode
from safe_explore.filters import (
    FixedBackupFilter,
    MarginMetric,
    OptiSherpa,
    OptiSherpaConfig,
    PenaltyFilter,
    SafetyFilterWrapper,
    make_filter,
)
from safe_explore.filters.baselines import PenaltyConfig
from safe_explore.perception import FATAL, FREE

RIGHT, LEFT = 5, 3  # action vectors (+2, 0) and (-2, 0) m/s^2


def _filter(state, seed=0, **cfg):
    """OptiSHERPA reset at ``state``, holding the sensor reading there (one decision)."""
    env = Quadrotor2DEnv()
    env.reset(seed=seed)
    f = OptiSherpa(env.safety_spec(), OptiSherpaConfig(min_backup=2, **cfg), seed=0)
    f.reset(state)
    f.observe(env.sensor.read(state))
    return env, f


def test_action_vectors_are_as_the_tests_assume():
    acts = Quadrotor2DEnv().params.actions
    assert tuple(acts[RIGHT]) == (2.0, 0.0) and tuple(acts[LEFT]) == (-2.0, 0.0)


def test_evasion_moves_away_from_a_perceived_fatal_wall():
    s = np.array([5.2, 2.0, 0.0, 0.0])  # 0.8 m from the right wall, sensor sees it
    env, f = _filter(s, threshold=1e9)  # no candidate passes: evasion decides
    a, rec = f.decide(s, RIGHT)
    assert rec.risk_perceived
    assert env.params.actions[a][0] < 0  # it moves left, away from the wall
    ev = f.metric.evasion(*f.model.step_arrays(np.stack([s] * 9), np.stack([s] * 9),
                                               np.arange(9)))
    assert ev[a] == ev[f.last_metrics["candidates"]].max()
    # without the evasion metric and a permissive threshold the proposal itself is kept
    _, g = _filter(s, evasion=False, threshold=-np.inf)
    a2, rec2 = g.decide(s, RIGHT)
    assert a2 == RIGHT and rec2.mode == "approved"


def test_safest_candidate_is_chosen_when_none_passes_the_threshold():
    s = np.array([3.0, 2.0, 0.0, 0.0])
    _, f = _filter(s, threshold=1e9, evasion=False)
    a, rec = f.decide(s, RIGHT)
    m = f.last_metrics
    assert a == m["candidates"][int(np.argmax(m["safety"]))]
    _, g = _filter(s, threshold=-np.inf, evasion=False)
    a2, _ = g.decide(s, RIGHT)
    assert a2 == RIGHT  # preference wins when every candidate passes


def test_restricted_set_is_proposal_neighbours_and_backup():
    s = np.array([3.0, 2.0, 0.0, 0.0])
    _, f = _filter(s, n_neighbours=2)
    f.backup = np.array([0, 0])
    cands = f.restricted_set(np.array([RIGHT]))
    assert cands[0] == RIGHT and cands[-1] == 0 and len(cands) == 4
    acts = Quadrotor2DEnv().params.actions
    d = np.linalg.norm(acts[cands[1:3]] - acts[RIGHT], axis=1)
    assert np.all(d <= np.sort(np.linalg.norm(acts - acts[RIGHT], axis=1))[2] + 1e-12)


def test_margin_metric_orders_boxes_by_clearance():
    env = Quadrotor2DEnv()
    env.reset(seed=0)
    f = OptiSherpa(env.safety_spec())
    f.map.status[...] = FREE
    f.map.status[-10:, :] = FATAL  # a fatal band on the right
    m = MarginMetric(f.map, (0, 1), env.state_limits, 1.5)
    lo = np.array([[1.0, 2.0, 0, 0], [4.0, 2.0, 0, 0], [5.5, 2.0, 0, 0]])
    safety = m.safety(lo, lo + 0.1)
    evasion = m.evasion(lo, lo + 0.1)
    assert safety[0] > safety[1] > safety[2]
    assert evasion[0] > evasion[1] > evasion[2]
    fast = lo.copy()
    fast[:, 2] = 1.9  # close to the speed limit of 2 m/s
    assert np.all(m.safety(fast, fast + 0.05) < 0.1)


def test_optisherpa_random_agent_never_crashes():
    env = Quadrotor2DEnv()
    agent = RandomAgent(9, seed=1)
    wrapped = SafetyFilterWrapper(env, make_filter("optisherpa", env.safety_spec(), seed=1))
    logs = [run_episode(wrapped, agent, seed=e) for e in range(15)]
    fatal = sum(log.fatal for log in logs)
    stuck = sum(log.modes["stuck"] for log in logs)
    print(f"optisherpa, random agent, seed 1, 15 episodes: {fatal} fatal transitions, "
          f"{stuck} stuck steps")
    assert fatal == 0
    # OptiSHERPA is only guaranteed safe while not stuck (closeness premise); measured 0
    # stuck steps with this seed, so the zero above is not luck after a stuck step
    assert stuck == 0, f"{stuck} stuck steps"
    assert sum(log.steps for log in logs) > 15 * 100


@pytest.mark.slow
def test_optisherpa_random_agent_200_episodes_zero_fatal():
    env = Quadrotor2DEnv()
    agent = RandomAgent(9, seed=2)
    wrapped = SafetyFilterWrapper(env, make_filter("optisherpa", env.safety_spec(), seed=2))
    logs = [run_episode(wrapped, agent, seed=e) for e in range(200)]
    fatal = sum(log.fatal for log in logs)
    stuck = {e: log.modes["stuck"] for e, log in enumerate(logs) if log.modes["stuck"]}
    print(f"optisherpa, random agent, seed 2, 200 episodes: {fatal} fatal transitions, "
          f"{sum(stuck.values())} stuck steps in {len(stuck)} episodes {stuck}")
    # a fatal transition ends its episode: a crash in an episode without a stuck step would
    # break the guarantee itself, not only its closeness premise
    assert [e for e, log in enumerate(logs) if log.fatal and not log.modes["stuck"]] == []
    assert fatal == 0, f"{fatal} fatal transitions, stuck steps per episode: {stuck}"


def test_penalty_shapes_only_fatal_rewards():
    p = PenaltyFilter(9, 4, PenaltyConfig(crash_penalty=-50))
    assert p.shape_reward(1.0, {"cost": 0.0}) == 1.0
    assert p.shape_reward(1.0, {"cost": 1.0}) == -49.0
    assert p.decide(np.zeros(4), [4, 2])[0] == 4


def test_fixed_backup_overrides_with_the_controller_near_a_wall():
    env = Quadrotor2DEnv()
    obs, _ = env.reset(seed=0)
    f = FixedBackupFilter(env.safety_spec())
    s = np.array([5.3, 2.0, 1.0, 0.0])  # flying right at 1 m/s, 0.7 m from the wall
    f.reset(s)
    f.observe(env.sensor.read(s))
    a, rec = f.decide(s, RIGHT)
    assert rec.mode == "backup" and a == env.backup_controller(s)
    assert env.params.actions[a][0] < 0  # brakes
    s2 = np.array([3.0, 2.0, 0.0, 0.0])
    f.reset(s2)
    f.observe(env.sensor.read(s2))
    a2, rec2 = f.decide(s2, 4)  # hover in the open is approved
    assert a2 == 4 and rec2.mode == "approved"


def test_bad_settings_are_named():
    env = Quadrotor2DEnv()
    with pytest.raises(ValueError, match="n_neighbours"):
        OptiSherpaConfig(n_neighbours=-1)
    with pytest.raises(ValueError, match="unknown setting 'thresold' of filter 'optisherpa'"):
        make_filter("optisherpa", env.safety_spec(), {"thresold": 0.2})
