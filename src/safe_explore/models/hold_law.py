"""A linear hold law: the a-priori feedback of an invariant-set certificate.

``v = −K (x[dims] − E h₀)``: a linear gain ``K`` ``(m, len(dims))`` on the state
components ``dims``, with some of them (the *hold axes*, e.g. an altitude, or the ``x`` and
``z`` positions) taken relative to a hold value ``h₀`` from a declared box (``E`` places
``h₀`` on the hold axes). Two kinds:

- *quantised* (scalar input, the F-16): the executed action is the nearest element of the
  model's scalar action set to ``v``; inside ``|K z| ≤ kappa`` the quantisation error and
  the applied action are bounded (:func:`quantiser_bounds`);
- *continuous* (``quantised=False``, vector input, the planar quadrotor): the certificate's
  model input is ``v`` itself (no quantiser, ``q = 0``), executed as
  ``offset + input_map v`` (e.g. a hover thrust plus collective/differential parts).

A certificate built on the law (:mod:`safe_explore.filters.certified.invariant_set`) keeps
``|K_i z| ≤ kappa_i`` for every input ``i`` everywhere in its set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def quantiser_bounds(values: np.ndarray, kappa: float) -> tuple[float, float]:
    """``(q, u_max)`` of the nearest-value quantiser on ``[−kappa, kappa]``.

    ``values`` ``(m,)`` is the action set; for every ``v`` with ``|v| ≤ kappa``, the nearest
    value ``Q(v)`` satisfies ``|Q(v) − v| ≤ q`` and ``|Q(v)| ≤ u_max`` (exact: the worst
    ``v`` are the interval's ends and the midpoints between neighbouring values).
    """
    a = np.unique(np.asarray(values, dtype=np.float64).reshape(-1))
    if a.size == 0 or not np.isfinite(a).all():
        raise ValueError("the action set must hold finite values")
    if not (np.isfinite(kappa) and kappa >= 0):
        raise ValueError(f"kappa must be a finite number >= 0, got {kappa!r}")
    mids = 0.5 * (a[1:] + a[:-1])
    cand = np.concatenate([[-kappa, kappa], mids[np.abs(mids) <= kappa]])
    dist = np.abs(cand[:, None] - a[None, :])
    q = float(dist.min(axis=1).max())
    # values whose Voronoi cell meets [−kappa, kappa]
    lo_edge = np.concatenate([[-np.inf], mids])
    hi_edge = np.concatenate([mids, [np.inf]])
    reach = (lo_edge <= kappa) & (hi_edge >= -kappa)
    return q, float(np.abs(a[reach]).max())


@dataclass(frozen=True, eq=False)
class HoldLaw:
    """Linear hold law over the state components ``dims`` (module docstring).

    Args:
        gain: ``K``: ``(len(dims),)`` for a scalar input, or ``(m, len(dims))``, in the
            units of the model's input per state unit.
        dims: state components the law reads, in order; the certificate covers them.
        hold_axis: position in ``dims`` of the translation axis (the held component), or a
            tuple of ``p`` distinct positions (a hold *box*).
        hold_range: ``(lo, hi)`` of admissible hold values ``h₀`` (state units), or one
            ``(lo, hi)`` per hold axis.
        safe_lo: ``(len(dims),)`` lower corner of the box of ``x[dims]`` known to hold no
            fatal state, and from which one step of *any* action stays inside the bounding
            model's domain of soundness (e.g. a servo travel less one step of the largest
            rate, or the attitude region of a model linearised about hover); ``-inf``
            where unconstrained; open bounds: the certificate keeps off them.
        safe_hi: the upper corner of that box (``+inf`` where unconstrained).
        kappa: bound on ``|K z|`` (a float, or one per input ``(m,)``) inside which the
            certificate counts on the quantiser's error bound (:func:`quantiser_bounds`),
            or (continuous) on the model's premise on its input.
        quantised: True: the nearest action of a scalar action set (``m = 1``); False:
            the continuous input ``v`` itself.
        offset: (continuous) ``(m_exec,)`` executed input at ``v = 0`` (default 0).
        input_map: (continuous) ``(m_exec, m)`` map from ``v`` to the executed input
            (default the identity).
    """

    gain: np.ndarray
    dims: tuple[int, ...]
    hold_axis: int | tuple[int, ...]
    hold_range: tuple[float, float] | tuple[tuple[float, float], ...]
    safe_lo: np.ndarray
    safe_hi: np.ndarray
    kappa: float | np.ndarray
    quantised: bool = True
    offset: np.ndarray | None = None
    input_map: np.ndarray | None = None

    def __post_init__(self) -> None:
        dims = tuple(int(d) for d in self.dims)
        k = np.asarray(self.gain, dtype=np.float64).copy()
        if k.ndim == 2 and k.shape[0] == 1 and self.quantised:
            k = k.reshape(-1)
        km = k.reshape(1, -1) if k.ndim == 1 else k
        if k.ndim not in (1, 2) or km.shape[1] != len(dims) or km.shape[0] < 1 \
                or not np.isfinite(k).all():
            raise ValueError(f"gain must be finite, (len(dims),) or (m, len(dims)) for dims "
                             f"{dims}, got {self.gain!r}")
        if len(set(dims)) != len(dims) or min(dims, default=0) < 0:
            raise ValueError(f"dims must be distinct non-negative indices, got {dims}")
        raw: Any = self.hold_axis
        multi = not isinstance(raw, (int, np.integer))
        axes = tuple(int(a) for a in (raw if multi else (raw,)))
        if not axes or len(set(axes)) != len(axes) or \
                any(not 0 <= a < len(dims) for a in axes):
            raise ValueError(f"hold_axis must index dims (0..{len(dims) - 1}), distinct, got "
                             f"{self.hold_axis!r}")
        try:
            rng = np.asarray(self.hold_range, dtype=np.float64).reshape(-1, 2)
        except ValueError:
            raise ValueError(f"hold_range must be (lo, hi) per hold axis, got "
                             f"{self.hold_range!r}") from None
        if rng.shape[0] != len(axes) or not np.isfinite(rng).all() \
                or (rng[:, 0] > rng[:, 1]).any():
            raise ValueError(f"hold_range must be finite (lo, hi) with lo <= hi per hold "
                             f"axis {axes}, got {self.hold_range!r}")
        slo = np.asarray(self.safe_lo, dtype=np.float64).reshape(-1).copy()
        shi = np.asarray(self.safe_hi, dtype=np.float64).reshape(-1).copy()
        n = len(dims)
        if slo.shape != (n,) or shi.shape != (n,) or np.isnan(slo).any() \
                or np.isnan(shi).any() or (slo >= shi).any():
            raise ValueError("safe_lo, safe_hi must be (len(dims),) with safe_lo < safe_hi")
        m = km.shape[0]
        kap = np.asarray(self.kappa, dtype=np.float64).reshape(-1)
        if kap.shape not in ((1,), (m,)) or not (np.isfinite(kap).all() and (kap > 0).all()):
            raise ValueError(f"kappa must be positive and finite (one, or one per input of "
                             f"{m}), got {self.kappa!r}")
        if self.quantised and m != 1:
            raise ValueError(f"a quantised hold law needs a scalar input (gain (n,)), got "
                             f"{m} inputs; use quantised=False for a continuous vector law")
        if self.quantised and (self.offset is not None or self.input_map is not None):
            raise ValueError("offset and input_map are for continuous laws (quantised=False)")
        imap = None if self.input_map is None else \
            np.asarray(self.input_map, dtype=np.float64).copy()
        if imap is not None and (imap.ndim != 2 or imap.shape[1] != m
                                 or not np.isfinite(imap).all()):
            raise ValueError(f"input_map must be finite (m_exec, {m}), got {self.input_map!r}")
        m_exec = m if imap is None else imap.shape[0]
        off = None if self.offset is None else \
            np.asarray(self.offset, dtype=np.float64).reshape(-1).copy()
        if off is not None and (off.shape != (m_exec,) or not np.isfinite(off).all()):
            raise ValueError(f"offset must be finite ({m_exec},), got {self.offset!r}")
        for name, arr in (("gain", k), ("safe_lo", slo), ("safe_hi", shi), ("offset", off),
                          ("input_map", imap)):
            if arr is not None:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "quantised", bool(self.quantised))
        if multi:
            object.__setattr__(self, "hold_axis", axes)
            object.__setattr__(self, "hold_range",
                               tuple((float(a), float(b)) for a, b in rng))
        else:
            object.__setattr__(self, "hold_axis", axes[0])
            object.__setattr__(self, "hold_range", (float(rng[0, 0]), float(rng[0, 1])))
        if kap.shape == (1,) and k.ndim == 1:
            object.__setattr__(self, "kappa", float(kap[0]))
        else:
            kv = np.broadcast_to(kap, (m,)).copy()
            kv.setflags(write=False)
            object.__setattr__(self, "kappa", kv)

    # --- shapes -----------------------------------------------------------------------------
    @property
    def gain_matrix(self) -> np.ndarray:
        """``K`` as ``(m, len(dims))``."""
        return self.gain.reshape(1, -1) if self.gain.ndim == 1 else self.gain

    @property
    def kappas(self) -> np.ndarray:
        """``kappa`` per input ``(m,)``."""
        return np.broadcast_to(np.asarray(self.kappa, dtype=np.float64),
                               (self.gain_matrix.shape[0],))

    @property
    def hold_axes(self) -> tuple[int, ...]:
        """The hold axes (positions in ``dims``), ``(p,)``."""
        a = self.hold_axis
        return a if isinstance(a, tuple) else (a,)

    @property
    def hold_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` ``(p,)`` of the admissible hold values."""
        r = np.asarray(self.hold_range, dtype=np.float64).reshape(-1, 2)
        return r[:, 0].copy(), r[:, 1].copy()

    # --- the law ----------------------------------------------------------------------------
    def deviation(self, state: np.ndarray, hold: float | np.ndarray) -> np.ndarray:
        """``z = x[dims] − E hold`` ``(len(dims),)`` for a state ``(n,)`` (``hold``: a float
        for one hold axis, ``(p,)`` for several)."""
        z = np.asarray(state, dtype=np.float64)[list(self.dims)].copy()
        if isinstance(self.hold_axis, tuple):
            z[list(self.hold_axis)] -= np.asarray(hold, dtype=np.float64).reshape(-1)
        else:
            z[self.hold_axis] -= hold
        return z

    def action(self, state: np.ndarray, hold: float, values: np.ndarray) -> int:
        """Index of the action value nearest to ``−K z`` (``values`` ``(n_actions,)``;
        quantised laws)."""
        u = -float(self.gain @ self.deviation(state, hold))
        return int(np.argmin(np.abs(np.asarray(values, dtype=np.float64) - u)))

    def input(self, state: np.ndarray, hold: float | np.ndarray) -> np.ndarray:
        """The executed input ``offset + input_map (−K z)`` ``(m_exec,)`` of a continuous
        law (a quantised law: ``−K z`` itself, before quantisation)."""
        v = -(self.gain_matrix @ self.deviation(state, hold))
        if self.input_map is not None:
            v = self.input_map @ v
        return v if self.offset is None else self.offset + v


def scaled_hold_law(law: HoldLaw, scale: float) -> HoldLaw:
    """``law`` for a model whose input is the law's over ``scale`` (> 0): the normalised
    input ``a = u / scale`` of a continuous task variant
    (:func:`~safe_explore.envs.input_scaling.normalised_input_model`). The gain and
    ``kappa`` are divided by ``scale``; dims, hold axis and range and the safe box (state
    units) are unchanged. The nearest-value quantiser commutes with the scaling
    (``Q(v / scale) = Q(v) / scale`` over the scaled action set), so the law picks the same
    row; the polytope is still synthesised and checked for the scaled model itself."""
    s = float(scale)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"scale must be positive and finite, got {scale!r}")
    if not law.quantised:
        raise ValueError("scaled_hold_law scales a quantised law's action set")
    return HoldLaw(np.asarray(law.gain) / s, law.dims, law.hold_axis, law.hold_range,
                   law.safe_lo, law.safe_hi, law.kappa / s)
