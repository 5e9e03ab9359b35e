"""Independent checker of an invariant polytope (docs/methods.md §10, F-16).

:func:`check_invariant_polytope` re-verifies an
:class:`~safe_explore.filters.certified.invariant_set.InvariantPolytope` from its arrays and the
bounding model alone, in plain NumPy, without the synthesis code. With
``P = {z : |v_j · z| ≤ h_j}``, ``z = x[dims] − E h₀`` (``E`` the hold axes, one or a hold
box) and the law ``u = Q(−K z)`` (quantised, scalar) or ``u = −K z`` (continuous, ``K``
``(m, n)``, ``q = 0``) it checks:

1. the model's other components do not feed ``dims``; the rows include the unit vectors
   (their bounds ``b`` are the box hull of ``P``) and the rows of ``K``;
2. ``|K_i z| ≤ kappa_i`` on ``P``, so that ``u = −K z + q`` with ``|q| ≤ q_max`` and
   ``|u| ≤ u_max`` (the quantiser's exact bounds on ``[−kappa, kappa]``; continuous:
   ``q_max = 0``, ``u_max = kappa``, the model's premise on its input);
3. ``w_i ≥ max_{z∈P} Σ_l rad[A]_{il} |z_l|`` for every ``i``, through every sign pattern;
4. for every row, ``bound(v_j M) + |v_j| · (d + w) ≤ h_j``, where ``bound`` uses the
   declared successor row (``h_s + |v_j M − v_s| · b``), or for the last block and the
   eigen-rows the least-squares combination of eigen-rows plus the residual times ``b``;
   ``d = rad B u_max + |mid B| q_max + |c| + Σ_k max|h₀_k| |A e_k − e_k|``;
5. ``P + E h₀`` lies strictly inside the law's safe box for every ``h₀`` of its range.

Then for any true successor ``x'`` of a state in ``P + h₀ e_hold`` under the law (the model
being sound), ``|v_j · (x'[dims] − h₀ e_hold)| ≤ h_j``: the set is robustly invariant and
safe.

**Piecewise models** (:class:`~safe_explore.models.piecewise.PiecewiseIntervalModel`, a
model per cell of a grid over some of the law's components): the argument is made cell-wise.
The checker recomputes, from the polytope's unit rows and the hold range, the box hull of
``C = ⋃_{h₀} P + h₀ e_hold`` along the partition components and checks (0) that it lies
inside the model's domain, that every cell whose closed range it meets is known and among
the cells the polytope names (``poly.cells``), and then 1–5 above for the interval hull of
those cells' models (computed here, elementwise min/max). Every state of ``C`` lies in one
of those cells, and that cell's image of it lies in the hull's image, so invariance under
the hull is invariance under the piecewise model.

Floating-point sums are checked with a relative margin of ``1e-12``, far above their
rounding error (about 20 terms of the row's scale).
"""

from __future__ import annotations

import itertools

import numpy as np

from safe_explore.filters.certified.certificate import CertificateReport
from safe_explore.filters.certified.invariant_set import EIGEN, POLYGON, TAIL, InvariantPolytope
from safe_explore.models.linear import LinearIntervalModel
from safe_explore.models.piecewise import PiecewiseIntervalModel

#: relative margin on every checked inequality (covers float64 rounding of ~20-term sums)
REL_MARGIN = 1e-12


def _quantiser(values: np.ndarray, kappa: float) -> tuple[float, float]:
    # brute force on a fine grid plus the exact critical points (ends, midpoints)
    a = np.sort(np.unique(values))
    crit = [-kappa, kappa] + [0.5 * (x + y) for x, y in zip(a[:-1], a[1:], strict=True)
                              if abs(0.5 * (x + y)) <= kappa]
    pts = np.concatenate([np.asarray(crit), np.linspace(-kappa, kappa, 2001)])
    dist = np.abs(pts[:, None] - a[None, :])
    mind = dist.min(axis=1)
    near = dist <= mind[:, None] + 1e-12  # a tie may go either way: count both values
    q = float(mind.max())
    return q, float(np.abs(a[near.any(axis=0)]).max())


