"""The estimators' cheaper tick paths give the same bits as the plain definitions they replace.

``benchmarks/tick_outputs.py`` checks the whole chain on every shipped recording; these check the
helpers on arbitrary inputs (NaN, ±inf, -0.0, subnormals, None), where a recording may never go.
"""
import dataclasses
import math

import numpy as np
from hypothesis import given, settings, strategies as st

from canest.estimators._common import estimate, finite
from canest.estimators.base import Estimate, make_estimate
from canest.estimators.rls import RecursiveLeastSquares

floats = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)
maybe = st.one_of(st.none(), floats, st.integers(-3, 3))


def _bits(x):
    return None if x is None else (type(x), np.float64(x).tobytes())


def plain_estimate(name, value, std, valid, t_updated, source):
    """``_common.estimate`` as it was written first (the reference)."""
    std_ok = std is None or math.isnan(std) or (math.isfinite(std) and std >= 0.0)
    ok = bool(valid) and all(x is not None and math.isfinite(x) for x in (value,)) and std_ok
    return Estimate(name, float(value) if value is not None else math.nan,
                    float(std) if std is not None else math.nan, ok, float(t_updated), source)


@given(st.lists(maybe, max_size=5))
def test_finite_is_all_finite_and_not_none(xs):
    assert finite(*xs) is all(x is not None and math.isfinite(x) for x in xs)


@settings(max_examples=500)
@given(maybe, maybe, st.one_of(st.booleans(), st.integers(0, 2)), floats)
def test_estimate_matches_the_plain_definition(value, std, valid, t):
    a = estimate("x_m", value, std, valid, t, "src")
    b = plain_estimate("x_m", value, std, valid, t, "src")
    assert type(a) is Estimate and type(a.valid) is bool and a.valid is b.valid
    for f in ("value", "std", "t_updated"):
        assert _bits(getattr(a, f)) == _bits(getattr(b, f)), f
    assert (a.name, a.source) == (b.name, b.source)


def test_make_estimate_is_the_frozen_dataclass():
    a = make_estimate("v", 1.5, 0.1, True, 2.0, "s")
    b = Estimate("v", 1.5, 0.1, True, 2.0, "s")
    assert a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert dataclasses.asdict(a) == dataclasses.asdict(b)
    try:
        a.value = 2.0
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("make_estimate's Estimate is not frozen")


@given(st.lists(floats, min_size=3, max_size=3))
def test_rls_std_is_sqrt_of_clipped_diagonal(diag):
    r = RecursiveLeastSquares([1.0, 2.0, 3.0], [1.0, 1.0, 1.0])
    r.P = np.diag(diag) + 0.0
    with np.errstate(invalid="ignore"):
        assert r.std().tobytes() == np.sqrt(np.clip(np.diag(r.P), 0.0, None)).tobytes()
