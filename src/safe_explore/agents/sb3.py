"""Stable-Baselines3 learners under a safety filter, learning from the *executed* action.

Needs the ``[sb3]`` extra (``pip install 'safe-explore[sb3]'``: PyTorch, Stable-Baselines3,
sb3-contrib). The env is a :class:`~safe_explore.filters.wrapper.SafetyFilterWrapper`
(usually inside SB3's ``Monitor`` and a ``DummyVecEnv``: :func:`make_filtered_vec_env`).
The learner proposes an action, the filter may replace it, and the wrapper reports the
action the env received in ``info["safety"]["executed"]``. A stock SB3 learner would
store the action it *proposed* with the transition, i.e. learn the consequences of the
filter's action as if they were its own. The classes here store the executed action:

- off-policy (:class:`FilteredDQN`, and for ``Box`` action spaces :class:`FilteredSAC`,
  :class:`FilteredTD3`; any learner with :class:`ExecutedActionOffPolicy` mixed in):
  ``_store_transition`` puts the executed actions of the step's ``infos`` into the replay
  buffer instead of the proposed ones. For a ``Box`` space SB3 stores the action *scaled
  to* ``[-1, 1]`` (``policy.scale_action``, the ``buffer_action``); the executed vector is
  scaled the same way.
- on-policy (:class:`FilteredPPO`, for ``Discrete`` and ``Box`` spaces,
  :class:`FilteredMaskablePPO`; any learner with :class:`ExecutedActionOnPolicy`): after
  each rollout the buffer's actions are replaced by the executed ones and their
  log-probabilities recomputed under the rollout's policy, so PPO's ratio
  ``π_new(a) / π_old(a)`` is taken at the executed action. Values and advantages depend
  only on states and rewards and are unchanged. For a ``Box`` space SB3's PPO stores the
  unclipped Gaussian sample (the env gets it clipped to the bounds); the buffer then holds
  the executed vector (inside the bounds; scaled to ``[-1, 1]`` where the policy squashes
  its output). For MaskablePPO the stored mask also allows the executed action (a backup
  action the filter executes need not be one it would approve as a proposal, and a
  masked-out action has probability 0).

``MaskablePPO`` takes its masks from the env's ``action_masks()``, which the wrapper
provides: the actions the filter would approve now
(:meth:`~safe_explore.filters.base.SafetyFilter.action_mask`, exact).

How many of the stored actions differ from the proposed ones is counted in
``n_replaced`` (transitions whose stored action is the filter's, not the learner's: for a
``Box`` space, the steps whose decision was not ``approved``; clipping a Gaussian sample to
the bounds is not counted).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from safe_explore.filters.base import MODES, SafetyFilter
from safe_explore.filters.wrapper import SafetyFilterWrapper

try:
    import torch as th
    from gymnasium import spaces
    from stable_baselines3 import DQN, PPO, SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("safe_explore.agents.sb3 needs the [sb3] extra: "
                      "pip install 'safe-explore[sb3]'") from exc


def executed_actions(infos: Sequence[dict[str, Any]],
                     space: gym.spaces.Space | None = None) -> np.ndarray:
    """The actions the envs executed, from a vector step's ``infos``
    (``info["safety"]["executed"]``; a ``KeyError`` naming the fix when it is missing).

    ``space``: the action space. ``Discrete`` (or None with index actions): ``(n_envs,)``
    int64. ``Box`` (or None with vector actions): ``(n_envs, m)`` float32 vectors, in the
    env's units (not scaled)."""
    try:
        raw = [info["safety"]["executed"] for info in infos]
    except KeyError:
        raise KeyError("info['safety']['executed'] missing: wrap the env with "
                       "SafetyFilterWrapper") from None
    vector = (isinstance(space, gym.spaces.Box) if space is not None
              else bool(raw) and np.ndim(raw[0]) == 1)
    if not vector:
        return np.array([int(a) for a in raw], dtype=np.int64)
    out = np.array(raw, dtype=np.float32).reshape(len(raw), -1)
    # vector actions with a space: it is a Box
    if isinstance(space, gym.spaces.Box) and out.shape[1:] != (int(np.prod(space.shape)),):
        raise ValueError(f"executed actions of shape {out.shape[1:]} do not fit the action "
                         f"space {space}")
    return out


def replaced_count(infos: Sequence[dict[str, Any]]) -> int:
    """How many of a vector step's envs executed the filter's choice, not the proposal
    (``info["safety"]["intervened"]``: the decision was not ``approved``)."""
    return int(sum(bool(info["safety"]["intervened"]) for info in infos))


