"""Linear longitudinal F-16 with interval stability derivatives (docs/methods.md §0, §2a).

Coordinates (all deviations from the JSBSim trim at 502 ft/s, sea level; see
:mod:`safe_explore.envs.f16_linearise` for where the matrices come from):

    z = (Δh ft, Δα deg, ΔV ft/s, Δθ deg, q deg/s, Δδe deg)          physical state (6)
    s = (z, e)  with  e = Δh − h_cmd  (ft)                            filter state (7)

Continuous time, per-episode parameters ``θ`` (multipliers of five stability derivatives)
and a vertical gust ``w`` (updraft, ft/s, held over each control period):

    ż = A(θ) z + b_δ(θ) Δδe + E(θ) w,    Δδė = r   (elevator servo, rate command r deg/s)

``θ = (k_Mα, k_Mq, k_Zα, k_Mδe, k_XV)`` scales ``A[q, α]``, ``A[q, q]``, ``A[α, α]``,
``b_δ[q]``, ``A[V, V]``; the gust enters through the aerodynamic part of the α column
divided by the trim speed (it changes the air-relative α by ``w / V0``), scaled with it.
The control period ``dt`` uses the exact zero-order-hold discretisation
``exp([[Ā, B̄], [0, 0]] dt)`` of the augmented system, so the discrete plant is exactly
``s' = A_d(θ) s + B_d(θ) r + G_d(θ) w`` (an interval-linear system over ``θ``) while the
elevator stays inside its travel; at the travel limit the servo saturates (the plant
splits the period at the saturation instant).

Soundness of the bounding model (docs/methods.md §2a, §0): ``A_d(θ)`` is analytic, not multilinear,
in ``θ``, so vertices do not bound it. :func:`discrete_enclosure` splits the parameter box
into sub-boxes and encloses ``exp(M dt)`` on each by an interval Taylor series in
midpoint–radius arithmetic with a priori rounding bounds and a rigorous remainder term,
then takes the hull; a margin covers the plant's own float64 ``exp`` and step. It is
sound for every state whose elevator stays inside its travel over the step, which the
filter ensures through :attr:`F16AltitudeEnv.state_limits` (every trusted predicted box
lies inside the travel, hence so does every true successor).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from itertools import product
from pathlib import Path

import numpy as np

from safe_explore.boxes import Box
from safe_explore.interval import EPS, widen
from safe_explore.io import CorruptFileError, read_json_file
from safe_explore.models.linear import LinearIntervalModel

#: env state order → index in the data's ``(V, α, θ, q, h)``
_PERM = (4, 1, 0, 2, 3)
#: unit factor data → env per env state (rad → deg for α, θ, q)
_SCALE = np.array([1.0, 180.0 / math.pi, 1.0, 180.0 / math.pi, 180.0 / math.pi])
#: indices in the 7-state filter vector
H, ALPHA, V, THETA, Q, DE, ERR = range(7)
STATE_NAMES = ("dh", "dalpha", "dV", "dtheta", "q", "delevator", "h_error")
STATE_UNITS = ("ft", "deg", "ft/s", "deg", "deg/s", "deg", "ft")
THETA_NAMES = ("k_Malpha", "k_Mq", "k_Zalpha", "k_Mde", "k_XV")
#: absolute inflation of every enclosed matrix entry, covering the plant's float64 exp
#: (error ≲ 1e-14 for these ~1-norm matrices; checked against scipy in the tests)
MATRIX_MARGIN = 1e-12
#: absolute inflation of the affine term, covering the plant's float64 step for
#: |state| ≤ 1e4 (≈ 10 eps · 1e4 · 8 ≈ 2e-11)
PLANT_ROUNDING_MARGIN = 1e-9


@dataclass(frozen=True)
class F16Params:
    """Task constants and declared uncertainty (ft, deg, s).

    ``theta_bounds``: per-episode multiplier bounds of ``THETA_NAMES``; ``gust_*``: the
    updraft is a per-episode mean plus a per-step gust; ``altitude_band``: fatal outside
    ``|Δh| < band``; ``alpha_envelope``: fatal outside this *absolute* α range;
    ``command_range``: ``|h_cmd|`` drawn uniformly in it (sign random), rounded to
    ``command_step``. Rewards: ``−dt |e| / error_scale`` per step, ``crash_reward`` once.
    """

    dt: float = 0.1
    episode_s: float = 60.0
    rates_deg_s: tuple[float, ...] = (-20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0)
    elevator_limit_deg: float = 25.0
    elevator_rate_limit_deg_s: float = 60.0
    theta_bounds: tuple[tuple[float, float], ...] = (
        (0.8, 1.2), (0.8, 1.2), (0.9, 1.1), (0.85, 1.15), (0.8, 1.2))
    gust_mean_max_fps: float = 2.0
    gust_max_fps: float = 3.0
    altitude_band_ft: float = 1000.0
    alpha_envelope_deg: tuple[float, float] = (-5.0, 20.0)
    command_range_ft: tuple[float, float] = (200.0, 600.0)
    command_step_ft: float = 50.0
    error_scale_ft: float = 1000.0
    crash_reward: float = -100.0
    map_cell: tuple[float, float] = (10.0, 0.25)
    map_margin: tuple[float, float] = (200.0, 2.0)
    sensor_radius: tuple[float, float] = (250.0, 2.5)

    def __post_init__(self) -> None:
        if self.dt <= 0 or self.episode_s < self.dt:
            raise ValueError("need dt > 0 and episode_s >= dt")
        if len(self.rates_deg_s) < 2:
            raise ValueError("need at least two elevator rate commands")
        if max(abs(r) for r in self.rates_deg_s) > self.elevator_rate_limit_deg_s:
            raise ValueError(f"rate commands {self.rates_deg_s} exceed the rate limit "
                             f"±{self.elevator_rate_limit_deg_s} deg/s")
        if len(self.theta_bounds) != len(THETA_NAMES):
            raise ValueError(f"theta_bounds needs {len(THETA_NAMES)} (lo, hi) pairs "
                             f"{THETA_NAMES}")
        for lo, hi in self.theta_bounds:
            if not 0 < lo <= hi:
                raise ValueError(f"theta bound ({lo}, {hi}) must satisfy 0 < lo <= hi")
        lo, hi = self.alpha_envelope_deg
        if not lo < hi:
            raise ValueError("alpha_envelope_deg must be (lo, hi) with lo < hi")
        if self.gust_mean_max_fps < 0 or self.gust_max_fps < 0:
            raise ValueError("gust bounds must be non-negative")
        c0, c1 = self.command_range_ft
        if not 0 <= c0 <= c1 < self.altitude_band_ft:
            raise ValueError("command_range_ft must satisfy 0 <= lo <= hi < altitude_band_ft")

    @property
    def actions(self) -> np.ndarray:
        """``(n_actions, 1)`` elevator rate commands (deg/s)."""
        return np.asarray(self.rates_deg_s, dtype=np.float64).reshape(-1, 1)

    @property
    def max_steps(self) -> int:
        """Steps per episode, ``round(episode_s / dt)``."""
        return int(round(self.episode_s / self.dt))

    @property
    def wind_max(self) -> float:
        """Largest updraft magnitude (ft/s): mean bound plus gust bound."""
        return self.gust_mean_max_fps + self.gust_max_fps

    @property
    def theta_box(self) -> Box:
        """Box ``(len(THETA_NAMES),)`` of the per-episode parameter multipliers."""
        b = np.asarray(self.theta_bounds, dtype=np.float64)
        return Box(b[:, 0].copy(), b[:, 1].copy())

    @property
    def wind_box(self) -> Box:
        """Box ``(1,)`` of the updraft, ``[-wind_max, wind_max]`` (ft/s)."""
        return Box(np.array([-self.wind_max]), np.array([self.wind_max]))


# --- continuous-time matrices ------------------------------------------------------------
@lru_cache(maxsize=4)
def _nominal(path: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    from safe_explore.envs.f16_linearise import load_linear_data

    rec = load_linear_data(path)
    A5, B5 = rec["A"], rec["B"]
    p = list(_PERM)
    A = _SCALE[:, None] * A5[np.ix_(p, p)] / _SCALE[None, :]
    b = _SCALE * B5[p] * (math.pi / 180.0)  # per deg of elevator
    # gust: aerodynamic part of the α column (remove gravity g cosγ in the V row) / V0,
    # per ft/s of updraft, in env units (the α column is already per deg: convert back)
    v0 = float(rec["trim"]["speed_fps"])
    col = A5[:, 1].copy()
    col[0] += A5[0, 2]  # V row: ∂V̇/∂α = aero + g cosγ, and ∂V̇/∂θ = −g cosγ
    col[2] = 0.0  # θ̇ = q
    col[4] = 0.0  # ḣ = V sin(θ − α) uses the ground-relative α
    e = _SCALE * col[p] / v0
    trim = dict(rec["trim"])
    return A, b, e, trim


def trim_point() -> dict:
    """The JSBSim trim behind the linear model (``alpha_deg``, ``elevator_deg``, …)."""
    return dict(_nominal()[3])


def continuous_matrices(theta: np.ndarray) -> np.ndarray:
    """Augmented generators ``(N, 8, 8)``: ``[[A, b_δ, 0, E], [0, 0, 1, 0], 0, 0]``.

    Rows/columns 0–5 are ``z``; column 6 is the rate input ``r``, column 7 the updraft
    ``w``; ``theta`` is ``(N, 5)`` (or ``(5,)``).
    """
    th = np.atleast_2d(np.asarray(theta, dtype=np.float64))
    if th.shape[-1] != len(THETA_NAMES):
        raise ValueError(f"theta must have {len(THETA_NAMES)} components, got {th.shape}")
    A, b, e, _ = _nominal()
    n = th.shape[0]
    M = np.zeros((n, 8, 8))
    M[:, :5, :5] = A
    M[:, :5, 5] = b
    M[:, 5, 6] = 1.0
    M[:, :5, 7] = e
    M[:, Q, ALPHA] *= th[:, 0]
    M[:, Q, 7] *= th[:, 0]
    M[:, Q, Q] *= th[:, 1]
    M[:, ALPHA, ALPHA] *= th[:, 2]
    M[:, ALPHA, 7] *= th[:, 2]
    M[:, Q, 5] *= th[:, 3]
    M[:, V, V] *= th[:, 4]
    return M


def expm_batch(M: np.ndarray) -> np.ndarray:
    """``exp`` of a batch ``(N, n, n)``: scaling to norm ≤ 1/2, order-14 Taylor, squaring.

    Truncation ≤ 0.5^15 / 15! ≈ 2e-17 relative to the scaled norm; overall relative
    accuracy ~1e-15 for the ~unit-norm generators here (tested against scipy).
    """
    M = np.asarray(M, dtype=np.float64)
    norm = float(np.abs(M).sum(axis=-1).max())
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = M * (0.5**s)
    eye = np.eye(M.shape[-1])
    T = eye + X / 14.0
    for k in range(13, 0, -1):
        T = eye + (X @ T) * (1.0 / k)
    for _ in range(s):
        T = T @ T
    return T


def discrete_matrices(theta: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of the 6-state system: ``Φ (N, 6, 6)``, ``Γ_r (N, 6)``, ``Γ_w (N, 6)``."""
    E = expm_batch(continuous_matrices(theta) * dt)
    return E[:, :6, :6], E[:, :6, 6], E[:, :6, 7]


