"""Helpers the parameter estimators' kernels share: scalar access that is fast as Python too,
numpy's own summation, block averages of regression samples, and sealed estimates.

- :func:`scalars`: a kernel reads and writes its vectors of scalars (options, state, inputs)
  through it. Compiled it is the array itself; as Python it is the array's values as a list of
  Python floats, whose element access and arithmetic cost a fraction of numpy scalars'. A kernel
  that writes to such a list copies it back (``a[:] = s``, compiled a copy onto itself). As
  Python a kernel takes a tick's inputs as lists too (:class:`TickLists`): filling arrays
  would cost more than the kernel's arithmetic.
- :func:`pairwise_sum`: ``numpy.add.reduce`` of a vector, what ``numpy.mean`` sums: blocks of
  up to 128 values summed with eight accumulators, longer ones split in halves at a multiple of
  8 (numpy's ``pairwise_sum``); numba's own sum is a plain loop.
- :func:`block_add`: :class:`canest.estimators._common.BlockAverage` over arrays: the ticks of a
  block (``block_s``) averaged into one regression sample, the block used only if every tick in
  it gave a sample and it has ``min_samples`` of them.
- :func:`sealed`: an estimate's valid flag as :func:`canest.estimators._common.estimate` sets it.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel

_INF = math.inf
_isfinite = math.isfinite
_PW_BLOCK = 128        # numpy's PW_BLOCKSIZE

# a block average's scalars, at ``sf[at + B_*]``: when the block started (NaN: none yet), the
# samples in it, whether every tick so far gave one (1.0) or not (0.0)
B_T0, B_N, B_OK, N_B = range(4)


def _tolist(a):
    return a if type(a) is list else a.tolist()


@kernel(python=_tolist)
def scalars(a):
    """``a`` for element access: the array compiled, its values as a list as Python (a list
    as it is)."""
    return a


def _add_reduce(a, n):
    return np.add.reduce(a[:n])


@kernel
def _pairwise_leaf(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]``, ``n ≤ 128``."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


# as Python, numpy's own reduction (the same bits, tests/test_kernels_rls.py)
@kernel(python=_add_reduce)
def pairwise_sum(a, n):
    """``numpy.add.reduce(a[:n])``: numpy's pairwise summation, its recursion as a stack of the
    halves still to sum (each frame: start, length, the left half's sum once it is known)."""
    if n <= _PW_BLOCK:
        return _pairwise_leaf(a, 0, n)
    los, ns = np.empty(64, np.int64), np.empty(64, np.int64)
    left, has_left = np.empty(64), np.zeros(64, np.bool_)
    los[0], ns[0], depth = 0, n, 0
    while True:
        m = ns[depth]
        if m > _PW_BLOCK:                 # split: the left half first
            h = m // 2
            h -= h % 8
            los[depth + 1], ns[depth + 1] = los[depth], h
            has_left[depth + 1] = False
            depth += 1
            continue
        val = _pairwise_leaf(a, los[depth], m)
        depth -= 1
        while depth >= 0 and has_left[depth]:   # both halves known: their sum up the stack
            val = left[depth] + val
            depth -= 1
        if depth < 0:
            return val
        left[depth], has_left[depth] = val, True
        h = ns[depth] // 2
        h -= h % 8                       # then the right half of that frame
        los[depth + 1], ns[depth + 1] = los[depth] + h, ns[depth] - h
        has_left[depth + 1] = False
        depth += 1


@kernel
def block_mean(blk, n, mean):
    """``mean`` ← the mean of the rows ``blk[:n]`` as ``numpy.mean`` gives it: the first column
    (``y``) by :func:`pairwise_sum`, the others (``h``) summed row after row (numpy's reduction
    over the first axis)."""
    mean[0] = pairwise_sum(blk[:, 0], n) / n
    s = blk[0, 1:].copy()
    for i in range(1, n):
        s = s + blk[i, 1:]
    mean[1:] = s / n


@kernel
def block_add(t, sf, at, blk, smp, has, block_s, min_samples, mean):
    """Add this tick's sample ``smp`` (``y``, then ``h``; ``has`` False or a non-finite ``y``:
    the tick failed the gate) to the block whose scalars are at ``sf[at:]`` and rows in ``blk``.
    Returns True when a complete, usable block ends here, its mean in ``mean``. A clock that
    stepped back restarts the block. ``blk`` must have a row free (the caller grows it)."""
    t0 = sf[at + B_T0]
    if not _isfinite(t0) or t < t0:
        sf[at + B_T0], sf[at + B_N], sf[at + B_OK] = t, 0.0, 1.0
    if has and _isfinite(smp[0]):
        if sf[at + B_OK] != 0.0:      # a spoiled block's samples are never averaged
            k = int(sf[at + B_N])
            blk[k, :] = smp
            sf[at + B_N] = k + 1.0
    else:
        sf[at + B_OK] = 0.0
    if t - sf[at + B_T0] < block_s - 1e-9:
        return False
    n = int(sf[at + B_N])
    done = sf[at + B_OK] != 0.0 and n >= min_samples
    if done:
        block_mean(blk, n, mean)
    sf[at + B_T0], sf[at + B_N], sf[at + B_OK] = t, 0.0, 1.0
    return done


def block_rows(block_s: float) -> int:
    """Rows of a block's buffer: its ticks at 1 kHz (:func:`grow_block` beyond)."""
    return max(16, int(block_s * 1000.0) + 2)


def grow_block(blk: np.ndarray, n: float) -> np.ndarray:
    """``blk``, twice as long when its ``n`` rows fill it (a tick rate above what it was sized
    for)."""
    if n < blk.shape[0]:
        return blk
    out = np.zeros((2 * blk.shape[0], blk.shape[1]))
    out[:blk.shape[0]] = blk
    return out


@kernel
def sealed(value, std, ok):
    """Whether an estimate of this value and std may be valid: never with a non-finite value,
    nor with an infinite or negative std (a NaN std: none defined)."""
    return bool(ok) and -_INF < value < _INF and (std != std or (std >= 0.0 and std != _INF))


def _same_bytes(a, b):
    return a.tobytes() == b.tobytes()


# as Python, the bytes compared at once
@kernel(python=_same_bytes)
def same_bits(a, b):
    """Whether the float64 vectors ``a`` and ``b`` hold the same bits (NaN equal to itself,
    -0.0 not to 0.0): what a cache of results on their inputs compares."""
    ai, bi = a.view(np.int64), b.view(np.int64)
    for i in range(ai.shape[0]):
        if ai[i] != bi[i]:
            return False
    return True


# ---- the tick's inputs: ``vals``, ``valid`` (1 valid, 0 not, -1 not mapped), ``ages`` over an
# estimator's roles (TickInputs.fill); ``up`` the upstream estimates (fill_upstream)
@kernel
def get(vals, valid, i, default):
    """``TickInputs.get``: the value of input ``i``, ``default`` where it is not valid or NaN."""
    if valid[i] == 1:
        v = vals[i]
        return v if v == v else default
    return default


@kernel
def motor_torque(vals, valid, i, front, rear, ice):
    """:func:`canest.estimators._common.motor_torque` of input ``i``: 0 without that motor, NaN
    where its torque is not valid or the drive torque is unknown (no motor torque mapped, or an
    engine torque beside them)."""
    if valid[ice] != -1 or not (valid[front] != -1 or valid[rear] != -1):
        return math.nan
    return get(vals, valid, i, math.nan) if valid[i] != -1 else 0.0


class TickLists:
    """A tick's inputs for a kernel: ``vals`` and ``valid`` over ``roles``, ``ages`` over the
    first ``n_ages`` of them, ``up`` over the upstream ``names`` — arrays while ``kernel`` runs
    compiled, lists while it runs as Python."""

    __slots__ = ("kernel", "roles", "names", "aged", "_arrays", "_lists")

    def __init__(self, kernel, roles, names, n_ages: int):
        self.kernel, self.roles, self.names = kernel, tuple(roles), tuple(names)
        self.aged = self.roles[:n_ages]
        n, m = len(self.roles), 3 * len(self.names)
        self._arrays = (np.empty(n), np.empty(n, dtype=np.int8), np.empty(n_ages), np.empty(m))
        self._lists = ([0.0] * n, [0] * n, [0.0] * n_ages, [0.0] * m)

    def fill(self, u, upstream) -> tuple:
        """``(vals, valid, ages, up)`` of this tick (as :meth:`TickInputs.fill` and
        :func:`fill_upstream` fill them; ``up`` as it was with ``upstream`` None)."""
        vals, valid, ages, up = self._lists if self.kernel.runs_python else self._arrays
        values, ok, age = u._values, u._valid.get, u._age.get
        vals[:] = [values.get(r, math.nan) for r in self.roles]
        valid[:] = [(1 if ok(r, False) else 0) if r in values else -1 for r in self.roles]
        ages[:] = [age(r, math.inf) for r in self.aged]
        if upstream is not None:
            fill_upstream(upstream, self.names, up)
        return vals, valid, ages, up

    def fill_upstream(self, upstream) -> None:
        """The upstream estimates of this tick into the ``up`` :meth:`fill` returned."""
        fill_upstream(upstream, self.names,
                      self._lists[3] if self.kernel.runs_python else self._arrays[3])


def fill_upstream(upstream, names, out) -> None:
    """``out`` (3 per name): each upstream estimate's value, std and 1 (valid), 0 (not) or -1
    (none of that name)."""
    get_ = upstream.get
    row = []
    for name in names:
        e = get_(name)
        if e is None:
            row += (math.nan, math.nan, -1.0)
        else:
            row += (e.value, e.std, 1.0 if e.valid else 0.0)
    out[:] = row


@kernel
def up_valid(up, i):
    """Upstream estimate ``i`` is there and valid."""
    return up[3 * i + 2] == 1.0


@kernel
def up_there(up, i):
    """Upstream estimate ``i`` is there (valid or not)."""
    return up[3 * i + 2] != -1.0
