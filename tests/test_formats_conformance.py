"""Every recording read the way the tool that wrote it meant it: canest against python-can's own
readers, frame by frame (time, ID, extended/remote/error/FD flags, CAN FD's BRS/ESI, data, channel
after canest's naming), on real third-party files (tests/data/thirdparty, see its README), CANoe-
and PCAN-style snippets, and files written by python-can's writers and by canest's (every suffix
of its table of formats, compressed too); then the channel rule on replay and decode.

canest's documented channel naming (docs/formats.md), written out here on its own: a numbered
channel is ``can{n}`` counting from 0 -- python-can's ASC/BLF readers count from 0 already, its
TRC reader from 1 (PCAN's numbering, so 1 is can0) --, a named one stays as written, and a format
with no channel column (CSV, SQLite) gives can0.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from canest.cli import main
from canest.frame import Frame, FrameBatch
from canest.io.formats import FORMATS, TEXT_SUFFIXES
from canest.io.sources import iter_recording
from canest.io.writers import write_log

from conftest import RAV4, ROOT

CORPUS = Path(__file__).parent / "data" / "thirdparty"
THIRD = CORPUS / "python-can"
KVASER = CORPUS / "kvaser"
RAV4_CONFIG = ROOT / "config" / "rav4.toml"


def expected_channel(ch, suffix: str) -> str:
    if ch is None or ch == "":
        return "can0"
    if isinstance(ch, int):
        return f"can{ch - 1 if suffix == '.trc' else ch}"
    return str(ch)


def _suffix(path: Path) -> str:
    s = [x.lower() for x in path.suffixes]
    return s[-2] if s[-1] in (".gz", ".zst") else s[-1]


def _key(t, ch, aid, ext, fd, data, remote=False, error=False, brs=False, esi=False):
    if error:
        return ("error", round(t, 6), ch)
    if remote:
        return ("remote", round(t, 6), ch, aid, ext)
    # BRS and ESI exist on CAN FD frames only
    return ("data", round(t, 6), ch, aid, ext, fd, bytes(data), fd and bool(brs), fd and bool(esi))


def _for_python_can(path: Path) -> Path:
    """``path``, or a ``.zst`` decompressed beside it (python-can reads ``.gz`` only)."""
    if path.suffix != ".zst":
        return path
    import zstandard

    out = path.with_name(path.name[:-4])
    with open(path, "rb") as src, open(out, "wb") as dst:
        zstandard.ZstdDecompressor().copy_stream(src, dst)
    return out


def python_can_frames(path: Path, fd_by_length: bool = False) -> tuple[list, list]:
    """(data frames, remote and error frames) as python-can's reader returns them, as keys."""
    suf = _suffix(path)
    data, other = [], []
    for m in can.LogReader(str(_for_python_can(path))):
        fd = m.is_fd or (fd_by_length and len(m.data) > 8)
        k = _key(m.timestamp, expected_channel(m.channel, suf), m.arbitration_id, m.is_extended_id,
                 fd, m.data, m.is_remote_frame, m.is_error_frame, m.bitrate_switch, m.error_state_indicator)
        (data if k[0] == "data" else other).append(k)
    return data, other


def canest_read(path: Path) -> dict:
    out = {"data": [], "other": [], "issues": [], "skipped": {}, "remote": 0, "errors": 0}
    for r in iter_recording(path):
        out["data"] += [_key(f.timestamp, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data,
                             brs=f.bitrate_switch, esi=f.error_state_indicator)
                        for f in r.batch.frames()]
        out["other"] += [_key(f.timestamp, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data,
                              f.is_remote, f.is_error) for f in r.other_frames]
        out["issues"] += r.issues
        out["remote"] += r.remote_frames
        out["errors"] += r.error_frames
        for k, v in r.skipped.items():
            out["skipped"][k] = out["skipped"].get(k, 0) + v
    return out


# ---- real third-party files -------------------------------------------------------------------
# python-can's synthetic BLF test frames hold values no bus carries (an 11-bit ID of 0x4444444,
# a classic DLC of 0x33): python-can returns them, canest reports each one (the named difference)
OUT_OF_RANGE = {"python-can/test_CanMessage.blf", "python-can/test_CanFdMessage.blf"}
# every file of the corpus that python-can reads, as "<source folder>/<file>"
FILES = sorted(f"{d.name}/{p.name}" for d in (THIRD, KVASER) for p in d.iterdir()
               if p.suffix in (".asc", ".trc", ".blf", ".mf4"))


