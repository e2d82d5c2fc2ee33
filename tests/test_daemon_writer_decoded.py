"""The daemon's MCAP writer process logs what the frame path decoded and decodes nothing again: a
daemon run on a real python-can bus logs the same ``/signals`` (and ``/gps``) messages, byte for
byte per topic, as the writer's own batched decode of the logged frames gives; a writer whose
decoder refuses to decode still logs every signal of frames handed over with their decode result."""
import threading
import time
import uuid
from collections import defaultdict

import can

from canest.config import load_config
from canest.daemon.loop import Daemon
from canest.daemon.writer import LogRotator, ProcessSink
from canest.decode import Decoder
from canest.frame import FrameBatch
from canest.io.mcap import McapSink, iter_mcap_frames, iter_mcap_records

from daemon_helpers import recorded_frames, write_demo_config
from daemon_process import play


def _by_topic(paths, prefixes=("/signals/", "/gps")):
    out = defaultdict(list)
    for p in paths:
        for topic, _s, t, data in iter_mcap_records(p):
            if topic.startswith(prefixes):
                out[topic].append((t, data))
    return dict(out)


def _writer_decode(loaded, frames, path):
    """What the writer process wrote from its own batched decode of the frames (``/roles`` for
    the ``/gps`` fixes, then per batch: fixes, signals)."""
    dec = Decoder.from_config(loaded)
    with McapSink(path) as s:
        s.write_roles(0.0, loaded.roles, loaded.vehicle.wheel_radius_m)
        for a in range(0, len(frames), 1024):
            cols_list = dec.decode_batch(FrameBatch.from_frames(frames[a:a + 1024]))
            s.write_location_fixes(cols_list)
            for cols in cols_list:
                s.write_decoded(cols)
    return _by_topic([path])


def test_daemon_log_has_the_signals_of_the_writers_own_decode(tmp_path):
    ch = f"dec-{uuid.uuid4().hex[:6]}"
    loaded = load_config(write_demo_config(tmp_path, daemon="status_interval_s = 0.5"))
    out = tmp_path / "logs"
    d = Daemon(loaded, "virtual", [ch], out, state_path=tmp_path / "params.json")
    th = threading.Thread(target=d.run, kwargs={"duration": 6.0})
    th.start()
    deadline = time.monotonic() + 30
    while not d.links or any(link.state != "up" for link in list(d.links.values())):
        assert th.is_alive() and time.monotonic() < deadline, "daemon did not start"
        time.sleep(0.05)
    sent = recorded_frames(6000)
    # a damaged frame (bad checksum byte): logged invalid, with its warning
    bad = sent[700]
    sent[700] = bad._replace(data=bytes([bad.data[0] ^ 0xFF]) + bad.data[1:])
    with can.Bus(interface="virtual", channel=ch) as tx:
        play(tx, sent, seconds=3.0)
    th.join(timeout=20)
    assert not th.is_alive()
    files = sorted(out.glob("canest-*.mcap"))
    logged = [f for p in files for r in iter_mcap_frames(p) for f in r.batch.frames()]
    assert len(logged) == d.frames > 1500
    got = _by_topic(files)
    want = _writer_decode(loaded, logged, tmp_path / "ref.mcap")
    assert set(got) == set(want) and "/gps" in got and len(got) > 5
    for topic in want:
        assert got[topic] == want[topic], topic
    warnings = [m for p in files for topic, _s, _t, m in iter_mcap_records(p)
                if topic == "/log" and b"invalid frame" in m]
    assert len(warnings) == 1


class _Refuses(Decoder):
    """A decoder that must not be used."""

    def decode_batch(self, batch):
        raise AssertionError("the writer decoded a batch")

    def decode_frame(self, frame):
        raise AssertionError("the writer decoded a frame")


def test_writer_decodes_nothing_of_frames_handed_over_decoded(tmp_path):
    loaded = load_config(write_demo_config(tmp_path))
    frames = recorded_frames(3000)
    live = Decoder.from_config(loaded)
    rot = LogRotator(tmp_path / "logs", min_free_mb=0)
    sink = ProcessSink(rot, _Refuses.from_config(loaded), roles=loaded.roles)
    for k, fr in enumerate(frames):
        sink.write_frame_decoded(fr, live.decode_frame(fr))
        if k % 100 == 99:
            sink.ship()      # small shipments and (at the end) a large one
    sink.close(timeout=10.0)
    got = _by_topic([rot.path])
    want = _writer_decode(loaded, frames, tmp_path / "ref.mcap")
    assert set(got) == set(want) and len(got) > 5
    for topic in want:
        assert got[topic] == want[topic], topic
    assert [f for r in iter_mcap_frames(rot.path) for f in r.batch.frames()] == frames


def test_without_signals_only_the_gnss_fixes_of_the_decoded_frames(tmp_path):
    loaded = load_config(write_demo_config(tmp_path))
    frames = recorded_frames(3000)
    live = Decoder.from_config(loaded)
    rot = LogRotator(tmp_path / "logs", min_free_mb=0)
    sink = ProcessSink(rot, _Refuses.from_config(loaded), roles=loaded.roles, signals=False)
    for fr in frames:
        sink.write_frame_decoded(fr, live.decode_frame(fr))
    sink.close(timeout=10.0)
    got = _by_topic([rot.path])
    want = _writer_decode(loaded, frames, tmp_path / "ref.mcap")
    assert list(got) == ["/gps"] and got["/gps"] == want["/gps"] and len(got["/gps"]) >= 2
    assert [f for r in iter_mcap_frames(rot.path) for f in r.batch.frames()] == frames
