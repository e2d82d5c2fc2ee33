"""The array readers (MF4 through asammdf's arrays, BLF parsed with numpy): frame by frame the same
as python-can's readers of the same file -- time, ID, extended/FD flags, BRS/ESI, data, channel,
remote and error frames --, chunk by chunk, with the frames canest cannot use reported by record."""
from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from canest.io.sources import iter_recording
from test_formats_conformance import _synthetic, canest_read, python_can_frames

DATA = Path(__file__).parent / "data"


def _same_as_python_can(path: Path) -> dict:
    want_data, want_other = python_can_frames(path)
    got = canest_read(path)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert got["data"] == want_data and want_data
    assert got["other"] == want_other
    assert got["remote"] == sum(k[0] == "remote" for k in want_other)
    assert got["errors"] == sum(k[0] == "error" for k in want_other)
    return got


# ---- MF4 ---------------------------------------------------------------------------------------
def _mf4_bulk(path: Path, rows: list[dict], t0: float = 1_700_000_000.0) -> None:
    """One CAN_DataFrame group of python-can's layout, written as arrays (``rows``: fields)."""
    from datetime import datetime, timezone

    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS
    from can.io.mf4 import STD_DTYPE

    rec = np.zeros(len(rows), dtype=STD_DTYPE)
    for i, r in enumerate(rows):
        for k, v in r.items():
            if k == "DataBytes":
                rec[f"CAN_DataFrame.{k}"][i, :len(v)] = list(v)
            elif k != "t":
                rec[f"CAN_DataFrame.{k}"][i] = v
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)
    mdf.append(Signal(name="CAN_DataFrame", samples=rec, timestamps=np.array([r["t"] for r in rows]),
                      source=SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)))
    mdf.save(path, overwrite=True)
    mdf.close()


def test_mf4_flags_channels_remote_and_error_frames_as_python_can_reads_them(tmp_path):
    pytest.importorskip("asammdf")
    p = tmp_path / "x.mf4"
    w = can.MF4Writer(str(p))
    for m in _synthetic():
        w.on_message_received(m)
    w.stop()
    got = _same_as_python_can(p)
    assert {k[2] for k in got["data"]} == {"can0", "can1", "can2"}
    assert {k[7:] for k in got["data"] if k[5]} == {(True, False), (False, True), (True, True), (False, False)}
    assert got["remote"] == 3 and got["errors"] == 3


def test_mf4_of_a_logger_with_several_frame_groups_merges_them_in_time_order():
    """CSS Electronics' CANedge file: three CAN_DataFrame groups with frames (and empty ones)."""
    pytest.importorskip("asammdf")
    got = _same_as_python_can(DATA / "css-canmod-gps" / "00000001-63BEF5CD.MF4")
    t = [k[1] for k in got["data"]]
    assert t == sorted(t) and len(got["data"]) > 4000


def test_mf4_streams_in_chunks_and_reports_frames_it_cannot_use(tmp_path):
    pytest.importorskip("asammdf")
    from canest.io.mf4 import iter_mf4

    rows = [{"t": i * 0.001, "BusChannel": i % 2, "ID": 0x100 + i % 50, "DLC": 8, "DataLength": 8,
             "DataBytes": bytes([i % 256] * 8)} for i in range(5000)]
    rows[1234].update(DataLength=12, DLC=9, DataBytes=bytes(range(12)))     # 12 bytes, not CAN FD
    rows[2345].update(ID=0x800)                                            # 11-bit ID out of range
    rows[3456].update(ID=0x18DA00F1, IDE=1, EDL=1, BRS=1, DLC=9, DataLength=12, DataBytes=bytes(range(12)))
    p = tmp_path / "big.mf4"
    _mf4_bulk(p, rows)
    chunks = list(iter_mf4(p, batch_size=1000))
    assert len(chunks) >= 5
    issues = [i for c in chunks for i in c.issues]
    assert [(i.line, i.unit) for i in issues] == [(1235, "frame"), (2346, "frame")]
    assert "12 data bytes in a classic CAN frame" in issues[0].message
    assert "arbitration ID 0x800 out of range" in issues[1].message
    assert issues[0].t == pytest.approx(1_700_000_000.0 + 1.234)
    frames = [f for c in chunks for f in c.batch.frames()]
    assert len(frames) == 4998
    keep = [r for i, r in enumerate(rows) if i not in (1234, 2345)]
    assert [f.arbitration_id for f in frames] == [r["ID"] for r in keep]
    assert [f.data for f in frames] == [bytes(r["DataBytes"][:r["DataLength"]]) for r in keep]
    assert [f.channel for f in frames[:3]] == ["can0", "can1", "can0"]
    fd = [f for f in frames if f.is_fd]
    assert len(fd) == 1 and fd[0].is_extended and fd[0].bitrate_switch and not fd[0].error_state_indicator
    # the whole file as the replay reads it: the same frames
    assert sum(len(r.batch) for r in iter_recording(p)) == 4998


