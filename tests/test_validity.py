"""Validity as opendbc's CANParser does it: checksums (CRC-8 SAE J1850 and Toyota), counters,
short frames, staleness — counted, flagged and never used as good, identically on both paths."""
import math

import cantools
import crcmod.predefined
import numpy as np
import pytest

from canest.config import load_config
from canest.decode import Decoder
from canest.decode import checksum as cks
from canest.frame import Frame, FrameBatch
from canest.io.candump import iter_candump
from canest.signals import SeriesStore, SignalBus

from conftest import ROOT, RAV4


def test_crc8_sae_j1850_check_value():
    # the catalogue check value of CRC-8/SAE-J1850 over "123456789" is 0x4B
    assert cks._crc8_j1850(b"123456789") == 0x4B
    a = cks.get("crc8_sae_j1850")
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (200, 8), dtype=np.uint8)
    one = [a.compute(0x123, bytes(r), 7) for r in data]
    assert list(a.compute_batch(0x123, data, 7)) == one
    # the computed CRC covers the ID bytes and the payload minus the checksum byte
    ref = crcmod.mkCrcFun(0x11D, initCrc=0, rev=False, xorOut=0xFF)
    assert one[0] == ref(bytes([0x23, 0x01]) + bytes(data[0][:7]))


def test_toyota_checksum_matches_every_real_frame():
    # every frame of the real drive whose DBC message has CHECKSUM verifies with the toyota algorithm
    db = cantools.database.load_file(str(RAV4 / "toyota_new_mc_pt_generated.dbc"), strict=False)
    dec = Decoder([(db, ["can0"], "toyota")])
    for r in iter_candump(RAV4 / "can.log"):
        dec.decode_batch(r.batch)
    assert dec.stats.invalid == 0 and dec.stats.decoded == 37740
    # and auto-detection picks it without being told
    dec2 = Decoder([(db, ["can0"], "auto")])
    for r in iter_candump(RAV4 / "can.log"):
        dec2.decode_batch(r.batch)
    assert dec2.stats.invalid == 0
    assert not any(k.startswith("can0:SPEED") for k in dec2.stats.checksum_unchecked)
    st = dec2._state[("can0", "SPEED")]
    assert st.algo == "toyota"


def _imu_frames(n=50, dt=0.01, t0=100.0):
    db = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
    m = db.get_message_by_name("IMU")
    frames = []
    for k in range(n):
        data = bytearray(m.encode({"ACCEL_X": 0.01 * k, "ACCEL_Y": 0.0, "ACCEL_Z": 9.81, "YAW_RATE": 1.0,
                                   "COUNTER": k % 16, "CHECKSUM": 0}))
        cks.fill(m.frame_id, data, 7, "crc8_sae_j1850")
        frames.append(Frame(t0 + k * dt, "can0", m.frame_id, False, False, bytes(data)))
    return db, frames


def _both(db, frames):
    per = Decoder([(db, None, "auto")])
    p = [per.decode_frame(f) for f in frames]
    bat = Decoder([(db, None, "auto")])
    # split into uneven batches to exercise state carried over batch boundaries
    cols = []
    for a, b in ((0, 7), (7, 8), (8, 31), (31, len(frames))):
        cols += bat.decode_batch(FrameBatch.from_frames(frames[a:b]))
    bv = np.concatenate([c.valid for c in cols])
    br = np.concatenate([c.reason for c in cols])
    assert [d.valid for d in p] == list(bv)
    assert [d.reason for d in p] == list(br)
    assert per.stats.as_dict() == bat.stats.as_dict()
    return per, p


def test_clean_stream_is_valid():
    db, frames = _imu_frames()
    dec, p = _both(db, frames)
    assert all(d.valid for d in p) and dec.stats.invalid == 0


def test_checksum_error_marks_frame_invalid_and_is_counted():
    db, frames = _imu_frames()
    f = frames[20]
    bad = bytearray(f.data)
    bad[7] ^= 0x5A
    frames[20] = Frame(f.timestamp, f.channel, f.arbitration_id, False, False, bytes(bad))
    dec, p = _both(db, frames)
    assert [i for i, d in enumerate(p) if not d.valid] == [20]
    assert dec.stats.by_reason == {"checksum": 1}
    assert dec.stats.by_message == {"can0:IMU": {"checksum": 1}}


def test_corrupted_payload_detected_by_crc():
    db, frames = _imu_frames()
    f = frames[30]
    bad = bytearray(f.data)
    bad[1] ^= 0x01  # a flipped data bit, checksum left as it was
    frames[30] = Frame(f.timestamp, f.channel, f.arbitration_id, False, False, bytes(bad))
    dec, p = _both(db, frames)
    assert not p[30].valid and p[30].reason == 2


def test_counter_jump_and_duplicate():
    db, frames = _imu_frames()
    dup = frames[10]
    frames.insert(11, Frame(dup.timestamp + 0.001, dup.channel, dup.arbitration_id, False, False, dup.data))
    del frames[30]  # a lost frame: counter jumps by 2
    dec, p = _both(db, frames)
    bad = [i for i, d in enumerate(p) if not d.valid]
    assert bad == [11, 30]
    assert dec.stats.by_reason == {"counter": 2}


def test_counter_resyncs_after_timeout():
    db, frames = _imu_frames(40)
    # a 2 s gap (IMU timeout is 5 x 10 ms), then counters restart anywhere: accepted
    later = [Frame(f.timestamp + 2.0, f.channel, f.arbitration_id, False, False, f.data) for f in frames[25:35]]
    dec, p = _both(db, frames[:20] + later)
    assert all(d.valid for d in p)


def test_short_frame_invalid():
    db, frames = _imu_frames(20)
    f = frames[5]
    frames[5] = Frame(f.timestamp, f.channel, f.arbitration_id, False, False, f.data[:4])
    dec, p = _both(db, frames)
    assert not p[5].valid and dec.stats.by_reason == {"short": 1}
    assert "ACCEL_X" in p[5].values and "YAW_RATE" not in p[5].values  # only what fits is decoded


def test_invalid_frames_never_feed_roles_and_staleness(demo_config_path):
    loaded = load_config(demo_config_path)
    db, frames = _imu_frames(60)
    f = frames[40]
    bad = bytearray(f.data)
    bad[0] ^= 0xFF  # garbage accel_x, checksum now wrong
    frames[40] = Frame(f.timestamp, f.channel, f.arbitration_id, False, False, bytes(bad))
    dec = Decoder.from_config(loaded)
    live = SignalBus(loaded, dec)
    store = SeriesStore(loaded, Decoder.from_config(loaded))
    for c in Decoder.from_config(loaded).decode_batch(FrameBatch.from_frames(frames)):
        store.add(c)
    T = np.array([f.timestamp for f in frames] + [frames[-1].timestamp + 0.02, frames[-1].timestamp + 0.2])
    v, ok, age = store.sample("accel_x", T)
    for i, fr in enumerate(frames):
        live.publish_decoded(dec.decode_frame(fr))
        s = live.latest("accel_x", fr.timestamp)
        assert (s.value == v[i] or (math.isnan(s.value) and math.isnan(v[i]))) and s.valid == ok[i]
    # at the corrupted frame: the role is invalid and holds the last good value, not the garbage
    assert not ok[40] and v[40] == pytest.approx(0.39)
    assert ok[41] and v[41] == pytest.approx(0.41)
    # 20 ms after the last frame still fresh (timeout 5 x 10 ms), 200 ms after: stale
    assert ok[-2] and not ok[-1]
    s = live.latest("accel_x", T[-1])
    assert not s.valid and s.age == pytest.approx(0.2)
