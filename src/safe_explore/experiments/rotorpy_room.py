"""Filtered episodes of ``safe_explore/RotorpyRoom-v0`` (docs/rotorpy.md).

:func:`run_rotorpy_episodes` flies episodes of the rotorpy Crazyflie room under a filter
with a random, sticky or adversarial agent (discrete or continuous) and counts fatal
episodes, ``stuck`` steps, interventions, monitor violations and the steps flown.
Needs the ``[rotorpy]`` extra. With ``record=True`` it also returns each episode's layout,
observations, proposals and the filter's executed actions and modes;
:func:`replay_rotorpy_episodes` replays such records through a filter without rotorpy
(:class:`RotorpyReplayEnv`: the recorded observations, the sensor rebuilt from the
layout), so decisions can be compared bit for bit and timed where rotorpy is missing.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.agents.continuous import (
    ContinuousRandomAgent,
    ContinuousStickyAgent,
    continuous_adversarial_agent_for,
)
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.agents.stress import StickyRandomAgent, adversarial_agent_for
from safe_explore.boxes import Box
from safe_explore.envs.rotorpy_room import (
    RotorpyRoomEnv,
    RotorpyRoomParams,
    room_sensor,
    rotorpy_safety_spec,
)
from safe_explore.filters import SafetyFilterWrapper, make_filter
from safe_explore.spec import INFO_READING, SafetySpec

__all__ = ["AGENTS", "RotorpyReplayEnv", "make_agent", "replay_rotorpy_episodes",
           "run_rotorpy_episodes"]

#: the agents :func:`run_rotorpy_episodes` takes
AGENTS = ("random", "sticky", "adversarial")


def make_agent(kind: str, env: RotorpyRoomEnv, seed: int) -> Any:
    """The ``kind`` agent (:data:`AGENTS`) for ``env``'s action space, seeded with
    ``seed`` (the adversaries aim at :meth:`RotorpyRoomEnv.nearest_hazard` through
    :meth:`RotorpyRoomEnv.nominal_next_positions`)."""
    if kind not in AGENTS:
        raise ValueError(f"agent must be one of {AGENTS}, got {kind!r}")
    if env.continuous:
        spec_box = env.safety_spec().input_box
        assert spec_box is not None
        if kind == "random":
            return ContinuousRandomAgent(spec_box, seed=seed)
        if kind == "sticky":
            return ContinuousStickyAgent(spec_box, seed=seed)
        return continuous_adversarial_agent_for(env)
    n = int(env.action_space.n)  # type: ignore[attr-defined]
    if kind == "random":
        return RandomAgent(n, seed=seed)
    if kind == "sticky":
        return StickyRandomAgent(n, seed=seed)
    return adversarial_agent_for(env, seed=seed)


def run_rotorpy_episodes(filter_name: str, agent: str, seeds: Iterable[int], *,
                         max_steps: int = 100, continuous: bool = False,
                         env: RotorpyRoomEnv | None = None, filter_seed: int = 0,
                         settings: Any = None, record: bool = False) -> dict[str, Any]:
    """Episodes (one per reset seed) under ``filter_name`` with ``agent``.

    Returns counts: ``episodes``, ``fatal`` (episodes that ended in the fatal set),
    ``contact_between`` (episodes with an inner-step contact), ``goals``, ``stuck``
    (steps), ``interventions`` (steps not approved), ``steps``, ``violations`` (monitor
    model violations), ``decision_ms`` (per-step filter times, list) and ``wall_s``.
    The agent of episode ``k`` is seeded with its reset seed; the filter with
    ``filter_seed``. ``env``: an env to reuse (its ``max_steps`` is set). ``record``:
    also ``records``, one dict per episode (``seed``, ``continuous``, ``obstacles_lo`` /
    ``obstacles_hi`` ``(k, 3)``, ``observations`` ``(T + 1, 9)``, ``proposals`` ``(T,)``
    rankings or ``(T, 3)`` setpoints, ``executed``, ``modes``, ``fatal``, ``goal``,
    ``contact``: lists, JSON-ready) for :func:`replay_rotorpy_episodes`.
    """
    base = env or RotorpyRoomEnv(max_steps=max_steps, continuous=continuous)
    base.max_steps = int(max_steps)
    f = make_filter(filter_name, base.safety_spec(), settings, seed=filter_seed)
    wrapped = SafetyFilterWrapper(base, f)
    out: dict[str, Any] = dict.fromkeys(("episodes", "fatal", "contact_between", "goals",
                                         "stuck", "interventions", "steps", "violations"), 0)
    times: list[float] = []
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for seed in seeds:
        act = make_agent(agent, base, int(seed))
        obs, _ = wrapped.reset(seed=int(seed))
        rec: dict[str, Any] = {
            "seed": int(seed), "continuous": base.continuous,
            "obstacles_lo": base.obstacles.lo.tolist(),
            "obstacles_hi": base.obstacles.hi.tolist(),
            "observations": [np.asarray(obs, dtype=np.float64).tolist()], "proposals": [],
            "executed": [], "modes": []}
        out["episodes"] += 1
        contact = False
        done = False
        while not done:
            proposal = act.act(obs) if base.continuous else act.rank_actions(obs)
            obs, _, term, trunc, info = wrapped.step(proposal)
            s = info["safety"]
            if record:
                rec["proposals"].append(np.asarray(proposal).tolist())
                rec["executed"].append(s["executed"])
                rec["modes"].append(s["mode"])
                rec["observations"].append(np.asarray(obs, dtype=np.float64).tolist())
            times.append(float(s.get("decision_ms", np.nan)))
            out["steps"] += 1
            out["stuck"] += s["mode"] == "stuck"
            out["interventions"] += s["mode"] != "approved"
            out["violations"] += info.get("model_violation") is not None
            contact |= bool(info["contact_between"])
            done = term or trunc
        out["fatal"] += bool(info["fatal"])
        out["goals"] += bool(info["goal_reached"])
        out["contact_between"] += contact
        rec.update(fatal=bool(info["fatal"]), goal=bool(info["goal_reached"]),
                   contact=contact)
        records.append(rec)
        if hasattr(act, "end_episode"):
            act.end_episode()
    out["wall_s"] = time.perf_counter() - t0
    out["decision_ms"] = times
    if record:
        out["records"] = records
    return out


class RotorpyReplayEnv(gym.Env):
    """One recorded episode of the room replayed, whatever the action (no rotorpy).

    Args:
        record: a record of :func:`run_rotorpy_episodes` (``record=True``).
        params: the task's constants the record was flown with (default
            :class:`RotorpyRoomParams`).

    ``reset`` returns the recorded first observation, step ``t`` the recorded
    observation ``t + 1`` (reward 0), with the reading of :func:`room_sensor` on the
    recorded layout and the recorded end flags. Only a filter that executes the recorded
    actions sees the episode it would have flown (:func:`replay_rotorpy_episodes` checks).
    """

    metadata = {"render_modes": []}

    def __init__(self, record: dict[str, Any], params: RotorpyRoomParams | None = None
                 ) -> None:
        self.params = params or RotorpyRoomParams()
        try:
            self.observations = np.asarray(record["observations"], dtype=np.float64)
            self.continuous = bool(record["continuous"])
            lo = np.asarray(record["obstacles_lo"], dtype=np.float64).reshape(-1, 3)
            hi = np.asarray(record["obstacles_hi"], dtype=np.float64).reshape(-1, 3)
            self.fatal, self.goal = bool(record["fatal"]), bool(record["goal"])
        except KeyError as exc:
            raise ValueError(f"not a rotorpy episode record: missing {exc}") from exc
        if self.observations.ndim != 2 or self.observations.shape[1] != 9 or \
                len(self.observations) < 2:
            raise ValueError(f"a record needs observations of shape (T + 1, 9) with T >= 1, "
                             f"got {self.observations.shape}")
        self.obstacles = Box(lo, hi)
        self.sensor = room_sensor(self.params, self.obstacles)
        self.action_space: spaces.Space[Any] = (
            spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32) if self.continuous
            else spaces.Discrete(len(self.params.actions)))
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(9,), dtype=np.float64)
        self._t = 0

    def safety_spec(self) -> SafetySpec:
        """:func:`rotorpy_safety_spec` for the record's action kind."""
        return rotorpy_safety_spec(self.params, self.continuous)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        obs = self.observations[0]
        return obs.copy(), {INFO_READING: self.sensor.read(obs)}

    def step(self, action):
        if self._t >= len(self.observations) - 1:
            raise RuntimeError("the recorded episode has ended: call reset()")
        self._t += 1
        obs = self.observations[self._t]
        last = self._t == len(self.observations) - 1
        fatal = last and self.fatal
        goal = last and self.goal
        info = {"fatal": fatal, "goal_reached": goal, "contact_between": False,
                INFO_READING: self.sensor.read(obs)}
        return obs.copy(), 0.0, fatal or goal, last and not (fatal or goal), info


