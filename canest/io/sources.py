"""Sources: anything that yields timestamped frames. Chosen by file suffix, like python-can's LogReader.

- ``.log`` / ``.log.gz`` in candump format: canest's vectorized reader (:mod:`canest.io.candump`);
- ``.mcap``: raw frames written by canest (:mod:`canest.io.mcap`);
- every other format python-can reads (``.asc .blf .csv .db .mf4 .trc``, ``.gz`` of text formats).

Live buses are in :mod:`canest.io.live`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

from ..errors import InputError
from .candump import ParseResult, iter_candump, sniff_candump
from .logfile import PYTHON_CAN_SUFFIXES, iter_python_can
from .mcap import iter_mcap_frames

SUPPORTED = PYTHON_CAN_SUFFIXES + (".mcap",)


def recording_kind(path: Path) -> str:
    name = path.name.lower()
    suffixes = [s.lower() for s in path.suffixes]
    base = suffixes[-2] if suffixes and suffixes[-1] == ".gz" and len(suffixes) >= 2 else (suffixes[-1] if suffixes else "")
    if base == ".mcap":
        return "mcap"
    if base == ".log" and sniff_candump(path):
        return "candump"
    if base in PYTHON_CAN_SUFFIXES:
        return "python-can"
    raise InputError(f"{path}: unknown recording format {''.join(path.suffixes[-2:]) or '(no suffix)'} "
                     f"(supported: {', '.join(SUPPORTED)}, and .gz of the text formats)")


def iter_recording(path, progress=None) -> Iterator[ParseResult]:
    """Yield :class:`ParseResult` chunks (frames + issues) of a recording file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: recording not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a recording file")
    kind = recording_kind(p)
    if kind == "candump":
        return iter_candump(p, progress=progress)
    if kind == "mcap":
        return iter_mcap_frames(p, progress=progress)
    return iter_python_can(p, progress=progress)
