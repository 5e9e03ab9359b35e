import numpy as np
import pytest

from safe_explore.boxes import Box
from safe_explore.interval import Interval, cos, iabs, signed_square, sin, sqr


def _rand_interval(rng, n, scale=3.0):
    a = rng.uniform(-scale, scale, n)
    b = rng.uniform(-scale, scale, n)
    return Interval(np.minimum(a, b), np.maximum(a, b))


def _sample(rng, x: Interval, k):
    return x.lo + rng.random((k, x.lo.size)) * (x.hi - x.lo)


@pytest.mark.parametrize("op", ["add", "sub", "mul", "sqr", "abs", "ssq", "sin", "cos", "mix"])
def test_interval_ops_contain_sampled_results(rng, op):
    n, k = 2000, 50
    x, y = _rand_interval(rng, n, 7.0), _rand_interval(rng, n, 7.0)
    xs, ys = _sample(rng, x, k), _sample(rng, y, k)
    fns = {
        "add": (lambda a, b: a + b), "sub": (lambda a, b: a - b), "mul": (lambda a, b: a * b),
        "sqr": (lambda a, b: sqr(a)), "abs": (lambda a, b: iabs(a)),
        "ssq": (lambda a, b: signed_square(a)), "sin": (lambda a, b: sin(a)),
        "cos": (lambda a, b: cos(a)), "mix": (lambda a, b: 0.1 * a - b * sin(a) + 2.0),
    }
    f = fns[op]
    box = f(x, y)
    vals = f(xs, ys)
    assert np.all(box.lo <= vals) and np.all(vals <= box.hi)
    # corners too (extremes of monotone pieces)
    for cx in (x.lo, x.hi):
        for cy in (y.lo, y.hi):
            v = f(cx, cy)
            assert np.all(box.lo <= v) and np.all(v <= box.hi)


def test_ndarray_times_interval_defers_to_interval():
    x = Interval(np.array([1.0, -1.0]), np.array([2.0, 1.0]))
    out = np.array([2.0, 3.0]) * x
    assert isinstance(out, Interval)
    assert out.lo[0] <= 2.0 and out.hi[1] >= 3.0


def test_sin_cos_extrema_inside_interval():
    x = Interval(np.array([1.0, 3.0]), np.array([2.0, 3.5]))
    assert sin(x).hi[0] == pytest.approx(1.0)  # pi/2 inside [1, 2]
    assert cos(x).lo[1] == pytest.approx(-1.0)  # pi inside [3, 3.5]


def test_box_validation_and_predicates():
    with pytest.raises(ValueError, match="lo > hi"):
        Box(np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="NaN"):
        Box(np.array([np.nan]), np.array([1.0]))
    with pytest.raises(ValueError, match="different shapes"):
        Box(np.zeros(2), np.zeros(3))
    b = Box(np.zeros((3, 2)), np.ones((3, 2)))
    assert b.batch_shape == (3,) and b.dim == 2 and len(b) == 3
    assert b.contains(np.array([0.5, 1.0])).all()
    assert not b.contains(np.array([0.5, 1.0001])).any()
    other = Box(np.array([1.0, 1.0]), np.array([2.0, 2.0]))
    assert b.intersects(other).all()  # closed boxes touching at a corner
    assert np.allclose(b.volume, 1.0)
    assert b[1].batch_shape == ()
    assert b.project([1]).dim == 1
    inner = Box(np.array([0.2, 0.2]), np.array([0.8, 0.8]))
    assert b.contains_box(inner).all() and not inner.contains_box(b[0])
    h = inner.hull(other)
    assert np.allclose(h.lo, [0.2, 0.2]) and np.allclose(h.hi, [2.0, 2.0])
    inflated = Box.from_point(np.zeros(2)).inflate(0.5)
    assert inflated.lo[0] < -0.5 and inflated.hi[0] > 0.5


def test_widen_keeps_infinite_ends_and_overflows_outward_without_a_warning():
    import warnings

    from safe_explore.interval import widen

    big = np.finfo(np.float64).max
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lo, hi = widen(np.array([-np.inf, np.inf, -big, 0.0]),
                       np.array([-np.inf, np.inf, big, 1.0]))
    assert not np.isnan(lo).any() and not np.isnan(hi).any()
    assert lo[0] == -np.inf and hi[0] == -np.inf and lo[1] == np.inf and hi[1] == np.inf
    assert lo[2] == -np.inf and hi[2] == np.inf  # past the largest float: outward to inf
    assert lo[3] < 0.0 < 1.0 < hi[3]
