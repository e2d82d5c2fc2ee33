"""DBC encoding: physical values → payloads of one cantools message, many frames at once (numpy)
or one frame at a time, bit-identical to ``Message.encode(values, scaling=True, strict=True)``
after clipping to the DBC ranges. The simulator encodes its recordings with it, the gateway its
output frames.

A message is compiled once into, per signal, the (byte, bit) destination of each raw bit:

- little endian (Intel, ``@1``): raw bit j sits at position ``start + j`` (bit 0 = LSB of byte 0);
- big endian (Motorola, ``@0``): the DBC start bit is the MSB, in the sawtooth numbering; the next
  lower bit is at ``p − 1``, or ``p + 15`` when ``p`` is bit 0 of its byte.

Physical values are clipped to the signal's [minimum, maximum] (the strict check cantools does),
turned into raw integers with cantools' rule ``round((value − offset) / scale)`` (round half to
even, as Python's ``round``), clipped to what the bit length can hold, and masked to two's
complement for signed signals. IEEE float signals are written through their bit pattern.
A NaN becomes raw 0. Multiplexed messages: the multiplexer's value is given per frame like any
signal, and a multiplexed signal is written only into the frames whose multiplexer value selects it
(as cantools' ``encode`` with that multiplexer value does).

Both paths use the same description: :meth:`MessageEncoder.encode` moves raw bits into a
``(N, length)`` array, :meth:`MessageEncoder.encode_one` ORs each raw value, shifted once, into the
frame read as one little-endian (Intel signals) and one big-endian (Motorola signals) integer —
a Motorola signal's bits are consecutive in the big-endian reading, as an Intel signal's are in
the little-endian one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np


def bit_positions(start: int, length: int, byte_order: str) -> list[int]:
    """Frame bit position (byte·8 + bit) of raw bit j, for j = 0 (LSB) … length − 1."""
    if byte_order == "little_endian":
        return [start + j for j in range(length)]
    pos, msb_first = start, []
    for _ in range(length):
        msb_first.append(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return msb_first[::-1]


@dataclass(frozen=True)
class _Sig:
    name: str
    positions: tuple[int, ...]
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    initial_raw: int
    mux_signal: str | None = None          # multiplexer this signal depends on
    mux_ids: tuple[int, ...] = ()          # multiplexer values that select it
    big_endian: bool = False
    shift: int = 0                         # raw bit 0's index in the frame read as one integer


def _frame_shift(pos0: int, big_endian: bool, length: int) -> int:
    """Raw bit 0's index in the frame read as a little- (Intel) or big-endian (Motorola) integer."""
    return (length - 1 - pos0 // 8) * 8 + pos0 % 8 if big_endian else pos0


class MessageEncoder:
    """``MessageEncoder(message).encode({signal: array, ...}) -> (N, length) uint8``;
    ``.encode_one({signal: value, ...}) -> bytes`` for a single frame.

    Signals left out are written as their raw initial value (cantools' ``initial``, else 0).
    """

    def __init__(self, message):
        self.message = message
        self.length = message.length
        sigs = []
        for s in message.signals:
            pos = bit_positions(s.start, s.length, s.byte_order)
            if max(pos) >= 8 * message.length or min(pos) < 0:
                raise ValueError(f"{message.name}.{s.name}: bits outside the {message.length}-byte frame")
            init = 0
            if s.raw_initial is not None:
                init = int(s.raw_initial)
            big = s.byte_order != "little_endian"
            sigs.append(_Sig(s.name, tuple(pos), s.length, bool(s.is_signed), bool(s.is_float),
                             float(s.scale), float(s.offset), s.minimum, s.maximum, init,
                             s.multiplexer_signal, tuple(s.multiplexer_ids or ()), big,
                             _frame_shift(pos[0], big, message.length)))
        self.signals = {s.name: s for s in sigs}

    def multiplexer_values(self) -> dict[str, list[int]]:
        """Each multiplexer signal with the values that select at least one signal."""
        out: dict[str, set[int]] = {}
        for s in self.signals.values():
            if s.mux_signal is not None:
                out.setdefault(s.mux_signal, set()).update(s.mux_ids)
        return {k: sorted(v) for k, v in out.items()}

    def byte_of(self, signal: str) -> int:
        """The single byte an 8-bit byte-aligned signal (a CHECKSUM) occupies."""
        bytes_ = {p // 8 for p in self.signals[signal].positions}
        if len(bytes_) != 1:
            raise ValueError(f"{self.message.name}.{signal} is not contained in one byte")
        return bytes_.pop()

    def raw(self, signal: str, values) -> np.ndarray:
        """Physical → raw (as uint64 bit pattern of ``length`` bits)."""
        s = self.signals[signal]
        v = np.asarray(values, dtype=np.float64)
        if s.minimum is not None or s.maximum is not None:
            v = np.clip(v, s.minimum if s.minimum is not None else -np.inf,
                        s.maximum if s.maximum is not None else np.inf)
        if s.is_float:
            if s.length == 32:
                return ((v - s.offset) / s.scale).astype("<f4").view("<u4").astype(np.uint64)
            return ((v - s.offset) / s.scale).astype("<f8").view("<u8").astype(np.uint64)
        r = np.nan_to_num(np.rint((v - s.offset) / s.scale), nan=0.0)
        lo, hi = _raw_range(s)
        r = np.clip(r, lo, hi).astype(np.int64)
        mask = np.uint64((1 << s.length) - 1) if s.length < 64 else np.uint64(0xFFFFFFFFFFFFFFFF)
        return r.astype(np.uint64) & mask

    def raw_one(self, signal: str, value: float) -> int:
        """Physical → raw for one value, by the rule of :meth:`raw` (Python ints)."""
        s = self.signals[signal]
        if s.is_float:
            return int(self.raw(signal, value))
        v = float(value)
        if s.minimum is not None and v < s.minimum:
            v = s.minimum
        if s.maximum is not None and v > s.maximum:
            v = s.maximum
        lo, hi = _raw_range(s)
        r = (v - s.offset) / s.scale
        r = 0 if math.isnan(r) else hi if r > hi else lo if r < lo else round(r)
        return r & ((1 << s.length) - 1)

    def encode(self, values: Mapping[str, object], n: int | None = None) -> np.ndarray:
        if n is None:
            n = len(next(iter(values.values())))
        data = np.zeros((n, self.length), dtype=np.uint8)
        for name, s in self.signals.items():
            if name in values:
                raw = np.broadcast_to(self.raw(name, values[name]), (n,))
            elif s.initial_raw:
                raw = np.full(n, s.initial_raw & ((1 << s.length) - 1), dtype=np.uint64)
            else:
                continue
            if s.mux_signal is not None:
                sel = np.broadcast_to(np.asarray(values.get(s.mux_signal, self.signals[s.mux_signal].initial_raw)), (n,))
                raw = np.where(np.isin(np.rint(sel).astype(np.int64), s.mux_ids), raw, np.uint64(0))
            for j, pos in enumerate(s.positions):
                bit = ((raw >> np.uint64(j)) & np.uint64(1)).astype(np.uint8)
                data[:, pos // 8] |= bit << np.uint8(pos % 8)
        return data

    def encode_one(self, values: Mapping[str, float]) -> bytes:
        """One frame, bit-identical to the row :meth:`encode` gives for the same values."""
        le = be = 0
        for name, s in self.signals.items():
            if name in values:
                raw = self.raw_one(name, values[name])
            elif s.initial_raw:
                raw = s.initial_raw & ((1 << s.length) - 1)
            else:
                continue
            if s.mux_signal is not None:
                sel = values.get(s.mux_signal, self.signals[s.mux_signal].initial_raw)
                if round(float(sel)) not in s.mux_ids:
                    continue
            if s.big_endian:
                be |= raw << s.shift
            else:
                le |= raw << s.shift
        n = self.length
        return (le | int.from_bytes(be.to_bytes(n, "big"), "little")).to_bytes(n, "little")

    def set_raw(self, data: np.ndarray, signal: str, raw) -> None:
        """Overwrite one signal's raw bits in already-encoded frames (counters)."""
        s = self.signals[signal]
        raw = np.broadcast_to(np.asarray(raw, dtype=np.uint64), (data.shape[0],))
        for j, pos in enumerate(s.positions):
            b, k = pos // 8, np.uint8(pos % 8)
            data[:, b] &= np.uint8(~(1 << int(k)) & 0xFF)
            data[:, b] |= ((raw >> np.uint64(j)) & np.uint64(1)).astype(np.uint8) << k


def _raw_range(s: _Sig) -> tuple[int, int]:
    """The raw integers a signal's bits hold."""
    if s.signed:
        return -(2 ** (s.length - 1)), 2 ** (s.length - 1) - 1
    return 0, 2 ** s.length - 1