@pytest.mark.parametrize("name", [n for n in FILES if n not in OUT_OF_RANGE])
def test_third_party_file_reads_as_python_can_reads_it(name):
    path = CORPUS / name
    if path.suffix == ".mf4":
        pytest.importorskip("asammdf")
    want_data, want_other = python_can_frames(path)
    got = canest_read(path)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert got["data"] == want_data
    assert got["other"] == want_other
    assert got["remote"] == sum(k[0] == "remote" for k in want_other)
    assert got["errors"] >= sum(k[0] == "error" for k in want_other)


def test_third_party_fd_frames_keep_brs_and_esi():
    """The corpus holds CAN FD frames with BRS and ESI set (CANoe ASC, BLF CAN_FD_MESSAGE and
    CAN_FD_MESSAGE_64): canest carries both flags, as the comparison above checks frame by frame."""
    flags = {}
    for name in ("test_CanFdMessage.asc", "test_CanFdMessage64.asc", "logfile.asc", "issue_1905.blf"):
        for k in canest_read(THIRD / name)["data"]:
            flags[(k[7], k[8])] = flags.get((k[7], k[8]), 0) + 1
    assert flags.get((True, True)) and flags.get((True, False)) and flags.get((False, False))


@pytest.mark.parametrize("name", sorted(OUT_OF_RANGE))
def test_out_of_range_synthetic_frames_are_reported_not_used(name):
    path = CORPUS / name
    want_data, _ = python_can_frames(path)
    got = canest_read(path)
    assert want_data and not got["data"]
    assert len(got["issues"]) == len(want_data)
    assert all("not a valid frame" in i.message and i.unit == "byte" for i in got["issues"])


def test_trc_of_every_version_numbers_its_bus_from_can0():
    for v in ("V1_0_BUS1", "V1_1", "V1_3", "V2_0_BUS1", "V2_1"):
        got = canest_read(THIRD / f"test_CanMessage_{v}.trc")
        assert {k[2] for k in got["data"] + got["other"]} == {"can0"}, v
        # the bus-status line is counted by kind, the remote frame (the last line) is kept
        assert got["skipped"] == {"status": 1} and got["remote"] == 1, v
    two = canest_read(THIRD / "test_CanMessage.trc")        # buses 2 and 1 of a TRC 2.1
    assert [k[2] for k in two["data"]] == ["can1", "can0"]


def test_canoe_lines_without_frames_are_counted_by_kind():
    got = canest_read(THIRD / "logfile.asc")
    assert not got["issues"]
    # the file's own lines: 2 trigger-block lines, "Start of measurement", 3 chip-status lines,
    # 6 statistics lines, 2 J1939 transport-protocol lines
    assert got["skipped"] == {"trigger_block": 2, "start_of_measurement": 1, "status": 3,
                              "statistic": 6, "j1939_tp": 2}
    _, other = python_can_frames(THIRD / "logfile.asc")
    assert got["errors"] == sum(k[0] == "error" for k in other) == 4


CANOE_SNIPPET = """\
date Sam Sep 30 15:06:13.191 2017
base hex  timestamps absolute
internal events logged
// version 9.0.0
Begin Triggerblock Sam Sep 30 15:06:13.191 2017
   0.000000 Start of measurement
   0.100000 SV: 2 0 1 ::Engine::EngineSpeed = 1200
   0.200000 Int_Ev := 1
   0.300000 log trigger event
   0.400000 1  OverloadFrame
   0.500000 2  OverloadFrame
   1.000000 1  64              Tx   d 8 00 01 02 03 04 05 06 07  Length = 232016 BitCount = 119 ID = 100
   1.010000 2  65              Rx   d 9 10 11 12 13 14 15 16 17
   1.020000 1  66              Rx   d F 20 21 22 23 24 25 26 27
   1.030000 1  Statistic: D 3 R 0 XD 0 XR 0 E 0 O 2 B 0.04%
   1.040000 1  ErrorFrame
End TriggerBlock
"""


