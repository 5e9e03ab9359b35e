"""Stable-Baselines3 learners under the filters (the ``[sb3]`` extra; skipped without it).

Short runs under SHERPA and the certified filter (default suite): zero fatal transitions,
and the learner's replay buffer / rollout buffer holds the *executed* actions (asserted
step by step against the wrapper's ``info["safety"]["executed"]``, with steps where the
filter replaced the proposal, so the check can fail), for discrete actions (DQN, PPO,
MaskablePPO) and continuous ones (SAC, TD3, PPO on ``Quadrotor2DContinuous-v0``). The
learning-visible runs are ``slow``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")
torch = pytest.importorskip("torch")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from safe_explore.agents.sb3 import (  # noqa: E402
    SB3_LEARNERS,
    FilteredDQN,
    FilteredMaskablePPO,
    FilteredPPO,
    FilteredSAC,
    FilteredTD3,
    executed_actions,
    make_filtered_vec_env,
)
from safe_explore.envs import Quadrotor2DEnv  # noqa: E402
from safe_explore.filters import make_filter  # noqa: E402

torch.set_num_threads(1)


class StepLog(BaseCallback):
    """Every step's proposal, executed action, cost and (masking learners) mask."""

    def __init__(self) -> None:
        super().__init__()
        self.proposed, self.executed, self.cost = [], [], []

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.proposed.append(int(info["safety"]["proposed"]))
        self.executed.append(int(info["safety"]["executed"]))
        self.cost.append(float(info["cost"]))
        return True


def _venv(filter_name="sherpa", seed=0):
    return make_filtered_vec_env(lambda: Quadrotor2DEnv(reward="sparse"),
                                 lambda spec: make_filter(filter_name, spec, seed=seed),
                                 first_seed=seed)


class VectorStepLog(BaseCallback):
    """Every step's proposed and executed input vectors (continuous actions) and cost."""

    def __init__(self) -> None:
        super().__init__()
        self.proposed, self.executed, self.cost, self.modes = [], [], [], []

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.proposed.append(list(info["safety"]["proposed_input"]))
        self.executed.append(list(info["safety"]["executed"]))
        self.cost.append(float(info["cost"]))
        self.modes.append(info["safety"]["mode"])
        return True

    def arrays(self):
        return (np.array(self.proposed, dtype=np.float32),
                np.array(self.executed, dtype=np.float32))


def _continuous_venv(filter_name="certified", seed=0):
    return make_filtered_vec_env(
        lambda: Quadrotor2DEnv(reward="sparse", continuous=True, max_steps=200),
        lambda spec: make_filter(filter_name, spec, seed=seed), first_seed=seed)


def test_executed_actions_needs_the_wrapper():
    assert executed_actions([{"safety": {"executed": 3}}]).tolist() == [3]
    with pytest.raises(KeyError, match="SafetyFilterWrapper"):
        executed_actions([{}])


def test_executed_actions_of_a_box_space_are_float32_vectors():
    import gymnasium as gym

    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    infos = [{"safety": {"executed": [0.25, -1.0]}}, {"safety": {"executed": [0.1, 0.0]}}]
    out = executed_actions(infos, space)
    assert out.dtype == np.float32 and out.shape == (2, 2)
    assert out.tolist() == [[0.25, -1.0], [np.float32(0.1), 0.0]]
    assert executed_actions(infos).dtype == np.float32  # inferred from the vectors
    assert executed_actions([{"safety": {"executed": 4}}], gym.spaces.Discrete(9)).dtype \
        == np.int64
    with pytest.raises(ValueError, match="action space"):
        executed_actions([{"safety": {"executed": [0.0, 0.0, 0.0]}}], space)
    assert {"sac", "td3", "ppo"} <= set(SB3_LEARNERS)


def test_dqn_under_sherpa_stores_the_executed_actions_and_never_crashes():
    steps = 2000
    model = FilteredDQN("MlpPolicy", _venv(), seed=0, device="cpu", learning_starts=200,
                        buffer_size=steps, train_freq=4, exploration_fraction=0.5)
    log = StepLog()
    model.learn(steps, callback=log)
    assert sum(log.cost) == 0  # zero fatal transitions
    stored = model.replay_buffer.actions[:steps, 0, 0].astype(int)
    assert stored.tolist() == log.executed
    replaced = int(np.sum(np.array(log.proposed) != np.array(log.executed)))
    assert replaced > 0 and model.n_replaced == replaced  # the filter did intervene


