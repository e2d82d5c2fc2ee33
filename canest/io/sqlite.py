"""SQLite recordings (python-can's ``SqliteWriter`` layout, canest's writer too) read by columns.

The table ``messages (ts, arbitration_id, extended, remote, error, dlc, data)`` is read in
chunks of ``batch_size`` rows in rowid order (the order of python-can's ``SELECT *``), each chunk
by one aggregate query (:mod:`canest.io.sqlite_columns`) that returns its columns as a few long
strings and one blob of the payloads, which numpy reads: no Python object per row. A chunk that
holds anything but plain values (a NULL, text or a blob where a number belongs, a time SQLite
cannot hand over exactly) is read row by row instead, with the same result as the rows mean
to python-can's ``SqliteReader``. On top of it, as for every format canest reads:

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
from .sqlite_columns import Columns, iter_columns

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
        row, last_t = 0, None
        parts = iter_columns(con, batch_size)
        while True:
            try:
                c = next(parts, None)
            except sqlite3.DatabaseError as e:
                res = ParseResult(FrameBatch.empty())
                res.issues.append(LineIssue(row + 1, f"database is corrupt after row {row}: {e}",
                                            unit="frame", t=last_t))
                yield res
                return
            if c is None:
                return
            res = _chunk(c, row, last_t)
            if len(res.batch):
                last_t = float(res.batch.timestamp[-1])
            row += len(c.t)
            if progress is not None:
                progress(None)
            yield res
    finally:
        con.close()


def _chunk(c: Columns, first: int, last_t: Optional[float]) -> ParseResult:
    t, aid, n = c.t, c.aid, c.n
    dlc = np.where(c.dlc < 0, n, c.dlc)
    fd = n > 8                                  # no FD column: the length says it
    other = c.remote | c.error
    bad, why = bad_frames(t, aid, c.ext, fd, dlc, n)
    if c.bad:                                   # values that are not numbers or blobs
        rows = np.fromiter(c.bad, np.int64, len(c.bad))
        bad[rows] = True
        other[rows] = False
        why.update(c.bad)
    bad &= ~other
    good = np.flatnonzero(~other & ~bad)
    res = ParseResult(_batch(c, fd, good))
    res.unassigned = len(good)
    res.remote_frames, res.error_frames = int(c.remote.sum()), int((c.error & ~c.remote).sum())
    start = np.cumsum(n) - n
    res.other_frames = [Frame(float(t[i]), FIRST, int(aid[i]), bool(c.ext[i]), False,
                              c.flat[start[i]:start[i] + n[i]].tobytes(), bool(c.remote[i]),
                              bool(c.error[i]))
                        for i in np.flatnonzero(other).tolist()]
    prev = last_t
    for i in np.flatnonzero(bad).tolist():
        ti = float(t[i])
        if not math.isfinite(ti):
            earlier = good[good < i]
            ti = float(t[earlier[-1]]) if len(earlier) else prev
        res.issues.append(LineIssue(first + i + 1, f"not a valid frame: {why[i]}", unit="frame", t=ti))
    return res


def _batch(c: Columns, fd: np.ndarray, rows: np.ndarray) -> FrameBatch:
    if not len(rows):
        return FrameBatch.empty()
    n = c.n
    ln = n[rows]
    w = max(8, int(ln.max()))
    if len(rows) == len(n) and w == 8 and (ln == 8).all():
        data = c.flat.reshape(-1, 8).copy()          # the usual chunk: every payload 8 bytes
    else:
        start = (np.cumsum(n) - n)[rows]
        col = np.arange(w)
        idx = np.minimum(start[:, None] + col, max(len(c.flat) - 1, 0))
        data = np.where(col < ln[:, None], c.flat[idx] if len(c.flat) else 0, 0).astype(np.uint8)
    fdr = fd[rows]
    return FrameBatch(c.t[rows], np.zeros(len(rows), np.int16), [FIRST], c.aid[rows].astype(np.uint32),
                      c.ext[rows], fdr, ln.astype(np.uint8), data,
                      bitrate_switch=np.zeros(len(rows), bool) if fdr.any() else None,
                      error_state_indicator=np.zeros(len(rows), bool) if fdr.any() else None)
