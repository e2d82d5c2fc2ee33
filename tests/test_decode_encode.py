"""The bulk encoder is bit-identical to cantools' Message.encode (scaling, strict)."""
from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest

from canest.decode.encode import MessageEncoder, bit_positions

ROOT = Path(__file__).resolve().parents[1]

ODD_DBC = '''VERSION ""
NS_ :
BS_:
BU_: A
BO_ 1 ODD: 8 A
 SG_ BE_SIGNED_11 : 12|11@0- (0.5,-3) [-515|508.5] "" A
 SG_ LE_SIGNED_7 : 1|7@1- (1,0) [-64|63] "" A
 SG_ BE_U3 : 39|3@0+ (2,1) [1|15] "" A
 SG_ LE_U21 : 40|21@1+ (0.001,0) [0|2097.151] "" A
 SG_ BE_1 : 36|1@0+ (1,0) [0|1] "" A
BO_ 2 LONG: 8 A
 SG_ BE_S32 : 7|32@0- (1e-07,0) [-214|214] "" A
 SG_ LE_U32 : 32|32@1+ (1,0) [0|4294967295] "" A
BO_ 3 FLOATS: 8 A
 SG_ F32 : 0|32@1- (1,0) [-1e6|1e6] "" A
 SG_ U16 : 32|16@1+ (1,0) [0|65535] "" A
SIG_VALTYPE_ 3 F32 : 1;
'''


def _random_values(msg, rng, n):
    vals = {}
    for s in msg.signals:
        lo, hi = s.minimum, s.maximum
        if lo is None:
            lo = s.offset
        if hi is None:
            hi = s.offset + s.scale * (2 ** s.length - 1)
        v = rng.uniform(lo, hi, n)
        if not s.is_float and s.scale >= 1 and float(s.scale).is_integer():
            v = np.round(v)
        # exact grid points and the range ends, where rounding and clipping matter
        v[:3] = [lo, hi, (lo + hi) / 2]
        vals[s.name] = v
    return vals


@pytest.mark.parametrize("source", ["vehicle", "odd"])
def test_bulk_and_one_frame_encoding_match_cantools(source):
    if source == "vehicle":
        db = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
    else:
        db = cantools.database.load_string(ODD_DBC, "dbc")
    rng = np.random.default_rng(1)
    n = 200
    for msg in db.messages:
        enc = MessageEncoder(msg)
        vals = _random_values(msg, rng, n)
        data = enc.encode(vals)
        assert data.shape == (n, msg.length)
        for k in range(n):
            one = {name: float(v[k]) for name, v in vals.items()}
            ref = msg.encode(one, scaling=True, strict=True)
            assert bytes(data[k]) == ref, (msg.name, k, one)
            assert enc.encode_one(one) == ref, (msg.name, k, one)     # the per-frame path


def test_values_outside_the_range_are_clipped_like_a_saturated_sensor():
    db = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
    msg = db.get_message_by_name("IMU")
    enc = MessageEncoder(msg)
    data = enc.encode({"ACCEL_X": np.array([99.0, -99.0]), "ACCEL_Y": np.zeros(2),
                       "ACCEL_Z": np.zeros(2), "YAW_RATE": np.zeros(2)})
    dec = [msg.decode(bytes(d)) for d in data]
    assert dec[0]["ACCEL_X"] == pytest.approx(20.47)
    assert dec[1]["ACCEL_X"] == pytest.approx(-20.48)


def test_big_endian_bit_walk_and_checksum_byte():
    # MSB at bit 7 of byte 0, then down to bit 0, then byte 1 from bit 7
    assert bit_positions(7, 16, "big_endian")[::-1] == list(range(7, -1, -1)) + list(range(15, 7, -1))
    db = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
    assert MessageEncoder(db.get_message_by_name("STEERING")).byte_of("CHECKSUM") == 7
    assert MessageEncoder(db.get_message_by_name("WHEEL_SPEEDS")).byte_of("CHECKSUM") == 7
