"""The ``canest run`` daemon: live buses → per-frame pipeline → MCAP log and CAN output, unattended.

- Several buses at once, read with as few threads as the interface allows (:class:`Hub`): the
  frame path polls and reads SocketCAN sockets itself, a python-can ``virtual`` bus puts its
  frames into the inbox on the sending thread, other interfaces have a reader thread. A
  :class:`BusLink` thread per bus opens it; a link that fails (bus-off, interface down, interface
  missing at start) keeps retrying with exponential backoff; the main loop logs a gap event into
  the MCAP, marks every signal last seen on that bus stale, and logs the recovery when the
  interface returns.
- The frame path (main thread) only decodes each frame (per-frame path), publishes it on the
  signal bus and samples the inputs of the ticks it makes due; the estimator chain and the CAN
  output run on a :class:`~canest.pipeline.TickWorker` thread, and the MCAP log is written by a
  forked writer process (:class:`~canest.logwriter.ProcessSink`) that decodes the logged frames in batches.
- The MCAP log rotates by size and by time (:class:`~canest.logwriter.LogRotator`); file names are UTC timestamps,
  so they sort by time; while free disk space is below the floor (or the logs exceed their total
  budget) the oldest files are deleted first. Records reach the writer within 200 ms and the file
  is flushed at least every 0.5 s; after a ``kill -9`` the writer finishes the file.
- Learned parameters are restored at start, saved periodically and on exit.
- SIGTERM/SIGINT: stop reading, flush and close the MCAP, persist, exit 0 (well within 2 s).
- A status line every ``status_interval_s`` (Python log + MCAP ``/log``), a JSON status file that
  ``canest status`` reads, and the ``CANEST_STATUS`` frame on CAN through the gateway.
"""
from __future__ import annotations

import gc
import logging
import math
import os
import queue
import select
import signal
import socket
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import can

from .config import LoadedConfig
from .errors import InputError
from .frame import Frame
from .io.live import open_bus
from .logwriter import LogRotator, ProcessSink, mcap_name, write_status  # noqa: F401 (re-exported)
from .pipeline import LivePipeline, TickWorker

log = logging.getLogger("canest.daemon")

CAN_ERR_BUSOFF = 0x40          # linux/can/error.h: error class "bus off"
# Frames of several buses reach the inbox from one thread each, so their receive timestamps can be
# out of order by a scheduling quantum; below this the later frame takes the earlier's time.
REORDER_S = 0.05
SHUTDOWN_S = 1.7               # SIGTERM → the MCAP finished and exit, within issue 6's 2 s
STATES = {"INIT": 0, "RUNNING": 1, "DEGRADED": 2, "FAULT": 3}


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
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
RCVBUF_BYTES = 4 << 20   # a SocketCAN socket's receive buffer: a stall of the daemon becomes latency,
                         # not kernel drops (the default ≈ 208 KiB holds a few hundred frames)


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
        except OSError:
            self.anc = socket.CMSG_SPACE(_TIMESPEC.size)
        self.kbase = link.kernel_dropped
        link.rcvbuf = set_rcvbuf(sock, RCVBUF_BYTES)
        # non-blocking socket + poll: a recv with MSG_DONTWAIT on a socket in timeout mode would
        # still wait out the timeout in CPython
        sock.setblocking(False)
        self.fd = sock.fileno()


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


