"""The live frame source of ``canest run`` and ``canest monitor``: python-can buses, one
:class:`~canest.io.buslink.BusLink` per channel (open, reconnect with backoff), and the frame
path's read round (:meth:`LiveInput.read`), with as few threads between a bus and the frame path
as the interface allows: each hand-off between two threads costs a wake-up and up to a GIL switch
interval (with a reader thread per bus the daemon needed 78 µs of CPU per frame at 8k frames/s
over four buses, 33 µs without; p50 0.35 → 0.09 ms).

- SocketCAN sockets and buses with a ``fileno()`` are polled and read by the frame path itself;
- other interfaces' reader threads hand over batches through the :class:`Hub`'s inbox, with the
  links' events (up, down, a descriptor to read, a failure).

:class:`LiveSource` is the same source for a consumer that wants lists of frames (the monitor).
Every frame keeps the name of the bus it came from.
"""
from __future__ import annotations

import os
import queue
import select
import time
from typing import Callable, Iterator, Optional

import can

from ..errors import BusDown, InputError
from ..frame import Frame
from .buslink import BusLink
from .interfaces import open_bus

_BAD = select.POLLERR | select.POLLHUP | select.POLLNVAL


class Hub:
    """Where the frame path gets its input: the inbox (frames from reader threads, the links'
    events) and a poller over the descriptors the frame path reads itself, with a wake-up pipe so
    that an inbox item also ends the wait in ``poll``."""

    def __init__(self, max_queue: int = 200_000):
        self.inbox: "queue.SimpleQueue" = queue.SimpleQueue()
        self.max_queue = max_queue
        self.closed = False                  # the frame path no longer reads (shutdown)
        self.readers: dict = {}              # fd -> reader, registered and read by the frame path only
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.poller = select.poll()
        self.poller.register(self._wake_r, select.POLLIN)

    def put(self, item) -> None:
        self.inbox.put(item)
        if self.readers:  # the frame path waits in poll(): wake it
            try:
                os.write(self._wake_w, b"\0")
            except (BlockingIOError, OSError):
                pass

    def drain_wake(self) -> None:
        try:
            while os.read(self._wake_r, 4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def register(self, reader) -> None:
        self.readers[reader.fd] = reader
        self.poller.register(reader.fd, select.POLLIN | select.POLLERR)

    def unregister_fd(self, fd: int) -> None:
        self.readers.pop(fd, None)
        try:
            self.poller.unregister(fd)
        except (KeyError, ValueError, OSError):
            pass

    def unregister(self, link: BusLink) -> None:
        for fd, r in list(self.readers.items()):
            if r.link is link:
                self.unregister_fd(fd)

    def close(self) -> None:
        self.closed = True
        self.readers.clear()  # no more wake-ups: the pipe's fds may be reused once closed
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


class LiveInput:
    """The buses of ``channels`` on ``interface``: started by :meth:`start`, read round by round
    with :meth:`read` on the frame path's thread, stopped by :meth:`stop`."""

    def __init__(self, interface: str, channels: list[str], initial_s: float = 0.25,
                 max_s: float = 5.0, open_fn: Optional[Callable[..., can.BusABC]] = None,
                 on_bus: Optional[Callable[[str], Callable]] = None):
        self.hub = Hub()
        self.links = {ch: BusLink(interface, ch, self.hub, initial_s, max_s, open_fn=open_fn or open_bus,
                                  on_bus=on_bus(ch) if on_bus else None)
                      for ch in dict.fromkeys(channels)}

    def start(self) -> "LiveInput":
        for link in self.links.values():
            link.start()
        return self

    def read(self, handle: Callable[[Frame], None], on_event: Callable[[tuple], None],
             timeout_s: float = 0.05, max_items: int = 512) -> int:
        """One round of the frame path: wait up to ``timeout_s`` for input, read the descriptors
        that are ready, then up to ``max_items`` inbox items; every frame goes to ``handle``, every
        link event (``up``, ``down``, ``fatal``) to ``on_event``. Returns the frames handled."""
        hub = self.hub
        n = 0
        if hub.readers:
            n += self._read_ready(handle, timeout_s)
            item = self._next(0.0)
        else:
            item = self._next(timeout_s)
        k = 0
        while item is not None:
            n += self._take(item, handle, on_event)
            k += 1
            if k >= max_items:
                break
            item = self._next(0.0)
        return n

    def _next(self, timeout_s: float):
        try:
            if timeout_s > 0:
                return self.hub.inbox.get(timeout=timeout_s)
            return self.hub.inbox.get_nowait()
        except queue.Empty:
            return None

    def _read_ready(self, handle: Callable[[Frame], None], timeout_s: float) -> int:
        hub = self.hub
        try:
            ready = hub.poller.poll(timeout_s * 1e3)
        except InterruptedError:
            return 0
        n = 0
        for fd, ev in ready:
            if fd == hub._wake_r:
                hub.drain_wake()
                continue
            r = hub.readers.get(fd)
            if r is None:
                continue
            try:
                n += r.read(handle)
                if ev & _BAD and not ev & select.POLLIN:
                    raise BusDown(f"bus {r.link.channel}: its descriptor failed")
            except (BusDown, OSError, can.CanError) as e:  # the link reconnects
                self._drop(fd, r, e)
        return n

    def _take(self, item, handle: Callable[[Frame], None], on_event: Callable[[tuple], None]) -> int:
        if type(item) is list:  # a batch from a reader thread
            for fr in item:
                handle(fr)
            link = self.links.get(item[0].channel) if item else None
            if link is not None:
                link.queued_out += len(item)
            return len(item)
        kind = item[0]
        if kind == "attach":
            r = item[2]
            link = r.link
            if link.mode in ("socket", "poll") and r.conn == link.connection and not link._failed.is_set():
                self.hub.register(r)
        elif kind == "fail":  # the link thread saw its bus fail: stop reading it first
            link = self.links.get(item[1])
            if link is not None and item[3] == link.connection:
                self.hub.unregister(link)
                link.fail(BusDown(item[2]))
        else:
            on_event(item)
        return 0

    def _drop(self, fd: int, r, e: BaseException) -> None:
        """The frame path stops reading a descriptor that failed; its link reconnects (unless it
        is of an older connection)."""
        self.hub.unregister_fd(fd)
        if r.conn == r.link.connection:
            r.link.fail(e)

    def stop(self, timeout_s: float = 0.3) -> None:
        """Stop the links (the frame path no longer reads); the inbox keeps what came."""
        self.hub.closed = True
        for link in self.links.values():
            link._stop.set()
        for link in self.links.values():
            link.stop(timeout=timeout_s)

    def leftover(self) -> Iterator[Frame]:
        """The frames still in the inbox (after :meth:`stop`)."""
        while True:
            try:
                item = self.hub.inbox.get_nowait()
            except queue.Empty:
                return
            if type(item) is list:
                yield from item

    def close(self) -> None:
        self.hub.close()


class LiveSource(LiveInput):
    """The live source as lists of frames (``canest monitor``); a bus that cannot be opened at all
    is an :class:`~canest.errors.InputError`, one that fails later is reopened by its link."""

    def batches(self, timeout: float = 0.1, max_items: int = 4096) -> Iterator[list[Frame]]:
        """Yield lists of frames: wait up to ``timeout`` for the first, then take what is already
        there (up to ``max_items`` inbox items); an empty list when nothing arrived (so callers
        can tick). A consumer that is behind gets its backlog in big lists."""
        while not self.hub.closed:
            out: list[Frame] = []
            self.read(out.append, self._event, timeout, max_items)
            yield out

    def frames(self, timeout: float = 0.1) -> Iterator[Optional[Frame]]:
        """Yield frames; None when nothing arrived within ``timeout`` (so callers can tick)."""
        for batch in self.batches(timeout):
            if not batch:
                yield None
            yield from batch

    def _event(self, ev: tuple) -> None:
        if ev[0] == "fatal":
            raise InputError(ev[2])

    def stop(self, timeout_s: float = 0.3) -> None:
        super().stop(timeout_s)
        self.close()


def open_live(interface: str, channels: list[str], open_timeout_s: float = 5.0, **kwargs) -> LiveSource:
    """The :class:`LiveSource` of ``channels``, started, once every bus is open (frames sent from
    then on are read); a bus that cannot be opened within ``open_timeout_s`` is an
    :class:`~canest.errors.InputError` naming it, and nothing is left running."""
    src = LiveSource(interface, channels, open_fn=lambda i, c: open_bus(i, c, **kwargs)).start()
    deadline = time.monotonic() + open_timeout_s
    while not all(link.bus is not None for link in src.links.values()):
        bad = [link for link in src.links.values() if link.state in ("down", "fatal")]
        if bad or time.monotonic() > deadline:
            src.stop()
            link = bad[0] if bad else next(lk for lk in src.links.values() if lk.bus is None)
            raise InputError(link.last_error or f"bus {link.channel}: not open after {open_timeout_s:g} s")
        time.sleep(0.005)
    return src
