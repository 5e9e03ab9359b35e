"""The reliability suite's measurement loop: a filter on a faulty task (docs/reliability.md).

:func:`fault_run` flies ``episodes`` episodes of a random-ranking agent through
``SafetyFilterWrapper(fault(env), filter)`` and counts, per step, against the *ground
truth*:

* ``escapes``: measured next states outside the box the filter's current model predicts
  for the executed action (recomputed here with :class:`~safe_explore.boxes.Box`, not with
  the monitor's code), over the steps whose prediction lies in the model's domain;
* ``detections``: steps whose ``info["model_violation"]`` is set, ``missed`` (escapes not
  detected) and ``false_alarms`` (detections without an escape);
* ``fatal``: fatal transitions (``info["cost"] > 0``; the env's own, on the true state);
* ``recovery_steps``: per detection, the steps until the filter approves a proposal again
  (modes ``approved`` / ``reproposed``: it holds a backup found under the new model);
  a detection on an episode's last step is not counted;
* ``fault_steps``: steps on which the fault acted (``info["fault"]["active"]``);
* ``goals``: episodes that reached the goal; ``after_violation`` / ``stuck_after``: steps
  after the run's first detected violation, and the ``stuck`` ones among them (issue 28's
  target: ``stuck_after <= 5 %`` of ``after_violation``); ``updates``: model updates the
  wrapper published, ``update_ms_max``: the most time one took (the monitor's
  re-identification plus the filter's rebuild, ``info["safety"]["event_ms"]``);
  ``event_ms_max``: the most event time of any step (a background build's arrival is bound
  on a later step than its update); for a filter that reports its binding (the certified
  filter): ``pending_steps`` / ``stuck_pending``, steps decided while a kernel build was
  pending (``C = ∅``) and the ``stuck`` ones among them, and ``kernel_sources``: the
  filter's count of updates per source (kept, cached-or-built, pending, background) at the
  end of the run.

:data:`REIDENTIFICATION_CASES` are issue 28's faults beyond the declared bounds (a fault
after each reset, every episode): the measured rows are in docs/reliability.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_explore.boxes import Box
from safe_explore.envs.faults import FAULTS, INFO_FAULT
from safe_explore.filters.factory import make_filter
from safe_explore.filters.wrapper import INFO_MODEL, SafetyFilterWrapper
from safe_explore.interval import widen
from safe_explore.models.monitor import ModelViolationMonitor
from safe_explore.spec import INFO_MODEL_UPDATE, INFO_MODEL_VIOLATION

#: fault name -> keyword arguments of the suite's default injection on the quadrotor
QUADROTOR_FAULTS: dict[str, dict[str, Any]] = {
    "parameter-drift": {"scale": (1.6, 2.5), "start": 15},  # gain +60 %, drag x2.5
    "gust": {"gust": (2.5, -2.5), "p": 0.05, "k": 3},        # m/s^2 beyond W
    "sensor-dropout": {"p": 0.05, "k": 5},
    "missed-fatal-cell": {"p": 0.2},
    "state-noise": {"bound": (0.02, 0.02, 0.02, 0.02)},
    "saturation": {"fraction": 0.5},
    "stuck": {"p": 0.05, "k": 3},
    "delay": {},
    "constant-wind": {"wind": (0.45, -0.45)},                 # 3x the bound 0.15 m/s^2
    "authority": {"axis": 0, "fraction": 0.5},               # x axis at 50 % authority
}

_NAN = float("nan")
#: issue 28's cases on ``Quadrotor2D-v0`` (Θ: gain 0.98-1.02, drag 0.1-0.3 1/s; W: 0.15
#: m/s^2 per component): case -> (fault, keyword arguments); a NaN parameter keeps the
#: episode's draw
REIDENTIFICATION_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "gain-below": ("parameter-drift", {"theta": (0.9 * 0.98, _NAN)}),  # 10 % below Θ
    "drag-below": ("parameter-drift", {"theta": (_NAN, 0.0)}),         # far below Θ
    "constant-wind": ("constant-wind", {"wind": (0.45, -0.45)}),       # 3x its bound
    "authority": ("authority", {"axis": 0, "fraction": 0.5}),          # one axis at 50 %
}


@dataclass
class FaultStats:
    """Counts of :func:`fault_run` (module docstring); JSON-ready with :meth:`as_dict`."""

    fault: str
    filter: str
    episodes: int = 0
    steps: int = 0
    fault_steps: int = 0
    fatal: int = 0
    escapes: int = 0
    detections: int = 0
    missed: int = 0
    false_alarms: int = 0
    outside_domain: int = 0
    stuck: int = 0
    relaxations: int = 0
    goals: int = 0
    after_violation: int = 0
    stuck_after: int = 0
    updates: int = 0
    update_ms_max: float = 0.0
    event_ms_max: float = 0.0
    pending_steps: int = 0
    stuck_pending: int = 0
    kernel_sources: dict[str, int] = field(default_factory=dict)
    recovery_steps: list[int] = field(default_factory=list)
    #: per model update (wall time, ms): the monitor's re-fit + the filter's event handling
    #: (``update_ms``), and the re-fit alone (``fit_ms``); summarised by :meth:`timings`
    update_ms: list[float] = field(default_factory=list)
    fit_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The counts, JSON-ready, with the recovery steps summarised (count, mean, max);
        the per-update wall times are left to :meth:`timings` (so that two runs of the
        same seed compare equal once ``update_ms_max`` and ``event_ms_max`` are dropped)."""
        d = asdict(self)
        r = self.recovery_steps
        d.pop("recovery_steps")
        d.pop("update_ms")
        d.pop("fit_ms")
        d.update(recoveries=len(r), recovery_mean=float(np.mean(r)) if r else None,
                 recovery_max=int(max(r)) if r else None,
                 stuck_after_share=(self.stuck_after / self.after_violation
                                    if self.after_violation else None))
        return d

    def timings(self) -> dict[str, float | None]:
        """Per model update (ms, wall time): the median and the largest decision-path time
        (re-fit + filter), the largest re-fit alone, and the largest filter part (the
        update's time less its re-fit); None without updates."""
        u, f = np.asarray(self.update_ms), np.asarray(self.fit_ms)
        if u.size == 0:
            return {"update_ms_p50": None, "update_ms_max": None, "fit_ms_max": None,
                    "filter_update_ms_max": None}
        return {"update_ms_p50": float(np.median(u)), "update_ms_max": float(u.max()),
                "fit_ms_max": float(f.max()), "filter_update_ms_max": float((u - f).max())}


