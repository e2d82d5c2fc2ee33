"""A fast, vectorized reader for candump log files (``(ts) can0 123#DEADBEEF``).

python-can's ``CanutilsLogReader`` parses one line at a time in Python; this reader parses a whole
chunk of the file with numpy (positions of the separators, hex digits through a lookup table,
timestamps through numpy's string-to-float cast). Lines that do not have the plain form (remote
frames, error frames, CAN FD flags, comments, garbage) go through a per-line parser, which either
reads them or reports the line number and what is wrong. Nothing is silently dropped: every line is
a data frame, a counted non-data frame (remote/error), a blank line, or a reported error.

Format (as written by ``candump -l`` and python-can's ``CanutilsLogWriter``)::

    (1436509052.249713) vcan0 44C#0000000000000000        classic, 11-bit ID (3 hex digits)
    (1436509052.249713) vcan0 1F334455#1122               classic, 29-bit ID (8 hex digits)
    (1436509052.249713) vcan0 123##3DEADBEEF              CAN FD, flags nibble then data
    (1436509052.249713) vcan0 123#R                       remote frame (counted, not data)

The CAN FD flags nibble is the kernel's ``canfd_frame.flags``: 1 bit rate switch (BRS), 2 error
state indicator (ESI); both are kept in the frames (:data:`CANFD_BRS`, :data:`CANFD_ESI`).
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..frame import Frame, FrameBatch
from .compression import open_read

HEX_VALUE = np.full(256, 255, np.uint8)    # each ASCII byte's hexadecimal digit value, 255: none
for _i, _c in enumerate(b"0123456789abcdef"):
    HEX_VALUE[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    HEX_VALUE[_c] = 10 + _i

_DIG = np.full(256, 255, np.uint8)
_DIG[48:58] = np.arange(10, dtype=np.uint8)

_LINE_RE = re.compile(rb"^\s*\((\d+(?:\.\d*)?)\)\s+(\S+)\s+([0-9A-Fa-f]{1,8})(#{1,2})(\S*)(?:\s+[TR])?\s*$")
CAN_ERR_FLAG = 0x20000000
CANFD_BRS = 0x01
CANFD_ESI = 0x02


@dataclass
class LineIssue:
    line: int
    message: str
    text: str = ""
    unit: str = "line"          # what ``line`` counts: "line", or "byte" in a binary file
    t: Optional[float] = None   # time of the offending frame (else of the frame before it), if known

    def __str__(self) -> str:
        t = self.text if len(self.text) < 80 else self.text[:77] + "..."
        return f"{self.unit} {self.line}: {self.message}" + (f": {t!r}" if t else "")


@dataclass
class ParseResult:
    batch: FrameBatch
    issues: list[LineIssue] = field(default_factory=list)
    remote_frames: int = 0
    error_frames: int = 0
    lines: int = 0
    skipped: dict = field(default_factory=dict)        # lines that carry no frame, by kind
    other_frames: list = field(default_factory=list)   # remote and error frames (Frame, flags set)
    unassigned: int = 0         # frames of a format with no channel column (named can0)
    notes: list = field(default_factory=list)          # what the reader says about the file (a fallback)


def _slow_line(line: bytes, lineno: int):
    """Parse one line the slow way. Returns ('frame', Frame) | ('remote'|'error'|'blank', None) | ('issue', LineIssue)."""
    text = line.decode("utf-8", "replace").rstrip("\r\n")
    s = line.strip()
    if not s or s.startswith(b"#") or s.startswith(b"//"):
        return "blank", None
    m = _LINE_RE.match(line.rstrip(b"\r\n"))
    if not m:
        return "issue", LineIssue(lineno, "not a candump frame line (expected '(TIMESTAMP) CHANNEL ID#DATA')", text)
    ts, ch, cid, hashes, rest = m.groups()
    can_id = int(cid, 16)
    if rest.upper().startswith(b"R") and hashes == b"#":
        return "remote", None
    if can_id & CAN_ERR_FLAG and len(cid) == 8:
        return "error", None
    fd = hashes == b"##"
    flags = 0
    if fd:
        if not rest or HEX_VALUE[rest[0]] == 255:
            return "issue", LineIssue(lineno, "CAN FD frame without its flags digit", text)
        flags = int(HEX_VALUE[rest[0]])
        rest = rest[1:]
    if len(rest) % 2 or any(HEX_VALUE[c] == 255 for c in rest):
        return "issue", LineIssue(lineno, "payload is not an even number of hex digits", text)
    data = bytes.fromhex(rest.decode())
    if len(data) > (64 if fd else 8):
        return "issue", LineIssue(lineno, f"payload of {len(data)} bytes is too long for "
                                  f"{'CAN FD' if fd else 'classic CAN'}", text)
    ext = len(cid) > 3
    if can_id > (0x1FFFFFFF if ext else 0x7FF):
        return "issue", LineIssue(lineno, f"arbitration ID {cid.decode()} out of range", text)
    return "frame", Frame(float(ts), ch.decode("utf-8", "replace"), can_id, ext, fd, data, False, False,
                          bool(flags & CANFD_BRS), bool(flags & CANFD_ESI))


def parse_chunk(buf: bytes, first_line: int = 1, jit: bool = True) -> ParseResult:
    """Parse complete lines in ``buf`` (it may end without a newline).

    With ``jit`` and numba installed, every line goes through the compiled scanner (the same
    output). Otherwise three tiers: runs of consecutive lines of one length are parsed as a
    strided 2-D view of the buffer (no copy, column arithmetic); other plain lines through a
    vectorized gather; anything else line by line (:func:`_slow_line`).
    """
    arr = np.frombuffer(buf, np.uint8)
    if arr.size == 0:
        return ParseResult(FrameBatch.empty())
    nl = np.flatnonzero(arr == 10)
    starts = np.concatenate(([0], nl + 1))
    ends = np.concatenate((nl, [arr.size]))
    if starts[-1] >= arr.size:          # buffer ended with a newline
        starts, ends = starts[:-1], ends[:-1]
    nlines = len(starts)
    lineno = first_line + np.arange(nlines)
    # strip a trailing \r
    cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == 13)
    ends = ends - cr
    if jit:
        from . import candump_jit

        if candump_jit.AVAILABLE:
            return _parse_jit(buf, arr, starts, ends, lineno)
    L = ends - starts
    rest_mask = np.ones(nlines, bool)
    pieces = []
    # ---- tier 1: lines copied into a (n, W) array, parsed by columns per layout -------------
    cand = np.flatnonzero((L >= 12) & (L <= 64))
    if len(cand):
        W = int(L[cand].max())   # rows as wide as the longest plain line: copy no more than needed
        padded = np.concatenate((arr, np.zeros(W, np.uint8)))
        V = np.lib.stride_tricks.sliding_window_view(padded, W)[starts[cand]]
        Lc = L[cand]
        VT = np.ascontiguousarray(V.T)
        todo = np.ones(len(cand), bool)
        for _ in range(4):  # a few layouts (timestamp / channel / ID widths) per chunk
            first = np.flatnonzero(todo)
            if len(first) < 16:
                break
            got = _parse_layout(V, Lc, todo, int(first[0]), VT)
            if got is None:
                break
            ok, ts, ckeys, cid, ext, nbytes, data = got
            rows = cand[ok]
            rest_mask[rows] = False
            todo &= ~ok
            pieces.append((rows, ts[ok], ckeys[ok], cid[ok], ext[ok], nbytes[ok], data[ok]))
            if todo.sum() < 0.01 * len(cand):
                break
    res_batch = _assemble_uniform(pieces, lineno) if pieces else None
    sel = np.flatnonzero(rest_mask)
    res = _parse_general(buf, arr, starts[sel], ends[sel], lineno[sel])
    res.lines = nlines
    if res_batch is not None:
        if len(res.batch):
            merged = FrameBatch.concat([res_batch, res.batch])
            o = np.argsort(merged.source_rows, kind="stable")
            res.batch = merged.take(o)
        else:
            res.batch = res_batch
    return res


def _channel_names(keys: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Channel names packed as little-endian uint64 keys -> (index per row, names).

    Few distinct names: a pass per name beats sorting strings."""
    chan_idx = np.zeros(len(keys), np.int16)
    names: list[str] = []
    remaining = np.ones(len(keys), bool)
    while remaining.any():
        k = keys[np.argmax(remaining)]
        m = keys == k
        chan_idx[m] = len(names)
        names.append(int(k).to_bytes(8, "little").rstrip(b"\0").decode("utf-8", "replace"))
        remaining &= ~m
        if len(names) > 64:  # pathological: many names, sort instead
            u, inv = np.unique(keys, return_inverse=True)
            return inv.astype(np.int16), [int(x).to_bytes(8, "little").rstrip(b"\0").decode("utf-8", "replace")
                                          for x in u]
    return chan_idx, names


