"""Fuzzing the foundation with hypothesis: random payloads and DLCs for every message of the
shipped DBCs and the cantools corpus, random and truncated candump lines, corrupted MCAP files,
malformed DBCs and configs. Each gives a clear error or a counted invalid frame — never a
traceback, and the frame count is conserved: read = decoded + invalid + unknown ID.

Profiles: ``CANEST_FUZZ=full`` runs the documented ≥ 10,000 cases; CI runs the default bounded
profile.
"""
import os
from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from canest.config import ConfigError, load_config, parse_config
from canest.decode import Decoder
from canest.frame import Frame, FrameBatch
from canest.io.candump import parse_chunk

from conftest import DATA, ROOT, RAV4, VEHICLE, write_config

FULL = os.environ.get("CANEST_FUZZ") == "full"
N = 3000 if FULL else 150  # full: 3 x 3000 + 2 x 600 = 10,200 cases
# per-test settings (not a global profile: loading one would override hypothesis' own CI profile
# for every other test module)
_HC = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]


def _dbs():
    out = []
    for p in [ROOT / "dbc" / "vehicle.dbc", ROOT / "dbc" / "canest.dbc", RAV4 / "toyota_new_mc_pt_generated.dbc",
              *sorted((DATA / "cantools_dbc").glob("*.dbc"))]:
        for strict in (True, False):
            try:
                db = cantools.database.load_file(str(p), strict=strict)
                if db.messages:
                    out.append(db)
                break
            except Exception:
                continue
    return out


DBS = _dbs()
MSGS = [(i, m) for i, db in enumerate(DBS) for m in db.messages]


@settings(max_examples=N, deadline=None, suppress_health_check=_HC)
@given(st.data())
def test_random_frames_never_crash_and_are_counted(data):
    db_i, msg = data.draw(st.sampled_from(MSGS))
    n = data.draw(st.integers(1, 40))
    frames = []
    for k in range(n):
        dlc = data.draw(st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64, msg.length]))
        payload = data.draw(st.binary(min_size=dlc, max_size=dlc))
        fid = msg.frame_id if data.draw(st.booleans()) else data.draw(st.integers(0, 0x7FF))
        frames.append(Frame(k * 0.01, "can0", fid, bool(msg.is_extended_frame) and fid == msg.frame_id,
                            dlc > 8, payload))
    per = Decoder([(DBS[db_i], None, "auto")])
    bat = Decoder([(DBS[db_i], None, "auto")])
    for f in frames:
        per.decode_frame(f)
    bat.decode_batch(FrameBatch.from_frames(frames))
    for d in (per, bat):
        s = d.stats
        assert s.frames == n == s.decoded + s.invalid + s.unknown
    assert per.stats.as_dict() == bat.stats.as_dict()


_line = st.one_of(
    st.binary(max_size=60),
    st.builds(lambda ts, ch, i, d: b"(%s) %s %s#%s" % (ts, ch, i, d),
              st.sampled_from([b"1.5", b"1700000000.123456", b"x", b"", b"-1.0", b"1e400"]),
              st.sampled_from([b"can0", b"vcan1", b"", b"c a"]),
              st.sampled_from([b"123", b"7FF", b"800", b"12345678", b"3FFFFFFF", b"G12", b""]),
              st.sampled_from([b"", b"00", b"0011223344556677", b"001", b"R", b"#1AABB", b"ZZ", b"00" * 9])),
)


@settings(max_examples=N, deadline=None, suppress_health_check=_HC)
@given(st.lists(_line, max_size=30), st.integers(0, 5))
def test_random_candump_lines_give_frames_or_line_issues(lines, cut):
    good = b"(1.000000) can0 123#0011223344556677"
    body = b"\n".join([good] + lines + [good])
    if cut:
        body = body[:-cut]
    r = parse_chunk(body)
    nonblank = sum(1 for ln in body.split(b"\n") if ln.strip() and not ln.strip().startswith((b"#", b"//")))
    assert len(r.batch) + len(r.issues) + r.remote_frames + r.error_frames == nonblank
    assert all(i.line >= 1 for i in r.issues)
    assert np.isfinite(r.batch.timestamp).all()
    fr = list(r.batch.frames())
    assert fr[0].data == bytes.fromhex("0011223344556677")


@settings(max_examples=max(20, N // 5), deadline=None, suppress_health_check=_HC)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_corrupted_mcap_reads_up_to_the_damage(tmp_path_factory, seed, nflip):
    from canest.io.sources import iter_recording
    from canest.io.mcap import McapSink

    d = tmp_path_factory.mktemp("mc")
    p = d / "x.mcap"
    rng = np.random.default_rng(seed)
    frames = [Frame(1.0 + k * 1e-3, "can0", 0x100 + k % 7, False, False, bytes(rng.integers(0, 256, 8, np.uint8)))
              for k in range(400)]
    with McapSink(p, chunk_size=2048) as s:
        s.write_frames(FrameBatch.from_frames(frames))
    raw = bytearray(p.read_bytes())
    mode = seed % 3
    if mode == 0:
        raw = raw[: int(len(raw) * rng.uniform(0.05, 0.95))]
    else:
        for _ in range(nflip):
            raw[int(rng.integers(8, len(raw)))] ^= int(rng.integers(1, 256))
    q = d / "bad.mcap"
    q.write_bytes(bytes(raw))
    got = []
    for r in iter_recording(q):
        got += list(r.batch.frames())
    # whatever is read is a prefix of what was written, never garbage
    assert [f.data for f in got] == [f.data for f in frames[: len(got)]]


@settings(max_examples=max(20, N // 5), deadline=None, suppress_health_check=_HC)
@given(st.binary(max_size=400), st.integers(0, 2000))
def test_malformed_dbc_is_a_config_error(tmp_path_factory, junk, pos):
    d = tmp_path_factory.mktemp("dbc")
    src = (ROOT / "dbc" / "vehicle.dbc").read_bytes()
    pos = min(pos, len(src))
    (d / "dbc").mkdir()
    (d / "dbc" / "vehicle.dbc").write_bytes(src[:pos] + junk + src[pos + len(junk):])
    p = d / "c.toml"
    p.write_text(VEHICLE + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n[signals]\naccel_x = "IMU.ACCEL_X"\n')
    try:
        load_config(p)
    except ConfigError as e:
        assert str(p) in str(e)


_values = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=5),
                    st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=N, deadline=None, suppress_health_check=_HC)
@given(st.dictionaries(st.sampled_from(["vehicle", "dbc", "signals", "estimators", "bogus"]), _values, max_size=4),
       st.dictionaries(st.sampled_from(["wheel_speed_fl", "accel_x", "foo", "seatbelt_x", "yaw_rate"]),
                       st.one_of(_values, st.sampled_from(["IMU.ACCEL_X", "IMU.NOPE", "X", "A.B.C"]),
                                 st.fixed_dictionaries({"signal": st.sampled_from(["IMU.ACCEL_X", "WHEEL_SPEEDS.WHEEL_SPEED_FL"]),
                                                        "unit": st.sampled_from(["m/s^2", "km/h", "bar", "zz", "g"])})),
                       max_size=3))
def test_arbitrary_config_content_is_a_clear_error_or_loads(top, signals):
    import tomllib

    base = tomllib.loads(VEHICLE)
    data = {**base, "dbc": {"files": [str(ROOT / "dbc" / "vehicle.dbc")]}, **top}
    if signals:
        data["signals"] = signals
    try:
        c = parse_config(data, source="fuzz.toml")
    except ConfigError as e:
        assert "fuzz.toml" in str(e)
        return
    for b in c.roles.values():
        assert np.isfinite(b.factor)
