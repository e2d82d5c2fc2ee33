"""``EstimatorChain.step_block`` (the columnar chain replay runs) against ``EstimatorChain.step``
tick by tick: the same estimate series bit for bit over a shipped recording (as Python and
compiled), blocks cut anywhere; an estimator that raises is counted and the others run on;
estimators that read each other's state are stepped interleaved."""
import math
import struct

import numpy as np
import pytest

from canest.config import load_config
from canest.estimators.base import Estimator
from canest.estimators.blocks import TickBlock, write_block
from canest.estimators.chain import EstimatorChain, default_estimators

from recorded_ticks import ROOT, recording_block


def _bits(x):
    return struct.pack("<d", x) if isinstance(x, float) else x


def _row(e):
    return (e.name, type(e.value), _bits(e.value), _bits(e.std), e.valid, _bits(e.t_updated),
            e.source)


def _block(loaded, name, seconds):
    return recording_block(loaded, name, seconds)


class _Sink:
    def __init__(self):
        self.rows = []

    def write_estimates(self, t, name, ests):
        self.rows += [(_bits(t), name) + _row(e) for e in ests]


def _per_tick(chain, block):
    sink = _Sink()
    for i, t in enumerate(block.t.tolist()):
        for name, ests in chain.step(t, block.inputs(i)):
            if ests:
                sink.write_estimates(t, name, ests)
    return sink.rows


def _in_blocks(chain, block, cuts):
    sink = _Sink()
    rest = block
    for k in cuts + [len(block)]:
        part, rest = rest.split(k - (len(block) - len(rest)))
        write_block(sink, part.t, chain.step_block(part))
    return sink.rows


def test_block_chain_is_the_per_tick_chain_over_a_recording(kernels):
    """An excitation drive (the friction windows and the planner's ramps run) in blocks of
    uneven lengths gives every estimate of every tick, bit for bit, as the per-tick chain, and
    leaves the chain and its estimators where the per-tick chain leaves them."""
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    block = _block(loaded, "excitation_dry", 25.0)
    one = EstimatorChain(default_estimators(loaded))
    many = EstimatorChain(default_estimators(loaded))
    ref = _per_tick(one, block)
    got = _in_blocks(many, block, [1, 700, 701, 1903])
    assert len(ref) > 50 * len(block) and len(got) == len(ref)
    for a, b in zip(ref, got):
        assert a == b
    assert many.steps == one.steps == len(block)
    assert {k: _row(e) for k, e in many.latest.items()} == \
        {k: _row(e) for k, e in one.latest.items()}
    assert many.summary() == one.summary() and not many.failures and not one.failures
    planner = one.estimators[-1].summary()["excitation_planner"]
    assert planner["excitations"] + planner["aborts"] >= 1          # a ramp ran
    assert any(r[1] == "friction" and r[2] == "mu" and r[5] for r in ref)   # μ was fitted
    for a, b in zip(one.estimators, many.estimators):
        assert repr(a.state_dict()) == repr(b.state_dict()), a.name


class _Flaky(Estimator):
    """Publishes its tick count; raises at every third tick."""
    name = "flaky"

    def __init__(self):
        self.n = 0

    def step(self, t, u, upstream):
        self.n += 1
        if self.n % 3 == 0:
            raise RuntimeError("flaky")
        vx = upstream.get("counter")
        return [_est("flaky_n", float(self.n), t), _est("seen", vx.value if vx else -1.0, t)]


class _Counter(Estimator):
    """A block step of its own: publishes 1, 2, 3 … per tick; ``broken`` raises in blocks."""
    name = "counter"

    def __init__(self, broken=False):
        self.n, self.broken = 0, broken

    def step(self, t, u, upstream):
        self.n += 1
        return [_est("counter", float(self.n), t, "counter")]

    def step_block(self, ticks, upstream, on_error=None):
        from canest.estimators.blocks import EstimateBlock
        if self.broken:
            raise ValueError("broken block")
        n = len(ticks)
        data = np.zeros((n, 1, 4))
        data[:, 0, 0] = self.n + 1.0 + np.arange(n)
        data[:, 0, 1], data[:, 0, 2], data[:, 0, 3] = math.nan, 1.0, ticks.t
        self.n += n
        return EstimateBlock(self.name, ("counter",), data)


