"""Recordings through python-can's readers: every format python-can reads, chosen by suffix.

``.asc .blf .csv .db .log .mf4 .trc`` (and ``.gz`` / ``.zst`` of the text ones). python-can parses;
canest makes its failures visible and bounded:

- **Text formats** (ASC, CSV, TRC, python-can's ``.log``) are fed to the reader one line at a
  time. A line that is not UTF-8, that the reader raises on, or that looks like a frame but gives
  none (a cut-off ASC line, a TRC line python-can warns about) is an issue naming its line; the
  reader is then restarted after that line with the file's header lines replayed (ASC base and
  date, CSV column line, TRC version and columns), so every good frame before *and after* a bad
  line is read.
- **BLF**: each container is checked before python-can parses it (its zlib stream must end
  and inflate to the declared size: python-can does not check, and a damaged container can give
  wrong bytes silently); a damaged one is an issue at its byte offset and reading goes on at the
  next object header; a file cut off is reported with the offsets and keeps the frames up to
  the cut.
- **Every format**: a frame whose DLC disagrees with its data length, or with a non-finite
  timestamp, is an issue, not a frame (python-can builds such messages without checking).
- **CAN FD flags**: BRS and ESI as python-can reads them, except TRC 2.x, where the line's type
  is read as PEAK's format description defines it (``FB`` BRS, ``FE`` ESI, ``BI`` both; python-can
  4.6 reads ``FE`` as BRS and ESI and ``BI`` as ESI alone).
"""
from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Callable, Iterator, Optional

import can

from ..frame import Frame, FrameBatch
from .blf_containers import CheckedBLF
from .candump import LineIssue, ParseResult
from .channels import NO_CHANNEL_COLUMN, channel_name
from .compression import CompressedStreamError, open_read
from .formats import TEXT_SUFFIXES, base_suffix
from .linechecks import bad_frame, flag_fix, line_check
from .linekinds import ERROR_FRAME, FRAME, line_kind
from .sources import MAX_ISSUES, open_error

log = logging.getLogger(__name__)



class _Collector:
    """Frames, counts and issues into ParseResult chunks of ``batch_size`` frames.

    Remote and error frames are counted and kept in ``other_frames`` (flags set); lines that
    carry no frame are counted by kind; each issue gets the time of the frame before it (or of
    its own frame when python-can built one)."""

    def __init__(self, batch_size: int, progress, base: str = ""):
        self.batch_size, self.progress, self.base = batch_size, progress, base
        self.frames: list[Frame] = []
        self.others: list[Frame] = []
        self.issues: list[LineIssue] = []
        self.skipped: dict[str, int] = {}
        self.remote = self.errors = 0
        self.n = 0
        self.n_issues = 0
        self.unassigned = 0
        self.no_channel = base in NO_CHANNEL_COLUMN
        self.last_t: Optional[float] = None
        self.pending_t: list[LineIssue] = []     # issues before the first frame: its time

    def _frame(self, msg: can.Message) -> Frame:
        return Frame.from_can_message(msg, channel_name(msg.channel, self.base))

    def add(self, msg: can.Message, where: int, unit: str = "line") -> Optional[ParseResult]:
        if msg.is_remote_frame or msg.is_error_frame:
            if msg.is_remote_frame:
                self.remote += 1
            else:
                self.errors += 1
            if math.isfinite(msg.timestamp):
                self.others.append(self._frame(msg))
        else:
            if self.no_channel and not msg.is_fd and len(msg.data) > 8:
                msg.is_fd = True          # CSV/SQLite keep no FD flag: the length says it
            why = bad_frame(msg)
            if why is not None:
                self.issue(where, f"not a valid frame: {why}", unit=unit,
                           t=msg.timestamp if math.isfinite(msg.timestamp) else None)
            else:
                if msg.dlc != len(msg.data) and not msg.is_fd:
                    msg.dlc = len(msg.data)            # classic DLC 9..15: 8 data bytes
                self.frames.append(self._frame(msg))
                self.n += 1
                self.unassigned += self.no_channel or msg.channel is None
                self.last_t = msg.timestamp
                for iss in self.pending_t:
                    iss.t = msg.timestamp
                self.pending_t = []
        if len(self.frames) >= self.batch_size:
            if self.progress is not None:
                self.progress(None)
            return self.take()
        return None

    def skip(self, kind: str) -> None:
        if kind == ERROR_FRAME:
            self.errors += 1
        else:
            self.skipped[kind] = self.skipped.get(kind, 0) + 1

    def issue(self, where: int, message: str, text: str = "", unit: str = "line",
              t: Optional[float] = None) -> None:
        self.n_issues += 1
        iss = LineIssue(where, message, text, unit, t if t is not None else self.last_t)
        if iss.t is None:
            self.pending_t.append(iss)
        self.issues.append(iss)

    def take(self) -> ParseResult:
        res = ParseResult(FrameBatch.from_frames(self.frames) if self.frames else FrameBatch.empty())
        res.issues, res.remote_frames, res.error_frames = self.issues, self.remote, self.errors
        res.skipped, res.other_frames, res.unassigned = self.skipped, self.others, self.unassigned
        self.frames, self.issues, self.remote, self.errors = [], [], 0, 0
        self.skipped, self.others, self.unassigned = {}, [], 0
        return res


