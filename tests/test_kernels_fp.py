"""canest.kernels.fp: the floating-point functions whose compiled results are Python's bits."""
import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from canest.kernels import fp

_floats = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1e-300, 1e-300) | \
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308])


def _same(a, b):
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))


@settings(max_examples=400, deadline=None)
@given(_floats)
def test_sq_is_pythons_square(x):
    try:
        want = x ** 2
    except OverflowError:    # Python raises; the compiled square is inf
        assert fp.sq.compiled()(x) == math.inf
        return
    for fn in (fp.sq.__wrapped__, fp.sq.py, fp.sq.compiled()):
        assert _same(fn(x), want), (x, fn(x), want)


@pytest.mark.skipif(sys.version_info[:2] not in ((3, 10), (3, 11)),
                    reason="math.hypot's algorithm of CPython 3.10 and 3.11")
@settings(max_examples=400, deadline=None)
@given(_floats, _floats)
def test_hypot_is_pythons(a, b):
    for fn in (fp.hypot.__wrapped__, fp.hypot.py, fp.hypot.compiled()):
        assert _same(fn(a, b), math.hypot(a, b)), (a, b, fn(a, b), math.hypot(a, b))


def test_numbas_own_square_and_hypot_differ_from_pythons():
    """Why fp exists: over 20,000 normal samples numba's x ** 2 and math.hypot give other bits
    than CPython's at least once (a test that fails when they stop to)."""
    from numba import njit

    nb_sq = njit(lambda x: x ** 2)
    nb_hypot = njit(lambda a, b: math.hypot(a, b))
    xs = np.random.default_rng(0).normal(size=(20000, 2)).tolist()
    assert any(nb_sq(a) != a ** 2 for a, _ in xs)
    assert any(nb_hypot(a, b) != math.hypot(a, b) for a, b in xs)
