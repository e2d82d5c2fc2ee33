"""Sources: the fast candump reader against python-can's, every python-can format, gz and zst, MCAP
round trip, and broken files (garbled lines, truncation, corrupt compression) that give a clear
error while every good frame before the fault is still used."""
import gzip
import json
import shutil
import sys

import can
import numpy as np
import pytest

from canest.io.candump import iter_candump, parse_chunk
from canest.io.mcap import McapSink, iter_mcap_frames
from canest.io.sources import iter_recording
from canest.errors import InputError
from canest.frame import FrameBatch

from conftest import DATA, RAV4, ROOT


def _frames(path):
    out, issues = [], []
    for r in iter_recording(path):
        out += list(r.batch.frames())
        issues += r.issues
    return out, issues


def _ref_frames(n=2000):
    return list(can.CanutilsLogReader(str(RAV4 / "can.log")))[:n]


def test_fast_candump_matches_python_can_reader():
    ref = list(can.CanutilsLogReader(str(RAV4 / "can.log")))
    got = []
    for r in iter_candump(RAV4 / "can.log", chunk_bytes=300_000):  # many chunk boundaries
        assert not r.issues
        got += list(r.batch.frames())
    assert len(got) == len(ref) == 98800
    for m, f in zip(ref, got):
        assert f.timestamp == pytest.approx(m.timestamp, abs=1e-9)
        assert (f.channel, f.arbitration_id, f.data, f.is_extended) == (m.channel, m.arbitration_id,
                                                                         bytes(m.data), m.is_extended_id)


def test_candump_special_lines():
    text = (b"(1.000000) can0 123#R\n"
            b"(1.500000) can0 12345678#0102\n"
            b"(2.000000) vcan1 123##1AABBCCDDEEFF00112233\n"
            b"(2.100000) vcan1 124##2AABB\n"
            b"(2.200000) vcan1 125##3AABB\n"
            b"(2.300000) vcan1 126##0AABB\n"
            b"(2.500000) can0 20000080#0000000000000000\n"
            b"\n"
            b"(3.000000) can0 7FF#\n"
            b"(3.5) can0 7FF#1122 T\n")
    r = parse_chunk(text)
    fr = list(r.batch.frames())
    assert r.remote_frames == 1 and r.error_frames == 1 and not r.issues
    assert [(f.arbitration_id, f.is_extended, f.is_fd, f.data.hex()) for f in fr] == [
        (0x12345678, True, False, "0102"), (0x123, False, True, "aabbccddeeff00112233"),
        (0x124, False, True, "aabb"), (0x125, False, True, "aabb"), (0x126, False, True, "aabb"),
        (0x7FF, False, False, ""), (0x7FF, False, False, "1122")]
    assert fr[1].channel == "vcan1"
    # the FD flags nibble: 1 bit rate switch, 2 error state indicator
    assert [(f.bitrate_switch, f.error_state_indicator) for f in fr] == [
        (False, False), (True, False), (False, True), (True, True), (False, False), (False, False), (False, False)]


def test_garbled_lines_reported_with_line_numbers_and_good_frames_kept(tmp_path):
    lines = open(RAV4 / "can.log", "rb").read().splitlines(keepends=True)[:1000]
    lines[100] = b"this is not a frame\n"
    lines[500] = b"(46408.9) can0 0AA#12345\n"          # odd number of hex digits
    lines[700] = b"(46409.0) can0 0AA#ZZ00000000000000\n"  # not hex
    p = tmp_path / "bad.log"
    p.write_bytes(b"".join(lines) + b"(46410.0) can0 0A")  # truncated last line
    frames, issues = _frames(p)
    assert [i.line for i in issues] == [101, 501, 701, 1001]
    assert "not a candump frame line" in issues[0].message
    assert "truncated" in issues[-1].message
    assert len(frames) == 1000 - 3


