"""Frames lost in a socket before canest reads them: the receive buffers that keep a stall of the
daemon a latency rather than a loss (:func:`set_rcvbuf`), and, for a python-can bus that is not
read through SocketCAN, the kernel's count of what was dropped anyway: the datagrams dropped on a
UDP socket (python-can ``udp_multicast``) whose receive buffer was full, from ``/proc/net/udp``
and ``/proc/net/udp6``. (A SocketCAN socket's count comes with every frame, ``SO_RXQ_OVFL``:
:func:`~canest.io.socketcan.read_socketcan`.)
"""
from __future__ import annotations

import os
import socket
import stat
from typing import Callable, Optional

_UDP_TABLES = ("/proc/net/udp", "/proc/net/udp6")
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
RCVBUF_BYTES = 4 << 20   # a socket's receive buffer: a stall of the daemon becomes latency, not
                         # kernel drops (the default ≈ 208 KiB holds a few hundred frames)


def set_rcvbuf(sock: socket.socket, size: int) -> int:
    """Enlarge a socket's receive buffer: ``SO_RCVBUFFORCE`` (not capped by
    ``net.core.rmem_max``; needs CAP_NET_ADMIN), else ``SO_RCVBUF`` (capped). Returns the size the
    kernel reports (it doubles the request for its bookkeeping), 0 when unknown."""
    for opt in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    try:
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return 0


def enlarge_rcvbuf(bus) -> int:
    """:func:`set_rcvbuf` on the socket behind a python-can bus's ``fileno()`` (a duplicate of
    the descriptor, so the bus keeps its own); 0 when it has none."""
    try:
        dup = os.dup(bus.fileno())
    except Exception:
        return 0
    try:
        s = socket.socket(fileno=dup)
    except OSError:
        os.close(dup)
        return 0
    with s:
        return set_rcvbuf(s, RCVBUF_BYTES)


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