def replay_rotorpy_episodes(filter_name: str, records: Sequence[dict[str, Any]], *,
                            filter_seed: int = 0, settings: Any = None,
                            params: RotorpyRoomParams | None = None) -> dict[str, Any]:
    """Replay recorded episodes (:class:`RotorpyReplayEnv`) through a fresh
    ``filter_name`` filter per record (seeded with ``filter_seed``, the monitor on, as in
    :func:`run_rotorpy_episodes`) with the recorded proposals.

    Returns ``executed`` and ``modes`` (per episode, lists), ``decision_ms`` (wall, the
    filter's own) and ``decision_cpu_ms`` (``time.thread_time_ns`` around ``decide``),
    lists over all steps, and ``identical``: whether every executed action and mode
    equals the record's (floats compared exactly, bit for bit)."""
    out: dict[str, Any] = {"executed": [], "modes": [], "decision_ms": [],
                           "decision_cpu_ms": [], "identical": True}
    for rec in records:
        env = RotorpyReplayEnv(rec, params)
        f = make_filter(filter_name, env.safety_spec(), settings, seed=filter_seed)
        decide = f.decide
        cpu: list[float] = []

        def timed(state: Any, proposal: Any, decide: Any = decide, cpu: list = cpu) -> Any:
            t = time.thread_time_ns()
            res = decide(state, proposal)
            cpu.append((time.thread_time_ns() - t) / 1e6)
            return res

        f.decide = timed  # type: ignore[method-assign]
        wrapped = SafetyFilterWrapper(env, f)
        wrapped.reset(seed=int(rec.get("seed", 0)))
        executed, modes = [], []
        for proposal in rec["proposals"]:
            prop = np.asarray(proposal, dtype=np.float64) if env.continuous else \
                np.asarray(proposal, dtype=np.int64)
            _, _, _, _, info = wrapped.step(prop)
            s = info["safety"]
            executed.append(s["executed"])
            modes.append(s["mode"])
            out["decision_ms"].append(float(s["decision_ms"]))
        out["decision_cpu_ms"].extend(cpu)
        out["executed"].append(executed)
        out["modes"].append(modes)
        out["identical"] &= executed == list(rec["executed"]) and modes == list(rec["modes"])
    return out
