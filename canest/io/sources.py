"""Sources: anything that yields timestamped frames. Chosen by file suffix from the table of
formats (:data:`canest.io.formats.FORMATS`), like python-can's LogReader.

- ``.log`` in candump format: canest's vectorized reader (:mod:`canest.io.candump`);
- ``.mcap``: raw frames written by canest (:mod:`canest.io.mcap`);
- ``.blf``: the containers' objects parsed with numpy (:mod:`canest.io.blf`);
- ``.db``: python-can's SQLite table by columns (:mod:`canest.io.sqlite`);
- ``.mf4``: asammdf's arrays of the CAN bus logging groups (:mod:`canest.io.mf4`);
- ``.asc .trc .csv``: blocks of lines as columns, python-can's reader for the lines it leaves
  (:mod:`canest.io.textfast`);
- a ``.blf.gz``, a candump-suffixed file in another format: python-can's readers
  (:mod:`canest.io.logfile`).

Each array reader hands a file it cannot follow to python-can's reader, with a note.

A text format may be compressed (``.log.gz``, ``.asc.zst``): :mod:`canest.io.compression`.

Live buses are in :mod:`canest.io.live`; writing a recording in :mod:`canest.io.writers`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

from ..errors import InputError
from ..frame import FrameBatch
from .candump import LineIssue, ParseResult, iter_candump, sniff_candump
from .formats import FORMATS, SUPPORTED, base_suffix, check_compression


def recording_kind(path: Path) -> str:
    """``"blf"``, ``"candump"``, ``"mcap"``, ``"mf4"``, ``"sqlite"`` or ``"python-can"``: the reader of ``path`` (FORMATS)."""
    fmt = FORMATS.get(base_suffix(path)[0])
    if fmt is not None:
        check_compression(path)
        return "python-can" if fmt.reader == "candump" and not sniff_candump(path) else fmt.reader
    raise InputError(f"{path}: unknown recording format {''.join(path.suffixes[-2:]) or '(no suffix)'} "
                     f"(supported: {', '.join(SUPPORTED)}, and .gz or .zst of the text formats)")
MAX_ISSUES = 10_000          # a file of nothing but garbage still ends (each issue costs a restart)


def open_error(path: Path, e: Exception) -> ParseResult:
    """The one result of a recording its reader cannot open: an issue saying why (for an
    ImportError, the extra to install)."""
    res = ParseResult(FrameBatch.empty())
    if isinstance(e, ImportError):
        hint = f"{path}: cannot read this format: {e}"
        if path.suffix.lower() == ".mf4":
            hint += " (install the mf4 extra: pip install 'canest[mf4]')"
        res.issues.append(LineIssue(0, hint))
    else:
        res.issues.append(LineIssue(0, f"cannot open as {path.suffix} recording: {type(e).__name__}: {e}"))
    return res

def coalesce(results: Iterator[ParseResult], min_frames: int) -> Iterator[ParseResult]:
    """Merge consecutive chunks until each holds at least ``min_frames`` frames (the batched
    decoder's per-message overhead is then paid once per large batch, not per read chunk)."""
    from ..frame import FrameBatch

    pend: list[ParseResult] = []
    n = 0
    for r in results:
        pend.append(r)
        n += len(r.batch)
        if n >= min_frames or r.issues or r.notes:
            yield _merge(pend)
            pend, n = [], 0
    if pend:
        yield _merge(pend)


def _merge(parts: list[ParseResult]) -> ParseResult:
    from ..frame import FrameBatch

    if len(parts) == 1:
        return parts[0]
    out = ParseResult(FrameBatch.concat([p.batch for p in parts]))
    for p in parts:
        out.issues += p.issues
        out.remote_frames += p.remote_frames
        out.error_frames += p.error_frames
        out.lines += p.lines
        out.unassigned += p.unassigned
        out.other_frames += p.other_frames
        out.notes += p.notes
        for k, v in p.skipped.items():
            out.skipped[k] = out.skipped.get(k, 0) + v
    return out


def iter_recording(path, progress=None, min_batch: int = 0) -> Iterator[ParseResult]:
    """Yield :class:`ParseResult` chunks (frames + issues) of a recording file.

    ``min_batch``: merge read chunks into batches of at least this many frames."""
    it = _iter_recording(path, progress)
    return coalesce(it, min_batch) if min_batch > 0 else it


def _iter_recording(path, progress=None) -> Iterator[ParseResult]:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: recording not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a recording file")
    kind = recording_kind(p)
    if kind == "candump":
        return iter_candump(p, progress=progress)
    # the other readers are imported for their formats only: python-can's ``can.io`` loads its MF4
    # reader, and with it asammdf and pandas when installed, on ``import can``
    if kind == "mcap":
        from .mcap import iter_mcap_frames

        return iter_mcap_frames(p, progress=progress)
    base = base_suffix(p)[0]
    if kind == "python-can" and base in (".asc", ".trc", ".csv"):
        from .textfast import iter_text_fast

        return iter_text_fast(p, base, progress=progress)
    if kind == "blf" and not base_suffix(p)[1]:        # python-can reads a .blf.gz itself
        from .blf import iter_blf

        return iter_blf(p, progress=progress)
    if kind == "sqlite":
        from .sqlite import iter_sqlite

        return iter_sqlite(p, progress=progress)
    if kind == "mf4":
        from .mf4 import iter_mf4

        return iter_mf4(p, progress=progress)
    from .logfile import iter_python_can

    return iter_python_can(p, progress=progress)
