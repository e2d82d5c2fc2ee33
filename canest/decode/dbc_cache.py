"""A user cache of compiled DBCs: a replay whose DBC is cached parses nothing with cantools, so
it imports neither cantools nor python-can (nor what python-can imports: asammdf, pandas).

One JSON file per DBC path (and ``strict`` setting) holds the compiled messages
(:class:`~canest.decode.compiled.CompiledMessage`, every field the decoder and the role binding
read) and the log messages the parse gave (cantools' and canest's warnings about the file),
which a cached load logs again: a run says the same with or without the cache. The entry is used
only when its key matches: a hash of the DBC's bytes, the ``strict`` setting, the entry format
:data:`FORMAT`, canest's and cantools' versions and the source of the modules that compile a DBC.
Anything else (an edited DBC, another cantools, a file that is not a valid entry) is a miss: the
DBC is parsed with cantools, and the entry written anew (to a temporary file, then renamed).

Where: ``$CANEST_DBC_CACHE`` if set (``off``: no cache), else ``$XDG_CACHE_HOME/canest/dbc``,
else ``~/.cache/canest/dbc``. A directory that cannot be made or written never fails a load:
the DBC is parsed as without a cache (a debug log says why).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Optional

from .compiled import CompiledDbc, CompiledMessage, CompiledSignal

log = logging.getLogger(__name__)

FORMAT = 1
LOGGERS = ("cantools", "canest.config")    # what a DBC's parse logs through
_SOURCES = ("compiled.py", "dbc_cache.py", "../dbc_orphans.py")
_SIGNAL_FIELDS = ("name", "length", "little_endian", "is_signed", "is_float", "scale", "offset", "unit",
                  "byte_lo", "byte_hi", "shift", "mux_signal", "is_multiplexer")


def cache_dir() -> Optional[Path]:
    """The cache directory (not made yet), or None when ``CANEST_DBC_CACHE=off``."""
    env = os.environ.get("CANEST_DBC_CACHE", "").strip()
    if env.lower() == "off":
        return None
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "canest" / "dbc"


def _versions() -> bytes:
    from importlib.metadata import PackageNotFoundError, version

    from .. import __version__

    try:
        cantools = version("cantools")
    except PackageNotFoundError:
        cantools = "?"
    h = hashlib.sha256(f"{FORMAT}|{__version__}|{cantools}".encode())
    here = Path(__file__).parent
    for name in _SOURCES:
        try:
            h.update((here / name).read_bytes())
        except OSError:
            h.update(name.encode())
    return h.digest()


def entry_key(data: bytes, strict: bool) -> str:
    """The key an entry must carry to stand for a DBC of these bytes, loaded so."""
    h = hashlib.sha256(_versions())
    h.update(b"strict" if strict else b"lenient")
    h.update(data)
    return h.hexdigest()


def entry_path(directory: Path, dbc: Path, strict: bool) -> Path:
    name = hashlib.sha256(f"{dbc}|{int(strict)}".encode()).hexdigest()[:32]
    return directory / f"{name}.json"


# ---- the entry's JSON -----------------------------------------------------------------------
def _number(x):
    if type(x) not in (int, float):       # cantools' decimal or other numbers: not cached
        raise TypeError(f"not an int or float: {x!r}")
    return x


def signal_to_json(s: CompiledSignal) -> dict:
    d = {f: getattr(s, f) for f in _SIGNAL_FIELDS}
    d["scale"], d["offset"] = _number(s.scale), _number(s.offset)
    d["mux_ids"] = None if s.mux_ids is None else sorted(s.mux_ids)
    d["choices"] = None if s.choices is None else [[k, v] for k, v in s.choices.items()]
    return d


def message_to_json(cm: CompiledMessage) -> dict:
    index = {id(s): i for i, s in enumerate(cm.signals)}
    return {"name": cm.name, "frame_id": cm.frame_id, "is_extended": cm.is_extended, "is_fd": cm.is_fd,
            "length": cm.length, "cycle_time_s": cm.cycle_time_s,
            "signals": [signal_to_json(s) for s in cm.signals],
            "counter": None if cm.counter is None else index[id(cm.counter)],
            "checksum": None if cm.checksum is None else index[id(cm.checksum)],
            "checksum_byte": cm.checksum_byte, "checksum_algorithm": cm.checksum_algorithm,
            "declared": list(cm.declared)}


def signal_from_json(d: dict) -> CompiledSignal:
    kw = {f: d[f] for f in _SIGNAL_FIELDS}
    kw["mux_ids"] = None if d["mux_ids"] is None else frozenset(d["mux_ids"])
    kw["choices"] = None if d["choices"] is None else {int(k): str(v) for k, v in d["choices"]}
    return CompiledSignal(**kw)


def message_from_json(d: dict) -> CompiledMessage:
    sigs = [signal_from_json(s) for s in d["signals"]]
    return CompiledMessage(
        name=d["name"], frame_id=d["frame_id"], is_extended=d["is_extended"], is_fd=d["is_fd"],
        length=d["length"], cycle_time_s=d["cycle_time_s"], signals=sigs,
        counter=None if d["counter"] is None else sigs[d["counter"]],
        checksum=None if d["checksum"] is None else sigs[d["checksum"]],
        checksum_byte=d["checksum_byte"], checksum_algorithm=d["checksum_algorithm"],
        declared=tuple(d["declared"]))


# ---- the parse's log messages ---------------------------------------------------------------
@contextmanager
def captured_logs() -> Iterator[list]:
    """While inside: what the DBC loggers (:data:`LOGGERS`) log is gathered as ``[logger,
    level, message]`` (down to WARNING even where a logger is set higher), not emitted;
    :func:`emit` logs it afterwards, through the same loggers and their settings then."""
    notes: list = []

    class _Gather(logging.Handler):
        def emit(self, record):
            notes.append([record.name, record.levelno, record.getMessage()])

    gather = _Gather(logging.NOTSET)
    saved = []
    for name in LOGGERS:
        lg = logging.getLogger(name)
        saved.append((lg, lg.level, lg.propagate, lg.handlers))
        level = min(lg.getEffectiveLevel(), logging.WARNING)
        lg.handlers, lg.propagate = [gather], False
        lg.setLevel(level)
    try:
        yield notes
    finally:
        for lg, level, propagate, handlers in saved:
            lg.handlers, lg.propagate = handlers, propagate
            lg.setLevel(level)


def emit(notes: list) -> None:
    for name, level, message in notes:
        logging.getLogger(name).log(level, "%s", message)


# ---- load -----------------------------------------------------------------------------------
def _read(entry: Path, key: str) -> Optional[tuple[list, list]]:
    """(messages, notes) of a valid entry with this key; None (with a debug log) otherwise."""
    try:
        raw = entry.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        log.debug("DBC cache %s: cannot read (%s)", entry, e)
        return None
    try:
        d = json.loads(raw)
        if d.get("format") != FORMAT or d.get("key") != key:
            log.debug("DBC cache %s: stale (another DBC, canest or cantools)", entry)
            return None
        return [message_from_json(m) for m in d["messages"]], list(d["notes"])
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        log.debug("DBC cache %s: not a valid entry, ignored (%s: %s)", entry, type(e).__name__, e)
        return None


def _write(entry: Path, key: str, compiled: CompiledDbc, notes: list) -> None:
    try:
        body = json.dumps({"format": FORMAT, "key": key, "path": compiled.path, "notes": notes,
                           "messages": [message_to_json(cm) for cm in compiled.messages]},
                          separators=(",", ":")).encode()
    except (TypeError, ValueError) as e:
        log.debug("DBC cache: %s not cached (%s)", compiled.path, e)
        return
    tmp = entry.with_name(f".{entry.name}.{os.getpid()}.tmp")
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(body)
        os.replace(tmp, entry)
    except OSError as e:
        log.debug("DBC cache %s: not written (%s)", entry, e)
        try:
            tmp.unlink()
        except OSError:
            pass


def load(path: Path, strict: bool, parse: Callable[[Path, bool], object]) -> CompiledDbc:
    """The DBC at ``path`` compiled: from the cache when an entry for its bytes is there, else
    ``parse(path, strict)`` (a cantools Database; its errors pass through) compiled and cached.
    Either way the parse's log messages are logged."""
    directory = cache_dir()
    data = None
    if directory is not None:
        try:
            data = path.read_bytes()
        except OSError:
            data = None            # the parse says what is wrong with the file
    if data is None:
        return CompiledDbc.from_database(parse(path, strict), str(path), strict)
    key = entry_key(data, strict)
    entry = entry_path(directory, path, strict)
    hit = _read(entry, key)
    if hit is not None:
        messages, notes = hit
        emit(notes)
        return CompiledDbc(path=str(path), strict=strict, messages=messages)
    try:
        with captured_logs() as notes:
            db = parse(path, strict)
    finally:
        emit(notes)
    compiled = CompiledDbc.from_database(db, str(path), strict)
    _write(entry, key, compiled, notes)
    return compiled
