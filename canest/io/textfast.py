"""ASC, TRC and CSV read in blocks of lines into arrays, python-can's reader for the other lines.

Most lines of a recording are plain data frames of one layout. A block of lines (4 MB) is read
as columns: the lines of one length and blank pattern with numpy (:mod:`canest.io.textcols`),
CSV's lines of python-can's form with numpy (:mod:`canest.io.csvcols`), the others through one
regular expression over the block (``findall``: every line gives its
fields, or its text when it is not such a frame), with no message object per line:

- ASC (hex base): ``<time> <channel> <id>[x] Rx|Tx d <DLC> <bytes>…`` — classic CAN frames;
- TRC 1.1, 1.3: ``N) <offset ms> [<bus>] Rx|Tx <id> [-] <DLC> <bytes>`` with nothing after the
  bytes; TRC 2.0, 2.1: the ``$COLUMNS`` layout, types ``DT FD FB FE BI`` (CAN FD flags as PEAK
  defines them, :func:`canest.io.linechecks.flag_fix`);
- CSV (python-can's): ``<time>,0x<id>,<extended>,0,0,<DLC>,<base64 data>``.

A line is taken here only when it gives, field by field, what python-can's reader and canest's
checks (:mod:`canest.io.linechecks`) give for it: its time (python-can's arithmetic), ID, channel
(:mod:`canest.io.channels`), flags, and every data byte its DLC says. Runs of lines that carry no
frame (headers, comments, the events counted by kind) are counted here; every other line —
remote, error and CAN FD lines of ASC, remote and error lines of TRC, a line cut off, a bad
line — goes, with the run of such lines around it, through the reader of :mod:`canest.io.logfile`
(python-can's, the file's header replayed before it, its line numbers kept), so every rule of
docs/formats.md holds for them: lines counted by kind, error and overload frames counted, issues
naming their line, a last line without its newline.
"""
from __future__ import annotations

import binascii
import operator
import re
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Callable, Iterator, NamedTuple, Optional

import numpy as np

from ..frame import FrameBatch
from .candump import ParseResult
from .channels import FIRST, NO_CHANNEL_COLUMN, channel_name
from .compression import CompressedStreamError, open_read
from .csvcols import lengths_ok
from .linekinds import ERROR_FRAME, FRAME, line_kind
from .sources import open_error

_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.int64)
_PCAN_FD = {b"DT": (False, False, False), b"FD": (True, False, False), b"FB": (True, True, False),
            b"FE": (True, False, True), b"BI": (True, True, True)}