def test_canoe_overload_frames_count_as_error_frames_and_dlc_9_to_15_is_8_bytes(tmp_path):
    p = tmp_path / "canoe.asc"
    p.write_text(CANOE_SNIPPET)
    want_data, want_other = python_can_frames(p)
    got = canest_read(p)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert got["data"] == want_data and len(want_data) == 3
    assert [len(k[6]) for k in got["data"]] == [8, 8, 8]
    # python-can drops overload frames; canest counts them with the error frames (named difference)
    assert sum(k[0] == "error" for k in want_other) == 1 and got["errors"] == 1 + 2
    assert got["skipped"] == {"trigger_block": 2, "start_of_measurement": 1, "system_variable": 1,
                              "environment_variable": 1, "log_event": 1, "statistic": 1}


PCAN = {
    "1.1": """\
;$FILEVERSION=1.1
;$STARTTIME=44548.6028595139
;   Message Number
;   |         Time Offset (ms)
;   |         |        Type
;   |         |        |        ID (hex)
;   |         |        |        |     Data Length
;   |         |        |        |     |   Data Bytes (hex) ...
;---+--   ----+----  --+--  ----+---  +  -+ -- -- -- -- -- -- --
     1)     17535.4  Rx         0100  8  00 01 02 03 04 05 06 07
     2)     17540.3  Warng  FFFFFFFF  4  00 00 00 08  BUSHEAVY
     3)     17541.0  Error  00000008  5  04 00 02 00 88
     4)     17700.3  Tx     18FF0001  2  AA BB
     5)     17710.0  Rx         0704  1  RTR
""",
    "1.3": """\
;$FILEVERSION=1.3
;$STARTTIME=44548.6028595139
;---+-- ------+------ +- --+-- ----+--- +- -+-- -+ -- -- -- -- -- -- --
     1)     17535.400 1  Rx        0100 -  8    00 01 02 03 04 05 06 07
     2)     17540.300 2  Warng FFFFFFFF -  4    00 00 00 08 BUSHEAVY
     3)     17541.000 2  Error 00000008 -  5    04 00 02 00 88
     4)     17700.300 2  Tx    18FF0001 -  2    AA BB
     5)     17710.000 1  Rx        0704 -  1    RTR
""",
    "2.0": """\
;$FILEVERSION=2.0
;$STARTTIME=44548.6028595139
;$COLUMNS=N,O,T,I,d,l,D
;---+-- ------+------ +- --+----- +- +- +- -- -- -- -- -- -- --
      1     17535.400 DT     0100 Rx 8  00 01 02 03 04 05 06 07
      2     17540.300 ST          Rx    00 00 00 08
      3     17541.000 ER          Rx 5  04 00 02 00 88
      4     17545.000 EC          Rx    00 80
      5     17700.300 DT 18FF0001 Tx 2  AA BB
      6     17705.000 FD     0123 Rx 12 01 02 03 04 05 06 07 08 09 0A 0B 0C
      7     17710.000 RR     0704 Rx 1
""",
    "2.1": """\
;$FILEVERSION=2.1
;$STARTTIME=44548.6028595139
;$COLUMNS=N,O,T,B,I,d,R,L,D
;---+-- ------+------ +- +- --+----- +- +- +--- +- -- -- -- -- -- -- --
      1     17535.400 DT 1      0100 Rx -  8    00 01 02 03 04 05 06 07
      2     17540.300 ST 2         - Rx -  4    00 00 00 08
      3     17541.000 ER 2         - Rx -  5    04 00 02 00 88
      4     17545.000 EV 1         - Rx -  0
      5     17700.300 DT 2  18FF0001 Tx -  2    AA BB
      6     17705.000 FB 1      0123 Rx -  9    01 02 03 04 05 06 07 08 09 0A 0B 0C
      7     17710.000 RR 1      0704 Rx -  1""",
}


