"""The recording formats canest reads and writes, by file suffix: one table for both directions
(python-can's ``MESSAGE_READERS`` and ``MESSAGE_WRITERS`` side by side).

The suffix is the last one of the file name, or the one before a ``.gz``. A reader or writer
named ``"python-can"`` is python-can's own for that suffix (:mod:`canest.io.logfile` reads through
it; :func:`canest.io.writers.write_log` writes through ``can.Logger``); the others are canest's.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple


class Format(NamedTuple):
    reader: str     # "candump" (python-can's reader when the lines are not candump's), "mcap", "python-can"
    writer: str     # "candump", "mcap", "sqlite", "python-can"
    text: bool      # read line by line; a ``.gz`` of it is read and written through gzip


FORMATS: dict[str, Format] = {
    ".asc": Format("python-can", "python-can", True),
    ".blf": Format("python-can", "python-can", False),
    ".csv": Format("python-can", "python-can", True),
    # python-can 4.6's SqliteWriter drops messages (see canest.io.writers): canest writes the layout
    ".db": Format("python-can", "sqlite", False),
    ".log": Format("candump", "candump", True),
    ".mf4": Format("python-can", "python-can", False),
    ".trc": Format("python-can", "python-can", True),
    ".mcap": Format("mcap", "mcap", False),
}
"""Every suffix canest reads. Writing, a suffix not in the table (``.txt``, say), or a ``.gz`` of
a format that is not text, goes to python-can's ``can.Logger``, which writes it or says it cannot."""

SUPPORTED = tuple(FORMATS)
TEXT_SUFFIXES = tuple(s for s, f in FORMATS.items() if f.text)


def base_suffix(path: Path) -> tuple[str, bool]:
    """(the format's suffix, lower case; whether the name ends in ``.gz`` after it)."""
    s = [x.lower() for x in Path(path).suffixes]
    if len(s) >= 2 and s[-1] == ".gz":
        return s[-2], True
    return (s[-1] if s else ""), False
