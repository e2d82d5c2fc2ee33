"""Recovery of an MCAP file cut off by a crash (what the ``mcap recover`` command does):
:func:`recover_mcap` copies every complete chunk into a valid MCAP file."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from mcap.writer import CompressionType, Writer

from .mcap import McapReadIssue, create_file


@dataclass
class Recovered:
    """What :func:`recover_mcap` copied, and why it stopped."""
    messages: int = 0
    chunks: int = 0
    bad_chunks: list = field(default_factory=list)   # (byte offset, reason) of chunks skipped
    channels: int = 0
    attachments: int = 0
    metadata: int = 0
    stopped_at: int = 0          # byte offset where reading ended
    stop_reason: str = ""        # "" when the file ended with its footer


class _Copy:
    """The records of one MCAP file into a :class:`~mcap.writer.Writer`, schema and channel ids
    renumbered as the writer registers them (a channel when its first message comes)."""

    def __init__(self, w: Writer, res: Recovered):
        self.w, self.res = w, res
        self.started = False
        self.schemas: dict = {}       # id in the input -> Schema
        self.channels: dict = {}      # id in the input -> Channel
        self.schema_ids: dict = {}    # id in the input -> id in the output
        self.channel_ids: dict = {}

    def start(self, profile: str = "", library: str = "canest recover") -> None:
        if not self.started:
            self.w.start(profile=profile, library=library)
            self.started = True

    def _channel(self, cid: int) -> Optional[int]:
        if cid not in self.channel_ids:
            ch = self.channels.get(cid)
            if ch is None:
                return None
            sid = 0
            if ch.schema_id:
                if ch.schema_id not in self.schema_ids:
                    sc = self.schemas.get(ch.schema_id)
                    if sc is None:
                        return None
                    self.schema_ids[ch.schema_id] = self.w.register_schema(sc.name, sc.encoding, sc.data)
                sid = self.schema_ids[ch.schema_id]
            self.channel_ids[cid] = self.w.register_channel(ch.topic, ch.message_encoding, sid,
                                                            dict(ch.metadata))
            self.res.channels += 1
        return self.channel_ids[cid]

    def record(self, r) -> None:
        from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

        if isinstance(r, Header):
            self.start(r.profile, r.library)
        elif isinstance(r, Schema):
            self.schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            self.channels.setdefault(r.id, r)
        elif isinstance(r, Message):
            self.start()
            cid = self._channel(r.channel_id)
            if cid is not None:  # a message of a channel never defined cannot be kept
                self.w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
                self.res.messages += 1
        elif isinstance(r, Attachment):
            self.start()
            self.w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
            self.res.attachments += 1
        elif isinstance(r, Metadata):
            self.start()
            self.w.add_metadata(r.name, dict(r.metadata))
            self.res.metadata += 1


def recover_mcap(src, dst, compression: str = "zstd") -> Recovered:
    """Copy every complete record of an MCAP file (one cut off by a crash: no footer, no summary,
    a partial record at its end) into a new, valid MCAP file at ``dst``: the schemas, channels,
    messages (in file order, with their times and sequence numbers), attachments and metadata of
    every complete chunk whose CRC matches, then a rebuilt summary. A chunk that fails its CRC or
    does not decompress is skipped (counted in :attr:`Recovered.bad_chunks`); reading stops at the
    first incomplete or unreadable record. The reference is the ``mcap recover`` command.
    Raises :class:`McapReadIssue` when ``src`` does not start like an MCAP file."""
    from mcap.writer import MCAP0_MAGIC
    from mcap.records import Chunk, Footer
    from mcap.stream_reader import StreamReader, breakup_chunk

    if Path(src).resolve() == Path(dst).resolve():
        raise ValueError(f"{dst}: the output must be another file than the input")
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    res = Recovered(stop_reason="end of file without a footer")
    with open(src, "rb") as f:
        if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise McapReadIssue(f"{src}: not an MCAP file (it does not start with the MCAP magic)")
        f.seek(0)
        with create_file(dst) as out:
            w = Writer(out, compression=comp)
            cp = _Copy(w, res)
            try:
                for rec in StreamReader(f, skip_magic=False, emit_chunks=True).records:
                    if isinstance(rec, Chunk):
                        try:
                            inner = breakup_chunk(rec, validate_crc=True)
                        except Exception as e:  # a damaged chunk: the next one may be whole
                            res.bad_chunks.append((f.tell(), f"{type(e).__name__}: {e}"))
                            continue
                        res.chunks += 1
                        for r in inner:
                            cp.record(r)
                    elif isinstance(rec, Footer):
                        res.stop_reason = ""
                    else:
                        cp.record(rec)
                    res.stopped_at = f.tell()
            except Exception as e:
                res.stop_reason = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            cp.start()
            w.finish()
    return res
