"""Decoding frames into signal values, with validity as opendbc's CANParser does it.

Two paths over one compiled description (:mod:`canest.decode.compiled`):

- :meth:`Decoder.decode_frame` — per frame, for live latency;
- :meth:`Decoder.decode_batch` — columnar numpy, for replay throughput.

Both apply the same validity rules and keep the same per-(channel, message) state, so a recording
decoded in one batch, in many batches or frame by frame gives identical values and flags.

A frame is invalid (counted, logged, its values published with ``valid=False``, never used as
good) when:

- it is shorter than the message's DBC length (``short``);
- its checksum signal does not match the algorithm's value (``checksum``);
- its counter did not advance by exactly one since the previous frame of that message on that
  channel (``counter``) — unless the previous frame is older than the message timeout (a resync).

Checksum algorithms come from :mod:`canest.decode.checksum`, chosen per message: the DBC attribute
``CanestChecksum``, else the config's ``dbc.files[].checksum``, else (``auto``) detected from the
first :data:`DETECT_FRAMES` frames of the message (the first algorithm that matches at least
:data:`DETECT_MIN_MATCH` of them; frames seen while detecting are not checksum-verified). A message
whose checksum cannot be identified is decoded unchecked, and the stats say so.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import checksum as cks
from .compiled import CompiledDbc, CompiledMessage, compile_database
from ..frame import Frame, FrameBatch

log = logging.getLogger(__name__)

OK, SHORT, CHECKSUM, COUNTER = 0, 1, 2, 3
REASONS = {OK: "ok", SHORT: "short", CHECKSUM: "checksum", COUNTER: "counter"}
DETECT_FRAMES = 8
DETECT_MIN_MATCH = 6


@dataclass
class DecodedFrame:
    timestamp: float
    channel: str
    message: CompiledMessage
    valid: bool
    reason: int
    values: dict[str, float]


@dataclass
class MessageColumns:
    """Decoded frames of one message on one channel: columns over the frames."""

    channel: str
    message: CompiledMessage
    timestamp: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    values: dict[str, np.ndarray]     # NaN where a multiplexed signal is absent
    present: dict[str, np.ndarray]    # False where a multiplexed signal is absent / frame too short

    def __len__(self) -> int:
        return int(self.timestamp.shape[0])


@dataclass
class _MsgState:
    last_counter: Optional[int] = None
    last_t: Optional[float] = None     # time of the previous frame (counter check)
    algo: Optional[str] = None          # resolved checksum algorithm name, or None
    detecting: bool = False
    detect_buf: list = field(default_factory=list)
    unchecked: bool = False


@dataclass
class DecodeStats:
    frames: int = 0
    decoded: int = 0
    invalid: int = 0
    unknown: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)
    by_message: dict[str, dict[str, int]] = field(default_factory=dict)
    _unknown: dict[tuple, int] = field(default_factory=dict)   # (channel, id) -> frames
    checksum_unchecked: set = field(default_factory=set)

    @property
    def unknown_ids(self) -> dict[str, int]:
        """Frames per unknown ID, keyed ``"channel:HEXID"``."""
        return {f"{c}:{i:X}": n for (c, i), n in self._unknown.items()}

    def count_invalid(self, channel: str, name: str, reason: int, n: int = 1) -> None:
        r = REASONS[reason]
        self.invalid += n
        self.by_reason[r] = self.by_reason.get(r, 0) + n
        m = self.by_message.setdefault(f"{channel}:{name}", {})
        m[r] = m.get(r, 0) + n

    def as_dict(self) -> dict:
        return {"frames": self.frames, "decoded": self.decoded, "invalid_frames": self.invalid,
                "unknown_id_frames": self.unknown, "invalid_by_reason": dict(self.by_reason),
                "invalid_by_message": {k: dict(v) for k, v in self.by_message.items()},
                "unknown_ids": dict(sorted(self.unknown_ids.items())),
                "checksum_unchecked": sorted(self.checksum_unchecked)}


class Decoder:
    """Decodes frames against one or more DBCs, each bound to some or all channels.

    ``dbcs`` is a list of ``(DBC, channels or None, checksum setting)``, the DBC a cantools
    Database or a :class:`~canest.decode.compiled.CompiledDbc`.
    """

    def __init__(self, dbcs, timeout_cycles: float = 5.0, default_timeout_s: float = 1.0,
                 check_counters: bool = True):
        self._tables: list[tuple[Optional[set], dict, str]] = []
        for db, channels, checksum in dbcs:
            table = db.table if isinstance(db, CompiledDbc) else compile_database(db)
            self._tables.append((set(channels) if channels else None, table, checksum))
        self.timeout_cycles = timeout_cycles
        self.default_timeout_s = default_timeout_s
        self.check_counters = check_counters
        self._lookup: dict[str, dict] = {}
        self._state: dict[tuple[str, str], _MsgState] = {}
        self.stats = DecodeStats()

    @classmethod
    def from_config(cls, loaded) -> "Decoder":
        d = loaded.model.dbc
        return cls([(db, f.channels, f.checksum) for db, f in zip(loaded.compiled, loaded.dbc_files)],
                   timeout_cycles=d.timeout_cycles, default_timeout_s=d.default_timeout_s,
                   check_counters=d.check_counters)

    # ---- lookup ------------------------------------------------------------------------------
    def messages_for(self, channel: str) -> dict:
        t = self._lookup.get(channel)
        if t is None:
            t = {}
            for chans, table, checksum in self._tables:
                if chans is None or channel in chans:
                    for k, cm in table.items():
                        t.setdefault(k, (cm, checksum))
            self._lookup[channel] = t
        return t

    def all_messages(self) -> list[CompiledMessage]:
        seen, out = set(), []
        for _, table, _ in self._tables:
            for cm in table.values():
                if cm.name not in seen:
                    seen.add(cm.name)
                    out.append(cm)
        return out

    def timeout_s(self, cm: CompiledMessage) -> float:
        if cm.cycle_time_s:
            return self.timeout_cycles * cm.cycle_time_s
        return self.default_timeout_s

    def _state_for(self, channel: str, cm: CompiledMessage, setting: str) -> _MsgState:
        key = (channel, cm.name)
        st = self._state.get(key)
        if st is None:
            st = _MsgState()
            if cm.checksum is not None:
                if cm.checksum_algorithm:
                    st.algo = cm.checksum_algorithm
                elif setting not in ("auto", "none"):
                    st.algo = setting
                elif setting == "auto":
                    st.detecting = True
                if st.algo is not None and st.algo not in cks.ALGORITHMS:
                    log.warning("%s: unknown checksum algorithm %r; frames are not checksum-verified",
                                cm.name, st.algo)
                    st.algo = None
                if st.algo is None and not st.detecting:
                    st.unchecked = True
                    self.stats.checksum_unchecked.add(f"{channel}:{cm.name}")
            self._state[key] = st
        return st

    def _finish_detection(self, channel: str, cm: CompiledMessage, st: _MsgState) -> None:
        rows = st.detect_buf
        for name, algo in cks.ALGORITHMS.items():
            n = sum(1 for data in rows if algo.compute(cm.frame_id, data, cm.checksum_byte) == data[cm.checksum_byte])
            if n >= DETECT_MIN_MATCH:
                st.algo = name
                log.info("%s:%s: checksum algorithm detected: %s", channel, cm.name, name)
                break
        else:
            st.unchecked = True
            self.stats.checksum_unchecked.add(f"{channel}:{cm.name}")
            log.warning("%s:%s: checksum algorithm not identified; frames are not checksum-verified",
                        channel, cm.name)
        st.detecting = False
        st.detect_buf = []

    # ---- per frame ---------------------------------------------------------------------------
    def decode_frame(self, frame: Frame) -> Optional[DecodedFrame]:
        """Decode one frame; None for an ID no DBC on that channel defines (counted)."""
        self.stats.frames += 1
        entry = self.messages_for(frame.channel).get((frame.arbitration_id, frame.is_extended))
        if entry is None:
            st = self.stats
            st.unknown += 1
            k = (frame.channel, frame.arbitration_id)
            st._unknown[k] = st._unknown.get(k, 0) + 1
            return None
        cm, setting = entry
        st = self._state_for(frame.channel, cm, setting)
        data = frame.data
        reason = OK
        if len(data) < cm.length:
            reason = SHORT
        values: dict[str, float] = {}
        raws: dict[str, int] = {}
        n = len(data)
        rest = cm.signals
        if n == 8:
            # the payload read once as little- and big-endian integers; each plain signal is then a
            # shift and a mask of one of them (same windows as CompiledSignal.raw_one)
            fast, rest = cm.fast8
            wle = int.from_bytes(data, "little")
            wbe = int.from_bytes(data, "big")
            for name, le, sh, mask, sbit, full, scale, offset in fast:
                raw = ((wle if le else wbe) >> sh) & mask
                if sbit and raw & sbit:
                    raw -= full
                raws[name] = raw
                values[name] = raw * scale + offset
        for s in rest:
            if s.byte_hi >= n:
                continue
            if s.mux_signal is not None:
                mraw = raws.get(s.mux_signal)
                if mraw is None or mraw not in s.mux_ids:
                    continue
            raw = s.raw_one(data)
            raws[s.name] = raw
            values[s.name] = s.scaled_one(raw)
        if reason == OK and cm.checksum is not None and cm.checksum_byte < n:
            if st.detecting:
                st.detect_buf.append(bytes(data))
                if len(st.detect_buf) >= DETECT_FRAMES:
                    self._finish_detection(frame.channel, cm, st)
            elif st.algo is not None:
                if cks.ALGORITHMS[st.algo].compute(cm.frame_id, data, cm.checksum_byte) != data[cm.checksum_byte]:
                    reason = CHECKSUM
        if cm.counter is not None and self.check_counters:
            c = raws.get(cm.counter.name)
            if c is not None and reason == OK and st.last_counter is not None \
                    and frame.timestamp - st.last_t <= self.timeout_s(cm) \
                    and c != (st.last_counter + 1) & cm.counter.mask:
                reason = COUNTER
            st.last_counter = c
            st.last_t = frame.timestamp
        if reason == OK:
            self.stats.decoded += 1
        else:
            self.stats.count_invalid(frame.channel, cm.name, reason)
        return DecodedFrame(frame.timestamp, frame.channel, cm, reason == OK, reason, values)

    # ---- batched -----------------------------------------------------------------------------
    def decode_batch(self, batch: FrameBatch) -> list[MessageColumns]:
        """Decode a batch, grouped by (channel, message), frames in their original order."""
        n = len(batch)
        self.stats.frames += n
        out: list[MessageColumns] = []
        if n == 0:
            return out
        # group rows by (channel, id, extended) with one stable sort; for 11-bit IDs on a few
        # channels the key fits 16 bits: unknown IDs are counted with a bincount and left out of
        # the sort, and numpy's stable sort of the rest is a radix sort
        if len(batch.channels) <= 15 and not batch.is_extended.any():
            key = (batch.channel.astype(np.int16) << np.int16(11)) | batch.arbitration_id.astype(np.int16)
            table = np.zeros(len(batch.channels) << 11, bool)
            for ci, ch in enumerate(batch.channels):
                for (fid, ext) in self.messages_for(ch):
                    if not ext and fid < 2048:
                        table[(ci << 11) | fid] = True
            known = table[key]
            if not known.all():
                counts = np.bincount(key[~known], minlength=len(table))
                for k in np.flatnonzero(counts):
                    c = int(counts[k])
                    uk = (batch.channels[int(k) >> 11], int(k) & 0x7FF)
                    self.stats.unknown += c
                    self.stats._unknown[uk] = self.stats._unknown.get(uk, 0) + c
                sel = np.flatnonzero(known)
                if len(sel) == 0:
                    return out
                order = sel[np.argsort(key[sel], kind="stable")]
                skey = key[order]
                return self._decode_groups(batch, order, skey, out)
        else:
            key = (batch.channel.astype(np.int64) << 33) | (batch.arbitration_id.astype(np.int64) << 1) \
                | batch.is_extended.astype(np.int64)
        order = np.argsort(key, kind="stable")
        return self._decode_groups(batch, order, key[order], out)

    def _decode_groups(self, batch: FrameBatch, order: np.ndarray, skey: np.ndarray, out: list) -> list:
        bounds = np.flatnonzero(np.diff(skey)) + 1
        starts = np.concatenate(([0], bounds))
        ends = np.concatenate((bounds, [len(order)]))
        for a, b in zip(starts, ends):
            rows = order[a:b]
            ch_name = batch.channels[int(batch.channel[rows[0]])]
            fid = int(batch.arbitration_id[rows[0]])
            ext = bool(batch.is_extended[rows[0]])
            entry = self.messages_for(ch_name).get((fid, ext))
            if entry is None:
                self.stats.unknown += len(rows)
                k = (ch_name, fid)
                self.stats._unknown[k] = self.stats._unknown.get(k, 0) + len(rows)
                continue
            out.append(self._decode_rows(batch, rows, ch_name, *entry))
        return out

    def _decode_rows(self, batch: FrameBatch, rows: np.ndarray, channel: str, cm: CompiledMessage,
                     setting: str) -> MessageColumns:
        st = self._state_for(channel, cm, setting)
        t = batch.timestamp[rows]
        dlc = batch.dlc[rows].astype(np.int64)
        width = max(batch.data.shape[1], max(s.byte_hi for s in cm.signals) + 1 if cm.signals else 0, cm.length)
        data = batch.data[rows]
        if data.shape[1] < width:
            data = np.pad(data, ((0, 0), (0, width - data.shape[1])))
        m = len(rows)
        reason = np.where(dlc < cm.length, np.int8(SHORT), np.int8(OK))
        values: dict[str, np.ndarray] = {}
        present: dict[str, np.ndarray] = {}
        raws: dict[str, np.ndarray] = {}
        words = None
        if data.shape[1] == 8:
            d8 = np.ascontiguousarray(data)
            words = (d8.view("<u8").ravel(), d8.view(">u8").ravel())
        dmin = int(dlc.min())
        all_true = np.ones(m, bool)
        for s in cm.signals:
            ok = all_true if dmin > s.byte_hi else dlc > s.byte_hi
            if s.mux_signal is not None:
                mraw = raws.get(s.mux_signal)
                if mraw is None:
                    ok = np.zeros(m, bool)
                else:
                    ok = ok & present[s.mux_signal] & np.isin(mraw, np.array(sorted(s.mux_ids), dtype=mraw.dtype))
            raw = s.raw_batch(data, words)
            raws[s.name] = raw
            val = s.scaled_batch(raw)
            if ok is not all_true and not ok.all():
                val = np.where(ok, val.astype(np.float64) if val.dtype.kind in "iu" else val, np.nan)
            values[s.name] = val
            present[s.name] = ok
        if cm.checksum is not None:
            cb = cm.checksum_byte
            can_check = (reason == OK) & (dlc > cb)
            idx = np.flatnonzero(can_check)
            if st.detecting and len(idx):
                need = DETECT_FRAMES - len(st.detect_buf)
                take = idx[:need]
                for r in take:
                    st.detect_buf.append(data[r, :dlc[r]].tobytes())
                if len(st.detect_buf) >= DETECT_FRAMES:
                    self._finish_detection(channel, cm, st)
                can_check[take] = False
            if st.algo is not None and can_check.any():
                algo = cks.ALGORITHMS[st.algo]
                # the checksum covers the frame's real payload: group rows by DLC
                dl = dlc[can_check]
                lens = [int(dl[0])] if int(dl.min()) == int(dl.max()) else np.unique(dl).tolist()
                for L in lens:
                    sel = np.flatnonzero(can_check & (dlc == L))
                    calc = algo.compute_batch(cm.frame_id, data[sel, :L], cb)
                    bad = sel[calc != data[sel, cb]]
                    reason[bad] = CHECKSUM
        if cm.counter is not None and self.check_counters:
            # previous frame's counter, or -1 when unknown (first frame, or the previous frame was
            # too short to carry one: the sequence then resyncs), carried over batch boundaries
            c = np.where(present[cm.counter.name], raws[cm.counter.name].astype(np.int64), -1)
            pc = np.concatenate(([-1 if st.last_counter is None else st.last_counter], c[:-1]))
            pt = np.concatenate(([np.nan if st.last_t is None else st.last_t], t[:-1]))
            check = (c >= 0) & (pc >= 0) & (reason == OK) & ((t - pt) <= self.timeout_s(cm))
            jump = check & (c != ((pc + 1) & cm.counter.mask))
            reason[jump] = COUNTER
            st.last_counter = None if c[-1] < 0 else int(c[-1])
            st.last_t = float(t[-1])
        valid = reason == OK
        nvalid = int(valid.sum())
        self.stats.decoded += nvalid
        for r in (SHORT, CHECKSUM, COUNTER):
            k = int((reason == r).sum())
            if k:
                self.stats.count_invalid(channel, cm.name, r, k)
        return MessageColumns(channel, cm, t, valid, reason, values, present)
