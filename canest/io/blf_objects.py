"""The objects inside BLF containers, parsed as arrays (numpy over the inflated bytes).

The object layouts are the ones python-can's ``can.io.blf`` reads (after Toby Lorenz' vector_blf):
an object header (``LOBJ``, header size, header version, object size, object type), then the
version 1 or 2 header (flags, …, a 64-bit time stamp in 10 µs or 1 ns units), then the body:

- ``CAN_MESSAGE`` (1), ``CAN_MESSAGE2`` (86): channel u16, flags u8 (0x80 remote), DLC u8,
  ID u32 (bit 31 extended), 8 data bytes; the data is the first ``min(DLC, 8)``;
- ``CAN_FD_MESSAGE`` (100): channel u16, flags u8, DLC code u8, ID u32, frame length u32,
  bit count u8, FD flags u8 (1 EDL, 2 BRS, 4 ESI), valid bytes u8, 5 pad, 64 data bytes;
- ``CAN_FD_MESSAGE_64`` (101): channel u8, DLC code u8, valid bytes u8, tx count u8, ID u32,
  frame length u32, flags u32 (0x10 remote, 0x1000 EDL, 0x2000 BRS, 0x4000 ESI), …,
  direction u8, extended data offset u8, CRC u32 (40 bytes), then the data (as many bytes as the
  object holds up to the valid count, zero padded to it);
- ``CAN_ERROR_EXT`` (73): channel u16, length u16, flags u32, ECC u8, position u8, DLC u8, pad,
  frame length u32, ID u32, extended flags u16, pad, 8 data bytes.

A channel ``c`` of the file is python-can's ``c - 1``. The next object starts where the size
says, or up to 4 bytes later (padding), as python-can looks for it. An object that runs past the
buffer is left for the next buffer (objects may span containers).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

LOBJ = 0x4A424F4C                      # b"LOBJ" as a little-endian u32
CAN_MESSAGE, CAN_ERROR_EXT, CAN_MESSAGE2 = 1, 73, 86
CAN_FD_MESSAGE, CAN_FD_MESSAGE_64 = 100, 101
FRAME_TYPES = (CAN_MESSAGE, CAN_MESSAGE2, CAN_FD_MESSAGE, CAN_FD_MESSAGE_64, CAN_ERROR_EXT)
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64] + [64] * 240, np.int64)
_PAD = 256                             # zero bytes after a buffer: every field gather stays inside


class Chain(NamedTuple):
    pos: np.ndarray                    # int64 offsets of the complete objects, in order
    tail: int                          # where the bytes for the next buffer start
    error: Optional[tuple[int, str]]   # (offset, why) where the objects cannot be followed


class _Views:
    """Little-endian integers at any byte offset of a buffer (strided views, no copy)."""

    def __init__(self, buf: bytes):
        self.raw = buf + bytes(_PAD)
        n = len(self.raw)
        self.u8 = np.frombuffer(self.raw, np.uint8)
        self.u16 = np.ndarray((n - 1,), "<u2", self.raw, 0, (1,))
        self.u32 = np.ndarray((n - 3,), "<u4", self.raw, 0, (1,))
        self.u64 = np.ndarray((n - 7,), "<u8", self.raw, 0, (1,))


def chain(v: _Views, n: int) -> Chain:
    """The objects of a buffer of ``n`` bytes, followed as python-can follows them."""
    if n < 16:
        return Chain(np.zeros(0, np.int64), 0, None)
    cand = np.flatnonzero(v.u8[:n - 3] == 0x4C)          # "L", then the other three bytes
    cand = cand[v.u32[cand] == LOBJ].astype(np.int64)
    if not len(cand) or cand[0] > 4:
        return Chain(np.zeros(0, np.int64), 0, None if n < 8 else (0, "Could not find next object"))
    size = v.u32[cand + 8].astype(np.int64)
    nxt = cand + size
    succ = np.searchsorted(cand, nxt)
    found = succ < len(cand)
    found[found] = cand[succ[found]] <= nxt[found] + 4
    k = len(cand)
    if k > 1 and np.array_equal(succ[:-1], np.arange(1, k)) and found[:-1].all():
        idx = np.arange(k)                        # no stray "LOBJ" in a payload: every candidate
    else:
        idx = _walk(succ, found)
    return _ends(cand, idx, size, nxt, succ, found, n)


def _walk(succ: np.ndarray, found: np.ndarray) -> np.ndarray:
    out = []
    i, s, f = 0, succ.tolist(), found.tolist()
    while True:
        out.append(i)
        if not f[i] or s[i] <= i:
            return np.array(out, np.int64)
        i = s[i]


def _ends(cand, idx, size, nxt, succ, found, n: int) -> Chain:
    """Cut the followed objects where the buffer ends or the next object cannot be found."""
    pos = cand[idx]
    small = np.flatnonzero(size[idx] < 16)
    over = np.flatnonzero((pos + 16 > n) | (nxt[idx] > n))
    stop = min([len(idx)] + small[:1].tolist() + over[:1].tolist())
    if small.size and small[0] == stop and not (over.size and over[0] == stop):
        p = int(pos[stop])
        return Chain(pos[:stop], p, (p, f"object of size {int(size[idx[stop]])}"))
    if stop < len(idx):                              # runs past the buffer: the next one has it
        return Chain(pos[:stop], int(pos[stop]), None)
    last = int(idx[-1])
    end = int(nxt[last])
    if end + 8 > n:
        return Chain(pos, end, None)
    return Chain(pos, end, (end, "Could not find next object"))


class Objects(NamedTuple):
    """The frame objects of a buffer, one row each, in file order."""

    at: np.ndarray           # int64 offset in the buffer
    t: np.ndarray            # float64 absolute time
    channel: np.ndarray      # int64 python-can's channel (the file's - 1)
    aid: np.ndarray          # uint32 ID, 29 bits
    ext: np.ndarray          # bool
    remote: np.ndarray
    error: np.ndarray
    fd: np.ndarray
    brs: np.ndarray
    esi: np.ndarray
    dlc: np.ndarray          # int64 the DLC python-can gives the message
    n: np.ndarray            # int64 data bytes python-can gives the message
    data: np.ndarray         # uint8 (N, W) zero past n (W: 8, or 64 with CAN FD objects)


class Parsed(NamedTuple):
    frames: Objects
    bad_version: list        # (offset, header version) of objects python-can skips with a warning
    other_types: dict        # object type -> count (objects that carry no frame)
    overrun: list            # offsets of frame objects whose fields run past their size


def parse(v: _Views, pos: np.ndarray, start: float) -> Parsed:
    """Decode the objects at ``pos`` (complete, from :func:`chain`) of a buffer."""
    u8, u16, u32 = v.u8, v.u16, v.u32
    hs, hv = u16[pos + 4].astype(np.int64), u16[pos + 6]
    size, typ = u32[pos + 8].astype(np.int64), u32[pos + 12]
    known = (hv == 1) | (hv == 2)
    bad_version = [(int(p), int(h)) for p, h in zip(pos[~known].tolist(), hv[~known].tolist())]
    is_frame = known & np.isin(typ, FRAME_TYPES)
    other = known & ~is_frame
    types, counts = np.unique(typ[other], return_counts=True)
    other_types = dict(zip(types.tolist(), counts.tolist()))
    p, hs, size, typ = pos[is_frame], hs[is_frame], size[is_frame], typ[is_frame]
    b = p + np.where(hv[is_frame] == 1, 32, 40)
    ts = v.u64[p + 24].astype(np.float64)
    t = np.where(u32[p + 16] == 1, ts / 1e5, ts / 1e9) + start
    can = (typ == CAN_MESSAGE) | (typ == CAN_MESSAGE2)
    fdm, f64, err = typ == CAN_FD_MESSAGE, typ == CAN_FD_MESSAGE_64, typ == CAN_ERROR_EXT
    if can.all():                                  # classic frames only: the common file
        return Parsed(_classic(v, p, b, t, size), bad_version, other_types,
                      p[b + 16 > p + size].tolist())
    need = np.select([can, fdm, f64, err], [16, 84, 40, 32])
    overrun = p[b + need > p + size].tolist()
    ch = np.where(f64, u8[b], u16[b]).astype(np.int64) - 1
    raw_id = np.where(err, u32[b + 16], u32[b + 4])
    flags8, flags64 = u8[b + 2], u32[b + 12]
    code = np.select([f64, err], [u8[b + 1], u8[b + 10]], u8[b + 3]).astype(np.int64)
    fdf = u8[b + 13]
    fd = (fdm & (fdf & 1 != 0)) | (f64 & (flags64 & 0x1000 != 0))
    brs = (fdm & (fdf & 2 != 0)) | (f64 & (flags64 & 0x2000 != 0))
    esi = (fdm & (fdf & 4 != 0)) | (f64 & (flags64 & 0x4000 != 0))
    remote = ((can | fdm) & (flags8 & 0x80 != 0)) | (f64 & (flags64 & 0x10 != 0))
    dlc = np.where(fdm | f64, _DLC2LEN[np.minimum(code, 255)], code)
    valid = np.where(f64, u8[b + 2], u8[b + 14]).astype(np.int64)
    n = np.select([fdm, f64], [np.minimum(valid, 64), valid], np.minimum(code, 8))
    ext_off = u8[b + 35].astype(np.int64)
    field = np.clip(np.minimum(valid, np.where(ext_off > 0, ext_off, size) - hs - 40), 0, None)
    off = np.select([can, fdm, f64], [b + 8, b + 20, b + 40], b + 24)
    avail = np.where(f64, np.minimum(field, np.maximum(len(v.raw) - _PAD - off, 0)), n)
    data = _gather(v, off, np.minimum(avail, 64), 64 if (fdm | f64).any() else 8)
    return Parsed(Objects(p, t, ch, (raw_id & 0x1FFFFFFF).astype(np.uint32),
                          raw_id & 0x80000000 != 0, remote, err, fd, fd & brs, fd & esi,
                          dlc, n, data), bad_version, other_types, overrun)


def _classic(v: _Views, p, b, t, size) -> Objects:
    """CAN_MESSAGE / CAN_MESSAGE2 objects only."""
    raw_id = v.u32[b + 4]
    code = v.u8[b + 3].astype(np.int64)
    n = np.minimum(code, 8)
    no = np.zeros(len(p), bool)
    return Objects(p, t, v.u16[b].astype(np.int64) - 1, raw_id & np.uint32(0x1FFFFFFF),
                   raw_id & np.uint32(0x80000000) != 0, v.u8[b + 2] & 0x80 != 0, no, no, no, no,
                   code, n, _gather(v, b + 8, n, 8))


def _gather(v: _Views, off: np.ndarray, avail: np.ndarray, w: int) -> np.ndarray:
    """(N, w) bytes from ``off``, zero from ``avail`` on (``w`` a multiple of 8)."""
    out = v.u64[off[:, None] + np.arange(0, w, 8)[None, :]]
    if w == 8:
        keep = np.where(avail >= 8, np.uint64(0xFFFFFFFFFFFFFFFF),
                        (np.uint64(1) << (8 * np.minimum(avail, 7)).astype(np.uint64)) - np.uint64(1))
        out &= keep[:, None]
        return out.view(np.uint8).reshape(len(off), 8)
    out = out.view(np.uint8).reshape(len(off), w)
    out[np.arange(w)[None, :] >= avail[:, None]] = 0
    return out
