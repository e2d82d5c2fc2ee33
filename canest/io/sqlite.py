"""SQLite recordings (python-can's ``SqliteWriter`` layout, canest's writer too) read by columns.

The table ``messages (ts, arbitration_id, extended, remote, error, dlc, data)`` is read with one
query, ``fetchmany`` rows at a time, each batch turned into columns at once (the payloads joined
and scattered into the data array), never into one message object per row. The rows mean what
they mean to python-can's ``SqliteReader``; on top of it, as for every format canest reads:

- the layout has no channel column: every frame is ``can0``, counted as unassigned (the replay
  warns); no CAN FD flag either: a frame of more than 8 bytes is CAN FD;
- remote and error rows are counted (and kept as frames with their flags);
- a row that gives no frame canest can use (:func:`canest.io.linechecks.bad_frames`) is an issue
  naming its row (1-based);
- a database whose table has another layout is read by python-can's reader, which says what it
  makes of it, with a note.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..frame import Frame, FrameBatch
from .candump import LineIssue, ParseResult
from .channels import FIRST
from .linechecks import bad_frames
from .sources import open_error

COLUMNS = ("ts", "arbitration_id", "extended", "remote", "error", "dlc", "data")


def iter_sqlite(path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """:class:`ParseResult` chunks of a python-can SQLite recording."""
    import sqlite3

    path = Path(path)
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        cols = [r[1] for r in con.execute("PRAGMA table_info(messages)")]
    except Exception as e:  # not a database, or unreadable
        yield open_error(path, e)
        return
    try:
        if tuple(cols[:7]) != COLUMNS:
            con.close()
            from .logfile import python_can_fallback

            yield from python_can_fallback(path, batch_size, progress,
                                           f"table messages has columns {', '.join(cols) or 'none'}")
            return
        cur = con.execute(f"SELECT {', '.join(COLUMNS)} FROM messages")
        row, last_t = 0, None
        while True:
            try:
                rows = cur.fetchmany(batch_size)
            except sqlite3.DatabaseError as e:
                res = ParseResult(FrameBatch.empty())
                res.issues.append(LineIssue(row + 1, f"database is corrupt after row {row}: {e}",
                                            unit="frame", t=last_t))
                yield res
                return
            if not rows:
                return
            res = _chunk(rows, row, last_t)
            if len(res.batch):
                last_t = float(res.batch.timestamp[-1])
            row += len(rows)
            if progress is not None:
                progress(None)
            yield res
    finally:
        con.close()


def _ints(values: tuple, default: int = 0) -> np.ndarray:
    try:
        return np.fromiter(values, np.int64, len(values))
    except TypeError:                       # NULLs (or text) in the column
        return np.array([default if v is None else int(v) for v in values], np.int64)


def _chunk(rows: list, first: int, last_t: Optional[float]) -> ParseResult:
    ts, aid, ext, remote, error, dlc, data = zip(*rows)
    t = np.array(ts, np.float64)            # NULL: nan (an issue)
    aid = _ints(aid)
    ext, remote, error = (_ints(c) != 0 for c in (ext, remote, error))
    if set(map(type, data)) != {bytes}:      # NULLs, text or memoryviews: as bytes
        data = tuple(b"" if d is None else bytes(d) for d in data)
    payload = data
    n = np.fromiter(map(len, payload), np.int64, len(payload))
    dlc = _ints(dlc, -1)
    dlc = np.where(dlc < 0, n, dlc)
    fd = n > 8                                  # no FD column: the length says it
    other = remote | error
    bad, why = bad_frames(t, aid, ext, fd, dlc, n)
    bad &= ~other
    good = np.flatnonzero(~other & ~bad)
    res = ParseResult(_batch(t, aid, ext, fd, n, payload, good))
    res.unassigned = len(good)
    res.remote_frames, res.error_frames = int(remote.sum()), int((error & ~remote).sum())
    res.other_frames = [Frame(float(t[i]), FIRST, int(aid[i]), bool(ext[i]), False, payload[i],
                              bool(remote[i]), bool(error[i]))
                        for i in np.flatnonzero(other).tolist()]
    prev = last_t
    for i in np.flatnonzero(bad).tolist():
        ti = float(t[i])
        if not math.isfinite(ti):
            earlier = good[good < i]
            ti = float(t[earlier[-1]]) if len(earlier) else prev
        res.issues.append(LineIssue(first + i + 1, f"not a valid frame: {why[i]}", unit="frame", t=ti))
    return res


def _batch(t, aid, ext, fd, n, payload: list, rows: np.ndarray) -> FrameBatch:
    if not len(rows):
        return FrameBatch.empty()
    ln = n[rows]
    w = max(8, int(ln.max()))
    data = np.zeros((len(rows), w), np.uint8)
    keep = payload if len(rows) == len(payload) else [payload[i] for i in rows.tolist()]
    flat = np.frombuffer(b"".join(keep), np.uint8)
    if flat.size:
        r = np.repeat(np.arange(len(rows)), ln)
        c = np.arange(flat.size) - np.repeat(np.cumsum(ln) - ln, ln)
        data[r, c] = flat
    fdr = fd[rows]
    return FrameBatch(t[rows], np.zeros(len(rows), np.int16), [FIRST], aid[rows].astype(np.uint32),
                      ext[rows], fdr, ln.astype(np.uint8), data,
                      bitrate_switch=np.zeros(len(rows), bool) if fdr.any() else None,
                      error_state_indicator=np.zeros(len(rows), bool) if fdr.any() else None)
