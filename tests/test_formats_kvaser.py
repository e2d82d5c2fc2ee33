"""Kvaser's files in the conformance corpus (tests/data/thirdparty/kvaser, see its README): one
Kvaser Memorator log as Kvaser's tools converted it, to ASC, BLF, MF4 and Kvaser's own CSV. Each of
the ASC, BLF and MF4 is compared with python-can's reader frame by frame in
test_formats_conformance.py; here the three are compared with each other (the same frames, and the
channel numbering that differs between them), and the CSV, which is not python-can's layout, is
checked to be reported rather than misread."""
from __future__ import annotations

import can
import pytest

from test_formats_conformance import KVASER, canest_read


def _by_channel(keys: list) -> dict[str, list]:
    """channel: [(time since the file's first frame, ID, data)] in file order."""
    out: dict[str, list] = {}
    for k in keys:
        out.setdefault(k[2], []).append((k[1] - keys[0][1], k[3], k[6]))
    return out


def test_kvaser_asc_blf_and_mf4_of_one_log_hold_the_same_frames():
    """logfile003 as ASC, BLF and MF4: the same 60 frames, 30 on each of two buses. Kvaser numbers
    the buses 1 and 2 in every one of these files; python-can's ASC and BLF readers count from 0 and
    its MF4 reader returns the MF4's BusChannel as stored, so the same bus is can0 and can1 in the
    ASC and BLF, can1 and can2 in the MF4 (canest follows python-can: the named difference between
    formats; ``[[dbc.files]] channels`` binds them). The ASC's "Log Trigger Event" lines are counted
    as log events."""
    pytest.importorskip("asammdf")
    got = {s: canest_read(KVASER / f"logfile003{s}") for s in (".asc", ".blf", ".mf4")}
    for g in got.values():
        assert not g["issues"] and not g["other"] and len(g["data"]) == 60
    assert got[".asc"]["skipped"] == {"trigger_block": 2, "log_event": 2}
    asc, blf, mf4 = (_by_channel(got[s]["data"]) for s in (".asc", ".blf", ".mf4"))
    assert set(asc) == set(blf) == {"can0", "can1"} and set(mf4) == {"can1", "can2"}
    for ch, mf4_ch in (("can0", "can1"), ("can1", "can2")):
        assert len(asc[ch]) == 30
        for other in (blf[ch], mf4[mf4_ch]):
            assert [f[1:] for f in other] == [f[1:] for f in asc[ch]]
            # the ASC's nanoseconds against times since 1970 in a double (a quarter microsecond)
            assert max(abs(a[0] - b[0]) for a, b in zip(asc[ch], other)) < 2e-6


def test_kvaser_csv_is_reported_not_misread():
    """Kvaser's CSV of the same log (time, channel from 1, decimal ID, flags, DLC, eight data
    columns, a frame counter; no header line) is not python-can's CSV layout. python-can's reader
    takes its first line for the header and raises at the second; canest reports every line after
    the first by its number and reads no frame from it (the named difference)."""
    path = KVASER / "logfile003.csv"
    with pytest.raises(ValueError):
        list(can.LogReader(str(path)))
    got = canest_read(path)
    assert not got["data"] and not got["other"]
    assert [i.line for i in got["issues"]] == list(range(2, 61))
    # the file is the ASC's log: the same buses, IDs and data, frame by frame
    rows = [line.split(",") for line in path.read_text().splitlines()]
    asc = canest_read(KVASER / "logfile003.asc")["data"]
    assert [(f"can{int(r[1]) - 1}", int(r[2]), bytes(int(x) for x in r[5:5 + int(r[4])]))
            for r in rows] == [(k[2], k[3], k[6]) for k in asc]


def test_kvaser_asc_with_windows_line_ends_reads_the_same(tmp_path):
    """Kvaser's converter runs on Windows too, and its repository keeps this ASC with CRLF line
    ends: canest reads the same frames and counts the same lines either way."""
    src = KVASER / "logfile003.asc"
    crlf = tmp_path / "logfile003.asc"
    crlf.write_bytes(src.read_bytes().replace(b"\n", b"\r\n"))
    lf, got = canest_read(src), canest_read(crlf)
    assert not got["issues"] and got["data"] == lf["data"] and got["skipped"] == lf["skipped"]
    assert len(got["data"]) == 60
