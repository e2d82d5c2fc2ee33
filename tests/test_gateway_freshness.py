"""Valid bits on the bus follow the freshness of the inputs each estimate uses, measured against
the inputs' timing: the role timeouts come from ``dbc/vehicle.dbc``'s cycle times (read with
cantools here) × ``dbc.timeout_cycles``, the stop times from the frames fed. The real estimator
chain runs on a recorded drive (a live pipeline, ticks inline), the gateway sends on a python-can
``virtual`` bus read back by a second one, on a clock the test moves."""
import math
import uuid

import can
import cantools
import pytest

from canest.config import load_config
from canest.estimators.base import TickInputs
from canest.estimators.chain import default_estimators
from canest.gateway import Gateway
from canest.gateway.freshness import InputFreshness, chain_uses
from canest.pipeline import LivePipeline

from daemon_helpers import ROOT, recorded_frames, write_demo_config
from gateway_helpers import output_db

VEH = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
WS = VEH.get_message_by_name("WHEEL_SPEEDS")
TIMEOUT_CYCLES = 5     # config/demo-ev.toml [dbc] timeout_cycles
GPS_IDS = {VEH.get_message_by_name(n).frame_id for n in ("GPS_VELOCITY", "GPS_POSITION")}


class Clock:
    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


class Rig:
    """Recorded frames → live pipeline (ticks inline) → gateway on a virtual bus, read back."""

    def __init__(self, tmp_path):
        cfg = write_demo_config(tmp_path, gateway="enabled = true\nlisten_only = false")
        self.loaded = load_config(cfg)
        self.clock = Clock()
        ch = f"fr-{uuid.uuid4().hex[:8]}"
        self.tx = can.Bus(interface="virtual", channel=ch)
        self.rx = can.Bus(interface="virtual", channel=ch)
        self.gw = Gateway.from_config(self.loaded, bus=self.tx, clock=self.clock)
        self.pipe = LivePipeline(self.loaded)
        self.gw.follow_inputs(self.pipe.chain.estimators, self.loaded.roles, self.pipe.bus.timeouts)
        self.pipe.on_tick.append(self.gw.on_tick)
        self.sent = []       # (gateway time, frame ID, payload)
        self.gw.on_sent.append(lambda om, data, now: self.sent.append((now, om.frame_id, bytes(data))))
        self.db = output_db()
        self.read = []       # (frame ID, payload) read back from the bus

    def feed(self, frames):
        for fr in frames:
            self.clock.t = fr.timestamp
            self.pipe.process(fr)
            self.gw.service(fr.timestamp)   # what the timer thread does between ticks

    def idle(self, t0, seconds, step=0.001):
        """No frames: the timer thread alone, every ``step``."""
        for k in range(int(seconds / step)):
            self.clock.t = t0 + k * step
            self.gw.service(self.clock.t)

    def valid_bits(self, name, signal):
        """(time, bit) of every ``name`` frame read back from the bus."""
        while (m := self.rx.recv(0)) is not None:
            self.read.append((m.arbitration_id, bytes(m.data)))
        assert self.read == [(i, d) for _t, i, d in self.sent]   # what went onto the bus
        fid = self.db.get_message_by_name(name).frame_id
        return [(t, int(self.db.decode_message(i, d)[signal])) for t, i, d in self.sent if i == fid]

    def close(self):
        self.tx.shutdown()
        self.rx.shutdown()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def ws_timeout():
    return TIMEOUT_CYCLES * WS.cycle_time / 1000.0


