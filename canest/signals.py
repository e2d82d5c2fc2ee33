"""The signal bus: samples ``(timestamp, name, value, valid)`` for roles and ``MESSAGE.SIGNAL`` names.

A consumer subscribes to roles and gets the latest value with its age and validity, for one time
(live: :meth:`SignalBus.tick_inputs`) or for an array of times (replay:
:meth:`SeriesStore.sample`, with ``np.searchsorted``). Both follow the same sample-and-hold rule:

- the held value is that of the latest *valid* sample at or before the time;
- the role is valid when the latest frame at or before the time was valid and the held value is not
  older than the role's timeout (a few message cycle times; configurable).

Role values are SI (converted with the config's unit, scale and offset); ``MESSAGE.SIGNAL`` values
are in DBC units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Optional

import numpy as np

from .config import LoadedConfig, RoleBinding
from .estimators.base import TickInputs


@dataclass
class Sample:
    value: float
    t: float
    valid: bool
    age: float


class _MsgLatest:
    """Latest frame of one message: its values (DBC units) as decoded, kept by reference."""

    __slots__ = ("values", "t_valid", "t_last", "last_ok")

    def __init__(self):
        self.values: dict = {}
        self.t_valid = -math.inf
        self.t_last = -math.inf
        self.last_ok = False


class _Latest:
    __slots__ = ("value", "t_valid", "t_last", "last_ok")

    def __init__(self):
        self.value = math.nan
        self.t_valid = -math.inf
        self.t_last = -math.inf
        self.last_ok = False


def role_timeouts(loaded: LoadedConfig, decoder) -> dict[str, float]:
    by_name = {m.name: m for m in decoder.all_messages()}
    out = {}
    for role, b in loaded.roles.items():
        if b.timeout_s is not None:
            out[role] = b.timeout_s
        else:
            cm = by_name.get(b.message)
            out[role] = decoder.timeout_s(cm) if cm is not None else loaded.model.dbc.default_timeout_s
    return out


class SignalBus:
    """Live signal bus: latest sample per name, role bindings applied to decoded frames."""

    def __init__(self, loaded: LoadedConfig, decoder, keep_signals: bool = True):
        self.roles = loaded.roles
        self.wheel_radius = loaded.vehicle.wheel_radius_m
        self.timeouts = role_timeouts(loaded, decoder)
        self._by_message: dict[str, list[RoleBinding]] = {}
        for b in self.roles.values():
            self._by_message.setdefault(b.message, []).append(b)
        self._latest: dict[str, _Latest] = {}
        self._msgs: dict[str, _MsgLatest] = {}
        self.keep_signals = keep_signals
        self.samples = {r: 0 for r in self.roles}
        self.valid_samples = {r: 0 for r in self.roles}
        self._subscribers: list = []

    def publish(self, t: float, name: str, value: float, valid: bool) -> None:
        s = self._latest.get(name)
        if s is None:
            s = self._latest[name] = _Latest()
        ok = bool(valid) and value == value
        s.t_last = t
        s.last_ok = ok
        if ok:
            s.value = value
            s.t_valid = t

    def publish_decoded(self, df) -> list[tuple[str, float, bool]]:
        """Publish a decoded frame's signals and roles; returns the role samples published."""
        t = df.timestamp
        if self.keep_signals:
            # MESSAGE.SIGNAL samples: one record per message, the decoded dict kept as it is
            e = self._msgs.get(df.message.name)
            if e is None:
                e = self._msgs[df.message.name] = _MsgLatest()
            e.t_last = t
            e.last_ok = df.valid
            if df.valid:
                e.values = df.values
                e.t_valid = t
        out = []
        for b in self._by_message.get(df.message.name, ()):
            if b.channel is not None and b.channel != df.channel:
                continue
            raw = df.values.get(b.signal)
            if raw is None:
                continue  # multiplexed signal absent in this frame
            v = b.to_si(raw, self.wheel_radius)
            ok = df.valid and math.isfinite(v)
            self.publish(t, b.role, v, ok)
            self.samples[b.role] += 1
            self.valid_samples[b.role] += ok
            out.append((b.role, v, ok))
        for cb in self._subscribers:
            cb(t, out)
        return out

    def signal_names(self) -> list[str]:
        """Every MESSAGE.SIGNAL seen so far."""
        return sorted(f"{m}.{k}" for m, e in self._msgs.items() for k in e.values)

    def latest(self, name: str, now: float) -> Sample:
        s = self._latest.get(name)
        if s is None:
            msg, dot, sig = name.partition(".")
            e = self._msgs.get(msg) if dot else None
            if e is None or sig not in e.values:
                return Sample(math.nan, -math.inf, False, math.inf)
            v = e.values[sig]
            age = now - e.t_valid
            return Sample(v, e.t_valid, e.last_ok and v == v, age)
        age = now - s.t_valid
        timeout = self.timeouts.get(name, math.inf)
        return Sample(s.value, s.t_valid, s.last_ok and age <= timeout, age)

    def tick_inputs(self, now: float, roles: Optional[Iterable[str]] = None) -> TickInputs:
        values, valid, age = {}, {}, {}
        for r in (roles if roles is not None else self.roles):
            s = self.latest(r, now)
            values[r], valid[r], age[r] = s.value, s.valid, s.age
        return TickInputs(now, values, valid, age)

    def on_samples(self, callback) -> None:
        """Call ``callback(t, [(role, value, valid), ...])`` for every decoded frame."""
        self._subscribers.append(callback)