def read_socketcan(s: _Sock, handle: Callable[[Frame], None], limit: int = 256) -> int:
    """Read what is queued in a SocketCAN socket (up to ``limit`` frames) and hand every data
    frame to ``handle`` at once; returns the number of frames handled.

    Same parsing as python-can's ``capture_message`` (struct can_frame / canfd_frame and the
    SO_TIMESTAMPNS receive time python-can enables), without building a ``can.Message`` per frame.
    Raises :class:`BusDown` on a bus-off error frame and ``OSError`` when the socket fails.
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
                cf, ancdata, _flags, _addr = recvmsg(72, anc)
            except (BlockingIOError, InterruptedError):
                break
            can_id, length = unpack_hdr(cf)
            if can_id & _CAN_ERR_FLAG:
                link.error_frames += 1
                if can_id & CAN_ERR_BUSOFF:
                    raise BusDown(f"bus-off on {channel}")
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
        if msg.is_error_frame:
            link.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.active = False
                link.fail(BusDown(f"bus-off on {link.channel}"))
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
    backoff when it fails (bus-off, interface down, interface missing at start).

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
        self.dropped = 0
        self.kernel_dropped = 0       # dropped by the kernel (socket buffer full), SO_RXQ_OVFL
        self.rcvbuf = 0               # the SocketCAN socket's receive buffer (bytes, as the kernel says)
        self.connection = 0           # counts the times the bus was opened
        self.queued_in = 0            # frames put into the inbox
        self.queued_out = 0           # frames the frame path took out of it
        self.error_frames = 0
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

    def _run(self) -> None:
        delay = self.initial_s
        announced_down = False
        while not self._stop.is_set():
            try:
                self._check_up()
                bus = self.open_fn(self.interface, self.channel)
            except (InputError, BusDown) as e:
                if not announced_down:
                    self.last_error = str(e)
                    self._event("down", str(e))
                    announced_down = True
                self._stop.wait(delay)
                delay = min(delay * 2.0, self.max_s)
                continue
            self.bus = bus
            if self.on_bus:
                self.on_bus(bus)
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
                    self._read(bus)
            except Exception as e:  # any bus failure: report, close, retry
                self.last_error = f"{type(e).__name__}: {e}"
                if not self._stop.is_set():
                    self._event("down", self.last_error)
                    announced_down = True
            finally:
                if tee is not None:
                    self._detach_tee(bus, tee)
                self.bus = None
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
        SocketCAN interface is still up (a vcan that goes down raises nothing on the socket)."""
        while not self._stop.is_set():
            if self._failed.wait(0.1 if socketcan else 0.5):
                raise self._failure if self._failure is not None else BusDown("bus failed")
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

    def _read(self, bus: can.BusABC) -> None:
        """Other interfaces, through python-can's ``recv`` on this thread: wait for a frame, then
        take every frame already queued (``recv(timeout=0)`` until none, up to 256) and hand them
        over as one list."""
        put = self.hub.put
        channel = self.channel
        recv = bus.recv
        # python-can's virtual bus keeps a queue.Queue: ask it whether more is waiting (an empty
        # recv(timeout=0) costs ≈ 9 µs there); other interfaces are asked with recv(timeout=0)
        waiting = getattr(getattr(bus, "queue", None), "qsize", None)
        last_check = time.monotonic()
        while not self._stop.is_set():
            msg = recv(timeout=0.1)
            if msg is None:
                self._check_up()  # a vcan that goes down raises nothing on the socket
                last_check = time.monotonic()
                continue
            batch = []
            while msg is not None:
                if msg.is_error_frame:
                    self.error_frames += 1
                    if msg.arbitration_id & CAN_ERR_BUSOFF:
                        if batch:
                            put(batch)
                            self.queued_in += len(batch)
                            self.frames += len(batch)
                        raise BusDown(f"bus-off on {channel}")
                elif not msg.is_remote_frame:
                    batch.append(Frame(msg.timestamp, channel, msg.arbitration_id, msg.is_extended_id,
                                       msg.is_fd, bytes(msg.data)))
                if len(batch) >= 256 or (waiting is not None and not waiting()):
                    break
                msg = recv(timeout=0)
            if not batch:
                continue
            if self.queued_in - self.queued_out >= self.max_queue:
                self.dropped += len(batch)
                continue
            put(batch)
            self.queued_in += len(batch)
            self.frames += len(batch)
            if self.frames & 0x3FF < len(batch) and time.monotonic() - last_check > 1.0:
                self._check_up()
                last_check = time.monotonic()

# ---- the daemon ---------------------------------------------------------------------------------
def resolve_rt_priority(explicit: Optional[int], cfg) -> int:
    """The frame path's SCHED_FIFO priority: the argument, else ``daemon.rt_priority`` in the config
    (when the config schema has it), else ``$CANEST_RT_PRIORITY``, else 0 (normal scheduling)."""
    if explicit is not None:
        return int(explicit)
    v = getattr(cfg, "rt_priority", None)
    if v is not None:
        return int(v)
    env = os.environ.get("CANEST_RT_PRIORITY", "").strip()
    if env:
        try:
            return int(env)
        except ValueError:
            log.warning("CANEST_RT_PRIORITY=%r is not an integer; ignored", env)
    return 0


