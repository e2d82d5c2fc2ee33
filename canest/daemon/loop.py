"""The ``canest run`` daemon: live buses → per-frame pipeline → MCAP log and CAN output, unattended.

- Several buses at once, from the live frame source :class:`~canest.io.live.LiveInput` (the one
  ``canest monitor`` reads too): the frame path polls and reads SocketCAN sockets and buses with
  a ``fileno()`` itself, other interfaces have a reader thread. A
  :class:`~canest.io.buslink.BusLink` thread per bus opens it; a link that fails (bus-off,
  interface down, interface missing at start) keeps retrying with exponential backoff; the main
  loop logs a gap event into the MCAP, marks every signal last seen on that bus stale, and logs
  the recovery when the interface returns.
- The frame path (main thread) only decodes each frame (per-frame path), publishes it on the
  signal bus and samples the inputs of the ticks it makes due; the estimator chain and the CAN
  output run on a :class:`~canest.pipeline.TickWorker` thread, and the MCAP log is written by a
  forked writer process (:class:`~canest.daemon.writer.ProcessSink`) fed each frame with what the
  frame path decoded of it (it decodes nothing again).
- The MCAP log rotates by size and by time (:class:`~canest.daemon.writer.LogRotator`); file names are UTC timestamps,
  so they sort by time; while free disk space is below the floor (or the logs exceed their total
  budget) the oldest files are deleted first. Records reach the writer within 200 ms and the file
  is flushed at least every 0.5 s; after a ``kill -9`` the writer finishes the file.
- Learned parameters are restored at start (a corrupt file is moved aside; an unwritable path
  makes the status DEGRADED with the reason in ``degraded_reasons``), saved atomically every
  ``persist_interval_s`` and early on a significant change (not sooner than
  ``persist_min_interval_s`` after the last save, see :class:`~canest.estimators.persistence.SavePolicy`),
  and on exit.
- SIGTERM/SIGINT: stop reading, flush and close the MCAP, persist, exit 0 (well within 2 s).
- A status line every ``status_interval_s`` (Python log + MCAP ``/log``), a JSON status file that
  ``canest status`` reads, and the ``CANEST_STATUS`` frame on CAN through the gateway.
"""
from __future__ import annotations

import gc
import logging
import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import can

from ..config import LoadedConfig
from ..errors import InterfaceUnavailable
from ..estimators.chain import compile_kernels
from ..frame import Frame
from ..io.interfaces import check_interface, open_bus
from ..io.live import LiveInput
from ..pipeline import LivePipeline, TickWorker
from . import rt, status
from .writer import LogRotator, ProcessSink

log = logging.getLogger("canest.daemon")

# Frames of several buses reach the inbox from one thread each, so their receive timestamps can be
# out of order by a scheduling quantum; below this the later frame takes the earlier's time.
REORDER_S = 0.05
SHUTDOWN_S = 1.7               # SIGTERM → the MCAP finished and exit, within 2 s of the signal


