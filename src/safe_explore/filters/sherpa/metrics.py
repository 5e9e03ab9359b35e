"""Safety and evasion metrics of predicted boxes (docs/methods.md §5).

*Safety margin* of a box (project choice): the smaller of

- the clearance between the box's projection on the perceived sub-space and the nearest
  not-free (unknown or fatal) cell or the grid's edge (a lower bound, see *Bound*),
  measured in units of ``distance_scale`` per perceived
  component (e.g. the sensor radius; a vector for anisotropic spaces such as
  (altitude ft, α deg)), and
- the clearance to every finite state limit, each divided by that component's
  ``limit_scale``.

*Evasion metric*: the clearance between the box and the nearest perceived *fatal* cell
(``inf`` when none is known), in the same units.

*Bound.* Clearances come from Euclidean distance transforms of the knowledge map's cells
(cached per map version), in distance units (cell size divided by ``distance_scale``).
For a box with centre ``c`` (perceived projection) and radius ``r = ‖half-widths /
distance_scale‖``, let ``C`` be the cell holding ``c``, ``D`` the table value at ``C`` (the
distance from ``C``'s centre to the nearest target cell's *centre*) and ``δ`` the cell
diagonal in distance units. The metric is ``D − r − δ``. It is a sound lower bound of the
distance between the box and every target cell's closed box: for ``x`` in the box and
``y`` in a target cell ``N``, ``‖x − y‖ ≥ ‖p_C − p_N‖ − ‖x − p_C‖ − ‖y − p_N‖ ≥
D − (r + δ/2) − δ/2``, since ``x`` lies within ``r`` of ``c``, ``c`` within ``δ/2`` of
``C``'s centre ``p_C``, and ``y`` within ``δ/2`` of ``N``'s centre ``p_N``. (Subtracting
only ``δ/2`` over-estimates, e.g. for a point near a corner shared with a target cell.)

*Grid edge.* Outside the grid nothing is known, so for the safety margin it counts as not
free: the not-free table is computed on the status padded with one ring of not-free
cells. Every point of the grid's outer boundary lies in a ring cell's closed box, so the
bound above also lower-bounds the clearance to the outside. The evasion metric measures
distance to *perceived fatal* cells only; outside the grid is not perceived fatal, so its
table has no ring (and is ``inf`` while no fatal cell is known). A box whose centre lies
outside the grid gets ``-inf`` for both.

Metrics rank candidates; they are not what makes the filter safe (the backups are).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from safe_explore.boxes import Box
from safe_explore.perception.knowledge_map import FATAL, FREE, KnowledgeMap


class MarginMetric:
    """Normalised safety margins and evasion distances of boxes ``(N, n)``.

    Args:
        knowledge_map: the filter's map.
        perceived_dims: state components the map covers.
        state_limits: admissible state box (``±inf`` where unconstrained).
        distance_scale: map clearance unit per perceived component (scalar or ``(d,)``),
            > 0.
        limit_scale: ``(n,)`` normalisation of the limit clearances; default: half the
            finite span of each limit.
    """

    def __init__(self, knowledge_map: KnowledgeMap, perceived_dims, state_limits: Box,
                 distance_scale: float | np.ndarray,
                 limit_scale: np.ndarray | None = None) -> None:
        g = knowledge_map.grid
        scale = np.broadcast_to(np.asarray(distance_scale, dtype=np.float64), (g.ndim,))
        if (scale <= 0).any() or not np.isfinite(scale).all():
            raise ValueError("distance_scale must be positive and finite")
        self.map = knowledge_map
        self.dims = np.asarray(perceived_dims, dtype=np.int64)
        self.limits = state_limits
        span = state_limits.hi - state_limits.lo
        finite = np.isfinite(span)
        if limit_scale is None:
            limit_scale = np.where(finite, 0.5 * np.where(finite, span, 1.0), 1.0)
        self.limit_scale = np.asarray(limit_scale, dtype=np.float64)
        self._finite = finite
        self.distance_scale = scale.copy()
        self._sampling = g.cell_size / scale  # cell size in distance units
        #: cell diagonal in distance units (subtracted in full, see the module docstring)
        self._diag = float(np.linalg.norm(self._sampling))
        self._v_notfree = self._v_fatal = -1  # the map versions the tables are of
        self._d_notfree = self._d_fatal = np.zeros(g.shape)

    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Both tables, ``(not-free, fatal)`` (each brought up to date on its own, see
        :meth:`_notfree_table`, :meth:`_fatal_table`)."""
        return self._notfree_table(), self._fatal_table()

    def _notfree_table(self) -> np.ndarray:
        """Distances to the nearest not-free cell (or the outside ring), cached per map
        version. Computed on the smallest window holding every free cell and one ring of
        cells around it, not-free ones all (the rest of the map, or the padding ring):
        for a cell ``C`` in the window and a target ``T`` outside it, the target ``T'``
        that clamps ``T`` to the window is nearer to ``C`` on every axis, strictly on one,
        so the nearest targets all lie in the window; a cell outside it is not free
        (distance 0). The same table as the transform of the whole padded map (tested)."""
        if self._v_notfree != self.map.version:
            status = self.map.status
            free = status == FREE
            out = np.zeros(status.shape)
            if free.any():
                # the free cells' extent; padded by one not-free ring (inside the map or
                # the ring beyond it: both not free)
                win = []
                for k in range(free.ndim):
                    on = np.flatnonzero(free.any(axis=tuple(a for a in range(free.ndim)
                                                            if a != k)))
                    win.append(slice(int(on[0]), int(on[-1]) + 1))
                sub = np.pad(free[tuple(win)], 1, constant_values=False)
                inner = tuple(slice(1, -1) for _ in range(status.ndim))
                out[tuple(win)] = distance_transform_edt(sub, sampling=self._sampling)[inner]
            self._d_notfree = out
            self._v_notfree = self.map.version
        return self._d_notfree

    def _fatal_table(self) -> np.ndarray:
        """Distances to the nearest perceived fatal cell (``inf`` while none is known),
        cached per map version; computed only when a query needs it (the evasion
        metric)."""
        if self._v_fatal != self.map.version:
            fatal = self.map.status == FATAL
            self._d_fatal = (distance_transform_edt(~fatal, sampling=self._sampling)
                             if fatal.any() else np.full(fatal.shape, np.inf))
            self._v_fatal = self.map.version
        return self._d_fatal

    def _clearance(self, table: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        g = self.map.grid
        c = 0.5 * (lo[:, self.dims] + hi[:, self.dims])
        r = np.linalg.norm(0.5 * (hi[:, self.dims] - lo[:, self.dims]) / self.distance_scale,
                           axis=1)
        idx = g.cell_of(c)
        shape = np.asarray(g.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=1)
        idx = np.clip(idx, 0, shape - 1)
        d = table[tuple(idx.T)] - r - self._diag
        return np.where(inside, d, -np.inf)

    def safety(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Normalised safety margin of each box, ``(N,)`` (negative: touches danger)."""
        m = self._clearance(self._notfree_table(), lo, hi)
        if self._finite.any():
            f = self._finite
            lim = np.minimum((lo[:, f] - self.limits.lo[f]) / self.limit_scale[f],
                             (self.limits.hi[f] - hi[:, f]) / self.limit_scale[f]).min(axis=1)
            m = np.minimum(m, lim)
        return m

    def evasion(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Normalised clearance to the nearest perceived fatal cell, ``(N,)``."""
        return self._clearance(self._fatal_table(), lo, hi)
