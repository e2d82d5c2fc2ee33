"""MF4 (ASAM MDF 4) bus logging read as arrays through asammdf (the ``mf4`` extra).

The channel groups read are the ones python-can's ``MF4Reader`` reads: bus-event groups of a CAN
acquisition source holding ``CAN_DataFrame``, ``CAN_ErrorFrame`` or ``CAN_RemoteFrame``. A data
frame group is fetched a fragment at a time (``asammdf.MDF.iter_get``, the group's whole
structure as one record array: time stamps, ``BusChannel``, ``ID``, ``IDE``, ``DataLength``,
``DataBytes``, ``EDL``, ``BRS``, ``ESI``) and turned into a :class:`~canest.frame.FrameBatch`
with column arithmetic, never frame by frame. The fields mean what they mean to python-can:

- time: the group's time stamps plus the file header's start time;
- ID masked to 29 bits; extended when ``IDE`` is set (no ``IDE`` field: extended, python-can's
  default); CAN FD when ``EDL`` is set, with ``BRS`` and ``ESI`` then;
- data: the first ``DataLength`` bytes of ``DataBytes``;
- channel: ``can{BusChannel}`` (:func:`canest.io.channels.channel_name`), ``can0`` without the field.

Remote and error frames are counted and kept as frames with their flags (``other_frames``).
A data frame python-can would build but canest cannot use (more than 8 bytes in a classic frame,
an 11-bit ID above 0x7FF, a time that is not finite) is an issue naming its record (1-based, in
time order), as :func:`canest.io.linechecks.bad_frame` says for the other formats.

One data frame group (python-can's writer, most loggers) is read as it streams: memory follows the
batch size. Several are merged in time order (a stable sort, python-can's ``heapq.merge`` of the
groups) after all of them are read.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..frame import Frame, FrameBatch
from .candump import LineIssue, ParseResult
from .channels import channel_name

KINDS = ("CAN_DataFrame", "CAN_ErrorFrame", "CAN_RemoteFrame")
FRAGMENT_BYTES = 8 << 20       # asammdf's read fragment: ~100k records of python-can's layout


def bus_groups(mdf) -> list[tuple[int, str]]:
    """``(group index, kind)`` of every group python-can's MF4Reader reads, in group order."""
    from asammdf import Source
    from asammdf.blocks.v4_constants import FLAG_CG_BUS_EVENT

    out = []
    for gi, group in enumerate(mdf.groups):
        cg = group.channel_group
        src = cg.acq_source
        if not cg.flags & FLAG_CG_BUS_EVENT or cg.cycles_nr == 0 or src is None:
            continue
        if not src.source_type & Source.SOURCE_BUS or src.bus_type != Source.BUS_TYPE_CAN:
            continue
        names = {c.name for c in group.channels}
        kind = next((k for k in KINDS if k in names), None)
        if kind is not None:
            out.append((gi, kind))
    return out


def _field(rec: np.ndarray, kind: str, name: str) -> Optional[np.ndarray]:
    key = f"{kind}.{name}"
    return rec[key] if key in (rec.dtype.names or ()) else None


