"""BLF (Vector's binary logging format) read as arrays.

The file's containers are walked and checked one by one as :class:`canest.io.blf_containers.CheckedBLF`
checks them for python-can (a zlib stream must end and inflate to its declared size; a damaged
container is an issue at its byte offset and reading goes on at the next object header; a file
cut off keeps the frames up to the cut). The inflated bytes are gathered into buffers of a few MB
and their objects parsed with numpy (:mod:`canest.io.blf_objects`); an object that spans two
containers is carried over, one split by a damaged container is lost, never misread.

What python-can's ``BLFReader`` returns, canest returns, frame by frame; on top of it:

- a frame python-can builds but canest cannot use (:func:`canest.io.linechecks.bad_frames`: a DLC
  the data disagrees with, an ID out of range) is an issue at the byte offset of its container;
- an object of an unknown header version is an issue (python-can logs a warning and skips it);
- objects that carry no CAN frame (markers, other buses' frames, statistics) are counted by type
  in ``skipped`` (``blf_object_<type>``);
- a file the array parse cannot follow (a frame object whose fields run past its own size) is
  read by python-can's reader instead, and the result says so (``notes``).
"""
from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..frame import Frame, FrameBatch
from .blf_containers import CheckedBLF
from .blf_objects import Objects, _Views, chain, parse
from .candump import LineIssue, ParseResult
from .channels import channel_name
from .linechecks import bad_frames
from .sources import MAX_ISSUES, open_error

WINDOW = 4 << 20             # inflated bytes parsed at a time


# signature, header size, application and format versions (8 bytes), file size, uncompressed
# size, object counts, the measurement's start and stop (SYSTEMTIME: 8 u16 each)
FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")


def systemtime(st) -> float:
    """A SYSTEMTIME (year, month, weekday, day, hour, minute, second, ms) as UTC seconds;
    0 when it is no date (python-can's start time of such a file)."""
    from datetime import datetime, timezone

    try:
        return datetime(st[0], st[1], st[3], st[4], st[5], st[6], st[7] * 1000,
                        tzinfo=timezone.utc).timestamp()
    except ValueError:
        return 0


class _Fallback(Exception):
    pass


class _Issues:
    """The issues of the container walk (``CheckedBLF`` reports through ``issue``)."""

    def __init__(self):
        self.items: list[LineIssue] = []
        self.n_issues = 0

    def issue(self, where: int, message: str, text: str = "", unit: str = "byte",
              t: Optional[float] = None) -> None:
        self.n_issues += 1
        self.items.append(LineIssue(where, message, text, unit, t))


class _Containers:
    """The checked containers' inflated bytes, as (file offset, bytes) runs between gaps."""

    def __init__(self, fh, size: int, header_size: int, issues: _Issues):
        outer = self

        class Checked(CheckedBLF):
            def _emit(self, data: bytes) -> None:
                data = self._resynced(data)
                if data is not None:
                    outer.pending.append((self.at, data))

        self.src = Checked(fh, size, header_size, issues)
        self.pending: list[tuple[int, bytes]] = []

    def next(self) -> tuple[bool, bool]:
        """Read one top-level object: (more to read, a gap before what comes next)."""
        more = self.src._next_object()
        if more:
            return True, False
        if self.src.gap:
            self.src.gap = False
            return True, True
        return False, False