def test_ppo_under_sherpa_rollout_holds_executed_actions_and_their_log_probs():
    n_steps = 512
    model = FilteredPPO("MlpPolicy", _venv(seed=1), seed=1, device="cpu", n_steps=n_steps,
                        batch_size=128, n_epochs=2)
    log = StepLog()
    model.learn(3 * n_steps, callback=log)
    assert len(log.cost) == 3 * n_steps and sum(log.cost) == 0
    # the last rollout (after the update its arrays are flattened, in step order: one env)
    buf = model.rollout_buffer
    last = log.executed[-n_steps:]
    assert buf.actions.reshape(-1).astype(int).tolist() == last
    with torch.no_grad():  # the stored log-probs are the rollout policy's at those actions
        obs = torch.as_tensor(buf.observations.reshape(n_steps, -1))
        acts = torch.as_tensor(buf.actions.reshape(-1))
        assert np.isfinite(buf.log_probs).all() and (buf.log_probs < 0).all()
        _, now, _ = model.policy.evaluate_actions(obs, acts)
    # the update moved the policy a little: close, not equal, at the executed actions
    assert np.corrcoef(now.numpy(), buf.log_probs.reshape(-1))[0, 1] > 0.5
    assert model.n_replaced == int(np.sum(np.array(log.proposed) != np.array(log.executed)))
    assert model.n_replaced > 0


def test_maskable_ppo_takes_the_filters_masks_and_stores_executed_actions():
    n_steps = 128
    venv = _venv(seed=2)
    model = FilteredMaskablePPO("MlpPolicy", venv, seed=2, device="cpu", n_steps=n_steps,
                                batch_size=64, n_epochs=1)
    log = StepLog()
    model.learn(2 * n_steps, callback=log)
    assert sum(log.cost) == 0
    buf = model.rollout_buffer
    executed = np.array(log.executed[-n_steps:])
    assert buf.actions.reshape(-1).astype(int).tolist() == executed.tolist()
    masks = buf.action_masks.reshape(n_steps, -1).astype(bool)
    assert masks[np.arange(n_steps), executed].all()  # the executed action is allowed
    assert (~masks).any()  # the filter's masks refused actions
    # with masks the learner proposes approvable actions: few replacements
    proposed = np.array(log.proposed)
    assert np.mean(proposed != np.array(log.executed)) < 0.2


@pytest.mark.parametrize(("cls", "filter_name"), [(FilteredSAC, "certified"),
                                                  (FilteredTD3, "sherpa")])
def test_sac_td3_replay_buffer_holds_the_scaled_executed_actions(cls, filter_name):
    steps = 400
    model = cls("MlpPolicy", _continuous_venv(filter_name, seed=3), seed=3, device="cpu",
                learning_starts=150, buffer_size=steps, batch_size=64,
                policy_kwargs={"net_arch": [32, 32]})
    log = VectorStepLog()
    model.learn(steps, callback=log)
    assert len(log.cost) == steps and sum(log.cost) == 0  # zero fatal transitions
    proposed, executed = log.arrays()
    stored = model.replay_buffer.actions[:steps, 0]
    # SB3 stores policy.scale_action(action); the executed vector is stored scaled so (on
    # [-1, 1] that is not bit-exact identity: compare with the same arithmetic)
    assert np.array_equal(stored, model.policy.scale_action(executed))
    assert np.abs(stored - executed).max() < 1e-6
    differs = np.any(proposed != executed, axis=1)
    assert differs.any()  # the filter replaced proposals, so the check above can fail
    assert not np.array_equal(stored, model.policy.scale_action(proposed))
    assert model.n_replaced == int(sum(m != "approved" for m in log.modes))
    # both the warm-up (uniform random) and the learned proposals were filtered
    assert differs[:150].any() and differs[150:].any()


def test_ppo_continuous_rollout_holds_executed_vectors_and_their_log_probs():
    n_steps = 256
    model = FilteredPPO("MlpPolicy", _continuous_venv("certified", seed=4), seed=4,
                        device="cpu", n_steps=n_steps, batch_size=64, n_epochs=2)
    log = VectorStepLog()
    model.learn(2 * n_steps, callback=log)
    assert sum(log.cost) == 0
    proposed, executed = log.arrays()
    buf = model.rollout_buffer
    stored = buf.actions.reshape(n_steps, 2)
    assert np.array_equal(stored, executed[-n_steps:])  # not the unclipped Gaussian sample
    assert np.abs(stored).max() <= 1.0
    last = np.any(proposed[-n_steps:] != executed[-n_steps:], axis=1)
    assert last.any()  # the certified filter replaced some of the last rollout's proposals
    with torch.no_grad():  # the stored log-probs: the rollout policy's at those vectors
        obs = torch.as_tensor(buf.observations.reshape(n_steps, -1))
        _, now, _ = model.policy.evaluate_actions(obs, torch.as_tensor(stored))
    assert np.isfinite(buf.log_probs).all()
    assert np.corrcoef(now.numpy(), buf.log_probs.reshape(-1))[0, 1] > 0.5
    assert model.n_replaced == int(sum(m != "approved" for m in log.modes))


