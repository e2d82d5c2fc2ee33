"""Frames lost before canest reads them, where the kernel counts them for a python-can bus that is
not read through SocketCAN: the datagrams dropped on a UDP socket (python-can ``udp_multicast``)
whose receive buffer was full, from ``/proc/net/udp`` and ``/proc/net/udp6``. (A SocketCAN
socket's count comes with every frame, ``SO_RXQ_OVFL``: :func:`~canest.daemon.link.read_socketcan`.)
"""
from __future__ import annotations

import os
import stat
from typing import Callable, Optional

_UDP_TABLES = ("/proc/net/udp", "/proc/net/udp6")


def _udp_drops(table: str, inode: str) -> Optional[int]:
    """The kernel's count of datagrams dropped on the UDP socket ``inode`` (its receive buffer
    was full), from ``/proc/net/udp{,6}``; None when the socket is not in ``table``."""
    try:
        with open(table) as f:
            next(f, None)
            for line in f:
                fields = line.split()
                if len(fields) >= 13 and fields[9] == inode:
                    return int(fields[12])
    except (OSError, ValueError):
        pass
    return None


def udp_drop_counter(bus) -> Optional[Callable[[], Optional[int]]]:
    """For a python-can bus on a UDP socket (``udp_multicast``): a function that returns the
    datagrams the kernel dropped on it so far; None for any other bus (its losses cannot be
    counted from here)."""
    try:
        fd = bus.fileno()
        st = os.fstat(fd)
    except Exception:  # python-can raises NotImplementedError for buses without one
        return None
    if not stat.S_ISSOCK(st.st_mode):
        return None
    inode = str(st.st_ino)
    table = next((t for t in _UDP_TABLES if _udp_drops(t, inode) is not None), None)
    if table is None:
        return None
    return lambda: _udp_drops(table, inode)
