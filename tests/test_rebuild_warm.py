"""The certified filter's fast kernel builds (issue 28, fourth round;
``filters/certified/rebuild.py``): the graph-free translation template and the
Numba-filled window graph give the graph path's arrays bit for bit; a warm start from the
kernel of a model the new model contains gives the cold kernel bit for bit; without the
containment check (the mutant) a warm start gives a smaller set than the cold kernel, and
keeping the old kernel without re-pruning is rejected by the independent checker.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safe_explore.envs.quadrotor2d import Quadrotor2DEnv, quadrotor_linear_model
from safe_explore.filters.certified.certified import CertifiedConfig, certified_grid
from safe_explore.filters.certified.rebuild import (
    BuiltSet,
    build_kernel_set,
    model_contains,
    translation_template,
    warm_start_for,
    window_kernel,
)
from safe_explore.geometry.grid import Grid
from safe_explore.graphs.hypergraph import GraphSettings, generate_hypergraph
from safe_explore.graphs.kernels import TranslationTemplate, build_kernel
from safe_explore.models import LinearIntervalModel

#: a small certified grid of the quadrotor (|v| <= 0.4 m/s on 0.1 m/s cells)
SMALL = {"other_cell": 0.1, "other_bounds": (-0.4, 0.4, -0.4, 0.4), "radii": (2, 3, 6)}
#: the same span on 0.05 m/s velocity cells, where widening the model shrinks the kernels
#: gradually (on 0.1 m/s cells they are all or nothing)
FINE = {"cell": (0.1, 0.1, 0.05, 0.05)}
KERNEL_FIELDS = ("alive", "action", "offsets_start", "offsets", "offset_action")
TEMPLATE_FIELDS = ("pdims", "odims", "lo", "hi", "usable", "bad_position")


def _spec():
    return Quadrotor2DEnv().safety_spec()


def _grid(spec, **kw):
    return certified_grid(spec, CertifiedConfig(**(SMALL | kw)))


def _gain_model(k):
    p = Quadrotor2DEnv().params
    return quadrotor_linear_model(dataclasses.replace(p, gain_bounds=(k - 1e-4, k + 1e-4)))


def _widened(m, dc_lo=0.0, dc_hi=0.0, dB=0.0, rows=(2, 3)):
    """``m`` with ``[c]`` widened by ``dc_lo`` / ``dc_hi`` and ``[B]`` by ``dB`` on ``rows``
    (contains ``m`` for non-negative widenings)."""
    c_lo, c_hi, B_lo, B_hi = m.c_lo.copy(), m.c_hi.copy(), m.B_lo.copy(), m.B_hi.copy()
    for i in rows:
        c_lo[i] -= dc_lo
        c_hi[i] += dc_hi
        B_lo[i] -= dB * (B_lo[i] != 0)
        B_hi[i] += dB * (B_hi[i] != 0)
    return LinearIntervalModel(m.A_lo, m.A_hi, B_lo, B_hi, c_lo, c_hi, m.actions, m.dt)


def _shifted(m, dc, rows=(3,)):
    c_lo, c_hi = m.c_lo.copy(), m.c_hi.copy()
    for i in rows:
        c_lo[i] += dc
        c_hi[i] += dc
    return LinearIntervalModel(m.A_lo, m.A_hi, m.B_lo, m.B_hi, c_lo, c_hi, m.actions, m.dt)


def _coupled(m, eps=1e-3):
    """``m`` with x's next value also depending on z (not separable: the fused pass)."""
    A_lo, A_hi = m.A_lo.copy(), m.A_hi.copy()
    A_lo[0, 1] -= eps
    A_hi[0, 1] += eps
    return LinearIntervalModel(A_lo, A_hi, m.B_lo, m.B_hi, m.c_lo, m.c_hi, m.actions, m.dt)


def _same_kernels(a, b):
    return all(np.array_equal(getattr(x, f), getattr(y, f)) for x, y in zip(a, b, strict=True)
               for f in KERNEL_FIELDS)


def _models():
    d = _spec().model
    return {"declared": d, "gain-fault": _gain_model(0.9 * 0.98),
            "wider": _widened(d, 0.01, 0.02, 0.002), "shifted": _shifted(d, -0.05),
            "coupled": _coupled(d)}


@pytest.mark.parametrize("name", list(_models()))
def test_graph_free_template_equals_the_graph_path(name):
    """``translation_template`` (separable per-axis tables, or the fused pass for the
    coupled model) equals ``TranslationTemplate.from_graph(generate_hypergraph(...))``
    array for array, on the configured and a refined vertical-velocity grid."""
    spec = _spec()
    model = _models()[name]
    for grid in (_grid(spec), _grid(spec, cell=(0.1, 0.1, 0.1, 0.04))):
        fast = translation_template(model, grid, spec.perceived_dims)
        ref = TranslationTemplate.from_graph(generate_hypergraph(model, grid, GraphSettings()),
                                             spec.perceived_dims)
        for f in TEMPLATE_FIELDS:
            assert np.array_equal(getattr(fast, f), getattr(ref, f)), (name, f)
        assert fast.model_description == ref.model_description
        assert fast.usable.any()


