"""Writing frames to a recording file, the format chosen by suffix from :data:`.formats.FORMATS`.

- ``.log``: candump's format, written directly for speed
  (``(1700000000.010000) can0 0B0#0011223344556677``; a CAN FD frame ``0B0##1…`` with its
  BRS/ESI flags nibble);
- ``.mcap``: canest's MCAP sink (:mod:`canest.io.mcap`, the ``/can/frame_batches`` channel), with
  messages of other topics beside the frames if given;
- ``.db``: python-can's SQLite layout (``can.SqliteReader`` reads it), written here;
- every other suffix (``.asc``, ``.blf``, ``.csv``, ``.mf4``, ``.trc``, …): python-can's writer of
  the suffix (``can.Logger``), each frame a ``can.Message`` with its FD, BRS and ESI flags; for
  ``.trc`` python-can's TRC 2.1 writer with CAN FD lines (:mod:`canest.io.trcwriter`).

A text format may be compressed, ``.gz`` or ``.zst`` after its suffix
(:mod:`canest.io.compression`: the same frames give the same bytes). The SQLite layout has no FD
flag column: a frame of more than 8 bytes is read back as CAN FD, BRS and ESI are lost.
"""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Iterable, NamedTuple, Optional

from ..frame import FrameBatch
from .candump import CANFD_BRS, CANFD_ESI
from .compression import open_write
from .formats import FORMATS, base_suffix, check_compression

MCAP_FRAMES_PER_CHUNK = 8192     # ~10 s of a car's frames, then the other topics up to their time


class TopicMessage(NamedTuple):
    """A JSON message of another topic, written into an MCAP beside the frames."""

    topic: str
    schema: str
    t: float
    payload: dict
    schema_json: Optional[dict] = None


def write_log(path: Path, batch: FrameBatch, head: Iterable[TopicMessage] = (),
              messages: Iterable[TopicMessage] = ()) -> None:
    """Write ``batch`` in the format of ``path``'s suffix.

    For ``.mcap`` only (ignored otherwise): ``head`` is written before the frames, ``messages``
    (in time order) among them, each after the chunk of frames that reaches its time."""
    path = Path(path)
    check_compression(path, writing=True)
    fmt = FORMATS.get(base_suffix(path)[0])
    writer = fmt.writer if fmt is not None else "python-can"
    if writer == "candump":
        write_text(path, _candump_text(batch))
    elif writer == "mcap":
        _write_mcap(path, batch, head, messages)
    elif writer == "sqlite":
        _write_sqlite(path, batch)
    else:
        _write_python_can(path, batch)


def _candump_text(b: FrameBatch) -> str:
    hexdata = [bytes(row[:n]).hex().upper() for row, n in zip(b.data, b.dlc)]
    names = [b.channels[c] for c in b.channel.tolist()]
    brs, esi = b.fd_flags()
    # "#" for a classic frame, "##" and the flags nibble for a CAN FD one
    sep = ["#" if not f else f"##{CANFD_BRS * x | CANFD_ESI * y:X}"
           for f, x, y in zip(b.is_fd.tolist(), brs.tolist(), esi.tolist())]
    out = io.StringIO()
    for ti, ch, i, e, s, h in zip(b.timestamp.tolist(), names, b.arbitration_id.tolist(),
                                  b.is_extended.tolist(), sep, hexdata):
        out.write(f"({ti:.6f}) {ch} {i:08X}{s}{h}\n" if e else f"({ti:.6f}) {ch} {i:03X}{s}{h}\n")
    return out.getvalue()


def write_text(path: Path, text: str) -> None:
    """ASCII text into ``path``, compressed by its suffix (``.gz``, ``.zst``) or plain."""
    with open_write(path) as fh:
        fh.write(text.encode("ascii"))


def _write_mcap(path: Path, batch: FrameBatch, head: Iterable[TopicMessage],
                messages: Iterable[TopicMessage]) -> None:
    from .mcap import McapSink

    t = batch.timestamp
    step = MCAP_FRAMES_PER_CHUNK
    pending = iter(messages)
    nxt = next(pending, None)
    with McapSink(path) as sink:
        for m in head:
            sink.write_message(m.topic, m.schema, m.t, m.payload, schema_json=m.schema_json)
        for a in range(0, len(t), step):
            sink.write_frames(batch.take(slice(a, a + step)))
            t_end = float(t[a + step - 1]) if a + step < len(t) else math.inf
            while nxt is not None and nxt.t <= t_end:
                sink.write_message(nxt.topic, nxt.schema, nxt.t, nxt.payload, schema_json=nxt.schema_json)
                nxt = next(pending, None)
        while nxt is not None:          # no frames at all
            sink.write_message(nxt.topic, nxt.schema, nxt.t, nxt.payload, schema_json=nxt.schema_json)
            nxt = next(pending, None)


def _write_sqlite(path: Path, b: FrameBatch) -> None:
    """python-can's SQLite layout (``can.SqliteReader`` reads it). Written here because
    python-can 4.6's ``SqliteWriter`` stops after its first 500-message batch when ``stop()``
    comes while its queue is still full (1524 frames in, 501 in the file)."""
    import sqlite3

    if path.exists():
        path.unlink()
    con = sqlite3.connect(path)
    try:
        con.execute("CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
                    "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)")
        con.executemany("INSERT INTO messages VALUES (?, ?, ?, 0, 0, ?, ?)",
                        ((ti, i, int(e), n, bytes(row[:n])) for ti, i, e, n, row in
                         zip(b.timestamp.tolist(), b.arbitration_id.tolist(), b.is_extended.tolist(),
                             b.dlc.tolist(), b.data)))
        con.commit()
    finally:
        con.close()


def _python_can_writer(path: Path):
    """python-can's writer of ``path``'s suffix (for ``.trc`` the one of
    :mod:`canest.io.trcwriter`, which writes CAN FD frames too); a compressed text format writes
    into :func:`~canest.io.compression.open_write` (python-can itself knows ``.gz`` only)."""
    import can
    from can.io.logger import MESSAGE_WRITERS

    from .trcwriter import TRCWriter

    base, comp = base_suffix(path)
    cls = TRCWriter if base == ".trc" else MESSAGE_WRITERS.get(base)
    if not comp:
        return cls(str(path)) if cls is TRCWriter else can.Logger(str(path))
    return cls(file=io.TextIOWrapper(open_write(path), encoding="utf-8"))


def _write_python_can(path: Path, b: FrameBatch) -> None:
    import can

    names = [b.channels[c] for c in b.channel.tolist()]
    brs, esi = b.fd_flags()
    with _python_can_writer(path) as logger:
        for ti, ch, i, e, fd, n, row, x, y in zip(b.timestamp.tolist(), names, b.arbitration_id.tolist(),
                                                  b.is_extended.tolist(), b.is_fd.tolist(), b.dlc.tolist(),
                                                  b.data, brs.tolist(), esi.tolist()):
            logger.on_message_received(can.Message(timestamp=ti, arbitration_id=i, is_extended_id=e,
                                                   is_fd=fd, bitrate_switch=fd and x,
                                                   error_state_indicator=fd and y, dlc=n,
                                                   data=bytes(row[:n]), channel=ch))