@pytest.mark.parametrize("version", sorted(PCAN))
def test_pcan_trc_status_and_error_lines(version, tmp_path):
    p = tmp_path / "pcan.trc"
    p.write_text(PCAN[version])
    want_data, want_other = python_can_frames(p)
    got = canest_read(p)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert got["data"] == want_data and len(want_data) == (3 if version.startswith("2") else 2)
    assert got["other"] == want_other and got["remote"] == 1
    # python-can drops PCAN error-frame lines; canest counts them (named difference)
    assert got["errors"] == 1
    skipped = {"status": 1}
    if version in ("2.0", "2.1"):
        skipped.update({"2.0": {"error_counter": 1}, "2.1": {"event": 1}}[version])
    assert got["skipped"] == skipped
    if version in ("1.3", "2.1"):                     # a bus column: bus 2 is can1
        assert {k[2] for k in got["data"]} == {"can0", "can1"}


PCAN_FD = """\
;$FILEVERSION=2.1
;$STARTTIME=44548.6028595139
;$COLUMNS=N,O,T,B,I,d,R,L,D
;---+-- ------+------ +- +- --+----- +- +- +--- +- -- -- -- -- -- -- --
      1     17535.400 FD 1      0100 Rx -  9    01 02 03 04 05 06 07 08 09 0A 0B 0C
      2     17536.400 FB 1      0101 Rx -  9    FD FB FE FF 05 06 07 08 09 0A 0B 0C
      3     17537.400 FE 2      0102 Rx -  8    FE FE FE FE FE FE FE FE
      4     17538.400 BI 2  18FF0103 Tx -  15   %s
      5     17539.400 DT 1      0104 Rx -  2    AA BB
""" % " ".join(["FE"] * 64)


def test_pcan_trc_fd_types_carry_brs_and_esi_as_peak_defines_them(tmp_path):
    """PEAK's TRC format: FD (no flag), FB (BRS), FE (ESI), BI (BRS and ESI). python-can 4.6 reads
    FE as BRS and ESI and BI as ESI alone: canest follows PEAK (the named difference)."""
    p = tmp_path / "fd.trc"
    p.write_text(PCAN_FD)
    got = canest_read(p)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert [(k[3], k[5], k[7], k[8]) for k in got["data"]] == [
        (0x100, True, False, False), (0x101, True, True, False), (0x102, True, False, True),
        (0x18FF0103, True, True, True), (0x104, False, False, False)]
    assert [k[2] for k in got["data"]] == ["can0", "can0", "can1", "can1", "can0"]
    want, _ = python_can_frames(p)
    assert [k[:7] for k in got["data"]] == [k[:7] for k in want]     # all but the flags
    differ = [(k[3], k[7:], w[7:]) for k, w in zip(got["data"], want) if k[7:] != w[7:]]
    assert differ == [(0x102, (False, True), (True, True)), (0x18FF0103, (True, True), (False, True))]


# ---- the last line: complete without its newline, or cut off ----------------------------------
def test_complete_last_line_without_newline_is_a_frame(tmp_path):
    for name in ("test_CanMessage_V1_0_BUS1.trc", "test_CanMessage_V2_0_BUS1.trc",
                 "test_CanMessage_V2_1.trc"):
        assert not (THIRD / name).read_bytes().endswith(b"\n")   # as PCAN wrote them
    p = tmp_path / "x.asc"
    p.write_text(CANOE_SNIPPET.split("End TriggerBlock")[0].rstrip("\n").rsplit("\n", 1)[0])
    got = canest_read(p)
    assert not got["issues"] and got["data"] == python_can_frames(p)[0] and len(got["data"]) == 3


@pytest.mark.parametrize("suffix,cut", [(".asc", "20 21 22 23 24 25 2"), (".asc", "20 21 22 23"),
                                        (".trc", "01 02 03 04 05 06 0"), (".csv", None)])
def test_cut_last_line_is_reported(tmp_path, suffix, cut):
    p = tmp_path / f"cut{suffix}"
    if suffix == ".asc":
        text = CANOE_SNIPPET.split("   1.030000")[0].rstrip("\n")
        text = text[: text.rindex("20 21") + len(cut)]
    elif suffix == ".trc":
        text = PCAN["2.1"].split("      7 ")[0].rstrip("\n")
        text = text[: text.rindex("01 02 03 04 05 06 07 08") + len(cut)]
    else:
        with can.CSVWriter(str(p)) as w:
            for i in range(3):
                w.on_message_received(can.Message(timestamp=1.0 + i, arbitration_id=0x100 + i,
                                                  data=bytes(range(8))))
        text = p.read_text().rstrip("\n")[:-3]
    p.write_text(text)
    got = canest_read(p)
    assert got["issues"] and got["issues"][-1].line == text.count("\n") + 1
    assert len(got["issues"]) == 1 and len(got["data"]) == 2   # the frames before the cut line


