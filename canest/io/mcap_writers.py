"""The two MCAP writers :class:`~canest.io.mcap.McapSink` can write with, behind one small interface
(``register``, ``add``, ``flush``, ``finish``):

- :class:`McapPyWriter` — the ``mcap`` package's Python writer. The daemon's log uses it: its
  crash and full-disk handling cut a file back to the end of its last flush, on the file object
  this writer writes through and nothing else holds.
- :class:`FoxgloveWriter` — foxglove-sdk's writer (a Rust core): twice the mcap writer's
  messages/s or more on ``canest replay``'s messages (``benchmarks/mcap_writer.py``,
  docs/performance.md), so ``replay --out`` uses it (a core dependency; the mcap writer where it
  cannot be imported). Its files read the same with the mcap reader and every reader of canest.

Both write zstd (or lz4, or no) chunks of ``chunk_size``, a chunk index per chunk and, unless
told not to, message indexes; each channel's messages are numbered in order (the mcap writer from
0, foxglove-sdk from 1): canest's frame reader checks that they follow each other.
"""
from __future__ import annotations

from typing import IO


def fast_writer() -> str:
    """``"foxglove"`` when foxglove-sdk is importable, else ``"mcap"``."""
    try:
        import foxglove  # noqa: F401
        import foxglove.mcap  # noqa: F401
    except ImportError:
        return "mcap"
    return "foxglove"


class McapPyWriter:
    def __init__(self, fh: IO[bytes], chunk_size: int, compression: str, profile: str, message_index: bool):
        from mcap.writer import CompressionType, IndexType, Writer  # here: reading needs none of it

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        index = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
        self._w = Writer(fh, chunk_size=chunk_size, compression=comp, index_types=index)
        self._w.start(profile=profile, library="canest")
        self._schemas: dict[str, int] = {}
        self._seqs: dict[int, int] = {}

    def register(self, topic: str, schema: str, data: bytes) -> int:
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._schemas[schema] = self._w.register_schema(name=schema, encoding="jsonschema", data=data)
        return self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def add(self, cid: int, ns: int, data: bytes) -> None:
        seq = self._seqs.get(cid, 0)
        self._w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq, data=data)
        self._seqs[cid] = seq + 1

    def flush(self) -> None:
        self._w.flush()  # the chunk in progress, and the file object's buffer

    def finish(self) -> None:
        self._w.finish()


class FoxgloveWriter:
    def __init__(self, fh: IO[bytes], chunk_size: int, compression: str, profile: str, message_index: bool):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._fox = foxglove
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[compression]
        # its own context: these channels go to this file only (not to a live server's)
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=comp, chunk_size=chunk_size, profile=profile,
                                emit_message_indexes=message_index, compression_threads=0)
        self._w = foxglove.open_mcap(fh, context=self._ctx, writer_options=opts)
        self._logs: list = []

    def register(self, topic: str, schema: str, data: bytes) -> int:
        ch = self._fox.Channel(topic, schema=self._fox.Schema(name=schema, encoding="jsonschema", data=data),
                               message_encoding="json", context=self._ctx)
        self._logs.append(ch.log)
        return len(self._logs) - 1

    def add(self, cid: int, ns: int, data: bytes) -> None:
        self._logs[cid](data, log_time=ns)

    def flush(self) -> None:
        self._w.flush()

    def finish(self) -> None:
        self._w.close()