class _Follower(Estimator):
    """Reads the state of an estimator after it in the chain (as friction follows the planner)."""
    name = "follower"

    def __init__(self, leader):
        self.leader = leader

    def step(self, t, u, upstream):
        return [_est("leader_n", float(self.leader.n), t)]

    def coupled(self):
        return (self.leader,)


def _est(name, v, t, source="test"):
    from canest.estimators.base import Estimate
    return Estimate(name, v, math.nan, True, t, source)


def _ticks(n):
    t = 0.01 * np.arange(n)
    return TickBlock(t, ("speed",), np.ones((n, 1)), np.ones((n, 1), np.int8), np.zeros((n, 1)))


def test_an_estimator_raising_in_a_block_is_counted_and_the_others_run_on(caplog):
    """Tick by tick an estimator that raises publishes nothing at that tick and is counted once
    a tick (as ``step`` counts it); a block step that raises publishes nothing over the block
    and counts each of its ticks; the estimators after them run on every tick."""
    block = _ticks(30)
    ref = EstimatorChain([_Counter(), _Flaky()])
    rows = _per_tick(ref, block)
    chain = EstimatorChain([_Counter(), _Flaky()])
    assert _in_blocks(chain, block, [10, 11]) == rows
    assert chain.failures == ref.failures == {"flaky": 10}
    assert chain.latest["flaky_n"].value == 29.0 and chain.latest["seen"].value == 29.0

    broken = EstimatorChain([_Counter(broken=True), _Flaky()])
    sink = _Sink()
    write_block(sink, block.t, broken.step_block(block))
    assert broken.failures == {"counter": 30, "flaky": 10}
    assert {r[1] for r in sink.rows} == {"flaky"} and len(sink.rows) == 2 * 20
    assert all(r[2] != "seen" or r[4] == _bits(-1.0) for r in sink.rows)  # no counter upstream
    assert "estimator counter failed" in caplog.text and broken.steps == 30


def test_coupled_estimators_step_interleaved():
    """An estimator that reads a later one's state sees it as of the previous tick in a block
    too: the chain steps the two (and those between) tick by tick."""
    leader = _Counter()
    follower = _Follower(leader)
    chain = EstimatorChain([follower, leader])
    assert chain._groups() == [([follower, leader], False)]
    ref_leader = _Counter()
    ref = EstimatorChain([_Follower(ref_leader), ref_leader])
    block = _ticks(12)
    assert _in_blocks(chain, block, [5]) == _per_tick(ref, block)
    assert [g[1] for g in EstimatorChain([_Counter(), _Flaky(), _Flaky()])._groups()] == \
        [True, False]


def test_default_chain_groups_friction_with_the_planner():
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    chain = EstimatorChain(default_estimators(loaded))
    groups = [[e.name for e in g] for g, _own in chain._groups()]
    assert any("friction" in g and "excitation" in g for g in groups)


def test_the_table_sink_takes_blocks_as_the_per_tick_estimates():
    """``canest.replay``'s tables: fed blocks (the block steps' estimates read as tuples) they
    are the tables of the per-tick chain's estimates."""
    pytest.importorskip("pandas")
    from canest.api.sink import TableSink
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    block = _block(loaded, "mixed_light", 8.0)
    one, per_tick = EstimatorChain(default_estimators(loaded)), TableSink(loaded)
    for i, t in enumerate(block.t.tolist()):
        for name, ests in one.step(t, block.inputs(i)):
            if ests:
                per_tick.write_estimates(t, name, ests)
    many, blocks = EstimatorChain(default_estimators(loaded)), TableSink(loaded)
    first, rest = block.split(300)
    for part in (first, rest):
        write_block(blocks, part.t, many.step_block(part))
    a, b = per_tick.estimates.frame(), blocks.estimates.frame()
    assert list(a.columns) == list(b.columns) and len(a) == len(block)
    assert a.equals(b)
