"""GNSS fixes for the MCAP ``/gps`` channel (``foxglove.LocationFix``), from the ``gps_*`` roles.

A fix is made for every valid decoded frame of the message that carries ``gps_latitude``, with
``gps_longitude`` (and ``gps_altitude`` where the config maps it) from the same frame; a role
mapped to another message contributes its latest valid value decoded before (within
:data:`HOLD_S`). A frame that is invalid, or whose latitude or longitude is not finite or out of
range, makes no fix. Values are the roles' (WGS84 degrees, metres), converted as the config says.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

HOLD_S = 2.0        # a role from another message pairs with a latitude at most this much later


class LocationFixes:
    """Turns decoded GPS frames into ``(t, latitude, longitude, altitude)`` fixes; altitude is
    ``None`` without a ``gps_altitude`` role."""

    def __init__(self, roles: dict):
        self.lat = roles["gps_latitude"]
        self.lon = roles["gps_longitude"]
        self.alt = roles.get("gps_altitude")
        self.messages = {b.message for b in (self.lat, self.lon, self.alt) if b is not None}
        self._held: dict[str, tuple[float, float]] = {}   # role -> (t, value) decoded from another message

    @classmethod
    def from_roles(cls, roles: Optional[dict]) -> Optional["LocationFixes"]:
        """None unless the config maps both ``gps_latitude`` and ``gps_longitude``."""
        if not roles or "gps_latitude" not in roles or "gps_longitude" not in roles:
            return None
        return cls(roles)

    def _mine(self, b, message: str, channel: str) -> bool:
        return b is not None and b.message == message and (b.channel is None or b.channel == channel)

    def from_columns(self, cols_list) -> list[tuple]:
        """The fixes of one batch's decoded columns (every message of the batch, so that roles
        of two messages pair by time)."""
        parts: dict[str, list] = {}
        for cols in cols_list:
            name, ch = cols.message.name, cols.channel
            if name not in self.messages:
                continue
            for b in (self.lat, self.lon, self.alt):
                if self._mine(b, name, ch):
                    v = np.asarray(b.to_si(cols.values[b.signal], 1.0), dtype=float)
                    ok = cols.present[b.signal] & cols.valid & np.isfinite(v)
                    parts.setdefault(b.role, []).append((cols.timestamp[ok], v[ok]))
        series = {}
        for role, ps in parts.items():
            held = self._held.get(role) if role != "gps_latitude" else None
            ts = ([np.array([held[0]])] if held else []) + [p[0] for p in ps]
            vs = ([np.array([held[1]])] if held else []) + [p[1] for p in ps]
            t, v = np.concatenate(ts), np.concatenate(vs)
            o = np.argsort(t, kind="stable")
            series[role] = (t[o], v[o])
        for role in ("gps_longitude", "gps_altitude"):
            if role in series and len(series[role][0]):
                self._held[role] = (float(series[role][0][-1]), float(series[role][1][-1]))
        if "gps_latitude" not in series:
            return []
        t_fix, lat = series["gps_latitude"]
        lon = self._at(series, "gps_longitude", t_fix)
        alt = self._at(series, "gps_altitude", t_fix)
        out = []
        for k in range(len(t_fix)):
            if lon[k] == lon[k]:
                fix = _fix(float(t_fix[k]), float(lat[k]), float(lon[k]),
                           float(alt[k]) if alt[k] == alt[k] else None)
                if fix is not None:
                    out.append(fix)
        return out

    @staticmethod
    def _at(series: dict, role: str, t: np.ndarray) -> np.ndarray:
        """The role's latest value at or before each time ``t`` (within :data:`HOLD_S`), NaN
        where there is none."""
        if role not in series or not len(series[role][0]):
            return np.full(len(t), np.nan)
        ts, vs = series[role]
        j = np.searchsorted(ts, t, side="right") - 1
        jj = np.maximum(j, 0)
        fresh = (j >= 0) & (t - ts[jj] <= HOLD_S)
        return np.where(fresh, vs[jj], np.nan)

    def from_frame(self, df) -> Optional[tuple]:
        """The fix of one decoded frame (the per-frame path), or None."""
        name, ch = df.message.name, df.channel
        if name not in self.messages or not df.valid:
            return None
        vals = {}
        for b in (self.lat, self.lon, self.alt):
            if self._mine(b, name, ch) and b.signal in df.values:
                v = float(b.to_si(df.values[b.signal], 1.0))
                if math.isfinite(v):
                    vals[b.role] = v
                    if b.role != "gps_latitude":
                        self._held[b.role] = (float(df.timestamp), v)
        if "gps_latitude" not in vals:
            return None
        t = float(df.timestamp)
        lon = vals.get("gps_longitude", self._held_value("gps_longitude", t))
        if lon is None:
            return None
        alt = vals.get("gps_altitude", self._held_value("gps_altitude", t))
        return _fix(t, vals["gps_latitude"], lon, alt)

    def _held_value(self, role: str, t: float) -> Optional[float]:
        h = self._held.get(role)
        if h is None or not (0.0 <= t - h[0] <= HOLD_S):
            return None
        return h[1]


def _fix(t: float, lat: float, lon: float, alt: Optional[float]) -> Optional[tuple]:
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return None
    return (t, lat, lon, alt)