def _modal_bounds(V: np.ndarray, h: np.ndarray, succ: np.ndarray, X: np.ndarray,
                  b: np.ndarray) -> np.ndarray:
    """Bounds of ``max_{z∈P} |x · z|`` for the rows ``x`` of ``X`` from the eigen-rows and
    the polygon rows: ``x = α p_k + β p_{k+1} + Σ c_m e_m + ρ`` with ``p_k, p_{k+1}`` the
    polygon rows around ``x``'s projection on their plane, bounded by
    ``|α| h_k + |β| h_{k+1} + Σ |c_m| h_m + |ρ| · b`` (valid for any coefficients)."""
    eig = np.flatnonzero(succ == EIGEN)
    pol = np.flatnonzero(succ == POLYGON)
    if eig.size == 0 and pol.size < 2:
        return np.full(X.shape[0], np.inf)
    out = np.zeros(X.shape[0])
    R = X.copy()
    if pol.size >= 2:
        P = V[pol]
        p0 = P[0] / np.linalg.norm(P[0])
        cos = np.abs(P @ p0) / np.linalg.norm(P, axis=1)
        q = P[int(np.argmin(cos))]
        basis = np.vstack([p0, q])                              # (2, n)
        cp = np.linalg.lstsq(basis.T, P.T, rcond=None)[0]       # (2, P)
        cps = np.concatenate([cp, -cp], axis=1)                  # ± each polygon row
        ang = np.arctan2(cps[1], cps[0])
        sgn = np.concatenate([np.ones(pol.size), -np.ones(pol.size)])
        idx = np.concatenate([pol, pol])
        order = np.argsort(ang)
        ang, sgn, idx, cps = ang[order], sgn[order], idx[order], cps[:, order]
        full = np.vstack([basis, V[eig]]) if eig.size else basis
        coef = np.linalg.lstsq(full.T, X.T, rcond=None)[0].T     # (N, 2 + E)
        psi = np.arctan2(coef[:, 1], coef[:, 0])
        k2 = np.searchsorted(ang, psi) % ang.size
        k1 = (k2 - 1) % ang.size
        r1 = sgn[k1][:, None] * V[idx[k1]]
        r2 = sgn[k2][:, None] * V[idx[k2]]
        # plane part = α r1 + β r2, solved in the plane's coordinates (batched 2 x 2)
        G = np.stack([cps[:, k1].T, cps[:, k2].T], axis=-1)     # (N, 2, 2)
        ab = np.linalg.solve(G, coef[:, :2, None])[..., 0]
        out += np.abs(ab[:, 0]) * h[idx[k1]] + np.abs(ab[:, 1]) * h[idx[k2]]
        R -= ab[:, 0:1] * r1 + ab[:, 1:2] * r2
        if eig.size:
            out += np.abs(coef[:, 2:]) @ h[eig]
            R -= coef[:, 2:] @ V[eig]
    else:
        coef = np.linalg.lstsq(V[eig].T, X.T, rcond=None)[0].T
        out += np.abs(coef) @ h[eig]
        R -= coef @ V[eig]
    return out + np.abs(R) @ b


def footprint_cells(model: PiecewiseIntervalModel, dims: list[int], lo: np.ndarray,
                    hi: np.ndarray) -> tuple[np.ndarray | None, tuple[int, ...], list[str]]:
    """The cells of ``model`` that the box ``[lo, hi]`` over the law's components ``dims``
    (a certified set's footprint) meets, closed ranges: ``(flat indices, grid shape,
    problems)``; the problems name every component on which the box leaves the model's
    domain, and the indices are None when the box meets no cell."""
    problems = []
    dlo, dhi = model.domain.lo[dims], model.domain.hi[dims]
    for k in np.flatnonzero((lo < dlo) | (hi > dhi)):
        problems.append(f"the certified set leaves the model's domain on component "
                        f"{dims[k]}: [{lo[k]:.6g}, {hi[k]:.6g}] vs [{dlo[k]:.6g}, "
                        f"{dhi[k]:.6g}]")
    ranges = []
    for d, edges in zip(model.dims, model.edges, strict=True):
        j = dims.index(d)
        e = np.asarray(edges, dtype=np.float64)
        ranges.append(np.flatnonzero((e[:-1] <= hi[j]) & (e[1:] >= lo[j])))
    shape = tuple(len(e) - 1 for e in model.edges)
    if any(r.size == 0 for r in ranges):
        problems.append("the certified set meets no cell of the model")
        return None, shape, problems
    met = np.unique(np.ravel_multi_index(np.meshgrid(*ranges, indexing="ij"), shape))
    return met, shape, problems


