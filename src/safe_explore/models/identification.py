"""Set-membership identification of interval-linear models from observed transitions.

Identify ``[A], [B], [c]`` from observed transitions: the smallest bounds consistent with
all data plus a stated margin. :func:`identify_interval_model`, per state component ``i``:
a linear programme (HiGHS) finds midpoint–radius rows ``[a_i] = a_m ± a_r``, ``[b_i]``,
``[c_i]`` of least mean predicted width over the data such that every observed successor
lies in its predicted interval (the smallest consistent bounds, width measured on the
data); the residuals actually computed in float64 then fix ``[c_i]`` so that containment
holds whatever the LP's tolerance; every radius is finally multiplied by ``1 + margin``
(the stated margin) and a rounding floor is added. ``method="chebyshev"`` is the
point-matrix special case (minimax fit, ``[c_i]`` = residual hull). Known structure (zero
entries, exactly known rows) can be imposed. SciPy is imported only when a fit runs.

The entry point for users is :func:`identify_and_validate`: it fits, then checks the model
on transitions the fit never saw (a held-out share, or episodes you give, best at the
extremes of the parameters and the disturbance) and reports the escapes in its
:class:`IdentificationResult` (and in the model file it writes); held-out escapes are an
:class:`IdentificationWarning`, or an :class:`IdentificationError` with ``strict=True``.
A fit contains its own data by construction, so only held-out data says whether it is
enough (docs/own_system.md measures it on a 4-D point mass).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safe_explore.interval import EPS, widen
from safe_explore.io import atomic_write_json, read_json_file, with_checksum
from safe_explore.models.base import BoundingModel
from safe_explore.models.linear import LinearIntervalModel

logger = logging.getLogger(__name__)

Transitions = tuple[np.ndarray, np.ndarray, np.ndarray]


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


def _as_input_transitions(transitions: Transitions, actions: np.ndarray) -> Transitions:
    """``(states (N, n), inputs (N, m), next states (N, n))`` float64 from transitions whose
    middle array is action indices ``(N,)`` into ``actions`` or input vectors ``(N, m)``."""
    try:
        s, a, s1 = transitions
    except (TypeError, ValueError) as exc:
        raise ValueError("transitions must be (states (N, n), action indices (N,) or inputs "
                         "(N, m), next states (N, n))") from exc
    a = np.asarray(a)
    if a.ndim != 2:
        s, idx, s1 = _as_transitions((s, a, s1), actions.shape[0])
        return s, actions[idx], s1
    s = np.asarray(s, dtype=np.float64)
    s1 = np.asarray(s1, dtype=np.float64)
    m = actions.shape[1]
    if s.ndim != 2 or s1.shape != s.shape or a.shape != (s.shape[0], m):
        raise ValueError(f"transition arrays have inconsistent shapes {s.shape}, {a.shape}, "
                         f"{s1.shape} (inputs must be (N, {m}), like the action table's rows)")
    if s.shape[0] == 0:
        raise ValueError("need at least one transition")
    u = a.astype(np.float64)
    if not (np.isfinite(s).all() and np.isfinite(s1).all() and np.isfinite(u).all()):
        raise ValueError("transitions contain non-finite states or inputs")
    return s, u, s1


def _as_either(transitions: Transitions, actions: np.ndarray) -> Transitions:
    """Validated transitions keeping their middle array's form: action indices ``(N,)``
    int64, or input vectors ``(N, m)`` float64."""
    s, u, s1 = _as_input_transitions(transitions, actions)
    a = np.asarray(transitions[1])
    return (s, u, s1) if a.ndim == 2 else (s, a.astype(np.int64), s1)


def _lp(c: np.ndarray, A_ub: np.ndarray, b_ub: np.ndarray, bounds: list) -> np.ndarray:
    from scipy.optimize import linprog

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
    # HiGHS meets ``β_r, c_r ≥ 0`` only to its tolerance (radii of about -1e-12 on
    # near-exact data): clip, so the radii are radii; containment is re-established by the
    # caller from the residuals, not taken from the LP
    br = np.maximum(x[q:2 * q], 0.0)
    return x[:q] / scale * ys, br / scale * ys, float(x[2 * q] * ys), \
        float(max(x[2 * q + 1], 0.0) * ys)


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
        transitions: ``(states (N, n), action indices (N,), next states (N, n))``, or with
            the input vectors ``(N, m)`` in the middle (continuous inputs).
        actions: ``(n_actions, m)`` action vectors ``u(a)`` (the model's action table).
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
    s, u, s1 = _as_input_transitions(transitions, actions)
    A_lo, A_hi, B_lo, B_hi, c_lo, c_hi = fit_interval_linear(
        s, u, s1, margin, method=method, abs_margin=abs_margin, regressors=regressors,
        known=known)
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi, actions, dt)


def fit_interval_linear(
    s: np.ndarray,
    u: np.ndarray,
    s1: np.ndarray,
    margin: float | np.ndarray = 0.1,
    *,
    method: Literal["interval", "chebyshev"] = "interval",
    abs_margin: float | np.ndarray = 0.0,
    regressors: np.ndarray | None = None,
    known: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A_lo, A_hi, B_lo, B_hi, c_lo, c_hi)`` of :func:`identify_interval_model` from
    validated float64 arrays: states ``s`` ``(N, n)``, inputs ``u`` ``(N, m)``, successors
    ``s1`` ``(N, n)`` (the per-cell fit of :mod:`safe_explore.models.piecewise` too).
    Every ``s1[k]`` lies in ``[A] s[k] + [B] u[k] + [c]`` as float64 computes it."""
    n, m = s.shape[1], u.shape[1]
    margin = np.broadcast_to(np.asarray(margin, dtype=np.float64), (n,))
    abs_margin = np.broadcast_to(np.asarray(abs_margin, dtype=np.float64), (n,))
    if (margin < 0).any() or (abs_margin < 0).any() or not np.isfinite(margin).all():
        raise ValueError("margins must be finite and non-negative")
    mask = np.ones((n, n), bool) if regressors is None else np.asarray(regressors, bool)
    if mask.shape != (n, n):
        raise ValueError(f"regressors must have shape ({n}, {n}), got {mask.shape}")
    known = dict(known or {})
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
    return A_lo, A_hi, B_lo, B_hi, c_lo, c_hi