def _parse_jit(buf: bytes, arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, lineno: np.ndarray) -> ParseResult:
    """All lines through the compiled scanner; what it does not take goes line by line."""
    from . import candump_jit

    ts, ckey, cid, ext, fd, dlc, data, flags, status = candump_jit.scan(arr, starts, ends, 64)
    good = np.flatnonzero(status == 0)
    w = max(8, int(dlc[good].max()) if len(good) else 8)
    chan_idx, names = _channel_names(ckey[good])
    batch = FrameBatch(ts[good], chan_idx, names, cid[good], ext[good], fd[good], dlc[good],
                       np.ascontiguousarray(data[good, :w]), lineno[good])
    fl = flags[good]
    if fl.any():
        batch.bitrate_switch = (fl & CANFD_BRS) != 0
        batch.error_state_indicator = (fl & CANFD_ESI) != 0
    res = ParseResult(batch, lines=len(starts))
    res.remote_frames = int((status == 1).sum())
    res.error_frames = int((status == 2).sum())
    _slow_lines(buf, starts, ends, lineno, np.flatnonzero(status == 4), res)
    return res


def _slow_lines(buf: bytes, starts, ends, lineno, rows: np.ndarray, res: ParseResult) -> None:
    """Lines the vectorized tiers did not take, one by one: frames are merged into ``res.batch``
    in line order, remote/error frames counted, the rest reported as issues."""
    frames = []
    for i in rows:
        kind, val = _slow_line(buf[starts[i]:ends[i]], int(lineno[i]))
        if kind == "frame":
            frames.append((int(lineno[i]), val))
        elif kind == "remote":
            res.remote_frames += 1
        elif kind == "error":
            res.error_frames += 1
        elif kind == "issue":
            res.issues.append(val)
    if frames:
        fb = FrameBatch.from_frames([v for _, v in frames])
        fb.source_rows = np.array([ln for ln, _ in frames], np.int64)
        merged = FrameBatch.concat([res.batch, fb])
        res.batch = merged.take(np.argsort(merged.source_rows, kind="stable"))


