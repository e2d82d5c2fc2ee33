"""The gateway: latest estimates in, output frames out at each message's ``GenMsgCycleTime``.

:meth:`Gateway.on_estimates` is a :class:`~canest.pipeline.LivePipeline` callback: it stores the
estimates with the wall time they arrived and sends every message that is due (up to
``early_fraction`` of a cycle early, so a message goes out right after the tick that refreshed
it). A timer thread (:meth:`Gateway.start`) sends what falls due when no tick comes, so a dead
input bus shows up on the output as invalid estimates at the normal rate, never as silence or a
frozen value. Due times advance by whole cycles (the mean rate is exactly the cycle time); after a
stall they resynchronise instead of bursting.

With :meth:`Gateway.follow_inputs` (the daemon) an estimate is valid on the bus only while the
input signals it uses are fresh (:mod:`.freshness`): each tick's sampled inputs
(:meth:`Gateway.on_tick`) say until when, on the gateway's clock, so the valid bits fall at the
inputs' timeout whether or not ticks still come.

Every frame passes :class:`~canest.gateway.safety.SafeTx`.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Optional

from ..config import ConfigError
from ..estimators.base import Estimate
from . import rules
from .encoder import E2ECounter, Encoder
from .freshness import InputFreshness, chain_uses
from .outputs import ACTUATION_MESSAGE, STATUS_MESSAGE, OutputMessage, build_outputs, default_output_dbc
from .safety import SafeTx, TxRule, TxSafety

log = logging.getLogger(__name__)


class GatewayError(ConfigError):
    """The ``[gateway]`` table does not fit the output DBC (names the key and what was expected)."""


def _load_outputs(loaded, src: str) -> tuple[dict[str, OutputMessage], Path]:
    import cantools

    g = loaded.model.gateway
    if g.dbc:
        p = Path(g.dbc)
        if not p.is_absolute() and loaded.path is not None:
            p = Path(loaded.path).parent / p
    else:
        p = default_output_dbc(loaded.path)
    try:
        db = cantools.database.load_file(str(p))
    except Exception as e:
        raise GatewayError(f"{src}: gateway.dbc: cannot load {p}: {e}") from e
    try:
        return build_outputs(db), p
    except ValueError as e:
        raise GatewayError(f"{src}: gateway.dbc: {p}: {e}") from None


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
        self.inputs: Optional[InputFreshness] = None
        self.warnings: list[str] = []          # the config's clamped rates, said at start

    # ---- construction from the config ----------------------------------------------------------
    @classmethod
    def from_config(cls, loaded, bus=None, clock: Callable[[], float] = time.monotonic,
                    channel: Optional[str] = None) -> "Gateway":
        """The gateway of ``loaded``'s ``[gateway]`` table, transmitting on ``channel`` (``None``:
        checked against the input DBCs bound to every channel). Raises :class:`GatewayError` (one
        line naming the key) for an unknown message, an actuation request without
        ``gateway.actuation``, or (when it transmits) an output ID that the input DBCs use on that
        bus; clamps a cycle
        time below the rate cap (:mod:`.rules`, warnings in :attr:`warnings`)."""
        g = loaded.model.gateway
        src = str(loaded.path) if loaded.path else "<config>"
        outputs, p = _load_outputs(loaded, src)
        names = g.messages if g.messages is not None else [n for n in outputs if n != ACTUATION_MESSAGE]
        unknown = [n for n in names if n not in outputs]
        if unknown:
            raise GatewayError(f"{src}: gateway.messages: {', '.join(unknown)} not in {p} "
                               f"(messages: {', '.join(outputs)})")
        if ACTUATION_MESSAGE in names and not g.actuation:
            raise GatewayError(f"{src}: gateway.messages: {ACTUATION_MESSAGE} needs gateway.actuation = true")
        try:
            if g.enabled and not g.listen_only:  # (a listen-only canest may decode canest.dbc)
                rules.check_not_input(outputs, names, rules.input_ids(loaded, channel), src,
                                      "gateway.messages" if g.messages is not None else "gateway.dbc",
                                      channel)
            periods, warnings = rules.capped_periods(outputs, names, g.min_period_s,
                                                     g.message_min_period_s, src)
        except ConfigError as e:
            raise GatewayError(str(e)) from None
        for n, period in periods.items():
            if period != outputs[n].cycle_s:
                outputs[n] = dataclasses.replace(outputs[n], cycle_s=period)
        rules_tx = {outputs[n].frame_id: TxRule(outputs[n].frame_id, outputs[n].is_extended, outputs[n].length,
                                                g.min_interval_fraction * outputs[n].cycle_s,
                                                outputs[n].cycle_s, g.max_burst) for n in names}
        safety = TxSafety(rules_tx, enabled=g.enabled, listen_only=g.listen_only, clock=clock)
        gw = cls(outputs, SafeTx(bus, safety), names, stale_cycles=g.stale_cycles, clock=clock)
        gw.warnings = warnings
        for w in warnings:
            log.warning("%s", w)
        return gw

    @property
    def own_ids(self) -> dict[int, bool]:
        """Frame ID → extended of every message this gateway may send (its TX whitelist)."""
        return {om.frame_id: om.is_extended for om in self.messages}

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

    def follow_inputs(self, estimators, mapped_roles, timeouts) -> None:
        """From now on an estimate is valid only while the inputs its estimator uses are fresh
        (:mod:`.freshness`); the ticks' inputs come through :meth:`on_tick`."""
        with self._lock:
            self.inputs = InputFreshness(chain_uses(estimators, mapped_roles), timeouts)

    def on_tick(self, t: float, u, outs) -> None:
        """LivePipeline ``on_tick`` callback ``(t, TickInputs, outs)``: the inputs' freshness,
        then the estimates (:meth:`on_estimates`)."""
        with self._lock:
            if self.inputs is not None:
                self.inputs.update(u, self.clock())
            self.on_estimates(t, outs)

    def set_status(self, **values: float) -> None:
        with self._lock:
            self._status.update(values)

    # ---- scheduling ----------------------------------------------------------------------------
    def fresh(self, om: OutputMessage, now: float) -> dict[str, bool]:
        """Per estimate of ``om``: refreshed within ``stale_cycles`` cycle times and, when the
        gateway follows the inputs, every input its estimator uses fresh now."""
        limit = self.stale_cycles * om.cycle_s
        out = {n: now - self._received.get(n, -math.inf) <= limit for n in om.estimates}
        inputs = self.inputs
        if inputs is not None:
            for n, ok in out.items():
                if ok:
                    e = self._est.get(n)
                    out[n] = e is not None and inputs.fresh(e.source, now)
        return out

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
