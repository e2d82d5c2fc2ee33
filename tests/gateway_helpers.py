"""Independent readers for the gateway tests: a bitwise CRC-8 SAE J1850 and cantools decoding."""
from pathlib import Path

import cantools

ROOT = Path(__file__).resolve().parents[1]
CANEST_DBC = ROOT / "dbc" / "canest.dbc"


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850, bit by bit from the standard's parameters (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_ok(frame_id: int, data: bytes) -> bool:
    """The CRC at byte 7 over the ID (low byte first) and bytes 0..6."""
    return data[7] == crc8_sae_j1850(bytes((frame_id & 0xFF, frame_id >> 8)) + bytes(data[:7]))


def output_db():
    return cantools.database.load_file(str(CANEST_DBC))


def counter_of(db, frame_id, data) -> int:
    return int(db.decode_message(frame_id, data, decode_choices=False)["COUNTER"])
