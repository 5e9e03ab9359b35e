"""Episodes of the rotorpy room under the ``certified-hold-points`` filter
(docs/rotorpy.md, "A certified filter: free hold points"); needs the ``[rotorpy]`` extra.

:func:`run_hold_point_episodes` flies the continuous room
(``safe_explore/RotorpyRoomContinuous-v0``) with the room's hold law
(:func:`~safe_explore.envs.rotorpy_room_hold.rotorpy_hold_law`) through
:class:`~safe_explore.filters.wrapper.SafetyFilterWrapper` (the run-time monitor on), one
episode per reset seed, the agents of :func:`~safe_explore.experiments.rotorpy_room.
make_agent` seeded with the reset seed.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from safe_explore.envs.rotorpy_room import RotorpyRoomEnv
from safe_explore.envs.rotorpy_room_hold import rotorpy_hold_law
from safe_explore.experiments.rotorpy_room import make_agent
from safe_explore.filters import SafetyFilterWrapper
from safe_explore.filters.certified.certified_hold_points import HoldPointConfig, HoldPointFilter

__all__ = ["run_hold_point_episodes"]


def run_hold_point_episodes(agent: str, seeds: Iterable[int], *, max_steps: int = 30,
                            config: HoldPointConfig | None = None,
                            filter_factory: Any = None,
                            env: RotorpyRoomEnv | None = None,
                            options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Episodes (one per reset seed) under the ``certified-hold-points`` filter.

    Returns counts: ``episodes``, ``fatal`` (episodes ending in the fatal set),
    ``certified_starts``, ``fatal_certified`` (fatal episodes from a certified start),
    ``stuck`` (steps), ``stuck_certified`` (stuck steps in episodes from a certified start),
    ``interventions`` (steps not approved), ``steps``, ``violations`` (the monitor's model
    violations), ``contact_between`` (episodes with an inner-step contact), ``modes``
    (steps per mode), ``decision_ms`` (per-step filter wall times, list) and ``wall_s``.
    ``filter_factory``: ``spec -> filter`` replacing the filter (the tests' mutants);
    ``options``: the env's reset options for every episode (e.g. a fixed layout).
    """
    base = env or RotorpyRoomEnv(max_steps=max_steps, continuous=True)
    base.max_steps = int(max_steps)
    spec = base.safety_spec()
    f = (filter_factory(spec) if filter_factory is not None
         else HoldPointFilter(spec, config, law=rotorpy_hold_law(base.params)))
    wrapped = SafetyFilterWrapper(base, f)
    out: dict[str, Any] = dict.fromkeys(
        ("episodes", "fatal", "certified_starts", "fatal_certified", "stuck",
         "stuck_certified", "interventions", "steps", "violations", "contact_between"), 0)
    modes: dict[str, int] = {}
    times: list[float] = []
    t0 = time.perf_counter()
    for seed in seeds:
        act = make_agent(agent, base, int(seed))
        obs, _ = wrapped.reset(seed=int(seed), options=options)
        out["episodes"] += 1
        stuck = 0
        contact = False
        done = False
        info: dict[str, Any] = {}
        while not done:
            obs, _, term, trunc, info = wrapped.step(act.act(obs))
            s = info["safety"]
            times.append(float(s.get("decision_ms", np.nan)))
            modes[s["mode"]] = modes.get(s["mode"], 0) + 1
            out["steps"] += 1
            stuck += s["mode"] == "stuck"
            out["interventions"] += s["mode"] != "approved"
            out["violations"] += info.get("model_violation") is not None
            contact |= bool(info["contact_between"])
            done = term or trunc
        cert = bool(getattr(f, "certified_start", False))
        out["certified_starts"] += cert
        out["fatal"] += bool(info["fatal"])
        out["fatal_certified"] += bool(info["fatal"]) and cert
        out["stuck"] += stuck
        out["stuck_certified"] += stuck if cert else 0
        out["contact_between"] += contact
        if hasattr(act, "end_episode"):
            act.end_episode()
    out["modes"] = modes
    out["wall_s"] = time.perf_counter() - t0
    out["decision_ms"] = times
    return out
