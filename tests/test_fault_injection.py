"""Fault injection through the whole per-frame pipeline on a simulated drive: checksum errors,
counter jumps, duplicated frames, a frozen wheel-speed sensor, a dead bus section, GPS dropout and
the logger clock going backwards. At every tick every estimator keeps a correct valid flag and
never publishes NaN as valid; v_x recovers when the fault clears; every frame is accounted for."""
import math

import cantools
import numpy as np
import pytest

from canest.config import load_config
from canest.decode import checksum as cks
from canest.frame import Frame
from canest.io.sources import iter_recording
from canest.pipeline import LivePipeline

from conftest import ROOT

REC = ROOT / "recordings" / "mixed_light.log.gz"
DB = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
WS = DB.get_message_by_name("WHEEL_SPEEDS").frame_id
GPSV = DB.get_message_by_name("GPS_VELOCITY").frame_id
GPSP = DB.get_message_by_name("GPS_POSITION").frame_id


@pytest.fixture(scope="module")
def frames():
    out = []
    for r in iter_recording(REC):
        out += list(r.batch.frames())
        if out and out[-1].timestamp - out[0].timestamp > 40.0:
            break
    t0 = out[0].timestamp
    return [f for f in out if f.timestamp - t0 <= 40.0]


def _run(loaded, frames):
    pipe = LivePipeline(loaded)
    ticks = []

    def on_est(t, outs):
        for _name, ests in outs:
            for e in ests:
                # the invariant every fault must keep: a valid estimate is a finite number
                assert not (e.valid and not math.isfinite(e.value)), (t, e)
        vx = pipe.chain.latest.get("vx_mps")
        ticks.append((t, vx.valid if vx else False, vx.value if vx else math.nan,
                      pipe.bus.latest("wheel_speed_fl", t).valid))

    pipe.on_estimates.append(on_est)
    for f in frames:
        pipe.process(f)
    st = pipe.decoder.stats
    assert st.frames == len(frames) == st.decoded + st.invalid + st.unknown
    return pipe, np.array(ticks)


def _with_data(f, data):
    return Frame(f.timestamp, f.channel, f.arbitration_id, f.is_extended, f.is_fd, bytes(data))


def _vx_ok_after(ticks, t, within=1.0):
    after = ticks[(ticks[:, 0] > t + within) & (ticks[:, 0] < t + within + 5)]
    return len(after) > 0 and after[:, 1].all()


def test_clean_drive_baseline(demo_config_path, frames):
    pipe, ticks = _run(load_config(demo_config_path), frames)
    assert pipe.decoder.stats.invalid == 0
    assert ticks[ticks[:, 0] > ticks[0, 0] + 2, 1].mean() > 0.99


def test_checksum_errors_counter_jumps_and_duplicates(demo_config_path, frames):
    t0 = frames[0].timestamp
    bad = []
    n_cks = n_dup = 0
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id == WS and 10 < rel < 12:
            d = bytearray(f.data)
            d[7] ^= 0xA5           # corrupt checksum
            bad.append(_with_data(f, d))
            n_cks += 1
            continue
        bad.append(f)
        if f.arbitration_id == WS and 20 < rel < 21:
            bad.append(Frame(f.timestamp + 1e-4, f.channel, f.arbitration_id, False, False, f.data))  # duplicate
            n_dup += 1
    pipe, ticks = _run(load_config(demo_config_path), bad)
    st = pipe.decoder.stats
    assert st.by_message["can0:WHEEL_SPEEDS"]["checksum"] == n_cks
    assert st.by_message["can0:WHEEL_SPEEDS"]["counter"] >= n_dup
    # during the checksum burst the wheel speeds are invalid for the estimators; after it v_x is back
    burst = ticks[(ticks[:, 0] > t0 + 10.1) & (ticks[:, 0] < t0 + 11.9)]
    assert len(burst) > 100 and not burst[:, 3].any()
    assert _vx_ok_after(ticks, t0 + 12) and _vx_ok_after(ticks, t0 + 21)


@pytest.fixture(scope="module")
def baseline(frames):
    return _run(load_config(ROOT / "config" / "demo-ev.toml"), frames)[1]


def test_frozen_wheel_sensor_and_dead_section(demo_config_path, frames, baseline):
    t0 = frames[0].timestamp
    ws = DB.get_message_by_name("WHEEL_SPEEDS")
    out = []
    frozen = None
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id == WS and 8 < rel < 14:
            # FL frozen at its value at 8 s; the frame stays well-formed (counter, CRC)
            sig = ws.decode(f.data, decode_choices=False)
            if frozen is None:
                frozen = sig["WHEEL_SPEED_FL"]
            sig["WHEEL_SPEED_FL"] = frozen
            d = bytearray(ws.encode(sig))
            cks.fill(WS, d, 7, "crc8_sae_j1850")
            f = _with_data(f, d)
        if 25 < rel < 27:
            continue  # the whole bus silent for 2 s
        out.append(f)
    pipe, ticks = _run(load_config(demo_config_path), out)
    assert pipe.decoder.stats.invalid == 0  # a frozen sensor is not a CAN fault
    # ticks follow frame time: a silent bus longer than the gap limit (1 s) has no ticks, and the
    # grid restarts with the first frame after it
    assert len(ticks[(ticks[:, 0] > t0 + 25.2) & (ticks[:, 0] < t0 + 26.8)]) == 0
    assert _vx_ok_after(ticks, t0 + 14) and _vx_ok_after(ticks, t0 + 27)
    # while FL is frozen, v_x stays with the clean run's (the frozen wheel is not believed)
    sel = (ticks[:, 0] > t0 + 9) & (ticks[:, 0] < t0 + 14)
    ref = np.interp(ticks[sel, 0], baseline[:, 0], baseline[:, 2])
    assert np.max(np.abs(ticks[sel, 2] - ref)) < 0.3


def test_gps_dropout_and_clock_reset(demo_config_path, frames):
    t0 = frames[0].timestamp
    out = []
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id in (GPSV, GPSP) and 5 < rel < 25:
            continue  # 20 s without GNSS
        if rel > 30:
            # logger clock reset: time jumps back by an hour and goes on from there
            f = Frame(f.timestamp - 3600.0, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data)
        out.append(f)
    pipe, ticks = _run(load_config(demo_config_path), out)
    # counters across the reset are checked against a message timeout: the first frame after
    # the jump back may be flagged, nothing else
    assert pipe.decoder.stats.invalid <= 12
    assert _vx_ok_after(ticks, t0 + 6)
    after = ticks[(ticks[:, 0] > t0 - 3600 + 32) & (ticks[:, 0] < t0 - 3600 + 38)]
    assert len(after) > 100 and after[:, 1].all()