def test_window_kernel_equals_build_kernel():
    """The Numba-filled window graph gives ``build_kernel``'s kernel (every array) for
    several radii and models, and a non-empty one for the declared model."""
    spec = _spec()
    grid = _grid(spec)
    for name in ("declared", "wider", "coupled"):
        t = translation_template(_models()[name], grid, spec.perceived_dims)
        for r in SMALL["radii"]:
            assert _same_kernels([window_kernel(t, r)], [build_kernel(t, r)]), (name, r)
    assert window_kernel(translation_template(_models()["declared"], grid,
                                              spec.perceived_dims), 6).n_alive > 0


def test_warm_start_equals_cold_bit_for_bit_on_a_chain_of_containing_models():
    """Each model of a chain contains the one before (as the filter's hulled requests do);
    the kernels warm-started from the previous model's equal the cold ones bit for bit, and
    the chain's kernels shrink (so a warm start has work to do)."""
    spec = _spec()
    grid = _grid(spec, **FINE)
    pd, radii = spec.perceived_dims, SMALL["radii"]
    m0 = spec.model
    chain = [m0, _widened(m0, 0.02, 0.02, 0.002), _widened(m0, 0.04, 0.04, 0.003),
             _widened(m0, 0.08, 0.08, 0.004)]
    history = []
    sizes = []
    for prev, model in zip([None, *chain[:-1]], chain, strict=True):
        _, cold = build_kernel_set(model, grid, pd, radii)
        start = warm_start_for(model, grid, pd, radii, history)
        if prev is None:
            assert start is None
        else:
            assert start is not None and start.model is prev
            _, warm = build_kernel_set(model, grid, pd, radii, start.kernels)
            assert _same_kernels(warm, cold)
        history.append(BuiltSet(model, grid, tuple(pd), tuple(radii), cold))
        sizes.append(sum(k.n_alive for k in cold))
    assert sizes[0] > sizes[-1] > 0, sizes


def test_warm_start_needs_containment_and_the_same_grid():
    """``warm_start_for`` refuses a set of a model the new one does not contain, of
    another grid, or of other radii."""
    spec = _spec()
    grid = _grid(spec)
    pd, radii = spec.perceived_dims, SMALL["radii"]
    m0 = spec.model
    wide = _widened(m0, 0.01, 0.01)
    _, k0 = build_kernel_set(m0, grid, pd, radii)
    h = [BuiltSet(m0, grid, tuple(pd), tuple(radii), k0)]
    assert warm_start_for(wide, grid, pd, radii, h) is h[0]
    assert warm_start_for(_shifted(m0, -0.02), grid, pd, radii, h) is None
    assert warm_start_for(m0, grid, pd, radii, [BuiltSet(wide, grid, tuple(pd), tuple(radii),
                                                        k0)]) is None
    other = Grid(grid.origin, grid.cell_size * np.array([1, 1, 1, 0.5]),
                 (*grid.shape[:3], 2 * grid.shape[3]))
    assert warm_start_for(wide, other, pd, radii, h) is None
    assert warm_start_for(wide, grid, pd, (2, 6), h) is None
    with pytest.raises(ValueError, match="radii"):
        build_kernel_set(wide, grid, pd, (2, 6), k0)
    t = translation_template(wide, grid, pd)
    with pytest.raises(ValueError, match="warm start"):
        window_kernel(t, 2, np.ones(3, dtype=bool))


def test_mutant_warm_start_without_the_containment_check_is_not_the_kernel():
    """Mutant: warm-starting from the kernel of a model the new one does *not* contain
    (the declared model's kernel for a model shifted up, then back: the old kernel misses
    cells of the new one). The result is closed (the prune is sound from any start) but
    smaller than the cold kernel: the containment check is what makes warm == cold."""
    spec = _spec()
    grid = _grid(spec, **FINE)
    pd, radii = spec.perceived_dims, SMALL["radii"]
    m0 = spec.model
    up = _widened(_shifted(m0, 0.03), 0.0, 0.02)  # shifted up: not contained in m0 ...
    new = _widened(m0, 0.0, 0.0)  # ... and the declared model does not contain `up`
    assert not model_contains(new, up)
    _, k_up = build_kernel_set(up, grid, pd, radii)
    _, cold = build_kernel_set(new, grid, pd, radii)
    _, mutant = build_kernel_set(new, grid, pd, radii, k_up)
    n_cold = sum(k.n_alive for k in cold)
    n_mut = sum(k.n_alive for k in mutant)
    assert n_mut < n_cold, (n_mut, n_cold)
    for c, m in zip(cold, mutant, strict=True):  # the mutant's set lies inside the kernel
        assert not (m.alive & ~c.alive).any()
    assert warm_start_for(new, grid, pd, radii,
                          [BuiltSet(up, grid, tuple(pd), tuple(radii), k_up)]) is None


