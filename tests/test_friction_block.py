"""Friction and the excitation planner stepped over blocks (canest.estimators.friction_block,
ExcitationPlanner.step_rows, the kernel canest.kernels.planner.step_rows): bit for bit the
per-tick steps over the shipped excitation drives (where the windows are fitted and the planner
ramps), as Python and compiled, blocks cut anywhere, the state they leave the same; the block's
axle signals against the per-tick ones and against hand-computed values; the kernel loop's
stops and the distance it integrates."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from canest.config import load_config
from canest.control.planner import ExcitationPlanner
from canest.estimators.blocks import EstimateBlock, TickBlock, UpstreamBlocks, step_ticks
from canest.estimators.chain import EstimatorChain, default_estimators
from canest.estimators.friction import FrictionEstimator
from canest.estimators.friction_block import BlockSignals
from canest.estimators.friction_windows import axle_signals, opposite, passive_ref
from canest.kernels import jit, planner as K, planner_layout as L

from recorded_ticks import ROOT, recording_block

DRIVES = ("excitation_dry", "excitation_wet", "excitation_snow")


@pytest.fixture(scope="module")
def loaded():
    return load_config(ROOT / "config" / "demo-ev.toml")


def _ticks(loaded, name, seconds):
    return recording_block(loaded, name, seconds)


@pytest.fixture(scope="module")
def drives(loaded):
    return {name: _ticks(loaded, name, 30.0) for name in DRIVES}


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _pair(loaded):
    """The chain's estimators before friction (stepped in blocks), friction and its planner."""
    es = default_estimators(loaded)
    return EstimatorChain(es[:-2]), es[-2], es[-1]


def _segments(block, cuts):
    rest = block
    for k in cuts + [len(block)]:
        part, rest = rest.split(k - (len(block) - len(rest)))
        yield part


def _upstream(front, part):
    up = UpstreamBlocks(len(part))
    for b in front.step_block(part):
        up.add(b)
    return up


def _state(fr: FrictionEstimator, pl: ExcitationPlanner) -> str:
    w = fr._win
    win = None if w is None else {k: getattr(w, k) for k in w.__slots__}
    return repr((fr._pre, win, fr._t_last, fr.records, fr._latest, fr.shape_info, fr.shape_count,
                 [(r.tolist(), k, s, sc) for r, k, s, sc in fr.window_data],
                 vars(fr.pitch), [(e.name, e.value, e.std, e.valid, e.t_updated) for e in fr._out],
                 [np.asarray(a, dtype=float).tolist() for a in (pl._sf, pl._hist, pl._g)],
                 pl.attempts, pl.counts,
                 pl.published(), pl.summary()))


def _run_pair(loaded, block, cuts, coupled: bool):
    """The pair over ``block`` in parts: per tick (step_ticks, as the per-tick chain) or by
    friction's coupled block step; the data of each and the state left."""
    front, fr, pl = _pair(loaded)
    out = {"friction": [], "excitation": []}
    for part in _segments(block, cuts):
        up = _upstream(front, part)
        blocks = fr.step_coupled_block(part, up) if coupled else step_ticks([fr, pl], part, up)
        for b in blocks:
            assert b.names == blocks[0].names or b.source == "excitation"
            out[b.source].append(b.data)
    return {k: np.concatenate(v) for k, v in out.items()}, _state(fr, pl), fr, pl


@pytest.mark.parametrize("name", DRIVES)
def test_the_pair_in_blocks_is_the_pair_per_tick(loaded, drives, kernels, name):
    """Every estimate of friction and the planner over an excitation drive, in blocks cut
    anywhere (through the windows too), bit for bit as the per-tick steps, and the state they
    leave (the window, the pre-trigger buffer, the pitch integrator, the fits, the planner's
    state and attempts) the same."""
    block = drives[name]
    cuts = [1, 611, 612, 1000, 1700, 2300]          # windows open at ≈ 6 s and ≈ 21 s
    ref, ref_state, fr, pl = _run_pair(loaded, block, cuts, coupled=False)
    got, got_state, _, _ = _run_pair(loaded, block, cuts, coupled=True)
    for k in ref:
        assert ref[k].shape == got[k].shape and _bits(ref[k]) == _bits(got[k]), k
    assert got_state == ref_state
    assert sum(r["valid"] for r in fr.records) >= 2 and pl.attempts        # windows fitted


