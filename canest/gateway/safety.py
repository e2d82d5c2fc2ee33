"""The TX safety layer every outgoing frame must pass (as panda's safety modes do it).

- a whitelist: only IDs that are defined in the output DBC *and* enabled in the config;
- per-ID rate limits: consecutive frames of one ID at least ``min_interval_s`` apart, at most
  ``max_burst`` frames in any window of ``window_s`` (the message's cycle time, raised to the
  rate cap), and on average one per ``window_s`` (a token bucket of ``max_burst`` frames that
  refills one frame per ``window_s``: in any window ``W`` at most ``max_burst + W / window_s``);
- listen-only by default and a global enable: with either, nothing is sent at all;
- only classic frames of the DBC length (no remote, error or FD frames).

:class:`SafeTx` is the only path from canest to a bus: it holds the python-can bus privately and
asks :class:`TxSafety` about every frame. Blocked frames are counted per reason.
"""
from __future__ import annotations

import collections
import errno
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Optional

import can


@dataclass(frozen=True)
class TxRule:
    frame_id: int
    is_extended: bool
    length: int
    min_interval_s: float
    window_s: float
    max_burst: int


class TxSafety:
    """Decides whether a frame may be sent now; records what it let through."""

    REASONS = ("disabled", "listen_only", "not_whitelisted", "bad_frame", "rate_limit")

    def __init__(self, rules: Mapping[int, TxRule], enabled: bool = False, listen_only: bool = True,
                 clock: Callable[[], float] = time.monotonic):
        self.rules = dict(rules)
        self.enabled = bool(enabled)
        self.listen_only = bool(listen_only)
        self.clock = clock
        self._sent: dict[int, collections.deque] = {i: collections.deque() for i in self.rules}
        self._bucket: dict[int, list] = {i: [float(r.max_burst), None] for i, r in self.rules.items()}
        self.blocked = {r: 0 for r in self.REASONS}
        self.allowed = 0
        self._lock = threading.Lock()

    @property
    def transmitting(self) -> bool:
        return self.enabled and not self.listen_only

    def check(self, frame_id: int, is_extended: bool, data: bytes, is_remote: bool = False,
              is_error: bool = False, is_fd: bool = False, now: Optional[float] = None) -> Optional[str]:
        """None when the frame may go out now (and it is then recorded as sent), else the reason."""
        with self._lock:
            if not self.enabled:
                return self._block("disabled")
            if self.listen_only:
                return self._block("listen_only")
            rule = self.rules.get(frame_id)
            if rule is None or rule.is_extended != bool(is_extended):
                return self._block("not_whitelisted")
            if is_remote or is_error or is_fd or len(data) != rule.length:
                return self._block("bad_frame")
            t = self.clock() if now is None else now
            q = self._sent[frame_id]
            if q and t - q[-1] < rule.min_interval_s:
                return self._block("rate_limit")
            while q and t - q[0] >= rule.window_s:
                q.popleft()
            if len(q) >= rule.max_burst:
                return self._block("rate_limit")
            b = self._bucket[frame_id]
            tokens = b[0] if b[1] is None else min(float(rule.max_burst), b[0] + (t - b[1]) / rule.window_s)
            if tokens < 1.0 - 1e-9:
                return self._block("rate_limit")
            b[0], b[1] = tokens - 1.0, t
            q.append(t)
            self.allowed += 1
            return None

    def _block(self, reason: str) -> str:
        self.blocked[reason] += 1
        return reason


class SafeTx:
    """Sends frames on one bus only through :class:`TxSafety`."""

    def __init__(self, bus: Optional[can.BusABC], safety: TxSafety):
        self._bus = bus
        self.safety = safety
        self.errors = 0
        self.last_error: Optional[str] = None
        self.error_kinds: collections.Counter = collections.Counter()  # "bus down", exception names

    def _error(self, kind: str, message: str) -> bool:
        self.errors += 1
        self.error_kinds[kind] += 1
        self.last_error = message
        return False

    def set_bus(self, bus: Optional[can.BusABC]) -> None:
        """Swap the bus (after a reconnect); ``None`` while it is down."""
        self._bus = bus

    def send(self, frame_id: int, data: bytes, is_extended: bool = False) -> bool:
        if self.safety.check(frame_id, is_extended, data) is not None:
            return False
        bus = self._bus
        if bus is None:
            return self._error("bus down", "bus down")
        try:
            bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=is_extended,
                                 is_fd=False), timeout=0.005)
        except (can.CanError, OSError, ValueError) as e:
            cause = e.__cause__  # python-can wraps the OSError (ENOBUFS: the TX queue full, …)
            kind = type(e).__name__
            if isinstance(cause, OSError) and cause.errno:
                kind += f" {errno.errorcode.get(cause.errno, cause.errno)}"
            elif isinstance(e, OSError) and e.errno:
                kind += f" {errno.errorcode.get(e.errno, e.errno)}"
            detail = f" ({cause})" if cause is not None else ""
            return self._error(kind, f"0x{frame_id:X}: {type(e).__name__}: {e}{detail}")
        return True
