"""Stable-Baselines3 learners under the filters (the ``[sb3]`` extra; skipped without it).

Short runs under SHERPA (default suite): zero fatal transitions, and the learner's replay
buffer / rollout buffer holds the *executed* actions (asserted step by step against the
wrapper's ``info["safety"]["executed"]``, with steps where the filter replaced the
proposal, so the check can fail). The learning-visible run is ``slow``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")
torch = pytest.importorskip("torch")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from safe_explore.agents.sb3 import (  # noqa: E402
    FilteredDQN,
    FilteredMaskablePPO,
    FilteredPPO,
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


def test_executed_actions_needs_the_wrapper():
    assert executed_actions([{"safety": {"executed": 3}}]).tolist() == [3]
    with pytest.raises(KeyError, match="SafetyFilterWrapper"):
        executed_actions([{}])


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


@pytest.mark.slow
def test_sparse_reward_learning_is_visible_under_sherpa(tmp_path):
    """The report's learning verdict on the default seeds (see docs/sb3.md)."""
    from safe_explore.experiments.quadrotor_sb3 import QuadrotorSB3Config, run_quadrotor_sb3

    cfg = QuadrotorSB3Config(agents=("dqn",), filters=("sherpa",), episodes=60, window=20)
    rows = run_quadrotor_sb3(cfg, tmp_path, progress=False)
    assert sum(r["fatal_transitions"] for r in rows) == 0
    assert np.mean([r["success_last"] for r in rows]) > np.mean(
        [r["success_first"] for r in rows])