def test_mutant_keeping_the_old_kernel_without_re_pruning_fails_the_checker():
    """Mutant: a 'warm start' that binds the old (narrower model's) kernel as it is for a
    wider model, skipping the fixed point, is no certificate for the wider model: the
    independent checker rejects it; the warm-started (pruned) kernel passes."""
    from safe_explore.filters import make_filter
    from safe_explore.filters.certified.certificate import check_certificate
    from safe_explore.perception.knowledge_map import FREE

    spec = _spec()
    filt = make_filter("certified", spec, CertifiedConfig(**(SMALL | FINE)), seed=0)
    filt.background_rebuild = False
    grid, pd, radii = filt.grid, spec.perceived_dims, SMALL["radii"]
    wide = _widened(spec.model, 0.08, 0.08, 0.004)
    s0 = np.array([3.0, 2.0, 0.0, 0.0])

    def certificate_with(kernels):
        from safe_explore.graphs.kernels import TranslatedKernels

        filt.kernels = TranslatedKernels(translation_template(wide, grid, pd), radii, kernels)
        filt.reset(s0)
        filt.map.status[...] = FREE
        filt.kernels.set_free_positions(filt._pos_valid)
        return filt.certificate()

    old = filt.kernels.kernels
    _, warm = build_kernel_set(wide, grid, pd, radii, old)
    assert sum(k.n_alive for k in warm) > 0
    assert check_certificate(certificate_with(warm), wide).ok
    assert not check_certificate(certificate_with(old), wide).ok  # the mutant


# --- the filter's requests: hulls (slack), early worker start -----------------------------
def _refit(m, dc3_lo, dc3_hi, dB=0.0):
    """A re-fit-like update: ``[c_3]`` moved by ``dc3_lo`` / ``dc3_hi`` at its ends, the
    thrust rows of ``[B]`` lowered by ``dB`` (a sagging gain)."""
    c_lo, c_hi, B_lo, B_hi = m.c_lo.copy(), m.c_hi.copy(), m.B_lo.copy(), m.B_hi.copy()
    c_lo[3] += dc3_lo
    c_hi[3] += dc3_hi
    B_lo[3, 1] -= dB
    return LinearIntervalModel(m.A_lo, m.A_hi, B_lo, B_hi, c_lo, c_hi, m.actions, m.dt)


def _inline_filter(hull):
    from safe_explore.filters import make_filter

    spec = _spec()
    filt = make_filter("certified", spec, CertifiedConfig(**(SMALL | FINE)), seed=0)
    filt.background_rebuild = False
    filt.hull_updates = hull
    return spec, filt


def test_hulled_requests_contain_the_earlier_ones_and_keep_later_refits():
    """Two re-fits that do not contain each other: with hulls the second request contains
    the first bound and the second re-fit, so the first re-fit again is ``kept`` (no
    build) and the kernels certify under both re-fits (checker). The mutant without hulls
    (``hull_updates = False``) rebuilds for the first re-fit again."""
    from safe_explore.filters.certified.certificate import check_certificate
    from safe_explore.perception.knowledge_map import FREE

    spec, filt = _inline_filter(hull=True)
    d = spec.model
    m1, m2 = _refit(d, -0.03, -0.02, 0.001), _refit(d, -0.04, -0.035)
    assert not model_contains(m1, m2) and not model_contains(m2, m1)
    filt.update_model(m1)
    b1 = filt._rebind.bound
    assert model_contains(b1, m1) and filt._holds_cells()
    filt.update_model(m2)
    b2 = filt._rebind.bound
    assert model_contains(b2, b1) and model_contains(b2, m2) and filt._holds_cells()
    filt.update_model(m1)
    assert filt.binding()["source"] == "kept" and filt._rebind.bound is b2
    filt.reset(np.array([3.0, 2.0, 0.0, 0.0]))
    filt.map.status[...] = FREE
    filt.kernels.set_free_positions(filt._pos_valid)
    for m in (m1, m2):
        assert check_certificate(filt.certificate(), m).ok

    _, plain = _inline_filter(hull=False)  # the mutant: each update its own lattice point
    plain.update_model(m1)
    plain.update_model(m2)
    plain.update_model(m1)
    assert plain.binding()["source"] != "kept"
    assert plain.binding()["updates"].get("kept", 0) == 0


