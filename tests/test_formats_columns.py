"""SQLite and CSV recordings read as columns (one aggregate query per rowid range; numpy over a
block of CSV lines): frame by frame the same as python-can's readers of files its writers wrote
-- exact times, IDs, extended/remote/error flags, CAN FD by length, empty payloads -- and the
rows or lines the column path does not take read the old way, with the same result."""
from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import can
import numpy as np
import pytest

from canest.io.sources import iter_recording


def _messages(n: int, t0: float = 1_700_000_000.0) -> list[can.Message]:
    """Classic and extended frames of every length 0..8, CAN FD lengths, remote and error frames,
    times with microseconds (as a logger gives them)."""
    out = []
    for i in range(n):
        t = t0 + i * 0.000731 + (i % 7) * 1e-6
        if i % 97 == 5:
            out.append(can.Message(timestamp=t, arbitration_id=0x321, is_remote_frame=True, dlc=3))
        elif i % 89 == 7:
            out.append(can.Message(timestamp=t, is_error_frame=True, arbitration_id=0x20000080, dlc=8,
                                   data=bytes(8)))
        elif i % 50 == 9:
            n_fd = (12, 16, 20, 24, 32, 48, 64)[i % 7]
            out.append(can.Message(timestamp=t, arbitration_id=0x18DAF100 + i % 16, is_extended_id=True,
                                   is_fd=True, data=bytes((i + k) % 256 for k in range(n_fd))))
        else:
            ext = i % 11 == 0
            aid = (0x1ABCDE00 + i) if ext else (i * 37) % 0x800
            out.append(can.Message(timestamp=t, arbitration_id=aid, is_extended_id=ext,
                                   data=bytes((i * 13 + k) % 256 for k in range(i % 9))))
    return out


def _exact(path: Path) -> tuple[list, list, list]:
    """(data frames, other frames, issues) read by canest, with exact times."""
    data, other, issues = [], [], []
    for r in iter_recording(path):
        data += [(f.timestamp, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data)
                 for f in r.batch.frames()]
        other += [(f.timestamp, f.arbitration_id, f.is_remote, f.is_error) for f in r.other_frames]
        issues += r.issues
    return data, other, issues


def _python_can(path: Path) -> tuple[list, list]:
    data, other = [], []
    for m in can.LogReader(str(path)):
        if m.is_remote_frame or m.is_error_frame:
            other.append((m.timestamp, m.arbitration_id, m.is_remote_frame, m.is_error_frame))
        else:
            # no FD flag in the layout: more than 8 bytes is CAN FD
            data.append((m.timestamp, "can0", m.arbitration_id, m.is_extended_id, len(m.data) > 8,
                         bytes(m.data)))
    return data, other


# ---- SQLite ----------------------------------------------------------------------------------------
def _python_can_db(path: Path, msgs: list[can.Message]) -> None:
    """python-can's SqliteWriter, waited on until every message is in the file (its thread writes
    500 at a time)."""
    w = can.SqliteWriter(str(path))
    for m in msgs:
        w.on_message_received(m)
    deadline = time.monotonic() + 60
    while w.num_frames < len(msgs) and time.monotonic() < deadline:
        time.sleep(0.05)
    w.stop()
    assert sqlite3.connect(path).execute("SELECT count(*) FROM messages").fetchone()[0] == len(msgs)


@pytest.fixture
def row_reads(monkeypatch):
    """The rowid ranges read as rows (not as columns): a list filled as the reader goes."""
    import canest.io.sqlite_columns as sc

    ranges = []
    real = sc.read_columns

    def spy(con, lo, last):
        c = real(con, lo, last)
        if c is None:
            ranges.append((lo, last))
        return c
    monkeypatch.setattr(sc, "read_columns", spy)
    return ranges


def test_sqlite_columns_are_python_can_s_rows_exactly(tmp_path, row_reads, monkeypatch):
    import canest.io.sqlite as cs

    monkeypatch.setattr(cs.iter_sqlite, "__defaults__", (1000, None))     # several chunks
    msgs = _messages(5000)
    p = tmp_path / "x.db"
    _python_can_db(p, msgs)
    want_data, want_other = _python_can(p)
    data, other, issues = _exact(p)
    assert not issues and not row_reads                       # every chunk read as columns
    assert data == want_data and other == want_other
    assert sum(d[4] for d in data) > 50 and sum(d[3] for d in data) > 300
    assert sum(not d[5] for d in data) > 400                   # empty payloads
    assert len(data) + len(other) == 5000