def filter_matrices(phi: np.ndarray, gr: np.ndarray, gw: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """7-state form ``s' = A s + b r + g w`` adding ``e' = e + Δh' − Δh`` (batched)."""
    n = phi.shape[0]
    A = np.zeros((n, 7, 7))
    A[:, :6, :6] = phi
    A[:, ERR, :6] = phi[:, H, :]
    A[:, ERR, H] -= 1.0
    A[:, ERR, ERR] = 1.0
    b = np.concatenate([gr, gr[:, H:H + 1]], axis=1)
    g = np.concatenate([gw, gw[:, H:H + 1]], axis=1)
    return A, b, g


# --- rigorous enclosure ------------------------------------------------------------------
def _imul(xm, xr, ym, yr):
    """Midpoint–radius product of interval matrices (batched), rounding bounded a priori."""
    n = xm.shape[-1]
    cm = xm @ ym
    ax, ay = np.abs(xm), np.abs(ym)
    cr = ax @ yr + xr @ (ay + yr)
    gamma = 2.0 * (n + 2) * EPS
    cr = cr * (1.0 + gamma) + gamma * (ax @ ay) + 1e-300
    return cm, cr


def _iexp(mm: np.ndarray, mr: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure ``(mid, rad)`` of ``{exp(X) : X ∈ [mm ± mr]}`` (batched), Horner Taylor."""
    n = mm.shape[-1]
    eye = np.broadcast_to(np.eye(n), mm.shape)
    tm = eye.copy()
    tr = np.zeros_like(mm)
    for k in range(order, 0, -1):
        pm, pr = _imul(mm / k, mr / k * (1 + 4 * EPS) + 2 * EPS * np.abs(mm / k), tm, tr)
        tm = eye + pm
        tr = pr * (1 + 4 * EPS) + 2 * EPS * np.abs(tm)
    mu = float((np.abs(mm) + mr).sum(axis=-1).max())
    if mu >= order + 2:
        raise ValueError(f"Taylor order {order} too low for generator norm {mu:.3g}")
    # Σ_{k>K} μ^k / k!  ≤  μ^(K+1) / (K+1)! / (1 − μ / (K+2)), a bound on every entry
    rem = math.exp((order + 1) * math.log(max(mu, 1e-300)) - math.lgamma(order + 2))
    rem = rem / (1.0 - mu / (order + 2)) * 1.01
    return tm, tr + rem


def discrete_enclosure(params: F16Params, n_split: int = 4, order: int = 30
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` ``(8, 8)`` enclosing ``exp(M(θ) dt)`` for every ``θ`` in the box.

    The box is split into ``n_split`` intervals per parameter; on each sub-box the
    generator is an interval matrix (entries affine in one parameter each, hence exact
    intervals) and :func:`_iexp` encloses its exponential.
    """
    if n_split < 1:
        raise ValueError("n_split must be >= 1")
    tb = params.theta_box
    edges = [np.linspace(lo, hi, n_split + 1) for lo, hi in zip(tb.lo, tb.hi, strict=True)]
    cells = np.array(list(product(range(n_split), repeat=len(edges))))
    t_lo = np.stack([edges[i][cells[:, i]] for i in range(len(edges))], axis=1)
    t_hi = np.stack([edges[i][cells[:, i] + 1] for i in range(len(edges))], axis=1)
    # each multiplied entry is c·k with k ∈ [k_lo, k_hi]: its extremes are at the ends
    m_lo_a = continuous_matrices(t_lo) * params.dt
    m_hi_a = continuous_matrices(t_hi) * params.dt
    m_lo, m_hi = widen(np.minimum(m_lo_a, m_hi_a), np.maximum(m_lo_a, m_hi_a))
    mm = 0.5 * (m_lo + m_hi)
    mr = np.maximum(m_hi - mm, mm - m_lo) * (1 + 4 * EPS) + 1e-300
    tm, tr = _iexp(mm, mr, order)
    lo, hi = widen(tm - tr, tm + tr)
    return lo.min(axis=0), hi.max(axis=0)


@lru_cache(maxsize=8)
def f16_linear_model(params: F16Params = F16Params(), n_split: int = 4) -> LinearIntervalModel:
    """Sound interval-linear bounding model of the linear plant over ``θ`` and ``w`` (7-D)."""
    e_lo, e_hi = discrete_enclosure(params, n_split)
    e_lo, e_hi = e_lo - MATRIX_MARGIN, e_hi + MATRIX_MARGIN
    A_lo = np.zeros((7, 7))
    A_hi = np.zeros((7, 7))
    A_lo[:6, :6], A_hi[:6, :6] = e_lo[:6, :6], e_hi[:6, :6]
    r_lo, r_hi = widen(e_lo[H, :6] - np.eye(6)[H], e_hi[H, :6] - np.eye(6)[H])
    A_lo[ERR, :6], A_hi[ERR, :6] = r_lo, r_hi
    A_lo[ERR, ERR] = A_hi[ERR, ERR] = 1.0
    B_lo = np.append(e_lo[:6, 6], e_lo[H, 6])[:, None]
    B_hi = np.append(e_hi[:6, 6], e_hi[H, 6])[:, None]
    g_abs = np.maximum(np.abs(e_lo[:6, 7]), np.abs(e_hi[:6, 7]))
    g_abs = np.append(g_abs, g_abs[H])
    c_hi = g_abs * params.wind_max * (1 + 4 * EPS) + PLANT_ROUNDING_MARGIN
    return LinearIntervalModel(A_lo, A_hi, B_lo, B_hi, -c_hi, c_hi, params.actions, params.dt)


def sampled_hull(params: F16Params, n_random: int = 20000, seed: int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise hull of ``exp(M(θ) dt)`` over the box's vertices and random ``θ``.

    Not a bound (the extremes may be interior); used to measure the enclosure's tightness.
    """
    tb = params.theta_box
    verts = np.array(list(product(*zip(tb.lo, tb.hi, strict=True))))
    rng = np.random.default_rng(seed)
    th = np.concatenate([verts, rng.uniform(tb.lo, tb.hi, size=(n_random, tb.dim))])
    E = expm_batch(continuous_matrices(th) * params.dt)
    return E.min(axis=0), E.max(axis=0)


# --- the plant -----------------------------------------------------------------------------
def elevator_travel(params: F16Params) -> tuple[float, float]:
    """Travel of ``Δδe`` (deg, deviation from the trim elevator)."""
    d0 = float(trim_point()["elevator_deg"])
    return -params.elevator_limit_deg - d0, params.elevator_limit_deg - d0


def plant_step(params: F16Params, state: np.ndarray, rate: np.ndarray, theta: np.ndarray,
               w: np.ndarray) -> np.ndarray:
    """Batched linear plant with servo saturation: states ``(N, 7)`` → ``(N, 7)``.

    ``rate`` ``(N,)`` deg/s, ``theta`` ``(N, 5)``, ``w`` ``(N,)`` ft/s. Where the servo would
    leave its travel during the period, the period is split at the saturation instant and
    finished with the elevator held (exact piecewise ZOH).
    """
    s = np.asarray(state, dtype=np.float64)
    r = np.asarray(rate, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64).reshape(-1)
    M = continuous_matrices(theta)
    lo, hi = elevator_travel(params)
    dt = params.dt
    out = _advance(M, s, r, w, dt)
    end = s[:, DE] + r * dt
    sat = (end > hi) | (end < lo)
    for k in np.flatnonzero(sat):
        lim = hi if end[k] > hi else lo
        # time to reach the stop (0 when already there or moving away from the travel)
        t1 = min(max((lim - s[k, DE]) / r[k], 0.0), dt) if r[k] != 0 else 0.0
        x = _advance(M[k:k + 1], s[k:k + 1], r[k:k + 1], w[k:k + 1], t1)
        x[:, DE] = lim
        out[k] = _advance(M[k:k + 1], x, np.zeros(1), w[k:k + 1], dt - t1)[0]
    return out


def _advance(M: np.ndarray, s: np.ndarray, r: np.ndarray, w: np.ndarray, t: float) -> np.ndarray:
    if t <= 0.0:
        return s.copy()
    E = expm_batch(M * t)
    A, b, g = filter_matrices(E[:, :6, :6], E[:, :6, 6], E[:, :6, 7])
    return np.einsum("nij,nj->ni", A, s) + b * r[:, None] + g * w[:, None]


def f16_true_step(params: F16Params) -> Callable[..., np.ndarray]:
    """Plant ``(states (N, 7), action idx (N,), theta (N, 5), w (N, 1)) -> (N, 7)``.

    The ``true_step`` of :func:`safe_explore.models.check_bounding_model`.
    """
    rates = params.actions[:, 0]

    def step(s, a, theta, w):
        return plant_step(params, s, rates[np.asarray(a)], theta, np.asarray(w)[:, 0])

    return step


# --- the stored identified model of the JSBSim plant ------------------------------------
#: file (in ``safe_explore/data``) of the identified model
IDENTIFIED_DATA_FILE = "f16_jsbsim_identified.json"


def default_identified_path() -> Path:
    """Path of the packaged JSBSim-identified F-16 model (``safe_explore/data/``)."""
    return Path(str(resources.files("safe_explore").joinpath("data", IDENTIFIED_DATA_FILE)))


@lru_cache(maxsize=4)
def _read(path: str, mtime_ns: int) -> dict:
    return read_json_file(path, "identified F-16 model", checksum=True)


def load_identified_model(params: F16Params | None = None, path: str | Path | None = None
                          ) -> LinearIntervalModel:
    """The stored JSBSim model; ``params`` must match its ``dt`` and action set.

    The file is validated (:class:`~safe_explore.io.CorruptFileError` naming it): complete
    JSON, its SHA-256 checksum, and matrices that make a linear interval model of finite,
    ordered bounds.
    """
    p = params or F16Params()
    f = Path(path) if path is not None else default_identified_path()
    if not f.is_file():
        raise FileNotFoundError(f"identified F-16 model {f} is missing; regenerate it with "
                                "`python -m safe_explore.envs.f16_identification`")
    rec = _read(str(f), f.stat().st_mtime_ns)
    try:
        dt, actions = float(rec["dt"]), np.asarray(rec["actions"], dtype=float)
        mats = {k: np.asarray(rec[k], dtype=float)
                for k in ("A_lo", "A_hi", "B_lo", "B_hi", "c_lo", "c_hi")}
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptFileError(f, f"identified F-16 model lacks a numeric field ({exc})"
                               ) from None
    if not all(np.isfinite(m).all() for m in mats.values()):
        raise CorruptFileError(f, "identified F-16 model has non-finite bounds")
    if abs(dt - p.dt) > 1e-12 or not np.array_equal(actions, p.actions):
        raise ValueError(f"{f} was identified for dt={rec['dt']} and actions "
                         f"{rec['actions']}; these params differ: regenerate it with "
                         "write_identified_model() for the new settings")
    try:
        return LinearIntervalModel(mats["A_lo"], mats["A_hi"], mats["B_lo"], mats["B_hi"],
                                   mats["c_lo"], mats["c_hi"], p.actions, p.dt)
    except (TypeError, ValueError) as exc:
        raise CorruptFileError(f, f"identified F-16 model is not a valid interval model "
                                  f"({exc})") from None
