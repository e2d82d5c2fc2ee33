"""The seatbelt and planar inertia estimators' block steps against their per-tick ``step``: over
a shipped drive with cornering and occupancy changes (the upstream estimates those of the whole
chain), as Python and compiled, blocks cut anywhere, every estimate of every tick bit for bit and
the state after the same; and the seatbelt method's recomputation ticks (belts, the mass
source, the update period, a clock that steps back, a computation that raises) in a block as
tick by tick."""
import math

import numpy as np
import pytest

from canest.config import load_config
from canest.estimators.base import Estimator
from canest.estimators.blocks import EstimateBlock, TickBlock, UpstreamBlocks
from canest.estimators.chain import EstimatorChain, default_estimators
from canest.estimators.seatbelt import PlanarInertiaEstimator, SeatbeltInertiaEstimator

from recorded_ticks import ROOT
from test_chain_blocks import _bits, _block, _row


def _part(up_blocks, a, b):
    """The upstream estimate blocks of ticks ``a:b``."""
    up = UpstreamBlocks(b - a)
    for blk in up_blocks:
        up.add(EstimateBlock(blk.source, blk.names, blk.data[a:b]))
    return up


def _stepped(est, ticks, up_blocks, cuts, block_step, errors):
    """Each tick's estimates (rows) of ``est`` stepped over ``ticks`` cut at ``cuts``: by its own
    block step, or (``block_step`` False) by :meth:`Estimator.step_block`, its ``step`` tick by
    tick."""
    rows, a = [], 0
    for b in cuts + [len(ticks)]:
        part = TickBlock(ticks.t[a:b], ticks.roles, ticks.values[a:b], ticks.valid[a:b],
                         ticks.ages[a:b])
        up = _part(up_blocks, a, b)
        on_error = lambda e, t: errors.append(t)  # noqa: E731
        if block_step:
            out = est.step_block(part, up, on_error)
        else:
            out = Estimator.step_block(est, part, up, on_error)
        for i in range(b - a):
            rows.append([_row(e) for e in out.estimates(i) or ()])   # None, []: nothing
        a = b
    return rows


@pytest.fixture(scope="module")
def drive():
    """60 s of the cornering drive (belts buckled and unbuckled, turns) as one block, and the
    chain's estimate blocks over it."""
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    block = _block(loaded, "cornering_occupancy", 60.0)
    return loaded, block, EstimatorChain(default_estimators(loaded)).step_block(block)


def _state(est):
    if isinstance(est, PlanarInertiaEstimator):
        return (repr([a.tolist() for a in est.rls.arrays()]), est._sf.tolist(),
                est._keys.tobytes(), [_row(e) for e in est._last])
    return (est._key, _bits(est._t_calc), repr(est._cached), [_row(e) for e in est._last])


@pytest.mark.parametrize("cls,upto", [(SeatbeltInertiaEstimator, 3),
                                      (PlanarInertiaEstimator, 5)])
def test_block_step_is_the_per_tick_step_over_a_drive(kernels, drive, cls, upto):
    """Every estimate of every tick, bit for bit, and the state after: the block step over
    blocks of uneven lengths against ``step`` tick by tick over the same upstream estimates
    (the chain's before it); the drive exercises both (the planar RLS updates, the seatbelt
    method recomputes on belt changes, a new mass source and its update period)."""
    loaded, block, chain_blocks = drive
    up = chain_blocks[:upto]
    assert [b.source for b in chain_blocks][upto] == cls.name
    one, many = cls(loaded), cls(loaded)
    ref = _stepped(one, block, up, [], False, [])
    got = _stepped(many, block, up, [1, 512, 513, 2100, 4096], True, [])
    assert len(got) == len(ref) == len(block)
    for i, (a, b) in enumerate(zip(ref, got)):
        assert a == b, i
    assert _state(many) == _state(one)
    assert many.summary() == one.summary()
    if cls is PlanarInertiaEstimator:
        assert many.rls.n_updates > 100 and math.isfinite(many.t_learned)
    else:
        assert len({r[0][2] for r in ref}) > 20          # recomputed, with new values
    # and the chain's own block of it is the same
    mine = [[_row(e) for e in chain_blocks[upto].estimates(i)] for i in range(len(block))]
    assert mine == got