def containment_excess(model: BoundingModel, states: np.ndarray, action_idx: np.ndarray,
                       next_states: np.ndarray) -> np.ndarray:
    """``(N, n)`` distance of each observed successor outside its predicted box (0 inside);
    ``action_idx``: action indices ``(N,)``, or input vectors ``(N, m)`` (point inputs)."""
    s = np.atleast_2d(np.asarray(states, dtype=np.float64))
    s1 = np.atleast_2d(np.asarray(next_states, dtype=np.float64))
    a = np.asarray(action_idx)
    if a.ndim == 2:
        u = a.astype(np.float64)
        lo, hi = model.step_inputs(s, s, u, u)
    else:
        lo, hi = model.step_arrays(s, s, np.atleast_1d(a.astype(np.int64)))
    return np.maximum(np.maximum(lo - s1, s1 - hi), 0.0)


class IdentificationWarning(UserWarning):
    """Held-out transitions escape an identified model: it is not (yet) a sound model of
    the plant. Fit on more transitions covering the declared ranges, or a larger margin."""


class IdentificationError(ValueError):
    """Raised by :func:`identify_and_validate` with ``strict=True`` on held-out escapes."""


@dataclass(frozen=True)
class IdentificationResult:
    """An identified model and its validation on transitions the fit did not use.

    ``n_fit`` transitions were fitted; of ``n_validation`` held-out ones, ``n_escapes`` had
    a successor outside the predicted box, by at most ``max_excess`` ``(n,)`` per state
    component (state units; 0 where none escaped). ``validation``: ``"held-out share"``
    (a random share of the given data) or ``"given"`` (the ``validation`` argument).
    """

    model: LinearIntervalModel
    margin: tuple[float, ...]
    abs_margin: tuple[float, ...]
    n_fit: int
    n_validation: int
    n_escapes: int
    max_excess: np.ndarray
    validation: str

    @property
    def sound_on_validation(self) -> bool:
        """Whether no held-out transition escaped (necessary, not sufficient, for a sound
        model: run :func:`~safe_explore.models.check.check_bounding_model` too)."""
        return self.n_escapes == 0

    def summary(self) -> dict[str, Any]:
        """The validation figures, JSON-ready."""
        return {"n_fit": self.n_fit, "n_validation": self.n_validation,
                "n_escapes": self.n_escapes,
                "escape_rate": self.n_escapes / max(self.n_validation, 1),
                "max_excess": self.max_excess.tolist(), "margin": list(self.margin),
                "abs_margin": list(self.abs_margin), "validation": self.validation}

    def record(self) -> dict[str, Any]:
        """The model and its validation, JSON-ready (what :meth:`save` writes)."""
        m = self.model
        return {"kind": "identified LinearIntervalModel", "dt": m.dt,
                "actions": m.actions.tolist(), "A_lo": m.A_lo.tolist(),
                "A_hi": m.A_hi.tolist(), "B_lo": m.B_lo.tolist(), "B_hi": m.B_hi.tolist(),
                "c_lo": m.c_lo.tolist(), "c_hi": m.c_hi.tolist(),
                "validation": self.summary()}

    def save(self, path: str | Path) -> Path:
        """Write :meth:`record` (with a checksum) atomically to ``path``; returns it."""
        return atomic_write_json(Path(path), with_checksum(self.record()))


