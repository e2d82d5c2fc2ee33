"""The shared block averaging of the regression estimators (eq. 3.32, eq. 3.26–3.28, planar)."""
import math

import numpy as np
import pytest

from canest.estimators._common import BlockAverage


def _feed(avg, samples, t0=0.0, dt=0.01):
    out = []
    for k, s in enumerate(samples):
        r = avg.add(t0 + k * dt, s)
        if r is not None:
            out.append(r)
    return out


def test_complete_blocks_give_their_mean():
    avg = BlockAverage(0.1, min_samples=3)
    # 100 Hz ticks, y = k, h = [k, 1]: the first block is ticks 0..10, the tick that closes a
    # block is its last, and the next block is timed from it (ticks 11..20, 21..30)
    samples = [(float(k), np.array([k, 1.0])) for k in range(31)]
    out = _feed(avg, samples)
    assert len(out) == 3
    assert out[0][0] == pytest.approx(np.mean(range(0, 11)))
    np.testing.assert_allclose(out[0][1], [np.mean(range(0, 11)), 1.0])
    assert out[1][0] == pytest.approx(np.mean(range(11, 21)))


def test_one_failed_tick_spoils_its_block_only():
    avg = BlockAverage(0.1, min_samples=3)
    samples = [(1.0, np.array([1.0]))] * 31
    samples[5] = None                       # gated out
    samples[15] = (math.nan, np.array([1.0]))   # non-finite y
    out = _feed(avg, samples)
    assert len(out) == 1                    # blocks 1 and 2 spoiled, block 3 used
    assert out[0][0] == 1.0


def test_too_few_samples_are_not_a_block():
    avg = BlockAverage(0.1, min_samples=4)
    # ticks 0.06 s apart: three samples in the first block, two in the next ones
    assert _feed(avg, [(1.0, np.array([1.0]))] * 10, dt=0.06) == []


def test_clock_step_back_restarts_the_block():
    """A logger clock reset (time 1 h back): blocks close again at once, the partial block of
    the old time base is dropped (before the fix none closed until the clock caught up)."""
    avg = BlockAverage(0.1, min_samples=3)
    before = _feed(avg, [(1.0, np.array([1.0]))] * 25, t0=3600.0)     # 2 blocks, 4 ticks pending
    assert len(before) == 2
    after = _feed(avg, [(2.0, np.array([2.0]))] * 31, t0=0.0)
    assert len(after) == 3                           # as from a fresh start: 0..10, 11..20, 21..30
    assert all(y == pytest.approx(2.0) for y, _ in after)   # nothing of the old blocks mixed in
