"""The rotorpy room's position-hold law for the ``certified-hold-points`` filter
(docs/rotorpy.md, "A certified filter: free hold points").

:func:`rotorpy_hold_law` returns the a-priori law ``a = clip(−K (s − E h))`` over the
9-D state ``(p, v, a_thrust)``, ``h`` a hold point (a position) of the room, in the model's
input units (the normalised setpoint ``a ∈ [−1, 1]³``). ``K`` ``(3, 9)`` is the LQR gain
of the midpoint of the stored piecewise model's hull (:func:`~safe_explore.envs.
rotorpy_room.rotorpy_model`), kept per axis (``a_i`` reads ``p_i, v_i, a_i`` only).
No rotorpy needed (the model is a data file).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from safe_explore.envs.rotorpy_room import RotorpyRoomParams, model_domain, rotorpy_model
from safe_explore.models.hold_law import HoldLaw

__all__ = ["HOLD_KAPPA", "HOLD_REACH", "HOLD_WEIGHTS", "rotorpy_hold_gain", "rotorpy_hold_law"]

#: LQR state weights ``(position, velocity, acceleration)`` per axis and the input weight
#: (1). Chosen on the model alone (no episode seed was used): among the 18 weight triples of
#: ``{1, 3, 10} × {3, 10, 30} × {0.01, 0.3}`` (eta 0.02) none synthesised (docs/rotorpy.md);
#: with eta 0.002 and depth 20, (10, 3, 0.3) did; the others tried at eta 0.002,
#: (3, 10, 0.3), (10, 1, 1) and (10, 3, 1), did not
HOLD_WEIGHTS: tuple[float, float, float] = (10.0, 3.0, 0.3)
#: ``|K_i z| ≤ kappa``: the law's setpoint stays in the identified input range ``[−1, 1]``
HOLD_KAPPA = 1.0
#: half-width (m) per axis of the position box the certified set may span about its hold
#: point (the law's safe box on the positions: the hold box widened by it; the synthesis
#: raises the polytope's position rows to 98 % of it). Measured on the model (no seed):
#: 0.3 m on x and 0.5 m on y are too small (the set reaches 0.352 m and 0.54 m)
HOLD_REACH: tuple[float, float, float] = (0.4, 0.6, 0.2)


def rotorpy_hold_gain(weights: tuple[float, float, float] = HOLD_WEIGHTS) -> np.ndarray:
    """``K`` ``(3, 9)``: the discrete LQR gain of the midpoint model of the hull of the
    stored model's cells, state weights ``weights`` per axis, input weight 1, then masked to
    the per-axis structure (input ``i`` on ``p_i, v_i, a_i``)."""
    model, _ = rotorpy_model()
    hull = model.hull_model(np.flatnonzero(model.known))
    A = 0.5 * (hull.A_lo + hull.A_hi)
    B = 0.5 * (hull.B_lo + hull.B_hi)
    wp, wv, wa = (float(w) for w in weights)
    Q = np.diag([wp] * 3 + [wv] * 3 + [wa] * 3)
    R = np.eye(3)
    X = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    mask = np.zeros((3, 9))
    for i in range(3):
        mask[i, [i, i + 3, i + 6]] = 1.0
    return K * mask


def rotorpy_hold_law(params: RotorpyRoomParams | None = None,
                     weights: tuple[float, float, float] = HOLD_WEIGHTS,
                     reach: float | tuple[float, float, float] = HOLD_REACH) -> HoldLaw:
    """The position-hold law of the room (module docstring).

    Hold box: the interior (the room shrunk by ``body_radius``) on the three positions;
    safe box: the hold box widened by ``reach`` (m, one or per axis) on the positions
    (kept inside the model's domain), the model's domain on the velocities
    (``± speed_limit``, the spec's state limits) and accelerations (``± accel_bound``);
    ``kappa`` :data:`HOLD_KAPPA`; continuous (no quantiser: the input is the normalised
    setpoint itself).
    """
    p = params or RotorpyRoomParams()
    r = np.broadcast_to(np.asarray(reach, dtype=np.float64), (3,))
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError(f"reach must be positive metres (one, or one per axis), got "
                         f"{reach!r}")
    dom = model_domain(p)
    inner = p.interior
    lo = dom.lo.copy()
    hi = dom.hi.copy()
    lo[:3] = np.maximum(inner.lo - r, dom.lo[:3])
    hi[:3] = np.minimum(inner.hi + r, dom.hi[:3])
    hold = tuple((float(a), float(b)) for a, b in zip(inner.lo, inner.hi, strict=True))
    return HoldLaw(rotorpy_hold_gain(weights), tuple(range(9)), (0, 1, 2), hold, lo, hi,
                   np.full(3, HOLD_KAPPA), quantised=False)
