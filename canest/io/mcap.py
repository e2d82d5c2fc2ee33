"""MCAP sink and reader (the ``mcap`` library), JSON-encoded channels that Foxglove plots.

The channels and their schemas are described in :mod:`canest.io.mcap_schemas`: every field is
typed so that Foxglove plots it with no setup, GNSS fixes go on ``/gps`` as ``foxglove.LocationFix``
(the Map panel) and events on ``/log`` as ``foxglove.Log``. An estimate's ``value``, ``std`` and
``t_updated`` are always written, ``null`` when not finite; a decoded signal that is not finite is
left out of its message.

The sink bounds what a crash can lose: the chunk in progress is written out at least every
``flush_interval_s`` (default 0.5 s) and whenever it exceeds ``chunk_size``, so a ``kill -9`` loses
about a second at most. A file cut off by a crash has no summary; :func:`iter_mcap_records` reads it
linearly up to the last complete chunk, and :func:`~canest.io.mcap_recover.recover_mcap` copies every complete chunk of
such a file into a valid MCAP (what the ``mcap recover`` command does).

Files are created ``0640`` (before the umask): a log holds GPS positions; the owner's group (an
operator) may read it, other users may not.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import IO, Iterator

from ..frame import FrameBatch
from .candump import LineIssue, ParseResult
from .frame_batches import MAX_FRAMES
from .json_channels import (FRAME_BATCHES_TOPIC, FRAMES_TOPIC, GPS_FRAME_ID, GPS_TOPIC, LEVELS, LOG_TOPIC,  # noqa: F401
                            ROLES_TOPIC, JsonChannels, json_number, json_time)

log = logging.getLogger(__name__)

FILE_MODE = 0o640


def create_file(path, mode: int = FILE_MODE) -> IO[bytes]:
    """A new file (truncated if it exists) opened for binary writing, created with ``mode``."""
    return os.fdopen(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode), "wb")


class McapSink(JsonChannels):
    """Writes frames, decoded signals, role samples, estimates and log events (the channels of
    :class:`~canest.io.json_channels.JsonChannels`) to one MCAP file."""

    def __init__(self, path, flush_interval_s: float = 0.5, chunk_size: int = 512 * 1024,
                 compression: str = "zstd", profile: str = "canest", message_index: bool = True,
                 writer: str = "mcap"):
        """``message_index=False`` writes no MessageIndex records (optional in MCAP; readers scan
        the chunk instead): the daemon's writer, flushing every 0.5 s, would otherwise keep one
        chunk index with an offset per channel for every flush until the file is finished
        (≈ 2.3 kB per chunk with 24 channels: 16 MiB per hour-long file; without: 0.4 kB) and
        the indexes were 3/4 of such a file's bytes. ``writer``: ``"mcap"`` (the mcap package's
        writer; :meth:`abandon` needs it) or ``"foxglove"`` (foxglove-sdk's, faster; see
        :mod:`canest.io.mcap_writers`)."""
        super().__init__()
        from .mcap_writers import FoxgloveWriter, McapPyWriter

        self.path = Path(path)
        self._fh: IO[bytes] = create_file(self.path)
        cls = {"mcap": McapPyWriter, "foxglove": FoxgloveWriter}[writer]
        try:
            self._w = cls(self._fh, chunk_size, compression, profile, message_index)
        except BaseException:
            self._fh.close()
            raise
        self.writer = writer
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages = 0
        self.closed = False
        self.flushed_offset = 0      # the file's size after the last flush: a record boundary
        self.flushed_messages = 0    # messages in the file up to there
        self._pending: list = []     # frames of write_frame, not yet in a /can/frame_batches message

    # ---- raw frames: many per message ----------------------------------------------------------
    def write_frame(self, frame) -> None:
        """One raw frame (the per-frame path): held until :data:`~canest.io.frame_batches.MAX_FRAMES`
        frames, a flush or the end make a ``/can/frame_batches`` message of them."""
        self._pending.append(frame)
        if len(self._pending) >= MAX_FRAMES:
            self._write_pending()
        self.maybe_flush()

    def write_frames(self, batch: FrameBatch) -> None:
        self._write_pending()
        super().write_frames(batch)

    def _write_pending(self) -> None:
        if self._pending:
            frames, self._pending = self._pending, []
            self._frame_batch_messages(FrameBatch.from_frames(frames))

    # ---- plumbing ----------------------------------------------------------------------------
    def _register(self, topic: str, schema: str, data: bytes) -> int:
        return self._w.register(topic, schema, data)

    def _add_bytes(self, cid: int, ns: int, data: bytes) -> None:
        # sequence numbers count per channel, so a reader can tell when records went missing
        self._w.add(cid, ns, data)
        self.messages += 1

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self._write_pending()
        self._w.flush()  # the chunk in progress, and the file object's buffer
        self._fh.flush()
        self.flushed_offset = self._fh.tell()
        self.flushed_messages = self.messages
        self._last_flush = time.monotonic()

    def abandon(self) -> int:
        """After a failed write (a full disk): close the file without finishing it and cut it back
        to the end of the last flush, a record boundary, so that it holds only complete records
        (readable linearly, and by the mcap library after :func:`recover_mcap`); an empty file is
        removed. Returns the number of messages lost (written since that flush)."""
        self.closed = True
        try:
            self._fh.close()  # may fail again flushing its buffer; the descriptor is closed
        except OSError:
            pass
        try:
            if self.flushed_offset:
                os.truncate(self.path, self.flushed_offset)
            else:
                self.path.unlink()
        except OSError as e:
            log.warning("cannot cut %s back to its last complete record: %s", self.path, e)
        return self.messages - self.flushed_messages

    def close(self) -> None:
        if self.closed:
            return
        self._write_pending()
        self._w.finish()
        self._fh.close()
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- reading --------------------------------------------------------------------------------
class McapReadIssue(Exception):
    pass


def iter_mcap_records(path, with_sequence: bool = False) -> Iterator[tuple]:
    """Yield ``(topic, schema_name, log_time_ns, data_bytes)`` for every message, in file order
    (with ``with_sequence``, the message's sequence number is a fifth item).

    Reads linearly (no summary needed), so files cut off by a crash read up to the last complete
    record; then raises :class:`McapReadIssue` with the byte offset.
    """
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True)
        try:
            for rec in reader.records:
                recs = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]
                for r in recs:
                    if isinstance(r, Schema):
                        schemas[r.id] = r.name
                    elif isinstance(r, Channel):
                        channels[r.id] = (r.topic, r.schema_id)
                    elif isinstance(r, Message):
                        topic, sid = channels.get(r.channel_id, ("?", 0))
                        if with_sequence:
                            yield topic, schemas.get(sid, ""), r.log_time, r.data, r.sequence
                        else:
                            yield topic, schemas.get(sid, ""), r.log_time, r.data
        except Exception as e:
            if isinstance(e, GeneratorExit):
                raise
            try:
                off = f.tell()
            except (OSError, ValueError):
                off = -1
            raise McapReadIssue(f"MCAP file is truncated or corrupt near byte {off}: "
                                f"{type(e).__name__}: {e}") from e


class _FrameCollector:
    """The frames read so far, of either layout, until they make a batch to yield."""

    def __init__(self):
        self.parts: list[FrameBatch] = []
        self.frames: list = []        # canest.CanFrame messages' frames, not yet in parts
        self.n = 0

    def add_batch(self, b: FrameBatch) -> None:
        self._seal()
        self.parts.append(b)
        self.n += len(b)

    def add_frame(self, f) -> None:
        self.frames.append(f)
        self.n += 1

    def _seal(self) -> None:
        if self.frames:
            self.parts.append(FrameBatch.from_frames(self.frames))
            self.frames = []

    def take(self) -> ParseResult:
        self._seal()
        parts, self.parts, self.n = self.parts, [], 0
        return ParseResult(parts[0] if len(parts) == 1 else FrameBatch.concat(parts))


def _json_frame(data: bytes):
    """The frame of one ``canest.CanFrame`` message (one frame per message)."""
    from ..frame import Frame

    d = json.loads(data)
    fd = bool(d.get("fd", False))
    t = float(d["t"]) if "t" in d else d["timestamp"]["sec"] + d["timestamp"]["nsec"] * 1e-9
    return Frame(t, str(d["channel"]), int(d["id"]), bool(d["extended"]), fd, bytes.fromhex(d["data"]),
                 False, False, fd and bool(d.get("brs", False)), fd and bool(d.get("esi", False)))


def iter_mcap_frames(path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """Raw CAN frames from an MCAP file canest wrote: the ``canest.CanFrameBatch`` messages
    (:mod:`canest.io.frame_batches`, many frames each) and the ``canest.CanFrame`` messages of
    files written with one message per frame, in file order."""
    from . import frame_batches

    got = _FrameCollector()
    seen_schema = False
    n = 0                             # frame messages read
    next_seq: dict[str, int] = {}
    try:
        for topic, schema, _t, data, seq in iter_mcap_records(path, with_sequence=True):
            if schema not in (frame_batches.SCHEMA_NAME, "canest.CanFrame"):
                continue
            seen_schema = True
            # canest numbers each channel's messages 0, 1, 2, ...: a jump means records were
            # lost to corruption (a damaged record header makes the reader skip it)
            exp = next_seq.get(topic)
            if exp is not None and seq != exp:
                raise McapReadIssue(f"MCAP file is corrupt: {topic} message {exp} is followed by "
                                    f"{seq} ({abs(seq - exp)} missing or out of order)")
            next_seq[topic] = seq + 1
            n += 1
            try:
                if schema == "canest.CanFrame":
                    got.add_frame(_json_frame(data))
                else:
                    got.add_batch(frame_batches.decode(data))
            except (ValueError, KeyError, TypeError) as e:
                res = got.take()
                res.issues.append(LineIssue(n, f"malformed {schema} message #{n}: {e}", unit="message"))
                yield res
                continue
            if got.n >= batch_size:
                yield got.take()
    except McapReadIssue as e:
        res = got.take()
        res.issues.append(LineIssue(n + 1, f"{e} (after {n} frame messages)", unit="message"))
        yield res
        return
    res = got.take()
    if not seen_schema:
        res.issues.append(LineIssue(0, "no canest.CanFrameBatch or canest.CanFrame channel in this "
                                       "MCAP file (not written by canest?)"))
    yield res
