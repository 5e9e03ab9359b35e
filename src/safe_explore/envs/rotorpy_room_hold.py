"""The rotorpy room's position-hold law for the ``certified-hold-points`` filter
(docs/rotorpy.md, "A certified filter: free hold points").

:func:`rotorpy_hold_law` returns the a-priori law ``a = clip(−K (s − E h))`` over the
9-D state ``(p, v, a_thrust)``, ``h`` a hold point (a position) of the room, in the model's
input units (the normalised setpoint ``a ∈ [−1, 1]³``). ``K`` ``(3, 9)`` is the LQR gain
of the midpoint of the stored piecewise model's hull (:func:`~safe_explore.envs.
rotorpy_room.rotorpy_model`), kept per axis (``a_i`` reads ``p_i, v_i, a_i`` only).
No rotorpy needed (the model is a data file).

The law is defined in :mod:`safe_explore.envs.rotorpy_room` (the continuous room's spec
declares it as ``hold_law``); this module re-exports it under its first names.
"""

from __future__ import annotations

from safe_explore.envs.rotorpy_room import (
    HOLD_KAPPA,
    HOLD_REACH,
    HOLD_WEIGHTS,
    rotorpy_hold_gain,
    rotorpy_hold_law,
)

__all__ = ["HOLD_KAPPA", "HOLD_REACH", "HOLD_WEIGHTS", "rotorpy_hold_gain", "rotorpy_hold_law"]