# ---- every writer, python-can's and canest's, read back by both ----------------------------------
_FD_FLAGS = {7: (True, False), 17: (False, True), 27: (True, True)}     # frame i: (BRS, ESI)


def _synthetic() -> list[can.Message]:
    msgs, t = [], 1000.0
    for i in range(30):
        ch = i % 3
        t += 0.01
        if i % 10 == 3:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x200 + ch, is_remote_frame=True, dlc=4,
                                    channel=ch))
        elif i % 10 == 5:
            msgs.append(can.Message(timestamp=t, is_error_frame=True, channel=ch))
        elif i % 10 == 7:
            brs, esi = _FD_FLAGS[i]
            msgs.append(can.Message(timestamp=t, arbitration_id=0x18DA00F1 + i, is_extended_id=True,
                                    is_fd=True, bitrate_switch=brs, error_state_indicator=esi,
                                    data=bytes(range(i, i + 64)), channel=ch))
        elif i % 10 == 8:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x321, is_fd=True, data=bytes(12), channel=ch))
        else:
            msgs.append(can.Message(timestamp=t, arbitration_id=0x100 + i, data=bytes([i] * (i % 9)),
                                    channel=ch))
    return msgs


def _is_data(m: can.Message) -> bool:
    return not (m.is_remote_frame or m.is_error_frame)


def _write(path: Path, kind: str, msgs) -> None:
    if kind.startswith("canest"):
        # canest writes a FrameBatch: data frames only (remote and error frames are not in one)
        write_log(path, FrameBatch.from_frames([Frame.from_can_message(m, f"can{m.channel}")
                                                for m in msgs if _is_data(m)]))
        return
    if kind == "trc-1.0":
        w = can.TRCWriter(str(path))
        w.file_version = can.TRCFileVersion.V1_0
    else:
        w = {"asc": can.ASCWriter, "trc-2.1": can.TRCWriter, "csv": can.CSVWriter, "db": can.SqliteWriter,
             "blf": can.BLFWriter, "log": can.CanutilsLogWriter}[kind](str(path))
    with w:
        for m in msgs:
            w.on_message_received(m)


WRITERS = {"asc": ".asc", "trc-1.0": ".trc", "trc-2.1": ".trc", "csv": ".csv", "db": ".db",
           "blf": ".blf", "log": ".log"}
# canest's writer of every suffix of its table of formats, and of the text formats compressed
CANEST_WRITERS = {f"canest{s}": s for s in FORMATS}
CANEST_WRITERS.update({f"canest{s}{c}": s + c for s in TEXT_SUFFIXES for c in (".gz", ".zst")})
# python-can's writers that keep CAN FD frames, and BRS/ESI (its TRC writer drops FD frames)
PYTHON_CAN_FD = {"asc": True, "blf": True, "log": True, "csv": False, "db": False}


