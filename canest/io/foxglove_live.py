"""The live Foxglove view: canest's channels served to the Foxglove app over its WebSocket protocol
(foxglove-sdk's server), with the topics, schemas and JSON payloads of canest's MCAP — both sinks
write :class:`~canest.io.json_channels.JsonChannels`.

- Off unless asked for (``--foxglove [HOST:]PORT``, ``[daemon] foxglove``). Without a host it binds
  127.0.0.1 only: the view carries GPS positions and needs no authentication, so another
  interface is served only when the address names it.
- The server runs on foxglove-sdk's own threads. Writing a message queues it for each client
  subscribed to its channel (a bounded queue per client: a slow client loses its oldest
  messages), so the frame path and the ticks never wait for a client.
- A channel is advertised with its first message. The message of a channel that no client
  subscribes to is not even formatted (a dict look-up and foxglove's ``has_sinks``).
- ``/roles`` goes out at start and again to each client that subscribes to it.
- Its own foxglove ``Context``: nothing else in the process logs to this server, and its channels
  go nowhere else.
"""
from __future__ import annotations

import errno
import logging
import socket
import threading
import time
from typing import Optional

from ..errors import InputError
from .json_channels import FRAME_BATCHES_TOPIC, FRAMES_TOPIC, GPS_TOPIC, LOG_TOPIC, ROLES_TOPIC, JsonChannels

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
INSTALL = "pip install 'canest[foxglove]'"


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` as ``(host, port)``, the host 127.0.0.1 when it
    is not given; ValueError says what is wrong."""
    host, sep, port = str(text).strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"{text!r}: write an IPv6 host in brackets, [HOST]:PORT")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r}: give [HOST:]PORT, the port a number") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{text!r}: the port must be 0-65535")
    if sep and not host:
        raise ValueError(f"{text!r}: give [HOST:]PORT")
    return host or DEFAULT_HOST, p


def import_foxglove(what: str):
    """The ``foxglove`` module (foxglove-sdk); an :class:`InputError` naming the extra without it."""
    try:
        import foxglove
    except ImportError:
        raise InputError(f"{what}: the live Foxglove view needs the foxglove-sdk package, which is "
                         f"not installed: {INSTALL}") from None
    return foxglove


def check_address(host: str, port: int, what: str) -> None:
    """Fail now, with an :class:`InputError`, when ``host:port`` cannot be listened on (a port in
    use, an address not on this machine): before the daemon starts anything. The server binds
    it later (after the daemon's writer process is forked)."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as e:
        raise InputError(f"{what} {host}:{port}: {e.strerror or e}") from None
    fam, typ, proto, _c, addr = infos[0]
    with socket.socket(fam, typ, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as the server binds
        try:
            s.bind(addr)
            s.listen(1)
        except OSError as e:
            why = "the port is in use" if e.errno == errno.EADDRINUSE else (e.strerror or str(e))
            raise InputError(f"{what} {host}:{port}: cannot serve the live Foxglove view: {why}") from None


class FoxgloveSink(JsonChannels):
    """canest's channels served live on ``host:port`` (see the module's description).

    ``what`` names the option in error messages (``--foxglove``, ``daemon.foxglove``). ``roles``
    (the config's role bindings) and ``wheel_radius_m`` give ``/roles`` and the ``/gps`` fixes,
    as in the MCAP."""

    def __init__(self, host: str, port: int, what: str = "--foxglove", roles: Optional[dict] = None,
                 wheel_radius_m: Optional[float] = None, name: str = "canest"):
        super().__init__()
        fg = self._fg = import_foxglove(what)
        self._ctx = fg.Context()
        self._lock = threading.Lock()
        self._live: dict = {}            # topic -> foxglove.Channel
        self._roles: Optional[tuple] = None
        self.closed = False
        try:
            self.server = fg.start_server(name=name, host=host, port=port, context=self._ctx,
                                          server_listener=_listener(fg, self))
        except RuntimeError as e:   # foxglove's error: "FoxgloveError: Failed to bind port: …"
            why = str(e).split(": ", 1)[-1]
            raise InputError(f"{what} {host}:{port}: cannot serve the live Foxglove view: {why}") from None
        self.host, self.port = host, self.server.port
        if roles is not None:
            self.write_roles(time.time(), roles, wheel_radius_m)

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{h}:{self.port}"

    # ---- plumbing ------------------------------------------------------------------------------
    def _register(self, topic: str, schema: str, data: bytes):
        with self._lock:   # the frame and tick threads both write
            ch = self._live.get(topic)
            if ch is None:
                fg = self._fg
                ch = self._live[topic] = fg.Channel(
                    topic, schema=fg.Schema(name=schema, encoding="jsonschema", data=data),
                    message_encoding="json", context=self._ctx)
            return ch

    def _add_bytes(self, ch, ns: int, data: bytes) -> None:
        ch.log(data, log_time=ns)

    def _idle(self, topic: str) -> bool:
        """True when ``topic`` is advertised and no client subscribes to it."""
        ch = self._live.get(topic)
        return ch is not None and not ch.has_sinks()

    def subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic`` (foxglove-sdk's server thread): ``/roles`` again."""
        if topic == ROLES_TOPIC and self._roles is not None and not self.closed:
            self._add(self._live[ROLES_TOPIC], time.time(), self.roles_payload(time.time(), *self._roles))

    # ---- content: skipped for a channel that no client subscribes to -----------------------------
    def write_message(self, topic, schema, t, payload, schema_json=None) -> None:
        if not self._idle(topic):
            super().write_message(topic, schema, t, payload, schema_json)

    def write_frame(self, frame) -> None:
        if not self._idle(FRAMES_TOPIC):
            super().write_frame(frame)

    def write_frames(self, batch) -> None:
        if not self._idle(FRAME_BATCHES_TOPIC):
            super().write_frames(batch)

    def write_decoded(self, cols) -> None:
        if not self._idle("/signals/" + cols.message.name):
            super().write_decoded(cols)

    def write_decoded_frame(self, df, signals: bool = True) -> None:
        signals = signals and not self._idle("/signals/" + df.message.name)
        if signals or (self._fixes is not None and not self._idle(GPS_TOPIC)):
            super().write_decoded_frame(df, signals)

    def write_location_fix(self, t, latitude, longitude, altitude=None) -> None:
        if not self._idle(GPS_TOPIC):
            super().write_location_fix(t, latitude, longitude, altitude)

    def write_roles(self, t: float, roles: dict, wheel_radius_m: Optional[float] = None) -> None:
        self._roles = (roles, wheel_radius_m)
        super().write_roles(t, roles, wheel_radius_m)

    def write_estimates(self, t: float, estimator: str, estimates) -> None:
        if not self._idle("/estimates/" + estimator):
            super().write_estimates(t, estimator, estimates)

    def write_estimate_blocks(self, t, blocks) -> None:
        super().write_estimate_blocks(t, [b for b in blocks
                                          if not self._idle("/estimates/" + b.source)])

    def log(self, t: float, level: str, message: str, name: str = "canest", file: str = "", line: int = 0) -> None:
        if not self._idle(LOG_TOPIC):
            super().log(t, level, message, name, file, line)

    def close(self) -> None:
        """Stop the server (its clients are disconnected)."""
        if self.closed:
            return
        self.closed = True
        self.server.stop()


def _listener(fg, sink: FoxgloveSink):
    class Listener(fg.ServerListener):
        def on_subscribe(self, client, channel) -> None:
            try:
                sink.subscribed(channel.topic)
            except Exception:
                log.exception("Foxglove live view: answering a subscription failed")
    return Listener()


def open_live_view(address: str, loaded, what: str = "--foxglove") -> FoxgloveSink:
    """The live view of ``loaded``'s channels on ``address`` (``[HOST:]PORT``), serving."""
    try:
        host, port = parse_address(address)
    except ValueError as e:
        raise InputError(f"{what}: {e}") from None
    return FoxgloveSink(host, port, what=what, roles=loaded.roles,
                        wheel_radius_m=loaded.vehicle.wheel_radius_m)