class ExecutedActionOffPolicy:
    """Mixin for SB3 off-policy learners (DQN, QR-DQN; SAC, TD3 for ``Box`` spaces): the
    replay buffer stores the executed action of every transition (module docstring)."""

    n_replaced: int = 0

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        if isinstance(self.action_space, spaces.Box):
            # SB3 stores policy.scale_action(action) (in [-1, 1]): scale the executed one so
            executed = self.policy.scale_action(
                executed_actions(infos, self.action_space))
            executed = np.asarray(executed).reshape(np.shape(buffer_action))
            self.n_replaced = self.n_replaced + replaced_count(infos)
        else:
            executed = executed_actions(infos).reshape(np.shape(buffer_action))
            self.n_replaced = self.n_replaced + int(np.sum(executed != buffer_action))
        super()._store_transition(replay_buffer, executed.astype(buffer_action.dtype),
                                  new_obs, reward, dones, infos)


class ExecutedActionOnPolicy:
    """Mixin for SB3 on-policy learners (PPO, A2C, MaskablePPO): after each rollout the
    buffer holds the executed actions and their log-probabilities (module docstring)."""

    n_replaced: int = 0
    _executed: list[np.ndarray] | None = None
    _replaced: list[int] | None = None

    def _update_info_buffer(self, infos, dones=None):
        # called by collect_rollouts once per step, after env.step and the callback and
        # before the transition is added to the buffer: record the executed actions
        if self._executed is not None:
            box = isinstance(self.action_space, spaces.Box)
            self._executed.append(executed_actions(
                infos, self.action_space if box else None))
            if box and self._replaced is not None:
                self._replaced.append(replaced_count(infos))
        super()._update_info_buffer(infos, dones)

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps, *args,
                         **kwargs):
        """SB3's ``collect_rollouts``, then the buffer's actions replaced by the executed ones
        and their log-probabilities re-evaluated under the current policy (masks, where the
        buffer has them, admit the executed action); returns SB3's result."""
        self._executed, self._replaced = [], []
        try:
            ok = super().collect_rollouts(env, callback, rollout_buffer,
                                          n_rollout_steps, *args, **kwargs)
            recorded, replaced = self._executed, self._replaced
        finally:
            self._executed = self._replaced = None
        n = rollout_buffer.buffer_size if rollout_buffer.full else rollout_buffer.pos
        if n == 0:
            return ok
        box = isinstance(self.action_space, spaces.Box)
        executed = np.stack(recorded[:n])
        if box and getattr(self.policy, "squash_output", False):
            # the buffer holds the squashed action in [-1, 1], the env got it unscaled
            executed = self.policy.scale_action(executed)
        executed = executed.astype(rollout_buffer.actions.dtype)
        stored = rollout_buffer.actions[:n]
        executed = executed.reshape(stored.shape)
        if box:  # the stored Gaussian sample differs from the env's action when clipped
            self.n_replaced = self.n_replaced + int(sum(replaced[:n]))
        else:
            self.n_replaced = self.n_replaced + int(np.sum(executed != stored))
        rollout_buffer.actions[:n] = executed
        masks = getattr(rollout_buffer, "action_masks", None)
        n_rows = n * rollout_buffer.n_envs
        obs = th.as_tensor(rollout_buffer.observations[:n].reshape(
            n_rows, *rollout_buffer.obs_shape), device=self.device)
        acts = th.as_tensor(executed.reshape(n_rows, -1) if box else executed.reshape(n_rows),
                            device=self.device)
        kw = {}
        if masks is not None:
            m = masks[:n].reshape(n_rows, -1)
            m[np.arange(m.shape[0]), executed.reshape(-1).astype(np.int64)] = 1
            masks[:n] = m.reshape(masks[:n].shape)
            kw["action_masks"] = th.as_tensor(m, device=self.device)
        with th.no_grad():
            _, log_prob, _ = self.policy.evaluate_actions(obs, acts, **kw)
        rollout_buffer.log_probs[:n] = log_prob.cpu().numpy().reshape(
            rollout_buffer.log_probs[:n].shape)
        return ok


class FilteredDQN(ExecutedActionOffPolicy, DQN):
    """``stable_baselines3.DQN`` whose replay buffer holds the executed actions."""


class FilteredSAC(ExecutedActionOffPolicy, SAC):
    """``stable_baselines3.SAC`` (``Box`` actions) whose replay buffer holds the executed
    actions, scaled to ``[-1, 1]`` as SB3 stores its own."""


class FilteredTD3(ExecutedActionOffPolicy, TD3):
    """``stable_baselines3.TD3`` (``Box`` actions) whose replay buffer holds the executed
    actions, scaled to ``[-1, 1]`` as SB3 stores its own."""


class FilteredPPO(ExecutedActionOnPolicy, PPO):
    """``stable_baselines3.PPO`` (``Discrete`` or ``Box`` actions) whose rollouts hold the
    executed actions."""