# ---- BLF -----------------------------------------------------------------------------------------
def _blf_object(obj_type: int, body: bytes, t_ns: int, version: int = 1) -> bytes:
    """One object with python-can's header layouts (``can.io.blf``), padded as its writer pads."""
    from can.io import blf

    if version == 2:
        head = blf.OBJ_HEADER_V2_STRUCT.pack(blf.TIME_ONE_NANS, 0, 0, t_ns)
    else:
        head = blf.OBJ_HEADER_V1_STRUCT.pack(blf.TIME_ONE_NANS, 0, 0, t_ns)
    hs = blf.OBJ_HEADER_BASE_STRUCT.size + len(head)
    size = hs + len(body)
    return blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", hs, version, size, obj_type) + head + body + bytes(len(body) % 4)


def _blf_file(path: Path, objects: list[bytes], per_container: int = 3) -> None:
    """Objects in uncompressed containers of ``per_container`` objects (python-can's structs)."""
    import struct

    from can.io import blf

    body = b""
    for a in range(0, len(objects), per_container):
        data = b"".join(objects[a:a + per_container])
        cont = blf.LOG_CONTAINER_STRUCT.pack(blf.NO_COMPRESSION, len(data)) + data
        size = 16 + len(cont)
        body += blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, size, blf.LOG_CONTAINER) + cont + bytes(size % 4)
    st = (2024, 5, 3, 2, 10, 20, 30, 400)
    head = blf.FILE_HEADER_STRUCT.pack(b"LOGG", blf.FILE_HEADER_SIZE, 0, 0, 0, 0, 0, 0, 0, 0,
                                       blf.FILE_HEADER_SIZE + len(body), len(body), len(objects), 0, *st, *st)
    path.write_bytes(head + bytes(blf.FILE_HEADER_SIZE - len(head)) + body)
    assert struct.unpack_from("<4s", path.read_bytes())[0] == b"LOGG"


def _can_msg(ch, aid, data, dlc=None, flags=0, t=0, obj_type=1, version=1):
    from can.io import blf

    dlc = len(data) if dlc is None else dlc
    return _blf_object(obj_type, blf.CAN_MSG_STRUCT.pack(ch, flags, dlc, aid, bytes(data).ljust(8, b"\0")),
                       t, version)


