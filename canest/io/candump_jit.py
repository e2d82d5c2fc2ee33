"""Optional compiled candump scanner (numba). Same output as :func:`canest.io.candump.parse_chunk`'s
numpy tiers, one pass per line in machine code; used when numba is installed
(``pip install 'canest[fast]'``) unless ``CANEST_NO_JIT=1``.

Status per line: 0 data frame, 1 remote frame, 2 error frame, 3 blank, 4 anything else (handed to
the per-line parser, which reads it or reports what is wrong).
"""
from __future__ import annotations

import os

import numpy as np

try:  # pragma: no cover - exercised when numba is installed
    if os.environ.get("CANEST_NO_JIT"):
        raise ImportError("disabled by CANEST_NO_JIT")
    from numba import njit
    AVAILABLE = True
except ImportError:  # pragma: no cover
    AVAILABLE = False

POW10 = np.array([10.0 ** k for k in range(23)])


def _scan_py(buf, starts, ends, pow10, ts, ckey, cid, ext, fd, dlc, data, status):
    n = starts.shape[0]
    for i in range(n):
        s = starts[i]
        e = ends[i]
        # blank or comment line
        j = s
        while j < e and (buf[j] == 32 or buf[j] == 9):
            j += 1
        if j == e:
            status[i] = 3
            continue
        status[i] = 4
        if buf[j] != 40:  # '('
            continue
        j += 1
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
        if j >= e or buf[j] != 41 or ndig == 0 or ndig > 16 or mant >= 9007199254740992:
            continue
        j += 1
        if j >= e or buf[j] != 32:
            continue
        while j < e and buf[j] == 32:
            j += 1
        # channel: up to 8 bytes, as a little-endian key
        cs = j
        key = np.uint64(0)
        while j < e and buf[j] != 32:
            if j - cs < 8:
                key |= np.uint64(buf[j]) << np.uint64(8 * (j - cs))
            j += 1
        clen = j - cs
        if clen == 0 or clen > 8 or j >= e:
            continue
        while j < e and buf[j] == 32:
            j += 1
        # ID
        idv = 0
        nid = 0
        while j < e:
            c = buf[j]
            if 48 <= c <= 57:
                v = c - 48
            elif 65 <= c <= 70:
                v = c - 55
            elif 97 <= c <= 102:
                v = c - 87
            else:
                break
            idv = idv * 16 + v
            nid += 1
            j += 1
        if nid == 0 or nid > 8 or j >= e or buf[j] != 35:
            continue
        j += 1
        is_ext = nid > 3
        if is_ext and idv > 0x1FFFFFFF:
            continue
        if not is_ext and idv > 0x7FF:
            continue
        is_fd = False
        if j < e and buf[j] == 35:
            is_fd = True
            j += 1
            if j >= e:
                continue
            c = buf[j]
            if not ((48 <= c <= 57) or (65 <= c <= 70) or (97 <= c <= 102)):
                continue
            j += 1
        elif j < e and (buf[j] == 82 or buf[j] == 114):  # 'R' remote
            status[i] = 1
            continue
        if is_ext and nid == 8 and (idv & 0x20000000):
            status[i] = 2
            continue
        # payload: hex pairs to the end of the line (anything after it: slow path)
        nb = 0
        ok = True
        maxb = 64 if is_fd else 8
        while j < e:
            c = buf[j]
            if c == 32 or c == 9:
                ok = False
                break
            if j + 1 >= e:
                ok = False
                break
            hi = buf[j]
            lo = buf[j + 1]
            if 48 <= hi <= 57:
                h = hi - 48
            elif 65 <= hi <= 70:
                h = hi - 55
            elif 97 <= hi <= 102:
                h = hi - 87
            else:
                ok = False
                break
            if 48 <= lo <= 57:
                l = lo - 48
            elif 65 <= lo <= 70:
                l = lo - 55
            elif 97 <= lo <= 102:
                l = lo - 87
            else:
                ok = False
                break
            if nb >= maxb:
                ok = False
                break
            data[i, nb] = h * 16 + l
            nb += 1
            j += 2
        if not ok:
            for k in range(nb):
                data[i, k] = 0
            continue
        ts[i] = mant / pow10[frac] if frac > 0 else float(mant)
        ckey[i] = key
        cid[i] = idv
        ext[i] = is_ext
        fd[i] = is_fd
        dlc[i] = nb
        status[i] = 0


if AVAILABLE:  # pragma: no cover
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
    status = np.zeros(n, np.uint8)
    _scan(arr, starts.astype(np.int64), ends.astype(np.int64), POW10, ts, ckey, cid, ext, fd, dlc, data, status)
    return ts, ckey, cid, ext, fd, dlc, data, status
