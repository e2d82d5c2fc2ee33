"""``canest monitor``: a live terminal table of every role's value, unit, rate and staleness."""
from __future__ import annotations

import math
import sys
import time
from collections import deque

from .. import units as U
from ..errors import InputError
from ..io.live import open_live
from ..pipeline import LivePipeline
from ._common import add_config_args, load, split_list


def register(sub) -> None:
    p = sub.add_parser("monitor", help="live table of decoded signals from a CAN bus",
                       description="Open one or more CAN buses (any python-can interface), decode "
                       "with the config's DBCs and show each role's SI value, unit, rate and age; "
                       "stale or invalid signals are marked.")
    p.add_argument("--interface", "-i", required=True, help="python-can interface: socketcan, virtual, udp_multicast, …")
    p.add_argument("--channel", "-C", required=True, action="append",
                   help="bus channel, e.g. vcan0 (repeatable, or comma separated)")
    add_config_args(p)
    p.add_argument("--signals", action="store_true", help="also show every decoded MESSAGE.SIGNAL")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--refresh", type=float, default=4.0, help="screen refreshes per second (default 4)")
    p.set_defaults(func=run)


class RateMeter:
    def __init__(self, window_s: float = 2.0):
        self.window = window_s
        self.times: dict[str, deque] = {}

    def hit(self, name: str, t: float) -> None:
        d = self.times.setdefault(name, deque())
        d.append(t)

    def rate(self, name: str, now: float) -> float:
        d = self.times.get(name)
        if not d:
            return 0.0
        while d and d[0] < now - self.window:
            d.popleft()
        return len(d) / self.window


def build_table(pipe: LivePipeline, meter: RateMeter, now: float, show_signals: bool, stats: dict):
    from rich.table import Table

    t = Table(title=f"canest monitor — {stats['frames']} frames, {stats['fps']:.0f} frames/s, "
                    f"{pipe.decoder.stats.invalid} invalid, {pipe.decoder.stats.unknown} unknown ID",
              expand=False)
    for col in ("role", "value", "unit", "rate Hz", "age s", "state"):
        t.add_column(col, justify="right" if col in ("value", "rate Hz", "age s") else "left")
    for role in pipe.loaded.roles:
        s = pipe.bus.latest(role, now)
        unit = U.ROLES[role].si_unit if role in U.ROLES else "1"
        state = "ok" if s.valid else ("no data" if not math.isfinite(s.age) else "STALE/INVALID")
        style = None if s.valid else "red"
        t.add_row(role, "" if s.value != s.value else f"{s.value:.5g}", unit, f"{meter.rate(role, now):.1f}",
                  "" if not math.isfinite(s.age) else f"{s.age:.2f}", state, style=style)
    if show_signals:
        for name in pipe.bus.signal_names():
            s = pipe.bus.latest(name, now)
            t.add_row(name, f"{s.value:.6g}", "", f"{meter.rate(name, now):.1f}",
                      "" if not math.isfinite(s.age) else f"{s.age:.2f}", "ok" if s.valid else "invalid")
    for name, e in sorted(pipe.chain.latest.items()):
        t.add_row(f"[estimate] {name}", f"{e.value:.5g}", "", "", f"{now - e.t_updated:.2f}" if math.isfinite(e.t_updated) else "",
                  "ok" if e.valid else "invalid", style=None if e.valid else "yellow")
    return t


def run(args) -> int:
    from rich.console import Console
    from rich.live import Live

    loaded = load(args)
    channels = split_list(args.channel)
    if not channels:
        raise InputError("--channel: give at least one channel")
    src = open_live(args.interface, channels)
    pipe = LivePipeline(loaded)
    meter = RateMeter()
    pipe.bus.on_samples(lambda t, samples: [meter.hit(r, t) for r, _v, _ok in samples])
    con = Console(file=sys.stdout)
    t_start = time.time()
    stats = {"frames": 0, "fps": 0.0}
    last_draw = 0.0
    fps_n, fps_t = 0, time.monotonic()
    now = time.time()
    try:
        with Live(build_table(pipe, meter, now, False, stats), console=con, auto_refresh=False,
                  transient=False) as live:
            for fr in src.frames(timeout=0.05):
                wall = time.time()
                if fr is not None:
                    pipe.process(fr)
                    stats["frames"] += 1
                    fps_n += 1
                    now = fr.timestamp
                else:
                    now = wall
                    pipe._run_ticks(now, inclusive=True)
                m = time.monotonic()
                if m - fps_t >= 1.0:
                    stats["fps"] = fps_n / (m - fps_t)
                    fps_n, fps_t = 0, m
                if wall - last_draw >= 1.0 / max(args.refresh, 0.1):
                    live.update(build_table(pipe, meter, now, args.signals, stats), refresh=True)
                    last_draw = wall
                if args.duration is not None and wall - t_start >= args.duration:
                    break
            live.update(build_table(pipe, meter, now, args.signals, stats), refresh=True)
    except KeyboardInterrupt:
        pass
    finally:
        src.stop()
    return 0
