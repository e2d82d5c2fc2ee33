"""Learned parameters persist per ``vehicle.id`` in a small JSON file (like openpilot's paramsd).

Layout (version 1)::

    {"version": 1,
     "vehicles": {"<vehicle.id>": {"saved_at": <unix s>,
                                   "estimators": {"<estimator name>": {...its state_dict()...}}}}}

Writes are atomic (a temporary file in the same directory, fsync, ``os.replace``, fsync of the
directory), so a crash or power cut never leaves a half-written file. Nothing non-finite is ever
written or restored: an estimator whose state holds a NaN or infinity is skipped on save (the
previous good entry is kept) and on load; each estimator's ``load_state`` then checks plausibility
of what it gets (ranges, positive definite covariances) and says whether it took it.

A file that is not this layout (random bytes, truncated JSON, another version, ``"estimators"``
not a table) is moved aside to ``<name>.corrupt-<UTC time>`` with one warning, and the next save
writes a fresh file; it is never raised into the estimation loop, nor silently overwritten.
:meth:`ParameterStore.check` tells at start whether the path can be written at all.

When the daemon saves is :class:`SavePolicy`'s: every ``[daemon] persist_interval_s`` (30 s) and
early on a significant change of a learned parameter (moved by more than its std, or its valid
flag changed), but not sooner than ``persist_min_interval_s`` (10 s) after the last save.

The path comes from ``[state] path = "..."`` in the config (relative to the config file), else
``$CANEST_STATE`` or ``~/.local/state/canest/params.json``.
"""
from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError

log = logging.getLogger(__name__)

VERSION = 1


class _Vehicle(BaseModel):
    model_config = ConfigDict(extra="allow")
    saved_at: Optional[float] = None
    estimators: dict[str, dict[str, Any]] = Field(default_factory=dict)


class _Layout(BaseModel):
    """The file's layout; anything else is a corrupt (or foreign) file."""

    model_config = ConfigDict(extra="allow")
    version: Literal[1]
    vehicles: dict[str, _Vehicle]


def _empty() -> dict:
    return {"version": VERSION, "vehicles": {}}


def _first_error(e: ValidationError) -> str:
    err = e.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    return f"{loc}: {err['msg']}" if loc else err["msg"]


def all_finite(obj: Any) -> bool:
    """True when every number inside ``obj`` (nested dicts/lists) is finite."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return True
    if isinstance(obj, (int, float)):
        return math.isfinite(obj)
    if isinstance(obj, Mapping):
        return all(all_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(all_finite(v) for v in obj)
    try:  # numpy scalars/arrays
        import numpy as np
        return bool(np.all(np.isfinite(np.asarray(obj, dtype=float))))
    except (TypeError, ValueError):
        return False


def _plain(obj: Any) -> Any:
    """JSON-ready copy (numpy values to Python)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def default_state_path(loaded_config: Any = None) -> Path:
    model = getattr(loaded_config, "model", None) if loaded_config is not None else None
    p = getattr(getattr(model, "state", None), "path", None)
    if p:
        p = Path(p).expanduser()
        cfg_path = getattr(loaded_config, "path", None)
        if not p.is_absolute() and cfg_path is not None:
            p = Path(cfg_path).parent / p
        return p
    env = os.environ.get("CANEST_STATE")
    if env:
        return Path(env).expanduser()
    return Path("~/.local/state/canest/params.json").expanduser()