def iter_python_can(path: Path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    path = Path(path)
    base, comp = base_suffix(path)
    if base in (".asc", ".trc", ".csv"):
        from .textfast import iter_text_fast

        return iter_text_fast(path, base, batch_size, progress)
    if base in TEXT_SUFFIXES:
        return _iter_text(path, base, batch_size, progress)
    if base == ".blf" and not comp:
        return _iter_blf(path, batch_size, progress)
    return _iter_generic(path, batch_size, progress)


def python_can_fallback(path: Path, batch_size: int, progress, why: str) -> Iterator[ParseResult]:
    """The file through python-can's reader, message by message, with a note saying so."""
    note = f"read through python-can's reader, not canest's array reader ({why})"[:300]
    first = True
    for res in iter_python_can(path, batch_size=batch_size, progress=progress):
        if first:
            res.notes.append(note)
            first = False
        yield res


# ---- generic (SQLite, MF4, and anything else python-can reads) ------------------------------
def _iter_generic(path: Path, batch_size: int, progress) -> Iterator[ParseResult]:
    try:
        reader = can.LogReader(str(path))
    except Exception as e:  # python-can raises various types on a broken header
        yield open_error(path, e)
        return
    col = _Collector(batch_size, progress, base_suffix(path)[0])
    it = iter(reader)
    try:
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as e:
                col.issue(col.n + 1, f"recording is truncated or corrupt after frame {col.n}: "
                          f"{type(e).__name__}: {e}", unit="frame")
                break
            out = col.add(msg, col.n + 1, unit="frame")
            if out is not None:
                yield out
    finally:
        try:
            reader.stop()
        except Exception:  # pragma: no cover - best effort close
            pass
    yield col.take()


# ---- text formats ---------------------------------------------------------------------------
_READERS: dict[str, Callable] = {".asc": can.ASCReader, ".csv": can.CSVReader, ".trc": can.TRCReader,
                                 ".log": can.CanutilsLogReader}


class _Lines:
    """A text file for python-can's readers, one line at a time: counts lines, decodes each
    on its own (a bad byte spoils one line, not a buffer), replays header lines on a restart."""

    def __init__(self, fh, replay: list[tuple[int, str]], lineno: int, col: _Collector,
                 kind_of: Callable[[str, int], Optional[str]]):
        self.fh, self.replay, self.lineno, self.col = fh, list(replay), lineno, col
        self.kind_of = kind_of                # (text, line number) -> what the line is (linekinds)
        self.cur = 0                        # line number of the line handed out last
        self.cur_text = ""
        self.cur_gave_frame = True
        self.cur_replayed = False
        self.cur_complete = True
        self.fed: list[tuple[int, str]] = []
        self.closed = False

    def _done_with_current(self) -> None:
        if not self.cur_gave_frame and not self.cur_replayed and self.cur_text.strip():
            kind = self.kind_of(self.cur_text, self.cur)
            if kind == FRAME or (kind is None and not self.cur_complete):
                why = ("the file ends inside this line (cut off?)" if not self.cur_complete
                       else "line looks like a frame but the reader skipped it")
                self.col.issue(self.cur, why, self.cur_text.strip())
            elif kind is not None:
                self.col.skip(kind)
        self.cur_gave_frame = True

    def __iter__(self):
        return self

    def __next__(self) -> str:
        self._done_with_current()
        if self.replay:
            self.cur, self.cur_text = self.replay.pop(0)
            self.cur_replayed = True
            self.fed.append((self.cur, self.cur_text))
            return self.cur_text
        while True:
            raw = self.fh.readline()
            if not raw:
                raise StopIteration
            self.lineno += 1
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                self.col.issue(self.lineno, f"not UTF-8 text ({e.reason} at column {e.start + 1})",
                               raw.decode("utf-8", "replace").strip())
                continue
            self.cur, self.cur_text, self.cur_gave_frame, self.cur_replayed = self.lineno, text, False, False
            self.cur_complete = text.endswith("\n")
            self.fed.append((self.cur, text))
            return text

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def read(self, n: int = -1) -> str:            # pragma: no cover - the readers iterate lines
        return "".join(iter(self))

    def close(self) -> None:
        self.closed = True


class _PythonCanWarnings(logging.Handler):
    """python-can's readers log (not raise) some skipped lines and objects: while a file is read,
    each such warning becomes an issue through ``on_warning(message)`` instead of stderr noise."""

    def __init__(self, on_warning: Callable[[str], None]):
        super().__init__(logging.WARNING)
        self.on_warning = on_warning
        self.log = logging.getLogger("can.io")
        self.propagate = True

    def emit(self, record: logging.LogRecord) -> None:
        self.on_warning(f"python-can: {record.getMessage()}"[:200])

    def __enter__(self):
        self.log.addHandler(self)
        self.propagate, self.log.propagate = self.log.propagate, False
        return self

    def __exit__(self, *exc):
        self.log.removeHandler(self)
        self.log.propagate = self.propagate


def _text_warning(ref: list) -> Callable[[str], None]:
    def on_warning(message: str) -> None:
        lines = ref[0]
        if lines is not None and lines.cur > 0 and lines.cur_text.strip():
            lines.col.issue(lines.cur, message)
            lines.cur_gave_frame = True
    return on_warning


def _iter_text(path: Path, base: str, batch_size: int, progress) -> Iterator[ParseResult]:
    try:
        fh = open_read(path)
    except OSError as e:
        yield open_error(path, e)
        return
    try:
        yield from text_lines(fh, base, batch_size, progress)
    finally:
        fh.close()


def text_lines(fh, base: str, batch_size: int, progress, header: Optional[list] = None,
               lineno: int = 0, last_t: Optional[float] = None) -> Iterator[ParseResult]:
    """The lines of ``fh`` (binary, read with ``readline``) through python-can's reader of
    ``base``: ``header`` — (line number, text) lines replayed first (a file's header, when
    ``fh`` holds lines from inside it) —, ``lineno`` the number of the line before ``fh``'s
    first, ``last_t`` the time of the frame before it."""
    make = _READERS[base]
    col = _Collector(batch_size, progress, base)
    col.last_t = last_t
    kind_of = line_kind(base)
    header = list(header or [])           # the lines before the first frame, replayed on a restart
    header_done = False
    ref: list = [None]
    last_fail = None
    check = fix = None
    warnings = _PythonCanWarnings(_text_warning(ref))
    try:
        warnings.__enter__()
        while True:
            lines = _Lines(fh, header, lineno, col, kind_of)
            ref[0] = lines
            try:
                for msg in make(lines):
                    if not header_done:
                        header, header_done = lines.fed[:-1], True
                    lines.cur_gave_frame = True
                    if check is None:
                        head_text = "".join(t for _n, t in header)
                        check, fix = line_check(base, head_text), flag_fix(base, head_text)
                    why = check(lines.cur_text, msg)
                    if why is not None:
                        col.issue(lines.cur, f"not a valid frame: {why}", lines.cur_text.strip())
                        continue
                    if fix is not None:
                        fix(lines.cur_text, msg)
                    # a last line without its newline is a frame when it parses completely:
                    # every field, and as many data bytes as the DLC says (checked in add)
                    out = col.add(msg, lines.cur)
                    if out is not None:
                        yield out
                lines._done_with_current()
                break
            except CompressedStreamError as e:
                col.issue(lines.lineno + 1, f"compressed stream is corrupt or cut off: {e}")
                break
            except Exception as e:  # python-can raises whatever its parsing hits
                bad = lines.cur
                col.issue(bad, f"{make.__name__}: {type(e).__name__}: {e}"[:200], lines.cur_text.strip())
                lines.cur_gave_frame = True
                # restart after the bad line, with the header lines (less the bad one) replayed
                header = [x for x in (header if header_done else lines.fed) if x[0] != bad]
                state = (lines.lineno, len(header))
                if state == last_fail or col.n_issues > MAX_ISSUES:
                    col.issue(bad, "giving up on the rest of this file")
                    break
                last_fail, lineno = state, lines.lineno
            finally:
                ref[0] = None
    finally:
        warnings.__exit__()
    yield col.take()


# ---- BLF ------------------------------------------------------------------------------------
def _iter_blf(path: Path, batch_size: int, progress) -> Iterator[ParseResult]:
    import struct

    size = os.path.getsize(path)
    col = _Collector(batch_size, progress, ".blf")
    try:
        fh = open(path, "rb")
        head = fh.read(144)
        sig, header_size = struct.unpack_from("<4sL", head) if len(head) >= 8 else (b"", 0)
        if sig != b"LOGG" or not 8 <= header_size <= size:
            raise ValueError(f"not a BLF file (signature {sig!r}, header size {header_size})")
        declared_size = struct.unpack_from("<Q", head, 16)[0] if len(head) >= 24 else 0
        src = CheckedBLF(fh, size, header_size, col)
        reader = can.BLFReader(src)
    except Exception as e:
        yield open_error(path, e)
        return

    warnings = _PythonCanWarnings(lambda message: col.issue(src.at, message, unit="byte"))
    try:
        warnings.__enter__()
        while True:
            try:
                for msg in reader:
                    out = col.add(msg, src.at, unit="byte")
                    if out is not None:
                        yield out
            except Exception as e:  # what the checks above did not catch: stop here, say where
                col.issue(src.at, f"BLF object at this offset is damaged: {type(e).__name__}: {e}"[:200],
                          unit="byte")
                break
            if not src.gap or col.n_issues > MAX_ISSUES:
                break
            src.restart()
            reader = can.BLFReader(src)
        if declared_size > size and not any("truncated" in i.message for i in col.issues):
            col.issue(size, f"file is truncated: its header says {declared_size} bytes, it has {size}",
                      unit="byte")
    finally:
        warnings.__exit__()
        fh.close()
    yield col.take()