@pytest.mark.parametrize("t0", [0.0, 1e-4, 3.5e-7, 12.0, 1e12, 2.0 ** 62, -5.25])
def test_sqlite_times_of_every_magnitude_are_exact(tmp_path, t0):
    """Times near zero (the fraction below 2**-10 s goes by rows), huge, negative: the doubles
    stored, bit for bit."""
    rng = np.random.default_rng(1)
    ts = t0 + np.cumsum(rng.uniform(0, 1e-3, 300)) * (abs(t0) if abs(t0) > 1 else 1)
    p = tmp_path / "t.db"
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
                "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)")
    con.executemany("INSERT INTO messages VALUES (?, 256, 0, 0, 0, 1, x'01')", [(float(t),) for t in ts])
    con.commit()
    con.close()
    data, _, issues = _exact(p)
    assert not issues
    assert np.array_equal(np.array([d[0] for d in data]), ts)


def test_sqlite_chunks_with_nulls_or_gaps_are_read_as_rows_with_the_same_frames(tmp_path, row_reads,
                                                                              monkeypatch):
    import canest.io.sqlite as cs

    monkeypatch.setattr(cs.iter_sqlite, "__defaults__", (500, None))
    msgs = [m for m in _messages(3000) if not (m.is_remote_frame or m.is_error_frame)]
    p = tmp_path / "gaps.db"
    _python_can_db(p, msgs)
    con = sqlite3.connect(p)
    con.execute("DELETE FROM messages WHERE rowid BETWEEN 700 AND 1900")        # a gap of rowids
    con.execute("UPDATE messages SET data = NULL, dlc = 0 WHERE rowid = 2100")   # no payload
    con.execute("UPDATE messages SET dlc = NULL WHERE rowid = 2600")              # no DLC: its length
    con.commit()
    con.close()
    want_data, _ = _python_can(p)
    data, _, issues = _exact(p)
    assert not issues
    want = [(t, ch, a, e, fd, d if i != 2100 - 1201 - 1 else b"") for i, (t, ch, a, e, fd, d)
            in enumerate(want_data)]
    assert data == want and len(data) == len(msgs) - 1201
    # the two chunks holding a NULL went by rows; the others (after the gap too) by columns
    assert len(row_reads) == 2


def test_sqlite_text_where_a_number_belongs_is_an_issue_not_a_column(tmp_path, row_reads):
    from canest.io.sqlite_columns import read_columns

    p = tmp_path / "text.db"
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
                "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)")
    con.executemany("INSERT INTO messages VALUES (?, ?, 0, 0, 0, 1, x'01')",
                    [(1.0, 256), (2.0, "0x100"), (3.0, 258)])
    con.executemany("INSERT INTO messages VALUES (4.0, 259, 0, 0, 0, 1, ?)", [("text",)])
    con.commit()
    assert read_columns(con, 1, 3) is None and read_columns(con, 4, 4) is None
    assert read_columns(con, 3, 3) is not None
    con.close()
    # read as rows: each such row an issue naming it (python-can's reader raises on them)
    data, _, issues = _exact(p)
    assert [d[2] for d in data] == [256, 258]
    assert [(i.line, i.unit) for i in issues] == [(2, "frame"), (4, "frame")]
    assert "arbitration_id '0x100' is not a number" in issues[0].message
    assert "data 'text' is not a blob" in issues[1].message


# ---- CSV -------------------------------------------------------------------------------------------
@pytest.fixture
def column_lines(monkeypatch):
    """How many lines the CSV column parser took: a list of counts, one per block."""
    import canest.io.csvcols as cc

    taken = []
    real = cc.parse

    def spy(arr, starts, ends, first_line):
        got = real(arr, starts, ends, first_line)
        taken.append(0 if got is None else len(got[0]))
        return got
    monkeypatch.setattr(cc, "parse", spy)
    return taken


def _python_can_csv(path: Path, msgs: list[can.Message]) -> None:
    with can.CSVWriter(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)


def test_csv_columns_are_python_can_s_lines_exactly(tmp_path, column_lines, monkeypatch):
    import canest.io.textfast as tf

    monkeypatch.setattr(tf, "CHUNK", 30_000)                   # lines across many blocks
    msgs = _messages(6000)
    # times of every length python-can writes: relative, epoch, more than 15 digits, tiny, zero
    for i, t in ((0, 0.0), (1, 3.25), (2, 123456.000001), (3, 1699999999.1234567), (4, 1.5e-05),
                 (5, 46408.58493), (6, 0.1 + 0.2)):
        msgs[i].timestamp = t
    p = tmp_path / "x.csv"
    _python_can_csv(p, msgs)
    want_data, want_other = _python_can(p)
    data, other, issues = _exact(p)
    assert not issues
    assert data == want_data and other == want_other
    assert len(column_lines) > 5
    assert sum(column_lines) == len(data) - 1                  # all but the 1.5e-05 line
    assert sum(d[4] for d in data) > 50 and sum(not d[5] for d in data) > 400


