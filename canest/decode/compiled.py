"""Compile cantools' message model once into bit-extraction descriptions.

cantools parses the DBC (any feature it supports: multiplexing, big-endian, signed, float, choices,
extended IDs, CAN FD). From its :class:`cantools.database.can.Message` we compile, per signal, the
byte window the signal spans, the byte order of that window, the shift and mask inside it, sign and
float handling, and scale/offset. The *same* description drives the per-frame path
(:meth:`CompiledSignal.raw_one`, Python ints) and the batched path (:meth:`CompiledSignal.raw_batch`,
numpy columns), which is why both give identical values (tested against cantools itself).

Bit numbering follows the DBC convention cantools uses: for little-endian (Intel) signals the start
bit is the LSB, bit ``8*byte + k``; for big-endian (Motorola) signals it is the MSB, bit ``8*byte + k``
with k = 7 the most significant bit of the byte.
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

COUNTER_RE = re.compile(r"(?i)^_?([a-z0-9]+_)*(counter|cntr|alive_?counter|rolling_?counter)$")
CHECKSUM_RE = re.compile(r"(?i)^_?([a-z0-9]+_)*(checksum|crc|crc8|chksum)$")


@dataclass
class CompiledSignal:
    name: str
    length: int
    little_endian: bool
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    unit: str
    byte_lo: int            # first byte of the window
    byte_hi: int            # last byte of the window (inclusive)
    shift: int              # right shift of the window integer
    mux_signal: Optional[str] = None
    mux_ids: Optional[frozenset] = None
    is_multiplexer: bool = False
    choices: Optional[dict] = None
    mask: int = field(init=False)

    def __post_init__(self):
        self.mask = (1 << self.length) - 1

    @property
    def nbytes_needed(self) -> int:
        return self.byte_hi + 1

    # ---- per frame ---------------------------------------------------------------------
    def raw_one(self, data: bytes) -> int:
        w = int.from_bytes(data[self.byte_lo:self.byte_hi + 1], "little" if self.little_endian else "big")
        raw = (w >> self.shift) & self.mask
        if self.is_signed and not self.is_float and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw

    def scaled_one(self, raw: int) -> float:
        if self.is_float:
            if self.length == 32:
                raw = struct.unpack("<f", raw.to_bytes(4, "little"))[0]
            else:
                raw = struct.unpack("<d", raw.to_bytes(8, "little"))[0]
        return raw * self.scale + self.offset

    # ---- batched -----------------------------------------------------------------------
    def raw_batch(self, data: np.ndarray, words: Optional[tuple] = None) -> np.ndarray:
        """``data``: (N, L) uint8 with L > byte_hi. Returns int64/uint64 raw values (float bits as uint64).

        ``words``: for 8-byte payloads, the payload read once as a little- and a big-endian uint64
        (``data.view('<u8')``, ``data.view('>u8')``); the window is then one shift of that word.
        """
        nb = self.byte_hi - self.byte_lo + 1
        if words is not None and self.byte_hi < 8:
            if self.little_endian:
                raw = (words[0] >> np.uint64(8 * self.byte_lo + self.shift)) & np.uint64(self.mask)
            else:
                raw = (words[1] >> np.uint64(8 * (7 - self.byte_hi) + self.shift)) & np.uint64(self.mask)
        elif nb <= 8:
            w = np.zeros(data.shape[0], dtype=np.uint64)
            for i, b in enumerate(range(self.byte_lo, self.byte_hi + 1)):
                pos = i if self.little_endian else nb - 1 - i
                w |= data[:, b].astype(np.uint64) << np.uint64(8 * pos)
            raw = (w >> np.uint64(self.shift)) & np.uint64(self.mask)
        else:  # a 64-bit signal not aligned to bytes spans 9 bytes: exact Python ints
            raw = np.array([self.raw_one(bytes(r)) & self.mask for r in data], dtype=np.uint64)
        if self.is_float:
            return raw
        if self.is_signed:
            if self.length == 64:
                return raw.view(np.int64)
            sraw = raw.astype(np.int64)
            neg = (sraw >> np.int64(self.length - 1)) & np.int64(1)
            return sraw - (neg << np.int64(self.length))
        return raw

    @property
    def exact_int(self) -> bool:
        """Integer signal with integer scaling too wide for float64: kept as integers (as cantools does)."""
        return (not self.is_float and self.length > 53 and isinstance(self.scale, int)
                and isinstance(self.offset, int))

    def scaled_batch(self, raw: np.ndarray) -> np.ndarray:
        if self.exact_int:
            if self.scale == 1 and self.offset == 0:
                return raw
            return np.array([int(r) * self.scale + self.offset for r in raw.tolist()], dtype=object)
        if self.is_float:
            if self.length == 32:
                val = raw.astype(np.uint32).view(np.float32).astype(np.float64)
            else:
                val = raw.view(np.float64)
        else:
            val = raw.astype(np.float64)
        return val * float(self.scale) + float(self.offset)


@dataclass
class CompiledMessage:
    name: str
    frame_id: int
    is_extended: bool
    is_fd: bool
    length: int
    cycle_time_s: Optional[float]
    signals: list[CompiledSignal]
    counter: Optional[CompiledSignal] = None
    checksum: Optional[CompiledSignal] = None
    checksum_byte: Optional[int] = None
    checksum_algorithm: Optional[str] = None   # DBC attribute CanestChecksum, if any
    source: Any = None                          # the cantools Message (None when read from a cache)
    declared: tuple[int, ...] = ()              # ``signals`` indices in the DBC's order

    @property
    def key(self) -> tuple[int, bool]:
        return (self.frame_id, self.is_extended)

    @property
    def fast8(self) -> tuple[list, list]:
        """For 8-byte payloads: (plain signals as shift/mask tuples on a 64-bit word, the rest).

        Plain = integer, not multiplexed, inside the first 8 bytes. Signed values are sign-extended
        with ``sbit`` (the sign bit) and ``full`` (2**length).
        """
        f = self.__dict__.get("_fast8")
        if f is None:
            fast, rest = [], []
            for s in self.signals:
                if s.is_float or s.mux_signal is not None or s.byte_hi >= 8:
                    rest.append(s)
                    continue
                sh = 8 * s.byte_lo + s.shift if s.little_endian else 8 * (7 - s.byte_hi) + s.shift
                sbit = (1 << (s.length - 1)) if s.is_signed else 0
                fast.append((s.name, s.little_endian, sh, s.mask, sbit, 1 << s.length, s.scale, s.offset))
            f = (fast, rest)
            self.__dict__["_fast8"] = f
        return f

    @property
    def min_length(self) -> int:
        """Bytes a frame must have for every signal to be decodable (cantools' message length)."""
        return self.length

    @property
    def declared_signals(self) -> list[CompiledSignal]:
        """The signals in the order the DBC declares them (``signals`` has multiplexers first)."""
        return [self.signals[i] for i in self.declared] if self.declared else list(self.signals)

    def signal_by_name(self, name: str) -> CompiledSignal:
        """The signal called ``name`` (the last declared of that name, as cantools' lookup);
        KeyError when there is none."""
        by_name = self.__dict__.get("_by_name")
        if by_name is None:
            by_name = self.__dict__["_by_name"] = {s.name: s for s in self.declared_signals}
        return by_name[name]


def _window(sig) -> tuple[int, int, int, bool]:
    length = sig.length
    if sig.byte_order == "little_endian":
        lo = sig.start // 8
        hi = (sig.start + length - 1) // 8
        shift = sig.start - 8 * lo
        return lo, hi, shift, True
    # Motorola: start is the MSB. Walk the sawtooth numbering to find the LSB bit.
    msb_byte, msb_bit = divmod(sig.start, 8)
    # position of the MSB counted from the first bit of the frame in big-endian bit order
    msb_pos = 8 * msb_byte + (7 - msb_bit)
    lsb_pos = msb_pos + length - 1
    lo = msb_byte
    hi = lsb_pos // 8
    shift = 7 - (lsb_pos % 8)
    return lo, hi, shift, False


def compile_message(msg) -> CompiledMessage:
    sigs: list[CompiledSignal] = []
    for s in msg.signals:
        lo, hi, shift, le = _window(s)
        mux_ids = frozenset(s.multiplexer_ids) if s.multiplexer_ids else None
        conv = s.conversion
        scale = conv.scale
        offset = conv.offset
        sigs.append(CompiledSignal(
            name=s.name, length=s.length, little_endian=le, is_signed=s.is_signed,
            is_float=s.is_float, scale=scale, offset=offset, unit=s.unit or "",
            byte_lo=lo, byte_hi=hi, shift=shift, mux_signal=s.multiplexer_signal,
            mux_ids=mux_ids, is_multiplexer=bool(s.is_multiplexer),
            choices={int(k): str(v) for k, v in s.choices.items()} if s.choices else None))
    # multiplexers first so their values are known when a multiplexed signal is decoded
    declared = list(sigs)
    order = {s.name: i for i, s in enumerate(sigs)}
    sigs.sort(key=lambda s: (0 if s.is_multiplexer else 1, _mux_depth(s, {x.name: x for x in sigs}), order[s.name]))
    position = {id(s): i for i, s in enumerate(sigs)}
    cycle = msg.cycle_time
    cm = CompiledMessage(
        name=msg.name, frame_id=msg.frame_id, is_extended=bool(msg.is_extended_frame),
        is_fd=bool(getattr(msg, "is_fd", False)), length=msg.length,
        cycle_time_s=(cycle / 1000.0) if cycle else None, signals=sigs, source=msg,
        declared=tuple(position[id(s)] for s in declared))
    for s in sigs:
        if s.mux_signal is not None:
            continue
        if cm.counter is None and COUNTER_RE.match(s.name) and not s.is_float and s.scale == 1 and s.offset == 0:
            cm.counter = s
        if cm.checksum is None and CHECKSUM_RE.match(s.name) and s.length == 8 and s.shift == 0 \
                and s.byte_lo == s.byte_hi:
            cm.checksum = s
            cm.checksum_byte = s.byte_lo
    try:
        attr = msg.dbc.attributes.get("CanestChecksum") if msg.dbc is not None else None
        if attr is not None and attr.value:
            cm.checksum_algorithm = str(attr.value)
    except AttributeError:
        pass
    return cm


def _mux_depth(s: CompiledSignal, by_name: dict) -> int:
    d, cur, seen = 0, s, set()
    while cur.mux_signal is not None and cur.mux_signal in by_name and cur.name not in seen:
        seen.add(cur.name)
        cur = by_name[cur.mux_signal]
        d += 1
    return d


def compile_database(db) -> dict[tuple[int, bool], CompiledMessage]:
    return {cm.key: cm for cm in (compile_message(m) for m in db.messages)}


@dataclass
class CompiledDbc:
    """One DBC file compiled: every message in the file's order, looked up by (frame ID,
    extended) and by name as cantools looks them up (the last of a key or name wins).
    ``database`` is the cantools Database when this process parsed the file (None when the
    compiled messages came from :mod:`canest.decode.dbc_cache`)."""

    path: str
    strict: bool
    messages: list[CompiledMessage]
    database: Any = None

    @property
    def table(self) -> dict[tuple[int, bool], CompiledMessage]:
        """The messages by (frame ID, extended): what :class:`~canest.decode.Decoder` decodes."""
        t = self.__dict__.get("_table")
        if t is None:
            t = self.__dict__["_table"] = {cm.key: cm for cm in self.messages}
        return t

    def message_by_name(self, name: str) -> CompiledMessage:
        """The message called ``name``; KeyError when there is none."""
        by_name = self.__dict__.get("_by_name")
        if by_name is None:
            by_name = self.__dict__["_by_name"] = {cm.name: cm for cm in self.messages}
        return by_name[name]

    @classmethod
    def from_database(cls, db, path: str, strict: bool) -> "CompiledDbc":
        return cls(path=path, strict=strict, messages=[compile_message(m) for m in db.messages],
                   database=db)
