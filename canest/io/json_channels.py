"""The JSON channels of canest's logs: topics, schemas and payloads, the same for every sink.

:class:`JsonChannels` formats what canest logs — raw frames, decoded signals, role mappings, GNSS
fixes, estimates, log events — as the JSON messages of its channels (schemas in
:mod:`canest.io.mcap_schemas`). A sink subclasses it and says where a channel and a message go:
:class:`~canest.io.mcap.McapSink` into an MCAP file, :class:`~canest.io.foxglove_live.FoxgloveSink`
to the Foxglove app over its WebSocket protocol; both carry the same channels, schemas and bytes,
raw frames apart: a file holds them in batches (:meth:`JsonChannels.write_frames`), the live view
serves them one per message (:meth:`JsonChannels.write_frame`).

The frequent channels' JSON is formatted directly: byte for byte what
``json.dumps(..., separators=(",", ":"))`` gives for the same dict (floats as ``float.__repr__``,
a signal whose number is not finite left out, an estimate's ``null``, strings through
``json.dumps``).
"""
from __future__ import annotations

import json
import math
from typing import Optional

import numpy as np

from ..frame import FrameBatch
from . import frame_batches as fb
from .estimate_json import block_bodies
from .gps import LocationFixes
from .mcap_schemas import decoded_message_schema, estimates_schema, roles_schema, schema_bytes

