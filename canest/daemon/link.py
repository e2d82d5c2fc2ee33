"""The per-bus link: opens a bus, hands its frames to the frame path with as few threads between as
the interface allows (:class:`Hub`), and reconnects with backoff when it fails (:class:`BusLink`).

- SocketCAN: the frame path polls and reads the sockets itself (:func:`read_socketcan`);
- a python-can ``virtual`` bus puts its frames into the inbox on the sending thread (:class:`_Tee`);
- other interfaces: a reader thread per bus (python-can ``recv``).

Bus-off takes a link down only when it is the local controller's: on SocketCAN the error frame
the kernel makes for this controller (an error frame another program wrote on the bus is only
counted), on other python-can interfaces the bus's ``state`` (:class:`can.BusState` ``ERROR``,
where the interface reports it) or ``recv`` failing; error frames other nodes send (over
``udp_multicast`` or ``virtual``) are counted in ``error_frames``, nothing more.
"""
from __future__ import annotations

import os
import queue
import select
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import can

from ..errors import InputError, InterfaceUnavailable
from ..frame import Frame
from ..io.live import open_bus
from .drops import RCVBUF_BYTES, enlarge_rcvbuf, set_rcvbuf, udp_drop_counter
from .echo import ECHOING_INTERFACES, OwnTx

CAN_ERR_BUSOFF = 0x40          # linux/can/error.h: error class "bus off"