def test_blf_every_frame_object_kind_as_python_can_reads_it(tmp_path):
    """CAN_MESSAGE, CAN_MESSAGE2 (header version 2), CAN_FD_MESSAGE with BRS/ESI, CAN_FD_MESSAGE_64
    (remote too), CAN_ERROR_EXT, remote frames, extended IDs, three channels, objects split across
    containers, a payload that holds the bytes "LOBJ" and a marker object that carries no frame."""
    from can.io import blf

    objs = [_can_msg(1, 0x123, b"\x11\x22\x33", t=1_000_000),
            _can_msg(2, 0x18DAF110 | blf.CAN_MSG_EXT, b"LOBJLOBJ", t=2_000_000, obj_type=86, version=2),
            _can_msg(1, 0x124, b"", dlc=4, flags=blf.REMOTE_FLAG, t=3_000_000),
            _blf_object(blf.CAN_FD_MESSAGE, blf.CAN_FD_MSG_STRUCT.pack(
                3, 0, 9, 0x200, 0, 0, blf.EDL | blf.BRS, 12, bytes(range(12)).ljust(64, b"\0")), 4_000_000),
            _blf_object(blf.CAN_FD_MESSAGE, blf.CAN_FD_MSG_STRUCT.pack(
                1, 0, 15, 0x201, 0, 0, blf.EDL | blf.ESI, 64, bytes(range(64))), 5_000_000),
            _blf_object(blf.CAN_FD_MESSAGE_64, blf.CAN_FD_MSG_64_STRUCT.pack(
                2, 13, 32, 0, 0x1ABCDE | blf.CAN_MSG_EXT, 0, 0x1000 | 0x2000 | 0x4000, 0, 0, 0, 0, 0, 0, 0, 0)
                + bytes(range(100, 132)), 6_000_000, version=2),
            _blf_object(blf.CAN_FD_MESSAGE_64, blf.CAN_FD_MSG_64_STRUCT.pack(
                1, 2, 0, 0, 0x300, 0, 0x10, 0, 0, 0, 0, 0, 0, 0, 0), 7_000_000),
            _blf_object(blf.CAN_ERROR_EXT, blf.CAN_ERROR_EXT_STRUCT.pack(
                2, 0, 0, 0, 0, 0, 0, 0, 0, bytes(8)), 8_000_000),
            _blf_object(blf.GLOBAL_MARKER, bytes(40), 8_500_000),
            _can_msg(1, 0x7FF, bytes(range(8)), dlc=12, t=9_000_000)]      # classic DLC 12: 8 bytes
    p = tmp_path / "kinds.blf"
    _blf_file(p, objs, per_container=2)
    got = _same_as_python_can(p)
    assert [k[3] for k in got["data"]] == [0x123, 0x18DAF110, 0x200, 0x201, 0x1ABCDE, 0x7FF]
    assert [k[2] for k in got["data"]] == ["can0", "can1", "can2", "can0", "can1", "can0"]
    assert [k[7:] for k in got["data"] if k[5]] == [(True, False), (False, True), (True, True)]
    assert got["remote"] == 2 and got["errors"] == 1
    assert got["skipped"] == {f"blf_object_{blf.GLOBAL_MARKER}": 1}


def test_blf_large_file_in_many_windows_matches_python_can(tmp_path, monkeypatch):
    """Small containers and small parse windows: objects cross both boundaries."""
    import canest.io.blf as cblf

    monkeypatch.setattr(cblf, "WINDOW", 5000)
    p = tmp_path / "many.blf"
    with can.BLFWriter(str(p), max_container_size=700) as w:
        for rep in range(40):
            for m in _synthetic():
                m.timestamp += rep
                w.on_message_received(m)
    got = _same_as_python_can(p)
    assert len(got["data"]) == 40 * 24


def test_blf_unknown_header_version_is_an_issue_and_a_short_object_falls_back(tmp_path):
    from can.io import blf

    bad_version = bytearray(_can_msg(1, 0x101, b"\x01", t=2_000_000))
    bad_version[6] = 3                                           # header version 3
    p = tmp_path / "v3.blf"
    _blf_file(p, [_can_msg(1, 0x100, b"\x00", t=1_000_000), bytes(bad_version),
                  _can_msg(1, 0x102, b"\x02", t=3_000_000)])
    got = canest_read(p)
    assert [k[3] for k in got["data"]] == [0x100, 0x102] == [k[3] for k in python_can_frames(p)[0]]
    assert len(got["issues"]) == 1 and "unknown header version 3" in got["issues"][0].message
    assert got["issues"][0].unit == "byte" and got["issues"][0].t == pytest.approx(got["data"][0][1])

    # a CAN_MESSAGE object 4 bytes shorter than its fields: python-can reads on into the next
    # object's bytes; canest hands the file to python-can's reader and says so
    short = _blf_object(blf.CAN_MESSAGE, blf.CAN_MSG_STRUCT.pack(1, 0, 2, 0x110, b"\xaa\xbb")[:12], 1_500_000)
    q = tmp_path / "short.blf"
    _blf_file(q, [_can_msg(1, 0x100, b"\x00", t=1_000_000), short, _can_msg(1, 0x102, b"\x02", t=3_000_000)])
    res = list(iter_recording(q))
    notes = [n for r in res for n in r.notes]
    assert len(notes) == 1 and "python-can's reader" in notes[0] and "shorter than its fields" in notes[0]
    assert [f.arbitration_id for r in res for f in r.batch.frames()] == [m.arbitration_id for m in
                                                                          can.BLFReader(str(q))]


