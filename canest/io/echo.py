"""The daemon's own CAN output, told apart from its input on interfaces that deliver a sender's
frames back to it: python-can ``udp_multicast`` (the group's multicast loopback; the datagram
carries nothing that names its sender). SocketCAN and ``virtual`` buses do not hand a bus its own
frames (no ``CAN_RAW_RECV_OWN_MSGS``, ``receive_own_messages=False``), so they need nothing here.

:class:`OwnTx` stands in for the bus the gateway sends on: it notes every frame it sends, and the
reader takes the first received copy of each out of the input (:meth:`OwnTx.take`): those are
neither input frames nor unknown IDs. A note is forgotten ``keep`` frames later (its copy was lost):
a count, not a time, so that a reader that falls seconds behind still knows its own frames.
"""
from __future__ import annotations

import collections
import threading
from typing import Optional

import can

# interfaces on which a bus receives the frames it sent itself
ECHOING_INTERFACES = frozenset({"udp_multicast"})
KEEP = 8192   # notes of the frames sent last: seconds of the gateway's output


class OwnTx:
    """A python-can bus for sending (``send``; everything else is the bus's) that notes what it
    sent, so that the reader of the same bus can drop the copies it gets back."""

    def __init__(self, bus: can.BusABC, keep: int = KEEP):
        self.bus = bus
        self.keep = keep
        self.pending = 0      # frames sent whose copy has not come back (read without the lock)
        self._counts: dict = {}
        self._notes: collections.deque = collections.deque()
        self._lock = threading.Lock()

    def __getattr__(self, name):
        return getattr(self.bus, name)

    def _forget_old(self) -> None:
        notes, counts = self._notes, self._counts
        while len(notes) > self.keep:
            key = notes.popleft()
            n = counts.get(key, 0)
            if n:  # (0: its copy was taken already)
                self._drop(key, n)

    def _drop(self, key, n: int) -> None:
        if n > 1:
            self._counts[key] = n - 1
        else:
            del self._counts[key]
        self.pending -= 1

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        key = (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        with self._lock:
            self._notes.append(key)
            self._forget_old()
            self._counts[key] = self._counts.get(key, 0) + 1
            self.pending += 1
        try:
            self.bus.send(msg, timeout)
        except BaseException:
            with self._lock:
                n = self._counts.get(key, 0)
                if n:
                    self._drop(key, n)
            raise

    def take(self, arbitration_id: int, is_extended: bool, data) -> bool:
        """True when the received frame is a copy of one this bus sent (it is then not noted any
        more)."""
        key = (arbitration_id, is_extended, bytes(data))
        with self._lock:
            n = self._counts.get(key, 0)
            if not n:
                return False
            self._drop(key, n)
            return True
