"""What python-can's readers accept too leniently, checked per message; and the CAN FD flags of
TRC 2.x lines as PEAK defines them (:func:`flag_fix`).

- :func:`bad_frame`: a message that is not a frame canest should use (a DLC that disagrees with
  the data, a non-finite time, an ID out of range); :func:`bad_frames` the same over columns;
- :func:`line_check`: a text line python-can read wrongly (a CSV flag other than 0/1, an
  ASC/TRC data byte of one hex digit);
- :func:`flag_fix`: TRC 2.x ``FB`` is BRS, ``FE`` ESI, ``BI`` both (python-can 4.6 reads ``FE``
  as BRS and ESI and ``BI`` as ESI alone).
"""
from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

if TYPE_CHECKING:
    import can

_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def bad_frame(msg: can.Message) -> Optional[str]:
    """Why a message python-can built is not a frame canest should use (None: it is fine).

    A classic frame's DLC 9..15 is legal with 8 data bytes (python-can's ASC reader hands it
    over as the CAN FD length of that code: 12..64); a CAN FD frame's data must be as long as
    its DLC says (python-can keeps the code or the length, depending on the format)."""
    if not math.isfinite(msg.timestamp):
        return f"timestamp {msg.timestamp} is not finite"
    n = len(msg.data)
    if not msg.is_fd:
        if n > 8:
            return f"{n} data bytes in a classic CAN frame"
        if msg.dlc != n and not (n == 8 and (9 <= msg.dlc <= 15 or msg.dlc in _FD_LENGTHS[9:])):
            return f"DLC {msg.dlc} but {n} data bytes (line cut off?)"
    elif n != msg.dlc and not (msg.dlc <= 15 and n == _FD_LENGTHS[msg.dlc]):
        return f"CAN FD DLC {msg.dlc} but {n} data bytes (line cut off?)"
    if msg.arbitration_id < 0 or msg.arbitration_id >= (1 << (29 if msg.is_extended_id else 11)):
        return f"arbitration ID 0x{msg.arbitration_id:X} out of range"
    return None


def bad_frames(t: np.ndarray, aid: np.ndarray, ext: np.ndarray, fd: np.ndarray, dlc: np.ndarray,
               n: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
    """:func:`bad_frame` over columns (time, ID, extended, CAN FD, the message's DLC, its data
    length): a bool mask of the rows that are not frames, and why for each ({row: why})."""
    dlc, n = dlc.astype(np.int64), n.astype(np.int64)
    fd_len = np.asarray(_FD_LENGTHS)
    bad_t = ~np.isfinite(t)
    too_long = ~fd & (n > 8)
    classic_code = (n == 8) & (((dlc >= 9) & (dlc <= 15)) | np.isin(dlc, fd_len[9:]))
    classic_dlc = ~fd & ~too_long & (dlc != n) & ~classic_code
    fd_dlc = fd & (n != dlc) & ~((dlc <= 15) & (n == fd_len[np.clip(dlc, 0, 15)]))
    bad_id = aid.astype(np.int64) >= np.where(ext, 1 << 29, 1 << 11)
    bad = bad_t | too_long | classic_dlc | fd_dlc | bad_id
    why = {}
    for i in np.flatnonzero(bad).tolist():
        if bad_t[i]:
            why[i] = f"timestamp {t[i]} is not finite"
        elif too_long[i]:
            why[i] = f"{int(n[i])} data bytes in a classic CAN frame"
        elif classic_dlc[i]:
            why[i] = f"DLC {int(dlc[i])} but {int(n[i])} data bytes (line cut off?)"
        elif fd_dlc[i]:
            why[i] = f"CAN FD DLC {int(dlc[i])} but {int(n[i])} data bytes (line cut off?)"
        else:
            why[i] = f"arbitration ID 0x{int(aid[i]):X} out of range"
    return bad, why


def line_check(base: str, header_text: str) -> Callable[[str, can.Message], Optional[str]]:
    """What python-can accepts too leniently: a CSV flag other than 0/1 reads as 0; a data byte of
    one hex digit (an ASC/TRC line cut inside its last byte) reads as a different value."""
    if base == ".csv":
        def csv_flags(line: str, msg) -> Optional[str]:
            f = line.strip().split(",")
            if len(f) == 7 and any(x not in ("0", "1") for x in f[2:5]):
                return f"extended/remote/error flags must be 0 or 1, got {','.join(f[2:5])}"
            return None
        return csv_flags
    if base in (".asc", ".trc") and not re.search(r"^\s*base\s+dec", header_text, re.I | re.M):
        def hex_bytes(line: str, msg) -> Optional[str]:
            n = len(msg.data)
            if msg.is_remote_frame or n == 0:
                return None
            parts = line.split()
            if base == ".asc":
                if len(parts) < 6 or not parts[1].isdigit() or parts[3].lower() not in ("rx", "tx"):
                    return None               # CAN FD and other layouts: python-can's parse stands
                if parts[4].lower() != "d":
                    return f"expected d (a data frame) after {parts[3]}, got {parts[4]}"
                try:
                    dlc = int(parts[5], 16)
                except ValueError:
                    return f"DLC must be one hex digit, got {parts[5]}"
                if min(dlc, 8) != n:
                    return f"DLC {parts[5]} but {n} data bytes read"
                toks = parts[6:6 + n]
            else:
                toks = parts[-n:]
            if any(len(t) != 2 for t in toks):
                return f"data bytes must be two hex digits each, got {' '.join(toks)}"
            return None
        return hex_bytes
    return lambda line, msg: None


_PCAN_FD_TYPES = {"FD": (False, False), "FB": (True, False), "FE": (False, True), "BI": (True, True)}


def flag_fix(base: str, header_text: str) -> Optional[Callable[[str, can.Message], None]]:
    """TRC 2.x: a CAN FD frame's BRS and ESI from its type column (``$COLUMNS``' ``T``), as PEAK
    defines them; None for the other formats (python-can's flags stand)."""
    if base != ".trc":
        return None
    m = re.search(r"^;\$COLUMNS=(\S+)", header_text, re.M)
    cols = m.group(1).split(",") if m else []
    if "T" not in cols:
        return None
    k = cols.index("T")

    def fix(line: str, msg: can.Message) -> None:
        if msg.is_fd:
            parts = line.split()
            if k < len(parts) and parts[k] in _PCAN_FD_TYPES:
                msg.bitrate_switch, msg.error_state_indicator = _PCAN_FD_TYPES[parts[k]]
    return fix
