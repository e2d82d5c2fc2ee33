"""python-can's CSV lines read as columns with numpy, a block of lines at a time.

A line ``<time>,0x<id>,<extended>,0,0,<DLC>,<base64 data>`` is found by its six commas; each
field is checked and converted column-wise for every such line of the block at once: the time
(digits, at most one point) read as python-can's ``float`` reads it, the hexadecimal ID, the
flags, the DLC, and the data decoded from base64 for the whole block together (the base64
alphabet through a lookup table, four characters to three bytes). A line is taken here only
when every field is of that form and its data is whole groups of four characters with the
padding at the end: the others (a line of another layout, a flag other than 0 or 1, base64
python-can reads leniently, a DLC that disagrees with the data) are left to
:mod:`canest.io.textfast`'s line parser and, through it, python-can's reader.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..frame import FrameBatch
from .candump import HEX_VALUE
from .channels import FIRST

_B64 = np.full(256, 255, np.uint8)
for _i, _c in enumerate(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"):
    _B64[_c] = _i
_PAD = 64
_B64[ord("=")] = _PAD
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.int64)
_FD_CODES = (9, 10, 11, 12, 13, 14, 15, 16, 20, 24, 32, 48, 64)
TIME_WIDTH = 32                 # a longer time field: the line parser
DATA_WIDTH = 88                 # base64 of 64 bytes


def lengths_ok(ntok: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(CAN FD, DLC agrees) of CSV frames with ``ntok`` data bytes (-1: undecodable) and DLC
    field ``v``: more than 8 bytes is CAN FD (no FD column), whose DLC is its length or the
    length's code; a classic frame's DLC is its length, or 9..15 (or an FD length) with 8 bytes."""
    n = np.maximum(ntok, 0)
    fd = ntok > 8
    fd_ok = (n <= 64) & ((n == v) | ((v <= 15) & (n == _DLC2LEN[np.clip(v, 0, 15)])))
    classic_ok = (n == v) | ((n == 8) & np.isin(v, _FD_CODES))
    return fd, (ntok >= 0) & np.where(fd, fd_ok, classic_ok)


def _gather(arr: np.ndarray, start: np.ndarray, width: np.ndarray, w: int) -> np.ndarray:
    """(rows, w) bytes of each field (``start``, ``width``), zero past its width."""
    col = np.arange(w)
    got = arr[np.minimum(start[:, None] + col, len(arr) - 1)]
    got[col >= width[:, None]] = 0
    return got


