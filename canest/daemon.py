"""The ``canest run`` loop: live buses → per-frame pipeline → MCAP log, until SIGTERM/SIGINT.

This is the foundation's daemon: it opens the buses, decodes and estimates per frame, writes a
time-stamped MCAP file in the output directory (flushed at least every 0.5 s, so a ``kill -9``
loses about a second at most), logs a status line periodically and on SIGTERM/SIGINT flushes and
exits 0. Rotation, reconnects, persistence and CAN output are the gateway's (see docs).
"""
from __future__ import annotations

import logging
import signal
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

from .config import LoadedConfig
from .io.live import open_live
from .io.mcap import McapSink
from .pipeline import LivePipeline

log = logging.getLogger("canest.daemon")


def mcap_name(now: Optional[float] = None) -> str:
    t = datetime.fromtimestamp(now if now is not None else time.time(), tz=timezone.utc)
    return f"canest-{t.strftime('%Y%m%dT%H%M%S')}-{t.microsecond // 1000:03d}Z.mcap"


class Daemon:
    def __init__(self, loaded: LoadedConfig, interface: str, channels: list[str], out_dir,
                 status_interval_s: float = 10.0, tick_hz: float = 100.0):
        self.loaded = loaded
        self.interface = interface
        self.channels = channels
        self.out_dir = Path(out_dir)
        self.status_interval_s = status_interval_s
        self.tick_hz = tick_hz
        self.stop_event = threading.Event()
        self.frames = 0
        self.path: Optional[Path] = None

    def request_stop(self, *_):
        self.stop_event.set()

    def run(self, duration: Optional[float] = None) -> int:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        src = open_live(self.interface, self.channels)
        self.path = self.out_dir / mcap_name()
        sink = McapSink(self.path)
        pipe = LivePipeline(self.loaded, sink=sink, tick_hz=self.tick_hz)
        sink.log(time.time(), "info", f"canest run: interface={self.interface} channels={','.join(self.channels)}",
                 name="daemon")
        t0 = time.monotonic()
        last_status = t0
        n_last = 0
        try:
            for fr in src.frames(timeout=0.05):
                if fr is not None:
                    pipe.process(fr)
                    self.frames += 1
                else:
                    sink.maybe_flush()
                m = time.monotonic()
                if m - last_status >= self.status_interval_s:
                    fps = (self.frames - n_last) / (m - last_status)
                    st = pipe.decoder.stats
                    msg = (f"status: {fps:.0f} frames/s, {self.frames} frames, {st.invalid} invalid, "
                           f"{st.unknown} unknown ID")
                    log.info(msg)
                    sink.log(time.time(), "info", msg, name="daemon")
                    last_status, n_last = m, self.frames
                if self.stop_event.is_set() or (duration is not None and m - t0 >= duration):
                    break
        finally:
            src.stop()
            sink.log(time.time(), "info", f"canest run: stopping after {self.frames} frames", name="daemon")
            sink.close()
        return 0


def run_daemon(loaded: LoadedConfig, interface: str, channels: list[str], out_dir, duration=None) -> int:
    d = Daemon(loaded, interface, channels, out_dir)
    old = {s: signal.signal(s, d.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return d.run(duration=duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