FRAMES_TOPIC = "/can/frames"
FRAME_BATCHES_TOPIC = fb.FRAME_BATCHES_TOPIC
LOG_TOPIC = "/log"
ROLES_TOPIC = "/roles"
GPS_TOPIC = "/gps"
GPS_FRAME_ID = "gps"
LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def _time(t: float) -> dict:
    ns = _ns(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(x) -> Optional[float]:
    x = float(x)
    return x if math.isfinite(x) else None


def _si_unit(role: str) -> str:
    from ..units import ROLES
    r = ROLES.get(role)
    return r.si_unit if r is not None else "1"   # seatbelt_<seat>: a boolean


json_number = _num
json_time = _time

# the per-record JSON of the frequent channels, formatted directly (byte for byte what
# json.dumps(..., separators=(",", ":")) gives for the same dict: floats as float.__repr__,
# a signal whose number is not finite left out, an estimate's null, strings through json.dumps)
_frepr = float.__repr__
_JBOOL = ("false", "true")
_INF = math.inf


def _jnum(x) -> Optional[str]:
    """The JSON text of a finite number; None for NaN and inf (the key is then left out)."""
    x = float(x)
    return None if x != x or x == _INF or x == -_INF else _frepr(x)


def _num_text(cache: list, i: int, v: float, key: str) -> str:
    """``key`` + the JSON number of ``v`` (null when not finite) + ``,``; the text of ``cache[i+1]``
    again when ``v`` equals ``cache[i]`` (0.0 and -0.0 are equal but print differently)."""
    if v == cache[i] and v != 0.0:
        return cache[i + 1]
    j = _jnum(v)
    txt = key + ("null" if j is None else j) + ","
    cache[i], cache[i + 1] = v, txt
    return txt


def _fd_text(frame) -> str:
    if not frame.is_fd:
        return "false"
    return _FD_JSON[4 | bool(frame.bitrate_switch) << 1 | bool(frame.error_state_indicator)]


def _finite(d: dict) -> dict:
    """``d`` without the keys whose number is not finite."""
    return {k: float(v) for k, v in d.items() if v is not None and math.isfinite(v)}


_FRAME_JSON = ('{"timestamp":{"sec":%d,"nsec":%d},"t":%s,"channel":%s,"id":%d,"extended":%s,'
               '"fd":%s,"dlc":%d,"data":"%s"}')
# the text after "fd": by 4 * fd + 2 * BRS + ESI; a CAN FD frame carries its brs and esi flags
_FD_JSON = tuple("false" if not k & 4 else f'true,"brs":{_JBOOL[k >> 1 & 1]},"esi":{_JBOOL[k & 1]}'
                 for k in range(8))
_DECODED_JSON = ('{"timestamp":{"sec":%d,"nsec":%d},"t":%s,"channel":%s,"valid":%s,"reason":%s,'
                 '"signals":{%s}}')
_ESTIMATES_JSON = '{"timestamp":{"sec":%d,"nsec":%d},"t":%s,"estimates":{%s}}'
_EST_JSON = '%s:{%s%s"valid":%s%s}'


class JsonChannels:
    """The content of canest's channels, written through :meth:`_register` and :meth:`_add_bytes`
    (what a sink defines); :meth:`maybe_flush` is called after each write method."""

    def __init__(self):
        self._channels: dict[str, object] = {}   # topic -> the sink's channel handle
        self._jstrs: dict[str, str] = {}
        self._num_cache: dict[str, dict] = {}   # topic -> field -> last numbers and their text
        self._fixes: Optional[LocationFixes] = None   # set by write_roles when GPS is mapped

    # ---- what a sink defines -----------------------------------------------------------------
    def _register(self, topic: str, schema: str, data: bytes):
        """A new channel on ``topic`` with the JSON schema named ``schema`` (its bytes ``data``);
        returns the handle :meth:`_add_bytes` gets."""
        raise NotImplementedError

    def _add_bytes(self, cid, ns: int, data: bytes) -> None:
        """One message (its JSON bytes) on a channel, at log time ``ns`` (ns)."""
        raise NotImplementedError

    def maybe_flush(self) -> None:
        pass

    # ---- plumbing ----------------------------------------------------------------------------
    def _channel(self, topic: str, schema: str, schema_json: Optional[dict] = None):
        cid = self._channels.get(topic)
        if cid is None:
            data = json.dumps(schema_json).encode() if schema_json is not None else schema_bytes(schema)
            cid = self._channels[topic] = self._register(topic, schema, data)
        return cid

    def _add(self, cid: int, t: float, payload: dict) -> None:
        self._add_bytes(cid, _ns(t), json.dumps(payload, separators=(",", ":"), allow_nan=False).encode())


    def _signal_texts(self, topic: str, names, values) -> list:
        """``"name":number`` of each signal; a value equal to the one written last for the same
        signal reuses its text (formatting floats is slow in the emulated VM; the bytes are the
        same)."""
        cache = self._num_cache.get(topic)
        if cache is None:
            cache = self._num_cache[topic] = {}
        out = []
        for k, v in zip(names, values):
            c = cache.get(k)
            if c is not None and v == c[0] and v != 0.0:
                txt = c[1]
            else:
                j = _jnum(v)
                txt = None if j is None else self._jstr(k) + ":" + j
                cache[k] = (v, txt)
            if txt is not None:   # a number that is not finite: the key is left out
                out.append(txt)
        return out

    def _jstr(self, s: str) -> str:
        """``json.dumps(s)``, cached (channel, message, signal and estimate names repeat)."""
        j = self._jstrs.get(s)
        if j is None:
            j = self._jstrs[s] = json.dumps(s)
        return j

    # ---- content -----------------------------------------------------------------------------
    def write_message(self, topic: str, schema: str, t: float, payload: dict,
                      schema_json: Optional[dict] = None) -> None:
        """One JSON message on any topic (e.g. the simulator's ``/truth``).

        ``schema`` names a JSON schema: one of canest's (:mod:`canest.io.mcap_schemas`) or, with
        ``schema_json``, the caller's own (registered on first use). Payload floats must be finite
        (NaN/inf go as ``null``: pass them through :func:`json_number`). Flushes like every writer
        here: the chunk in progress reaches the disk within ``flush_interval_s``."""
        self._add(self._channel(topic, schema, schema_json), t, payload)
        self.maybe_flush()

    def write_frames(self, batch: FrameBatch) -> None:
        """Raw frames on ``/can/frame_batches`` (``canest.CanFrameBatch``: up to
        :data:`~canest.io.frame_batches.MAX_FRAMES` frames per message, columnar)."""
        self._frame_batch_messages(batch)
        self.maybe_flush()

    def _frame_batch_messages(self, batch: FrameBatch) -> None:
        n = len(batch)
        if not n:
            return
        cid = self._channels.get(FRAME_BATCHES_TOPIC) or self._channel(FRAME_BATCHES_TOPIC, fb.SCHEMA_NAME)
        step = fb.MAX_FRAMES
        for a in range(0, n, step):
            ns, data = fb.encode(batch if n <= step else batch.take(slice(a, a + step)))
            self._add_bytes(cid, ns, data)

    def write_frame(self, frame) -> None:
        """One raw frame as one ``/can/frames`` message (``canest.CanFrame``: what the live
        Foxglove view serves; :class:`~canest.io.mcap.McapSink` writes frame batches instead).
        The JSON is formatted directly (what ``json.dumps`` of the ``canest.CanFrame`` dict
        gives, 4× cheaper)."""
        cid = self._channels.get(FRAMES_TOPIC) or self._channel(FRAMES_TOPIC, "canest.CanFrame")
        t = float(frame.timestamp)
        ns = _ns(t)
        data = frame.data
        self._add_bytes(cid, ns, (_FRAME_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, _frepr(t),
                                                self._jstr(frame.channel), frame.arbitration_id,
                                                _JBOOL[bool(frame.is_extended)], _fd_text(frame),
                                                len(data), data.hex())).encode())
        self.maybe_flush()

    def _signals_channel(self, topic: str, message) -> int:
        return self._channels.get(topic) or self._channel(
            topic, "canest.DecodedMessage." + message.name,
            decoded_message_schema(message.name, [sg.name for sg in message.signals]))

    def write_decoded(self, cols) -> None:
        """One message on ``/signals/<MESSAGE>`` per decoded frame (a MessageColumns), formatted
        like :meth:`write_decoded_frame`."""
        from ..decode.decoder import REASONS
        topic = "/signals/" + cols.message.name
        cid = self._signals_channel(topic, cols.message)
        names = list(cols.values)
        vals = (np.column_stack([cols.values[n] for n in names]) if names else np.zeros((len(cols), 0))).tolist()
        chan = self._jstr(cols.channel)
        js = self._jstr
        add = self._add_bytes
        for t, ok, r, row in zip(cols.timestamp.tolist(), cols.valid.tolist(), cols.reason.tolist(), vals):
            ns = _ns(t)
            sig = ",".join(self._signal_texts(topic, names, row))
            add(cid, ns, (_DECODED_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, _frepr(float(t)), chan,
                                           _JBOOL[bool(ok)], js(REASONS[int(r)]), sig)).encode())
        self.maybe_flush()

    def write_decoded_frame(self, df, signals: bool = True) -> None:
        """One decoded frame on ``/signals/<MESSAGE>`` (the per-frame path), formatted directly
        like :meth:`write_frame` (the same JSON as ``json.dumps`` of the dict, a signal whose value
        is not finite left out); a GNSS fix on ``/gps`` where it makes one. ``signals=False``:
        only the fix."""
        if self._fixes is not None:
            fix = self._fixes.from_frame(df)
            if fix is not None:
                self.write_location_fix(*fix)
        if not signals:
            return
        from ..decode.decoder import REASONS
        topic = "/signals/" + df.message.name
        cid = self._channels.get(topic) or self._signals_channel(topic, df.message)
        t = float(df.timestamp)
        ns = _ns(t)
        js = self._jstr
        sig = ",".join(self._signal_texts(topic, df.values.keys(), df.values.values()))
        self._add_bytes(cid, ns, (_DECODED_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, _frepr(t),
                                                  js(df.channel), _JBOOL[bool(df.valid)],
                                                  js(REASONS[df.reason]), sig)).encode())
        self.maybe_flush()

    def write_location_fixes(self, cols_list) -> None:
        """The ``/gps`` fixes of one batch's decoded columns (every message of the batch; after
        :meth:`write_roles` with the GNSS roles mapped, else nothing)."""
        if self._fixes is not None:
            for fix in self._fixes.from_columns(cols_list):
                self.write_location_fix(*fix)

    def write_roles(self, t: float, roles: dict, wheel_radius_m: Optional[float] = None) -> None:
        """The ``/roles`` message (the config's role → signal mapping, written once per file, at
        the file's first time ``t``), and from now on a ``/gps`` fix for each decoded frame that
        makes one (:class:`~canest.io.gps.LocationFixes`; the config must map ``gps_latitude`` and
        ``gps_longitude``). ``roles`` are the config's :class:`~canest.config.RoleBinding` by role;
        ``wheel_radius_m`` (the config's ``vehicle.wheel_radius_m``), when given, is written too:
        a reader needs it to turn a ``per_wheel_radius`` signal into its role's SI value."""
        self._add(self._channel(ROLES_TOPIC, "canest.Roles", roles_schema(list(roles))), t,
                  self.roles_payload(t, roles, wheel_radius_m))
        self._fixes = LocationFixes.from_roles(roles)
        self.maybe_flush()

    @staticmethod
    def roles_payload(t: float, roles: dict, wheel_radius_m: Optional[float] = None) -> dict:
        """The ``/roles`` message at time ``t`` (see :meth:`write_roles`)."""
        payload = {"timestamp": _time(t), "t": float(t), "roles": {
            r: {"signal": f"{b.message}.{b.signal}", "channel": b.channel or "", "unit": b.unit,
                "si_unit": _si_unit(r), "factor": float(b.factor), "per_wheel_radius": bool(b.per_radius),
                "scale": float(b.scale), "offset": float(b.offset)} for r, b in roles.items()}}
        if wheel_radius_m is not None and math.isfinite(wheel_radius_m):
            payload["wheel_radius_m"] = float(wheel_radius_m)
        return payload

    def write_location_fix(self, t: float, latitude: float, longitude: float,
                           altitude: Optional[float] = None) -> None:
        """One GNSS fix on ``/gps`` (``foxglove.LocationFix``): degrees WGS84, altitude in m
        (0 when unknown); the covariance is unknown (``position_covariance_type`` 0)."""
        cid = self._channels.get(GPS_TOPIC) or self._channel(GPS_TOPIC, "foxglove.LocationFix")
        alt = float(altitude) if altitude is not None and math.isfinite(altitude) else 0.0
        self._add(cid, t, {"timestamp": _time(t), "frame_id": GPS_FRAME_ID, "latitude": float(latitude),
                           "longitude": float(longitude), "altitude": alt,
                           "position_covariance": [0.0] * 9, "position_covariance_type": 0})

    def write_estimates(self, t: float, estimator: str, estimates) -> None:
        """One message on ``/estimates/<estimator>``: ``estimates`` are
        :class:`~canest.estimators.base.Estimate` or ``(name, value, std, valid, t_updated)``
        tuples (what the daemon's writer process gets: 10× cheaper to pickle).

        Formatting a float is the writer's largest cost in the emulated VM (software floating
        point): a number equal to the one written last for the same estimate field (28 % of them
        on the demo drive at 10 Hz) or a ``t_updated`` equal to the tick time (28 %) reuses its
        text; the bytes are the same."""
        estimates = list(estimates)
        cid = self._estimates_channel(estimator, estimates)
        t = float(t)
        ns = _ns(t)
        self._add_bytes(cid, ns, (_ESTIMATES_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, _frepr(t),
                                                    self._estimates_body(estimator, t, estimates))).encode())
        self.maybe_flush()

    def write_estimate_blocks(self, t, blocks) -> None:
        """A block of ticks' estimates (:func:`canest.estimators.blocks.write_block`): the
        messages :meth:`write_estimates` writes tick by tick, in the same order and bytes; a block
        step's columns formatted a column at a time (:mod:`canest.io.estimate_json`)."""
        ts = t.tolist()
        texts = []
        for b in blocks:
            first = next(filter(None, map(b.estimates, range(len(ts)))), None)
            if first is None:
                continue
            cid = self._estimates_channel(b.source, first)
            if b.lists is not None:
                texts.append((cid, [self._estimates_body(b.source, ti, ests) if ests else None
                                    for ti, ests in zip(ts, b.lists)]))
            else:
                texts.append((cid, block_bodies(b.names, b.data, self._jstr)))
        add = self._add_bytes
        for i, ti in enumerate(ts):
            ns = _ns(ti)
            head = None
            for cid, bodies in texts:
                body = bodies[i]
                if body is None:
                    continue
                if head is None:
                    head = (ns // 1_000_000_000, ns % 1_000_000_000, _frepr(ti))
                add(cid, ns, (_ESTIMATES_JSON % (*head, body)).encode())
        self.maybe_flush()

    def _estimates_channel(self, estimator: str, estimates: list):
        """The ``/estimates/<estimator>`` channel, registered with the names of ``estimates``
        (the first it carries) if new."""
        topic = "/estimates/" + estimator
        cid = self._channels.get(topic)
        if cid is None:
            names = [e[0] if type(e) is tuple else e.name for e in estimates]
            cid = self._channel(topic, "canest.Estimates." + estimator, estimates_schema(estimator, names))
        return cid

    def _estimates_body(self, estimator: str, t: float, estimates) -> str:
        """The ``"estimates"`` object body of one tick's estimates."""
        topic = "/estimates/" + estimator
        ts = _frepr(t)
        tus = ',"t_updated":' + ts
        js = self._jstr
        cache = self._num_cache.get(topic)
        if cache is None:
            cache = self._num_cache[topic] = {}
        parts = []
        for e in estimates:
            if type(e) is not tuple:
                e = (e.name, e.value, e.std, e.valid, e.t_updated)
            name = e[0]
            c = cache.get(name)
            if c is None:
                c = cache[name] = [math.nan, "", math.nan, "", math.nan, ""]
            # each text with its key (and comma), null for a number that is not finite
            vs = _num_text(c, 0, e[1], '"value":')
            ss = _num_text(c, 2, e[2], '"std":')
            v = e[4]
            if v == t and t != 0.0:
                us = tus
            elif v == c[4] and v != 0.0:
                us = c[5]
            else:
                j = _jnum(v)
                us = ',"t_updated":' + ("null" if j is None else j)
                c[4], c[5] = v, us
            parts.append(_EST_JSON % (js(name), vs, ss, _JBOOL[bool(e[3])], us))
        return ",".join(parts)

    def log(self, t: float, level: str, message: str, name: str = "canest", file: str = "", line: int = 0) -> None:
        """One event on ``/log`` (``foxglove.Log``; ``level`` one of :data:`LEVELS`)."""
        cid = self._channels.get(LOG_TOPIC) or self._channel(LOG_TOPIC, "foxglove.Log")
        self._add(cid, t, {"timestamp": _time(t), "level": LEVELS.get(level, 2), "message": str(message),
                           "name": str(name), "file": str(file or ""), "line": max(0, int(line or 0))})
