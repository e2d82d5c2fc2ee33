"""Soak test: the daemon (`canest run`) on a real bus at full load for a configurable time, with its
memory, CPU, frame counts and drops recorded over time; memory must stay flat.

    python benchmarks/soak.py --duration 3600 --rate 8000 --out docs/soak.md     # documented run
    python benchmarks/soak.py --duration 120                                      # CI (in the VM)

A sender on a second python-can bus replays a simulated drive (recordings/mixed_light.log.gz) in a
loop at ``--rate`` frames/s. Every ``--sample`` seconds the daemon's RSS (VmRSS) and CPU time
(utime+stime from /proc) are recorded. At the end the daemon gets SIGTERM; frames sent are compared
with the frames in its MCAP logs (drops = sent - logged). Exit status 1 when memory grew by more
than ``--max-growth-mb`` between the first quarter and the end, or when the daemon failed.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def proc_stats(pid: int) -> tuple[float, float]:
    """(RSS MiB, CPU seconds) of a process, from /proc."""
    rss = 0.0
    with open(f"/proc/{pid}/status") as f:
        for ln in f:
            if ln.startswith("VmRSS:"):
                rss = int(ln.split()[1]) / 1024.0
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return rss, (int(parts[11]) + int(parts[12])) / tck


def load_frames(n_max: int = 200_000):
    from canest.io.sources import iter_recording

    out = []
    for r in iter_recording(ROOT / "recordings" / "mixed_light.log.gz"):
        out += [(f.arbitration_id, f.data) for f in r.batch.frames()]
        if len(out) >= n_max:
            break
    return out


def sender(interface: str, channel: str, rate: float, stop: threading.Event, counter: list, frames):
    import can

    bus = can.Bus(interface=interface, channel=channel)
    msgs = [can.Message(arbitration_id=a, data=d, is_extended_id=False) for a, d in frames]
    t0 = time.monotonic()
    i = sent = 0
    try:
        while not stop.is_set():
            due = int((time.monotonic() - t0) * rate)
            while sent < due and not stop.is_set():
                try:
                    bus.send(msgs[i], timeout=0.1)
                    sent += 1
                except can.CanError:
                    time.sleep(0.0005)  # TX queue full: the bus is saturated
                i = (i + 1) % len(msgs)
            counter[0] = sent
            time.sleep(0.001)
    finally:
        counter[0] = sent
        bus.shutdown()


def count_logged(out_dir: Path) -> int:
    from canest.io.mcap import McapReadIssue, iter_mcap_records

    n = 0
    for p in sorted(out_dir.glob("*.mcap")):
        try:
            for topic, _s, _t, _d in iter_mcap_records(p):
                if topic == "/can/frames":
                    n += 1
        except McapReadIssue:
            pass
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of load (default 120)")
    ap.add_argument("--rate", type=float, default=2000.0, help="frames/s offered (default 2000)")
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--config", default=str(ROOT / "config" / "demo-ev.toml"))
    ap.add_argument("--sample", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--max-growth-mb", type=float, default=25.0)
    ap.add_argument("--out", type=Path, help="write the result table (markdown) here")
    ap.add_argument("--json", type=Path, help="write the samples as JSON here")
    args = ap.parse_args()

    frames = load_frames()
    with tempfile.TemporaryDirectory() as d:
        logs = Path(d) / "logs"
        cmd = [sys.executable, "-m", "canest", "run", "-i", args.interface, "-C", args.channel,
               "-c", args.config, "-o", str(logs)]
        daemon = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(3.0)
        deadline = time.monotonic() + 120
        while not (logs.exists() and list(logs.glob("*.mcap"))):
            if daemon.poll() is not None:
                print(daemon.stderr.read(), file=sys.stderr)
                return 1
            if time.monotonic() > deadline:
                daemon.kill()
                print("daemon did not start", file=sys.stderr)
                return 1
            time.sleep(0.2)
        time.sleep(2.0)
        stop = threading.Event()
        counter = [0]
        th = threading.Thread(target=sender, args=(args.interface, args.channel, args.rate, stop, counter, frames),
                              daemon=True)
        t0 = time.monotonic()
        th.start()
        samples = []
        last_cpu, last_t = None, None
        while time.monotonic() - t0 < args.duration:
            time.sleep(args.sample)
            if daemon.poll() is not None:
                break
            rss, cpu = proc_stats(daemon.pid)
            now = time.monotonic() - t0
            util = (cpu - last_cpu) / (now - last_t) if last_cpu is not None else float("nan")
            last_cpu, last_t = cpu, now
            samples.append({"t_s": round(now, 1), "rss_mib": round(rss, 1), "cpu_s": round(cpu, 2),
                            "cpu_util": round(util, 3), "sent": counter[0]})
            print(json.dumps(samples[-1]), file=sys.stderr)
        stop.set()
        th.join(timeout=10)
        time.sleep(1.5)   # let the daemon drain its queue
        ok = daemon.poll() is None
        t_term = time.monotonic()
        if ok:
            daemon.send_signal(signal.SIGTERM)
        try:
            rc = daemon.wait(timeout=30)
        except subprocess.TimeoutExpired:
            daemon.kill()
            rc = -9
        stop_s = time.monotonic() - t_term
        sent = counter[0]
        logged = count_logged(logs)
        status = {}
        if (logs / "status.json").exists():
            try:
                status = json.loads((logs / "status.json").read_text())
            except ValueError:
                pass
        err_tail = daemon.stderr.read()[-2000:] if daemon.stderr else ""
    growth = samples[-1]["rss_mib"] - samples[max(0, len(samples) // 4)]["rss_mib"] if samples else float("nan")
    res = {"duration_s": args.duration, "rate_offered": args.rate, "sent": sent, "logged": logged,
           "dropped": sent - logged, "rss_start_mib": samples[0]["rss_mib"] if samples else None,
           "rss_end_mib": samples[-1]["rss_mib"] if samples else None, "rss_growth_mib": round(growth, 1),
           "stop_after_sigterm_s": round(stop_s, 2), "exit_code": rc,
           "daemon_frames": status.get("frames"), "daemon_buses": status.get("buses"),
           "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, "
                      f"{'QEMU VM' if os.environ.get('CANEST_IN_VCAN_VM') else 'host'}"}
    print(json.dumps(res, indent=2))
    if res["dropped"] or rc != 0:
        print("daemon stderr (tail):\n" + err_tail, file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps({"result": res, "samples": samples}, indent=2))
    if args.out:
        lines = ["# Soak test", "", f"`python benchmarks/soak.py --duration {args.duration:g} --rate {args.rate:g}` "
                 f"on {args.interface}:{args.channel}, {res['machine']}.", "",
                 "| t s | RSS MiB | CPU util | frames sent |", "|---:|---:|---:|---:|"]
        for s in samples:
            lines.append(f"| {s['t_s']} | {s['rss_mib']} | {s['cpu_util']} | {s['sent']} |")
        lines += ["", f"Sent {sent}, logged {logged}, dropped {sent - logged}; RSS growth after the first quarter "
                  f"{growth:.1f} MiB; stopped {stop_s:.2f} s after SIGTERM with exit code {rc}."]
        args.out.write_text("\n".join(lines) + "\n")
    bad = rc != 0 or not ok or not samples or growth > args.max_growth_mb
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
