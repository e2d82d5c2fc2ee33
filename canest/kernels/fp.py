"""Floating-point functions that give the same bits compiled and as Python.

A kernel's results feed least-squares fits downstream (the friction windows) whose iterations end
on tolerances: a last-bit change in an input can move a fit's result by 1e-8. So the compiled
kernels must compute what Python computes, bit for bit, where numba's own version differs:

- :func:`sq`, ``x ** 2``: CPython calls the C library's ``pow``, which is not always the correctly
  rounded ``x * x``; numba (LLVM) turns ``x ** 2`` and ``math.pow(x, 2.0)`` into ``x * x``. Both
  paths here call the C library's ``pow`` (where no C math library is found, the compiled
  squares are LLVM's and may differ in the last bit).
- :func:`hypot` and :func:`hypot4`: CPython's ``math.hypot`` (3.10, 3.11) is its own algorithm (a
  lossless scaling, Dekker's split, compensated sums of the squares and one correction of the
  square root), not the C library's ``hypot`` that numba calls; compiled, it is the same algorithm
  here (as Python, ``math.hypot`` itself on those versions), so both paths give CPython 3.11's
  result.

Matrix products, ``sqrt``, ``exp``, ``cos``, ``sin``, ``asin`` and the LAPACK solves are the same
bits in numpy and in numba (the tests check what the kernels use).
"""
from __future__ import annotations

import math
import sys

from .jit import kernel, when_compiling

_T27 = 134217729.0          # 2**27 + 1: Dekker's split of a double into two 26-bit halves
_POW_SYMBOL = "canest_libm_pow"


def _pow(x, y):
    """The C library's ``pow`` (which CPython's ``x ** y`` and ``math.pow`` call); compiled, a
    call of that same function under a name LLVM does not know (so that it cannot fold
    ``pow(x, 2.0)`` into ``x * x``)."""
    return math.pow(x, y)


def _libm_pow_address():
    import ctypes
    import ctypes.util

    for name in (ctypes.util.find_library("m"), "libm.so.6", "ucrtbase", "msvcrt"):
        if name:
            try:
                return ctypes.cast(ctypes.CDLL(name).pow, ctypes.c_void_p).value
            except (OSError, AttributeError):
                continue
    return None


@when_compiling
def _register_pow():
    import llvmlite.binding as llvm
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic, overload

    addr = _libm_pow_address()
    if addr is None:          # no C math library found: numba's pow (LLVM's, folded)
        @overload(_pow)
        def _pow_numba(x, y):
            return lambda x, y: math.pow(x, y)
        return
    llvm.add_symbol(_POW_SYMBOL, addr)

    @intrinsic
    def _pow_call(typingctx, x, y):
        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
            return builder.call(cgutils.get_or_insert_function(builder.module, fnty,
                                                               _POW_SYMBOL), args)
        return types.float64(types.float64, types.float64), codegen

    @overload(_pow)
    def _pow_libm(x, y):
        return lambda x, y: _pow_call(float(x), float(y))


def _square(x):
    return x ** 2


@kernel(python=_square)
def sq(x):
    """``x ** 2`` as CPython computes it: the C library's ``pow(x, 2.0)``."""
    return _pow(x, 2.0)


@kernel
def _norm_of_tiny(v, big):
    """``big · √(Σ (x / big)²)`` for ``v`` whose largest, ``big``, is subnormal (2**-e would
    overflow): CPython's compensated sum of the squares of the values over the largest."""
    s, c1 = 1.0, 0.0
    for x in v:
        y = x / big
        p = y * y
        old = s
        s += p
        c1 += (old - s) + p
    return big * math.sqrt(s - 1.0 + c1)


@kernel
def _norm_of_scaled(v, scale):
    """``√(Σ (x · scale)²) / scale`` for finite ``v`` scaled losslessly by a power of two: each
    ``x = hi + lo`` (Dekker's split), ``x² = hi² + 2 hi lo + lo²`` summed with compensation (s
    starts at 1.0 so that its rounding is uniform), then one correction of the square root from
    its own exact square — CPython 3.10/3.11's ``math.hypot``."""
    s, c1, c2, c3 = 1.0, 0.0, 0.0, 0.0
    for x in v:
        x = x * scale
        t = x * _T27
        hi = t - (t - x)
        lo = x - hi
        p = hi * hi
        old = s
        s += p
        c1 += (old - s) + p
        p = 2.0 * hi * lo
        old = s
        s += p
        c2 += (old - s) + p
        c3 += lo * lo
    h = math.sqrt(s - 1.0 + (c1 + c2 + c3))
    # the residual Σ x² − h², from h's own exact square
    t = h * _T27
    hi = t - (t - h)
    lo = h - hi
    p = -hi * hi
    old = s
    s += p
    c1 += (old - s) + p
    p = -2.0 * hi * lo
    old = s
    s += p
    c2 += (old - s) + p
    p = -lo * lo
    old = s
    s += p
    c3 += (old - s) + p
    r = s - 1.0 + (c1 + c2 + c3)
    return (h + r / (2.0 * h)) / scale


# as Python, CPython's own hypot where it is this algorithm (the same bits, 20× faster)
@kernel(python=math.hypot if sys.version_info[:2] in ((3, 10), (3, 11)) else None)
def hypot(a, b):
    """``math.hypot(a, b)`` of CPython 3.10 and 3.11, bit for bit."""
    a, b = abs(a), abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if a != a or b != b:
        return math.nan
    big = a if a > b else b
    if big == 0.0:
        return big
    e = math.frexp(big)[1]
    if e < -1023:
        return _norm_of_tiny((a, b), big)
    return _norm_of_scaled((a, b), math.ldexp(1.0, -e))


# as Python, CPython's own hypot where it is this algorithm
@kernel(python=math.hypot if sys.version_info[:2] in ((3, 10), (3, 11)) else None)
def hypot4(a, b, c, d):
    """``math.hypot(a, b, c, d)`` of CPython 3.10 and 3.11, bit for bit: :func:`hypot`'s
    algorithm over four values (not ``hypot(hypot(a, b), hypot(c, d))``, which rounds twice)."""
    v = (abs(a), abs(b), abs(c), abs(d))
    big, nan = 0.0, False
    for x in v:
        if x != x:
            nan = True
        elif x > big:
            big = x
    if math.isinf(big):
        return math.inf
    if nan:
        return math.nan
    if big == 0.0:
        return big
    e = math.frexp(big)[1]
    if e < -1023:
        return _norm_of_tiny(v, big)
    return _norm_of_scaled(v, math.ldexp(1.0, -e))