def test_compiled_block_is_the_python_block(loaded, drives):
    """The coupled block step compiled (the planner's rows in one compiled loop) gives the bits
    of the same step as Python, on arrays and on lists (``CANEST_JIT=off``'s planner)."""
    if jit.mode() != "auto":
        pytest.skip("CANEST_JIT chooses the kernels for the whole process")
    block = drives["excitation_dry"]
    cuts = [700, 1903]
    py, py_state, _, _ = _run_pair(loaded, block, cuts, coupled=True)
    jit.use_compiled()
    try:
        assert K.step_rows.compiled() is not None
        on, on_state, _, _ = _run_pair(loaded, block, cuts, coupled=True)
    finally:
        jit.use_python()
    assert all(_bits(py[k]) == _bits(on[k]) for k in py) and on_state == py_state
    import os
    os.environ["CANEST_JIT"] = "off"
    try:
        lists, lists_state, _, pl = _run_pair(loaded, block, cuts, coupled=True)
    finally:
        os.environ["CANEST_JIT"] = "auto"
    assert isinstance(pl._sf, list)
    assert all(_bits(py[k]) == _bits(lists[k]) for k in py) and lists_state == py_state


def test_block_signals_are_the_per_tick_axle_signals(loaded, drives):
    """:class:`BlockSignals` of a recording's block: each tick's signals as
    :func:`axle_signals` reads them from that tick's inputs and upstream, and ``opens`` where
    the per-tick tests open an excitation or a passive window."""
    block = drives["excitation_wet"]
    front, fr, _ = _pair(loaded)
    up = _upstream(front, block)
    sig = BlockSignals(fr.vc, fr.opt, block, up)
    o = fr.opt
    opened = 0
    for i in range(len(block)):
        s = axle_signals(fr.vc, block.inputs(i), up.tick(i))
        assert repr(sig.at(i)) == repr(s), i
        moving = s.ok and math.isfinite(s.v) and abs(s.v) >= o["min_speed_mps"]
        excite = (moving and abs(s.a_x - s.beta) < o["max_accel_mps2"]
                  and (opposite(s, 0, o) or opposite(s, 1, o)))
        passive = (moving and max(s.util) >= o["passive_util_on"]
                   and passive_ref(s, 0 if s.util[0] >= s.util[1] else 1, o))
        assert bool(sig.opens[i]) == (excite or passive), i
        opened += bool(excite)
    assert opened > 100


def _hand_block(fr, rows):
    """A block of ticks from hand-set values: per tick (wheel speeds rad/s, a_x, rear brake
    pressure Pa, fx per wheel N, fz per wheel N, v̂ m/s)."""
    roles = [f"wheel_speed_{w}" for w in ("fl", "fr", "rl", "rr")] + ["accel_x",
                                                                     "brake_pressure_rl"]
    n = len(rows)
    vals = np.array([list(r[0]) + [r[1], r[2]] for r in rows], dtype=float)
    ticks = TickBlock(0.01 * np.arange(n), roles, vals, np.ones((n, len(roles)), np.int8),
                      np.zeros((n, len(roles))))
    names = [f"fx_{w}_n" for w in ("fl", "fr", "rl", "rr")] + \
        [f"fz_{w}_n" for w in ("fl", "fr", "rl", "rr")] + ["vx_mps"]
    data = np.zeros((n, len(names), 4))
    for i, r in enumerate(rows):
        data[i, :, 0] = list(r[3]) + list(r[4]) + [r[5]]
        data[i, :, 1] = 10.0
        data[i, :, 2] = np.isfinite(data[i, :, 0])
        data[i, :, 3] = ticks.t[i]
    up = UpstreamBlocks(n)
    up.add(EstimateBlock("hand", names, data))
    return BlockSignals(fr.vc, fr.opt, ticks, up)