@pytest.mark.parametrize("kind", sorted(WRITERS) + sorted(CANEST_WRITERS))
def test_writers_round_trip(kind, tmp_path):
    """Several channels, classic and CAN FD frames with every BRS/ESI combination, remote and error
    frames, through python-can's writers and through canest's writer of every suffix it has (the
    same frames, as many as the format holds), read back by canest and by python-can."""
    suffix = CANEST_WRITERS.get(kind) or WRITERS[kind]
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    path = tmp_path / f"x{suffix}"
    msgs = _synthetic()
    _write(path, kind, msgs)
    base = _suffix(path)
    no_channel = base in (".csv", ".db")
    got = canest_read(path)
    assert not got["issues"], [str(i) for i in got["issues"]]
    if base != ".mcap":                                   # python-can reads no MCAP
        want_data, want_other = python_can_frames(path, fd_by_length=no_channel)
        if base == ".trc":
            # all but BRS/ESI: python-can reads FE as BRS and ESI and BI as ESI alone (the named
            # difference of test_pcan_trc_fd_types_carry_brs_and_esi_as_peak_defines_them)
            assert [k[:7] for k in got["data"]] == [k[:7] for k in want_data] and want_data
        else:
            assert got["data"] == want_data and want_data
        if base == ".log":
            # candump logs go through canest's own reader: remote and error frames are counted
            assert got["remote"] == sum(k[0] == "remote" for k in want_other)
            assert got["errors"] == sum(k[0] == "error" for k in want_other)
        else:
            assert got["other"] == want_other
    # against the frames written, where the format keeps them: channel can{n} for channel n
    # python-can's TRC writer drops FD frames; canest's writes them (TRC 2.1 FD, FB, FE, BI)
    keeps_fd = base != ".trc" or kind.startswith("canest")
    keeps_flags = FORMATS[base].fd_flags if kind.startswith("canest") else PYTHON_CAN_FD.get(kind, False)
    wrote = [m for m in msgs if _is_data(m) and (keeps_fd or not m.is_fd)]
    assert [(k[3], k[6]) for k in got["data"]] == [(m.arbitration_id, bytes(m.data)) for m in wrote]
    assert [k[5] for k in got["data"]] == [m.is_fd for m in wrote]
    assert [k[7:] for k in got["data"]] == [(m.is_fd and keeps_flags and m.bitrate_switch,
                                             m.is_fd and keeps_flags and m.error_state_indicator) for m in wrote]
    if keeps_flags:
        assert {k[7:] for k in got["data"]} >= {(True, False), (False, True), (True, True)}
    if kind.startswith("canest"):
        assert got["remote"] == got["errors"] == 0 and not got["other"]
    if not no_channel and kind != "trc-1.0":
        assert [k[2] for k in got["data"]] == [f"can{m.channel}" for m in wrote]
    else:
        assert {k[2] for k in got["data"]} == {"can0"}


# ---- the channel rule on replay and decode ---------------------------------------------------------
@pytest.fixture(scope="module")
def rav4_head(tmp_path_factory):
    """The first 6000 frames of the real two-bus RAV4 drive, and its lines per channel."""
    d = tmp_path_factory.mktemp("rav4")
    lines = open(RAV4 / "can.log", "rb").readlines()[:6000]
    p = d / "head.log"
    p.write_bytes(b"".join(lines))
    per = {}
    for ln in lines:
        ch = ln.split()[1].decode()
        per[ch] = per.get(ch, 0) + 1
    return p, per


def _convert(src: Path, dst: Path) -> None:
    if dst.suffix == ".db":
        # python-can's SqliteWriter drops frames when its writer thread falls behind (a loaded
        # machine): canest's own SQLite writer gives every frame (the table has no channel column)
        from canest.frame import Frame, FrameBatch
        from canest.io.writers import write_log
        write_log(dst, FrameBatch.from_frames([Frame.from_can_message(m, "can0") for m in can.LogReader(str(src))]))
        return
    with can.Logger(str(dst)) as w:
        for m in can.LogReader(str(src)):
            if isinstance(m.channel, str) and m.channel.startswith("can"):
                m.channel = int(m.channel[3:])          # a numbered format: channel n
            w.on_message_received(m)


def _replay(path: Path, tmp_path: Path, capsys, *extra) -> tuple[int, dict, str]:
    s = tmp_path / f"{path.name}.json"
    rc = main(["replay", str(path), "-c", str(RAV4_CONFIG), "--summary", str(s), "--no-progress", *extra])
    return rc, json.loads(s.read_text()), capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".trc", ".asc", ".blf"])
def test_two_bus_drive_decodes_the_same_in_every_numbered_format(rav4_head, suffix, tmp_path, capsys):
    src, per = rav4_head
    rc0, s0, _ = _replay(src, tmp_path, capsys)
    conv = tmp_path / f"drive{suffix}"
    _convert(src, conv)
    rc, s, err = _replay(conv, tmp_path, capsys)
    assert s0["decoded_frames"] > 1000 and s["decoded_frames"] == s0["decoded_frames"]
    assert s["channels"] == s0["channels"]
    assert {ch: c["frames"] for ch, c in s["channels"].items()} == per
    assert sum(c["decoded"] for c in s["channels"].values()) == s["decoded_frames"]
    assert sum(c["unknown_id"] for c in s["channels"].values()) == s["unknown_id_frames"]