def iter_blf(path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """:class:`ParseResult` chunks of a BLF file (issues, counts and fallback as the module says)."""
    path = Path(path)
    size = os.path.getsize(path)
    try:
        fh = open(path, "rb")
        head = fh.read(FILE_HEADER.size)
        sig, header_size = struct.unpack_from("<4sL", head) if len(head) >= 8 else (b"", 0)
        if sig != b"LOGG" or not 8 <= header_size <= size or len(head) < FILE_HEADER.size:
            raise ValueError(f"not a BLF file (signature {sig!r}, header size {header_size})")
        fields = FILE_HEADER.unpack(head)
        declared, start = fields[10], systemtime(fields[14:22])
    except Exception as e:
        yield open_error(path, e)
        return
    reader = _Reader(start, batch_size, progress)
    try:
        yield from reader.read(_Containers(fh, size, header_size, reader.walk))
    except _Fallback as e:
        fh.close()
        from .logfile import python_can_fallback

        yield from python_can_fallback(path, batch_size, progress, str(e))
        return
    finally:
        fh.close()
    last = reader.flush_issues()
    if declared > size and not any("truncated" in i.message for i in reader.all_issues):
        last.issues.append(LineIssue(size, f"file is truncated: its header says {declared} bytes, "
                                     f"it has {size}", unit="byte", t=reader.last_t))
    yield last


class _Reader:
    def __init__(self, start: float, batch_size: int, progress):
        self.start, self.batch_size, self.progress = start, batch_size, progress
        self.walk = _Issues()
        self.last_t: Optional[float] = None
        self.pending_t: list[LineIssue] = []     # issues before the first frame: its time
        self.all_issues: list[LineIssue] = []
        self.yielded = False
        self.stopped = False

    def read(self, conts: _Containers) -> Iterator[ParseResult]:
        parts, where, size = [], [], 0          # the bytes to parse; (offset in them, container)
        more = True
        while more and not self.stopped and self.walk.n_issues <= MAX_ISSUES:
            more, gap = conts.next()
            for at, data in conts.pending:
                where.append((size, at))
                parts.append(data)
                size += len(data)
            conts.pending.clear()
            end = not more or gap
            if size >= WINDOW or end:
                res, buf, where = self._window(b"".join(parts), where)
                yield res
                parts, size = [buf], len(buf)
                if end:
                    parts, where, size = [], [], 0   # an object split by a gap (or the end) is lost
            if self.walk.items and not end:
                yield self.flush_issues()

    def flush_issues(self) -> ParseResult:
        res = ParseResult(FrameBatch.empty())
        self._issues(res, self.walk.items)
        self.walk.items = []
        return res

    def _issues(self, res: ParseResult, items: list[LineIssue]) -> None:
        for iss in items:
            if iss.t is None:
                iss.t = self.last_t
                if iss.t is None:
                    self.pending_t.append(iss)
            res.issues.append(iss)
            self.all_issues.append(iss)

    def _window(self, buf: bytes, where: list):
        v = _Views(buf)
        ch = chain(v, len(buf))
        got = parse(v, ch.pos, self.start)
        offs = np.array([w[0] for w in where] or [0], np.int64)
        conts = np.array([w[1] for w in where] or [0], np.int64)

        def container(pos) -> int:
            return int(conts[max(int(np.searchsorted(offs, pos, "right")) - 1, 0)])

        if got.overrun:
            if not self.yielded:
                raise _Fallback(f"a frame object at byte {container(got.overrun[0])} is shorter "
                                f"than its fields")
        res = self._result(got, container)
        if ch.error is not None:
            pos, why = ch.error
            self.walk.issue(container(pos), f"BLF object at this offset is damaged: {why}"[:200])
            ch = ch._replace(tail=len(buf))
            self.stopped = True              # python-can stops here too: nothing after is trusted
        self._issues(res, self.walk.items)
        self.walk.items = []
        if self.progress is not None:
            self.progress(None)
        self.yielded = True
        tail = ch.tail
        ends = [o for o, _c in where[1:]] + [len(buf)]
        rest = [(max(o - tail, 0), c) for (o, c), z in zip(where, ends) if z > tail]
        return res, buf[tail:], rest

    def _result(self, got, container) -> ParseResult:
        f = got.frames
        res = ParseResult(FrameBatch.empty())
        for kind, k in got.other_types.items():
            res.skipped[f"blf_object_{kind}"] = k
        issues = [(int(p), f"object of unknown header version {hv} (python-can skips it)", None)
                  for p, hv in got.bad_version]
        other = f.remote | f.error
        bad, why = bad_frames(f.t, f.aid, f.ext, f.fd, f.dlc, f.n)
        bad &= ~other
        for i in np.flatnonzero(bad).tolist():
            issues.append((int(f.at[i]), f"not a valid frame: {why[i]}", float(f.t[i])))
        good = np.flatnonzero(~other & ~bad)
        res.batch = _batch(f, good)
        res.other_frames = _others(f, np.flatnonzero(other))
        res.remote_frames = int(f.remote.sum())
        res.error_frames = int(f.error.sum())
        ordered = sorted(issues, key=lambda x: x[0])
        times = f.t[good]
        at_good = f.at[good]
        for pos, msg, t in ordered:
            if t is None:
                k = int(np.searchsorted(at_good, pos)) - 1
                t = float(times[k]) if k >= 0 else self.last_t
            iss = LineIssue(container(pos), msg, "", "byte", t)
            if iss.t is None:
                self.pending_t.append(iss)
            res.issues.append(iss)
            self.all_issues.append(iss)
        if len(res.batch):
            for iss in self.pending_t:
                iss.t = float(res.batch.timestamp[0])
            self.pending_t = []
            self.last_t = float(res.batch.timestamp[-1])
        return res


def _names(chans: np.ndarray) -> tuple[np.ndarray, list[str]]:
    lo = int(chans.min())
    present = np.flatnonzero(np.bincount(chans - lo))        # channels are small numbers
    index = np.zeros(int(present[-1]) + 1, np.int16)
    index[present] = np.arange(len(present))
    return index[chans - lo], [channel_name(int(c) + lo, ".blf") for c in present.tolist()]


def _batch(f: Objects, rows: np.ndarray) -> FrameBatch:
    if not len(rows):
        return FrameBatch.empty()
    ch, names = _names(f.channel[rows])
    fd = f.fd[rows]
    n = f.n[rows]
    w = max(8, int(n.max()))
    brs = esi = None
    if fd.any():
        brs, esi = f.brs[rows], f.esi[rows]
    return FrameBatch(f.t[rows], ch, names, f.aid[rows], f.ext[rows], fd, n.astype(np.uint8),
                      np.ascontiguousarray(f.data[rows, :w]), bitrate_switch=brs,
                      error_state_indicator=esi)


def _others(f: Objects, rows: np.ndarray) -> list[Frame]:
    out = []
    for i in rows.tolist():
        fd = bool(f.fd[i])
        out.append(Frame(float(f.t[i]), channel_name(int(f.channel[i]), ".blf"), int(f.aid[i]),
                         bool(f.ext[i]), fd, f.data[i, :int(f.n[i])].tobytes(), bool(f.remote[i]),
                         bool(f.error[i]), fd and bool(f.brs[i]), fd and bool(f.esi[i])))
    return out