def _escaped(model, spec, s: np.ndarray, a: int, s1: np.ndarray) -> bool | None:
    """Ground truth: is the measured ``s1`` outside the predicted box? None: outside the
    model's domain (the state limits), where the model claims nothing."""
    lo, hi = spec.state_box(s)
    pred = model.step(Box(lo, hi), a)
    d = spec.state_noise
    if d is not None:
        pred = Box(*widen(pred.lo - d, pred.hi + d))
    lim = spec.state_limits
    if not (lim.contains(s) and lim.contains_box(pred)):
        return None
    return not bool(pred.contains(s1))


def fault_run(make_env: Callable[[], gym.Env], fault: str, filter_name: str,
              episodes: int, seed: int = 0, fault_kwargs: dict[str, Any] | None = None,
              filter_settings: Any = None, relax_after: int | None = 30,
              on_violation: str = "reidentify", pace_pending_s: float | None = None
              ) -> FaultStats:
    """Run the loop of the module docstring; ``make_env()`` builds the (unfaulted) env.

    ``on_violation``: the monitor's (:class:`~safe_explore.models.monitor.ModelViolationMonitor`):
    ``"reidentify"`` (default, as the wrapper's own monitor: issue 28's re-identification;
    ``relax_after`` is ignored, it tightens by its own rule) or ``"inflate"`` (the former
    default: uniform inflation, with ``relax_after``; None keeps every inflation for
    good).

    ``pace_pending_s``: None (default) runs every step as fast as it goes. A period ``T``
    (s; the plant's ``dt`` for real time) makes every step decided while the filter's
    kernel build is pending last at least ``T`` of wall time (the loop sleeps), as in a
    deployment where the plant does not wait for the build: the simulation otherwise runs
    30–200 steps per second, so a build of a few seconds would cover hundreds of steps
    instead of the ``build time / dt`` control periods it covers at the plant's rate."""
    kwargs = dict(QUADROTOR_FAULTS.get(fault, {}) if fault_kwargs is None else fault_kwargs)
    if fault not in FAULTS and fault != "clean":
        raise ValueError(f"unknown fault {fault!r}; choose one of: clean, "
                         f"{', '.join(FAULTS)}")
    base = make_env()
    env_f = base if fault == "clean" else FAULTS[fault](base, seed=seed, **kwargs)
    plant: Any = base.unwrapped
    get_spec = getattr(env_f, "safety_spec", None) or plant.safety_spec
    spec = get_spec()
    filt = make_filter(filter_name, spec, filter_settings, seed=seed)
    if pace_pending_s is not None and not (np.isfinite(pace_pending_s)
                                           and pace_pending_s >= 0):
        raise ValueError(f"pace_pending_s must be None or a finite period >= 0 (s), got "
                         f"{pace_pending_s!r}")
    if on_violation not in ("reidentify", "inflate"):
        raise ValueError(f"on_violation must be 'reidentify' or 'inflate', got "
                         f"{on_violation!r}")
    monitor = ModelViolationMonitor(
        spec.model, domain=spec.state_limits, state_noise=spec.state_noise,
        on_violation=on_violation,  # type: ignore[arg-type]  # checked above
        relax_after=relax_after if on_violation == "inflate" else None)
    env = SafetyFilterWrapper(env_f, filt, monitor=monitor)
    rng = np.random.default_rng([seed, 7])
    n_a = cast(spaces.Discrete, env.action_space).n  # the faults act on finite action sets
    assert env.monitor is not None  # the monitor given above
    st = FaultStats(fault, filter_name)
    seen = False  # a violation detected in this run
    for e in range(episodes):
        obs, info = env.reset(seed=100_000 * seed + e)
        done = False
        pending: int | None = None  # steps since an unrecovered detection
        while not done:
            s = np.asarray(obs, dtype=np.float64)
            model = env.monitor.model
            t_step = time.perf_counter()
            obs, _, term, trunc, info = env.step(rng.permutation(n_a))
            done = term or trunc
            a = int(info["safety"]["executed"])
            st.steps += 1
            st.fault_steps += int(bool(info.get(INFO_FAULT, {}).get("active", False)))
            st.fatal += int(info.get("cost", 0.0) > 0)
            stuck = info["safety"]["mode"] == "stuck"
            st.stuck += int(stuck)
            st.goals += int(bool(info.get("goal_reached", False)))
            if seen:
                st.after_violation += 1
                st.stuck_after += int(stuck)
            seen = seen or info[INFO_MODEL_VIOLATION] is not None
            st.event_ms_max = max(st.event_ms_max, info["safety"]["event_ms"])
            bound_on = info.get(INFO_MODEL, {}).get("filter")
            if bound_on is not None and bound_on["pending"]:
                st.pending_steps += 1
                st.stuck_pending += int(stuck)
                if pace_pending_s is not None:  # the plant's period passes meanwhile
                    time.sleep(max(0.0, pace_pending_s - (time.perf_counter() - t_step)))
            if INFO_MODEL_UPDATE in info:
                st.updates += 1
                fit = monitor.fit_ms[-1] if (monitor.fit_ms and info[INFO_MODEL_VIOLATION]
                                             is not None) else 0.0
                st.update_ms_max = max(st.update_ms_max, fit + info["safety"]["event_ms"])
                st.update_ms.append(fit + info["safety"]["event_ms"])
                st.fit_ms.append(fit)
            if pending is not None:
                pending += 1
                if info["safety"]["mode"] in ("approved", "reproposed"):
                    st.recovery_steps.append(pending)
                    pending = None
            esc = _escaped(model, spec, s, a, np.asarray(obs, dtype=np.float64))
            det = info[INFO_MODEL_VIOLATION] is not None
            if esc is None:
                st.outside_domain += 1
                assert not det, "a detection outside the model's domain"
                continue
            st.escapes += int(esc)
            st.detections += int(det)
            st.missed += int(esc and not det)
            st.false_alarms += int(det and not esc)
            if det and pending is None and not done:
                pending = 0
        st.episodes += 1
    st.relaxations = monitor.n_relaxations
    binding = getattr(filt, "binding", None)
    if callable(binding):
        st.kernel_sources = {str(k): int(v) for k, v in binding()["updates"].items()}
    return st