def _piecewise_hull(poly: InvariantPolytope, model: PiecewiseIntervalModel
                    ) -> tuple[LinearIntervalModel | None, list[str]]:
    """Check 0 (module docstring) and the interval hull of the polytope's cells."""
    problems: list[str] = []
    law = poly.law
    dims = list(law.dims)
    if any(d not in dims for d in model.dims):
        return None, [f"the partition components {model.dims} are not all among the law's "
                      f"components {law.dims}"]
    if poly.cells is None:
        return None, ["the polytope names no cells of the piecewise model"]
    if len(law.hold_axes) != 1:
        return None, ["a piecewise model's polytope takes one hold axis"]
    named = np.unique(np.asarray(poly.cells, dtype=np.int64))
    if named.size == 0 or named[0] < 0 or named[-1] >= len(model.cells):
        return None, [f"the polytope's cells must index the model's {len(model.cells)} "
                      "cells"]
    V = np.asarray(poly.rows, dtype=np.float64)
    h = np.asarray(poly.bounds, dtype=np.float64)
    n = len(dims)
    b = np.empty(n)
    for i in range(n):
        hit = np.flatnonzero(np.all(V == np.eye(n)[i], axis=1))
        if hit.size == 0:
            return None, [f"no unit row for component {dims[i]}"]
        b[i] = h[hit].min()
    lo, hi = -b, b.copy()
    lo[law.hold_axis] += law.hold_range[0]
    hi[law.hold_axis] += law.hold_range[1]
    met, shape, found = footprint_cells(model, dims, lo, hi)
    problems += found
    if met is None:
        return None, problems
    missing = np.setdiff1d(met, named)
    if missing.size:
        grid = [tuple(int(i) for i in np.unravel_index(int(c), shape)) for c in missing[:6]]
        problems.append(f"the certified set meets {missing.size} cells whose models the "
                        f"polytope was not built for, e.g. {grid} (grid along {model.dims})")
    models = [model.cells[int(c)] for c in named]
    unknown = [int(c) for c, m in zip(named, models, strict=True) if m is None]
    if unknown:
        grid = [tuple(int(i) for i in np.unravel_index(c, shape)) for c in unknown[:6]]
        problems.append(f"the polytope's cells include unknown cells {grid} (no model: "
                        "unsafe)")
        return None, problems
    known = [m for m in models if m is not None]
    hull = LinearIntervalModel(
        np.min([m.A_lo for m in known], axis=0), np.max([m.A_hi for m in known], axis=0),
        np.min([m.B_lo for m in known], axis=0), np.max([m.B_hi for m in known], axis=0),
        np.min([m.c_lo for m in known], axis=0), np.max([m.c_hi for m in known], axis=0),
        model.actions, model.dt)
    return hull, problems