def role_columns(by_message: dict[str, list[RoleBinding]], cols, wheel_radius: float):
    """The role samples of one decoded message's columns: ``(role, t, value SI, valid)``."""
    for b in by_message.get(cols.message.name, ()):
        if b.channel is not None and b.channel != cols.channel:
            continue
        present = cols.present[b.signal]
        v = b.to_si(cols.values[b.signal][present], wheel_radius)
        yield b.role, cols.timestamp[present], v, cols.valid[present] & np.isfinite(v)


def bindings_by_message(loaded: LoadedConfig) -> dict[str, list[RoleBinding]]:
    out: dict[str, list[RoleBinding]] = {}
    for b in loaded.roles.values():
        out.setdefault(b.message, []).append(b)
    return out


class SeriesStore:
    """Replay signal bus: columnar series per role, built from decoded message columns."""

    def __init__(self, loaded: LoadedConfig, decoder):
        self.loaded = loaded
        self.roles = loaded.roles
        self.wheel_radius = loaded.vehicle.wheel_radius_m
        self.timeouts = role_timeouts(loaded, decoder)
        self._parts: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {r: [] for r in self.roles}
        self._by_message = bindings_by_message(loaded)
        self._series: Optional[dict] = None
        self.t_min = math.inf
        self.t_max = -math.inf

    def add(self, cols) -> None:
        if len(cols):
            self.t_min = min(self.t_min, float(cols.timestamp.min()))
            self.t_max = max(self.t_max, float(cols.timestamp.max()))
        for role, t, v, ok in role_columns(self._by_message, cols, self.wheel_radius):
            self._parts[role].append((t, v, ok))
        self._series = None

    def series(self, role: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, value SI, valid) of a role, sorted by time."""
        if self._series is None:
            self._series = {}
        s = self._series.get(role)
        if s is None:
            parts = self._parts.get(role, [])
            if parts:
                t = np.concatenate([p[0] for p in parts])
                v = np.concatenate([p[1] for p in parts])
                ok = np.concatenate([p[2] for p in parts])
                o = np.argsort(t, kind="stable")
                s = (t[o], v[o], ok[o])
            else:
                s = (np.zeros(0), np.zeros(0), np.zeros(0, bool))
            self._series[role] = s
        return s

    def counts(self) -> dict[str, dict[str, int]]:
        out = {}
        for r in self.roles:
            t, _, ok = self.series(r)
            out[r] = {"samples": int(len(t)), "valid": int(ok.sum())}
        return out

    def sample(self, role: str, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample-and-hold at times ``T``: (value, valid, age)."""
        t, v, ok = self.series(role)
        n = len(T)
        if len(t) == 0:
            return np.full(n, np.nan), np.zeros(n, bool), np.full(n, np.inf)
        j = np.searchsorted(t, T, side="right") - 1           # latest frame at or before T
        vi = np.where(ok, np.arange(len(t)), -1)
        vi = np.maximum.accumulate(vi)                         # latest valid index at each frame
        k = np.where(j >= 0, vi[np.maximum(j, 0)], -1)
        has = k >= 0
        kk = np.maximum(k, 0)
        value = np.where(has, v[kk], np.nan)
        age = np.where(has, T - t[kk], np.inf)
        last_ok = np.where(j >= 0, ok[np.maximum(j, 0)], False)
        valid = has & last_ok & (age <= self.timeouts.get(role, math.inf))
        return value, valid, age