def _seatbelt_ticks(est, n=400):
    """Ticks at 100 Hz with the belts changing, one going NaN while unbuckled, the clock
    stepping back, and a mass estimate coming and going (published, invalid, missing, with no
    std)."""
    roles = list(est.optional_inputs)
    rng = np.random.default_rng(7)
    t = 100.0 + 0.01 * np.arange(n)
    t[250:] -= 1.7                                      # a logger's clock reset
    vals = np.zeros((n, len(roles)))
    vals[:, 0] = 1.0
    vals[60:180, 1] = 1.0
    vals[200:, 2] = math.nan                            # unbuckled, then no reading at all
    valid = np.ones((n, len(roles)), np.int8)
    valid[300:330, 3] = 0
    mass = np.empty((n, 1, 4))
    mass[:, 0, 0] = 1900.0 + 40.0 * rng.standard_normal(n)
    mass[:, 0, 1] = 12.0
    mass[:, 0, 2] = 1.0
    mass[:, 0, 3] = t
    mass[:30, 0, 2] = -1.0                              # not yet published
    mass[120:140, 0, 2] = 0.0                           # invalid
    mass[220:240, 0, 1] = math.nan                      # valid, no std
    mass[340:345, 0, 0] = math.inf                      # "valid" with an infinite value
    return (TickBlock(t, roles, vals, valid, np.zeros((n, len(roles)))),
            [EstimateBlock("inertial", ("mass_kg",), mass)])


def test_seatbelt_recomputes_in_a_block_where_step_does(demo_config_path):
    """Synthetic ticks (belts, the mass source, the period, a clock reset): the block step's
    estimates and state are those of ``step`` tick by tick, blocks cut anywhere."""
    loaded = load_config(demo_config_path)
    one, many = SeatbeltInertiaEstimator(loaded), SeatbeltInertiaEstimator(loaded)
    ticks, up = _seatbelt_ticks(one)
    calls = []
    compute = many._compute
    many._compute = lambda *a: calls.append(1) or compute(*a)
    ref = _stepped(one, ticks, up, [], False, [])
    got = _stepped(many, ticks, up, [3, 99, 100, 251, 399], True, [])
    assert got == ref
    assert _state(many) == _state(one)
    assert 12 < len(calls) < 60                      # a recomputation a few ticks, not each
    assert not all(r[0][4] for r in ref) and any(r[0][4] for r in ref)


def test_seatbelt_block_step_where_the_computation_raises(demo_config_path):
    """A computation that raises publishes nothing at that tick and is reported (``on_error``),
    and the next tick tries again: as the chain's tick-by-tick step does; without ``on_error``
    the exception propagates."""
    loaded = load_config(demo_config_path)
    ests = SeatbeltInertiaEstimator(loaded), SeatbeltInertiaEstimator(loaded)
    ticks, up = _seatbelt_ticks(ests[0], 200)
    for est in ests:
        compute = est._compute

        def flaky(m_hat, sm, buckled, compute=compute):
            if buckled[1] and m_hat > 1900.0:     # the second seat's belt buckled
                raise FloatingPointError("flaky")
            return compute(m_hat, sm, buckled)
        est._compute = flaky
    errs_ref, errs = [], []
    ref = _stepped(ests[0], ticks, up, [], False, errs_ref)
    got = _stepped(ests[1], ticks, up, [50, 61, 62], True, errs)
    assert got == ref and errs == errs_ref and 20 < len(errs) < 100
    assert _state(ests[1]) == _state(ests[0])
    fresh = SeatbeltInertiaEstimator(loaded)
    fresh._compute = ests[0]._compute
    with pytest.raises(FloatingPointError):
        fresh.step_block(ticks, _part(up, 0, len(ticks)))