@pytest.mark.parametrize("force_sign", [False, True])
def test_a_hull_without_cells_falls_back_to_the_updates_own_point(force_sign, monkeypatch):
    """A hull too wide for any kernel cell (here forced: ``[c_3]`` widened by ±0.3 m/s per
    step): the filter binds the update's own lattice point, which has cells. The sign test
    refuses such a hull; with the sign test forced to pass (``force_sign``) the hull's
    kernels are built, come back empty, and hulls are turned off (``hull_failed``)."""
    import safe_explore.filters.certified.certified as certified_module

    hopeless = _widened(_spec().model, 0.3, 0.3, rows=(3,))
    monkeypatch.setattr(certified_module, "lattice_hull", lambda a, b, d: hopeless)
    if force_sign:
        monkeypatch.setattr(certified_module, "sign_controlled_grid", lambda *a: True)
    spec, filt = _inline_filter(hull=True)
    update = _refit(spec.model, -0.03, -0.02, 0.001)
    filt.update_model(update)
    r = filt._rebind
    assert r.hull_failed == force_sign
    assert filt._holds_cells() and model_contains(r.bound, update)
    assert not model_contains(r.bound, hopeless)


def test_the_worker_starts_with_a_background_filter(builder):
    """Background mode starts the worker at construction (its start-up is not part of the
    first wait); inline mode does not."""
    from safe_explore.filters import make_filter
    from safe_explore.filters.certified.certified import CertifiedFilter

    builder.close()
    spec = _spec()
    assert CertifiedFilter.background_rebuild
    make_filter("certified", spec, CertifiedConfig(**SMALL), seed=0)
    assert builder._proc is not None and builder._proc.poll() is None
    builder.close()
    try:
        CertifiedFilter.background_rebuild = False
        make_filter("certified", spec, CertifiedConfig(**SMALL), seed=0)
        assert builder._proc is None
    finally:
        CertifiedFilter.background_rebuild = True


def test_background_hulled_builds_are_warm_started_and_certify(builder):
    """In background mode a second (hulled) request is warm-started by the worker from
    the first build (``n_warm``), is bound when it arrives, and its certificate passes the
    checker under both updates."""
    import time
    from collections import OrderedDict

    import safe_explore.filters.certified.certified as certified_module
    from safe_explore.filters import make_filter
    from safe_explore.filters.certified.certificate import check_certificate
    from safe_explore.perception.knowledge_map import FREE

    spec = _spec()
    saved = certified_module._KERNEL_MEMO
    certified_module._KERNEL_MEMO = OrderedDict()
    try:
        filt = make_filter("certified", spec, CertifiedConfig(**(SMALL | FINE)), seed=0)
        d = spec.model
        m1, m2 = _refit(d, -0.03, -0.02, 0.001), _refit(d, -0.04, -0.035)

        def wait():
            deadline = time.perf_counter() + 120.0
            while filt.binding()["pending"] and time.perf_counter() < deadline:
                time.sleep(0.05)
                filt.handle_info({})
            assert not filt.binding()["pending"]

        filt.update_model(m1)
        assert filt.binding()["pending"]
        wait()
        filt.update_model(m2)
        assert filt.binding()["pending"]
        wait()
        r = filt._rebind
        assert r.n_warm >= 1 and r.counts["background"] == 2, (r.n_warm, r.counts)
        filt.reset(np.array([3.0, 2.0, 0.0, 0.0]))
        filt.map.status[...] = FREE
        filt.kernels.set_free_positions(filt._pos_valid)
        assert filt._holds_cells()
        for m in (m1, m2):
            assert check_certificate(filt.certificate(), m).ok
    finally:
        certified_module._KERNEL_MEMO = saved


@pytest.fixture
def builder():
    """The background kernel builder, closed after the test (no worker left running)."""
    from safe_explore.filters.certified.rebuild import BUILDER

    yield BUILDER
    BUILDER.close()


def test_a_request_sent_after_close_fails_its_future_instead_of_raising():
    """At interpreter exit :meth:`KernelBuilder.close` closes the worker's stdin while the
    reader thread may still hand on a waiting request (it raised ``ValueError: write to
    closed file`` in that thread): the send fails the request's future, and close cancels a
    waiting one."""
    import io
    from concurrent.futures import Future

    from safe_explore.filters.certified.rebuild import KernelBuilder

    class _Proc:
        stdin = io.BytesIO()

    proc = _Proc()
    proc.stdin.close()
    builder = KernelBuilder()
    fut: Future = Future()
    builder._send_locked(proc, 0, fut, ("model", "grid", (0,), (1,)))  # type: ignore[arg-type]
    assert isinstance(fut.exception(timeout=0), RuntimeError)
    assert not builder._busy and not builder._jobs
    waiting: Future = Future()
    builder._waiting = (1, waiting, ("model", "grid", (0,), (1,)))
    builder.close()
    assert waiting.cancelled() and builder._waiting is None