@pytest.mark.parametrize("line, why", [
    (b"1000.5,0x123,2,0,0,2,ESM=", "flags must be 0 or 1"),              # python-can reads 0
    (b"1000.5,0x123,0,0,0,3,ESM=", "DLC 3 but 2 data bytes"),
    (b"1000.5,0x123,0,0,0,2,E=M=", "Incorrect padding"),                  # python-can raises
    (b"1000.5,0x123,0,0,0,2,ES*M=", None),                                # non-base64 char skipped
    (b"1000.5,0x123,0,0,0,2,ESM", "Incorrect padding"),
    (b"1000.5,0x123,0,0,0,1,RQ==", None),                                 # padding: 1 byte
    (b"1000.5,0X123,0,0,0,2,ESM=", None),                                 # 0X: python-can's int()
    (b"1000.5 ,0x123,0,0,0,2,ESM=", None),                                # python-can's float()
])
def test_csv_lines_the_columns_leave_read_as_python_can_reads_them(tmp_path, column_lines, line, why):
    """A line of another form among plain lines: not taken as columns; read by the line parser or
    python-can's reader (its lenient base64, int() and float()), or an issue naming the line."""
    msgs = [m for m in _messages(300) if not (m.is_remote_frame or m.is_error_frame)]
    p = tmp_path / "x.csv"
    _python_can_csv(p, msgs)
    lines = p.read_bytes().splitlines(keepends=True)
    lines.insert(150, line + b"\n")
    p.write_bytes(b"".join(lines))
    data, _, issues = _exact(p)
    assert sum(column_lines) == len(msgs) + (line.endswith(b"RQ=="))
    if why is None:
        ref = tmp_path / "ref.csv"
        ref.write_bytes(b"".join(lines))
        assert not issues and data == _python_can(ref)[0] and len(data) == len(msgs) + 1
    else:
        assert [(i.line, i.unit) for i in issues] == [(151, "line")] and why in issues[0].message
        assert len(data) == len(msgs)


def test_csv_of_empty_payloads_only(tmp_path, column_lines):
    msgs = [can.Message(timestamp=10.0 + i / 8, arbitration_id=0x100 + i, data=b"") for i in range(40)]
    p = tmp_path / "empty.csv"
    _python_can_csv(p, msgs)
    data, _, issues = _exact(p)
    assert not issues and data == _python_can(p)[0] and sum(column_lines) == 40


def test_csv_with_crlf_lines_and_a_cut_last_line(tmp_path, column_lines):
    msgs = [m for m in _messages(400) if not (m.is_remote_frame or m.is_error_frame)]
    p = tmp_path / "x.csv"
    _python_can_csv(p, msgs)
    body = p.read_bytes().replace(b"\n", b"\r\n")
    p.write_bytes(body + b"1000.9,0x12")                         # cut inside the last line
    ref = tmp_path / "ref.csv"
    ref.write_bytes(body)
    data, _, issues = _exact(p)
    assert data == _python_can(ref)[0] and sum(column_lines) == len(msgs)
    assert len(issues) == 1 and issues[0].line == len(msgs) + 2


# ---- MF4 -------------------------------------------------------------------------------------------
def test_mf4_is_read_without_asammdf_s_bus_logging_processing(tmp_path, monkeypatch):
    """asammdf's own pass over the bus-logging groups at open (IDs, DBC attachments) is not paid:
    the frames are python-can's all the same."""
    pytest.importorskip("asammdf")
    from asammdf.blocks import mdf_v4

    p = tmp_path / "x.mf4"
    with can.MF4Writer(str(p)) as w:
        for m in _messages(2000):
            w.on_message_received(m)
    want = [(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data))
            for m in can.MF4Reader(str(p)) if not (m.is_remote_frame or m.is_error_frame)]

    def processed(self):
        raise AssertionError("bus logging processed")
    monkeypatch.setattr(mdf_v4.MDF4, "_process_bus_logging", processed)
    got, issues = [], []
    for r in iter_recording(p):
        got += [(f.timestamp, f.arbitration_id, f.is_extended, f.data) for f in r.batch.frames()]
        issues += r.issues
    assert not issues and got == want and len(got) > 1900
