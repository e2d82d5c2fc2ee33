"""Raw CAN frames many per MCAP message: the ``canest.CanFrameBatch`` messages of ``/can/frame_batches``.

One message holds up to :data:`MAX_FRAMES` frames as columns. It is JSON (like every canest
channel, so Foxglove opens the file without a problem) whose bulk fields are base64 text of
little-endian arrays: encoding is a few numpy calls per batch, and decoding needs only ``json``,
``base64`` and ``numpy`` (``examples/read_frame_batches.py`` does it in a few lines). Fields:

- ``version`` (integer, :data:`VERSION`): the layout; a reader rejects a version it does not know.
- ``timestamp`` ``{sec, nsec}`` and ``t`` (float s): the first frame's time, the message's log time.
- ``count``: the number of frames N.
- ``channels``: the channel names; ``channel`` indexes them.
- ``time``: N float64, the frames' times in s (Unix time for live logs), in the order received.
- ``channel``: N uint16, an index into ``channels``.
- ``id``: N uint32, the arbitration id (11 or 29 bits).
- ``flags``: N uint8, bit 0 extended id, bit 1 CAN FD, bit 2 bit rate switch (BRS), bit 3 error
  state indicator (ESI); the other bits are 0.
- ``dlc``: N uint8, the payload length in bytes (0–64).
- ``data``: the payloads, concatenated: frame i's bytes start at the sum of the ``dlc`` before it.

Remote and error frames are not stored (sources count them; see :class:`~canest.frame.FrameBatch`).
"""
from __future__ import annotations

import base64
import json

import numpy as np

from ..frame import FrameBatch

FRAME_BATCHES_TOPIC = "/can/frame_batches"
SCHEMA_NAME = "canest.CanFrameBatch"
VERSION = 1
MAX_FRAMES = 4096                  # frames per message: ≈ 100 kB of JSON for classic CAN
EXTENDED, FD, BRS, ESI = 1, 2, 4, 8
_ARRAYS = (("time", "<f8"), ("channel", "<u2"), ("id", "<u4"), ("flags", "u1"), ("dlc", "u1"))


def _b64(desc: str) -> dict:
    return {"type": "string", "contentEncoding": "base64", "description": desc}


SCHEMA = {
    "title": SCHEMA_NAME, "type": "object",
    "description": "raw CAN frames, columnar; arrays are base64 of little-endian arrays of count items",
    "properties": {
        "timestamp": {"type": "object", "title": "time",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                      "required": ["sec", "nsec"]},
        "t": {"type": "number", "description": "time of the first frame, s"},
        "version": {"type": "integer", "description": "layout version (1)"},
        "count": {"type": "integer", "minimum": 0},
        "channels": {"type": "array", "items": {"type": "string"}},
        "time": _b64("float64 frame times, s"),
        "channel": _b64("uint16 indexes into channels"),
        "id": _b64("uint32 arbitration ids"),
        "flags": _b64("uint8: 1 extended, 2 CAN FD, 4 BRS, 8 ESI"),
        "dlc": _b64("uint8 payload lengths in bytes"),
        "data": _b64("payloads concatenated"),
    },
    "required": ["timestamp", "t", "version", "count", "channels", "time", "channel", "id",
                 "flags", "dlc", "data"],
}

_JSON = ('{"timestamp":{"sec":%d,"nsec":%d},"t":%s,"version":%d,"count":%d,"channels":%s,'
         '"time":"%s","channel":"%s","id":"%s","flags":"%s","dlc":"%s","data":"%s"}')


def _enc(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def encode(batch: FrameBatch) -> tuple[int, bytes]:
    """One message of all frames of a non-empty ``batch`` (at most :data:`MAX_FRAMES`): its log
    time (the first frame's time, ns) and its JSON."""
    n = len(batch)
    if not np.isfinite(batch.timestamp).all():
        raise ValueError("a frame time is not finite")
    t0 = float(batch.timestamp[0])
    ns = max(0, int(round(t0 * 1e9)))
    flags = batch.is_extended.astype(np.uint8) | (batch.is_fd.astype(np.uint8) << 1)
    if batch.bitrate_switch is not None or batch.error_state_indicator is not None:
        brs, esi = batch.fd_flags()
        flags |= (brs.astype(np.uint8) << 2) | (esi.astype(np.uint8) << 3)
    dlc = batch.dlc.astype(np.uint8)
    w = batch.data.shape[1]
    packed = batch.data[np.arange(w) < dlc[:, None]]
    return ns, (_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, float.__repr__(t0), VERSION, n,
                     json.dumps(batch.channels), _enc(batch.timestamp, "<f8"), _enc(batch.channel, "<u2"),
                     _enc(batch.arbitration_id, "<u4"), _enc(flags, "u1"), _enc(dlc, "u1"),
                     _enc(packed, "u1"))).encode()


def decode(data: bytes) -> FrameBatch:
    """The frames of one ``canest.CanFrameBatch`` message; ``ValueError`` when it is malformed
    or of another version."""
    d = json.loads(data)
    if d.get("version") != VERSION:
        raise ValueError(f"canest.CanFrameBatch version {d.get('version')!r} is not {VERSION}")
    n = int(d["count"])
    cols = {}
    for key, dtype in _ARRAYS:
        a = np.frombuffer(base64.b64decode(d[key], validate=True), dtype)
        if len(a) != n:
            raise ValueError(f"canest.CanFrameBatch: {key} has {len(a)} items, count is {n}")
        cols[key] = a
    packed = np.frombuffer(base64.b64decode(d["data"], validate=True), np.uint8)
    dlc, channels = cols["dlc"], [str(c) for c in d["channels"]]
    if int(dlc.sum(dtype=np.int64)) != len(packed) or (n and int(dlc.max()) > 64):
        raise ValueError("canest.CanFrameBatch: data does not match dlc")
    if n and int(cols["channel"].max()) >= len(channels):
        raise ValueError("canest.CanFrameBatch: a channel index is out of range")
    w = max(8, int(dlc.max()) if n else 8)
    payload = np.zeros((n, w), np.uint8)
    payload[np.arange(w) < dlc[:, None]] = packed
    flags = cols["flags"]
    brs, esi = (flags & BRS) != 0, (flags & ESI) != 0
    return FrameBatch(cols["time"].astype(np.float64), cols["channel"].astype(np.int16), channels,
                      cols["id"].astype(np.uint32), (flags & EXTENDED) != 0, (flags & FD) != 0,
                      dlc.copy(), payload, bitrate_switch=brs if brs.any() else None,
                      error_state_indicator=esi if esi.any() else None)