def test_chain_uses_own_and_upstream_required_inputs():
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    ests = default_estimators(loaded)
    uses = chain_uses(ests, loaded.roles)
    assert uses["velocity"] == {"wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "accel_x"}
    # the seatbelt estimator needs no role itself, but reads the mass estimate
    assert uses["seatbelt"] == uses["velocity"] | {"em_torque_front", "em_torque_rear"}
    assert "gps_speed" not in set().union(*uses.values())    # optional inputs do not count
    # a role the config does not map is no input
    assert chain_uses(ests, set(loaded.roles) - {"accel_x"})["velocity"] == uses["velocity"] - {"accel_x"}


def test_freshness_ages_on_the_gateway_clock_without_ticks():
    f = InputFreshness({"e": frozenset({"a", "b"})}, {"a": 0.05, "b": 1.0})
    f.update(TickInputs(10.0, {"a": 1.0, "b": 2.0}, {"a": True, "b": True}, {"a": 0.01, "b": 0.3}), now=500.0)
    assert f.fresh("e", 500.0) and f.fresh("e", 500.04)
    assert not f.fresh("e", 500.0401)             # a: 0.05 − 0.01 after the tick
    assert f.stale(500.05) == ["a"] and f.stale(500.8) == ["a", "b"]
    assert not f.fresh("other", 500.0)            # an estimator the chain does not have
    f.update(TickInputs(10.01, {"a": 1.0, "b": 2.0}, {"a": True, "b": False}, {"a": 0.0, "b": 0.31}), now=500.01)
    assert not f.fresh("e", 500.01)               # invalid at the tick: stale at once


def test_inputs_stop_no_valid_bit_after_the_timeout(rig):
    frames = recorded_frames(12000)
    rig.feed(frames)
    t_ws = max(f.timestamp for f in frames if f.arbitration_id == WS.frame_id)
    rig.idle(frames[-1].timestamp, 1.0)
    bits = rig.valid_bits("CANEST_VELOCITY", "VX_MPS_VALID")
    before = [b for t, b in bits if t_ws - 0.2 < t <= t_ws]
    assert before and all(before), "v_x was not valid while its inputs were fresh"
    last_valid = max(t for t, b in bits if b)
    assert last_valid <= t_ws + ws_timeout() + 0.002, (last_valid - t_ws, ws_timeout())
    assert bits[-1][0] > t_ws + 0.9 and not bits[-1][1]    # sent on, invalid
    for name, sig in (("CANEST_MASS", "MASS_KG_VALID"), ("CANEST_FX", "FX_VALID")):
        late = [t for t, b in rig.valid_bits(name, sig) if b and t > t_ws + ws_timeout() + 0.002]
        assert not late, (name, late[:3])


def test_ticks_from_other_traffic_do_not_keep_estimates_valid(rig):
    """After the inputs stop, frames of an ID no DBC knows keep the ticks running (every 5 ms):
    the estimators step on stale inputs, and the valid bits still fall at the inputs' timeout."""
    frames = recorded_frames(12000)
    rig.feed(frames)
    t_ws = max(f.timestamp for f in frames if f.arbitration_id == WS.frame_id)
    t0 = frames[-1].timestamp
    other = [frames[-1]._replace(timestamp=t0 + 0.005 * (k + 1), arbitration_id=0x7FE) for k in range(300)]
    n_ticks = rig.pipe.chain.steps
    rig.feed(other)
    bits = rig.valid_bits("CANEST_VELOCITY", "VX_MPS_VALID")
    assert any(b for t, b in bits if t_ws - 0.2 < t <= t_ws)
    last_valid = max(t for t, b in bits if b)
    assert last_valid <= t_ws + ws_timeout() + 0.002, (last_valid - t_ws, ws_timeout())
    assert rig.pipe.chain.steps - n_ticks >= 140 and bits[-1][0] > t0 + 1.4   # ticks ran on
    assert not bits[-1][1]


def test_optional_input_dropout_keeps_estimates_valid(rig):
    """GPS (optional for v_x) stops, the required inputs go on: v_x stays valid."""
    frames = [f for f in recorded_frames(12000)]
    t_cut = frames[0].timestamp + 2.0
    rig.feed([f for f in frames if f.timestamp < t_cut or f.arbitration_id not in GPS_IDS])
    bits = rig.valid_bits("CANEST_VELOCITY", "VX_MPS_VALID")
    after = [b for t, b in bits if t > t_cut + 1.0]
    assert after and all(after)


def test_one_input_stops_only_the_estimates_that_use_it(rig):
    """The wheel speeds stop, everything else goes on: v_x invalid at the wheel speeds' timeout."""
    frames = recorded_frames(12000)
    t_cut = frames[0].timestamp + 3.0
    kept = [f for f in frames if f.timestamp < t_cut or f.arbitration_id != WS.frame_id]
    rig.feed(kept)
    t_ws = max(f.timestamp for f in kept if f.arbitration_id == WS.frame_id)
    bits = rig.valid_bits("CANEST_VELOCITY", "VX_MPS_VALID")
    assert any(b for t, b in bits if t_ws - 0.2 < t <= t_ws)
    last_valid = max(t for t, b in bits if b)
    assert last_valid <= t_ws + ws_timeout() + 0.002
    assert rig.pipe.bus.latest("accel_x", kept[-1].timestamp).valid     # the rest stayed fresh
    assert math.isfinite(rig.gw.inputs.until["accel_x"])
