"""``canest_loopback``: an in-process CAN bus for python-can whose receive side can be polled.

python-can's ``virtual`` interface connects the buses of one process by channel name, but a
reader has to sit in ``recv`` (a thread per bus) to learn that a frame came. This interface does
the same and also implements :meth:`can.BusABC.fileno`: a pipe becomes readable when frames are
queued, so one thread can ``poll`` several buses (and sockets) at once and read each with
``recv(timeout=0)``. It is registered under python-can's ``can.interface`` entry point, so
``can.Bus(interface="canest_loopback", channel="can0")`` (and ``canest run --interface
canest_loopback``) opens it once canest is installed.

Semantics follow ``virtual``: every bus on a channel receives what the others send (its own
frames too with ``receive_own_messages``), with the send time as timestamp unless
``preserve_timestamps``; ``rx_queue_size`` bounds a bus's queue (the oldest frames are dropped and
counted in :attr:`LoopbackBus.dropped`; 0: unbounded).
"""
from __future__ import annotations

import collections
import copy
import os
import select
import threading
import time
from typing import Any, Optional

import can

_channels: dict[Any, list["LoopbackBus"]] = {}
_lock = threading.Lock()


class LoopbackBus(can.BusABC):
    """One bus on an in-process channel (see the module docstring)."""

    def __init__(self, channel: Any = "loopback0", receive_own_messages: bool = False,
                 rx_queue_size: int = 0, preserve_timestamps: bool = False, **kwargs: Any):
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self.channel_info = f"canest loopback channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.dropped = 0                     # frames pushed out of a full rx queue
        self._rx: collections.deque = collections.deque()
        self._max = int(rx_queue_size) if rx_queue_size and rx_queue_size > 0 else 0
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._open = True
        with _lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self)

    # ---- python-can's interface ---------------------------------------------------------------
    def fileno(self) -> int:
        """Readable while frames are queued (and, at times, just after they were all read)."""
        return self._r

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        if not self._open:
            raise can.CanOperationError("the bus is shut down")
        t = msg.timestamp if self.preserve_timestamps else time.time()
        for bus in list(self._peers):
            if bus is self and not self.receive_own_messages:
                continue
            m = copy.copy(msg)
            m.data = bytearray(msg.data)
            m.timestamp = t
            m.channel = self.channel_id
            m.is_rx = bus is not self
            bus._deliver(m)

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._take()
            if msg is not None or not self._open:
                return msg, False
            wait = None if deadline is None else deadline - time.monotonic()
            if wait is not None and wait <= 0:
                return None, False
            try:
                select.select([self._r], [], [], wait)
            except (OSError, ValueError):   # shut down meanwhile
                return None, False

    def shutdown(self) -> None:
        if not self._open:
            return
        self._open = False
        with _lock:
            if self in self._peers:
                self._peers.remove(self)
            if not self._peers:
                _channels.pop(self.channel_id, None)
        for fd in (self._r, self._w):
            try:
                os.close(fd)
            except OSError:
                pass
        super().shutdown()

    # ---- the queue and its wake-up pipe -------------------------------------------------------
    def _deliver(self, msg: can.Message) -> None:
        rx = self._rx
        if self._max and len(rx) >= self._max:
            try:
                rx.popleft()
                self.dropped += 1
            except IndexError:
                pass
        rx.append(msg)
        try:
            os.write(self._w, b"\0")        # a full pipe already wakes the reader
        except (BlockingIOError, OSError):
            pass

    def _take(self) -> Optional[can.Message]:
        """The oldest queued frame, or None. The pipe is emptied only when the queue is: a frame
        appended after that is either taken by the second look or has written a new byte."""
        try:
            return self._rx.popleft()
        except IndexError:
            pass
        try:
            while os.read(self._r, 65536):
                pass
        except (BlockingIOError, OSError):
            pass
        try:
            return self._rx.popleft()
        except IndexError:
            return None