def interface_up(channel: str) -> Optional[bool]:
    """IFF_UP of a SocketCAN interface; None when it does not exist."""
    try:
        flags = int(Path(f"/sys/class/net/{channel}/flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return None
    return bool(flags & 1)


class BusDown(Exception):
    pass


_CAN_HDR = struct.Struct("=IB")          # struct can_frame / canfd_frame: can_id, len
_TIMESPEC = struct.Struct("@ll")         # SO_TIMESTAMPNS ancillary data
_CAN_EFF_FLAG, _CAN_RTR_FLAG, _CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_U32 = struct.Struct("=I")
_MSG_DONTROUTE = socket.MSG_DONTROUTE    # SocketCAN: the frame was made on this host (by a socket),
                                         # not received from the controller
RX_ERRORS_IN_A_ROW = 10  # python-can receive errors with no frame between: the bus failed (reconnect)


# ---- the frame path's input ---------------------------------------------------------------------
class Hub:
    """Where the frame path gets its input from, with as few threads between the bus and it as the
    interface allows: each hand-off between two threads costs a wake-up and up to a GIL switch
    interval (with a reader thread per bus the daemon needed 78 µs of CPU per frame at 8k frames/s
    over four virtual buses, 33 µs without; p50 0.35 → 0.09 ms):

    - python-can ``virtual`` buses: the bus's receive queue is replaced by a :class:`_Tee`, which
      puts every frame straight into :attr:`inbox` on the sending thread: no reader thread;
    - SocketCAN: the frame path itself polls the sockets of the buses that are up (with a wake-up
      pipe for the inbox) and reads them in batches (:func:`read_socketcan`): no reader thread;
    - any other interface: a reader thread per bus (python-can ``recv``) puts batches into the inbox.

    A :class:`BusLink` thread per bus still opens it, reconnects with backoff, and watches the
    interface (``IFF_UP``), but it sleeps while its bus is up.
    """

    def __init__(self, max_queue: int = 200_000):
        self.inbox: "queue.SimpleQueue" = queue.SimpleQueue()
        self.max_queue = max_queue
        self.closed = False                  # the frame path no longer reads (shutdown)
        self.socks: dict = {}                # fd -> _Sock, registered and read by the frame path only
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.poller = select.poll()
        self.poller.register(self._wake_r, select.POLLIN)

    def put(self, item) -> None:
        self.inbox.put(item)
        if self.socks:  # the frame path waits in poll(): wake it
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

    def register(self, s: "_Sock") -> None:
        self.socks[s.fd] = s
        self.poller.register(s.fd, select.POLLIN | select.POLLERR)

    def unregister(self, link: "BusLink") -> None:
        for fd, s in list(self.socks.items()):
            if s.link is link:
                del self.socks[fd]
                try:
                    self.poller.unregister(fd)
                except (KeyError, ValueError, OSError):
                    pass

    def close(self) -> None:
        self.closed = True
        self.socks.clear()  # no more wake-ups: the pipe's fds may be reused once closed
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


class _Sock:
    """A SocketCAN socket the frame path reads (see :func:`read_socketcan`)."""
    __slots__ = ("link", "sock", "fd", "anc", "kbase", "conn")

    def __init__(self, link: "BusLink", sock: socket.socket):
        self.link = link
        self.sock = sock
        self.conn = link.connection   # a failure of an older connection must not fail a newer one
        # the kernel's count of frames it dropped on this socket (receive buffer full) comes
        # with every frame once SO_RXQ_OVFL is set
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
            self.anc = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(4)
            link.lost_known = True
        except OSError:
            self.anc = socket.CMSG_SPACE(_TIMESPEC.size)
            link.lost_known = False
        self.kbase = link.kernel_dropped
        link.rcvbuf = set_rcvbuf(sock, RCVBUF_BYTES)
        # non-blocking socket + poll: a recv with MSG_DONTWAIT on a socket in timeout mode would
        # still wait out the timeout in CPython
        sock.setblocking(False)
        self.fd = sock.fileno()


def read_socketcan(s: _Sock, handle: Callable[[Frame], None], limit: int = 256) -> int:
    """Read what is queued in a SocketCAN socket (up to ``limit`` frames) and hand every data
    frame to ``handle`` at once; returns the number of frames handled.

    Same parsing as python-can's ``capture_message`` (struct can_frame / canfd_frame and the
    SO_TIMESTAMPNS receive time python-can enables), without building a ``can.Message`` per frame.
    Raises :class:`BusDown` on the kernel's bus-off error frame for this controller (see the
    module docstring) and ``OSError`` when the socket fails.
    """
    link = s.link
    channel = link.channel
    recvmsg = s.sock.recvmsg
    anc = s.anc
    unpack_hdr = _CAN_HDR.unpack_from
    n = 0
    t = 0.0
    try:
        while n < limit:
            try:
                cf, ancdata, flags, _addr = recvmsg(72, anc)
            except (BlockingIOError, InterruptedError):
                break
            can_id, length = unpack_hdr(cf)
            if can_id & _CAN_ERR_FLAG:
                link.error_frames += 1
                # the kernel's error frame about this controller comes from no socket; one that a
                # program wrote on the bus (MSG_DONTROUTE) says nothing about this controller
                if can_id & CAN_ERR_BUSOFF and not flags & _MSG_DONTROUTE:
                    link.bus_off += 1
                    raise BusDown(f"bus-off on {channel} (the controller reports it)")
                continue
            if can_id & _CAN_RTR_FLAG:
                continue
            tsok = False
            for _lvl, typ, cdata in ancdata:
                if typ == _SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack_from(cdata)
                    t = sec + nsec * 1e-9
                    tsok = True
                elif typ == _SO_RXQ_OVFL:
                    link.kernel_dropped = s.kbase + _U32.unpack_from(cdata)[0]
            if not tsok:
                t = time.time()
            ext = bool(can_id & _CAN_EFF_FLAG)
            handle(Frame(t, channel, can_id & (0x1FFFFFFF if ext else 0x7FF), ext, len(cf) == 72,
                         cf[8:8 + length]))
            n += 1
    finally:
        link.frames += n
        link.queued_in += n
        link.queued_out += n
    return n


class _Tee:
    """Stands in for a python-can ``VirtualBus``'s receive queue: ``VirtualBus.send`` of another
    bus on the channel calls :meth:`put`, which puts the frame straight into the hub's inbox (on
    the sending thread), so no reader thread stands between the sender and the frame path."""

    def __init__(self, link: "BusLink", hub: Hub, orig: "queue.Queue"):
        self.link = link
        self.hub = hub
        self.orig = orig
        self.active = True

    def put(self, msg, block=True, timeout=None) -> None:
        if not self.active:
            return
        link = self.link
        if msg.is_error_frame:  # another node's (a virtual bus has no controller of its own)
            link.error_frames += 1
            return
        if msg.is_remote_frame:
            return
        hub = self.hub
        if hub.inbox.qsize() >= hub.max_queue:
            link.dropped += 1
            return
        link.queued_in += 1
        hub.put(Frame(msg.timestamp, link.channel, msg.arbitration_id, msg.is_extended_id, msg.is_fd,
                      bytes(msg.data)))

    # what VirtualBus itself would call (we never call its recv)
    def put_nowait(self, msg) -> None:
        self.put(msg)

    def get(self, block=True, timeout=None):
        return self.orig.get(block, timeout)

    def qsize(self) -> int:
        return 0

    def empty(self) -> bool:
        return True


def _virtual_bus_type():
    try:
        from can.interfaces.virtual import VirtualBus
        return VirtualBus
    except ImportError:  # pragma: no cover
        return None


# ---- one bus ------------------------------------------------------------------------------------
class BusLink:
    """One bus: opens it, hands it to the frame path (see :class:`Hub`), and reconnects with
    backoff when it fails (the local controller bus-off, interface down, interface missing at
    start). An interface that cannot work on this installation at all
    (:class:`~canest.errors.InterfaceUnavailable`: a Python package it needs is missing) is not
    retried: the link sends ``("fatal", channel, reason, wall_t)`` and ends.

    Events go into the inbox in order with the frames: ``("down", channel, reason, wall_t)`` and
    ``("up", channel, "", wall_t)``; a SocketCAN socket for the frame path to read goes in as
    ``("attach", channel, _Sock, wall_t)``, and a failure this thread sees (the interface went
    down) as ``("fail", channel, reason, connection)``.
    """

    def __init__(self, interface: str, channel: str, hub: Hub, initial_s: float = 0.25, max_s: float = 5.0,
                 max_queue: int = 200_000, open_fn: Callable[..., can.BusABC] = open_bus,
                 on_bus: Optional[Callable[[Optional[can.BusABC]], None]] = None, direct: bool = True):
        self.interface = interface
        self.channel = channel
        self.hub = hub
        self.initial_s = initial_s
        self.max_s = max_s
        self.max_queue = max_queue
        self.open_fn = open_fn
        self.on_bus = on_bus
        self.direct = direct          # False: always a reader thread (python-can recv)
        self.bus: Optional[can.BusABC] = None
        self.mode = ""                # "socket", "tee" or "thread" while up
        self.state = "connecting"
        self.frames = 0
        self.dropped = 0              # dropped by canest (the inbox full)
        self.kernel_dropped = 0       # dropped by the kernel (socket buffer full): SocketCAN's
                                      # SO_RXQ_OVFL, a UDP socket's drops in /proc/net/udp
        # whether frames lost before canest can be counted on this interface (SocketCAN,
        # udp_multicast: the kernel's count; virtual: nothing is lost outside canest); other
        # interfaces do not report what their driver or hardware dropped
        self.lost_known = interface in ("socketcan", "virtual", "udp_multicast")
        self._drops: Optional[Callable[[], Optional[int]]] = None
        self._drops_base = 0
        self._drops_checked = 0.0
        self.rcvbuf = 0               # the SocketCAN socket's receive buffer (bytes, as the kernel says)
        self.connection = 0           # counts the times the bus was opened
        self.queued_in = 0            # frames put into the inbox
        self.queued_out = 0           # frames the frame path took out of it
        self.error_frames = 0         # every error frame received (any node's)
        self.own_tx = 0               # copies of the daemon's own frames (not input: see .echo)
        self.echo: Optional[OwnTx] = None
        self.bus_off = 0              # times the local controller was bus-off
        self.rx_errors = 0            # receive errors the bus survived (e.g. a datagram python-can
        self.last_rx_error = ""       # could not unpack); RX_ERRORS_IN_A_ROW of them: it failed
        self.reconnects = 0
        self.last_error = ""
        self._stop = threading.Event()
        self._failed = threading.Event()
        self._failure: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name=f"canest-rx-{channel}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 0.5) -> None:
        self._stop.set()
        self._thread.join(timeout=timeout)

    def fail(self, exc: BaseException) -> None:
        """The bus failed (seen by the frame path or a tee): the link thread reconnects."""
        if self._failure is None:
            self._failure = exc
        self._failed.set()

    def _event(self, kind: str, reason: str = "") -> None:
        self.state = kind
        self.hub.put((kind, self.channel, reason, time.time()))

    def _check_up(self) -> None:
        if self.interface == "socketcan":
            up = interface_up(self.channel)
            if not up:
                raise BusDown(f"interface {self.channel} is {'missing' if up is None else 'down'}")

    def _check_state(self, bus: can.BusABC) -> None:
        """The controller's state, where the python-can interface reports it (the base class
        says ACTIVE): ``BusState.ERROR`` is bus-off."""
        try:
            st = bus.state
        except Exception:  # an interface whose state query fails: no state
            return
        if st is can.BusState.ERROR:
            self.bus_off += 1
            raise BusDown(f"bus-off on {self.channel} (controller state {st.name})")

    def _update_drops(self, now: Optional[float] = None) -> None:
        """The kernel's drop count of a python-can bus's UDP socket (at most every 0.5 s)."""
        if self._drops is None:
            return
        now = time.monotonic() if now is None else now
        if now - self._drops_checked < 0.5:
            return
        self._drops_checked = now
        n = self._drops()
        if n is not None:
            self.kernel_dropped = self._drops_base + n

    def _run(self) -> None:
        delay = self.initial_s
        announced_down = False
        while not self._stop.is_set():
            try:
                self._check_up()
                bus = self.open_fn(self.interface, self.channel)
            except InterfaceUnavailable as e:  # retrying does not help: the daemon stops
                self.last_error = str(e)
                self.state = "fatal"
                self.hub.put(("fatal", self.channel, str(e), time.time()))
                return
            except (InputError, BusDown) as e:
                if not announced_down:
                    self.last_error = str(e)
                    self._event("down", str(e))
                    announced_down = True
                self._stop.wait(delay)
                delay = min(delay * 2.0, self.max_s)
                continue
            self.bus = bus
            # where the bus hands the daemon its own frames back, the gateway sends through OwnTx
            self.echo = OwnTx(bus) if self.interface in ECHOING_INTERFACES else None
            if self.on_bus:
                self.on_bus(self.echo or bus)
            if announced_down or self.reconnects:
                self.reconnects += 1
            else:
                self.reconnects = 0
            self._failed.clear()
            self._failure = None
            self.connection += 1
            self._event("up")
            announced_down = False
            delay = self.initial_s
            tee = None
            try:
                sock = getattr(bus, "socket", None) if self.interface == "socketcan" else None
                vbus = _virtual_bus_type()
                if self.direct and isinstance(sock, socket.socket):
                    self.mode = "socket"
                    self.hub.put(("attach", self.channel, _Sock(self, sock), time.time()))
                    self._watch(socketcan=True)
                elif self.direct and vbus is not None and type(bus) is vbus:
                    self.mode = "tee"
                    tee = self._attach_tee(bus)
                    self._watch(socketcan=False)
                else:
                    self.mode = "thread"
                    self._drops, self._drops_base = udp_drop_counter(bus), self.kernel_dropped
                    self._drops_checked = 0.0
                    if self._drops is not None:
                        self.rcvbuf = enlarge_rcvbuf(bus)
                    self.lost_known = self._drops is not None or self.interface == "virtual"
                    self._read(bus)
            except Exception as e:  # any bus failure: report, close, retry
                self.last_error = f"{type(e).__name__}: {e}"
                if not self._stop.is_set():
                    self._event("down", self.last_error)
                    announced_down = True
            finally:
                if tee is not None:
                    self._detach_tee(bus, tee)
                self._drops_checked = 0.0
                self._update_drops()  # the final count of this socket
                self._drops = None
                self.bus = self.echo = None
                self.mode = ""
                if self.on_bus:
                    self.on_bus(None)
                try:
                    bus.shutdown()
                except Exception:
                    pass
            if announced_down:
                self._stop.wait(delay)

    def _watch(self, socketcan: bool) -> None:
        """While the frame path reads the bus: wait for a failure (raised here), check that a
        SocketCAN interface is still up (a vcan that goes down raises nothing on the socket)
        or, on other interfaces, the controller's state."""
        while not self._stop.is_set():
            if self._failed.wait(0.1 if socketcan else 0.5):
                raise self._failure if self._failure is not None else BusDown("bus failed")
            if not socketcan and self.bus is not None:
                self._check_state(self.bus)
            if socketcan:
                try:
                    self._check_up()
                except BusDown as e:
                    # the frame path stops reading the socket first, then this thread closes it
                    self._failure = e
                    self.hub.put(("fail", self.channel, str(e), self.connection))
                    deadline = time.monotonic() + 1.0
                    while not self._failed.wait(0.05):
                        if self._stop.is_set() or self.hub.closed or time.monotonic() > deadline:
                            break
                    raise

    def _attach_tee(self, bus) -> _Tee:
        from can.interfaces import virtual
        with virtual.channels_lock:
            tee = _Tee(self, self.hub, bus.queue)
            for i, q in enumerate(bus.channel):  # replaced in place: a send may be iterating the list
                if q is bus.queue:
                    bus.channel[i] = tee
            bus.queue = tee
        # frames the bus received before the swap
        while True:
            try:
                m = tee.orig.get_nowait()
            except queue.Empty:
                break
            tee.put(m)
        return tee

    def _detach_tee(self, bus, tee: _Tee) -> None:
        tee.active = False
        from can.interfaces import virtual
        with virtual.channels_lock:
            for i, q in enumerate(bus.channel):
                if q is tee:
                    bus.channel[i] = tee.orig
            bus.queue = tee.orig

    def _recv_error(self, e: can.CanOperationError, in_a_row: int) -> int:
        """A receive error: counted; the bus failed only when it keeps failing (a datagram on a
        ``udp_multicast`` group that python-can cannot unpack is one bad frame, not a bus down)."""
        self.rx_errors += 1
        cause = f" ({type(e.__cause__).__name__}: {e.__cause__})" if e.__cause__ is not None else ""
        self.last_rx_error = f"{type(e).__name__}: {e}{cause}"
        if in_a_row + 1 >= RX_ERRORS_IN_A_ROW:
            raise e
        return in_a_row + 1

    def _read(self, bus: can.BusABC) -> None:
        """Other interfaces, through python-can's ``recv`` on this thread: wait for a frame, then
        take every frame already queued (``recv(timeout=0)`` until none, up to 256) and hand them
        over as one list. Every second (or when ``recv`` times out) the interface, the controller's
        state and the kernel's drop count are checked."""
        put = self.hub.put
        channel = self.channel
        recv = bus.recv
        # python-can's virtual bus keeps a queue.Queue: ask it whether more is waiting (an empty
        # recv(timeout=0) costs ≈ 9 µs there); other interfaces are asked with recv(timeout=0)
        waiting = getattr(getattr(bus, "queue", None), "qsize", None)
        socketcan = self.interface == "socketcan"
        echo = self.echo
        last_check = time.monotonic()
        errors = 0  # receive errors in a row
        while not self._stop.is_set():
            try:
                msg = recv(timeout=0.1)
            except can.CanOperationError as e:
                errors = self._recv_error(e, errors)
                continue
            if msg is None:
                self._check_up()  # a vcan that goes down raises nothing on the socket
                self._check_state(bus)
                self._update_drops()
                last_check = time.monotonic()
                continue
            errors = 0
            batch = []
            while msg is not None:
                if msg.is_error_frame:
                    self.error_frames += 1
                    # SocketCAN through python-can: the kernel's error frame for this controller
                    # (not made on this host: is_rx); on other interfaces error frames are other
                    # nodes' (their own controller's bus-off shows in bus.state)
                    if socketcan and msg.is_rx and msg.arbitration_id & CAN_ERR_BUSOFF:
                        if batch:
                            put(batch)
                            self.queued_in += len(batch)
                            self.frames += len(batch)
                        self.bus_off += 1
                        raise BusDown(f"bus-off on {channel} (the controller reports it)")
                elif echo is not None and echo.pending and echo.take(msg.arbitration_id, msg.is_extended_id,
                                                                     msg.data):
                    self.own_tx += 1
                elif not msg.is_remote_frame:
                    batch.append(Frame(msg.timestamp, channel, msg.arbitration_id, msg.is_extended_id,
                                       msg.is_fd, bytes(msg.data)))
                if len(batch) >= 256 or (waiting is not None and not waiting()):
                    break
                try:
                    msg = recv(timeout=0)
                except can.CanOperationError as e:
                    errors = self._recv_error(e, errors)
                    break
            if batch:
                if self.queued_in - self.queued_out >= self.max_queue:
                    self.dropped += len(batch)
                else:
                    put(batch)
                    self.queued_in += len(batch)
                    self.frames += len(batch)
            m = time.monotonic()
            if m - last_check > 1.0:
                self._check_up()
                self._check_state(bus)
                self._update_drops(m)
                last_check = m