def check_invariant_polytope(poly: InvariantPolytope,
                             model: LinearIntervalModel | PiecewiseIntervalModel,
                             chunk: int = 4096) -> CertificateReport:
    """Re-verify ``poly`` for ``model`` (one linear interval model, or a piecewise one:
    module docstring); the report lists every failed check."""
    if isinstance(model, PiecewiseIntervalModel):
        hull, pre = _piecewise_hull(poly, model)
        if hull is None:
            return CertificateReport(False, tuple(pre[:50]), n_cells=int(poly.rows.shape[0]),
                                     start_certified=False)
        rep = check_invariant_polytope(poly, hull, chunk)
        found = pre + list(rep.problems)
        return CertificateReport(not found, tuple(found[:50]), n_cells=rep.n_cells,
                                 start_certified=False)
    problems: list[str] = []
    law = poly.law
    V = np.asarray(poly.rows, dtype=np.float64)
    h = np.asarray(poly.bounds, dtype=np.float64)
    succ = np.asarray(poly.successor, dtype=np.int64)
    dims = list(law.dims)
    n = len(dims)
    J = V.shape[0] if V.ndim == 2 else 0

    def done() -> CertificateReport:
        return CertificateReport(not problems, tuple(problems[:50]), n_cells=J,
                                 start_certified=False)

    if V.shape != (J, n) or h.shape != (J,) or succ.shape != (J,) or J == 0:
        problems.append("rows, bounds and successor must be (J, n), (J,), (J,) with J > 0")
        return done()
    if not (np.isfinite(V).all() and np.isfinite(h).all()) or (h <= 0).any():
        problems.append("rows and bounds must be finite, bounds positive")
        return done()
    K = np.asarray(law.gain_matrix, dtype=np.float64)
    m_in = K.shape[0]
    if not isinstance(model, LinearIntervalModel) or model.actions.shape[1] != m_in \
            or (law.quantised and m_in != 1):
        problems.append(f"the model must be a LinearIntervalModel with the law's {m_in} "
                        "input(s) (scalar for a quantised law)")
        return done()
    if max(dims) >= model.state_dim:
        problems.append("law dims outside the model's states")
        return done()
    # 1. the other components must not feed dims
    other = [i for i in range(model.state_dim) if i not in dims]
    if other and (np.abs(model.A_lo[np.ix_(dims, other)]).max() > 0
                  or np.abs(model.A_hi[np.ix_(dims, other)]).max() > 0):
        problems.append(f"components {other} feed the law's components {tuple(dims)}")
    eye = np.eye(n)
    unit = []
    for i in range(n):
        hit = np.flatnonzero(np.all(V == eye[i], axis=1))
        if hit.size == 0:
            problems.append(f"no unit row for component {dims[i]}")
            return done()
        unit.append(int(hit[np.argmin(h[hit])]))
    b = h[unit]
    bad_succ = (succ >= J) | ((succ < 0) & ~np.isin(succ, (TAIL, EIGEN, POLYGON)))
    if bad_succ.any():
        problems.append(f"{int(bad_succ.sum())} rows name no valid successor")
        return done()
    kappas = np.broadcast_to(np.asarray(law.kappa, dtype=np.float64), (m_in,))
    # 2. |K_i z| <= kappa_i on P (best row bound)
    for i in range(m_in):
        Ki = K[i]
        kb = min(float((h + np.abs(V - Ki) @ b).min()), float((h + np.abs(V + Ki) @ b).min()),
                 float(np.abs(Ki) @ b))
        if kb > kappas[i]:
            name = "|K z|" if m_in == 1 else f"|K_{i} z|"
            problems.append(f"{name} may reach {kb:.6g} > kappa {kappas[i]:.6g} on P")
    if law.quantised:
        q1, u1 = _quantiser(model.actions[:, 0], float(kappas[0]))
        q, u_max = np.array([q1]), np.array([u1])
    else:
        q, u_max = np.zeros(m_in), kappas.copy()
    # the model on dims
    lo, hi = model.A_lo[np.ix_(dims, dims)], model.A_hi[np.ix_(dims, dims)]
    Am, Ar = 0.5 * (lo + hi), 0.5 * (hi - lo)
    Bm = 0.5 * (model.B_lo[dims, :] + model.B_hi[dims, :])
    Br = 0.5 * (model.B_hi[dims, :] - model.B_lo[dims, :])
    c = np.maximum(np.abs(model.c_lo[dims]), np.abs(model.c_hi[dims]))
    hold = np.asarray(law.hold_range, dtype=np.float64).reshape(-1, 2)
    axes = list(law.hold_axes)
    off = np.zeros(n)
    for i_ax, ax in enumerate(axes):
        hmax = max(abs(hold[i_ax, 0]), abs(hold[i_ax, 1]))
        off = off + hmax * (np.abs(Am[:, ax] - eye[ax]) + Ar[:, ax])
    d = Br @ u_max + np.abs(Bm) @ q + c + off
    M = Am - Bm @ K
    # 3. uncertainty bound w over P, every sign pattern
    signs = np.array([(1.0,) + s for s in itertools.product((-1.0, 1.0), repeat=n - 1)])
    w = np.zeros(n)
    for i in range(n):
        T = signs * Ar[i]
        best = np.abs(T) @ b
        for s0 in range(0, J, chunk):
            Vc, hc = V[s0:s0 + chunk], h[s0:s0 + chunk]
            for sgn in (1.0, -1.0):
                dev = np.abs(Vc[None, :, :] - sgn * T[:, None, :]) @ b
                best = np.minimum(best, (hc[None, :] + dev).min(axis=1))
        w[i] = best.max()
    # 4. one-step invariance of every row
    VM = V @ M
    bound = np.empty(J)
    s_rows = succ >= 0
    bound[s_rows] = h[succ[s_rows]] + np.abs(VM[s_rows] - V[succ[s_rows]]) @ b
    rest = np.flatnonzero(~s_rows)
    if rest.size:
        bound[rest] = _modal_bounds(V, h, succ, VM[rest], b)
        if not np.isfinite(bound[rest]).all():
            problems.append("rows without successor need eigen-rows or polygon rows")
            return done()
    lhs = (bound + np.abs(V) @ (d + w)) * (1.0 + REL_MARGIN)
    viol = np.flatnonzero(lhs > h)
    if viol.size:
        j = int(viol[np.argmax((lhs[viol] - h[viol]) / h[viol])])
        problems.append(f"{viol.size} rows are not invariant (worst row {j}: "
                        f"{lhs[j]:.9g} > {h[j]:.9g})")
    # 5. safety over the hold range
    lo_b, hi_b = -b.copy(), b.copy()
    lo_b[axes] += hold[:, 0]
    hi_b[axes] += hold[:, 1]
    out = (lo_b <= law.safe_lo) | (hi_b >= law.safe_hi)
    for k in np.flatnonzero(out):
        problems.append(f"P leaves the safe box on component {dims[k]}: "
                        f"[{lo_b[k]:.6g}, {hi_b[k]:.6g}] vs ({law.safe_lo[k]:.6g}, "
                        f"{law.safe_hi[k]:.6g})")
    return done()
