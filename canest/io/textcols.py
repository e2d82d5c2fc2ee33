"""Fixed-layout text lines (ASC, TRC) parsed as columns with numpy.

A recording writer prints each frame in one layout; lines of the same length whose blanks fall
in the same columns then hold each field in the same columns too. The lines of one length are
gathered into a 2-D array and each field is checked and converted column-wise:
a time (digits and one point), a decimal or hexadecimal number, a word from a set, data bytes
of two hex digits. A row passes when every field reads as python-can reads it; the others (and
every line outside such runs) are left to :mod:`canest.io.textfast`'s line parser.

A layout is a list of field roles, then the data bytes (the tokens left):

- ``time``: ``\\d+\\.\\d*``; ``chan``: decimal bus number; ``seq``: decimal, ``seq)``: decimal
  and ``)``; ``id``: hex ID (extended when longer than 4 digits), ``idx``: hex ID, extended
  when followed by ``x``; ``dlc1``: one hex digit (ASC's DLC); ``len``: decimal (TRC's ``L``
  DLC or ``l`` length); ``type``: a PCAN frame type; ``dir``: ``Rx``/``Tx``; ``d``, ``-``:
  those words.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

_HEX = np.full(256, 255, np.int64)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.int64)
_TYPES = {b"DT": (0, 0, 0), b"FD": (1, 0, 0), b"FB": (1, 1, 0), b"FE": (1, 0, 1), b"BI": (1, 1, 1)}
MIN_RUN = 16                   # fewer lines of a length: the line parser takes them


class Fields(NamedTuple):
    ok: np.ndarray                 # bool (rows)
    t: np.ndarray                  # float64 as printed (the caller scales it)
    chan: Optional[np.ndarray]     # int64 bus number as printed, None without the field
    aid: np.ndarray
    ext: np.ndarray
    fd: np.ndarray
    brs: np.ndarray
    esi: np.ndarray
    n: np.ndarray                  # data bytes
    data: np.ndarray               # (rows, w) uint8


def _digits(tok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = tok.astype(np.int64) - 48
    ok = ((d >= 0) & (d <= 9)).all(1)
    v = np.zeros(len(tok), np.int64)
    for j in range(tok.shape[1]):
        v = v * 10 + d[:, j]
    return ok, v


def _hexval(tok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = _HEX[tok]
    ok = (d < 16).all(1)
    v = np.zeros(len(tok), np.int64)
    for j in range(tok.shape[1]):
        v = v * 16 + np.where(d[:, j] < 16, d[:, j], 0)
    return ok, v


def _time(tok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dot = tok == 46
    dig = (tok >= 48) & (tok <= 57)
    ok = (dig | dot).all(1) & (dot.sum(1) == 1) & dig[:, 0] & ~dot[:, 0]
    t = np.zeros(len(tok))
    if ok.any():
        w = tok.shape[1]
        t[ok] = np.ascontiguousarray(tok[ok]).view(f"S{w}").ravel().astype(np.float64)
    return ok, t


def parse_run(m: np.ndarray, layout: tuple, length_is: str) -> Optional[Fields]:
    """Rows of ``m`` ((rows, line length) uint8, the lines of one length and blank columns) read
    by ``layout``; ``length_is``: ``asc`` (DLC, its first min(8, length) bytes), ``dlc`` (TRC's
    ``L``), ``len`` (TRC's ``l``). None when the columns do not fit the layout at all."""
    blank = (m[0] == 32) | (m[0] == 9) | (m[0] == 13)
    edge = np.diff(np.concatenate(([0], (~blank).astype(np.int8), [0])))
    spans = list(zip(np.flatnonzero(edge == 1).tolist(), np.flatnonzero(edge == -1).tolist()))
    nd = len(spans) - len(layout)
    if nd < 0 or nd > 64:
        return None
    rows = len(m)
    ok = np.ones(rows, bool)
    z = np.zeros(rows, bool)
    t = aid = chan = length = None
    ext, fd, brs, esi = z, z, z, z
    for role, (a, b) in zip(layout, spans):
        tok = m[:, a:b]
        w = b - a
        if role == "time":
            good, t = _time(tok)
        elif role in ("chan", "seq", "len"):
            good, v = _digits(tok)
            chan = v if role == "chan" else chan
            length = v if role == "len" else length
        elif role == "seq)":
            good = _digits(tok[:, :-1])[0] & (tok[:, -1] == 41) if w > 1 else z
        elif role == "id":
            good, aid = _hexval(tok)
            good &= w <= 8
            ext = np.full(rows, w > 4)
        elif role == "idx":
            x = tok[:, -1] == 120
            good, aid = _hexval(tok[:, :-1]) if w > 1 else (z, np.zeros(rows, np.int64))
            plain_ok, plain = _hexval(tok)
            good = np.where(x, good, plain_ok) & (w - x <= 8)
            aid, ext = np.where(x, aid, plain), x
        elif role == "dlc1":
            d = _HEX[tok[:, 0]] if w == 1 else np.full(rows, 255)
            good = d < 16
            length = np.minimum(8, _DLC2LEN[np.minimum(d, 15)])
        elif role == "type":
            code = tok[:, 0].astype(np.int64) * 256 + tok[:, 1] if w == 2 else np.zeros(rows, np.int64)
            good = z.copy()
            for word, (f, bb, e) in _TYPES.items():
                hit = code == word[0] * 256 + word[1]
                good |= hit
                fd, brs, esi = fd | (hit & bool(f)), brs | (hit & bool(bb)), esi | (hit & bool(e))
        elif role == "dir":
            good = (tok[:, 1] == 120) & ((tok[:, 0] == 82) | (tok[:, 0] == 84)) if w == 2 else z
        else:                                                    # a literal word: "d", "-"
            good = (tok == np.frombuffer(role.encode(), np.uint8)).all(1) if w == len(role) else z
        ok &= good
    data = np.zeros((rows, max(8, nd)), np.uint8)
    for j, (a, b) in enumerate(spans[len(layout):]):
        if b - a != 2:
            return None
        hi, lo = _HEX[m[:, a]], _HEX[m[:, a + 1]]
        ok &= (hi < 16) & (lo < 16)
        data[:, j] = (hi * 16 + lo) & 0xFF
    if length_is == "asc":
        n = length
        ok &= n == nd
    elif length_is == "dlc":
        n = np.where(fd, _DLC2LEN[np.clip(length, 0, 15)], length)
        ok &= np.where(fd, length <= 15, length <= 8) & (n == nd)
    else:
        n = length
        ok &= np.where(fd, np.isin(length, _DLC2LEN), length <= 8) & (n == nd)
    ok &= aid <= np.where(ext, 0x1FFFFFFF, 0x7FF)
    return Fields(ok, t, chan, aid, ext, fd, brs & fd, esi & fd, n, data)


def groups(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """(line indices, (lines, length) bytes) of the lines of each length that at least MIN_RUN
    lines of the buffer have (``starts``/``ends``: each line's first byte and its newline)."""
    length = ends - starts
    counts = np.bincount(length)
    for n in np.flatnonzero(counts >= MIN_RUN).tolist():
        if n == 0:
            continue
        idx = np.flatnonzero(length == n)
        yield idx, arr[starts[idx, None] + np.arange(n)[None, :]]


def same_blanks(m: np.ndarray) -> np.ndarray:
    """Rows whose blank columns are the first row's."""
    blank = (m == 32) | (m == 9) | (m == 13)
    return ~(blank != blank[0]).any(1)
