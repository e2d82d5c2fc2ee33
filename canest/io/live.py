"""Live sources: python-can buses by interface name (socketcan, virtual, udp_multicast, …).

Several buses at once: a python-can :class:`can.Notifier` moves frames from each bus into one
queue (the loop that moves frames is separate from what consumes them). Every frame keeps the name
of the bus it came from.
"""
from __future__ import annotations

import queue
import threading
from typing import Iterator, Optional

import can

from ..errors import InputError, InterfaceUnavailable
from ..frame import Frame

# Python modules a python-can interface imports only when a bus is opened (python-can then raises
# CanInterfaceNotImplementedError from the constructor, not ImportError at import)
LAZY_MODULES = {"udp_multicast": ("msgpack",)}


def _install_hint(module: str) -> str:
    """How to install ``module``: the python-can extra that brings it, when python-can has one."""
    try:
        import importlib.metadata as md
        from packaging.requirements import Requirement
        from packaging.utils import canonicalize_name

        meta = md.metadata("python-can")
        extras = meta.get_all("Provides-Extra") or []
        for spec in md.requires("python-can") or []:
            req = Requirement(spec)
            if canonicalize_name(req.name) != canonicalize_name(module) or req.marker is None:
                continue
            for extra in extras:
                if req.marker.evaluate({"extra": extra}):
                    return f"pip install {module} (or pip install 'python-can[{extra}]')"
    except Exception:  # no metadata: name the module only
        pass
    return f"pip install {module}"


def _missing(interface: str, module: str) -> InterfaceUnavailable:
    return InterfaceUnavailable(f"interface {interface!r} needs the Python package {module!r}, which is "
                                f"not installed: {_install_hint(module)}")


def check_interface(interface: str) -> None:
    """Fail at once, before anything is started, when python-can's ``interface`` cannot work on
    this installation: an unknown name, or a Python package it needs that is missing (a bus that
    is merely down or absent is not checked here: that is retried)."""
    import importlib

    from can.interfaces import BACKENDS

    if interface not in BACKENDS:  # python-can's own and the plugins' (entry points)
        raise InterfaceUnavailable(f"--interface {interface!r}: not a python-can interface (known: "
                                   f"{', '.join(sorted(BACKENDS))})")
    module = BACKENDS[interface][0]
    try:
        importlib.import_module(module)
    except ImportError as e:
        if e.name and not e.name.startswith("can."):
            raise _missing(interface, e.name.split(".")[0]) from e
        raise InterfaceUnavailable(f"interface {interface!r} cannot be loaded: {e}") from e
    for mod in LAZY_MODULES.get(interface, ()):
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise _missing(interface, mod) from e


def open_bus(interface: str, channel: str, fd: Optional[bool] = None, **kwargs) -> can.BusABC:
    """Open a python-can bus, turning python-can's errors into an InputError that says what failed:
    :class:`~canest.errors.InterfaceUnavailable` when the interface cannot work here at all (a
    package it needs is missing: retrying does not help), else a plain InputError (a bus that is
    down or absent, which may come back)."""
    kw = dict(kwargs)
    if fd is None:
        fd = interface in ("socketcan",)
    if fd:
        kw["fd"] = True
    try:
        return can.Bus(interface=interface, channel=channel, **kw)
    except (can.CanInterfaceNotImplementedError, ImportError) as e:
        imp = e if isinstance(e, ImportError) else e.__cause__ if isinstance(e.__cause__, ImportError) else None
        if imp is not None and imp.name and not imp.name.startswith("can."):
            raise _missing(interface, imp.name.split(".")[0]) from e
        for mod in LAZY_MODULES.get(interface, ()):
            if mod in str(e):
                raise _missing(interface, mod) from e
        raise InterfaceUnavailable(f"cannot use CAN interface {interface!r}: {type(e).__name__}: {e}") from e
    except (can.CanError, OSError, ValueError, NotImplementedError) as e:
        raise InputError(f"cannot open CAN bus interface={interface!r} channel={channel!r}: "
                         f"{type(e).__name__}: {e}") from e


class _ToQueue(can.Listener):
    def __init__(self, q: "queue.Queue", name: str):
        self.q = q
        self.name = name
        self.errors: list[Exception] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put(Frame.from_can_message(msg, self.name))

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)
        self.q.put(exc)


class LiveSource:
    """Frames from one or more open buses, in arrival order."""

    def __init__(self, buses: dict[str, can.BusABC], maxsize: int = 1_000_000):
        self.buses = buses
        self.q: "queue.Queue" = queue.Queue(maxsize=maxsize)
        self.listeners = {name: _ToQueue(self.q, name) for name in buses}
        self.notifiers = [can.Notifier(bus, [self.listeners[name]], timeout=0.1)
                          for name, bus in buses.items()]
        self._stopped = threading.Event()

    def frames(self, timeout: float = 0.1) -> Iterator[Optional[Frame]]:
        """Yield frames; yields None when nothing arrived within ``timeout`` (so callers can tick)."""
        while not self._stopped.is_set():
            try:
                item = self.q.get(timeout=timeout)
            except queue.Empty:
                yield None
                continue
            if isinstance(item, Exception):
                raise InputError(f"CAN bus error: {type(item).__name__}: {item}")
            yield item

    def batches(self, timeout: float = 0.1, max_items: int = 4096) -> Iterator[list[Frame]]:
        """Yield lists of frames: wait up to ``timeout`` for the first, then take every frame
        already queued (up to ``max_items``); an empty list when nothing arrived (so callers can
        tick). A consumer that is behind gets its backlog in big lists instead of one frame per
        queue wake-up."""
        q = self.q
        while not self._stopped.is_set():
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                yield []
                continue
            if isinstance(item, Exception):
                raise InputError(f"CAN bus error: {type(item).__name__}: {item}")
            out = [item]
            out += self.drain(max_items - 1)
            yield out

    def drain(self, max_items: int = 10000) -> list[Frame]:
        out = []
        try:
            while len(out) < max_items:
                item = self.q.get_nowait()
                if isinstance(item, Exception):
                    raise InputError(f"CAN bus error: {type(item).__name__}: {item}")
                out.append(item)
        except queue.Empty:
            pass
        return out

    def stop(self) -> None:
        self._stopped.set()
        for n in self.notifiers:
            n.stop()
        for b in self.buses.values():
            try:
                b.shutdown()
            except Exception:
                pass


def open_live(interface: str, channels: list[str], **kwargs) -> LiveSource:
    buses = {}
    try:
        for ch in channels:
            buses[ch] = open_bus(interface, ch, **kwargs)
    except InputError:
        for b in buses.values():
            b.shutdown()
        raise
    return LiveSource(buses)
