"""The rows of python-can's SQLite table ``messages`` as numpy columns, a rowid range at a time.

One aggregate query per range hands each column over as one string of comma-separated integers
(``group_concat``) and the payloads as one blob, which numpy parses; sqlite3 builds no tuple per
row. Every value goes over as an integer SQLite computes exactly:

- the time as its integer part and its fraction times 2**62 (both exact for any time of at
  least 2**-10 s in magnitude and below 2**63: the sum of the two is the stored double);
- ID and flags as ``ID * 8 + extended * 4 + remote * 2 + error`` (each flag ``!= 0``);
- DLC and payload length as ``DLC * 65536 + length`` (a payload of 64 KiB or more shows as
  lengths that do not add up to the blob).

A range whose values are not all plain — a NULL, text or a blob among the numbers, a payload
that is not a blob, a time outside that span — is read as rows instead (:func:`read_rows`,
the values as python-can hands them over), so the columns always mean what the rows mean.
"""
from __future__ import annotations

import warnings
from typing import Iterator, NamedTuple, Optional

import numpy as np


class Columns(NamedTuple):
    t: np.ndarray          # float64
    aid: np.ndarray        # int64
    ext: np.ndarray        # bool
    remote: np.ndarray
    error: np.ndarray
    dlc: np.ndarray        # int64, -1 where the row has none
    n: np.ndarray          # int64 payload lengths
    flat: np.ndarray       # uint8: the payloads one after the other
    bad: dict = {}         # row -> why it gives no frame (a value that is not a number or a blob)


_ROWS = "SELECT ts, arbitration_id, extended, remote, error, dlc, data FROM messages"
_FRAC = "(ts - CAST(ts AS INTEGER)) * 4611686018427387904.0"
_AGG = ("SELECT count(*), group_concat(CAST(ts AS INTEGER)), group_concat(CAST(" + _FRAC +
        " AS INTEGER)), group_concat(CAST(arbitration_id AS INTEGER) * 8 + (CAST(extended AS INTEGER)"
        " != 0) * 4 + (CAST(remote AS INTEGER) != 0) * 2 + (CAST(error AS INTEGER) != 0)), "
        "group_concat(CAST(dlc AS INTEGER) * 65536 + length(data)), group_concat(data, ''), "
        # numbers sort before text and blobs: the largest value is a number when all are
        "typeof(max(max(ts, arbitration_id, extended, remote, error, dlc))), typeof(min(data)) "
        "FROM messages WHERE rowid BETWEEN ? AND ?")
_LAST = (1 << 63) - 1           # the largest rowid there can be
_I64 = np.iinfo(np.int64)


def iter_columns(con, batch_size: int) -> Iterator[Columns]:
    """Every row of ``messages`` in rowid order, ``batch_size`` rows at a time (a table without
    rowids, a view, row by row in its own order). sqlite3's errors pass through."""
    import sqlite3

    try:
        lo = con.execute("SELECT min(rowid) FROM messages").fetchone()[0]
    except sqlite3.OperationalError:          # no rowid: a view or a WITHOUT ROWID table
        cur = con.execute(_ROWS)
        while True:
            rows = cur.fetchmany(batch_size)
            if not rows:
                return
            yield _from_rows(rows)
    nxt = "SELECT rowid FROM messages WHERE rowid >= ? ORDER BY rowid LIMIT 1 OFFSET ?"
    while lo is not None:
        hi = con.execute(nxt, (lo, batch_size)).fetchone()
        hi = hi[0] if hi else None
        last = _LAST if hi is None else hi - 1
        c = read_columns(con, lo, last)
        if c is None:
            c = _from_rows(con.execute(_ROWS + " WHERE rowid BETWEEN ? AND ?", (lo, last)).fetchall())
        if len(c.t):
            yield c
        lo = hi


def read_columns(con, lo: int, last: int) -> Optional[Columns]:
    """The rows ``lo <= rowid <= last`` by one aggregate query; None when they are not all plain."""
    con.text_factory = bytes
    try:
        cnt, ip, fr, idf, dl, blob, num_type, data_type = con.execute(_AGG, (lo, last)).fetchone()
    finally:
        con.text_factory = str
    if not cnt:
        return _from_rows([])
    if num_type not in (b"integer", b"real") or data_type != b"blob" or None in (ip, fr, idf, dl):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # a value numpy cannot read to its end
        try:
            ip, fr, idf, dl = (np.fromstring(s, np.int64, sep=",") for s in (ip, fr, idf, dl))
        except (DeprecationWarning, ValueError):
            return None
    if any(len(c) != cnt for c in (ip, fr, idf, dl)):
        return None                             # a NULL somewhere: group_concat skipped it
    n = dl & 0xFFFF
    flat = np.frombuffer(blob or b"", np.uint8)
    if int(n.sum()) != len(flat):
        return None
    inexact = (ip == _I64.max) | (ip == _I64.min) | ((ip == 0) & (fr != 0) & (np.abs(fr) < 1 << 52))
    if inexact.any():
        return None
    t = ip.astype(np.float64) + fr.astype(np.float64) * 2.0 ** -62
    return Columns(t, idf >> 3, (idf & 4) != 0, (idf & 2) != 0, (idf & 1) != 0, dl >> 16, n, flat, {})


def _numbers(values: tuple, dtype, default, name: str, bad: dict) -> np.ndarray:
    """A column as numbers (NULL: ``default``); a value that is not one is ``default`` and its
    row goes into ``bad``."""
    try:
        return np.fromiter(values, dtype, len(values))
    except (TypeError, ValueError, OverflowError):   # NULLs, text or blobs in the column
        conv = float if dtype == np.float64 else int
        out = []
        for i, v in enumerate(values):
            try:
                out.append(default if v is None else conv(v))
            except (TypeError, ValueError, OverflowError):
                bad.setdefault(i, f"{name} {v!r:.40} is not a number")
                out.append(default)
        return np.array(out, dtype)


def _payloads(data: tuple, bad: dict) -> tuple:
    if set(map(type, data)) == {bytes}:
        return data
    out = []
    for i, d in enumerate(data):                # NULL: no payload; memoryviews as bytes
        if d is not None and not isinstance(d, (bytes, memoryview)):
            bad.setdefault(i, f"data {d!r:.40} is not a blob")
            d = None
        out.append(b"" if d is None else bytes(d))
    return tuple(out)


def _from_rows(rows: list) -> Columns:
    """Rows as python-can's reader hands them over, as columns (NULL: no time, no flag, no DLC,
    no payload; a row with a value that is not a number or a blob in :attr:`Columns.bad`)."""
    ts, aid, ext, remote, error, dlc, data = zip(*rows) if rows else ((),) * 7
    bad: dict = {}
    t = _numbers(ts, np.float64, np.nan, "ts", bad)
    aid, ext, remote, error = (_numbers(c, np.int64, 0, k, bad) for c, k in
                               ((aid, "arbitration_id"), (ext, "extended"), (remote, "remote"),
                                (error, "error")))
    dlc = _numbers(dlc, np.int64, -1, "dlc", bad)
    data = _payloads(data, bad)
    n = np.fromiter(map(len, data), np.int64, len(data))
    return Columns(t, aid, ext != 0, remote != 0, error != 0, dlc, n,
                   np.frombuffer(b"".join(data), np.uint8), bad)