# ---- SQLite --------------------------------------------------------------------------------------
def _sqlite(path: Path, rows: list[tuple], layout: str = "ts REAL, arbitration_id INTEGER, extended INTEGER, "
            "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB") -> None:
    import sqlite3

    con = sqlite3.connect(path)
    con.execute(f"CREATE TABLE messages ({layout})")
    con.executemany(f"INSERT INTO messages VALUES ({', '.join('?' * len(rows[0]))})", rows)
    con.commit()
    con.close()


def test_sqlite_rows_as_python_can_reads_them_in_chunks(tmp_path):
    from canest.io.sqlite import iter_sqlite

    rows = [(1000.0 + i / 100, 0x100 + i % 7, 0, 0, 0, i % 9, bytes(range(i % 9))) for i in range(300)]
    rows[10] = (1000.1, 0x18DA00F1, 1, 0, 0, 12, bytes(range(12)))        # CAN FD by its length
    rows[11] = (1000.11, 0x123, 0, 1, 0, 4, b"")                           # remote
    rows[12] = (1000.12, 0, 0, 0, 1, 0, b"")                               # error
    rows[13] = (1000.13, 0x124, 0, 0, 0, 8, None)                          # no data: DLC 8, 0 bytes
    rows[14] = (1000.14, 0x125, 0, 0, 0, 2, bytes(2))
    p = tmp_path / "x.db"
    _sqlite(p, rows)
    want_data, want_other = python_can_frames(p, fd_by_length=True)
    got = canest_read(p)
    assert [(i.line, i.unit) for i in got["issues"]] == [(14, "frame")]
    assert "DLC 8 but 0 data bytes" in got["issues"][0].message
    assert got["issues"][0].t == pytest.approx(1000.13)
    assert got["data"] == [k for k in want_data if k[3] != 0x124] and len(got["data"]) == 297
    assert got["other"] == want_other and got["remote"] == 1 and got["errors"] == 1
    assert {k[2] for k in got["data"]} == {"can0"} and [k[5] for k in got["data"]].count(True) == 1
    chunks = list(iter_sqlite(p, batch_size=64))
    assert len(chunks) == 5 and sum(c.unassigned for c in chunks) == 297


def test_sqlite_of_another_layout_is_read_by_python_can_with_a_note(tmp_path):
    p = tmp_path / "other.db"
    _sqlite(p, [(1.0 + i, 0x100 + i, 0, 0, 0, 1, bytes([i]), "x") for i in range(5)],
            layout="ts REAL, arbitration_id INTEGER, extended INTEGER, remote INTEGER, error INTEGER, "
                   "dlc INTEGER, payload BLOB, note TEXT")
    res = list(iter_recording(p))
    assert any("python-can's reader" in n and "payload" in n for r in res for n in r.notes)


# ---- ASC and TRC ---------------------------------------------------------------------------------
def test_asc_fast_lines_and_python_can_lines_interleave_in_file_order(tmp_path, monkeypatch):
    """A python-can ASC with CANoe's other lines, CAN FD, remote and error frames among the plain
    frames, read in small blocks: the same frames as python-can's reader, the other lines
    counted, a garbled line reported by its number."""
    import canest.io.textfast as tf
    from test_formats_conformance import CANOE_SNIPPET

    monkeypatch.setattr(tf, "CHUNK", 700)
    p = tmp_path / "mix.asc"
    with can.ASCWriter(str(p)) as w:
        for rep in range(30):
            for m in _synthetic():
                m.timestamp += rep
                w.on_message_received(m)
    lines = p.read_text().splitlines(keepends=True)
    extra = [ln for ln in CANOE_SNIPPET.splitlines(keepends=True)
             if "Statistic" in ln or "SV:" in ln or "OverloadFrame" in ln]
    body = lines[5:]
    lines = lines[:5] + body[:200] + extra + body[200:400] + extra + body[400:]
    bad = 5 + 300
    assert " d " in lines[bad]
    ref = tmp_path / "ref.asc"                     # python-can raises on the garbled line
    ref.write_text("".join(lines[:bad] + lines[bad + 1:]))
    want_data, want_other = python_can_frames(ref)
    lines[bad] = lines[bad].replace(" d ", " d Z ")
    p.write_text("".join(lines))
    got = canest_read(p)
    assert [(i.line, i.unit) for i in got["issues"]] == [(bad + 1, "line")]
    assert got["data"] == want_data and len(want_data) == 30 * 24 - 1
    assert got["other"] == want_other
    assert got["skipped"] == {"statistic": 2, "system_variable": 2, "trigger_block": 2,
                              "start_of_measurement": 1}
    assert got["errors"] == sum(k[0] == "error" for k in want_other) + 4     # overload frames