def _payload(col: Optional[np.ndarray], length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(data (N, W) uint8 zero past each frame's length, the lengths) from ``DataBytes``."""
    n = len(length)
    if col is None:
        return np.zeros((n, 8), np.uint8), np.zeros(n, np.uint8)
    if col.dtype == object:                       # variable-length records: one array each
        rows = [np.asarray(x, np.uint8).ravel() for x in col]
        w = max([8] + [len(r) for r in rows])
        data = np.zeros((n, w), np.uint8)
        for i, r in enumerate(rows):
            data[i, :len(r)] = r
        width = np.array([len(r) for r in rows], np.int64)
    else:
        data = np.ascontiguousarray(col.reshape(n, -1), np.uint8)
        width = np.full(n, data.shape[1], np.int64)
    dl = np.minimum(length.astype(np.int64), width)
    w = max(8, int(dl.max(initial=0)))
    data = data[:, :w].copy() if data.shape[1] >= w else np.pad(data, ((0, 0), (0, w - data.shape[1])))
    short = np.flatnonzero(dl < w)                 # the rows with bytes to clear past their length
    if len(short):
        data[short] = np.where(np.arange(w)[None, :] < dl[short, None], data[short], 0)
    return data, dl.astype(np.uint8)


def _channels(rec: np.ndarray, kind: str) -> tuple[np.ndarray, list[str]]:
    bus = _field(rec, kind, "BusChannel")
    if bus is None:
        return np.zeros(len(rec), np.int16), [channel_name(None, ".mf4")]
    bus = bus.astype(np.int64)
    if len(bus) and 0 <= bus.min() and bus.max() < 1 << 16:    # bus numbers: counted, not sorted
        vals = np.flatnonzero(np.bincount(bus))
        index = np.zeros(int(vals[-1]) + 1, np.int16)
        index[vals] = np.arange(len(vals))
        return index[bus], [channel_name(int(v), ".mf4") for v in vals]
    vals, inv = np.unique(bus, return_inverse=True)
    return inv.astype(np.int16).ravel(), [channel_name(int(v), ".mf4") for v in vals]


def data_batch(t: np.ndarray, rec: np.ndarray) -> tuple[FrameBatch, np.ndarray, list[str]]:
    """A ``CAN_DataFrame`` record array and its absolute times -> (every row as a FrameBatch,
    a bool mask of the rows that are frames, why each other row is not)."""
    kind = "CAN_DataFrame"
    n = len(rec)
    ide, edl = _field(rec, kind, "IDE"), _field(rec, kind, "EDL")
    ext = np.ones(n, bool) if ide is None else ide.astype(bool)
    fd = np.zeros(n, bool) if edl is None else edl.astype(bool)
    aid = _field(rec, kind, "ID").astype(np.uint32) & np.uint32(0x1FFFFFFF)
    length = _field(rec, kind, "DataLength")
    data, dl = _payload(_field(rec, kind, "DataBytes"),
                        length if length is not None else np.zeros(n, np.uint8))
    ch, names = _channels(rec, kind)
    brs = esi = None
    if fd.any():
        b, e = _field(rec, kind, "BRS"), _field(rec, kind, "ESI")
        brs = fd & b.astype(bool) if b is not None else np.zeros(n, bool)
        esi = fd & e.astype(bool) if e is not None else np.zeros(n, bool)
    batch = FrameBatch(np.asarray(t, np.float64), ch, names, aid, ext, fd, dl, data,
                       bitrate_switch=brs, error_state_indicator=esi)
    bad_t = ~np.isfinite(batch.timestamp)
    bad_len = ~fd & (dl > 8)
    bad_id = ~ext & (aid > 0x7FF)
    ok = ~(bad_t | bad_len | bad_id)
    why = []
    for i in np.flatnonzero(~ok).tolist():
        if bad_t[i]:
            why.append(f"timestamp {batch.timestamp[i]} is not finite")
        elif bad_len[i]:
            why.append(f"{int(dl[i])} data bytes in a classic CAN frame")
        else:
            why.append(f"arbitration ID 0x{int(aid[i]):X} out of range")
    return batch, ok, why


def _other_frames(mdf, gi: int, kind: str, start: float) -> list[tuple[float, int, int, Frame]]:
    """Remote or error frames of a group as ``(t, group, row, Frame)`` (few: read whole)."""
    sig = mdf.get(kind, gi, raw=False)
    rec, t = sig.samples, np.asarray(sig.timestamps, np.float64) + start
    ch, names = _channels(rec, kind)
    aid = _field(rec, kind, "ID")
    ide = _field(rec, kind, "IDE")
    remote = kind == "CAN_RemoteFrame"
    out = []
    for i in range(len(rec)):
        ext = bool(ide[i]) if ide is not None else True
        a = int(aid[i]) & 0x1FFFFFFF if aid is not None else 0
        out.append((float(t[i]), gi, i, Frame(float(t[i]), names[ch[i]], a, ext, False, b"",
                                              remote, not remote)))
    return out


def _fragments(mdf, gi: int, start: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    for sig in mdf.iter_get("CAN_DataFrame", group=gi, raw=False):
        if len(sig.samples):
            yield np.asarray(sig.timestamps, np.float64) + start, sig.samples


def _record_arrays(mdf, data_groups: list[int], start: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(times, records) of the data frame groups in time order, a fragment at a time."""
    if len(data_groups) == 1:
        yield from _fragments(mdf, data_groups[0], start)
        return
    parts = [p for gi in data_groups for p in _fragments(mdf, gi, start)]
    if not parts:
        return
    t = np.concatenate([p[0] for p in parts])
    recs = [p[1] for p in parts]
    # each group's own record layout: rows as FrameBatches, merged with the batch's concat
    yield t, recs                                    # type: ignore[misc]


def iter_mf4(path, batch_size: int = 65536, progress=None) -> Iterator[ParseResult]:
    """:class:`ParseResult` chunks of an MF4 file's CAN frames (issues as the module says)."""
    from .sources import open_error

    path = Path(path)
    try:
        from asammdf import MDF

        mdf = MDF(str(path), process_bus_logging=False)
        mdf.configure(read_fragment_size=FRAGMENT_BYTES)
        start = mdf.header.start_time.timestamp()
        groups = bus_groups(mdf)
    except Exception as e:  # asammdf raises many types on a file that is not MDF
        yield open_error(path, e)
        return
    yielded = False
    try:
        for res in _read(mdf, groups, start, batch_size, progress):
            yielded = True
            yield res
    except Exception as e:  # a layout the array path does not know: python-can reads it
        if yielded:
            res = ParseResult(FrameBatch.empty())
            res.issues.append(LineIssue(0, f"MF4 reading failed: {type(e).__name__}: {e}"[:200]))
            yield res
            return
        mdf.close()
        from .logfile import python_can_fallback

        yield from python_can_fallback(path, batch_size, progress, f"{type(e).__name__}: {e}")
        return
    finally:
        mdf.close()


def _read(mdf, groups, start: float, batch_size: int, progress) -> Iterator[ParseResult]:
    others = sorted((x for gi, kind in groups if kind != "CAN_DataFrame"
                     for x in _other_frames(mdf, gi, kind, start)), key=lambda x: (x[0], x[1], x[2]))
    data_groups = [gi for gi, kind in groups if kind == "CAN_DataFrame"]
    row = 0
    last_t: Optional[float] = None
    for t, rec in _record_arrays(mdf, data_groups, start):
        if isinstance(rec, list):
            batch, ok, why = _merged(t, rec)
        else:
            batch, ok, why = data_batch(t, rec)
        for a in range(0, len(batch), batch_size):
            part = slice(a, a + batch_size)
            res = ParseResult(batch.take(np.flatnonzero(ok[part]) + a))
            for i, w in zip(np.flatnonzero(~ok[part]).tolist(), why):
                tt = float(batch.timestamp[a + i])
                res.issues.append(LineIssue(row + a + i + 1, f"not a valid frame: {w}", unit="frame",
                                            t=tt if math.isfinite(tt) else last_t))
            why = why[len(res.issues):]
            if len(res.batch):
                last_t = float(res.batch.timestamp[-1])
            if progress is not None:
                progress(None)
            yield res
        row += len(batch)
    res = ParseResult(FrameBatch.empty())
    res.other_frames = [x[3] for x in others]
    res.remote_frames = sum(f.is_remote for f in res.other_frames)
    res.error_frames = len(res.other_frames) - res.remote_frames
    yield res


def _merged(t: np.ndarray, recs: list[np.ndarray]) -> tuple[FrameBatch, np.ndarray, list[str]]:
    """Several data frame groups' fragments as one batch in time order (a stable sort)."""
    pieces = []
    pos = 0
    for rec in recs:
        pieces.append(data_batch(t[pos:pos + len(rec)], rec))
        pos += len(rec)
    batch = FrameBatch.concat([p[0] for p in pieces])
    ok = np.concatenate([p[1] for p in pieces])
    why_all: list = [None] * len(ok)
    base = 0
    for b, o, w in pieces:
        for i, msg in zip(np.flatnonzero(~o).tolist(), w):
            why_all[base + i] = msg
        base += len(b)
    order = np.argsort(batch.timestamp, kind="stable")
    ok = ok[order]
    return batch.take(order), ok, [why_all[i] for i in order.tolist() if why_all[i] is not None]
