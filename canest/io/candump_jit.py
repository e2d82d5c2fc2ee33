"""Optional compiled candump scanner (numba). Same output as :func:`canest.io.candump.parse_chunk`'s
numpy tiers, one pass per line in machine code; used unless ``CANEST_JIT=off``
(:mod:`canest.kernels.jit`).

Per line its columns (CAN FD's flags nibble in ``flags``) and a status: 0 data frame, 1 remote
frame, 2 error frame, 3 blank, 4 anything else (handed to the per-line parser, which reads it or
reports what is wrong).
"""
from __future__ import annotations

import numpy as np

from ..kernels.jit import mode as _jit_mode

try:  # pragma: no cover - exercised when numba is installed
    if _jit_mode() == "off":
        raise ImportError("disabled by CANEST_JIT=off")
    from numba import njit
    AVAILABLE = True
except (ImportError, OSError):  # pragma: no cover - OSError: no executable memory for a JIT
    AVAILABLE = False

POW10 = np.array([10.0 ** k for k in range(23)])


def _hex(c):
    """Value of one hex digit (ASCII code ``c``), -1 if it is not one."""
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


def _skip_spaces(buf, j, e):
    while j < e and buf[j] == 32:
        j += 1
    return j


def _timestamp(buf, j, e):
    """``(digits.digits)`` from ``buf[j]`` (just after the '('): (j after ')', mantissa, digits
    after the dot (-1: none), ok)."""
    mant = 0
    ndig = 0
    frac = -1
    while j < e:
        c = buf[j]
        if 48 <= c <= 57:
            mant = mant * 10 + (c - 48)
            ndig += 1
            if frac >= 0:
                frac += 1
        elif c == 46 and frac < 0:
            frac = 0
        else:
            break
        j += 1
    ok = j < e and buf[j] == 41 and 0 < ndig <= 16 and mant < 9007199254740992
    return j + 1, mant, frac, ok


def _channel_key(buf, j, e):
    """The channel name from ``buf[j]`` as a little-endian key of up to 8 bytes: (j, key, length)."""
    cs = j
    key = np.uint64(0)
    while j < e and buf[j] != 32:
        if j - cs < 8:
            key |= np.uint64(buf[j]) << np.uint64(8 * (j - cs))
        j += 1
    return j, key, j - cs


def _hex_id(buf, j, e):
    """Hex digits from ``buf[j]``: (j after them, value, number of digits)."""
    idv = 0
    nid = 0
    while j < e:
        v = _hex(buf[j])
        if v < 0:
            break
        idv = idv * 16 + v
        nid += 1
        j += 1
    return j, idv, nid


def _payload(buf, j, e, row, maxb):
    """Hex pairs from ``buf[j]`` to the end of the line into ``row``: (bytes, ok). Anything else
    on the line (a space, an odd digit, too many bytes) is not ok and clears what was written."""
    nb = 0
    ok = True
    while j < e:
        c = buf[j]
        if c == 32 or c == 9 or j + 1 >= e or nb >= maxb:
            ok = False
            break
        h = _hex(buf[j])
        lo = _hex(buf[j + 1])
        if h < 0 or lo < 0:
            ok = False
            break
        row[nb] = h * 16 + lo
        nb += 1
        j += 2
    if not ok:
        for k in range(nb):
            row[k] = 0
    return nb, ok


def _scan_line(buf, s, e, pow10, i, ts, ckey, cid, ext, fd, dlc, data, flags):
    """One line ``buf[s:e]``: its status (see the module docstring), its columns filled in."""
    j = s
    while j < e and (buf[j] == 32 or buf[j] == 9):
        j += 1
    if j == e:
        return 3                                    # blank
    if buf[j] != 40:                                # '('
        return 4
    j, mant, frac, ok = _timestamp(buf, j + 1, e)
    if not ok or j >= e or buf[j] != 32:
        return 4
    j, key, clen = _channel_key(buf, _skip_spaces(buf, j, e), e)
    if clen == 0 or clen > 8 or j >= e:
        return 4
    j, idv, nid = _hex_id(buf, _skip_spaces(buf, j, e), e)
    if nid == 0 or nid > 8 or j >= e or buf[j] != 35:   # '#'
        return 4
    j += 1
    is_ext = nid > 3
    if idv > (0x1FFFFFFF if is_ext else 0x7FF):
        return 4
    is_fd = False
    fl = 0
    if j < e and buf[j] == 35:                      # '##': CAN FD, then the flags digit
        is_fd = True
        j += 1
        if j >= e or _hex(buf[j]) < 0:
            return 4
        fl = _hex(buf[j])                           # 1 BRS, 2 ESI
        j += 1
    elif j < e and (buf[j] == 82 or buf[j] == 114):  # 'R' remote
        return 1
    if is_ext and nid == 8 and (idv & 0x20000000):
        return 2                                    # error frame
    nb, ok = _payload(buf, j, e, data[i], 64 if is_fd else 8)
    if not ok:
        return 4
    ts[i] = mant / pow10[frac] if frac > 0 else float(mant)
    ckey[i] = key
    cid[i] = idv
    ext[i] = is_ext
    fd[i] = is_fd
    dlc[i] = nb
    flags[i] = fl
    return 0


def _scan_py(buf, starts, ends, pow10, ts, ckey, cid, ext, fd, dlc, data, flags, status):
    for i in range(starts.shape[0]):
        status[i] = _scan_line(buf, starts[i], ends[i], pow10, i, ts, ckey, cid, ext, fd, dlc, data, flags)


if AVAILABLE:  # pragma: no cover
    # the steps first: numba binds the functions a jitted function calls when it compiles it
    _hex = njit(cache=True, nogil=True)(_hex)
    _skip_spaces = njit(cache=True, nogil=True)(_skip_spaces)
    _timestamp = njit(cache=True, nogil=True)(_timestamp)
    _channel_key = njit(cache=True, nogil=True)(_channel_key)
    _hex_id = njit(cache=True, nogil=True)(_hex_id)
    _payload = njit(cache=True, nogil=True)(_payload)
    _scan_line = njit(cache=True, nogil=True)(_scan_line)
    _scan = njit(cache=True, nogil=True)(_scan_py)
else:
    _scan = None


def scan(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, width: int):
    n = len(starts)
    ts = np.zeros(n)
    ckey = np.zeros(n, np.uint64)
    cid = np.zeros(n, np.uint32)
    ext = np.zeros(n, np.bool_)
    fd = np.zeros(n, np.bool_)
    dlc = np.zeros(n, np.uint8)
    data = np.zeros((n, width), np.uint8)
    flags = np.zeros(n, np.uint8)
    status = np.zeros(n, np.uint8)
    _scan(arr, starts.astype(np.int64), ends.astype(np.int64), POW10, ts, ckey, cid, ext, fd, dlc, data,
          flags, status)
    return ts, ckey, cid, ext, fd, dlc, data, flags, status
