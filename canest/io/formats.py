"""The recording formats canest reads and writes, by file suffix: one table for both directions
(python-can's ``MESSAGE_READERS`` and ``MESSAGE_WRITERS`` side by side).

The suffix is the last one of the file name, or the one before a compression's (``.gz``,
``.zst``: :mod:`canest.io.compression`, for the text formats). A reader or writer
named ``"python-can"`` is python-can's own for that suffix (:mod:`canest.io.logfile` reads through
it; :func:`canest.io.writers.write_log` writes through ``can.Logger``); the others are canest's.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from .compression import split_suffix


class Format(NamedTuple):
    reader: str     # "candump" (python-can's reader when the lines are not candump's), "blf", "mcap", "mf4", "sqlite", "python-can"
    writer: str     # "candump", "mcap", "sqlite", "python-can"
    text: bool      # read line by line; a ``.gz`` / ``.zst`` of it is read and written (compression)
    fd_flags: bool  # keeps CAN FD's BRS and ESI flags (canest's reader and writer of the suffix)


FORMATS: dict[str, Format] = {
    ".asc": Format("python-can", "python-can", True, True),
    ".blf": Format("blf", "python-can", False, True),      # numpy over the containers (canest.io.blf)
    ".csv": Format("python-can", "python-can", True, False),
    # python-can 4.6's SqliteWriter drops messages (see canest.io.writers): canest writes the layout
    ".db": Format("sqlite", "sqlite", False, False),        # a query per rowid range, by columns (canest.io.sqlite)
    ".log": Format("candump", "candump", True, True),
    ".mf4": Format("mf4", "python-can", False, True),      # asammdf's arrays (canest.io.mf4)
    # written by python-can's TRCWriter with CAN FD lines (canest.io.trcwriter)
    ".trc": Format("python-can", "python-can", True, True),
    ".mcap": Format("mcap", "mcap", False, True),
}
"""Every suffix canest reads. Writing, a suffix not in the table (``.txt``, say) goes to
python-can's ``can.Logger``, which writes it or says it cannot."""

SUPPORTED = tuple(FORMATS)
TEXT_SUFFIXES = tuple(s for s, f in FORMATS.items() if f.text)


def base_suffix(path: Path) -> tuple[str, str]:
    """(the format's suffix, lower case; the compression's suffix after it, ``""`` for none)."""
    return split_suffix(path)


def check_compression(path: Path, writing: bool = False) -> None:
    """:class:`~canest.errors.InputError` when ``path``'s compression cannot be used here: a
    ``.zst`` of a format that is not text (a binary format seeks in its file or compresses inside
    it), writing a ``.gz`` of one, or a ``.zst`` without the zstandard package. (python-can reads a
    ``.gz`` of its binary formats itself.)"""
    from ..errors import InputError
    from .compression import require

    base, comp = split_suffix(path)
    if comp and base not in TEXT_SUFFIXES and (writing or comp != ".gz"):
        raise InputError(f"{path}: {comp} compression applies to the text formats only "
                         f"({' '.join(TEXT_SUFFIXES)})")
    require(path)
