"""Frame checksums, pluggable by name (as opendbc's CANParser does it).

An algorithm computes the value the CHECKSUM/CRC signal of a frame must hold, for one frame
(``compute``) or for a batch of frames of one message at once (``compute_batch``, numpy).

- ``crc8_sae_j1850``: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF; AUTOSAR E2E profile
  1/2 style) over the frame ID as two bytes, low byte first, then the payload without the checksum
  byte. The table comes from ``crcmod``; the batched path uses the same table column by column.
- ``toyota``: opendbc's Toyota checksum: (DLC + the bytes of the frame ID + every payload byte
  except the checksum byte) & 0xFF.

Both need an 8-bit, byte-aligned checksum signal; its byte index is passed in.
"""
from __future__ import annotations

from typing import Callable

import crcmod
import numpy as np

# crcmod's initCrc is the register start value XOR xorOut: 0xFF ^ 0xFF = 0x00 for SAE J1850.
_J1850 = crcmod.Crc(0x11D, initCrc=0x00, rev=False, xorOut=0xFF)
_J1850_TABLE = np.array(_J1850.table, dtype=np.uint8)
_crc8_j1850 = crcmod.mkCrcFun(0x11D, initCrc=0x00, rev=False, xorOut=0xFF)


def _without(data: bytes, idx: int) -> bytes:
    return data[:idx] + data[idx + 1:]


class ChecksumAlgorithm:
    name: str = ""

    def compute(self, frame_id: int, data: bytes, checksum_byte: int) -> int:
        raise NotImplementedError

    def compute_batch(self, frame_id: int, data: np.ndarray, checksum_byte: int) -> np.ndarray:
        """``data``: (N, L) uint8; returns (N,) uint8."""
        raise NotImplementedError


class Crc8SaeJ1850(ChecksumAlgorithm):
    name = "crc8_sae_j1850"

    def compute(self, frame_id, data, checksum_byte):
        return _crc8_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + _without(bytes(data), checksum_byte))

    def compute_batch(self, frame_id, data, checksum_byte):
        n = data.shape[0]
        reg = np.full(n, 0xFF, dtype=np.uint8)
        for b in (frame_id & 0xFF, (frame_id >> 8) & 0xFF):
            reg = _J1850_TABLE[reg ^ np.uint8(b)]
        for col in range(data.shape[1]):
            if col != checksum_byte:
                reg = _J1850_TABLE[reg ^ data[:, col]]
        return reg ^ np.uint8(0xFF)


class ToyotaChecksum(ChecksumAlgorithm):
    name = "toyota"

    @staticmethod
    def _id_sum(frame_id: int) -> int:
        s, a = 0, frame_id
        while a:
            s += a & 0xFF
            a >>= 8
        return s

    def compute(self, frame_id, data, checksum_byte):
        d = bytes(data)
        return (len(d) + self._id_sum(frame_id) + sum(_without(d, checksum_byte))) & 0xFF

    def compute_batch(self, frame_id, data, checksum_byte):
        s = data.astype(np.uint32).sum(axis=1) - data[:, checksum_byte].astype(np.uint32)
        return ((s + data.shape[1] + self._id_sum(frame_id)) & 0xFF).astype(np.uint8)


ALGORITHMS: dict[str, ChecksumAlgorithm] = {}


def register(algo: ChecksumAlgorithm) -> ChecksumAlgorithm:
    """Add an algorithm; configs then name it in ``dbc.files[].checksum``."""
    ALGORITHMS[algo.name] = algo
    return algo


register(Crc8SaeJ1850())
register(ToyotaChecksum())


def get(name: str) -> ChecksumAlgorithm:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"unknown checksum algorithm {name!r} (known: {', '.join(sorted(ALGORITHMS))})") from None


def fill(frame_id: int, data: bytearray, checksum_byte: int, algorithm: str) -> bytearray:
    """Write the checksum into ``data`` in place (for encoders: simulator, gateway)."""
    data[checksum_byte] = get(algorithm).compute(frame_id, bytes(data), checksum_byte)
    return data