def read_identified_model(path: str | Path) -> tuple[LinearIntervalModel, dict[str, Any]]:
    """The model in a file written by :meth:`IdentificationResult.save` and its validation
    record (checksum verified)."""
    rec = read_json_file(path, "identified model", checksum=True)
    try:
        model = LinearIntervalModel(rec["A_lo"], rec["A_hi"], rec["B_lo"], rec["B_hi"],
                                    rec["c_lo"], rec["c_hi"], rec["actions"], rec["dt"])
        return model, dict(rec["validation"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not an identified-model file ({exc})") from exc


def split_for_validation(transitions: Transitions, actions: np.ndarray,
                         validation: Transitions | None, holdout: float, seed: int
                         ) -> tuple[Transitions, Transitions, str]:
    """``(fit, validation, source)``: the given ``validation`` transitions (checked to have
    the states' components; source ``"given"``), or else a random share ``holdout`` of
    ``transitions`` (validated arrays, split by ``seed``; source ``"held-out share"``)."""
    s, a, s1 = transitions
    if validation is not None:
        val = _as_either(validation, actions)
        if val[0].shape[1] != s.shape[1]:
            raise ValueError(f"validation states have {val[0].shape[1]} components, "
                             f"transitions {s.shape[1]}")
        return (s, a, s1), val, "given"
    if not 0.0 < float(holdout) < 1.0:
        raise ValueError(f"holdout must be in (0, 1), got {holdout!r}")
    n_val = int(round(float(holdout) * len(s)))
    if n_val < 1 or n_val >= len(s):
        raise ValueError(f"{len(s)} transitions are too few to hold out a share of "
                         f"{holdout}; give more, or validation=")
    perm = np.random.default_rng(seed).permutation(len(s))
    vi, fi = perm[:n_val], perm[n_val:]
    return (s[fi], a[fi], s1[fi]), (s[vi], a[vi], s1[vi]), "held-out share"


def identify_and_validate(
    transitions: Transitions,
    actions: np.ndarray,
    margin: float | np.ndarray = 0.1,
    *,
    validation: Transitions | None = None,
    holdout: float = 0.25,
    seed: int = 0,
    strict: bool = False,
    path: str | Path | None = None,
    **fit_options: Any,
) -> IdentificationResult:
    """Identify a model (:func:`identify_interval_model`) and validate it on held-out data.

    Args:
        transitions: ``(states (N, n), action indices (N,), next states (N, n))``, or with
            input vectors ``(N, m)`` in the middle.
        actions: ``(n_actions, m)`` action vectors ``u(a)``.
        margin: relative inflation of the radii (see :func:`identify_interval_model`).
        validation: held-out transitions (same format), e.g. episodes at the extremes of
            the parameters and the disturbance; then every ``transitions`` is fitted.
            None: a random share ``holdout`` of ``transitions`` is held out instead.
        holdout: share in ``(0, 1)`` held out when ``validation`` is None.
        seed: seed of that random split.
        strict: on held-out escapes raise :class:`IdentificationError` instead of warning.
        path: where to write the model and its validation (:meth:`IdentificationResult.
            save`), or None; with ``strict`` a refused model is not written.
        **fit_options: ``dt``, ``method``, ``abs_margin``, ``regressors``, ``known``.

    Returns:
        :class:`IdentificationResult`. Held-out escapes warn
        (:class:`IdentificationWarning`, naming the count and what to do). How much data
        is enough depends on the plant and the margin: on the 4-D point mass of
        docs/own_system.md (4,000 held-out transitions at the extremes of its friction and
        disturbance, 3 data seeds) margin 0.1 left 661–2,273 escapes after 600 or 2,000
        random transitions and 4–10 after 8,000; margin 0.25 left 0 after 8,000.
    """
    acts = np.asarray(actions, dtype=np.float64)
    if acts.ndim != 2:
        raise ValueError(f"actions must have shape (n_actions, m), got {acts.shape}")
    s, a, s1 = _as_either(transitions, acts)
    fit, val, source = split_for_validation((s, a, s1), acts, validation, holdout, seed)
    model = identify_interval_model(fit, acts, margin, **fit_options)
    exc = containment_excess(model, *val)
    n_esc = int((exc.max(axis=1) > 0).sum())
    n = s.shape[1]
    res = IdentificationResult(
        model=model,
        margin=tuple(float(x) for x in np.broadcast_to(np.asarray(margin, float), (n,))),
        abs_margin=tuple(float(x) for x in np.broadcast_to(
            np.asarray(fit_options.get("abs_margin", 0.0), float), (n,))),
        n_fit=len(fit[0]), n_validation=len(val[0]), n_escapes=n_esc,
        max_excess=exc.max(axis=0), validation=source)
    if n_esc:
        worst = int(np.argmax(res.max_excess))
        msg = (f"{n_esc} of {res.n_validation} held-out transitions escape the model "
               f"identified from {res.n_fit} transitions with margin {margin} (largest "
               f"excess {res.max_excess[worst]:.3g} in state component {worst}): it is not a "
               f"sound model of this plant yet. Fit on more transitions covering the whole "
               f"declared range (the extremes of every parameter and of the disturbance), "
               f"or raise margin / abs_margin, and validate again")
        if strict:
            raise IdentificationError(msg)
        warnings.warn(IdentificationWarning(msg), stacklevel=2)
    logger.info("identified from %d transitions; %d of %d held-out escape", res.n_fit, n_esc,
                res.n_validation)
    if path is not None:
        res.save(path)
    return res