class ParameterStore:
    """Reads and writes the per-vehicle parameter file."""

    def __init__(self, path: Union[str, Path]):
        self.path = Path(path)
        self.moved_to: Optional[Path] = None     # where the last corrupt file was moved aside

    def check(self) -> Optional[str]:
        """Why the file cannot be saved (None: it can): the path is a directory, its directory
        cannot be created or written. Tried for real (a temporary file created and removed)."""
        p = self.path
        if p.is_dir():
            return f"learned-parameter file {p} is a directory"
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
            os.close(fd)
            os.unlink(tmp)
        except OSError as e:
            return f"cannot write learned-parameter file {p}: {e.strerror or e}"
        return None

    def _move_aside(self, why: str) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        dest = self.path.with_name(f"{self.path.name}.corrupt-{stamp}")
        n = 1
        while dest.exists():
            dest = self.path.with_name(f"{self.path.name}.corrupt-{stamp}-{n}")
            n += 1
        try:
            os.replace(self.path, dest)
        except OSError as e:
            log.warning("%s: corrupt learned-parameter file (%s), cannot move it aside: %s; "
                        "starting from priors", self.path, why, e.strerror or e)
            return
        self.moved_to = dest
        log.warning("%s: corrupt learned-parameter file (%s); moved aside to %s, starting from "
                    "priors", self.path, why, dest.name)

    def _read(self, for_save: bool = False) -> dict:
        """The file's content; a missing file is empty, a corrupt one is moved aside (empty). A
        file that exists but cannot be read is empty on load and raises on save (``for_save``):
        what it holds (other vehicles too) is not overwritten unseen."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return _empty()
        except OSError as e:
            if for_save:
                raise
            if not isinstance(e, IsADirectoryError):   # a directory: check() reports it
                log.warning("%s: cannot read learned parameters: %s", self.path, e.strerror or e)
            return _empty()
        try:
            data = json.loads(raw, parse_constant=lambda c: float("nan"))
        except UnicodeDecodeError:
            self._move_aside("not UTF-8 text")
            return _empty()
        except ValueError as e:
            self._move_aside(f"not valid JSON: {e}")
            return _empty()
        try:
            _Layout.model_validate(data)
        except ValidationError as e:
            self._move_aside(f"unexpected layout: {_first_error(e)}")
            return _empty()
        return data

    def _finite(self, data: dict, vehicle_id: Optional[str]) -> dict[str, dict]:
        """Drop the stored states that are not entirely finite (they could not be written back);
        warn about those of ``vehicle_id``. Returns the states of ``vehicle_id``."""
        mine: dict[str, dict] = {}
        for vid, entry in data["vehicles"].items():
            est = entry.setdefault("estimators", {})
            for name in [n for n, st in est.items() if not all_finite(st)]:
                del est[name]
                if vid == vehicle_id:
                    log.warning("%s: stored state of %s/%s is not finite; ignored", self.path,
                                vid, name)
            if vid == vehicle_id:
                mine = est
        return mine

    def load(self, vehicle_id: str) -> dict[str, dict]:
        """The stored estimator states of one vehicle (only entries that are entirely finite)."""
        return dict(self._finite(self._read(), vehicle_id))

    def save(self, vehicle_id: str, states: Mapping[str, Mapping[str, Any]]) -> None:
        """Merge ``states`` into the file atomically; non-finite states keep the old entry."""
        data = self._read(for_save=True)
        self._finite(data, None)
        entry = data["vehicles"].setdefault(vehicle_id, {"estimators": {}})
        est = entry.setdefault("estimators", {})
        for name, st in states.items():
            if not st:
                continue
            if not all_finite(st):
                log.warning("not saving %s/%s: state holds non-finite values", vehicle_id, name)
                continue
            est[name] = _plain(st)
        entry["saved_at"] = time.time()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(data, f, indent=1, sort_keys=True, allow_nan=False)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        _fsync_dir(self.path.parent)


def _fsync_dir(d: Path) -> None:
    """The rename itself survives a power cut only once the directory is on disk."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def restore_checked(estimators: Iterable[Any], store: ParameterStore,
                    vehicle_id: str) -> tuple[list[str], list[str]]:
    """Load stored states into the estimators: (names whose state was accepted, names whose
    stored state their ``load_state`` rejected as implausible; those start from priors)."""
    states = store.load(vehicle_id)
    done, rejected = [], []
    for e in estimators:
        st = states.get(e.name)
        if st is None:
            continue
        try:
            ok = e.load_state(st)
        except Exception as exc:  # a state of the right layout but of values it cannot take
            log.warning("%s: stored state of %s/%s cannot be loaded (%s: %s)", store.path,
                        vehicle_id, e.name, type(exc).__name__, exc)
            ok = False
        # load_state says whether it took the state (None: an estimator that does not say)
        (rejected if ok is False else done).append(e.name)
    return done, rejected


def restore(estimators: Iterable[Any], store: ParameterStore, vehicle_id: str) -> list[str]:
    """Load stored states into the estimators; returns the names whose state was accepted."""
    return restore_checked(estimators, store, vehicle_id)[0]


def save(estimators: Iterable[Any], store: ParameterStore, vehicle_id: str) -> None:
    store.save(vehicle_id, {e.name: e.state_dict() for e in estimators})


def open_store(loaded_config: Any, path: Optional[Union[str, Path]] = None) -> ParameterStore:
    return ParameterStore(path if path is not None else default_state_path(loaded_config))


# ---------------------------------------------------------------------------------------------
def learned_snapshot(estimators: Iterable[Any], latest: Mapping[str, Any]) -> dict[str, tuple]:
    """``(value, std, valid)`` of every published learned parameter (each estimator's
    ``learned`` estimate names) in ``latest`` (name → :class:`~canest.estimators.base.Estimate`)."""
    out = {}
    for e in estimators:
        for n in getattr(e, "learned", ()):
            est = latest.get(n)
            if est is not None and est.source == e.name:
                out[n] = (float(est.value), float(est.std), bool(est.valid))
    return out


def significant_change(before: Mapping[str, tuple], now: Mapping[str, tuple]) -> Optional[str]:
    """What changed significantly from ``before`` to ``now`` (snapshots of :func:`learned_snapshot`):
    a valid flag, or a value by more than its (current) std; None when nothing did."""
    for name, (v, sd, ok) in now.items():
        old = before.get(name)
        if old is None:
            if ok:
                return f"{name} valid"
            continue
        v0, _sd0, ok0 = old
        if ok != ok0:
            return f"{name} {'valid' if ok else 'invalid'}"
        if math.isfinite(v) and math.isfinite(v0) and math.isfinite(sd) and sd > 0 and abs(v - v0) > sd:
            return f"{name} moved {v - v0:+.4g} (std {sd:.3g})"
    return None


class SavePolicy:
    """When to save the learned parameters (times in seconds of any monotonic clock, passed in):
    every ``interval_s`` since the last save, and early on a :func:`significant_change` since the
    last save's snapshot, but never sooner than ``min_interval_s`` after the last save."""

    def __init__(self, interval_s: float = 30.0, min_interval_s: float = 10.0):
        self.interval_s, self.min_interval_s = float(interval_s), float(min_interval_s)
        self.last_save: Optional[float] = None
        self.snapshot: dict[str, tuple] = {}

    def start(self, now: float, snapshot: Mapping[str, tuple]) -> None:
        """The state at start (restored or priors) counts as saved at ``now``."""
        self.saved(now, snapshot)

    def due(self, now: float, snapshot: Mapping[str, tuple]) -> Optional[str]:
        """Why a save is due now (None: not yet)."""
        since = math.inf if self.last_save is None else now - self.last_save
        if since >= self.interval_s:
            return "periodic"
        if since < self.min_interval_s:
            return None
        return significant_change(self.snapshot, snapshot)

    def saved(self, now: float, snapshot: Mapping[str, tuple]) -> None:
        self.last_save = now
        self.snapshot = dict(snapshot)
