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
from .json_channels import (FRAMES_TOPIC, GPS_FRAME_ID, GPS_TOPIC, LEVELS, LOG_TOPIC,  # noqa: F401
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
                 compression: str = "zstd", profile: str = "canest", message_index: bool = True):
        """``message_index=False`` writes no MessageIndex records (optional in MCAP; readers scan
        the chunk instead): the daemon's writer, flushing every 0.5 s, would otherwise keep one
        chunk index with an offset per channel for every flush until the file is finished
        (≈ 2.3 kB per chunk with 24 channels: 16 MiB per hour-long file; without: 0.4 kB) and
        the indexes were 3/4 of such a file's bytes."""
        super().__init__()
        from mcap.writer import CompressionType, IndexType, Writer  # here: reading needs none of it

        self.path = Path(path)
        self._fh: IO[bytes] = create_file(self.path)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        index = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=comp, index_types=index)
        self._w.start(profile=profile, library="canest")
        self._schemas: dict[str, int] = {}
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages = 0
        self._seqs: dict[int, int] = {}
        self.closed = False
        self.flushed_offset = 0      # the file's size after the last flush: a record boundary
        self.flushed_messages = 0    # messages in the file up to there

    # ---- plumbing ----------------------------------------------------------------------------
    def _register(self, topic: str, schema: str, data: bytes) -> int:
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._schemas[schema] = self._w.register_schema(name=schema, encoding="jsonschema", data=data)
        return self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def _add_bytes(self, cid: int, ns: int, data: bytes) -> None:
        # sequence numbers count per channel, so a reader can tell when records went missing
        seq = self._seqs.get(cid, 0)
        self._w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq, data=data)
        self._seqs[cid] = seq + 1
        self.messages += 1

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self._w.flush()  # the chunk in progress, and the file object's buffer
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


def iter_mcap_frames(path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """Raw CAN frames from the ``canest.CanFrame`` channels of an MCAP file canest wrote.

    The messages' JSON is decoded a batch at a time (one ``json.loads`` of the batch as a JSON
    array) into columns; a batch with a malformed message is decoded message by message, each
    malformed one an issue naming it."""
    pending: list[bytes] = []
    seen_schema = False
    n = frames = 0                  # messages, frames read
    next_seq: dict[str, int] = {}
    try:
        for topic, schema, _t, data, seq in iter_mcap_records(path, with_sequence=True):
            if schema != "canest.CanFrame":
                continue
            seen_schema = True
            # canest numbers each channel's messages 0, 1, 2, ...: a jump means records were
            # lost to corruption (a damaged record header makes the reader skip it)
            exp = next_seq.get(topic)
            if exp is not None and seq != exp:
                raise McapReadIssue(f"MCAP file is corrupt: {topic} message {exp} is followed by "
                                    f"{seq} ({abs(seq - exp)} missing or out of order)")
            next_seq[topic] = seq + 1
            pending.append(data)
            if len(pending) >= batch_size:
                res = _frames_result(pending, n)
                n, frames, pending = n + len(pending), frames + len(res.batch), []
                yield res
    except McapReadIssue as e:
        res = _frames_result(pending, n)
        frames += len(res.batch)
        res.issues.append(LineIssue(frames + 1, f"{e} (after {frames} frames)", unit="frame"))
        yield res
        return
    res = _frames_result(pending, n)
    if not seen_schema:
        res.issues.append(LineIssue(0, "no canest.CanFrame channel in this MCAP file (not written by canest?)"))
    yield res


def _frames_result(datas: list[bytes], before: int) -> ParseResult:
    """``canest.CanFrame`` JSON messages (the ``before``-th message of the file first) as one
    result: their frames, and an issue for each malformed one."""
    if not datas:
        return ParseResult(FrameBatch.empty())
    try:
        msgs = json.loads(b"[" + b",".join(datas) + b"]")
        return ParseResult(_frame_columns(msgs))
    except (ValueError, KeyError, TypeError, AttributeError):
        pass
    good, issues = [], []
    for i, data in enumerate(datas):
        try:
            d = json.loads(data)
            t = float(_frame_columns([d]).timestamp[0])
            good.append(d)
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            k = before + i + 1
            issues.append(LineIssue(k, f"malformed canest.CanFrame message #{k}: {e}", unit="frame",
                                    t=t if good else None))
    res = ParseResult(_frame_columns(good) if good else FrameBatch.empty())
    res.issues = issues
    return res


def _frame_columns(msgs: list) -> FrameBatch:
    """Decoded ``canest.CanFrame`` messages as a FrameBatch."""
    import numpy as np

    t = np.array([float(d["t"]) if "t" in d else d["timestamp"]["sec"] + d["timestamp"]["nsec"] * 1e-9
                  for d in msgs], np.float64)
    names = [str(d["channel"]) for d in msgs]
    chans = sorted(set(names))
    idx = {c: i for i, c in enumerate(chans)}
    payload = [bytes.fromhex(d["data"]) for d in msgs]
    ln = np.fromiter(map(len, payload), np.int64, len(payload))
    w = max(8, int(ln.max(initial=0)))
    data = np.zeros((len(msgs), w), np.uint8)
    flat = np.frombuffer(b"".join(payload), np.uint8)
    if flat.size:
        r = np.repeat(np.arange(len(msgs)), ln)
        data[r, np.arange(flat.size) - np.repeat(np.cumsum(ln) - ln, ln)] = flat
    fd = np.array([bool(d.get("fd", False)) for d in msgs], bool)
    brs = esi = None
    if fd.any():
        brs = fd & np.array([bool(d.get("brs", False)) for d in msgs], bool)
        esi = fd & np.array([bool(d.get("esi", False)) for d in msgs], bool)
    return FrameBatch(t, np.array([idx[c] for c in names], np.int16), chans,
                      np.array([int(d["id"]) for d in msgs], np.uint32),
                      np.array([bool(d["extended"]) for d in msgs], bool), fd, ln.astype(np.uint8),
                      data, bitrate_switch=brs, error_state_indicator=esi)
