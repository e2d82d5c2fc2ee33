"""Writing frames to a recording file, the format chosen by suffix from :data:`.formats.FORMATS`.

- ``.log`` / ``.log.gz``: candump's format, written directly for speed
  (``(1700000000.010000) can0 0B0#0011223344556677``); the gzip header holds no time stamp or
  name, so the same frames give the same bytes;
- ``.mcap``: canest's MCAP sink (:mod:`canest.io.mcap`, the ``/can/frames`` channel), with
  messages of other topics beside the frames if given;
- ``.db``: python-can's SQLite layout (``can.SqliteReader`` reads it), written here;
- every other suffix (``.asc``, ``.blf``, ``.csv``, ``.mf4``, ``.trc``, ``.gz`` of the text
  ones, …): python-can's ``can.Logger``.

``FrameBatch.is_fd`` reaches python-can's writers and the MCAP; the candump and SQLite writers
write every frame as a classic one.
"""
from __future__ import annotations

import gzip
import io
import math
from pathlib import Path
from typing import Iterable, NamedTuple, Optional

from ..frame import FrameBatch
from .formats import FORMATS, base_suffix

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
    base, gz = base_suffix(path)
    fmt = FORMATS.get(base)
    writer = fmt.writer if fmt is not None and (fmt.text or not gz) else "python-can"
    if writer == "candump":
        text = _candump_text(batch)
        if gz:
            write_gz_text(path, text)
        else:
            path.write_text(text, encoding="ascii")
    elif writer == "mcap":
        _write_mcap(path, batch, head, messages)
    elif writer == "sqlite":
        _write_sqlite(path, batch)
    else:
        _write_python_can(path, batch)


def _candump_text(b: FrameBatch) -> str:
    hexdata = [bytes(row[:n]).hex().upper() for row, n in zip(b.data, b.dlc)]
    names = [b.channels[c] for c in b.channel.tolist()]
    out = io.StringIO()
    for ti, ch, i, e, h in zip(b.timestamp.tolist(), names, b.arbitration_id.tolist(),
                               b.is_extended.tolist(), hexdata):
        out.write(f"({ti:.6f}) {ch} {i:08X}#{h}\n" if e else f"({ti:.6f}) {ch} {i:03X}#{h}\n")
    return out.getvalue()


def write_gz_text(path: Path, text: str) -> None:
    """gzip without a time stamp or name in the header, so the same frames give the same bytes."""
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                                compresslevel=9) as fh:
        fh.write(text.encode("ascii"))


def _slice(b: FrameBatch, a: int, z: int) -> FrameBatch:
    return FrameBatch(timestamp=b.timestamp[a:z], channel=b.channel[a:z], channels=b.channels,
                      arbitration_id=b.arbitration_id[a:z], is_extended=b.is_extended[a:z],
                      is_fd=b.is_fd[a:z], dlc=b.dlc[a:z], data=b.data[a:z])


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
            sink.write_frames(_slice(batch, a, a + step))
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


def _write_python_can(path: Path, b: FrameBatch) -> None:
    import can

    names = [b.channels[c] for c in b.channel.tolist()]
    with can.Logger(str(path)) as logger:
        for ti, ch, i, e, fd, n, row in zip(b.timestamp.tolist(), names, b.arbitration_id.tolist(),
                                            b.is_extended.tolist(), b.is_fd.tolist(), b.dlc.tolist(),
                                            b.data):
            logger.on_message_received(can.Message(timestamp=ti, arbitration_id=i, is_extended_id=e,
                                                   is_fd=fd, dlc=n, data=bytes(row[:n]), channel=ch))