def _first(row: np.ndarray, ch: int, frm: int = 0) -> int:
    idx = np.flatnonzero(row[frm:] == ch)
    return int(idx[0]) + frm if len(idx) else -1


def _parse_layout(V: np.ndarray, L: np.ndarray, todo: np.ndarray, r: int, VT: Optional[np.ndarray] = None):
    """Parse the rows of ``V`` (lines copied into fixed-width rows) that share row ``r``'s layout.

    The layout (positions of ')' ' ' '#' and '.') is read off row ``r`` and checked on every row;
    rows that differ, and anything unusual (CAN FD, remote, error frames, non-hex), are left for the
    general path. ``VT`` is ``V`` transposed and contiguous: column operations run along rows.
    """
    r0 = V[r, :L[r]]
    if r0[0] != 40:
        return None
    p = _first(r0, 41)
    if p < 3 or p + 3 >= len(r0) or r0[p + 1] != 32:
        return None
    q = _first(r0, 32, p + 2)
    h = _first(r0, 35, q + 1) if q > 0 else -1
    if q < 0 or h < 0 or (h - q - 1) not in (3, 8) or not (1 <= q - p - 2 <= 8):
        return None
    dot = _first(r0[:p], 46, 1)
    if VT is None:
        VT = np.ascontiguousarray(V.T)
    n = V.shape[0]
    ok = todo & (VT[0] == 40) & (VT[p] == 41) & (VT[p + 1] == 32) & (VT[q] == 32) & (VT[h] == 35)
    nd = L - h - 1
    ok &= (nd >= 0) & (nd <= 16) & (nd % 2 == 0)
    # timestamp digits -> exact integer -> one correctly rounded division (== float(text))
    dcols = [c for c in range(1, p) if c != dot]
    if not dcols or len(dcols) > 16:
        return None
    D = _DIG[VT[dcols]]                               # (k, n)
    ok &= D.max(axis=0) <= 9
    if dot > 0:
        ok &= VT[dot] == 46
    # all partial sums are integers below 2**53, so the float64 product is exact
    pow10 = 10.0 ** np.arange(D.shape[0] - 1, -1, -1)
    acc = pow10 @ D.astype(np.float64)
    ok &= acc < float(1 << 53)
    frac = (p - 1 - dot) if dot > 0 else 0
    ts = acc / (10.0 ** frac)
    # channel: no spaces inside, as a uint64 key (names up to 8 bytes)
    C = VT[p + 2:q]
    ok &= (C != 32).all(axis=0)
    ck = np.zeros((8, n), np.uint8)
    ck[:C.shape[0]] = C
    ckeys = np.ascontiguousarray(ck.T).view("<u8").ravel()
    # ID
    N = HEX_VALUE[VT[q + 1:h]]
    ok &= N.max(axis=0) != 255
    cid = np.zeros(n, np.uint32)
    for c in range(N.shape[0]):
        cid = (cid << np.uint32(4)) | N[c].astype(np.uint32)
    ext = np.full(n, (h - q - 1) == 8)
    if (h - q - 1) == 8:
        ok &= (cid <= 0x1FFFFFFF) & ((cid & CAN_ERR_FLAG) == 0)
    # payload: up to 16 hex digits after '#'; the line ends right after them
    nc = min(16, VT.shape[0] - h - 1)
    nc -= nc % 2
    ok &= nd <= nc
    data = np.zeros((n, 8), np.uint8)
    if nc > 0:
        B = HEX_VALUE[VT[h + 1:h + 1 + nc]]                 # (nc, n)
        used = np.arange(nc, dtype=np.int64)[:, None] < nd[None, :]
        B = np.where(used, B, np.uint8(0))
        ok &= B.max(axis=0) != 255
        data[:, :nc // 2] = ((B[0::2] << 4) | B[1::2]).T
    return ok, ts, ckeys, cid, ext, (nd // 2).astype(np.uint8), data


def _assemble_uniform(pieces, lineno) -> FrameBatch:
    rows = np.concatenate([pc[0] for pc in pieces])
    keys = np.concatenate([pc[2] for pc in pieces])
    chan_idx, names = _channel_names(keys)
    nbytes = np.concatenate([pc[5] for pc in pieces])
    b = FrameBatch(np.concatenate([pc[1] for pc in pieces]), chan_idx, names,
                   np.concatenate([pc[3] for pc in pieces]), np.concatenate([pc[4] for pc in pieces]),
                   np.zeros(len(rows), bool), nbytes, np.concatenate([pc[6] for pc in pieces]), lineno[rows])
    if len(pieces) > 1 and not np.all(np.diff(b.source_rows) > 0):
        b = b.take(np.argsort(b.source_rows, kind="stable"))
    return b


def _parse_general(buf: bytes, arr: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                   lineno: np.ndarray) -> ParseResult:
    """Vectorized gather over lines of any layout; what does not fit goes line by line."""
    nlines = len(starts)
    if nlines == 0:
        return ParseResult(FrameBatch.empty())
    L = ends - starts
    ok = L >= 10
    ok &= arr[np.minimum(starts, arr.size - 1)] == ord("(")
    rp = np.flatnonzero(arr == ord(")"))
    sp = np.flatnonzero(arr == ord(" "))
    hs = np.flatnonzero(arr == ord("#"))
    def next_pos(pos, after):
        i = np.searchsorted(pos, after)
        return np.where(i < len(pos), pos[np.minimum(i, max(len(pos) - 1, 0))] if len(pos) else after, arr.size)
    p = next_pos(rp, starts)            # ')'
    ok &= p < ends
    ok &= arr[np.minimum(p + 1, arr.size - 1)] == ord(" ")
    q = next_pos(sp, p + 2)             # space after the channel
    ok &= (q < ends) & (q > p + 2)
    h = next_pos(hs, q + 1)             # '#'
    idlen = h - q - 1
    ok &= (h < ends) & ((idlen == 3) | (idlen == 8))
    d0 = h + 1
    # lines with '##' (FD), 'R' (remote), trailing flags, odd digits go the slow way
    ok &= (ends - d0) % 2 == 0
    ok &= (ends - d0) <= 16
    nxt = arr[np.minimum(d0, arr.size - 1)]
    ok &= (d0 == ends) | (HEX_VALUE[nxt] != 255)
    # no further spaces after the channel (e.g. direction flags)
    ok &= next_pos(sp, q + 1) >= ends
    good = np.flatnonzero(ok)
    # ---- fast path -------------------------------------------------------------------------
    g_s, g_p, g_q, g_h, g_e = starts[good], p[good], q[good], h[good], ends[good]
    ng = len(good)
    # IDs: up to 8 hex digits, right aligned
    idl = (g_h - g_q - 1)
    cols = np.arange(8)
    idx = (g_h[:, None] - 8 + cols[None, :])
    valid_col = cols[None, :] >= (8 - idl[:, None])
    nib = HEX_VALUE[arr.take(idx, mode="clip")]
    nib = np.where(valid_col, nib, 0)
    bad_hex = (np.where(valid_col, nib, 0) == 255).any(axis=1)
    can_id = np.zeros(ng, np.uint32)
    for c in range(8):
        can_id = (can_id << np.uint32(4)) | nib[:, c].astype(np.uint32)
    ext = idl == 8
    # payload
    nbytes = ((g_e - g_h - 1) // 2).astype(np.int64)
    W = 8
    bcols = np.arange(2 * W)
    bidx = g_h[:, None] + 1 + bcols[None, :]
    bvalid = bcols[None, :] < (2 * nbytes[:, None])
    bn = HEX_VALUE[arr.take(bidx, mode="clip")]
    bad_hex |= (bvalid & (bn == 255)).any(axis=1)
    bn = np.where(bvalid, bn, 0)
    data = (bn[:, 0::2] << 4) | bn[:, 1::2]
    # timestamps: gather the digits between '(' and ')' into fixed-width strings
    tl = g_p - g_s - 1
    TW = max(1, int(tl.max())) if ng else 1
    tcols = np.arange(TW)
    tidx = g_s[:, None] + 1 + tcols[None, :]
    tch = arr.take(tidx, mode="clip").copy()
    tch[tcols[None, :] >= tl[:, None]] = 0
    tsbytes = np.ascontiguousarray(tch).view(f"S{TW}").ravel()
    try:
        ts = tsbytes.astype(np.float64)
        bad_ts = ~np.isfinite(ts)
    except ValueError:
        ts = np.full(ng, np.nan)
        for i, b in enumerate(tsbytes):
            try:
                ts[i] = float(b)
            except ValueError:
                pass
        bad_ts = ~np.isfinite(ts)
    # extended-id range and error-frame flag: hand those to the slow path
    bad = bad_hex | bad_ts | (ext & (can_id > 0x1FFFFFFF)) | (~ext & (can_id > 0x7FF))
    if bad.any():
        ok[good[bad]] = False
        keep = ~bad
        good, g_s, g_p, g_q = good[keep], g_s[keep], g_p[keep], g_q[keep]
        can_id, ext, nbytes, data, ts = can_id[keep], ext[keep], nbytes[keep], data[keep], ts[keep]
    # channels: few distinct names
    cl = g_q - g_p - 2
    CW = max(1, int(cl.max())) if len(good) else 1
    ccols = np.arange(CW)
    cidx = g_p[:, None] + 2 + ccols[None, :]
    cch = arr.take(cidx, mode="clip").copy()
    cch[ccols[None, :] >= cl[:, None]] = 0
    cnames = np.ascontiguousarray(cch).view(f"S{CW}").ravel()
    uniq, inv = np.unique(cnames, return_inverse=True)
    channels = [u.decode("utf-8", "replace") for u in uniq]
    res = ParseResult(FrameBatch(ts, inv.astype(np.int16), channels, can_id, ext,
                                 np.zeros(len(good), bool), nbytes.astype(np.uint8),
                                 data.astype(np.uint8), lineno[good]), lines=nlines)
    # ---- slow path for the rest ------------------------------------------------------------
    _slow_lines(buf, starts, ends, lineno, np.flatnonzero(~ok), res)
    return res


def _chunks(path: Path, chunk_bytes: int):
    """Yield ('chunk', bytes, bytes_read) for whole-line chunks, then maybe ('tail', bytes, n) for
    a last line without newline, or ('error', exc, n)."""
    tail = b""
    with open_read(path) as f:
        while True:
            try:
                block = f.read(chunk_bytes)
            except OSError as e:  # a truncated or corrupt .gz / .zst
                if tail:
                    yield "tail", tail, 0
                yield "error", e, 0
                return
            if not block:
                break
            buf = tail + block
            cut = buf.rfind(b"\n")
            if cut < 0:
                tail = buf
                continue
            tail = buf[cut + 1:]
            yield "chunk", buf[:cut + 1], f.tell()
    if tail:
        yield "tail", tail, 0


def _renumber(r: ParseResult, offset: int) -> ParseResult:
    if offset:
        if r.batch.source_rows is not None:
            r.batch.source_rows = r.batch.source_rows + offset
        for i in r.issues:
            i.line += offset
    return r


def _issue_times(r: ParseResult) -> None:
    """Each issue gets the time of the frame before its line (else of the first frame after it)."""
    rows = r.batch.source_rows
    if not r.issues or rows is None or not len(rows):
        return
    for iss in r.issues:
        if iss.t is None:
            k = int(np.searchsorted(rows, iss.line)) - 1
            iss.t = float(r.batch.timestamp[max(k, 0)])


class _Done:
    """A result at hand, read as a future's."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def iter_candump(path: Path, chunk_bytes: int = 1 << 20, progress=None, workers: int = 2,
                 jit: Optional[bool] = None) -> Iterator[ParseResult]:
    """Yield parse results chunk by chunk, in file order. ``progress(bytes_read)`` after each chunk.

    Chunks are parsed on a small thread pool (numba and numpy release the GIL for most of the
    work) while the caller decodes the previous ones; line numbers are assigned in order after.
    A file of one chunk is parsed in the calling thread.
    ``jit``: the compiled scanner (:mod:`.candump_jit`, when numba is installed) for every chunk
    (True), for none (False), or (None) when numba is imported in this process already. Importing
    numba for the scanner alone costs more than it saves: about 1.3 s and 120 MB of RSS, against
    ≈ 0.6 µs a line (the numpy tiers take ≈ 1.2 µs) — 2 % of a 10M-frame replay's wall time
    (docs/performance.md, Start-up).
    """
    import itertools
    from collections import deque

    line = 1

    def take(kind, fut, nread):
        nonlocal line
        r = _renumber(fut.result(), line - 1)
        if kind == "tail" and r.issues and r.issues[-1].line == line:
            r.issues[-1].message = "last line is truncated or garbled (" + r.issues[-1].message + ")"
        _issue_times(r)
        line += r.lines
        if progress is not None and nread:
            progress(nread)
        return r

    if jit is None:
        jit = "numba" in sys.modules
    pieces = _chunks(path, chunk_bytes)
    first = next(pieces, None)
    if first is None:
        return
    second = next(pieces, None) if first[0] != "error" else None
    if second is None and first[0] != "error":     # one chunk (a small file): no pool to start
        kind, payload, nread = first
        yield take(kind, _Done(parse_chunk(payload, 1, jit)), nread)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        pending: deque = deque()
        for kind, payload, nread in itertools.chain([first] + ([second] if second else []), pieces):
            if kind == "error":
                while pending:
                    yield take(*pending.popleft())
                bad = ParseResult(FrameBatch.empty())
                bad.issues.append(LineIssue(line, f"compressed stream is truncated or corrupt ({payload})"))
                yield bad
                return
            pending.append((kind, pool.submit(parse_chunk, payload, 1, jit), nread))
            while len(pending) > workers + 1:
                yield take(*pending.popleft())
        while pending:
            yield take(*pending.popleft())


def sniff_candump(path: Path) -> bool:
    """True when the first non-empty line of the file looks like a candump line."""
    try:
        with open_read(path) as f:
            head = f.read(4096)
    except OSError:
        return False
    for ln in head.splitlines():
        if ln.strip():
            return ln.lstrip().startswith(b"(") and b"#" in ln
    return False
