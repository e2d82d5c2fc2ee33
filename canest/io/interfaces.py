"""python-can interfaces by name (socketcan, virtual, udp_multicast, canest_loopback, …): whether
one can work on this installation (:func:`check_interface`) and opening a bus
(:func:`open_bus`), with errors that say what failed and what to install.
"""
from __future__ import annotations

from typing import Optional

import can

from ..errors import InputError, InterfaceUnavailable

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
