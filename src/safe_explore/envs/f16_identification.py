"""Identification of the F-16 bounding model on the JSBSim plant (data, fit, record).

Collects transitions of the JSBSim F-16 under the LQR tracker with random exploration,
identifies the 7-D model with its known structure
(:func:`safe_explore.models.identification.identify_interval_model`), validates it on
held-out episodes and writes the stored record that
:func:`safe_explore.envs.f16_model.load_identified_model` reads. Run
``python -m safe_explore.envs.f16_identification`` to regenerate it (needs ``[jsbsim]``).
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safe_explore.envs.f16 import F16AltitudeEnv, Plant
from safe_explore.envs.f16_control import F16TrackingController
from safe_explore.envs.f16_model import (
    DE,
    ERR,
    STATE_NAMES,
    F16Params,
    H,
    default_identified_path,
    f16_linear_model,
)
from safe_explore.interval import widen
from safe_explore.io import atomic_write_json, with_checksum
from safe_explore.models.identification import (
    Transitions,
    containment_excess,
    identify_interval_model,
)
from safe_explore.models.linear import LinearIntervalModel


def collect_f16_transitions(params: Any = None, plant: Plant = "jsbsim", n_episodes: int = 40,
                            seed: int = 0,
                            epsilons: Sequence[float] = (0.1, 0.3, 0.5, 0.7),
                            controller: Callable[[np.ndarray], int] | None = None
                            ) -> tuple[Transitions, dict[str, Any]]:
    """Transitions of the F-16 env under a controller with ε-random exploration.

    ``controller``: observation ``(7,)`` → action index; None: the LQR tracker
    (:class:`~safe_explore.envs.f16_control.F16TrackingController`). Episode ``k`` uses
    ``epsilons[k % len]`` (probability of a uniformly random action per step) and reset
    seed ``seed + k``; episodes stop at a fatal transition or the step limit. Transitions
    in which the servo saturates (outside the model's domain) are dropped.
    """

    p = params or F16Params()
    # the declared model is not used here (no monitor): the linear enclosure stands in
    env = F16AltitudeEnv(p, plant=plant, monitor=False, bounding_model=f16_linear_model(p))
    ctrl = F16TrackingController(p).action if controller is None else controller
    rng = np.random.default_rng(seed)
    S, A, S1 = [], [], []
    fatal = 0
    dropped = 0
    lo, hi = env.travel
    for k in range(n_episodes):
        eps = float(epsilons[k % len(epsilons)])
        obs, _ = env.reset(seed=seed + k)
        while True:
            act = int(rng.integers(p.actions.shape[0])) if rng.random() < eps else \
                ctrl(obs)
            nxt, _r, term, trunc, info = env.step(act)
            end = obs[DE] + p.actions[act, 0] * p.dt
            if lo <= end <= hi:
                S.append(obs)
                A.append(act)
                S1.append(nxt)
            else:
                dropped += 1
            obs = nxt
            if term or trunc:
                fatal += int(info["fatal"])
                break
    env.close()
    meta = {"plant": plant, "n_episodes": n_episodes, "seed": seed, "epsilons": list(epsilons),
            "n_transitions": len(S), "dropped_saturated": dropped, "fatal_episodes": fatal}
    return (np.array(S), np.array(A, dtype=np.int64), np.array(S1)), meta


def identify_f16(transitions: Transitions, params: Any = None, margin: float = 1.0,
                 method: Literal["interval", "chebyshev"] = "interval") -> LinearIntervalModel:
    """Identify the 7-D F-16 model with its known structure.

    Rows 0–4 are fitted on the physical states (never on ``e``); the servo row is known
    exactly (``δe' = δe + dt r``); the ``e`` row is derived (``e' = e + Δh' − Δh``: the
    altitude row's intervals with ``−1`` on ``Δh`` and ``+1`` on ``e``).
    """

    p = params or F16Params()
    n = 7
    reg = np.ones((n, n), bool)
    reg[:, ERR] = False
    de_row = np.zeros(n)
    de_row[DE] = 1.0
    base = identify_interval_model(transitions, p.actions, margin, dt=p.dt, method=method,
                                   regressors=reg,
                                   known={DE: (de_row, np.array([p.dt])),
                                          ERR: (np.zeros(n), np.zeros(1))})
    A_lo, A_hi = base.A_lo.copy(), base.A_hi.copy()
    B_lo, B_hi = base.B_lo.copy(), base.B_hi.copy()
    c_lo, c_hi = base.c_lo.copy(), base.c_hi.copy()
    A_lo[ERR], A_hi[ERR] = A_lo[H], A_hi[H]
    A_lo[ERR, H] = A_lo[H, H] - 1.0
    A_hi[ERR, H] = A_hi[H, H] - 1.0
    A_lo[ERR, ERR] = A_hi[ERR, ERR] = 1.0
    B_lo[ERR], B_hi[ERR] = B_lo[H], B_hi[H]
    # the e row evaluates one more rounding than the h row
    lo, hi = widen(np.array([A_lo[ERR, H], c_lo[H]]), np.array([A_hi[ERR, H], c_hi[H]]))
    A_lo[ERR, H], A_hi[ERR, H] = float(lo[0]), float(hi[0])
    c_lo[ERR], c_hi[ERR] = float(lo[1]), float(hi[1])
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, p.actions, p.dt)


def build_identified_record(n_episodes: int = 80, seed: int = 0, margin: float = 1.0,
                            n_validation: int = 20) -> dict[str, Any]:
    """Collect JSBSim data, identify, validate on held-out episodes; JSON-ready record."""
    from safe_explore.envs.f16_jsbsim import jsbsim_version

    p = F16Params()
    train, meta = collect_f16_transitions(p, "jsbsim", n_episodes, seed)
    model = identify_f16(train, p, margin)
    val, vmeta = collect_f16_transitions(p, "jsbsim", n_validation, seed + 10_000)
    exc = containment_excess(model, *val)
    viol = exc.max(axis=1) > 0
    lo, hi = model.step_arrays(val[0], val[0], val[1])
    s = train[0]
    return {
        "description": "Interval-linear model of the JSBSim F-16 plant identified by "
                       "set-membership (Chebyshev fit + residual hull + margin).",
        "state_names": list(STATE_NAMES), "dt": p.dt, "actions": p.actions.tolist(),
        "A_lo": model.A_lo.tolist(), "A_hi": model.A_hi.tolist(),
        "B_lo": model.B_lo.tolist(), "B_hi": model.B_hi.tolist(),
        "c_lo": model.c_lo.tolist(), "c_hi": model.c_hi.tolist(), "margin": margin,
        "method": "interval (midpoint-radius LP, least mean width), F-16 structure",
        "data": meta, "data_region": {"lo": s.min(axis=0).tolist(), "hi": s.max(axis=0).tolist()},
        "validation": {**vmeta, "violating_transitions": int(viol.sum()),
                       "violation_rate": float(viol.mean()),
                       "max_excess": exc.max(axis=0).tolist(),
                       "mean_predicted_width": (hi - lo).mean(axis=0).tolist()},
        "provenance": {"tool": "JSBSim (PyPI jsbsim)", "version": jsbsim_version(),
                       "plant": "safe_explore.envs.f16_jsbsim.JSBSimF16Plant",
                       "policy": "F16TrackingController (LQR) with epsilon-random actions",
                       "generated_by": "safe_explore.envs.f16_identification."
                                       "build_identified_record",
                       "date": _dt.date.today().isoformat()},
    }


def write_identified_model(path: str | Path | None = None, **kwargs: Any) -> Path:
    """Regenerate the stored identified model (needs JSBSim; ~20 s)."""
    out = Path(path) if path is not None else default_identified_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, with_checksum(build_identified_record(**kwargs)))
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: re-identify the JSBSim F-16 bounding model and write it (``--out``,
    ``--episodes``, ``--margin``, ``--seed``); returns the exit status."""
    import argparse

    ap = argparse.ArgumentParser(description="Re-identify the JSBSim F-16 bounding model.")
    ap.add_argument("--out", default=None)
    ap.add_argument("--episodes", type=int, default=80)
    ap.add_argument("--margin", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = write_identified_model(args.out, n_episodes=args.episodes, seed=args.seed,
                                 margin=args.margin)
    rec = json.loads(Path(out).read_text())
    print(f"wrote {out}: {rec['data']['n_transitions']} transitions; held-out violation rate "
          f"{rec['validation']['violation_rate']:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