def test_block_signals_of_hand_built_ticks(loaded):
    """Hand-computed: the axle forces and loads are the wheels' sums, ω R the axle's mean wheel
    speed times R, the utilization |F|/F_z; an axle driven against the other opens an
    excitation, a braking rear axle without a force estimate (pressure 1 bar) is the other of a
    brake-held one, a well-used front axle with a freely rolling rear a passive window, and one
    axle alone, lightly used, nothing."""
    fr = FrictionEstimator(loaded)
    R = fr.vc.R
    v = 30.0 * R
    sig = _hand_block(fr, [
        ((30.3, 30.3, 30.0, 30.0), 0.1, 0.0, (1000, 1000, -900, -1100), (4e3, 4e3, 3.5e3, 3.5e3),
         v),
        ((30.3, 30.3, 30.0, 30.0), 0.1, 1e5, (800, 800, math.nan, math.nan), (4e3,) * 4, v),
        ((30.3, 30.1, 30.0, 30.0), 1.5, 0.0, (700, 900, 50, 50), (4e3, 4e3, 3.5e3, 3.5e3), v),
        ((30.0, 30.0, 30.0, 30.0), 0.0, 0.0, (100, 100, 0, 0), (4e3,) * 4, v)])
    c = sig.cols
    assert c["F0"][0] == 2000.0 and c["F1"][0] == -2000.0 and c["Fz1"][0] == 7000.0
    assert c["u0"][0] == 0.25 and c["u1"][0] == pytest.approx(2000 / 7000, rel=1e-15)
    assert c["wr0"][2] == pytest.approx(30.2 * R, rel=1e-15) and c["wr1"][2] == 30.0 * R
    assert not c["ax1"][1] and c["b1"][1] and not c["b1"][0]
    assert c["sF0"][0] == 20.0 and c["m"][0] == fr.vc.m and c["beta"][0] == 0.0
    assert sig.opens.tolist() == [True, True, True, False]
    s = sig.at(2)       # a_x 1.5: no excitation, but front util 0.2 with a free rear: passive
    assert not opposite(s, 0, fr.opt) and passive_ref(s, 0, fr.opt)


def test_step_rows_stops_where_a_tick_needs_python_and_integrates_the_distance(loaded, drives):
    """The kernel loop returns ``2 i + 1`` at the tick that needs a plan, ``2 i`` at one with
    events, ``2 n`` past the last: the ticks the per-tick planner plans and records events at.
    Disabled, over 50 ticks at 10 m/s it runs through, IDLE with zero requests, the distance
    travelled v·dt summed over the 49 intervals."""
    pl = ExcitationPlanner(loaded, enabled=False)
    n = 50
    ticks = TickBlock(0.01 * np.arange(n), ("accel_x",), np.zeros((n, 1)),
                      np.ones((n, 1), np.int8), np.zeros((n, 1)))
    up = UpstreamBlocks(n)
    vx = np.zeros((n, 1, 4))
    vx[:, 0] = [10.0, 0.1, 1.0, 0.0]
    up.add(EstimateBlock("velocity", ("vx_mps",), vx))
    rows = pl.block_rows(ticks, up)
    assert K.step_rows(rows.ts, 0, n, pl._sf, pl._hist, pl._g, pl._prm, rows.vals, rows.valid,
                       rows.ages, rows.up, pl._plan_arr, pl._vout, rows.outs) == 2 * n
    assert pl.distance_m == pytest.approx(10.0 * 0.01 * (n - 1), rel=1e-12)
    assert np.all(np.asarray(rows.outs) == [0.0, 0.0, 0.0, float(L.IDLE), 0.0, 0.0, 0.0])

    block = drives["excitation_dry"]
    front, fr, pl = _pair(loaded)
    up = _upstream(front, block)
    want, step, tick = [], K.step, pl.step

    def per_tick(t, u, upstream):           # the per-tick planner's plans and events
        seen = []
        K.step = lambda *a: seen.append(step(*a)) or seen[-1]
        out = tick(t, u, upstream)
        i = len(want)
        want.append(2 * i + 1 if seen[0] else 2 * i if pl._sf[L.N_EV] else None)
        return out
    pl.step = per_tick
    try:
        step_ticks([fr, pl], block, up)
    finally:
        K.step = step
    want = [w for w in want if w is not None]
    front, fr, pl = _pair(loaded)
    got, loop = [], K.step_rows

    def spy(*a):
        r = loop(*a)
        if r != 2 * a[2]:
            got.append(r)
        return r
    spy.runs_python = loop.runs_python
    K.step_rows = spy
    try:
        fr.step_coupled_block(block, _upstream(front, block))
    finally:
        K.step_rows = loop
    assert got == want and any(w % 2 for w in want) and any(w % 2 == 0 for w in want)


