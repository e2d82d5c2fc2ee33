"""The gateway: latest estimates in, output frames out at each message's ``GenMsgCycleTime``.

:meth:`Gateway.on_estimates` is a :class:`~canest.pipeline.LivePipeline` callback: it stores the
estimates with the wall time they arrived and sends every message that is due (up to
``early_fraction`` of a cycle early, so a message goes out right after the tick that refreshed
it). A timer thread (:meth:`Gateway.start`) sends what falls due when no tick comes, so a dead
input bus shows up on the output as invalid estimates at the normal rate, never as silence or a
frozen value. Due times advance by whole cycles (the mean rate is exactly the cycle time); after a
stall they resynchronise instead of bursting.

Every frame passes :class:`~canest.gateway.safety.SafeTx`.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Optional

from ..config import ConfigError
from ..estimators.base import Estimate
from .encoder import E2ECounter, Encoder
from .outputs import ACTUATION_MESSAGE, STATUS_MESSAGE, OutputMessage, build_outputs, default_output_dbc
from .safety import SafeTx, TxRule, TxSafety

log = logging.getLogger(__name__)


class GatewayError(ConfigError):
    """The ``[gateway]`` table does not fit the output DBC (names the key and what was expected)."""


class Gateway:
    def __init__(self, outputs: Mapping[str, OutputMessage], tx: SafeTx,
                 enabled_messages: Iterable[str], stale_cycles: float = 5.0,
                 early_fraction: float = 0.3, clock: Callable[[], float] = time.monotonic):
        self.outputs = dict(outputs)
        self.tx = tx
        self.clock = clock
        self.encoder = Encoder()
        self.counters = E2ECounter()
        self.messages = [self.outputs[n] for n in enabled_messages]
        self.stale_cycles = stale_cycles
        self.early_fraction = early_fraction
        self._est: dict[str, Estimate] = {}
        self._received: dict[str, float] = {}
        self._status: dict[str, float] = {}
        self._due: dict[int, float] = {}
        self._last_sent: dict[int, float] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.sent = {om.name: 0 for om in self.messages}
        self.sent_invalid = {om.name: 0 for om in self.messages}
        self.last_estimate_wall: Optional[float] = None
        self.on_sent: list[Callable[[OutputMessage, bytes, float], None]] = []

    # ---- construction from the config ----------------------------------------------------------
    @classmethod
    def from_config(cls, loaded, bus=None, clock: Callable[[], float] = time.monotonic) -> "Gateway":
        import cantools

        g = loaded.model.gateway
        if g.dbc:
            p = Path(g.dbc)
            if not p.is_absolute() and loaded.path is not None:
                p = Path(loaded.path).parent / p
        else:
            p = default_output_dbc(loaded.path)
        src = str(loaded.path) if loaded.path else "<config>"
        try:
            db = cantools.database.load_file(str(p))
        except Exception as e:
            raise GatewayError(f"{src}: gateway.dbc: cannot load {p}: {e}") from e
        outputs = build_outputs(db)
        names = g.messages if g.messages is not None else [n for n in outputs if n != ACTUATION_MESSAGE]
        unknown = [n for n in names if n not in outputs]
        if unknown:
            raise GatewayError(f"{src}: gateway.messages: {', '.join(unknown)} not in {p} "
                               f"(messages: {', '.join(outputs)})")
        if ACTUATION_MESSAGE in names and not g.actuation:
            raise GatewayError(f"{src}: gateway.messages: {ACTUATION_MESSAGE} needs gateway.actuation = true")
        rules = {outputs[n].frame_id: TxRule(outputs[n].frame_id, outputs[n].is_extended, outputs[n].length,
                                             g.min_interval_fraction * outputs[n].cycle_s,
                                             outputs[n].cycle_s, g.max_burst) for n in names}
        safety = TxSafety(rules, enabled=g.enabled, listen_only=g.listen_only, clock=clock)
        return cls(outputs, SafeTx(bus, safety), names, stale_cycles=g.stale_cycles, clock=clock)

    # ---- inputs --------------------------------------------------------------------------------
    def on_estimates(self, t: float, outs) -> None:
        """LivePipeline callback ``(t, [(estimator, [Estimate, ...]), ...])``."""
        now = self.clock()
        with self._lock:
            for _name, ests in outs:
                for e in ests:
                    self._est[e.name] = e
                    self._received[e.name] = now
            self.last_estimate_wall = now
            self.service(now)

    def publish(self, estimates: Iterable[Estimate], now: Optional[float] = None) -> None:
        """Set estimates directly (a test publisher), then send what is due."""
        now = self.clock() if now is None else now
        with self._lock:
            for e in estimates:
                self._est[e.name] = e
                self._received[e.name] = now
            self.service(now)

    def set_status(self, **values: float) -> None:
        with self._lock:
            self._status.update(values)

    # ---- scheduling ----------------------------------------------------------------------------
    def fresh(self, om: OutputMessage, now: float) -> dict[str, bool]:
        limit = self.stale_cycles * om.cycle_s
        return {n: now - self._received.get(n, -math.inf) <= limit for n in om.estimates}

    def frame_for(self, om: OutputMessage, now: float) -> tuple[bytes, bool]:
        """The payload ``om`` would carry now (with the next counter) and whether it is valid."""
        if om.name == STATUS_MESSAGE:
            sig, ok = self.encoder.status_values(om, self._status), True
        elif om.name == ACTUATION_MESSAGE:
            sig = self.encoder.actuation_values(om, self._est, self.fresh(om, now))
            ok = bool(sig.get("REQ_ACTIVE", 0))
        else:
            sig, ok = self.encoder.encode_values(om, self._est, self.fresh(om, now))
        return self.encoder.pack(om, sig, self.counters.peek(om.frame_id)), ok

    def service(self, now: Optional[float] = None) -> int:
        """Send every message that is due; returns the number sent."""
        if not self.tx.safety.transmitting:
            return 0  # listen-only or disabled: TxSafety would refuse every frame anyway
        now = self.clock() if now is None else now
        n = 0
        with self._lock:
            for om in self.messages:
                due = self._due.get(om.frame_id)
                if due is None:
                    due = now
                if now < due - self.early_fraction * om.cycle_s or \
                        now - self._last_sent.get(om.frame_id, -math.inf) < (1.0 - self.early_fraction) * om.cycle_s:
                    continue
                data, ok = self.frame_for(om, now)
                if self.tx.send(om.frame_id, data, om.is_extended):
                    self.counters.advance(om.frame_id)
                    self._last_sent[om.frame_id] = now
                    self.sent[om.name] += 1
                    self.sent_invalid[om.name] += not ok
                    for cb in self.on_sent:
                        cb(om, data, now)
                    n += 1
                due += om.cycle_s
                if due < now - om.cycle_s:  # stalled for more than a cycle: resync, no burst
                    due = now + om.cycle_s
                self._due[om.frame_id] = due
        return n

    def next_due(self) -> float:
        with self._lock:
            if not self.messages:
                return math.inf
            return min(self._due.get(om.frame_id, self.clock()) for om in self.messages)

    # ---- timer thread --------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None or not self.messages or not self.tx.safety.transmitting:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="canest-gateway-tx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            delay = self.next_due() - self.clock()
            if delay > 0:
                self._stop.wait(min(delay, 0.1))
                continue
            try:
                self.service()
            except Exception:  # never let the TX thread die silently
                log.exception("gateway service failed")
                self._stop.wait(0.1)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