class Daemon:
    """``canest run`` on the calling thread: the frame path reads the buses (:mod:`canest.io.live`) and
    runs the per-frame pipeline; :meth:`run` starts everything, loops until a stop is requested
    (:meth:`request_stop`) or its duration is over, and shuts down within the SIGTERM budget."""

    def __init__(self, loaded: LoadedConfig, interface: str, channels: list[str], out_dir,
                 status_interval_s: Optional[float] = None, tick_hz: Optional[float] = None,
                 open_fn: Callable[..., can.BusABC] = open_bus, state_path=None,
                 estimators=None, rt_priority: Optional[int] = None, foxglove: Optional[str] = None):
        """``foxglove``: ``[HOST:]PORT`` of the live Foxglove view (default: ``[daemon] foxglove``;
        neither: no view)."""
        self.loaded = loaded
        self.cfg = loaded.model.daemon
        self.rt_priority = rt.resolve_rt_priority(rt_priority, self.cfg)
        self.frame_thread_policy = "SCHED_OTHER"
        self.interface = interface
        self.channels = list(dict.fromkeys(channels))
        self.out_dir = Path(out_dir)
        self.status_interval_s = status_interval_s or self.cfg.status_interval_s
        self.tick_hz = tick_hz or self.cfg.tick_hz
        self.open_fn = open_fn
        self.state_path = state_path
        self._estimators = estimators
        self.stop_event = threading.Event()
        self.input = LiveInput(interface, self.channels, self.cfg.reconnect_initial_s,
                               self.cfg.reconnect_max_s, open_fn=open_fn, on_bus=self._on_bus)
        self.hub = self.input.hub
        self.inbox = self.hub.inbox
        self.links = self.input.links
        self.frames = 0
        self.messages_on: dict[str, set[str]] = {ch: set() for ch in self.channels}
        self.down_since: dict[str, float] = {}
        self.gaps = 0
        self.reordered = 0
        self._seen_t: Optional[float] = None   # the newest input frame time, and when it was seen
        self._seen_m = 0.0
        self.status: dict = {}
        self.error: Optional[str] = None     # why the daemon stopped, when it had to
        self.rotator: Optional[LogRotator] = None
        self.out: Optional[ProcessSink] = None
        # the live Foxglove view: its address and the option that gave it, the sink once serving
        self.foxglove = (foxglove, "--foxglove") if foxglove else (self.cfg.foxglove, "daemon.foxglove")
        self.live = None
        self.gateway = None
        self.pipe: Optional[LivePipeline] = None
        self.ticker: Optional[TickWorker] = None
        self.store = None
        self.save_policy = None
        # short reasons why the daemon is DEGRADED although its buses are up, by what they concern
        self.degraded: dict[str, str] = {}
        self.status_path = Path(self.cfg.status_file) if self.cfg.status_file else self.out_dir / "status.json"
        if not self.status_path.is_absolute() and self.cfg.status_file and loaded.path is not None:
            self.status_path = Path(loaded.path).parent / self.status_path

    @property
    def path(self) -> Optional[Path]:
        return self.rotator.path if self.rotator else None

    def request_stop(self, *_):
        self.stop_event.set()

    def event(self, t: float, level: str, message: str, name: str = "daemon") -> None:
        """One event on ``/log``: into the MCAP and, when it is served, the live Foxglove view."""
        self.out.log(t, level, message, name=name)
        if self.live is not None:
            self.live.log(t, level, message, name=name)

    # ---- parts -----------------------------------------------------------------------------
    def _setup_gateway(self) -> None:
        """The gateway of ``[gateway]`` on its TX bus: its config errors (unknown messages, output
        IDs the input DBCs use on that bus) come before anything is started."""
        from ..gateway import Gateway

        g = self.loaded.model.gateway
        self.tx_channel = g.channel or self.channels[0]
        if self.tx_channel not in self.channels:
            from ..config import ConfigError
            raise ConfigError(f"gateway.channel {self.tx_channel!r} is not one of the buses "
                              f"({', '.join(self.channels)})")
        self.gateway = Gateway.from_config(self.loaded, channel=self.tx_channel)

    def _attach_gateway(self) -> None:
        """The gateway takes each tick's inputs and estimates: an estimate is sent valid only
        while the inputs its estimator uses are fresh."""
        pipe, gw = self.pipe, self.gateway
        gw.follow_inputs(pipe.chain.estimators, self.loaded.roles, pipe.bus.timeouts)
        pipe.on_tick.append(gw.on_tick)
        for w in gw.warnings:
            self.event(time.time(), "warning", w, name="gateway")

    def _check_status_file(self) -> None:
        """The status file's directory must be writable: a config error naming the key (or
        ``--out-dir`` for the default place) before anything starts."""
        from ..config import ConfigError

        key = "daemon.status_file" if self.cfg.status_file else "--out-dir"
        d = self.status_path.parent
        if self.status_path.is_dir():
            raise ConfigError(f"{key}: the status file {self.status_path} is a directory")
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=self.status_path.name + ".", suffix=".tmp", dir=d)
            os.close(fd)
            os.unlink(tmp)
        except OSError as e:
            raise ConfigError(f"{key}: cannot write the status file {self.status_path} "
                              f"({e.strerror or e})") from None

    def _setup_persistence(self) -> str:
        """Restore the learned parameters; returns the ``restored=… rejected=…`` part of the
        start line. A state path that cannot be written makes the status DEGRADED."""
        from ..estimators import persistence

        ests = self.pipe.chain.estimators
        if not ests:
            return "restored=-"
        store = self.store = persistence.open_store(self.loaded, self.state_path)
        problem = store.check()
        if problem:
            log.warning("%s; learning is not saved", problem)
            self.degraded["state"] = f"state: {problem}; learning is not saved"
        try:
            done, rejected = persistence.restore_checked(ests, store, self.loaded.vehicle.id)
        except Exception:
            log.exception("restoring learned parameters failed; starting from priors")
            done, rejected = [], []
        if store.moved_to is not None:
            self.event(time.time(), "warning", f"corrupt learned-parameter file {store.path} moved "
                       f"aside to {store.moved_to.name}; starting from priors", name="daemon")
        if rejected:
            log.warning("%s: stored state of %s rejected as implausible; %s from priors",
                        store.path, ", ".join(rejected), "they start" if len(rejected) > 1 else "it starts")
        self.save_policy = persistence.SavePolicy(self.cfg.persist_interval_s, self.cfg.persist_min_interval_s)
        self.save_policy.start(time.monotonic(), self._learned_snapshot())
        return f"restored={','.join(done) or '-'}" + (f" rejected={','.join(rejected)}" if rejected else "")

    def _learned_snapshot(self) -> dict:
        from ..estimators import persistence
        # one C-level copy of the tick thread's dict under the GIL (as the status does)
        return persistence.learned_snapshot(self.pipe.chain.estimators, dict(self.pipe.chain.latest))

    def persist(self) -> bool:
        """Save the learned parameters now (the tick thread must not be running), or, while it
        runs, on the tick thread between two ticks (returns False then: saved later)."""
        if self.store is None:
            return False
        if self.ticker is not None and self.ticker._thread.is_alive():
            self.ticker.call(self._persist_now)
            return False
        return self._persist_now()

    def _persist_now(self) -> bool:
        from ..estimators import persistence
        try:
            persistence.save(self.pipe.chain.estimators, self.store, self.loaded.vehicle.id)
        except Exception as e:
            if "state" not in self.degraded:  # said once, until a save succeeds again
                log.error("saving learned parameters to %s failed: %s", self.store.path, e)
            self.degraded["state"] = (f"state: cannot save learned parameters to {self.store.path}: "
                                      f"{getattr(e, 'strerror', None) or e}")
            return False
        if self.degraded.pop("state", None) is not None:
            log.warning("learned parameters saved to %s again", self.store.path)
        return True

    def degraded_reasons(self) -> list[str]:
        """Why the daemon is DEGRADED although its buses are up (``degraded_reasons`` in the
        status), one line each, ``<what>: <why>``: the log's (disk floor, full disk, writer gone),
        then the daemon's own (the learned-parameter file)."""
        return (self.out.degraded_reasons() if self.out else []) + list(self.degraded.values())

    def _on_bus(self, channel: str):
        def cb(bus):
            if self.gateway is not None and channel == self.tx_channel:
                self.gateway.tx.set_bus(bus)
        return cb

    # ---- events ----------------------------------------------------------------------------
    def _mark_stale(self, channel: str, t: float) -> int:
        """Publish an invalid sample for every role and signal last seen on ``channel``."""
        bus = self.pipe.bus
        names = self.messages_on.get(channel, set())
        n = 0
        for role, b in self.loaded.roles.items():
            if b.message in names and (b.channel is None or b.channel == channel):
                bus.publish(t, role, math.nan, False)
                n += 1
        msgs = getattr(bus, "_msgs", None)  # MESSAGE.SIGNAL samples: one record per message
        if msgs is not None:
            for name in names:
                e = msgs.get(name)
                if e is not None:  # the next valid frame of the message sets it valid again
                    e.last_ok = False
                    e.t_last = t
        else:
            for cm in self.pipe.decoder.all_messages():
                if cm.name in names:
                    for s in cm.signals:
                        bus.publish(t, f"{cm.name}.{s.name}", math.nan, False)
        return n

    def _handle_event(self, ev) -> None:
        kind, channel, reason, wall = ev
        if kind == "fatal":  # the interface cannot work here (a missing package): stop, exit 2
            self.error = reason
            self.event(wall, "error", f"bus {channel}: {reason}", name="daemon")
            raise InterfaceUnavailable(reason)
        if kind == "down":
            if channel in self.down_since:
                return
            self.down_since[channel] = wall
            self.gaps += 1
            t = self.pipe._last_t if self.pipe._last_t is not None else wall
            n = self._mark_stale(channel, t)
            msg = f"gap: bus {channel} down ({reason}); {n} signals marked stale; retrying"
            log.warning(msg)
            self.event(wall, "error", msg, name="daemon")
        elif kind == "up":
            since = self.down_since.pop(channel, None)
            if since is not None:
                msg = f"bus {channel} back after a gap of {wall - since:.1f} s"
                log.warning(msg)
                self.event(wall, "warning", msg, name="daemon")
            else:
                self.event(wall, "info", f"bus {channel} up", name="daemon")

    # ---- the loop --------------------------------------------------------------------------
    def run(self, duration: Optional[float] = None) -> int:
        self._start()
        try:
            self._frame_loop(duration)
        finally:
            self._shutdown()
        return 0

    def _start(self) -> None:
        """Everything the frame path needs, in order: the gateway (its config errors before
        anything runs), the log and its writer process, the pipeline, the tick worker, the
        gateway's inputs, the learned parameters, the bus links; then the frame thread's
        priority."""
        c = self.cfg
        self._t0 = time.monotonic()
        live_at = self._check_live_view()
        self._check_status_file()
        # the reader, TX and main threads share the GIL; the default 5 ms switch interval would put
        # whole milliseconds between a frame's arrival and its processing
        sys.setswitchinterval(c.gil_switch_interval_s)
        self._setup_gateway()
        compile_kernels(self.loaded)    # before the first tick needs them (canest.kernels.jit)
        self.rotator = LogRotator(self.out_dir, c.rotate_size_mb, c.rotate_interval_s, c.min_free_mb,
                                  c.max_total_mb, c.flush_interval_s)
        self.rotator.enforce_disk()
        # the writer process is forked first, before any thread of ours exists; the pipeline hands
        # it each frame with its decode result (the decoder here gives it the messages' schemas)
        from ..decode import Decoder
        sink = self.out = ProcessSink(self.rotator, Decoder.from_config(self.loaded), roles=self.loaded.roles,
                                      signals=c.write_signals,
                                      wheel_radius_m=self.loaded.vehicle.wheel_radius_m)
        self._start_live_view(live_at)   # its threads come after the fork
        pipe = self.pipe = LivePipeline(self.loaded, sink=sink, tick_hz=self.tick_hz, write_signals=False,
                                        estimators=self._estimators, live=self.live)
        # estimator ticks on their own thread: a slow tick does not hold up the frames behind it
        self.ticker = TickWorker(pipe).start()
        self._attach_gateway()
        restored = self._setup_persistence()
        sink.log(time.time(), "info", f"canest run: interface={self.interface} channels={','.join(self.channels)} "
                 f"tx={'on ' + self.tx_channel if self.gateway.tx.safety.transmitting else 'off (listen-only)'} "
                 f"{restored}", name="daemon")
        self.input.start()
        self.gateway.start()
        # everything loaded so far (DBCs, estimators, libraries) lives until exit: keep it out of
        # the cyclic collector, whose full passes over it would stall the loop for tens of ms
        gc.collect()
        gc.freeze()
        # last, so that no thread of ours inherits it (the writer process was forked before)
        self._restore_sched = self._raise_priority()
        self._last_status = time.monotonic()
        self._counts = {}

    def _check_live_view(self) -> Optional[tuple]:
        """The live view's ``(host, port)`` when one is asked for, checked before anything starts:
        foxglove-sdk installed, the address free to listen on (else a one-line error, exit 2)."""
        from ..io import foxglove_live as fl

        address, what = self.foxglove
        if not address:
            return None
        try:
            host, port = fl.parse_address(address)
        except ValueError as e:
            from ..errors import InputError
            raise InputError(f"{what}: {e}") from None
        fl.import_foxglove(what)
        fl.check_address(host, port, what)
        return host, port

    def _start_live_view(self, at: Optional[tuple]) -> None:
        if at is None:
            return
        from ..io.foxglove_live import FoxgloveSink
        try:
            self.live = FoxgloveSink(*at, what=self.foxglove[1], roles=self.loaded.roles,
                                     wheel_radius_m=self.loaded.vehicle.wheel_radius_m)
        except BaseException:   # taken since the check: the log is closed, the error stands
            self.out.close(timeout=1.0)
            self.rotator.close()
            raise
        log.info("Foxglove live view on %s", self.live.url)
        self.out.log(time.time(), "info", f"Foxglove live view on {self.live.url}", name="daemon")

    def _frame_handler(self) -> Callable[[Frame], None]:
        """The function the frame path calls with every frame: keeps the receive times monotonic
        across buses, runs the pipeline's per-frame path, notes which messages each bus carries."""
        process = self.pipe.process
        messages_on = self.messages_on
        last_t = -math.inf

        def handle(fr: Frame) -> None:
            nonlocal last_t
            t = fr.timestamp
            if t < last_t:
                if last_t - t < REORDER_S:  # another bus's thread got in first: keep time monotonic
                    fr = fr._replace(timestamp=last_t)
                    self.reordered += 1
                else:
                    last_t = t  # a real clock step: the pipeline restarts its tick grid
            else:
                last_t = t
            df = process(fr)
            if df is not None:
                seen = messages_on.get(fr.channel)
                if seen is not None and df.message.name not in seen:
                    seen.add(df.message.name)
        return handle

    def _frame_loop(self, duration: Optional[float]) -> None:
        """The frame path, until a stop is requested or ``duration`` is over: a read round of the
        live input (descriptors that are ready, then the inbox: frames of reader threads, link
        events), and the housekeeping every 0.1 s."""
        read = self.input.read
        handle = self._frame_handler()
        on_event = self._handle_event
        last_house = time.monotonic()
        while not self.stop_event.is_set():
            self.frames += read(handle, on_event, 0.05)
            m = time.monotonic()
            if m - last_house >= 0.1:
                last_house = m
                if self._housekeeping(m, duration):
                    break

    def _housekeeping(self, m: float, duration: Optional[float]) -> bool:
        """Rotation and the disk floor, the status, the periodic save of the learned parameters;
        True when the run's ``duration`` is over."""
        t = self.pipe._last_t
        if t != self._seen_t:
            self._seen_t, self._seen_m = t, m
        reason = self.rotator.due()
        if reason:
            self.out.rotate(reason)
            self._enforce_disk()
        if m - self._last_status >= self.status_interval_s:
            self.status = status.build_status(self, m - self._last_status, self._counts)
            status.publish_status(self, self.status)
            self._last_status = m
            self._enforce_disk()
        if self.save_policy is not None:
            snap = self._learned_snapshot()
            if self.save_policy.due(m, snap):
                self.persist()
                self.save_policy.saved(m, snap)
        return duration is not None and m - self._t0 >= duration

    def input_time(self, m: Optional[float] = None) -> Optional[float]:
        """Now on the input frames' clock: the newest input frame's time plus the time since it
        was seen (to the housekeeping's 0.1 s), so signals age when every input stops."""
        if self._seen_t is None:
            return None
        return self._seen_t + max(0.0, (time.monotonic() if m is None else m) - self._seen_m)

    def _enforce_disk(self) -> None:
        for name in self.rotator.enforce_disk():
            self.event(time.time(), "warning", f"deleted old log {name} (disk floor)", name="daemon")

    def _raise_priority(self):
        """The frame path thread at SCHED_FIFO ``rt_priority`` (when > 0), the threads that hold the
        GIL it needs (tick worker, gateway timer, MCAP shipper) one below (see :mod:`.rt`). Returns
        a function that restores the frame thread's old policy (threads created at shutdown must
        not inherit it)."""
        restore = rt.raise_frame_thread(self.rt_priority)
        if restore is None:
            return lambda: None
        self.frame_thread_policy = f"SCHED_FIFO:{self.rt_priority}"
        rt.raise_helpers(self.rt_priority, (self.ticker._thread if self.ticker else None,
                                            getattr(self.gateway, "_thread", None),
                                            getattr(self.out, "_thread", None)), self.out)
        return restore

    # ---- shutdown --------------------------------------------------------------------------
    def _shutdown(self) -> None:
        t0 = time.monotonic()
        restore = getattr(self, "_restore_sched", None)
        if restore is not None:
            restore()
            self._restore_sched = None
        if self.gateway is not None:
            self.gateway.stop()
        self.input.stop(timeout_s=0.3)  # the links no longer wait for the frame path
        unprocessed = self._drain_inbox(t0)
        self.input.close()
        if self.ticker is not None:
            self.ticker.stop(timeout=max(0.05, 0.7 - (time.monotonic() - t0)))
            if self.ticker._thread.is_alive():  # a tick still running: let it end, then save here
                self.ticker._thread.join(0.3)
        saved = self._persist_now() if self.store is not None else False
        # the final counts (the readers stopped, the inbox drained), not the last snapshot
        final = None
        if getattr(self, "_counts", None) is not None:
            final = status.build_status(self, max(time.monotonic() - self._last_status, 1e-3), self._counts)
            if self.error:
                final["error"] = self.error
        unwritten = 0
        if self.out is not None:
            self.out.log(time.time(), "info", f"canest run: stopping after {self.frames} frames"
                         f"{f' ({unprocessed} received frames not processed)' if unprocessed else ''}"
                         f"{'; learned parameters saved' if saved else ''}", name="daemon")
            # the file is finished before we return, inside the 2 s SIGTERM budget
            unwritten = self.out.close(timeout=max(0.3, SHUTDOWN_S - (time.monotonic() - t0)))
            self.rotator.close()
        if self.live is not None:
            self.live.close()
        if unprocessed or unwritten:
            log.warning("at exit: %d received frames not processed, %d frames/estimates not written "
                        "to the MCAP", unprocessed, unwritten)
        if final is not None:
            status.write_stopped(self.status_path, final, self.out.dropped if self.out else 0,
                                 unprocessed, unwritten)

    def _drain_inbox(self, t0: float) -> int:
        """Frames already received are still processed and logged (until 0.5 s after ``t0``; the
        rest are counted): returns the number not processed."""
        unprocessed = 0
        for fr in self.input.leftover():
            if time.monotonic() - t0 < 0.5:
                self.pipe.process(fr)
                self.frames += 1
            else:
                unprocessed += 1
        return unprocessed


def run_daemon(loaded: LoadedConfig, interface: str, channels: list[str], out_dir, duration=None,
               state_path=None, rt_priority: Optional[int] = None, foxglove: Optional[str] = None) -> int:
    check_interface(interface)  # a missing package fails here, before anything is started
    d = Daemon(loaded, interface, channels, out_dir, state_path=state_path, rt_priority=rt_priority,
               foxglove=foxglove)
    old = {s: signal.signal(s, d.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return d.run(duration=duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