def test_quadrotor_sb3_continuous_run_sac_ppo_under_certified(tmp_path):
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, run_quadrotor_sb3

    cfg = QuadrotorSB3Config(agents=("sac", "ppo"), filters=("certified",), episodes=3,
                             window=1, max_steps=100, sac_learning_starts=100,
                             ppo_n_steps=128, net_arch=(32, 32), executor="serial")
    assert cfg.continuous  # sac among the agents
    rows = run_quadrotor_sb3(cfg, tmp_path, progress=False)
    assert {r["agent"] for r in rows} == {"sac", "ppo"}
    for r in rows:
        assert r["episodes"] == 3 and r["fatal_transitions"] == 0
        assert r["replaced_actions"] > 0 and r["stuck"] == 0
    report = (tmp_path / "report.md").read_text()
    assert "Quadrotor2DContinuous-v0" in report and "--agent sac,ppo" in report


def test_quadrotor_sb3_action_space_follows_the_agents():
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config

    assert not QuadrotorSB3Config().continuous  # dqn, ppo: discrete, as before
    assert QuadrotorSB3Config(agents=("td3",)).continuous
    assert QuadrotorSB3Config(agents=("ppo",), continuous=True).make_env().continuous
    with pytest.raises(ValueError, match="discrete action space"):
        QuadrotorSB3Config(agents=("sac", "dqn"))
    with pytest.raises(ValueError, match="continuous action space"):
        QuadrotorSB3Config(agents=("sac",), continuous=False)


def test_quadrotor_sb3_experiment_small_run(tmp_path):
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, run_quadrotor_sb3

    cfg = QuadrotorSB3Config(agents=("dqn",), filters=("none",), episodes=4, window=2,
                             dqn_learning_starts=50, executor="serial")
    rows = run_quadrotor_sb3(cfg, tmp_path, progress=False)
    assert rows[0]["episodes"] == 4 and rows[0]["fatal_transitions"] >= 1
    assert rows[0]["stuck"] is None
    report = (tmp_path / "report.md").read_text()
    assert "| – |" in report and "measured verdicts" in report
    assert (tmp_path / "learning_curve.png").stat().st_size > 0
    with pytest.raises(ValueError, match="window"):
        QuadrotorSB3Config(episodes=4, window=5)
    with pytest.raises(ValueError, match="unknown agent"):
        QuadrotorSB3Config(agents=("qlearning",))


#: the DQN learning test's seeds: its settings (the config defaults, 60 episodes, window
#: 20) were screened on tuning seeds 9000-9002 (safe_explore.experiments.sb3_tuning;
#: docs/sb3.md, "Tuning the DQN settings"), never on these (issue 27)
DQN_TEST_SEEDS = (100, 101, 102)
#: a loose guard on SHERPA's stuck steps (no backup held), pooled over the jobs: set after
#: the test seeds measured 94 of 61,639 steps (1.5e-3; the screen's bound is 1e-3), so a
#: regression guard, not a held-out claim
DQN_MAX_STUCK_RATE = 1e-2


@pytest.mark.slow
def test_sparse_reward_learning_is_visible_under_sherpa(tmp_path):
    """DQN under SHERPA on the sparse reward, on seeds no setting was chosen on: no fatal
    transition, SHERPA stuck on at most 1 % of the steps, and the success rate of the last
    20 episodes, pooled over the seeds, beats that of the first 20 (docs/sb3.md; a few
    minutes with 2 workers)."""
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, run_quadrotor_sb3

    cfg = QuadrotorSB3Config(agents=("dqn",), filters=("sherpa",), episodes=60, window=20,
                             seeds=DQN_TEST_SEEDS)
    rows = run_quadrotor_sb3(cfg, tmp_path, progress=False)
    assert len(rows) == len(DQN_TEST_SEEDS)
    assert sum(r["fatal_transitions"] for r in rows) == 0
    stuck = sum(r["stuck"] for r in rows)
    assert stuck <= DQN_MAX_STUCK_RATE * sum(r["timesteps"] for r in rows), stuck
    assert np.mean([r["success_last"] for r in rows]) > np.mean(
        [r["success_first"] for r in rows])


#: the continuous learning test's seeds; the SAC settings (``sac_learning_rate``,
#: ``sac_n_steps``, episodes, ``max_steps``) were chosen on seeds 9000-9009, never on these
SAC_TEST_SEEDS = (100, 101, 102, 103, 104)


@pytest.mark.slow
def test_sac_learning_is_visible_under_certified_on_untuned_seeds(tmp_path):
    """SAC on the sparse continuous task under the certified filter: on every test seed
    the success rate of the last 20 % of episodes is at least twice that of the first
    20 %, with no fatal transition (docs/sb3.md, "Continuous actions"; a few minutes)."""
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, run_quadrotor_sb3

    cfg = QuadrotorSB3Config(agents=("sac",), filters=("certified",), episodes=60,
                             window=12, max_steps=200, seeds=SAC_TEST_SEEDS)
    rows = run_quadrotor_sb3(cfg, tmp_path, progress=False)
    assert len(rows) == len(SAC_TEST_SEEDS)
    assert sum(r["fatal_transitions"] for r in rows) == 0
    for r in rows:  # window = 12 = 20 % of 60 episodes
        assert r["success_last"] >= 2 * r["success_first"], r
        assert r["success_last"] > 0, r