def test_gzip_candump(tmp_path):
    p = tmp_path / "x.log.gz"
    with gzip.open(p, "wb") as f:
        raw = open(RAV4 / "can.log", "rb").read()[:200_000]
        f.write(raw[: raw.rfind(b"\n") + 1])
    frames, issues = _frames(p)
    assert not issues and len(frames) > 4000
    # a truncated gzip: clear error, frames before it kept
    raw = p.read_bytes()
    q = tmp_path / "cut.log.gz"
    q.write_bytes(raw[: len(raw) // 2])
    frames2, issues2 = _frames(q)
    assert issues2 and ("truncated" in issues2[-1].message or "corrupt" in issues2[-1].message)
    assert 0 < len(frames2) < len(frames)
    assert [f.data for f in frames2] == [f.data for f in frames[: len(frames2)]]


def _rav4_head(nbytes: int = 400_000) -> bytes:
    raw = open(RAV4 / "can.log", "rb").read()[:nbytes]
    return raw[: raw.rfind(b"\n") + 1]


def _zstd(data: bytes) -> bytes:
    """What the zstd tool writes: one frame with its checksum."""
    import zstandard

    return zstandard.ZstdCompressor(level=3, write_checksum=True).compress(data)


def test_zstd_candump_reads_as_the_plain_file(tmp_path):
    raw = _rav4_head()
    plain = tmp_path / "x.log"
    plain.write_bytes(raw)
    ref, _ = _frames(plain)
    p = tmp_path / "x.log.zst"
    p.write_bytes(_zstd(raw))
    frames, issues = _frames(p)
    assert not issues and frames == ref and len(ref) > 9000
    # frames of one file in two zstd frames (cat a.zst b.zst), read one after the other
    cut = raw.rfind(b"\n", 0, len(raw) // 2) + 1
    two = tmp_path / "two.log.zst"
    two.write_bytes(_zstd(raw[:cut]) + _zstd(raw[cut:]))
    assert _frames(two) == (ref, [])


def test_corrupt_or_cut_zstd_is_an_issue_and_keeps_the_frames_before(tmp_path):
    raw = _rav4_head()
    ref, _ = _frames(_write(tmp_path / "x.log", raw))
    z = _zstd(raw)
    cut, issues = _frames(_write(tmp_path / "cut.log.zst", z[: len(z) // 2]))
    assert 1000 < len(cut) < len(ref) and cut == ref[: len(cut)]
    assert "zstd stream ends before its end marker (file cut off?)" in issues[-1].message
    flipped = bytearray(z)
    flipped[len(z) // 2] ^= 0x5A
    frames, issues = _frames(_write(tmp_path / "flip.log.zst", bytes(flipped)))
    assert frames == ref[: len(frames)] and len(frames) < len(ref)
    assert "corrupt zstd data" in issues[-1].message and "checksum" in issues[-1].message
    frames, issues = _frames(_write(tmp_path / "junk.asc.zst", b"not zstd at all\n" * 10))
    assert not frames and "corrupt zstd data" in issues[-1].message
    frames, issues = _frames(_write(tmp_path / "empty.trc.zst", b""))
    assert not frames and "ends before its end marker" in issues[-1].message


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


def test_zstd_of_a_binary_format_is_refused(tmp_path):
    p = _write(tmp_path / "x.blf.zst", _zstd(b"LOGG"))
    with pytest.raises(InputError, match=r"\.zst compression applies to the text formats only"):
        iter_recording(p)
    from canest.io.writers import write_log

    with pytest.raises(InputError, match=r"\.gz compression applies to the text formats only"):
        write_log(tmp_path / "y.mcap.gz", FrameBatch.empty())


HIDE_ZSTANDARD = """
import sys

class _HideZstandard:
    \"\"\"zstandard is not installed: importing it fails, as a real ImportError.\"\"\"

    def find_spec(self, name, path=None, target=None):
        if name == "zstandard" or name.startswith("zstandard."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, _HideZstandard())
"""


@pytest.mark.parametrize("command", ["replay", "decode"])
def test_zstd_without_zstandard_is_one_line(tmp_path, command):
    import os
    import subprocess

    p = _write(tmp_path / "x.log.zst", _zstd(_rav4_head(20_000)))
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(HIDE_ZSTANDARD)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shim), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-m", "canest", command, str(p), "-c", str(ROOT / "config" / "rav4.toml")],
                       capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "needs the zstandard package" in err[0] and "pip install zstandard" in err[0]
    assert "Traceback" not in r.stderr


def test_replay_and_decode_of_a_zstd_candump_match_the_plain_file(tmp_path, capsys):
    from canest.cli import main

    raw = _rav4_head(600_000)
    plain, z = _write(tmp_path / "d.log", raw), _write(tmp_path / "d.log.zst", _zstd(raw))
    cfg = str(ROOT / "config" / "rav4.toml")
    out = {}
    for p in (plain, z):
        summary = tmp_path / f"{p.name}.json"
        rc = main(["replay", str(p), "-c", cfg, "--summary", str(summary), "--no-progress"])
        s = json.loads(summary.read_text())
        capsys.readouterr()
        rc2 = main(["decode", str(p), "-c", cfg, "-f", "csv"])
        out[p.name] = (rc, s["frames"], s["decoded_frames"], s["channels"], rc2, capsys.readouterr().out)
    assert out["d.log"] == out["d.log.zst"]
    assert out["d.log"][2] > 1000 and out["d.log"][5].count("\n") > 1000


def test_zstd_round_trip_gives_the_same_bytes(tmp_path):
    """canest's .log.zst holds what its .log holds, and writing the same frames twice gives the
    same file (so does .log.gz: no time stamp in the header)."""
    import zstandard
    from canest.io.writers import write_log

    frames, _ = _frames(_write(tmp_path / "src.log", _rav4_head(100_000)))
    batch = FrameBatch.from_frames(frames)
    for name in ("a.log", "a.log.zst", "b.log.zst", "a.log.gz", "b.log.gz"):
        write_log(tmp_path / name, batch)
    assert zstandard.ZstdDecompressor().decompressobj().decompress((tmp_path / "a.log.zst").read_bytes()) == \
        (tmp_path / "a.log").read_bytes()
    assert (tmp_path / "a.log.zst").read_bytes() == (tmp_path / "b.log.zst").read_bytes()
    assert (tmp_path / "a.log.gz").read_bytes() == (tmp_path / "b.log.gz").read_bytes()
    assert _frames(tmp_path / "a.log.zst") == (frames, [])
    if shutil.which("zstd"):     # the zstd tool reads canest's file, canest reads the tool's
        import subprocess

        got = subprocess.run(["zstd", "-dc", str(tmp_path / "a.log.zst")], capture_output=True, check=True)
        assert got.stdout == (tmp_path / "a.log").read_bytes()
        subprocess.run(["zstd", "-q", "-19", str(tmp_path / "a.log"), "-o", str(tmp_path / "c.log.zst")], check=True)
        assert _frames(tmp_path / "c.log.zst") == (frames, [])


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".csv", ".db", ".trc", ".mf4", ".log"])
def test_every_python_can_format_round_trips(tmp_path, suffix):
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    ref = _ref_frames(1500)
    p = tmp_path / f"rec{suffix}"
    with can.Logger(str(p)) as w:
        for m in ref:
            w.on_message_received(m)
    frames, issues = _frames(p)
    assert not issues
    if suffix == ".db":
        # python-can's SqliteWriter writes in batches and may not store the last ones: compare
        # with what the file holds, counted independently with sqlite3
        import sqlite3
        n = sqlite3.connect(str(p)).execute("select count(*) from messages").fetchone()[0]
        ref = ref[:n]
    assert len(frames) == len(ref) > 0
    # ASC and BLF store times relative to the start of the measurement (this drive uses a boot clock)
    rel = suffix in (".asc", ".blf")
    t0f, t0m = (frames[0].timestamp, ref[0].timestamp) if rel else (0.0, 0.0)
    for m, f in zip(ref, frames):
        assert f.arbitration_id == m.arbitration_id and f.data == bytes(m.data)
        assert f.timestamp - t0f == pytest.approx(m.timestamp - t0m, abs=2e-4 if suffix in (".trc",) else 1e-5)


def test_truncated_blf_keeps_frames_before_the_cut(tmp_path):
    ref = _ref_frames(20000)
    p = tmp_path / "rec.blf"
    with can.Logger(str(p)) as w:
        for m in ref:
            w.on_message_received(m)
    raw = p.read_bytes()
    q = tmp_path / "cut.blf"
    q.write_bytes(raw[: int(len(raw) * 0.6)])
    frames, issues = _frames(q)
    assert 0 < len(frames) < len(ref)
    assert [f.data for f in frames] == [bytes(m.data) for m in ref[: len(frames)]]
    # python-can's BLF reader stops silently at a cut object; either way no traceback and no garbage


def test_mcap_round_trip_and_truncation(tmp_path):
    ref = _ref_frames(5000)
    batch = FrameBatch.from_frames([__import__("canest.frame", fromlist=["Frame"]).Frame.from_can_message(m) for m in ref])
    p = tmp_path / "f.mcap"
    with McapSink(p, chunk_size=16 * 1024) as s:
        for a in range(0, 5000, 250):
            s.write_frames(batch.take(slice(a, a + 250)))
    frames, issues = _frames(p)
    assert not issues and len(frames) == 5000
    assert all(f.data == bytes(m.data) and f.arbitration_id == m.arbitration_id for f, m in zip(frames, ref))
    raw = p.read_bytes()
    q = tmp_path / "cut.mcap"
    q.write_bytes(raw[: len(raw) // 2])
    frames2, issues2 = _frames(q)
    assert issues2 and "truncated or corrupt" in issues2[-1].message and "byte" in issues2[-1].message
    assert 1000 < len(frames2) < 5000
    assert [f.data for f in frames2] == [f.data for f in frames[: len(frames2)]]


def test_mf4_real_file_reads_and_decodes():
    src = DATA / "css-canmod-gps" / "00000001-63BEF5CD.MF4"
    pytest.importorskip("asammdf")
    import cantools

    frames, issues = _frames(src)
    assert not issues and len(frames) > 1000
    db = cantools.database.load_file(str(DATA / "css-canmod-gps" / "gnss.dbc"))
    from canest.decode import Decoder
    dec = Decoder([(db, None, "auto")])
    cols = dec.decode_batch(FrameBatch.from_frames(frames))
    names = {c.message.name for c in cols}
    assert {"gnss_pos", "gnss_speed", "gnss_imu"} <= names
    pos = next(c for c in cols if c.message.name == "gnss_pos")
    lat = pos.values["Latitude"][pos.valid]
    assert np.all((lat > -90) & (lat < 90)) and np.ptp(lat) < 1.0  # one drive, plausible coordinates


def test_unknown_format_and_missing_file(tmp_path):
    p = tmp_path / "x.xyz"
    p.write_text("hi")
    with pytest.raises(InputError, match="unknown recording format"):
        iter_recording(p)
    with pytest.raises(InputError, match="not found"):
        iter_recording(tmp_path / "nope.log")


def test_compiled_and_numpy_candump_paths_agree(monkeypatch):
    """The optional numba scanner and the numpy tiers give the same frames, counts and issues."""
    from canest.io import candump_jit

    if not candump_jit.AVAILABLE:
        pytest.skip("numba not installed or CANEST_JIT=off")
    rng = np.random.default_rng(7)
    lines = open(RAV4 / "can.log", "rb").read().splitlines()[:5000]
    extra = [b"(1.000000) can0 123#R", b"(2.000000) vcan1 123##1AABBCCDD", b"(2.1) vcan1 123##2AABBCCDD",
             b"(2.2) vcan1 123##3AABB", b"(2.3) vcan1 123##0AABB", b"(2.5) can0 20000080#00",
             b"garbage", b"(3.0) can0 7FF#123", b"", b"(4.0)  can0   7FF#11", b"# comment",
             b"(5.0) c0 12345678#0011223344556677", b"(6.0) can0 800#00", b"(7.0) can0 7FF#1122 T"]
    for x in extra:
        lines.insert(int(rng.integers(0, len(lines))), x)
    buf = b"\n".join(lines) + b"\n(9.0) can0 1"

    def run():
        r = parse_chunk(buf, 1)
        return (list(r.batch.frames()), [str(i) for i in r.issues], r.remote_frames, r.error_frames, r.lines)

    jit = run()
    monkeypatch.setattr(candump_jit, "AVAILABLE", False)
    ref = run()
    assert jit == ref
    assert len(jit[1]) == 4 and jit[2] == 1 and jit[3] == 1
    assert {(f.bitrate_switch, f.error_state_indicator) for f in jit[0]} == {
        (False, False), (True, False), (False, True), (True, True)}


def test_iter_candump_takes_the_compiled_scanner_where_numba_is_loaded(tmp_path, monkeypatch):
    """Importing numba costs more than the scanner saves: by default a recording goes to the
    scanner only in a process that has numba loaded already; the frames are the same."""
    import sys

    from canest.io import candump_jit

    if not candump_jit.AVAILABLE:
        pytest.skip("numba not installed or CANEST_JIT=off")
    p = tmp_path / "rav4_head.log"
    p.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:6000]))
    calls = []
    scan = candump_jit.scan
    monkeypatch.setattr(candump_jit, "scan", lambda *a: calls.append(1) or scan(*a))

    def frames(**kw):
        calls.clear()
        res = list(iter_candump(p, chunk_bytes=16384, **kw))
        return [f for r in res for f in r.batch.frames()], len(res)

    ref, chunks = frames(jit=False)
    assert calls == [] and chunks > 8
    assert frames(jit=True) == (ref, chunks) and len(calls) == chunks
    assert frames() == (ref, chunks) and len(calls) == chunks            # numba is loaded here
    monkeypatch.delitem(sys.modules, "numba")
    assert frames() == (ref, chunks) and calls == []                     # a process without it


@pytest.mark.parametrize("tail", [b"", b"(46410.0) can0 12"], ids=["whole-lines", "truncated-last-line"])
def test_a_small_file_parses_as_through_the_pool(tmp_path, tail):
    """A file of one chunk is parsed in the calling thread, no pool started: the same frames,
    issues (line numbers, times) and progress as chunks parsed on the pool give."""
    import threading

    lines = open(RAV4 / "can.log", "rb").readlines()[:3000]
    lines[1000] = b"(46408.9) can0 garbled\n"
    p = tmp_path / "small.log"
    p.write_bytes(b"".join(lines) + tail)

    def read(chunk_bytes):
        seen, out, before = [], [], threading.active_count()
        for r in iter_candump(p, chunk_bytes=chunk_bytes, progress=seen.append):
            out.append((r, threading.active_count() - before))
        frames = [f for r, _ in out for f in r.batch.frames()]
        issues = [(i.line, i.t, i.message) for r, _ in out for i in r.issues]
        return frames, issues, seen[-1], max(n for _, n in out)

    one, pooled = read(1 << 20), read(20_000)
    assert pooled[3] > 0
    if not tail:
        assert one[3] == 0                  # no thread started
    assert one[0] == pooled[0] and len(one[0]) == 3000 - 1
    assert one[1] == pooled[1] and [i[0] for i in one[1]] == [1001] + ([3001] if tail else [])
    assert one[2] == pooled[2] == p.stat().st_size   # f.tell() of the last chunk: the whole file