class Daemon:
    def __init__(self, loaded: LoadedConfig, interface: str, channels: list[str], out_dir,
                 status_interval_s: Optional[float] = None, tick_hz: Optional[float] = None,
                 open_fn: Callable[..., can.BusABC] = open_bus, state_path=None,
                 estimators=None, rt_priority: Optional[int] = None):
        self.loaded = loaded
        self.cfg = loaded.model.daemon
        self.rt_priority = resolve_rt_priority(rt_priority, self.cfg)
        self.frame_thread_policy = "SCHED_OTHER"
        self.interface = interface
        self.channels = list(dict.fromkeys(channels))
        self.out_dir = Path(out_dir)
        self.status_interval_s = status_interval_s or self.cfg.status_interval_s
        self.tick_hz = tick_hz or self.cfg.tick_hz
        self.open_fn = open_fn
        self.state_path = state_path
        self._estimators = estimators
        self.stop_event = threading.Event()
        self.hub = Hub()
        self.inbox = self.hub.inbox
        self.frames = 0
        self.links: dict[str, BusLink] = {}
        self.messages_on: dict[str, set[str]] = {ch: set() for ch in self.channels}
        self.down_since: dict[str, float] = {}
        self.gaps = 0
        self.reordered = 0
        self.status: dict = {}
        self.rotator: Optional[LogRotator] = None
        self.out: Optional[ProcessSink] = None
        self.gateway = None
        self.pipe: Optional[LivePipeline] = None
        self.ticker: Optional[TickWorker] = None
        self.store = None
        self.status_path = Path(self.cfg.status_file) if self.cfg.status_file else self.out_dir / "status.json"
        if not self.status_path.is_absolute() and self.cfg.status_file and loaded.path is not None:
            self.status_path = Path(loaded.path).parent / self.status_path

    @property
    def path(self) -> Optional[Path]:
        return self.rotator.path if self.rotator else None

    def request_stop(self, *_):
        self.stop_event.set()

    # ---- parts -----------------------------------------------------------------------------
    def _setup_gateway(self) -> None:
        from .gateway import Gateway

        g = self.loaded.model.gateway
        self.tx_channel = g.channel or self.channels[0]
        if self.tx_channel not in self.channels:
            from .config import ConfigError
            raise ConfigError(f"gateway.channel {self.tx_channel!r} is not one of the buses "
                              f"({', '.join(self.channels)})")
        self.gateway = Gateway.from_config(self.loaded)
        self.pipe.on_estimates.append(self.gateway.on_estimates)

    def _setup_persistence(self) -> list[str]:
        from .estimators import persistence

        ests = self.pipe.chain.estimators
        if not ests:
            return []
        self.store = persistence.open_store(self.loaded, self.state_path)
        try:
            return persistence.restore(ests, self.store, self.loaded.vehicle.id)
        except Exception:
            log.exception("restoring learned parameters failed; starting from priors")
            return []

    def persist(self) -> bool:
        """Save the learned parameters now (the tick thread must not be running), or, while it
        runs, on the tick thread between two ticks (returns False then: saved later)."""
        if self.store is None:
            return False
        if self.ticker is not None and self.ticker._thread.is_alive():
            self.ticker.call(self._persist_now)
            return False
        return self._persist_now()

    def _persist_now(self) -> bool:
        from .estimators import persistence
        try:
            persistence.save(self.pipe.chain.estimators, self.store, self.loaded.vehicle.id)
            return True
        except Exception as e:
            log.error("saving learned parameters to %s failed: %s", self.store.path, e)
            return False

    def _on_bus(self, channel: str):
        def cb(bus):
            if self.gateway is not None and channel == self.tx_channel:
                self.gateway.tx.set_bus(bus)
        return cb

    # ---- events ----------------------------------------------------------------------------
    def _mark_stale(self, channel: str, t: float) -> int:
        """Publish an invalid sample for every role and signal last seen on ``channel``."""
        bus = self.pipe.bus
        names = self.messages_on.get(channel, set())
        n = 0
        for role, b in self.loaded.roles.items():
            if b.message in names and (b.channel is None or b.channel == channel):
                bus.publish(t, role, math.nan, False)
                n += 1
        msgs = getattr(bus, "_msgs", None)  # MESSAGE.SIGNAL samples: one record per message
        if msgs is not None:
            for name in names:
                e = msgs.get(name)
                if e is not None:  # the next valid frame of the message sets it valid again
                    e.last_ok = False
                    e.t_last = t
        else:
            for cm in self.pipe.decoder.all_messages():
                if cm.name in names:
                    for s in cm.signals:
                        bus.publish(t, f"{cm.name}.{s.name}", math.nan, False)
        return n

    def _handle_event(self, ev) -> None:
        kind, channel, reason, wall = ev
        sink = self.out
        if kind == "down":
            if channel in self.down_since:
                return
            self.down_since[channel] = wall
            self.gaps += 1
            t = self.pipe._last_t if self.pipe._last_t is not None else wall
            n = self._mark_stale(channel, t)
            msg = f"gap: bus {channel} down ({reason}); {n} signals marked stale; retrying"
            log.warning(msg)
            sink.log(wall, "error", msg, name="daemon")
        elif kind == "up":
            since = self.down_since.pop(channel, None)
            if since is not None:
                msg = f"bus {channel} back after a gap of {wall - since:.1f} s"
                log.warning(msg)
                sink.log(wall, "warning", msg, name="daemon")
            else:
                sink.log(wall, "info", f"bus {channel} up", name="daemon")

    # ---- status ----------------------------------------------------------------------------
    def _stale_roles(self) -> list[str]:
        pipe = self.pipe
        if pipe._last_t is None:
            return sorted(pipe.loaded.roles)
        now = pipe._last_t
        return sorted(r for r in pipe.loaded.roles if not pipe.bus.latest(r, now).valid)

    def _estimator_states(self) -> dict:
        # one C-level copy under the GIL (the tick thread updates the dict; no lock: a lock the
        # busy tick thread re-takes at once would starve this thread)
        latest = list(self.pipe.chain.latest.values())
        out = {}
        for e in self.pipe.chain.estimators:
            mine = [v for v in latest if v.source == e.name]
            out[e.name] = {"estimates": len(mine), "valid": sum(bool(v.valid) for v in mine),
                           "failures": self.pipe.chain.failures.get(e.name, 0)}
        return out

    def _status(self, dt: float, last_counts: dict) -> dict:
        buses = {}
        for ch, link in self.links.items():
            buses[ch] = {"state": link.state, "frames": link.frames,
                         "frames_per_s": round((link.frames - last_counts.get(ch, 0)) / dt, 1) if dt > 0 else 0.0,
                         "dropped": link.dropped + link.kernel_dropped, "kernel_dropped": link.kernel_dropped,
                         "queued": link.queued_in - link.queued_out, "error_frames": link.error_frames,
                         "reconnects": link.reconnects, "last_error": link.last_error,
                         "rcvbuf_bytes": link.rcvbuf}
            last_counts[ch] = link.frames
        stale = self._stale_roles()
        st = self.pipe.decoder.stats
        down = [ch for ch, l in self.links.items() if l.state != "up"]
        if self.frames == 0:
            state = "INIT" if not down else "FAULT" if len(down) == len(self.links) else "INIT"
        elif len(down) == len(self.links):
            state = "FAULT"
        elif down or stale or self.pipe.chain.failures:
            state = "DEGRADED"
        else:
            state = "RUNNING"
        degraded_reasons = self.out.degraded_reasons()  # the log: disk floor, full disk, writer gone
        if degraded_reasons and state == "RUNNING":
            state = "DEGRADED"
        gw = {}
        if self.gateway is not None:
            s = self.gateway.tx.safety
            gw = {"transmitting": s.transmitting, "channel": self.tx_channel, "sent": dict(self.gateway.sent),
                  "sent_invalid": dict(self.gateway.sent_invalid), "blocked": dict(s.blocked),
                  "tx_errors": self.gateway.tx.errors}
        return {"pid": os.getpid(), "updated_at": time.time(), "state": state,
                "uptime_s": round(time.monotonic() - self._t0, 1), "interval_s": self.status_interval_s,
                "file": str(self.path) if self.path else None, "files_opened": self.rotator.files_opened,
                "deleted_files": len(self.rotator.deleted), "frames": self.frames,
                "frames_per_s": round(sum(b["frames_per_s"] for b in buses.values()), 1),
                "dropped": sum(b["dropped"] for b in buses.values()),
                "invalid_frames": st.invalid, "unknown_id_frames": st.unknown, "gaps": self.gaps,
                "reordered_frames": self.reordered, "log_dropped": self.out.dropped if self.out else 0,
                "log_pending": self.out.pending if self.out else 0,
                "log_behind": self.out.behind if self.out else 0,
                "writer_pid": self.out.pid if self.out else None,
                "ticks_skipped": self.ticker.skipped if self.ticker else 0,
                "frame_thread_policy": self.frame_thread_policy, "degraded_reasons": degraded_reasons,
                "buses": buses, "stale_signals": stale, "estimators": self._estimator_states(),
                "ticks": self.pipe.chain.steps, "gateway": gw}

    def _publish_status(self, status: dict) -> None:
        busline = " ".join(f"{ch}={b['state']}:{b['frames_per_s']:.0f}/s" for ch, b in status["buses"].items())
        est = " ".join(f"{n}={v['valid']}/{v['estimates']}" for n, v in status["estimators"].items())
        msg = (f"status {status['state']}: {busline} dropped={status['dropped']} "
               f"stale={len(status['stale_signals'])} invalid={status['invalid_frames']} "
               f"estimators[{est}]")
        log.info(msg)
        self.out.log(time.time(), "info", msg, name="status")
        try:
            write_status(self.status_path, status)
        except OSError as e:
            log.warning("cannot write %s: %s", self.status_path, e)
        if self.gateway is not None:
            self.gateway.set_status(state=STATES[status["state"]],
                                    actuation_enabled=float(self.loaded.model.gateway.actuation),
                                    frames_per_s=min(status["frames_per_s"], 65535),
                                    dropped_frames=min(status["dropped"], 65535),
                                    stale_signals=min(len(status["stale_signals"]), 255))

    # ---- the loop --------------------------------------------------------------------------
    def run(self, duration: Optional[float] = None) -> int:
        c = self.cfg
        self._t0 = time.monotonic()
        # the reader, TX and main threads share the GIL; the default 5 ms switch interval would put
        # whole milliseconds between a frame's arrival and its processing
        sys.setswitchinterval(c.gil_switch_interval_s)
        self.rotator = LogRotator(self.out_dir, c.rotate_size_mb, c.rotate_interval_s, c.min_free_mb,
                                  c.max_total_mb, c.flush_interval_s)
        self.rotator.enforce_disk()
        # the writer process is forked first, before any thread of ours exists; it decodes the
        # logged frames itself (batched), so the pipeline only hands it the raw frames
        from .decode import Decoder
        sink = self.out = ProcessSink(self.rotator, Decoder.from_config(self.loaded) if c.write_signals else None)
        pipe = self.pipe = LivePipeline(self.loaded, sink=sink, tick_hz=self.tick_hz,
                                        write_signals=False, estimators=self._estimators)
        # estimator ticks on their own thread: a slow tick does not hold up the frames behind it
        self.ticker = TickWorker(pipe).start()
        self._setup_gateway()
        restored = self._setup_persistence()
        sink.log(time.time(), "info", f"canest run: interface={self.interface} channels={','.join(self.channels)} "
                 f"tx={'on ' + self.tx_channel if self.gateway.tx.safety.transmitting else 'off (listen-only)'} "
                 f"restored={','.join(restored) or '-'}", name="daemon")
        for ch in self.channels:
            self.links[ch] = BusLink(self.interface, ch, self.hub, c.reconnect_initial_s, c.reconnect_max_s,
                                     open_fn=self.open_fn, on_bus=self._on_bus(ch))
            self.links[ch].start()
        self.gateway.start()
        # everything loaded so far (DBCs, estimators, libraries) lives until exit: keep it out of
        # the cyclic collector, whose full passes over it would stall the loop for tens of ms
        gc.collect()
        gc.freeze()
        # last, so that no thread of ours inherits it (the writer process was forked before)
        self._restore_sched = self._raise_priority()
        last_status = last_persist = last_house = time.monotonic()
        counts: dict = {}
        get = self.inbox.get
        get_nowait = self.inbox.get_nowait
        process = pipe.process
        messages_on = self.messages_on
        links = self.links
        last_t = -math.inf

        def handle(fr: Frame) -> None:
            nonlocal last_t
            t = fr.timestamp
            if t < last_t:
                if last_t - t < REORDER_S:  # another bus's thread got in first: keep time monotonic
                    fr = Frame(last_t, fr.channel, fr.arbitration_id, fr.is_extended, fr.is_fd, fr.data)
                    self.reordered += 1
                else:
                    last_t = t  # a real clock step: the pipeline restarts its tick grid
            else:
                last_t = t
            df = process(fr)
            if df is not None:
                seen = messages_on.get(fr.channel)
                if seen is not None and df.message.name not in seen:
                    seen.add(df.message.name)

        hub = self.hub
        socks = hub.socks
        poll = hub.poller.poll
        wake_fd = hub._wake_r

        def attach(ev) -> None:
            s = ev[2]
            if s.link.mode == "socket" and s.conn == s.link.connection and not s.link._failed.is_set():
                hub.register(s)

        def fail(ev) -> None:  # the link thread saw its interface go down: stop reading it first
            link = links.get(ev[1])
            if link is not None and ev[3] == link.connection:
                hub.unregister(link)
                link.fail(BusDown(ev[2]))

        try:
            while not self.stop_event.is_set():
                n = 0
                if socks:  # SocketCAN buses: the frame path reads their sockets itself
                    try:
                        ready = poll(50)
                    except InterruptedError:
                        ready = []
                    for fd, _ev in ready:
                        if fd == wake_fd:
                            hub.drain_wake()
                            continue
                        s = socks.get(fd)
                        if s is None:
                            continue
                        try:
                            n += read_socketcan(s, handle)
                        except (BusDown, OSError) as e:  # bus-off or a socket error: the link reconnects
                            socks.pop(fd, None)
                            try:
                                hub.poller.unregister(fd)
                            except (KeyError, ValueError, OSError):
                                pass
                            if s.conn == s.link.connection:
                                s.link.fail(e)
                    try:
                        item = get_nowait()
                    except queue.Empty:
                        item = None
                else:
                    try:
                        item = get(timeout=0.05)
                    except queue.Empty:
                        item = None
                k = 0
                while item is not None:
                    tp = type(item)
                    if tp is Frame:  # from a virtual bus's tee
                        handle(item)
                        n += 1
                        lk = links.get(item.channel)
                        if lk is not None:
                            lk.queued_out += 1
                            lk.frames += 1
                    elif tp is list:  # a batch from a reader thread
                        for fr in item:
                            handle(fr)
                        n += len(item)
                        lk = links.get(item[0].channel) if item else None
                        if lk is not None:
                            lk.queued_out += len(item)
                    elif item[0] == "attach":
                        attach(item)
                    elif item[0] == "fail":
                        fail(item)
                    else:
                        self._handle_event(item)
                    k += 1
                    if k >= 512:
                        break
                    try:
                        item = get_nowait()
                    except queue.Empty:
                        item = None
                self.frames += n
                m = time.monotonic()
                if m - last_house >= 0.1:
                    last_house = m
                    reason = self.rotator.due()
                    if reason:
                        self.out.rotate(reason)
                        for name in self.rotator.enforce_disk():
                            self.out.log(time.time(), "warning", f"deleted old log {name} (disk floor)", name="daemon")
                    if m - last_status >= self.status_interval_s:
                        self.status = self._status(m - last_status, counts)
                        self._publish_status(self.status)
                        last_status = m
                        for name in self.rotator.enforce_disk():
                            self.out.log(time.time(), "warning", f"deleted old log {name} (disk floor)", name="daemon")
                    if m - last_persist >= c.persist_interval_s:
                        self.persist()
                        last_persist = m
                    if duration is not None and m - self._t0 >= duration:
                        break
        finally:
            self._shutdown()
        return 0

    def _raise_priority(self):
        """The frame path thread at SCHED_FIFO ``rt_priority`` (when > 0): it then gets a core as
        soon as a frame wakes it, instead of waiting behind other processes' time slices (the
        per-frame p99 on a loaded machine is that wait; see docs/gateway.md). The threads that hold
        the GIL the frame path needs — the tick worker, the gateway timer, the MCAP shipper — run at
        ``rt_priority - 1``: a holder preempted by another process would stall the frame path as
        well. The bus link threads and the writer process stay at normal priority. Needs
        CAP_SYS_NICE or ``LimitRTPRIO`` (systemd); without them a warning, and the daemon runs as
        before. Not for a single core that the estimator chain alone saturates: a tick worker that
        is always behind would then keep the core (up to the kernel's real-time throttling).
        Returns a function that restores the frame thread's old policy (threads created at
        shutdown must not inherit it)."""
        prio = self.rt_priority
        if not prio or not hasattr(os, "sched_setscheduler"):
            return lambda: None
        try:
            old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: this thread (Linux)
        except (OSError, ValueError) as e:
            log.warning("cannot run the frame path at SCHED_FIFO priority %d (%s); running at normal "
                        "priority (give CAP_SYS_NICE or LimitRTPRIO=%d)", prio, e, prio)
            return lambda: None
        self.frame_thread_policy = f"SCHED_FIFO:{prio}"
        helpers = [t for t in (self.ticker._thread if self.ticker else None,
                               getattr(self.gateway, "_thread", None), getattr(self.out, "_thread", None))
                   if t is not None and t.is_alive() and t.native_id]
        for t in helpers:
            try:
                os.sched_setscheduler(t.native_id, os.SCHED_FIFO, os.sched_param(max(1, prio - 1)))
            except OSError as e:
                log.warning("cannot raise thread %s to SCHED_FIFO: %s", t.name, e)
        self.out.log(time.time(), "info", f"frame path at SCHED_FIFO priority {prio}; "
                     f"{', '.join(t.name for t in helpers) or 'no helper threads'} at {max(1, prio - 1)}",
                     name="daemon")

        def restore():
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError:
                pass
        return restore

    def _shutdown(self) -> None:
        t0 = time.monotonic()
        restore = getattr(self, "_restore_sched", None)
        if restore is not None:
            restore()
            self._restore_sched = None
        if self.gateway is not None:
            self.gateway.stop()
        self.hub.closed = True  # the links no longer wait for the frame path
        for link in self.links.values():
            link._stop.set()
        for link in self.links.values():
            link.stop(timeout=0.3)
        # frames already received are still processed and logged (for at most 0.5 s; the rest
        # are counted)
        unprocessed = 0
        try:
            while True:
                item = self.inbox.get_nowait()
                for fr in (item if type(item) is list else [item]):
                    if type(fr) is Frame:
                        if time.monotonic() - t0 < 0.5:
                            self.pipe.process(fr)
                            self.frames += 1
                        else:
                            unprocessed += 1
        except queue.Empty:
            pass
        self.hub.close()
        if self.ticker is not None:
            self.ticker.stop(timeout=max(0.05, 0.7 - (time.monotonic() - t0)))
            if self.ticker._thread.is_alive():  # a tick still running: let it end, then save here
                self.ticker._thread.join(0.3)
        saved = self._persist_now() if self.store is not None else False
        unwritten = 0
        if self.out is not None:
            self.out.log(time.time(), "info", f"canest run: stopping after {self.frames} frames"
                         f"{f' ({unprocessed} received frames not processed)' if unprocessed else ''}"
                         f"{'; learned parameters saved' if saved else ''}", name="daemon")
            # the file is finished before we return, inside the 2 s SIGTERM budget
            unwritten = self.out.close(timeout=max(0.3, SHUTDOWN_S - (time.monotonic() - t0)))
            self.rotator.close()
        if unprocessed or unwritten:
            log.warning("at exit: %d received frames not processed, %d frames/estimates not written "
                        "to the MCAP", unprocessed, unwritten)
        if self.status:
            self.status["state"] = "STOPPED"
            self.status["log_dropped"] = self.out.dropped if self.out else 0
            self.status["unprocessed_at_exit"] = unprocessed
            self.status["unwritten_at_exit"] = unwritten
            self.status["log_pending"] = 0
            self.status["updated_at"] = time.time()
            try:
                write_status(self.status_path, self.status)
            except OSError:
                pass


def run_daemon(loaded: LoadedConfig, interface: str, channels: list[str], out_dir, duration=None,
               state_path=None, rt_priority: Optional[int] = None) -> int:
    d = Daemon(loaded, interface, channels, out_dir, state_path=state_path, rt_priority=rt_priority)
    old = {s: signal.signal(s, d.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return d.run(duration=duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
