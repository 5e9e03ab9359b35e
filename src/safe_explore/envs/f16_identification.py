"""Set-membership identification of interval-linear models and run-time violation monitoring.

METHODS.md §2, beyond the seed: identify ``[A], [B], [c]`` from observed transitions (the
smallest bounds consistent with all data plus a margin), and detect at run time an observed
transition outside the model's predicted box (a *model violation*): report it, inflate the
bounds, never crash silently.

Identification (:func:`identify_interval_model`), per state component ``i``: a linear
programme (HiGHS) finds midpoint–radius rows ``[a_i] = a_m ± a_r``, ``[b_i]``, ``[c_i]`` of
least mean predicted width over the data such that every observed successor lies in its
predicted interval (the smallest consistent bounds, width measured on the data); the
residuals actually computed in float64 then fix ``[c_i]`` so that containment holds
whatever the LP's tolerance; every radius is finally multiplied by ``1 + margin`` (the
stated margin) and a rounding floor is added. ``method="chebyshev"`` is the point-matrix
special case (minimax fit, ``[c_i]`` = residual hull). Known structure (zero entries,
exactly known rows) can be imposed.

*This module will move to* ``safe_explore.models.identification``; the F-16 helpers at the
bottom (data collection on the JSBSim plant, the stored model) stay with the env.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.optimize import linprog

from safe_explore.boxes import Box
from safe_explore.interval import EPS, widen
from safe_explore.models import LinearIntervalModel

logger = logging.getLogger(__name__)

Transitions = tuple[np.ndarray, np.ndarray, np.ndarray]
DATA_FILE = "f16_jsbsim_identified.json"


def _as_transitions(transitions: Transitions, n_actions: int) -> Transitions:
    try:
        s, a, s1 = transitions
    except (TypeError, ValueError) as exc:
        raise ValueError("transitions must be (states (N, n), action indices (N,), "
                         "next states (N, n))") from exc
    s = np.asarray(s, dtype=np.float64)
    s1 = np.asarray(s1, dtype=np.float64)
    a = np.asarray(a)
    if s.ndim != 2 or s1.shape != s.shape or a.shape != (s.shape[0],):
        raise ValueError(f"transition arrays have inconsistent shapes {s.shape}, {a.shape}, "
                         f"{s1.shape}")
    if s.shape[0] == 0:
        raise ValueError("need at least one transition")
    if not (np.isfinite(s).all() and np.isfinite(s1).all()):
        raise ValueError("transitions contain non-finite states")
    if not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() >= n_actions:
        raise ValueError(f"action indices must be integers in 0..{n_actions - 1}")
    return s, a.astype(np.int64), s1


def _lp(c: np.ndarray, A_ub: np.ndarray, b_ub: np.ndarray, bounds: list) -> np.ndarray:
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if not res.success:
        raise RuntimeError(f"identification LP failed: {res.message}")
    return res.x


def chebyshev_fit(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``β`` minimising ``max_k |y_k − X_k β|`` (LP, HiGHS); columns are rescaled first."""
    n_obs, n_var = X.shape
    scale = np.abs(X).max(axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    ys = float(np.abs(y).max()) or 1.0
    yn = y / ys
    c = np.zeros(n_var + 1)
    c[-1] = 1.0
    ones = np.ones((n_obs, 1))
    x = _lp(c, np.block([[Xs, -ones], [-Xs, -ones]]), np.concatenate([yn, -yn]),
            [(None, None)] * n_var + [(0, None)])
    return x[:n_var] / scale * ys


def interval_fit(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Midpoint–radius fit ``y_k ∈ X_k β_m ± |X_k| β_r + (c_m ± c_r)`` of least mean width.

    LP (HiGHS): minimise ``mean_k(|X_k| β_r + c_r)`` subject to containment of every
    ``y_k``, ``β_r, c_r ≥ 0``. Returns ``(β_m, β_r, c_m, c_r)``.
    """
    n_obs, q = X.shape
    scale = np.abs(X).max(axis=0)
    scale[scale == 0] = 1.0
    P = X / scale
    aP = np.abs(P)
    ys = float(np.abs(y).max()) or 1.0
    yn = y / ys
    one = np.ones((n_obs, 1))
    # y − P βm − cm ≤ |P| βr + cr   and   −(y − P βm − cm) ≤ |P| βr + cr
    A_ub = np.block([[-P, -aP, -one, -one], [P, -aP, one, -one]])
    cost = np.concatenate([np.zeros(q), aP.mean(axis=0), [0.0, 1.0]])
    bounds = [(None, None)] * q + [(0, None)] * q + [(None, None), (0, None)]
    x = _lp(cost, A_ub, np.concatenate([-yn, yn]), bounds)
    return x[:q] / scale * ys, x[q:2 * q] / scale * ys, float(x[2 * q] * ys), \
        float(x[2 * q + 1] * ys)


def identify_interval_model(
    transitions: Transitions,
    actions: np.ndarray,
    margin: float | np.ndarray = 0.1,
    *,
    dt: float = 1.0,
    method: Literal["interval", "chebyshev"] = "interval",
    abs_margin: float | np.ndarray = 0.0,
    regressors: np.ndarray | None = None,
    known: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> LinearIntervalModel:
    """Identify ``s' ∈ [A] s + [B] u(a) + [c]`` from transitions (set membership).

    Per state component ``i`` (row):

    - ``method="interval"`` (default): midpoint–radius rows ``[a_i] = a_m ± a_r``,
      ``[b_i]``, ``[c_i]`` of least mean predicted width over the data that contain every
      transition (:func:`interval_fit`): the smallest consistent bounds in that sense;
    - ``method="chebyshev"``: point ``a_i, b_i`` of least worst-case residual
      (:func:`chebyshev_fit`), ``[c_i]`` the residual hull.

    Containment is then enforced on the residuals actually computed in float64 (so it
    holds whatever the LP tolerance), every radius is multiplied by ``1 + margin`` and a
    rounding floor plus ``abs_margin`` is added to ``[c_i]``.

    Args:
        transitions: ``(states (N, n), action indices (N,), next states (N, n))``.
        actions: ``(n_actions, m)`` action vectors ``u(a)``.
        margin: relative inflation of the radii (scalar or ``(n,)``), ``≥ 0``.
        dt: control period (metadata of the model).
        abs_margin: absolute inflation of ``[c]`` (scalar or ``(n,)``).
        regressors: optional bool ``(n, n)``: ``regressors[i, j]`` allows ``s'_i`` to
            depend on ``s_j`` (default all); inputs and the constant are always allowed.
        known: ``{i: (a_i (n,), b_i (m,))}`` rows with known point ``A, B``; only
            ``[c_i]`` (residual hull) is fitted.
    Returns:
        :class:`LinearIntervalModel` whose box contains every training transition.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2:
        raise ValueError(f"actions must have shape (n_actions, m), got {actions.shape}")
    if method not in ("interval", "chebyshev"):
        raise ValueError(f"method must be 'interval' or 'chebyshev', got {method!r}")
    s, a, s1 = _as_transitions(transitions, actions.shape[0])
    n, m = s.shape[1], actions.shape[1]
    margin = np.broadcast_to(np.asarray(margin, dtype=np.float64), (n,))
    abs_margin = np.broadcast_to(np.asarray(abs_margin, dtype=np.float64), (n,))
    if (margin < 0).any() or (abs_margin < 0).any() or not np.isfinite(margin).all():
        raise ValueError("margins must be finite and non-negative")
    mask = np.ones((n, n), bool) if regressors is None else np.asarray(regressors, bool)
    if mask.shape != (n, n):
        raise ValueError(f"regressors must have shape ({n}, {n}), got {mask.shape}")
    known = dict(known or {})
    u = actions[a]
    phi = np.concatenate([s, u], axis=1)  # (N, n + m)
    W_m = np.zeros((n, n + m))  # midpoints of [A | B]
    W_r = np.zeros((n, n + m))  # radii
    for i in range(n):
        if i in known:
            ai, bi = (np.asarray(v, dtype=np.float64) for v in known[i])
            if ai.shape != (n,) or bi.shape != (m,):
                raise ValueError(f"known row {i} needs shapes ({n},) and ({m},)")
            W_m[i] = np.concatenate([ai, bi])
            continue
        cols = np.concatenate([np.flatnonzero(mask[i]), n + np.arange(m)])
        if method == "chebyshev":
            beta = chebyshev_fit(np.concatenate([phi[:, cols], np.ones((len(s), 1))], 1),
                                 s1[:, i])
            W_m[i, cols] = beta[:-1]
        else:
            bm, br, _cm, _cr = interval_fit(phi[:, cols], s1[:, i])
            W_m[i, cols], W_r[i, cols] = bm, br
    W_r = W_r * (1.0 + margin[:, None])
    aphi = np.abs(phi)
    resid = s1 - phi @ W_m.T
    spread = aphi @ W_r.T  # state/input-dependent half-width
    # [c] must cover resid ∓ spread for every transition (computed, hence LP-proof)
    r_lo = (resid + spread).min(axis=0)
    r_hi = (resid - spread).max(axis=0)
    r_lo = np.minimum(r_lo, r_hi)
    cm = 0.5 * (r_lo + r_hi)
    cr = 0.5 * (r_hi - r_lo) * (1.0 + margin)
    # floor: the float64 rounding of these residuals (|s'| + |W||φ|, a few eps)
    mag = (np.abs(s1) + aphi @ (np.abs(W_m) + W_r).T).max(axis=0)
    floor = 8.0 * (n + m + 2) * EPS * mag + abs_margin
    c_lo, c_hi = widen(cm - cr - floor, cm + cr + floor)
    A_lo, A_hi = widen(W_m[:, :n] - W_r[:, :n], W_m[:, :n] + W_r[:, :n])
    B_lo, B_hi = widen(W_m[:, n:] - W_r[:, n:], W_m[:, n:] + W_r[:, n:])
    exact = W_r == 0  # keep point entries exact (no widening of known structure)
    A_lo[exact[:, :n]] = A_hi[exact[:, :n]] = W_m[:, :n][exact[:, :n]]
    B_lo[exact[:, n:]] = B_hi[exact[:, n:]] = W_m[:, n:][exact[:, n:]]
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, actions, dt)


def containment_excess(model: LinearIntervalModel, states: np.ndarray, action_idx: np.ndarray,
                       next_states: np.ndarray) -> np.ndarray:
    """``(N, n)`` distance of each observed successor outside its predicted box (0 inside)."""
    s = np.atleast_2d(np.asarray(states, dtype=np.float64))
    s1 = np.atleast_2d(np.asarray(next_states, dtype=np.float64))
    lo, hi = model.step_arrays(s, s, np.atleast_1d(np.asarray(action_idx, dtype=np.int64)))
    return np.maximum(np.maximum(lo - s1, s1 - hi), 0.0)


# --- run-time monitoring -------------------------------------------------------------------
class ModelViolationError(RuntimeError):
    """Raised by a monitor built with ``on_violation="raise"``."""


@dataclass(frozen=True)
class ModelViolation:
    """One observed transition outside the predicted box.

    ``index``: transition count of the monitor when seen; ``components``: violated state
    components; ``below`` / ``above``: ``(n,)`` amounts under ``lo`` / over ``hi``.
    """

    index: int
    action: int
    components: tuple[int, ...]
    below: np.ndarray
    above: np.ndarray
    predicted_lo: np.ndarray
    predicted_hi: np.ndarray
    observed: np.ndarray

    @property
    def max_excess(self) -> float:
        return float(max(self.below.max(), self.above.max()))

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "action": self.action, "components": list(self.components),
                "max_excess": self.max_excess, "below": self.below.tolist(),
                "above": self.above.tolist()}


