"""Hypothesis fuzzing of the public set API: intervals, boxes, models, ``decide``.

Oracle: interval and box results contain the exact range computed in rationals
(``fractions.Fraction``, as tests/test_soundness_exact.py); models contain the exact
successor of every vertex system; bad input is a *named* error (``ValueError``,
``TypeError``, ``SpecError``, ``RuntimeError`` with a message), never another exception and
never a silent pass (an action outside the action set, a NaN in a result).

Reproducible in CI: ``derandomize=True`` and no example database; the cases found while
writing the suite are pinned with ``@example`` (docs/reliability.md, "bad inputs").
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import safe_explore.interval as iv
from safe_explore.boxes import Box
from safe_explore.interval import Interval
from safe_explore.models import LinearIntervalModel

FUZZ = settings(max_examples=80, derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
FUZZ_SLOW = settings(FUZZ, max_examples=25)

NAMED = (ValueError, TypeError, RuntimeError)

finite = st.floats(min_value=-1e100, max_value=1e100, allow_nan=False, allow_infinity=False,
                   allow_subnormal=True) | st.sampled_from(
    [0.0, -0.0, 5e-324, -5e-324, 1e-300, 1.0, -1.0, 0.1, 1e100, -1e100])
any_float = st.floats(allow_nan=True, allow_infinity=True)


@st.composite
def intervals(draw, elems=finite):
    a, b = draw(elems), draw(elems)
    return (a, b) if a <= b else (b, a)


def F(x: float) -> Fraction | float:
    return Fraction(x) if math.isfinite(x) else x


def contains(flo: float, fhi: float, lo: Fraction, hi: Fraction) -> bool:
    """The float interval contains the exact ``[lo, hi]`` (an infinite bound always does)."""
    assert not (math.isnan(flo) or math.isnan(fhi)), "NaN bound"
    ok_lo = flo == -math.inf or Fraction(flo) <= lo
    ok_hi = fhi == math.inf or hi <= Fraction(fhi)
    return ok_lo and ok_hi


def _ival(p):
    return Interval(np.array([p[0]]), np.array([p[1]]))


def _ends(r):
    return float(r.lo[0]), float(r.hi[0])


# --------------------------------------------------------------------------- intervals


@FUZZ
@given(intervals(), intervals())
@example((0.0, 0.0), (-5e-324, 5e-324))        # underflow: products below the smallest float
@example((1e-300, 1e-300), (1e-300, 1e-300))    # the 1e-300 absolute widening term matters
@example((-1e100, 1e100), (-1e100, 1e100))
def test_interval_arithmetic_contains_exact_range(a, b):
    x, y = _ival(a), _ival(b)
    alo, ahi, blo, bhi = map(Fraction, (*a, *b))
    assert contains(*_ends(x + y), alo + blo, ahi + bhi)
    assert contains(*_ends(x - y), alo - bhi, ahi - blo)
    prods = [alo * blo, alo * bhi, ahi * blo, ahi * bhi]
    assert contains(*_ends(x * y), min(prods), max(prods))
    assert contains(*_ends(-x), -ahi, -alo)
    k = b[0]
    kp = [alo * Fraction(k), ahi * Fraction(k)]
    assert contains(*_ends(x * k), min(kp), max(kp))
    assert contains(*_ends(k - x), Fraction(k) - ahi, Fraction(k) - alo)
    sq = [alo * alo, ahi * ahi]
    assert contains(*_ends(iv.sqr(x)), Fraction(0) if alo <= 0 <= ahi else min(sq), max(sq))
    ab = [abs(alo), abs(ahi)]
    assert contains(*_ends(iv.iabs(x)), Fraction(0) if alo <= 0 <= ahi else min(ab), max(ab))
    assert contains(*_ends(iv.signed_square(x)), alo * abs(alo), ahi * abs(ahi))


@FUZZ
@given(intervals(st.floats(min_value=-1e4, max_value=1e4)),
       st.floats(min_value=0.0, max_value=1.0))
@example((0.0, 0.0), 0.0)
@example((-math.pi / 2, -math.pi / 2), 0.0)       # an extremum of sin at an endpoint
def test_trig_contains_sampled_points(a, t):
    x = _ival(a)
    p = a[0] + t * (a[1] - a[0])
    for fn, ref in ((iv.sin, math.sin), (iv.cos, math.cos)):
        lo, hi = _ends(fn(x))
        assert -1.0 - 1e-12 <= lo <= hi <= 1.0 + 1e-12
        for q in (a[0], a[1], p):
            assert lo <= ref(q) <= hi


# --------------------------------------------------------------------------- boxes


@FUZZ
@given(st.lists(finite, min_size=1, max_size=4),
       st.lists(st.floats(min_value=0.0, max_value=1e100), min_size=1, max_size=4))
@example([0.0], [5e-324])
@example([1e100], [1e100])
def test_box_constructions_contain_exact_ranges(centre, radius):
    n = min(len(centre), len(radius))
    c, r = np.array(centre[:n]), np.array(radius[:n])
    box = Box.from_center_radius(c, r)
    grown = box.inflate(r)
    for i in range(n):
        C, R = Fraction(c[i]), Fraction(r[i])
        assert contains(box.lo[i], box.hi[i], C - R, C + R)
        assert contains(grown.lo[i], grown.hi[i], C - 2 * R, C + 2 * R)
    assert box.contains(c)
    assert grown.contains_box(box)


@FUZZ
@given(st.lists(any_float, min_size=0, max_size=3), st.lists(any_float, min_size=0, max_size=3),
       any_float)
@example([math.nan], [0.0], 0.0)
@example([1.0], [0.0], 0.0)        # lo > hi
@example([0.0], [1.0], math.nan)   # NaN margin
@example([0.0], [1.0], -1.0)       # negative margin
@example([], [], 0.0)              # no state axis
def test_box_bad_input_is_a_named_error(lo, hi, margin):
    try:
        box = Box(np.array(lo), np.array(hi))
    except ValueError as exc:
        assert str(exc)
        return
    assert not np.isnan(box.lo).any() and (box.lo <= box.hi).all()
    try:
        grown = box.inflate(margin)
    except ValueError as exc:
        assert str(exc)
        return
    assert not np.isnan(grown.lo).any() and grown.contains_box(box)


# --------------------------------------------------------------------------- models


@st.composite
def linear_models(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 2))
    k = draw(st.integers(1, 3))
    el = st.floats(min_value=-10, max_value=10)
    wd = st.floats(min_value=0, max_value=1)

    def ivm(shape):
        lo = np.array(draw(st.lists(el, min_size=int(np.prod(shape)),
                                    max_size=int(np.prod(shape))))).reshape(shape)
        w = np.array(draw(st.lists(wd, min_size=lo.size, max_size=lo.size))).reshape(shape)
        return lo, lo + w

    A, B, c = ivm((n, n)), ivm((n, m)), ivm((n,))
    actions = np.array(draw(st.lists(el, min_size=k * m, max_size=k * m))).reshape(k, m)
    return LinearIntervalModel(*A, *B, *c, actions, 0.1)


@FUZZ
@given(linear_models(), st.data())
def test_linear_model_contains_exact_vertex_successors(model, data):
    n = model.state_dim
    lo = np.array(data.draw(st.lists(st.floats(-100, 100), min_size=n, max_size=n)))
    w = np.array(data.draw(st.lists(st.floats(0, 10), min_size=n, max_size=n)))
    box = Box(lo, lo + w)
    a = data.draw(st.integers(0, model.n_actions - 1))
    out = model.step(box, a)
    # a vertex system and a vertex state, exactly
    pick = data.draw(st.lists(st.booleans(), min_size=n * n + n * model.actions.shape[1] + 2 * n,
                              max_size=n * n + n * model.actions.shape[1] + 2 * n))
    it = iter(pick)

    def vx(lo_, hi_):
        return np.vectorize(lambda x, y: Fraction(y) if next(it) else Fraction(x),
                            otypes=[object])(lo_, hi_)

    A, B, c = vx(model.A_lo, model.A_hi), vx(model.B_lo, model.B_hi), vx(model.c_lo, model.c_hi)
    s = vx(box.lo, box.hi)
    u = [Fraction(x) for x in model.actions[a]]
    for i in range(n):
        v = sum(A[i, j] * s[j] for j in range(n)) + sum(B[i, j] * u[j] for j in range(len(u)))
        v += c[i]
        assert contains(out.lo[i], out.hi[i], v, v)


@settings(FUZZ, max_examples=40)
@given(st.one_of(st.integers(-5, 12), st.floats(allow_nan=True), st.booleans(), st.none(),
                 st.text(max_size=3), st.lists(st.integers(-3, 12), max_size=3)),
       st.integers(0, 4))
@example(9, 4)       # one past the last action
@example(-1, 4)
@example(True, 4)    # a bool is not an action index
def test_model_step_bad_action_or_box_is_named(action, dim):
    model = LinearIntervalModel(np.eye(4), np.eye(4), np.zeros((4, 1)), np.ones((4, 1)),
                                np.zeros(4), np.zeros(4), np.arange(9.0)[:, None], 0.1)
    try:
        box = Box(np.zeros(dim), np.ones(dim))
        out = model.step(box, action)
    except NAMED as exc:
        assert str(exc)
        return
    assert dim == 4 and not np.isnan(out.lo).any()
    a = np.asarray(action)
    assert np.issubdtype(a.dtype, np.integer) and ((0 <= a) & (a < 9)).all()


# --------------------------------------------------------------------------- decide

FILTERS = ("none", "penalty", "fixed-backup", "sherpa", "optisherpa")


@pytest.fixture(scope="module")
def quad():
    import safe_explore.envs  # noqa: F401
    from safe_explore.envs.quadrotor2d import Quadrotor2DEnv

    env = Quadrotor2DEnv(max_steps=50)
    obs, info = env.reset(seed=0)
    return env, obs, info


@st.composite
def rankings(draw):
    return draw(st.one_of(
        st.integers(-3, 12),
        st.lists(st.integers(-3, 12), min_size=0, max_size=12),
        st.lists(st.integers(0, 8), min_size=1, max_size=9, unique=True),
        st.permutations(list(range(9))),
        st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=2),
        st.lists(st.floats(0, 8), min_size=1, max_size=3)))


@st.composite
def states(draw):
    good = st.tuples(st.floats(0.2, 5.8), st.floats(0.2, 3.8), st.floats(-1, 1),
                     st.floats(-1, 1)).map(list)
    return draw(st.one_of(good, good, st.lists(any_float, min_size=0, max_size=6),
                          st.lists(st.floats(-1e6, 1e6), min_size=4, max_size=4)))


@pytest.mark.parametrize("name", FILTERS)
def test_decide_with_arbitrary_states_and_rankings(quad, name):
    from safe_explore.filters import make_filter

    env, obs, info = quad
    filt = make_filter(name, env.safety_spec(), seed=0)
    filt.reset(obs)

    @FUZZ_SLOW if name in ("sherpa", "optisherpa") else FUZZ
    @given(states(), rankings())
    @example([1.0, 1.0, 0.0, 0.0], [0, 0, 1])        # a duplicated action in the ranking
    @example([1.0, 1.0, 0.0, 0.0], [])               # an empty ranking
    @example([1.0, 1.0, 0.0, 0.0], 9)                # one past the last action
    @example([1.0, 1.0, 0.0, 0.0], True)             # a bool is not an action
    @example([1.0, 1.0, 0.0, 0.0], [0.0, 1.0])       # float "indices"
    @example([math.nan, 1.0, 0.0, 0.0], 0)
    @example([math.inf, 1.0, 0.0, 0.0], 0)
    @example([1.0, 1.0, 0.0], 0)                     # a state of the wrong length
    def run(state, proposal):
        filt.handle_info(info)  # a fresh reading before every decision
        try:
            action, dec = filt.decide(np.array(state, dtype=np.float64), proposal)
        except NAMED as exc:
            assert str(exc), "an error without a message"
            return
        assert isinstance(action, int) and 0 <= action < 9
        assert dec.mode in ("approved", "reproposed", "backup", "recovery", "stuck")
        s = np.asarray(state, dtype=np.float64)
        assert s.shape == (4,) and np.isfinite(s).all(), "a bad state was accepted"

    run()