def _times(tm: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Time fields (digits, at most one point; zero-padded rows) as python-can's ``float``
    reads them: of 15 digits or fewer, the digits as an integer over a power of ten (both exact,
    so the quotient is the correctly rounded value); longer ones through numpy's string parse."""
    dot = tm == 46
    has_dot = dot.any(1)
    ndig = width - has_dot
    after = np.where(has_dot, width - 1 - np.argmax(dot, 1), 0)
    num = np.zeros(len(tm), np.int64)
    for j in range(tm.shape[1]):
        d = tm[:, j].astype(np.int64) - 48
        num = np.where((d >= 0) & (d <= 9), num * 10 + d, num)
    t = num / 10.0 ** after
    long = np.flatnonzero(ndig > 15)
    if len(long):
        t[long] = np.ascontiguousarray(tm[long]).view(f"S{tm.shape[1]}").ravel().astype(np.float64)
    return t


def _fields(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """(line indices, field starts (m, 7), field widths (m, 7)) of the lines with six commas
    whose fields have the widths of python-can's CSV line."""
    end = ends.copy()
    cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == 13)
    end[cr] -= 1                                           # a CR before the newline
    commas = np.flatnonzero(arr == 44)
    first = np.searchsorted(commas, starts)
    lines = np.flatnonzero(np.searchsorted(commas, ends) - first == 6)
    c = commas[first[lines][:, None] + np.arange(6)]
    fs = np.column_stack((starts[lines], c + 1))
    w = np.column_stack((c, end[lines])) - fs
    good = ((w[:, 0] >= 1) & (w[:, 0] <= TIME_WIDTH) & (w[:, 1] >= 3) & (w[:, 1] <= 10)
            & (w[:, 2:5] == 1).all(1) & (w[:, 5] >= 1) & (w[:, 5] <= 2)
            & (w[:, 6] % 4 == 0) & (w[:, 6] <= DATA_WIDTH))
    return lines[good], fs[good], w[good]


def _base64(arr: np.ndarray, start: np.ndarray, width: np.ndarray):
    """(decoded bytes, each line's first byte in them, its bytes, the line is plain base64) of
    fields of whole 4-character groups."""
    m = len(start)
    first = np.cumsum(width) - width
    if not width.any():                              # no data in any line
        return np.zeros(0, np.uint8), first, np.zeros(m, np.int64), np.ones(m, bool)
    line = np.repeat(np.arange(m), width)
    v = _B64[arr[np.arange(len(line)) - first[line] + start[line]]]
    pad = v == _PAD
    end = first + width
    count = np.concatenate(([0], np.cumsum(pad, dtype=np.int32)))
    bad = np.concatenate(([0], np.cumsum(v == 255, dtype=np.int32)))
    pads = count[end] - count[first]
    # the padding only at the end: as many "=" in the last two characters as in the field
    tail = (np.where(width >= 1, pad[np.maximum(end - 1, 0)], False).astype(np.int64)
            + np.where(width >= 2, pad[np.maximum(end - 2, 0)], False))
    ok = (bad[end] == bad[first]) & (pads == tail) & (pads <= 2)
    q = np.where(pad, np.uint8(0), v).reshape(-1, 4)
    out = np.empty((len(q), 3), np.uint8)
    out[:, 0] = q[:, 0] << 2 | q[:, 1] >> 4
    out[:, 1] = q[:, 1] << 4 | q[:, 2] >> 2
    out[:, 2] = q[:, 2] << 6 | q[:, 3]
    return out.ravel(), first // 4 * 3, width // 4 * 3 - pads, ok


def parse(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray,
          first_line: int) -> Optional[tuple[np.ndarray, FrameBatch]]:
    """(indices of the lines read, their frames) of a block (``arr`` its bytes, ``starts`` and
    ``ends`` each line's first byte and newline); None when no line is of the form."""
    lines, fs, w = _fields(arr, starts, ends)
    if not len(lines):
        return None
    tw = int(w[:, 0].max())
    tm = _gather(arr, fs[:, 0], w[:, 0], tw)
    used = np.arange(tw) < w[:, :1]
    dot = tm == 46
    digit = (tm >= 48) & (tm <= 57)
    ok = ((digit | dot | ~used).all(1) & (dot.sum(1) <= 1) & digit[:, 0])
    iw = int(w[:, 1].max()) - 2
    hexd = HEX_VALUE[_gather(arr, fs[:, 1] + 2, w[:, 1] - 2, iw)]
    id_used = np.arange(iw) < (w[:, 1:2] - 2)
    ok &= (arr[fs[:, 1]] == 48) & (arr[fs[:, 1] + 1] == 120) & ((hexd < 16) | ~id_used).all(1)
    aid = np.zeros(len(lines), np.int64)
    for j in range(iw):
        aid = np.where(id_used[:, j], aid * 16 + (hexd[:, j] & 15), aid)
    ext = arr[fs[:, 2]] == 49
    ok &= (ext | (arr[fs[:, 2]] == 48)) & (arr[fs[:, 3]] == 48) & (arr[fs[:, 4]] == 48)
    d0 = arr[fs[:, 5]].astype(np.int64) - 48
    d1 = arr[np.minimum(fs[:, 5] + 1, len(arr) - 1)].astype(np.int64) - 48
    two = w[:, 5] == 2
    ok &= (d0 >= 0) & (d0 <= 9) & (~two | ((d1 >= 0) & (d1 <= 9)))
    dlc = np.where(two, d0 * 10 + d1, d0)
    flat, at, ntok, b64_ok = _base64(arr, fs[:, 6], w[:, 6])
    fd, len_ok = lengths_ok(ntok, dlc)
    ok &= b64_ok & len_ok & (aid <= np.where(ext, 0x1FFFFFFF, 0x7FF))
    if not ok.any():
        return None
    t = _times(tm[ok], w[ok, 0])
    n = ntok[ok]
    width = max(8, int(n.max()))
    data = _gather(flat, at[ok], n, width) if len(flat) else \
        np.zeros((len(n), width), np.uint8)
    fdk = fd[ok]
    anyfd = bool(fdk.any())
    rows = lines[ok]
    return rows, FrameBatch(t, np.zeros(len(rows), np.int16), [FIRST], aid[ok].astype(np.uint32),
                            ext[ok], fdk, n.astype(np.uint8), data,
                            source_rows=(rows + first_line).astype(np.int64),
                            bitrate_switch=np.zeros(len(rows), bool) if anyfd else None,
                            error_state_indicator=np.zeros(len(rows), bool) if anyfd else None)