def test_trc_fast_lines_keep_channels_flags_and_line_numbers(tmp_path, monkeypatch):
    import canest.io.textfast as tf
    from canest.frame import Frame, FrameBatch
    from canest.io.writers import write_log

    monkeypatch.setattr(tf, "CHUNK", 500)
    msgs = [m for m in _synthetic() if not (m.is_remote_frame or m.is_error_frame)] * 20
    p = tmp_path / "x.trc"
    write_log(p, FrameBatch.from_frames([Frame.from_can_message(m, f"can{m.channel}") for m in msgs]))
    got = canest_read(p)
    assert not got["issues"]
    assert [(k[2], k[3], k[5], k[6], k[7], k[8]) for k in got["data"]] == [
        (f"can{m.channel}", m.arbitration_id, m.is_fd, bytes(m.data), m.is_fd and m.bitrate_switch,
         m.is_fd and m.error_state_indicator) for m in msgs]
    # every frame line is read here, with its line number; the header's lines carry no frame
    res = list(iter_recording(p))
    rows = np.concatenate([r.batch.source_rows for r in res if len(r.batch)])
    text = p.read_text().splitlines()
    assert all(not text[i - 1].startswith(";") and text[i - 1].split()[0].isdigit() for i in rows.tolist())
    assert len(rows) == len(msgs) and np.all(np.diff(rows) == 1)


def test_csv_lines_as_python_can_reads_them_and_unassigned_counted(tmp_path):
    p = tmp_path / "x.csv"
    with can.CSVWriter(str(p)) as w:
        for rep in range(10):
            for m in _synthetic():
                m.timestamp += rep
                w.on_message_received(m)
    lines = p.read_text().splitlines(keepends=True)
    bad = 100
    ref = tmp_path / "ref.csv"
    ref.write_text("".join(lines[:bad] + lines[bad + 1:]))
    want_data, want_other = python_can_frames(ref, fd_by_length=True)
    f = lines[bad].split(",")
    lines[bad] = ",".join(f[:2] + ["2"] + f[3:])                # extended flag 2: python-can reads 0
    p.write_text("".join(lines))
    res = list(iter_recording(p))
    got = canest_read(p)
    assert [(i.line, i.unit) for i in got["issues"]] == [(bad + 1, "line")]
    assert got["data"] == want_data and got["other"] == want_other
    assert sum(r.unassigned for r in res) == len(want_data) and {k[2] for k in got["data"]} == {"can0"}
    assert sum(k[5] for k in got["data"]) == 60                   # CAN FD by its length


@pytest.mark.parametrize("suffix", [".asc", ".trc"])
def test_columns_of_one_layout_and_the_line_parser_agree_with_python_can(suffix, tmp_path):
    """The real drive's frames as ASC / TRC: the lines of one length and layout are read as
    columns, the others by the line parser or python-can's reader; a line whose DLC is one less
    than its bytes (python-can reads the first DLC bytes), and an extended ID, among them."""
    from conftest import RAV4

    from canest.io.textfast import asc_spec, parse_block, parse_lines, trc_spec

    msgs = list(can.LogReader(str(RAV4 / "can.log")))[:6000]
    for m in msgs:
        m.channel = int(m.channel[3:])
    msgs[100].arbitration_id, msgs[100].is_extended_id = 0x18DAF110, True
    p = tmp_path / f"drive{suffix}"
    with can.Logger(str(p)) as w:
        for m in msgs:
            w.on_message_received(m)
    lines = p.read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if i > 3000 and (" d 8 " in ln or " 8    " in ln))
    lines[k] = lines[k].replace(" d 8 ", " d 7 ") if suffix == ".asc" else lines[k]
    p.write_text("".join(lines))
    got = _same_as_python_can(p)
    assert len(got["data"]) == 6000 and got["data"][100][4]
    buf = p.read_bytes()
    head = "".join(lines[:20])
    spec = asc_spec(head) if suffix == ".asc" else trc_spec(head)
    cols, plain = parse_block(spec, buf, 1), parse_lines(spec, buf, 1)
    assert list(cols.batch.frames()) == list(plain.batch.frames())
    assert np.array_equal(cols.fast, plain.fast) and cols.fast.sum() >= 5990
