"""Learned parameters persist per ``vehicle.id`` in a small JSON file (like openpilot's paramsd).

Layout (version 1)::

    {"version": 1,
     "vehicles": {"<vehicle.id>": {"saved_at": <unix s>,
                                   "estimators": {"<estimator name>": {...its state_dict()...}}}}}

Writes are atomic (a temporary file in the same directory, fsync, ``os.replace``), so a crash
never leaves a half-written file. Nothing non-finite is ever written or restored: an estimator
whose state holds a NaN or infinity is skipped on save (the previous good entry is kept) and on
load; each estimator's ``load_state`` then checks plausibility of what it gets (ranges, positive
definite covariances) and ignores anything implausible. A corrupt or foreign file is reported by
:meth:`ParameterStore.load` as empty, never raised into the estimation loop.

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
from typing import Any, Iterable, Mapping, Optional, Union

log = logging.getLogger(__name__)

VERSION = 1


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
    state = {}
    if loaded_config is not None:
        model = getattr(loaded_config, "model", None)
        state = getattr(model, "state", None) or {}
    p = state.get("path") if isinstance(state, Mapping) else None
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

    def _read(self) -> dict:
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {"version": VERSION, "vehicles": {}}
        except OSError as e:
            log.warning("%s: cannot read parameter state: %s", self.path, e)
            return {"version": VERSION, "vehicles": {}}
        try:
            data = json.loads(text, parse_constant=lambda c: float("nan"))
        except ValueError as e:
            log.warning("%s: parameter state is not valid JSON (%s); starting from priors",
                        self.path, e)
            return {"version": VERSION, "vehicles": {}}
        if not isinstance(data, dict) or data.get("version") != VERSION or \
                not isinstance(data.get("vehicles"), dict):
            log.warning("%s: unexpected parameter state layout; starting from priors", self.path)
            return {"version": VERSION, "vehicles": {}}
        return data

    def load(self, vehicle_id: str) -> dict[str, dict]:
        """The stored estimator states of one vehicle (only entries that are entirely finite)."""
        entry = self._read()["vehicles"].get(vehicle_id)
        if not isinstance(entry, dict) or not isinstance(entry.get("estimators"), dict):
            return {}
        out = {}
        for name, st in entry["estimators"].items():
            if isinstance(st, dict) and all_finite(st):
                out[name] = st
            else:
                log.warning("%s: stored state of %s/%s is not finite; ignored", self.path,
                            vehicle_id, name)
        return out

    def save(self, vehicle_id: str, states: Mapping[str, Mapping[str, Any]]) -> None:
        """Merge ``states`` into the file atomically; non-finite states keep the old entry."""
        data = self._read()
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


def restore(estimators: Iterable[Any], store: ParameterStore, vehicle_id: str) -> list[str]:
    """Load stored states into the estimators; returns the names restored."""
    states = store.load(vehicle_id)
    done = []
    for e in estimators:
        st = states.get(e.name)
        if st is not None:
            e.load_state(st)
            done.append(e.name)
    return done


def save(estimators: Iterable[Any], store: ParameterStore, vehicle_id: str) -> None:
    store.save(vehicle_id, {e.name: e.state_dict() for e in estimators})


def open_store(loaded_config: Any, path: Optional[Union[str, Path]] = None) -> ParameterStore:
    return ParameterStore(path if path is not None else default_state_path(loaded_config))