_DATA = rb"((?:[ \t]+[0-9A-Fa-f]{2})*)"      # tokens of two hex digits (a longer one fails the rest)
_EOL = rb"[ \t]*\r?$"
_HEXDIG = np.full(256, 255, np.int64)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEXDIG[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEXDIG[_c] = 10 + _i


class Spec(NamedTuple):
    """A format's fast line: the regular expression (its groups named ``t``, ``ch``, ``id``,
    ``x``, ``type``, ``len``, ``data``; the last alternative ``(.*)`` takes every other line) and
    how its fields read."""

    regex: re.Pattern
    groups: dict              # field -> group index in findall's tuples
    time: Callable            # float64 array of the time field -> times as python-can gives them
    channel: Callable         # the channel field (bytes) -> canest's name
    ext_by_length: bool       # TRC: an ID of more than 4 digits is extended; ASC: the ``x``
    length: str               # "asc": the DLC, its first min(8, len) bytes; "dlc"/"len": TRC's
    exact: bool               # every data token is one of the frame's (nothing after them)
    layout: tuple = ()        # the fields before the data, for runs of one layout (textcols)


def _spec(body: bytes, groups: tuple, **kw) -> Spec:
    rx = re.compile(rb"^(?:" + body + rb")$|^(.*)$", re.M)
    return Spec(rx, {g: i for i, g in enumerate(groups)}, **kw)


def asc_spec(header: str) -> Optional[Spec]:
    """ASC classic data frames (hex base): ``<time> <channel> <id>[x] Rx|Tx d <DLC> <bytes>…``,
    anything after the bytes (``Length = …``) as python-can leaves it."""
    if re.search(r"^\s*base\s+dec", header, re.I | re.M):
        return None
    body = (rb"[ \t]*(\d+\.\d+)[ \t]+(\d+)[ \t]+([0-9A-Fa-f]{1,8})(x?)[ \t]+(?:Rx|Tx)[ \t]+d[ \t]+"
            rb"([0-9A-Fa-f])(?![^ \t\r\n])" + _DATA + rb"(?:[ \t]+[^\r\n]*)?\r?")
    return _spec(body, ("t", "ch", "id", "x", "len", "data"), time=lambda t: t + 0.0,
                 channel=lambda c: channel_name(int(c) - 1, ".asc"), ext_by_length=False,
                 length="asc", exact=False, layout=("time", "chan", "idx", "dir", "d", "dlc1"))


def trc_spec(header: str) -> Optional[Spec]:
    """TRC 1.1, 1.3, 2.0, 2.1 data frames (CAN FD too in 2.x), nothing after the data bytes."""
    ver = re.search(r"^;\$FILEVERSION=(\S+)", header, re.M)
    start = re.search(r"^;\$STARTTIME=(\S+)", header, re.M)
    version = ver.group(1) if ver else ""
    if version not in ("1.1", "1.3", "2.0", "2.1") or start is None:
        return None
    t0 = (datetime(1899, 12, 30, tzinfo=timezone.utc) + timedelta(days=float(start.group(1)))).timestamp()
    kw = dict(time=lambda t: t / 1000 + t0, channel=lambda c: channel_name(int(c), ".trc"),
              ext_by_length=True, exact=True)
    sp, num, hexid = rb"[ \t]+", rb"(\d+\.\d*)", rb"([0-9A-Fa-f]{1,8})"
    if version == "1.1":
        body = rb"[ \t]*\d+\)" + sp + num + sp + rb"(?:Rx|Tx)" + sp + hexid + sp + rb"(\d)" + _DATA + _EOL
        return _spec(body, ("t", "id", "len", "data"), length="dlc",
                     layout=("seq)", "time", "dir", "id", "len"), **kw)
    if version == "1.3":
        body = (rb"[ \t]*\d+\)" + sp + num + sp + rb"(\d+)" + sp + rb"(?:Rx|Tx)" + sp + hexid + sp
                + rb"-" + sp + rb"(\d)" + _DATA + _EOL)
        return _spec(body, ("t", "ch", "id", "len", "data"), length="dlc",
                     layout=("seq)", "time", "chan", "dir", "id", "-", "len"), **kw)
    m = re.search(r"^;\$COLUMNS=(\S+)", header, re.M)
    cols = m.group(1).split(",") if m else []
    field = {"N": (rb"\d+", None), "O": (rb"(-?\d+\.\d*)", "t"), "T": (rb"(DT|FD|FB|FE|BI)", "type"),
             "B": (rb"(\d+)", "ch"), "I": (hexid, "id"), "d": (rb"(?:Rx|Tx)", None), "R": (rb"-", None),
             "L": (rb"(\d+)", "len"), "l": (rb"(\d+)", "len")}
    if not cols or cols[-1] != "D" or any(c not in field for c in cols[:-1]) or \
            not {"O", "T", "I"} <= set(cols) or ("L" in cols) == ("l" in cols):
        return None
    parts, groups = [], []
    for c in cols[:-1]:
        rx, g = field[c]
        parts.append(rx)
        if g:
            groups.append(g)
    body = rb"[ \t]*" + sp.join(parts) + _DATA + _EOL
    roles = {"N": "seq", "O": "time", "T": "type", "B": "chan", "I": "id", "d": "dir", "R": "-",
             "L": "len", "l": "len"}
    return _spec(body, tuple(groups) + ("data",), length="dlc" if "L" in cols else "len",
                 layout=tuple(roles[c] for c in cols[:-1]), **kw)


def csv_spec(header: str) -> Optional[Spec]:
    """python-can's CSV data frames: ``<time>,0x<id>,<extended>,0,0,<DLC>,<base64 data>``."""
    if header.strip() != "timestamp,arbitration_id,extended,remote,error,dlc,data":
        return None
    body = rb"(\d+\.\d*|\d+),(0x[0-9a-fA-F]{1,8}),([01]),0,0,(\d{1,2}),([A-Za-z0-9+/]*={0,2})\r?"
    return _spec(body, ("t", "id", "x", "len", "data"), time=lambda t: t, channel=lambda c: FIRST,
                 ext_by_length=False, length="csv", exact=True)


def _base64(texts) -> list:
    """Each payload decoded as python-can decodes it (None where it raises)."""
    try:
        return list(map(binascii.a2b_base64, texts))
    except binascii.Error:
        out = []
        for x in texts:
            try:
                out.append(binascii.a2b_base64(x))
            except binascii.Error:
                out.append(None)
        return out


SPECS = {".asc": asc_spec, ".trc": trc_spec, ".csv": csv_spec}


class Rows(NamedTuple):
    fast: np.ndarray          # bool per line: a frame read here
    batch: Optional[FrameBatch]   # the fast lines' frames, in order
    other: list               # each line's text (no newline) when it is not fast


def parse_lines(spec: Spec, chunk: bytes, first_line: int) -> Rows:
    """The lines of ``chunk`` (complete lines, each ending in a newline): which are fast frames,
    their frames as one batch, and the text of the others."""
    found = spec.regex.findall(chunk)
    if found and not found[-1][0] and chunk.endswith(b"\n"):
        found = found[:-1]                           # the empty match after the last newline
    g = spec.groups
    cols = list(zip(*found))
    fast = np.fromiter(map(bool, cols[g["t"]]), bool, len(found))
    other = list(cols[-1])                       # the text of every line that is not fast
    rows = np.flatnonzero(fast)
    if not len(rows):
        return Rows(fast, None, other)
    if len(rows) == len(fast):
        def col(name):
            return cols[g[name]]
    else:
        pick = operator.itemgetter(*rows.tolist())

        def col(name):
            got = pick(cols[g[name]])
            return got if len(rows) > 1 else (got,)

    t = spec.time(np.array(col("t")).astype(np.float64))
    ids = col("id")
    aid = np.array([int(x, 16) for x in ids], np.int64)
    ext = (np.array([len(x) > 4 for x in ids], bool) if spec.ext_by_length
           else np.array([x in (b"x", b"1") for x in col("x")], bool))
    fd = brs = esi = np.zeros(len(rows), bool)
    if "type" in g:
        flags = np.array([_PCAN_FD[x] for x in col("type")], bool).reshape(-1, 3)
        fd, brs, esi = flags[:, 0], flags[:, 1] & flags[:, 0], flags[:, 2] & flags[:, 0]
    data_txt = col("data")
    length = col("len")
    if spec.length == "csv":
        payload = _base64(data_txt)
        ntok = np.array([-1 if d is None else len(d) for d in payload], np.int64)
        flat = np.frombuffer(b"".join(d for d in payload if d is not None), np.uint8)
        flat = np.concatenate((flat, np.zeros(1, np.uint8)))     # rows with no payload index 0
        ntok_flat = np.maximum(ntok, 0)
        v = np.array([int(x) for x in length], np.int64)
        fd, ok = lengths_ok(ntok, v)         # no FD column: the length says it
        n = ntok_flat
        ntok = ntok_flat
        brs = esi = np.zeros(len(rows), bool)
    else:
        ntok = np.fromiter(map(len, map(bytes.split, data_txt)), np.int64, len(rows))
        flat = np.frombuffer(bytes.fromhex(b" ".join(data_txt).decode("ascii")), np.uint8)
    if spec.length == "csv":
        pass
    elif spec.length == "asc":
        n = np.minimum(8, _DLC2LEN[_HEXDIG[np.frombuffer(b"".join(length), np.uint8)]])
        ok = ntok >= n
    else:
        v = np.array([int(x) for x in length], np.int64)
        if spec.length == "dlc":
            n = np.where(fd, _DLC2LEN[np.minimum(v, 15)], v)
            ok = np.where(fd, v <= 15, v <= 8)
        else:
            n = v
            ok = np.where(fd, np.isin(v, _DLC2LEN), v <= 8)
        ok &= ntok == n
    ok &= aid <= np.where(ext, 0x1FFFFFFF, 0x7FF)
    if "ch" in g:
        names_of = {c: spec.channel(c) for c in set(col("ch"))}
        chan = [names_of[c] for c in col("ch")]
    else:
        chan = [spec.channel(b"1")] * len(rows)
    batch = _batch(t, chan, aid, ext, fd, brs, esi, n, ntok, flat, rows + first_line, ok)
    if not ok.all():                                 # not read here after all: python-can reads it
        lines = chunk.split(b"\n")
        for i in rows[~ok].tolist():
            fast[i] = False
            other[i] = lines[i]
        batch = batch.take(np.flatnonzero(ok))
    return Rows(fast, batch, other)


def parse_block(spec: Spec, chunk: bytes, first_line: int) -> Rows:
    """:func:`parse_lines`, the runs of lines of one layout taken as columns first
    (:mod:`canest.io.textcols`; CSV's lines by :mod:`canest.io.csvcols`)."""
    from . import csvcols, textcols

    arr = np.frombuffer(chunk, np.uint8)
    ends = np.flatnonzero(arr == 10)
    starts = np.concatenate(([0], ends[:-1] + 1))
    done = np.zeros(len(ends), bool)
    batches = []
    if spec.length == "csv":                   # the lines of python-can's form as columns
        got = csvcols.parse(arr, starts, ends, first_line)
        if got is not None:
            done[got[0]] = True
            batches.append(got[1])
    for idx, m in textcols.groups(arr, starts, ends) if spec.layout else ():
        for _pattern in range(8):          # the lines of each blank pattern (IDs of 2, 3, 8 digits)
            same = np.flatnonzero(textcols.same_blanks(m))
            f = textcols.parse_run(m[same], spec.layout, spec.length)
            if f is not None and f.ok.any():
                rows = idx[same[f.ok]]
                done[rows] = True
                batches.append(_fields_batch(spec, f, rows + first_line))
            left = np.ones(len(m), bool)
            left[same] = False
            if left.sum() < textcols.MIN_RUN:
                break
            idx, m = idx[left], m[left]
    if not done.any():
        return parse_lines(spec, chunk, first_line)
    fast = done.copy()
    other: list = [b""] * len(ends)
    rest = np.flatnonzero(~done)
    if len(rest):
        lines = chunk.split(b"\n")
        sub = parse_lines(spec, b"".join(lines[i] + b"\n" for i in rest.tolist()), 0)
        fast[rest] = sub.fast
        for i, o in zip(rest.tolist(), sub.other):
            other[i] = o
        if sub.batch is not None and len(sub.batch):
            sub.batch.source_rows = rest[sub.batch.source_rows] + first_line
            batches.append(sub.batch)
    batch = FrameBatch.concat(batches)
    batch = batch.take(np.argsort(batch.source_rows, kind="stable"))
    return Rows(fast, batch, other)


def _fields_batch(spec: Spec, f, linenos: np.ndarray) -> FrameBatch:
    ok = f.ok
    if f.chan is not None:
        vals, inv = np.unique(f.chan[ok], return_inverse=True)
        names = [spec.channel(int(v)) for v in vals.tolist()]
        ch = inv.astype(np.int16).ravel()
    else:
        names, ch = [spec.channel(1)], np.zeros(int(ok.sum()), np.int16)
    fd = f.fd[ok]
    n = f.n[ok]
    w = max(8, int(n.max(initial=0)))
    anyfd = bool(fd.any())
    return FrameBatch(spec.time(f.t[ok]), ch, names, f.aid[ok].astype(np.uint32), f.ext[ok], fd,
                      n.astype(np.uint8), np.ascontiguousarray(f.data[ok, :w]),
                      source_rows=linenos.astype(np.int64),
                      bitrate_switch=f.brs[ok] if anyfd else None,
                      error_state_indicator=f.esi[ok] if anyfd else None)


def _batch(t, chan, aid, ext, fd, brs, esi, n, ntok, flat, linenos, ok) -> FrameBatch:
    names = sorted(set(chan))
    idx = {c: i for i, c in enumerate(names)}
    ch = np.array([idx[c] for c in chan], np.int16)
    start = np.cumsum(ntok) - ntok
    nn = np.where(ok, n, 0)
    w = max(8, int(nn.max(initial=0)))
    data = np.zeros((len(n), w), np.uint8)
    r = np.repeat(np.arange(len(n)), nn)
    c = np.arange(int(nn.sum())) - np.repeat(np.cumsum(nn) - nn, nn)
    data[r, c] = flat[start[r] + c]
    anyfd = bool(fd[ok].any())
    b = FrameBatch(t, ch, names, aid.astype(np.uint32), ext, fd, n.astype(np.uint8), data,
                   source_rows=linenos.astype(np.int64), bitrate_switch=brs if anyfd else None,
                   error_state_indicator=esi if anyfd else None)
    return b


CHUNK = 4 << 20             # bytes of lines parsed at a time


def iter_text_fast(path, base: str, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """:class:`ParseResult` chunks of an ASC, TRC or CSV file (compressed too), in file order."""
    path = Path(path)
    try:
        fh = open_read(path)
    except OSError as e:
        yield open_error(path, e)
        return
    kind_of = line_kind(base)
    try:
        head: list[bytes] = []
        broken = None
        try:
            while True:                         # the header: the lines that carry nothing
                raw = fh.readline()
                if not raw:
                    break
                head.append(raw)
                if kind_of(raw.decode("utf-8", "replace"), len(head)) is not None:
                    break
        except CompressedStreamError as e:
            broken = e
        header = [(n + 1, r.decode("utf-8", "replace")) for n, r in enumerate(head[:-1])]
        spec = SPECS[base]("".join(t for _n, t in header))
        if spec is None and broken is None:
            from .logfile import _iter_text

            fh.close()
            yield from _iter_text(path, base, batch_size, progress)
            return
        # the line at which python-can's header parse ends (it takes that line along): ASC's
        # events line; for TRC a blank line (a run may start with a ";" comment line)
        if base != ".csv":
            end = "internal events logged\n" if base == ".asc" else "\n"
            header.append((header[-1][0] if header else 0, end))
        run = _Run(base, batch_size, progress, header)
        yield from run.read(fh, head, spec, broken)
    finally:
        fh.close()


class _Run:
    """Fast lines into batches; the runs of other lines through python-can's reader, in order."""

    def __init__(self, base: str, batch_size: int, progress, header: list):
        self.base, self.batch_size, self.progress, self.header = base, batch_size, progress, header
        self.fast: list[FrameBatch] = []
        self.n_fast = 0
        self.slow: list[bytes] = []
        self.slow_from = 1
        self.last_t: Optional[float] = None

    def read(self, fh, head: list, spec, broken) -> Iterator[ParseResult]:
        if broken is not None:
            head, rest = head, b""
        else:                                        # the first line after the header: a block's
            head, rest = head[:-1], head[-1] if head else b""
        for i, raw in enumerate(head):
            self._slow(i + 1, raw)
        lineno = len(head)                           # lines before ``rest``
        try:
            if broken is not None:
                raise broken
            while True:
                block = fh.read(CHUNK)
                if not block:
                    break
                buf = rest + block
                cut = buf.rfind(b"\n") + 1
                buf, rest = buf[:cut], buf[cut:]
                if buf:
                    yield from self._lines(spec, buf, lineno + 1)
                    lineno += buf.count(b"\n")
        except CompressedStreamError as e:
            yield from self._flush_fast()
            yield from self._slow_run()
            from .candump import LineIssue

            res = ParseResult(FrameBatch.empty())
            res.issues.append(LineIssue(lineno + 1, f"compressed stream is corrupt or cut off: {e}",
                                        t=self.last_t))
            yield res
            return
        if rest:                                     # a last line without its newline
            yield from self._flush_fast()
            self._slow(lineno + 1, rest)
        yield from self._flush_fast()
        yield from self._slow_run()

    def _lines(self, spec, buf: bytes, first: int) -> Iterator[ParseResult]:
        rows = parse_block(spec, buf, first)
        fast = rows.fast
        edges = np.flatnonzero(np.diff(fast.astype(np.int8))) + 1
        starts = [0] + edges.tolist()
        ends = edges.tolist() + [len(fast)]
        pos = np.cumsum(fast) - fast
        for a, b in zip(starts, ends):
            if fast[a]:
                if self.slow:
                    yield from self._flush_fast()
                    yield from self._slow_run()
                part = rows.batch.take(slice(int(pos[a]), int(pos[a]) + b - a))
                self.fast.append(part)
                self.n_fast += len(part)
                if self.n_fast >= self.batch_size:
                    yield from self._flush_fast()
            else:
                if not self.slow:
                    self.slow_from = first + a
                self.slow.extend(x + b"\n" for x in rows.other[a:b])

    def _slow(self, lineno: int, raw: bytes) -> None:
        if not self.slow:
            self.slow_from = lineno
        self.slow.append(raw)

    def _flush_fast(self) -> Iterator[ParseResult]:
        if not self.fast:
            return
        batch = FrameBatch.concat(self.fast) if len(self.fast) > 1 else self.fast[0]
        self.fast, self.n_fast = [], 0
        self.last_t = float(batch.timestamp[-1])
        if self.progress is not None:
            self.progress(None)
        res = ParseResult(batch)
        if self.base in NO_CHANNEL_COLUMN:
            res.unassigned = len(batch)              # every frame given can0 (the replay warns)
        yield res

    def _no_frames(self, first: int) -> Optional[dict]:
        """The counts by kind of the pending lines when none of them can give a frame, an error
        frame or an issue (complete UTF-8 lines that are headers, comments or counted events);
        None when python-can's reader must see them."""
        kinds: dict = {}
        kind_of = line_kind(self.base)
        for i, raw in enumerate(self.slow):
            if not raw.endswith(b"\n"):
                return None
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                return None
            kind = kind_of(text, first + i)
            if kind in (FRAME, ERROR_FRAME):
                return None
            if kind is not None and text.strip():
                kinds[kind] = kinds.get(kind, 0) + 1
        return kinds

    def _slow_run(self) -> Iterator[ParseResult]:
        if not self.slow:
            return
        import io

        first = self.slow_from
        header = self.header if first > 1 else []
        skipped = self._no_frames(first)
        if skipped is not None:               # lines that carry no frame: counted by kind here
            self.slow = []
            res = ParseResult(FrameBatch.empty())
            res.skipped = skipped
            yield res
            return
        from .logfile import text_lines

        buf = io.BytesIO(b"".join(self.slow))
        self.slow = []
        for res in text_lines(buf, self.base, self.batch_size, None, header, first - 1, self.last_t):
            if len(res.batch):
                self.last_t = float(res.batch.timestamp[-1])
            yield res