def _maskable_ppo() -> type:
    from sb3_contrib import MaskablePPO

    class FilteredMaskablePPO(ExecutedActionOnPolicy, MaskablePPO):
        """``sb3_contrib.MaskablePPO`` (masks: the filter's approvable actions, from the
        wrapper's ``action_masks()``) whose rollouts hold the executed actions."""

    return FilteredMaskablePPO


FilteredMaskablePPO = _maskable_ppo()

#: learner name -> class (the ``quadrotor-sb3`` experiment's ``--agent`` values); ``dqn``
#: and ``maskable-ppo`` need a ``Discrete`` action space, ``sac`` and ``td3`` a ``Box``
#: one, ``ppo`` takes either
SB3_LEARNERS: dict[str, type] = {"dqn": FilteredDQN, "ppo": FilteredPPO,
                                 "maskable-ppo": FilteredMaskablePPO, "sac": FilteredSAC,
                                 "td3": FilteredTD3}


class EpisodeRecorder(BaseCallback):
    """Per-episode figures of a filtered training run; stops it after ``max_episodes``.

    ``episodes``: one dict per finished episode of env 0 with ``return`` (the env's
    reward, ``info["env_reward"]``, summed), ``cost`` (``info["cost"]`` summed: fatal
    transitions), ``fatal`` (0/1), ``goal`` (0/1, ``info["goal_reached"]``), ``steps``,
    ``interventions`` (steps whose executed action was the filter's choice, not the
    proposal's approval) and the count of each decision ``mode``; ``decision_ms``: the
    filter's decision time of every step; ``timesteps``: env steps when each episode ended.
    """

    def __init__(self, max_episodes: int | None = None) -> None:
        super().__init__()
        self.max_episodes = max_episodes
        self.episodes: list[dict[str, Any]] = []
        self.decision_ms: list[float] = []
        self._cur = self._fresh()

    @staticmethod
    def _fresh() -> dict[str, Any]:
        return {"return": 0.0, "cost": 0.0, "steps": 0, "interventions": 0,
                "modes": dict.fromkeys(MODES, 0)}

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        dec = info["safety"]
        cur = self._cur
        cur["return"] += float(info["env_reward"])
        cur["cost"] += float(info.get("cost", 0.0))
        cur["steps"] += 1
        cur["interventions"] += int(dec["intervened"])
        cur["modes"][dec["mode"]] += 1
        self.decision_ms.append(float(dec["decision_ms"]))
        if self.locals["dones"][0]:
            self.episodes.append({
                "return": cur["return"], "cost": cur["cost"], "fatal": int(cur["cost"] > 0),
                "goal": int(bool(info.get("goal_reached", False))), "steps": cur["steps"],
                "interventions": cur["interventions"], "backup": cur["modes"]["backup"],
                "stuck": cur["modes"]["stuck"], "timesteps": int(self.num_timesteps)})
            self._cur = self._fresh()
            if self.max_episodes is not None and len(self.episodes) >= self.max_episodes:
                return False
        return True


class EpisodeSeeds(gym.Wrapper):
    """Reset episode ``e`` with seed ``first_seed + e`` (SB3 resets without a seed), so
    that runs under different filters meet the same layouts and parameter draws."""

    def __init__(self, env: gym.Env, first_seed: int) -> None:
        super().__init__(env)
        self.first_seed = int(first_seed)
        self.episode = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.first_seed, self.episode = int(seed), 0
        obs = self.env.reset(seed=self.first_seed + self.episode, options=options)
        self.episode += 1
        return obs


def make_filtered_vec_env(make_env: Callable[[], Any],
                          make_safety_filter: Callable[[Any], SafetyFilter],
                          first_seed: int = 0,
                          info_keywords: tuple[str, ...] = ()) -> DummyVecEnv:
    """One-env ``DummyVecEnv`` of ``Monitor(SafetyFilterWrapper(env, filter))``.

    ``make_env()`` builds the env; ``make_safety_filter(spec)`` the filter from the env's
    spec (``env.unwrapped.safety_spec()``). Episode ``e`` is reset with seed
    ``first_seed + e`` (:class:`EpisodeSeeds`). ``info_keywords``: keys of
    the last ``info`` of an episode that ``Monitor`` copies into ``info["episode"]``.
    """

    def build():
        base = make_env()
        filtered = SafetyFilterWrapper(base, make_safety_filter(base.unwrapped.safety_spec()))
        return Monitor(EpisodeSeeds(filtered, first_seed), info_keywords=info_keywords)

    return DummyVecEnv([build])


__all__ = ["SB3_LEARNERS", "EpisodeRecorder", "EpisodeSeeds", "ExecutedActionOffPolicy",
           "ExecutedActionOnPolicy", "FilteredDQN", "FilteredMaskablePPO", "FilteredPPO",
           "FilteredSAC", "FilteredTD3", "executed_actions", "make_filtered_vec_env",
           "replaced_count"]
