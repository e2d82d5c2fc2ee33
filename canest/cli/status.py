"""``canest status``: what a running ``canest run`` reports — from its status file or from CAN.

``canest status --dir D`` (or ``--file F``) reads the JSON status the daemon rewrites every
``daemon.status_interval_s``; ``canest status --interface I --channel C`` instead waits for the
daemon's ``CANEST_STATUS`` frame on the bus and checks its counter and CRC. Exit 0 when the daemon
reports RUNNING, 1 when DEGRADED, FAULT, STOPPED or the status is older than three intervals.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from ..errors import InputError


def register(sub) -> None:
    p = sub.add_parser("status", help="show the status of a running canest run",
                       description="Show what canest run reports: per-bus frames/s, drops, stale "
                       "signals, estimator states, CAN output. Exit 0 when RUNNING, else 1.")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--dir", "-o", metavar="D", help="the daemon's --out-dir (reads D/status.json)")
    g.add_argument("--file", "-f", metavar="F", help="a status file (daemon.status_file)")
    g.add_argument("--interface", "-i", help="read the CANEST_STATUS frame from this python-can interface")
    p.add_argument("--channel", "-C", help="bus channel for --interface")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a status frame (default 3)")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    p.set_defaults(func=run)


def read_status_file(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no status file (is canest run writing to this directory?)") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read status: {e}") from None


def read_status_frame(interface: str, channel: str, timeout: float) -> dict:
    import cantools

    from ..gateway.encoder import check_e2e
    from ..gateway.outputs import STATUS_MESSAGE, build_outputs, default_output_dbc
    from ..io.interfaces import open_bus

    db = cantools.database.load_file(str(default_output_dbc()))
    om = build_outputs(db)[STATUS_MESSAGE]
    bus = open_bus(interface, channel)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            if m is None or m.arbitration_id != om.frame_id or m.is_extended_id != om.is_extended:
                continue
            d = db.decode_message(m.arbitration_id, m.data, decode_choices=True)
            return {"state": str(d["STATE"]), "source": f"CAN {channel} 0x{om.frame_id:X}",
                    "crc_ok": check_e2e(om, bytes(m.data)), "counter": int(d["COUNTER"]),
                    "frames_per_s": d["FRAMES_PER_S"], "dropped": d["DROPPED_FRAMES"],
                    "stale_signals": int(d["STALE_SIGNALS"]), "actuation_enabled": bool(d["ACTUATION_ENABLED"])}
    finally:
        bus.shutdown()
    raise InputError(f"no {STATUS_MESSAGE} frame on {interface}:{channel} within {timeout:g} s "
                     "(is canest run transmitting? [gateway] enabled = true, listen_only = false)")


def format_status(st: dict, now: float) -> str:
    lines = []
    age = now - st["updated_at"] if "updated_at" in st else None
    head = f"canest run: {st.get('state', '?')}"
    if age is not None:
        head += f" (updated {age:.1f} s ago, pid {st.get('pid', '?')}, up {st.get('uptime_s', 0):.0f} s)"
    if "source" in st:
        head += f" from {st['source']}, CRC {'ok' if st.get('crc_ok') else 'BAD'}"
    lines.append(head)
    for reason in st.get("degraded_reasons") or []:
        lines.append(f"  degraded: {reason}")
    if "file" in st:
        lines.append(f"  log: {st['file']} ({st.get('files_opened', 0)} opened, {st.get('deleted_files', 0)} deleted)")
    dropped = st.get("dropped", 0)
    lines.append(f"  frames/s: {st.get('frames_per_s', 0):.0f}  dropped: {'unknown' if dropped is None else dropped}  "
                 f"invalid: {st.get('invalid_frames', '-')}  gaps: {st.get('gaps', '-')}")
    for ch, b in st.get("buses", {}).items():
        err = f"  ({b['last_error']})" if b.get("last_error") and b.get("state") != "up" else ""
        lines.append(f"  bus {ch}: {b['state']}, {b['frames_per_s']:.0f} frames/s, {b['frames']} frames, "
                     f"{'unknown' if b['dropped'] is None else b['dropped']} dropped, "
                     f"{b.get('error_frames', 0)} error frames, {b['reconnects']} reconnects{err}")
    stale = st.get("stale_signals", [])
    if isinstance(stale, list):
        lines.append(f"  stale signals ({len(stale)}): {', '.join(stale[:12])}{' …' if len(stale) > 12 else ''}")
    else:
        lines.append(f"  stale signals: {stale}")
    for name, e in st.get("estimators", {}).items():
        lines.append(f"  estimator {name}: {e['valid']}/{e['estimates']} valid, {e['failures']} failures")
    gw = st.get("gateway") or {}
    if gw:
        sent = sum(gw.get("sent", {}).values())
        blocked = {k: v for k, v in gw.get("blocked", {}).items() if v}
        lines.append(f"  CAN output: {'on ' + gw['channel'] if gw.get('transmitting') else 'off (listen-only)'}, "
                     f"{sent} frames sent, blocked {blocked or 0}, {gw.get('tx_errors', 0)} TX errors"
                     + (f" ({gw['tx_last_error']})" if gw.get("tx_errors") and gw.get("tx_last_error") else ""))
    return "\n".join(lines)


def run(args) -> int:
    now = time.time()
    if args.interface:
        if not args.channel:
            raise InputError("--interface needs --channel")
        st = read_status_frame(args.interface, args.channel, args.timeout)
        fresh = True
    else:
        path = Path(args.file) if args.file else Path(args.dir) / "status.json"
        st = read_status_file(path)
        fresh = now - float(st.get("updated_at", 0)) <= 3 * float(st.get("interval_s", 1.0)) + 1.0
        if not fresh and st.get("state") not in ("STOPPED",):
            st["state"] = f"{st.get('state', '?')} (stale: not updated for {now - st.get('updated_at', 0):.0f} s)"
    print(json.dumps(st, indent=1) if args.json else format_status(st, now))
    return 0 if fresh and st.get("state") == "RUNNING" else 1