def test_the_chain_steps_friction_and_its_planner_as_one_block_step(loaded):
    """The default chain's friction and planner are one group with a block step of its own
    (friction's, with the planner it follows); without the planner friction is stepped tick by
    tick, and a planner with another estimator between it and friction is not friction's."""
    chain = EstimatorChain(default_estimators(loaded))
    groups = chain._groups()
    assert (["friction", "excitation"], True) in [([e.name for e in g], own) for g, own in groups]
    assert [e.name for e in groups[-2][0]] == ["planar_inertia"]      # a group of its own
    alone = FrictionEstimator(loaded)
    assert EstimatorChain([alone])._groups() == [([alone], False)]
    es = default_estimators(loaded)
    fr, pl, other = es[-2], es[-1], es[-3]
    assert EstimatorChain([fr, other, pl])._groups() == [([fr, other, pl], False)]


def test_friction_raising_in_a_window_is_counted_as_the_per_tick_chain_counts_it(loaded, drives,
                                                                                caplog):
    """Friction raising at ticks inside its windows: in blocks it publishes nothing at those
    ticks (the planner then sees no μ̂ there) and each is counted, as in the per-tick chain,
    every other estimate the same bit for bit; a coupled block step that raises (here the
    planner's rows) publishes nothing of either over the block and counts each of its ticks."""
    import sys
    sys.path.insert(0, str(ROOT / "tests"))
    from test_chain_blocks import _in_blocks, _per_tick

    block = drives["excitation_dry"]

    def chain():
        c = EstimatorChain(default_estimators(loaded))
        fr = c.estimators[-2]
        tick = fr.tick

        def flaky(t, u, s, theta):
            if fr._win is not None and round(t * 100) % 37 == 0:
                raise RuntimeError("friction tick")
            return tick(t, u, s, theta)
        fr.tick = flaky
        return c
    one, many = chain(), chain()
    ref = _per_tick(one, block)
    got = _in_blocks(many, block, [700, 1900])
    assert got == ref and many.failures == one.failures and one.failures["friction"] > 5
    assert repr(many.estimators[-2].records) == repr(one.estimators[-2].records)

    broken = EstimatorChain(default_estimators(loaded))
    pl = broken.estimators[-1]

    def fail(*a):
        raise ValueError("planner rows")
    pl.step_rows = fail
    part, _ = block.split(300)
    blocks = broken.step_block(part)
    assert {b.source for b in blocks} == {"velocity", "inertial", "brake_torque", "seatbelt",
                                          "tyre_forces", "planar_inertia"}
    assert broken.failures == {"friction": 300, "excitation": 300}
    assert "estimator friction failed" in caplog.text