@dataclass
class ModelViolationMonitor:
    """Check every observed transition against the model; count, log, inflate.

    Args:
        model: the interval-linear model in use.
        inflation: on a violation, each violated bound moves out by ``(1 + inflation)``
            times the excess (plus ``abs_inflation``), so the observed transition and a
            margin around it are inside the new model.
        domain: the model's validity domain (e.g. the env's state limits). A transition
            whose predicted box leaves it is outside the model's claim: counted in
            ``n_outside_domain``, not checked.
        on_violation: ``"inflate"`` (default), ``"record"`` (count and log only) or
            ``"raise"`` (:class:`ModelViolationError`).
        max_logged: violations logged at WARNING level; later ones at DEBUG (all counted).
    """

    model: LinearIntervalModel
    inflation: float = 0.5
    abs_inflation: float = 1e-9
    domain: Box | None = None
    on_violation: Literal["inflate", "record", "raise"] = "inflate"
    max_logged: int = 20
    n_checked: int = 0
    n_violations: int = 0
    n_outside_domain: int = 0
    n_inflations: int = 0
    violations: list[ModelViolation] = field(default_factory=list)
    max_kept: int = 1000

    def __post_init__(self) -> None:
        if self.on_violation not in ("inflate", "record", "raise"):
            raise ValueError(f"on_violation must be 'inflate', 'record' or 'raise', got "
                             f"{self.on_violation!r}")
        if self.inflation < 0 or self.abs_inflation < 0:
            raise ValueError("inflation factors must be non-negative")
        self.initial_model = self.model

    def _predict(self, state: np.ndarray, action: int) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(state, dtype=np.float64)[None]
        lo, hi = self.model.step_arrays(s, s, np.array([int(action)], dtype=np.int64))
        return lo[0], hi[0]

    def check(self, state: np.ndarray, action: int, next_state: np.ndarray,
              predicted: tuple[np.ndarray, np.ndarray] | None = None
              ) -> ModelViolation | None:
        """Pure check of one transition (no counting); ``None`` when inside."""
        lo, hi = predicted if predicted is not None else self._predict(state, action)
        s1 = np.asarray(next_state, dtype=np.float64)
        below = np.maximum(lo - s1, 0.0)
        above = np.maximum(s1 - hi, 0.0)
        comps = tuple(int(i) for i in np.flatnonzero((below > 0) | (above > 0)))
        if not comps:
            return None
        return ModelViolation(self.n_checked, int(action), comps, below, above, lo, hi, s1.copy())

    def in_domain(self, state: np.ndarray, action: int,
                  predicted: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
        """Whether the state and its predicted box lie inside :attr:`domain`."""
        if self.domain is None:
            return True
        lo, hi = predicted if predicted is not None else self._predict(state, action)
        s = np.asarray(state, dtype=np.float64)
        d = self.domain
        return bool((d.lo <= s).all() and (s <= d.hi).all() and (d.lo <= lo).all()
                    and (hi <= d.hi).all())

    def observe(self, state: np.ndarray, action: int, next_state: np.ndarray
                ) -> ModelViolation | None:
        """Check one transition; on a violation count, log and act per ``on_violation``."""
        if not np.isfinite(np.asarray(next_state, dtype=np.float64)).all():
            raise ModelViolationError(f"non-finite observed state {next_state!r}")
        pred = self._predict(state, action)
        if not self.in_domain(state, action, pred):
            self.n_outside_domain += 1
            self.n_checked += 1
            return None
        v = self.check(state, action, next_state, pred)
        self.n_checked += 1
        if v is None:
            return None
        self.n_violations += 1
        if len(self.violations) < self.max_kept:
            self.violations.append(v)
        level = logging.WARNING if self.n_violations <= self.max_logged else logging.DEBUG
        logger.log(level, "model violation #%d at transition %d (action %d): components %s, "
                   "max excess %.3g", self.n_violations, v.index, v.action, v.components,
                   v.max_excess)
        if self.on_violation == "raise":
            raise ModelViolationError(f"model violation at transition {v.index}: components "
                                      f"{v.components}, max excess {v.max_excess:.3g}")
        if self.on_violation == "inflate":
            self.model = self.inflate(v)
            self.n_inflations += 1
        return v

    def inflate(self, v: ModelViolation) -> LinearIntervalModel:
        """A copy of the model with ``[c]`` grown to contain ``v`` with the stated margin."""
        m = self.model
        c_lo = m.c_lo - (v.below * (1.0 + self.inflation) + np.where(v.below > 0,
                                                                      self.abs_inflation, 0.0))
        c_hi = m.c_hi + (v.above * (1.0 + self.inflation) + np.where(v.above > 0,
                                                                      self.abs_inflation, 0.0))
        w_lo, w_hi = widen(c_lo, c_hi)
        c_lo = np.where(v.below > 0, w_lo, m.c_lo)
        c_hi = np.where(v.above > 0, w_hi, m.c_hi)
        return LinearIntervalModel(m.A_lo, m.A_hi, m.B_lo, m.B_hi, c_lo, c_hi, m.actions, m.dt)

    def summary(self) -> dict[str, Any]:
        """Counts and the growth of ``[c]`` since the start (JSON-ready)."""
        m0, m = self.initial_model, self.model
        return {"checked": self.n_checked, "violations": self.n_violations,
                "outside_domain": self.n_outside_domain, "inflations": self.n_inflations,
                "c_growth_lo": (m0.c_lo - m.c_lo).tolist(),
                "c_growth_hi": (m.c_hi - m0.c_hi).tolist()}


# --- the F-16 on JSBSim ---------------------------------------------------------------------
def collect_f16_transitions(params: Any = None, plant: str = "jsbsim", n_episodes: int = 40,
                            seed: int = 0,
                            epsilons: Sequence[float] = (0.1, 0.3, 0.5, 0.7)
                            ) -> tuple[Transitions, dict[str, Any]]:
    """Transitions of the F-16 env under the LQR tracker with ε-random exploration.

    Episode ``k`` uses ``epsilons[k % len]`` (probability of a uniformly random action per
    step) and reset seed ``seed + k``; episodes stop at a fatal transition. Transitions in
    which the servo saturates (outside the model's domain) are dropped.
    """
    from safe_explore.envs.f16 import F16AltitudeEnv
    from safe_explore.envs.f16_control import F16TrackingController
    from safe_explore.envs.f16_model import DE, F16Params, f16_linear_model

    p = params or F16Params()
    # the declared model is not used here (no monitor): the linear enclosure stands in
    env = F16AltitudeEnv(p, plant=plant, monitor=False, bounding_model=f16_linear_model(p))
    ctrl = F16TrackingController(p)
    rng = np.random.default_rng(seed)
    S, A, S1 = [], [], []
    fatal = 0
    dropped = 0
    lo, hi = env.travel
    for k in range(n_episodes):
        eps = float(epsilons[k % len(epsilons)])
        obs, _ = env.reset(seed=seed + k)
        while True:
            act = int(rng.integers(env.action_space.n)) if rng.random() < eps else \
                ctrl.action(obs)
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
    from safe_explore.envs.f16_model import DE, ERR, F16Params, H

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
    from safe_explore.envs.f16_model import STATE_NAMES, F16Params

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


def default_identified_path() -> Path:
    return Path(str(resources.files("safe_explore").joinpath("data", DATA_FILE)))


def write_identified_model(path: str | Path | None = None, **kwargs: Any) -> Path:
    """Regenerate the stored identified model (needs JSBSim; ~20 s)."""
    from safe_explore.experiments.io import atomic_write_json

    out = Path(path) if path is not None else default_identified_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, build_identified_record(**kwargs))
    return out


@lru_cache(maxsize=4)
def _read(path: str) -> str:
    return Path(path).read_text()


def load_identified_model(params: Any = None, path: str | Path | None = None
                          ) -> LinearIntervalModel:
    """The stored JSBSim model; ``params`` must match its ``dt`` and action set."""
    from safe_explore.envs.f16_model import F16Params

    p = params or F16Params()
    f = Path(path) if path is not None else default_identified_path()
    if not f.is_file():
        raise FileNotFoundError(f"identified F-16 model {f} is missing; regenerate it with "
                                "`python -m safe_explore.envs.f16_identification`")
    rec = json.loads(_read(str(f)))
    if abs(rec["dt"] - p.dt) > 1e-12 or not np.array_equal(np.asarray(rec["actions"]),
                                                            p.actions):
        raise ValueError(f"{f} was identified for dt={rec['dt']} and actions "
                         f"{rec['actions']}; these params differ: regenerate it with "
                         "write_identified_model() for the new settings")
    return LinearIntervalModel(rec["A_lo"], rec["A_hi"], rec["B_lo"], rec["B_hi"], rec["c_lo"],
                               rec["c_hi"], p.actions, p.dt)


def main(argv: list[str] | None = None) -> int:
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
