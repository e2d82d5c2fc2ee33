"""``canest inspect``: what an MCAP file holds — channels, counts, time range, per-signal min/max/rate."""
from __future__ import annotations

import json
import math
import sys
from collections import defaultdict

from ..errors import InputError
from ._common import check_input


def register(sub) -> None:
    p = sub.add_parser("inspect", help="show channels, counts, time range and signal ranges of an MCAP file",
                       description="Read an MCAP file (as written by canest; other JSON MCAP files work "
                       "too) and show its channels with message counts and time range, and per signal "
                       "the count, min, max and rate.")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)


class _Stat:
    __slots__ = ("n", "lo", "hi", "t0", "t1", "nulls")

    def __init__(self):
        self.n, self.lo, self.hi, self.t0, self.t1, self.nulls = 0, math.inf, -math.inf, math.inf, -math.inf, 0

    def add(self, v, t):
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            if v is None:
                self.nulls += 1
            return
        self.n += 1
        self.lo = min(self.lo, v)
        self.hi = max(self.hi, v)
        self.t0 = min(self.t0, t)
        self.t1 = max(self.t1, t)

    def rate(self):
        return (self.n - 1) / (self.t1 - self.t0) if self.n > 1 and self.t1 > self.t0 else None


def inspect_mcap(path) -> dict:
    from ..io.frame_batches import SCHEMA_NAME
    from ..io.mcap import McapReadIssue, iter_mcap_records
    from ..io.mcap_schemas import schema_kind

    topics: dict[str, dict] = {}
    sigs: dict[str, _Stat] = defaultdict(_Stat)
    error = None
    t_lo, t_hi = math.inf, -math.inf
    try:
        for topic, schema, log_time, data in iter_mcap_records(path):
            t = log_time * 1e-9
            tp = topics.get(topic)
            if tp is None:
                tp = topics[topic] = {"schema": schema, "messages": 0, "t_start": t, "t_end": t}
            tp["messages"] += 1
            tp["t_start"] = min(tp["t_start"], t)
            tp["t_end"] = max(tp["t_end"], t)
            kind = schema_kind(schema)
            if kind == SCHEMA_NAME:
                _add_frame_batch(tp, data)
            elif kind == "canest.CanFrame":
                tp["frames"] = tp.get("frames", 0) + 1
            elif kind == "canest.DecodedMessage":
                d = json.loads(data)
                msg = topic.rsplit("/", 1)[-1]
                for k, v in d.get("signals", {}).items():
                    sigs[f"{msg}.{k}"].add(v, t)
            elif kind == "canest.Estimates":
                d = json.loads(data)
                for k, e in d.get("estimates", {}).items():
                    sigs[f"estimate:{k}"].add(e.get("value"), t)
    except McapReadIssue as e:
        error = str(e)
    except Exception as e:  # not an MCAP at all
        raise InputError(f"{path}: not a readable MCAP file: {type(e).__name__}: {e}") from None
    for tp in topics.values():
        t_lo, t_hi = min(t_lo, tp["t_start"]), max(t_hi, tp["t_end"])
    return {
        "file": str(path),
        "t_start": t_lo if math.isfinite(t_lo) else None,
        "t_end": t_hi if math.isfinite(t_hi) else None,
        "duration_s": (t_hi - t_lo) if math.isfinite(t_lo) else 0.0,
        "messages": sum(tp["messages"] for tp in topics.values()),
        "channels": topics,
        "signals": {k: {"count": s.n, "min": s.lo if s.n else None, "max": s.hi if s.n else None,
                        "rate_hz": s.rate(), "nulls": s.nulls} for k, s in sorted(sigs.items())},
        "error": error,
    }


def _add_frame_batch(tp: dict, data: bytes) -> None:
    """A ``canest.CanFrameBatch`` message: its frames counted, its last frame's time the
    channel's end (its log time is the first frame's)."""
    import base64

    import numpy as np

    try:
        times = np.frombuffer(base64.b64decode(json.loads(data)["time"]), "<f8")
    except (ValueError, KeyError, TypeError):   # malformed: counted as a message only
        return
    tp["frames"] = tp.get("frames", 0) + len(times)
    if len(times):
        tp["t_end"] = max(tp["t_end"], float(times.max()))
        tp["t_start"] = min(tp["t_start"], float(times.min()))


def run(args) -> int:
    path = check_input(args.file)
    with open(path, "rb") as f:
        magic = f.read(8)
    if not magic.startswith(b"\x89MCAP"):
        raise InputError(f"{path}: not an MCAP file (bad magic)")
    info = inspect_mcap(path)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        con = Console() if sys.stdout.isatty() else Console(width=160)
        con.print(f"[bold]{path}[/]: {info['messages']} messages, {len(info['channels'])} channels, "
                  f"{info['duration_s']:.3f} s"
                  + (f" ({info['t_start']:.6f} … {info['t_end']:.6f})" if info["t_start"] is not None else ""))
        t = Table("topic", "schema", "messages", "frames", "start", "end", title="channels")
        for name, tp in sorted(info["channels"].items()):
            t.add_row(name, tp["schema"], str(tp["messages"]), str(tp.get("frames", "")),
                      f"{tp['t_start']:.3f}", f"{tp['t_end']:.3f}")
        con.print(t)
        if info["signals"]:
            s = Table("signal", "count", "min", "max", "rate Hz", title="signals")
            for name, st in info["signals"].items():
                s.add_row(name, str(st["count"]), _g(st["min"]), _g(st["max"]),
                          "" if st["rate_hz"] is None else f"{st['rate_hz']:.1f}")
            con.print(s)
    if info["error"]:
        print(f"canest inspect: error: {info['error']} (everything before it is shown)", file=sys.stderr)
        return 1
    return 0


def _g(v):
    return "" if v is None else f"{v:.6g}"
