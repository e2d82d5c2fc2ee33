"""Estimates → output frames: value, std, valid bits, rolling counter and end-to-end CRC (the DBC
encoding itself is :mod:`canest.decode.encode`, shared with the simulator).

The end-to-end protection is AUTOSAR E2E profile 1/2 style: a 4-bit ``COUNTER`` that advances by
one per frame sent of a message, and a CRC-8 SAE J1850 over the frame ID (two bytes, low first)
and the payload without the CRC byte (:mod:`canest.decode.checksum`, table from ``crcmod``).

An estimate is sent valid only when it is valid, finite, within the signal's range and fresh
(refreshed within ``stale_s`` of its message). Anything else goes out with its valid bit cleared:
a NaN becomes the signal's default, an out-of-range value is clipped and marked invalid. A
missing or non-finite std is sent as the largest the signal can carry ("unknown").
"""
from __future__ import annotations

import math
from typing import Mapping, Optional

from ..decode import checksum
from ..decode.encode import MessageEncoder
from ..estimators.base import Estimate
from .outputs import OutputMessage


class E2ECounter:
    """Per-message 4-bit rolling counters (advanced only for frames actually sent)."""

    def __init__(self, bits: int = 4):
        self.modulo = 1 << bits
        self._next: dict[int, int] = {}

    def peek(self, frame_id: int) -> int:
        return self._next.get(frame_id, 0)

    def advance(self, frame_id: int) -> None:
        self._next[frame_id] = (self.peek(frame_id) + 1) % self.modulo


def e2e_crc(om: OutputMessage, data: bytes) -> int:
    return checksum.get(om.checksum).compute(om.frame_id, data, om.crc_byte)


def check_e2e(om: OutputMessage, data: bytes) -> bool:
    """True when the CRC byte of ``data`` verifies (for tests and the status reader)."""
    return om.crc is None or data[om.crc_byte] == e2e_crc(om, data)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Encoder:
    """Encodes one output message from the latest estimates (and their freshness)."""

    def __init__(self):
        self._dbc: dict[int, MessageEncoder] = {}      # per output message, compiled once

    def encode_values(self, om: OutputMessage, estimates: Mapping[str, Estimate],
                      fresh: Mapping[str, bool]) -> tuple[dict[str, float], bool]:
        """The physical signal values of ``om`` and whether the whole message is valid."""
        sig: dict[str, float] = dict(om.defaults)
        ok_by_est: dict[str, bool] = {}
        for s in om.values:
            e = estimates.get(s.estimate)
            if e is None:
                ok_by_est[s.estimate] = False
                continue
            v = e.value * s.factor if e.value is not None and math.isfinite(e.value) else math.nan
            ok = bool(e.valid) and fresh.get(s.estimate, False) and math.isfinite(v)
            if math.isfinite(v):
                c = _clip(v, s.minimum, s.maximum)
                # a value the signal cannot carry is not the estimate; half a raw step of slack
                if abs(c - v) > 0.5 * s.step:
                    ok = False
                sig[s.signal] = c
            ok_by_est[s.estimate] = ok
        for s in om.stds:
            e = estimates.get(s.estimate)
            sd = e.std * s.factor if e is not None and e.std is not None and math.isfinite(e.std) \
                and e.std >= 0 else math.inf
            sig[s.signal] = _clip(sd, s.minimum, s.maximum)
        for name, est in om.own_valid.items():
            sig[name] = 1.0 if ok_by_est.get(est, False) else 0.0
        all_ok = bool(ok_by_est) and all(ok_by_est.values())
        for name in om.group_valid:
            sig[name] = 1.0 if all_ok else 0.0
        return sig, all_ok

    def pack(self, om: OutputMessage, signals: Mapping[str, float], counter: int) -> bytes:
        """Encode physical values (:mod:`canest.decode.encode`), then set the COUNTER and fill
        the CRC."""
        sig = dict(signals)
        if om.counter:
            sig[om.counter] = counter
        if om.crc:
            sig[om.crc] = 0
        enc = self._dbc.get(om.frame_id)
        if enc is None or enc.message is not om.db_message:
            enc = self._dbc[om.frame_id] = MessageEncoder(om.db_message)
        data = bytearray(enc.encode_one(sig))
        if om.crc:
            checksum.fill(om.frame_id, data, om.crc_byte, om.checksum)
        return bytes(data)

    def status_values(self, om: OutputMessage, status: Mapping[str, float]) -> dict[str, float]:
        sig = dict(om.defaults)
        for s in om.values:
            v = status.get(s.estimate, status.get(s.signal))
            if v is not None and math.isfinite(float(v)):
                sig[s.signal] = _clip(float(v) * s.factor, s.minimum, s.maximum)
        return sig

    def actuation_values(self, om: OutputMessage, estimates: Mapping[str, Estimate],
                         fresh: Mapping[str, bool]) -> dict[str, float]:
        """The excitation request: zero torques and REQ_ABORT unless every request is valid."""
        sig, ok = self.encode_values(om, estimates, fresh)
        if not ok:
            sig = dict(om.defaults)
            if "REQ_ABORT" in sig:
                sig["REQ_ABORT"] = 1.0
        return sig


def estimate_valid_bits(om: OutputMessage, decoded: Mapping[str, float]) -> dict[str, Optional[bool]]:
    """For a decoded output frame: the valid bit that covers each estimate of ``om``."""
    out: dict[str, Optional[bool]] = {}
    own = {est: sig for sig, est in om.own_valid.items()}
    for s in om.values:
        if s.estimate in own:
            out[s.estimate] = bool(decoded[own[s.estimate]])
        elif om.group_valid:
            out[s.estimate] = all(bool(decoded[g]) for g in om.group_valid)
        else:
            out[s.estimate] = None
    return out
