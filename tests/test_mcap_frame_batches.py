"""Raw frames in batches (``/can/frame_batches``, ``canest.CanFrameBatch``): the layout round-trips
every frame, its JSON matches its schema, canest's reader (replay, decode, inspect) reads it and the
one-message-per-frame ``/can/frames`` files alike, and the standalone reader script decodes it."""
from __future__ import annotations

import json
import subprocess
import sys

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canest.cli import main
from canest.frame import Frame, FrameBatch
from canest.io import frame_batches as fb
from canest.io.json_channels import JsonChannels
from canest.io.mcap import McapSink, iter_mcap_frames, iter_mcap_records
from canest.io.sources import iter_recording

from conftest import RAV4, ROOT

CFG = str(ROOT / "config" / "rav4.toml")
SCRIPT = ROOT / "examples" / "read_frame_batches.py"

frame_st = st.builds(
    lambda t, ch, cid, ext, fd, brs, esi, data: Frame(t, ch, cid if ext else cid & 0x7FF, ext, fd,
                                                      data if fd else data[:8], False, False,
                                                      fd and brs, fd and esi),
    st.floats(0.0, 4e9), st.sampled_from(["can0", "can1", "vcan9", "ü-bus"]), st.integers(0, 0x1FFFFFFF),
    st.booleans(), st.booleans(), st.booleans(), st.booleans(), st.binary(max_size=64))


@settings(max_examples=80, deadline=None)
@given(frames=st.lists(frame_st, min_size=1, max_size=40))
def test_a_batch_round_trips_every_frame_and_matches_its_schema(frames):
    batch = FrameBatch.from_frames(frames)
    ns, data = fb.encode(batch)
    msg = json.loads(data)
    jsonschema.validate(msg, fb.SCHEMA)
    assert msg["version"] == fb.VERSION and msg["count"] == len(frames) and msg["t"] == frames[0].timestamp
    assert ns == round(frames[0].timestamp * 1e9) == msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"]
    assert list(fb.decode(data).frames()) == frames


def _small_log(tmp_path, n=2000):
    p = tmp_path / "s.log"
    p.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:n]))
    return p


def _frames(path):
    return [f for r in iter_recording(path) for f in r.batch.frames()]


def _old_layout(tmp_path, frames):
    """An MCAP with one ``/can/frames`` message per frame (the per-frame JSON path)."""
    p = tmp_path / "old.mcap"
    with McapSink(p) as s:
        for f in frames:
            JsonChannels.write_frame(s, f)
    assert {r[0] for r in iter_mcap_records(p)} == {"/can/frames"}
    return p


def _summary(args, tmp_path, name):
    out = tmp_path / f"{name}.json"
    assert main(["replay", *args, "-c", CFG, "--summary", str(out), "--no-progress"]) == 0
    s = json.loads(out.read_text())
    return {k: s[k] for k in ("frames", "decoded_frames", "invalid_frames", "unknown_id_frames", "estimates")}


def test_replay_decode_and_inspect_read_both_layouts(tmp_path, capsys):
    log = _small_log(tmp_path)
    frames = _frames(log)
    new = tmp_path / "new.mcap"
    ref = _summary([str(log), "--out", str(new)], tmp_path, "ref")
    assert {r[0] for r in iter_mcap_records(new)} >= {"/can/frame_batches", "/roles"}
    assert "/can/frames" not in {r[0] for r in iter_mcap_records(new)}
    old = _old_layout(tmp_path, frames)
    for p in (new, old):
        assert _frames(p) == frames
        assert _summary([str(p)], tmp_path, p.stem) == ref
    capsys.readouterr()
    outs = []
    for p in (log, new, old):
        assert main(["decode", str(p), "-c", CFG, "-f", "csv", "-s", "WHEEL_SPEEDS"]) == 0
        outs.append(capsys.readouterr().out)
    assert outs[0].count("\n") > 100 and outs[1] == outs[0] and outs[2] == outs[0]
    for p, topic in ((new, "/can/frame_batches"), (old, "/can/frames")):
        assert main(["inspect", str(p), "--json"]) == 0
        ch = json.loads(capsys.readouterr().out)["channels"][topic]
        assert ch["frames"] == 2000
        # a batch's frame times are stored as they are; a /can/frames message's log time is in ns
        want = (frames[0].timestamp, max(f.timestamp for f in frames))
        assert (ch["t_start"], ch["t_end"]) == (want if topic == "/can/frame_batches" else pytest.approx(want, abs=1e-9))


def test_a_bad_batch_is_reported_and_the_rest_read(tmp_path):
    frames = [Frame(1.0 + k * 0.01, "can0", 0x100 + k, False, False, bytes([k])) for k in range(30)]
    p = tmp_path / "bad.mcap"
    with McapSink(p) as s:
        s.write_frames(FrameBatch.from_frames(frames[:10]))
        cid = s._channels[fb.FRAME_BATCHES_TOPIC]
        _ns, data = fb.encode(FrameBatch.from_frames(frames[10:20]))
        s._add_bytes(cid, _ns, data.replace(b'"version":1', b'"version":2'))
        s.write_frames(FrameBatch.from_frames(frames[20:]))
    res = list(iter_mcap_frames(p))
    issues = [i for r in res for i in r.issues]
    assert len(issues) == 1 and "version 2" in issues[0].message and issues[0].line == 2
    assert [f for r in res for f in r.batch.frames()] == frames[:10] + frames[20:]


def test_the_reader_script_decodes_the_batches(tmp_path):
    log = _small_log(tmp_path, 3000)
    frames = _frames(log)
    # CAN FD frames with each BRS/ESI combination, on another channel, and an extended id
    t = frames[-1].timestamp
    frames += [Frame(t + 0.001 * (k + 1), "can1", 0x18DAF110 if k == 2 else 0x7E0 + k, k == 2, True,
                     bytes(range(k * 16)), False, False, k in (1, 3), k in (2, 3)) for k in range(4)]
    p = tmp_path / "x.mcap"
    with McapSink(p) as s:
        s.write_frames(FrameBatch.from_frames(frames[:2500]))
        for f in frames[2500:]:
            s.write_frame(f)
    run = [sys.executable, str(SCRIPT), str(p)]
    summary = json.loads(subprocess.run(run, capture_output=True, text=True, check=True).stdout)
    assert summary["frames"] == len(frames) and summary["t_end"] == frames[-1].timestamp
    assert summary["ids"] == len({(f.channel, f.arbitration_id) for f in frames})
    text = subprocess.run(run + ["--candump"], capture_output=True, text=True, check=True).stdout
    back = tmp_path / "back.log"
    back.write_text(text)
    got = _frames(back)
    assert len(got) == len(frames)
    for a, b in zip(got, frames):
        assert a.timestamp == pytest.approx(b.timestamp, abs=1e-6)
        assert a[1:] == b[1:]