def test_unmatched_channel_is_a_loud_warning_on_replay_and_decode(rav4_head, tmp_path, capsys):
    src, per = rav4_head
    rc, s, err = _replay(src, tmp_path, capsys)
    # rav4.toml binds its DBC to can0; can1 is the radar bus
    assert f"channel can1: {per['can1']} frames match no configured channel" in err
    assert 'channels = ["can0", "can1"]' in err and "WARNING" in err
    assert any("channel can1" in w for w in s["channel_warnings"])
    rc = main(["decode", str(src), "-c", str(RAV4_CONFIG), "-f", "csv"])
    err = capsys.readouterr().err
    assert rc == 0 and f"channel can1: {per['can1']} frames match no configured channel" in err
    rc, s, err = _replay(src, tmp_path, capsys, "--realtime", "--speed", "1000")
    assert f"channel can1: {per['can1']} frames match no configured channel" in err


@pytest.mark.parametrize("suffix", [".csv", ".db"])
def test_format_without_channel_column_warns(rav4_head, suffix, tmp_path, capsys):
    src, per = rav4_head
    conv = tmp_path / f"drive{suffix}"
    _convert(src, conv)
    rc, s, err = _replay(conv, tmp_path, capsys)
    n = len(list(can.LogReader(str(conv))))
    assert n > 1000
    assert f"has no channel column: {n} frames assigned to can0" in err
    assert s["channels"]["can0"]["frames"] == n


def test_zero_decoded_frames_is_not_a_quiet_success(rav4_head, tmp_path, capsys):
    src, _ = rav4_head
    radar = tmp_path / "radar.log"
    radar.write_bytes(b"".join(ln for ln in open(src, "rb") if b" can1 " in ln))
    rc, s, err = _replay(radar, tmp_path, capsys)
    assert rc == 1 and s["decoded_frames"] == 0 and s["frames"] > 0
    assert f"0 of {s['frames']} frames decoded" in err
    rc = main(["decode", str(radar), "-c", str(RAV4_CONFIG)])
    assert rc == 1 and "0 of" in capsys.readouterr().err


# ---- input errors on /log at the time of their frame ----------------------------------------------
@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_log_input_errors_carry_the_time_of_their_frame(rav4_head, suffix, tmp_path, capsys):
    src, _ = rav4_head
    path = tmp_path / f"bad{suffix}"
    if suffix == ".log":
        lines = open(src, "rb").readlines()
        bad = 2000
        t_before = float(lines[bad - 1].split()[0].strip(b"()"))
        lines[bad] = b"(garbled line\n"
        path.write_bytes(b"".join(lines))
    else:
        _convert(src, path)
        lines = path.read_text().splitlines(keepends=True)
        first = next(i for i, ln in enumerate(lines) if " Rx " in ln)
        bad = first + 2000
        prev = [m for m in can.ASCReader(str(path))][1999]
        t_before = prev.timestamp
        lines[bad] = re.sub(r"( d \d )[0-9A-F]{2}", r"\1zz", lines[bad])
        path.write_text("".join(lines))
    out = tmp_path / "o.mcap"
    rc, s, err = _replay(path, tmp_path, capsys, "--out", str(out))
    assert rc == 1 and s["decode_errors"] == 1
    with open(out, "rb") as fh:
        logs = [json.loads(m.data) for _sc, ch, m in make_reader(fh).iter_messages(topics=["/log"])
                if b'"source"' in m.data]
    assert len(logs) == 1
    ts = logs[0]["timestamp"]
    assert ts["sec"] + ts["nsec"] * 1e-9 == pytest.approx(t_before, abs=1e-6)


def test_live_buses_get_the_same_channel_warnings():
    from canest.config import load_config
    from canest.io.channels import live_channel_warnings

    loaded = load_config(RAV4_CONFIG)
    assert live_channel_warnings(["can0"], loaded) == []
    w = live_channel_warnings(["can0", "vcan1"], loaded)
    assert len(w) == 1 and "bus vcan1 matches no configured channel" in w[0]
    assert 'channels = ["can0", "vcan1"]' in w[0]
    w = live_channel_warnings(["vcan0"], loaded)
    assert any("nothing will decode" in x for x in w)
