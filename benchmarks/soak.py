"""Soak test: the daemon (``canest run``) on a real SocketCAN bus at a set load for a set time, with
its memory, CPU, frame counts, drops and per-frame latency recorded over time; memory must stay flat.

    python benchmarks/soak.py --duration 120 --rate 100 --tick-hz 10 --report out/soak   # CI (VM)
    python benchmarks/soak.py --duration 3600 --rate 100 --tick-hz 10 --report out/soak  # 1 hour

(inside the VM: ``scripts/vcan-vm.sh --venv .venv -- .venv/bin/python benchmarks/soak.py ...``;
docs/reliability.md says why the VM runs at 100 frames/s).

Traffic: the simulated drive ``recordings/mixed_light.log.gz`` (dbc/vehicle.dbc at its
``GenMsgCycleTime`` schedule, 762 frames/s, valid counters and CRCs) written out as a candump log
with its timestamps scaled to ``--rate`` and replayed in an endless loop by ``canplayer``
(can-utils, C: the sender is not the bottleneck in a slow VM). ``--sender python`` paces the same
frames from a python-can thread instead. Frames sent are the interface's ``tx_packets`` counter.

The daemon is ``canest run``'s own code (:func:`canest.daemon.loop.run_daemon` on the loaded config) in
a child process with one probe added: each frame's latency, from its kernel receive timestamp
(SO_TIMESTAMPNS) to the end of its processing in the main loop (decode, signal bus, the estimator
ticks it triggers, MCAP queueing, CAN output), is collected; every ``--sample`` s the probe thread
writes that interval's percentiles and a cumulative log-binned histogram (bounded memory) to a
JSON-lines file. ``--tick-hz`` overrides ``[daemon] tick_hz``; below the drive's own rate the
``[dbc] timeout_cycles`` is stretched by the same factor as the message periods.

Every ``--sample`` s the harness records the daemon's RSS (VmRSS) and CPU (utime+stime from
/proc), frames sent / received by the daemon's bus link / processed (from ``status.json``), the
daemon's own drop counters and the latency percentiles. After ``--duration`` s the sender stops,
the daemon gets up to ``--drain-timeout`` s to process its backlog and hand its log queue to the
writer (``log_pending`` 0), then SIGTERM; the frames in its
MCAP logs are counted (drops = sent - logged). The daemon's files (MCAP, status, probe) are in the
temporary directory (``--log-dir`` for the MCAP): inside scripts/vcan-vm.sh that is the VM's tmpfs,
a local file system like a logger's disk, not the host's disk over 9p.

Checks (exit status 1 when one fails): the daemon ran throughout and exited 0 after SIGTERM; no
frame lost (``--max-drops``, default 0); memory flat: the least-squares slope of RSS over the
second half below ``--max-slope`` MiB/h and the growth from the mean of the first quarter to the
mean of the last quarter below ``--max-growth`` MiB; the daemon kept up: latency p99 over the
second half below ``--max-p99-ms``.

Writes (``--report DIR``) ``soak.csv`` (the samples), ``soak.json`` (result, checks, samples) and
``soak.md`` (a summary for docs/reliability.md).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)
from _traffic import load_frames  # noqa: E402  (benchmarks/_traffic.py)

# cumulative latency histogram: log bins from 10 µs to 1000 s, 20 per decade
HIST_LO, HIST_DECADES, HIST_PER_DECADE = 1e-5, 8, 20


# ---- the daemon child (``soak.py _daemon ...``) -------------------------------------------------
def daemon_child(argv: list[str]) -> int:
    """Run canest run's daemon with the latency probe. argv: probe_file sample_s tick_hz config
    interface channel out_dir state_file."""
    probe_file, sample_s, tick_hz, speed, config, interface, channel, out_dir, state = argv
    import dataclasses

    import numpy as np

    from canest.config import load_config
    from canest.daemon.loop import run_daemon
    from canest.pipeline import LivePipeline

    loaded = load_config(config)
    if float(speed) < 1.0:
        # the drive replayed slower than its schedule: a message's period is 1/speed times its
        # GenMsgCycleTime, so stretch the staleness timeout alike (else every message would be stale
        # between its frames and every counter check a resync)
        dbc = loaded.model.dbc.model_copy(update={"timeout_cycles": loaded.model.dbc.timeout_cycles / float(speed)})
        loaded = dataclasses.replace(loaded, model=loaded.model.model_copy(update={"dbc": dbc}))
    if float(tick_hz) > 0:
        d = loaded.model.daemon.model_copy(update={"tick_hz": float(tick_hz)})
        loaded = dataclasses.replace(loaded, model=loaded.model.model_copy(update={"daemon": d}))

    holder: list = [[]]
    orig = LivePipeline.process

    def process(self, frame, _orig=orig, _h=holder, _now=time.time):
        r = _orig(self, frame)
        _h[0].append(_now() - frame.timestamp)
        return r

    LivePipeline.process = process
    edges = HIST_LO * 10.0 ** (np.arange(HIST_DECADES * HIST_PER_DECADE + 1) / HIST_PER_DECADE)
    hist = np.zeros(len(edges) + 1, dtype=np.int64)   # [<lo, bins..., >=hi]
    stop = threading.Event()

    def probe() -> None:
        with open(probe_file, "a") as f:
            while not stop.wait(float(sample_s)):
                cur, holder[0] = holder[0], []
                a = np.asarray(cur, dtype=float)
                row = {"wall": time.time(), "n": int(a.size)}
                if a.size:
                    p = np.percentile(a, [50, 90, 99]) * 1e3
                    row.update(p50_ms=round(float(p[0]), 3), p90_ms=round(float(p[1]), 3),
                               p99_ms=round(float(p[2]), 3), max_ms=round(float(a.max()) * 1e3, 3))
                    hist[:] += np.bincount(np.searchsorted(edges, a, side="right"), minlength=len(hist))
                row["hist"] = hist.tolist()
                f.write(json.dumps(row) + "\n")
                f.flush()

    th = threading.Thread(target=probe, name="soak-probe", daemon=True)
    th.start()
    try:
        return run_daemon(loaded, interface, [channel], out_dir, state_path=state)
    finally:
        stop.set()


# ---- helpers ---------------------------------------------------------------------------------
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


def children(pid: int) -> list[int]:
    """Child processes of ``pid`` (the daemon's MCAP writer process, if it forks one)."""
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def tree_stats(pid: int) -> tuple[float, float, float, float]:
    """(RSS MiB, CPU s) of the daemon, then of its child processes together."""
    rss, cpu = proc_stats(pid)
    crss = ccpu = 0.0
    for c in children(pid):
        try:
            r, u = proc_stats(c)
        except (OSError, IndexError):
            continue
        crss += r
        ccpu += u
    return rss, cpu, crss, ccpu


def mcap_complete(p: Path) -> bool:
    """An MCAP file whose writer has finished it ends with the magic."""
    try:
        with open(p, "rb") as f:
            f.seek(0, 2)
            if f.tell() < 16:
                return False
            f.seek(-8, 2)
            return f.read(8) == b"\x89MCAP0\r\n"
    except OSError:
        return False


def tx_packets(channel: str):
    try:
        return int(Path(f"/sys/class/net/{channel}/statistics/tx_packets").read_text())
    except (OSError, ValueError):
        return None


def write_candump(frames, rate: float, channel: str, path: Path) -> float:
    """The frames as a candump log for canplayer, time scaled to ``rate`` frames/s; returns the
    scale (recording seconds per replay second)."""
    span = frames[-1][0] - frames[0][0]
    natural = len(frames) / span
    k = natural / rate          # replay time = recording time * k
    with open(path, "w") as f:
        for t, a, d in frames:
            f.write(f"({1000.0 + t * k:.6f}) {channel} {a:03X}#{d.hex().upper()}\n")
    return 1.0 / k


def python_sender(interface, channel, rate, stop, counter, frames):
    import can

    bus = can.Bus(interface=interface, channel=channel)
    msgs = [can.Message(arbitration_id=a, data=d, is_extended_id=False) for _t, a, d in frames]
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
                    time.sleep(0.0005)  # TX queue full
                i = (i + 1) % len(msgs)
            counter[0] = sent
            time.sleep(0.001)
    finally:
        counter[0] = sent
        bus.shutdown()


def count_logged(out_dir: Path) -> tuple[int, list[str]]:
    """Raw frames in every MCAP of ``out_dir`` (either layout: frame batches or one message per
    frame), read linearly (a killed writer's file has no summary)."""
    from canest.io.mcap import iter_mcap_frames

    n, notes = 0, []
    for p in sorted(out_dir.glob("*.mcap")):
        for res in iter_mcap_frames(p):
            n += len(res.batch)
            notes += [f"{p.name}: {i}" for i in res.issues]
    return n, notes


def read_status(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def last_probe(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 65536))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return {}
    for ln in reversed(lines):
        try:
            return json.loads(ln)
        except ValueError:
            continue
    return {}


def probe_rows(path: Path) -> list[dict]:
    rows = []
    try:
        for ln in path.read_text().splitlines():
            try:
                rows.append(json.loads(ln))
            except ValueError:
                pass
    except OSError:
        pass
    return rows


def hist_percentile(hist: list[int], q: float) -> float:
    """Upper edge (ms) of the log bin holding the q-th percentile of the cumulative histogram."""
    tot = sum(hist)
    if not tot:
        return float("nan")
    want = q / 100.0 * tot
    c = 0
    for i, h in enumerate(hist):
        c += h
        if c >= want:
            return HIST_LO * 10.0 ** (i / HIST_PER_DECADE) * 1e3
    return float("inf")


def slope_per_h(ts, ys) -> float:
    import numpy as np

    if len(ts) < 3:
        return float("nan")
    return float(np.polyfit(np.asarray(ts, float), np.asarray(ys, float), 1)[0]) * 3600.0


def git_commit() -> str:
    env = os.environ.get("CANEST_SOAK_COMMIT")
    if env:
        return env
    try:
        c = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                           text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "canest"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return c + (" (canest/ modified in the tree)" if dirty else "") if c else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> str:
    return _machine.machine(where=True)


# ---- the run ---------------------------------------------------------------------------------
def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "_daemon":
        return daemon_child(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of load (default 120)")
    ap.add_argument("--rate", type=float, default=762.0,
                    help="frames/s offered (default 762: the DBC's own schedule)")
    ap.add_argument("--tick-hz", type=float, default=0.0, help="override [daemon] tick_hz (0: the config's)")
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--config", default=str(ROOT / "config" / "demo-ev.toml"))
    ap.add_argument("--sender", choices=("auto", "canplayer", "python"), default="auto",
                    help="auto: canplayer when installed, else a python-can thread")
    ap.add_argument("--sample", type=float, default=5.0, help="seconds between samples (default 5)")
    ap.add_argument("--start-timeout", type=float, default=240.0, help="seconds for the daemon to come up")
    ap.add_argument("--drain-timeout", type=float, default=60.0,
                    help="seconds for the daemon to work off its backlog after the load stops")
    ap.add_argument("--finish-timeout", type=float, default=900.0,
                    help="seconds to wait for a writer process to finish the MCAP after the daemon exits")
    ap.add_argument("--max-drops", type=int, default=0)
    ap.add_argument("--max-growth", type=float, default=16.0,
                    help="MiB: RSS growth, first-quarter mean to last-quarter mean (default 16)")
    ap.add_argument("--max-slope", type=float, default=30.0,
                    help="MiB/h: RSS least-squares slope over the second half (default 30)")
    ap.add_argument("--max-p99-ms", type=float, default=1000.0,
                    help="latency p99 over the second half (default 1000 ms)")
    ap.add_argument("--log-dir", type=Path, default=None,
                    help="daemon's MCAP directory (default: a temporary one in the temporary directory, "
                         "removed; in the VM /tmp is a tmpfs, see the module docstring)")
    ap.add_argument("--report", type=Path, help="write soak.csv, soak.json and soak.md here")
    args = ap.parse_args()

    if args.sender == "auto":
        args.sender = "canplayer" if shutil.which("canplayer") else "python"
    if args.sender == "canplayer" and not shutil.which("canplayer"):
        print("soak: canplayer not found (apt-get install can-utils), or use --sender python", file=sys.stderr)
        return 2
    frames = load_frames()
    # the daemon's files (MCAP, status, probe) in the temporary directory: in the VM that is a
    # tmpfs, a local file system like a logger's disk; /var/tmp there is the host's disk over 9p,
    # where every write, flush and stat is a round trip out of the emulated machine
    work = Path(tempfile.mkdtemp(prefix="canest-soak-"))
    logs = args.log_dir or (work / "logs")
    logs.mkdir(parents=True, exist_ok=True)
    probe_file = work / "probe.jsonl"
    status_path = logs / "status.json"
    natural = len(frames) / (frames[-1][0] - frames[0][0])
    cmd = [sys.executable, str(Path(__file__).resolve()), "_daemon", str(probe_file), str(args.sample),
           str(args.tick_hz), str(args.rate / natural), args.config, args.interface, args.channel, str(logs), str(work / "params.json")]
    err_path = work / "daemon.stderr"
    err_f = open(err_path, "w")
    t_launch = time.monotonic()
    daemon = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_f)
    sender_proc = None
    th = None
    stop = threading.Event()
    counter = [0]
    samples: list[dict] = []
    writers: set = set()
    res: dict = {}
    try:
        while not read_status(status_path).get("state"):
            if daemon.poll() is not None:
                raise RuntimeError(f"daemon exited with {daemon.returncode} before it came up")
            if time.monotonic() - t_launch > args.start_timeout:
                raise RuntimeError(f"daemon not up after {args.start_timeout:.0f} s")
            time.sleep(0.2)
        startup_s = time.monotonic() - t_launch
        print(f"soak: daemon up after {startup_s:.1f} s", file=sys.stderr)
        tx0 = tx_packets(args.channel) if args.interface == "socketcan" else None

        def sent_now() -> int:
            if tx0 is not None:
                return tx_packets(args.channel) - tx0
            return counter[0]

        if args.sender == "canplayer":
            speed = write_candump(frames, args.rate, args.channel, work / "traffic.log")
            sender_proc = subprocess.Popen(["canplayer", "-I", str(work / "traffic.log"), "-l", "i"],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        else:
            speed = args.rate / (len(frames) / (frames[-1][0] - frames[0][0]))
            th = threading.Thread(target=python_sender, daemon=True,
                                  args=(args.interface, args.channel, args.rate, stop, counter, frames))
            th.start()
        t0 = time.monotonic()
        last = None
        while True:
            now = time.monotonic() - t0
            if now >= args.duration:
                break
            time.sleep(min(args.sample, args.duration - now) if samples else min(args.sample, 1.0))
            if daemon.poll() is not None:
                break
            rss, cpu, wrss, wcpu = tree_stats(daemon.pid)
            writers.update(children(daemon.pid))
            now = time.monotonic() - t0
            st = read_status(status_path)
            pr = last_probe(probe_file)
            sent = sent_now()
            row = {"t_s": round(now, 1), "rss_mib": round(rss + wrss, 2), "daemon_rss_mib": round(rss, 2),
                   "writer_rss_mib": round(wrss, 2), "cpu_s": round(cpu, 2), "writer_cpu_s": round(wcpu, 2),
                   "cpu_pct": round(100.0 * (cpu - last[1]) / (now - last[0]), 1) if last else None,
                   "writer_cpu_pct": round(100.0 * (wcpu - last[3]) / (now - last[0]), 1) if last else None,
                   "sent": sent, "sent_per_s": round((sent - last[2]) / (now - last[0]), 1) if last else None,
                   "received": sum(b.get("frames", 0) for b in st.get("buses", {}).values()),
                   "processed": st.get("frames"), "status_age_s": round(time.time() - st["updated_at"], 1)
                   if "updated_at" in st else None,
                   "dropped_rx": st.get("dropped"), "log_dropped": st.get("log_dropped"),
                   "log_pending": st.get("log_pending"), "log_behind": st.get("log_behind"),
                   "kernel_dropped": sum(b.get("kernel_dropped", 0) or 0 for b in st.get("buses", {}).values()),
                   "invalid": st.get("invalid_frames"), "state": st.get("state"),
                   "lat_p50_ms": pr.get("p50_ms"), "lat_p99_ms": pr.get("p99_ms"), "lat_max_ms": pr.get("max_ms"),
                   "lat_n": pr.get("n")}
            if sender_proc is not None:
                try:
                    row["sender_cpu_s"] = round(proc_stats(sender_proc.pid)[1], 2)
                except OSError:
                    row["sender_cpu_s"] = None
            last = (now, cpu, sent, wcpu)
            samples.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
        load_s = time.monotonic() - t0
        if sender_proc is not None:
            sender_proc.terminate()
            sender_proc.wait(timeout=10)
        stop.set()
        if th is not None:
            th.join(timeout=10)
        time.sleep(0.5)
        sent = sent_now()
        # the backlog: wait until the daemon has processed what its link received
        t_d = time.monotonic()
        alive = daemon.poll() is None
        while alive and time.monotonic() - t_d < args.drain_timeout:
            st = read_status(status_path)
            rx = sum(b.get("frames", 0) for b in st.get("buses", {}).values())
            if st.get("frames") is not None and st["frames"] >= rx and st.get("updated_at", 0) > time.time() - 3 \
                    and rx + (st.get("dropped") or 0) >= sent and not st.get("log_pending") \
                    and not st.get("log_behind"):  # queued in the daemon, shipped but not written
                break
            time.sleep(0.5)
            alive = daemon.poll() is None
        drain_s = time.monotonic() - t_d
        rss_end = sum(tree_stats(daemon.pid)[::2]) if alive else None
        if alive:
            writers.update(children(daemon.pid))
        st_end = read_status(status_path)
        t_term = time.monotonic()
        if alive:
            daemon.send_signal(signal.SIGTERM)
        try:
            rc = daemon.wait(timeout=60)
        except subprocess.TimeoutExpired:
            daemon.kill()
            rc = daemon.wait()
        stop_s = time.monotonic() - t_term
        # a writer process may still be finishing the MCAP after the daemon has exited
        t_w = time.monotonic()
        while time.monotonic() - t_w < args.finish_timeout:
            busy = [w for w in writers if os.path.exists(f"/proc/{w}") and
                    not open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0] == "Z"]
            if not busy and all(mcap_complete(p) for p in logs.glob("*.mcap")):
                break
            time.sleep(0.5)
        finish_s = time.monotonic() - t_w
        st_final = read_status(status_path)
        logged, notes = count_logged(logs)
        prows = probe_rows(probe_file)
        hist = prows[-1]["hist"] if prows else []
        received = sum(b.get("frames", 0) for b in st_final.get("buses", {}).values())
        kernel_dropped = sum(b.get("kernel_dropped", 0) or 0 for b in st_final.get("buses", {}).values())
        res = {"commit": git_commit(), "machine": machine(), "started_utc":
               time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(time.time() - load_s - drain_s - stop_s)),
               "duration_s": round(load_s, 1), "rate_offered": args.rate, "speed_vs_recording": round(speed, 3),
               "tick_hz": args.tick_hz or None, "sender": args.sender, "startup_s": round(startup_s, 1),
               "sent": sent, "sent_per_s": round(sent / load_s, 1) if load_s else None,
               "received": received, "processed": st_final.get("frames"), "logged": logged,
               "dropped": sent - logged, "lost_before_reader": sent - received - (st_final.get("dropped") or 0),
               "dropped_rx_queue": (st_final.get("dropped") or 0) - kernel_dropped,
               "kernel_dropped": kernel_dropped, "unprocessed": received - (st_final.get("frames") or 0),
               "unprocessed_at_exit": st_final.get("unprocessed_at_exit"),
               "unwritten_at_exit": st_final.get("unwritten_at_exit"),
               "lost_in_log": (st_final.get("frames") or 0) - logged,
               "log_dropped": st_final.get("log_dropped"), "invalid_frames": st_final.get("invalid_frames"),
               "drain_s": round(drain_s, 1), "stop_after_sigterm_s": round(stop_s, 2), "exit_code": rc,
               "writer_finished_after_exit_s": round(finish_s, 1), "writer_processes": len(writers),
               "alive_until_end": alive, "rss_at_end_mib": rss_end, "mcap_notes": notes,
               "status_at_end": {k: st_end.get(k) for k in ("state", "frames", "ticks", "stale_signals")}}
    except RuntimeError as e:
        print(f"soak: {e}", file=sys.stderr)
        res = {"error": str(e)}
        if daemon.poll() is None:
            daemon.kill()
        prows = []
        hist = []
    finally:
        if sender_proc is not None and sender_proc.poll() is None:
            sender_proc.kill()
        stop.set()
        err_f.close()
    err_tail = err_path.read_text(errors="replace")[-3000:] if err_path.exists() else ""

    # ---- checks -----------------------------------------------------------------------------
    checks = []
    if "error" not in res and samples:
        ts = [s["t_s"] for s in samples]
        rs = [s["rss_mib"] for s in samples]
        n = len(samples)
        half = [i for i in range(n) if ts[i] >= ts[-1] / 2]
        q1 = rs[: max(1, n // 4)]
        q4 = rs[n - max(1, n // 4):]
        slope = slope_per_h([ts[i] for i in half], [rs[i] for i in half])
        growth = sum(q4) / len(q4) - sum(q1) / len(q1)
        cpu = [s["cpu_pct"] for s in samples if s["cpu_pct"] is not None]
        wc = [s["writer_cpu_pct"] for s in samples if s["writer_cpu_pct"] is not None]
        p99_half = [samples[i]["lat_p99_ms"] for i in half if samples[i]["lat_p99_ms"] is not None]
        res.update({"rss_start_mib": rs[0], "rss_first_quarter_mib": round(sum(q1) / len(q1), 2),
                    "rss_last_quarter_mib": round(sum(q4) / len(q4), 2), "rss_end_mib": rs[-1],
                    "rss_max_mib": max(rs), "rss_growth_mib": round(growth, 2),
                    "rss_slope_second_half_mib_per_h": round(slope, 2),
                    "cpu_pct_mean": round(sum(cpu) / len(cpu), 1) if cpu else None,
                    "cpu_pct_max": max(cpu) if cpu else None,
                    "writer_cpu_pct_mean": round(sum(wc) / len(wc), 1) if wc else None,
                    "daemon_rss_start_end_mib": [samples[0]["daemon_rss_mib"], samples[-1]["daemon_rss_mib"]],
                    "writer_rss_start_end_mib": [samples[0]["writer_rss_mib"], samples[-1]["writer_rss_mib"]],
                    "latency_ms": {f"p{q}": round(hist_percentile(hist, q), 3) for q in (50, 90, 99, 99.9)}
                    if hist else {},
                    "latency_max_ms": max((r.get("max_ms", 0) for r in prows), default=None),
                    "latency_p99_second_half_max_ms": max(p99_half) if p99_half else None})
        checks = [
            ("daemon ran throughout and exited 0 after SIGTERM", res["alive_until_end"] and res["exit_code"] == 0,
             f"alive={res['alive_until_end']}, exit {res['exit_code']}, stopped {res['stop_after_sigterm_s']} s after SIGTERM"),
            (f"frames lost <= {args.max_drops}", res["dropped"] <= args.max_drops,
             f"sent {res['sent']}, logged {res['logged']}, lost {res['dropped']}"),
            (f"RSS slope over the second half < {args.max_slope:g} MiB/h", math.isfinite(slope) and slope < args.max_slope,
             f"{slope:.2f} MiB/h"),
            (f"RSS growth first quarter -> last quarter < {args.max_growth:g} MiB", growth < args.max_growth,
             f"{res['rss_first_quarter_mib']} -> {res['rss_last_quarter_mib']} MiB ({growth:+.2f})"),
            (f"latency p99 over the second half < {args.max_p99_ms:g} ms",
             bool(p99_half) and max(p99_half) < args.max_p99_ms,
             f"worst interval p99 {max(p99_half) if p99_half else 'n/a'} ms"),
        ]
    else:
        checks = [("daemon came up and was sampled", False, res.get("error", "no samples"))]
    res["checks"] = [{"check": c, "ok": bool(ok), "measured": m} for c, ok, m in checks]
    res["ok"] = all(c["ok"] for c in res["checks"])
    print(json.dumps(res, indent=2))
    if not res["ok"]:
        print("daemon stderr (tail):\n" + err_tail, file=sys.stderr)

    if args.report:
        args.report.mkdir(parents=True, exist_ok=True)
        (args.report / "soak.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                           "result": res, "samples": samples,
                                                           "latency_intervals": [{k: v for k, v in r.items() if k != "hist"}
                                                                                 for r in prows]}, indent=1))
        if samples:
            keys = list(dict.fromkeys(k for s in samples for k in s))
            with open(args.report / "soak.csv", "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows(samples)
        (args.report / "soak.md").write_text(markdown(args, res, samples))
    if args.log_dir is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"soak: work files in {work}", file=sys.stderr)
    return 0 if res["ok"] else 1


def markdown(args, res: dict, samples: list[dict]) -> str:
    L = ["# Soak run", ""]
    if "error" in res:
        return "\n".join(L + [f"Failed: {res['error']}", ""])
    lat = res.get("latency_ms", {})
    L += [f"`python benchmarks/soak.py --duration {args.duration:g} --rate {args.rate:g}"
          f"{f' --tick-hz {args.tick_hz:g}' if args.tick_hz else ''} --sender {args.sender}` on "
          f"{args.interface}:{args.channel}; started {res['started_utc']} UTC; commit {res['commit']}.", "",
          f"Machine: {res['machine']}.", "",
          "| figure | value |", "|---|---:|",
          f"| load | {res['duration_s']:.0f} s at {res['sent_per_s']} frames/s sent ({res['rate_offered']:g} offered, "
          f"the drive at {res['speed_vs_recording']}× its own schedule) |",
          f"| daemon start-up (launch → first status) | {res['startup_s']} s |",
          f"| frames sent / received / processed / logged | {res['sent']} / {res['received']} / {res['processed']} / {res['logged']} |",
          f"| frames lost (sent − logged) | {res['dropped']}: {res['lost_before_reader']} before the daemon's reader "
          f"(uncounted), {res['kernel_dropped']} dropped by the kernel (socket buffer full: the daemon's "
          f"SO_RXQ_OVFL count), {res['dropped_rx_queue']} at its input queue, {res['unprocessed']} received but "
          f"not processed at SIGTERM, {res['lost_in_log']} processed but not in the MCAP (log writer: "
          f"{res['log_dropped']} dropped, {res['unwritten_at_exit']} skipped at the shutdown deadline) |",
          f"| RSS start / first quarter / last quarter / end / max MiB | {res['rss_start_mib']} / "
          f"{res['rss_first_quarter_mib']} / {res['rss_last_quarter_mib']} / {res['rss_end_mib']} / {res['rss_max_mib']} |",
          f"| RSS slope over the second half | {res['rss_slope_second_half_mib_per_h']} MiB/h |",
          f"| RSS daemon / writer process, start → end MiB | {res['daemon_rss_start_end_mib'][0]} → "
          f"{res['daemon_rss_start_end_mib'][1]} / {res['writer_rss_start_end_mib'][0]} → {res['writer_rss_start_end_mib'][1]} |",
          f"| CPU of the daemon, mean / max of the samples (% of one core) | {res['cpu_pct_mean']} / {res['cpu_pct_max']} |",
          f"| CPU of its writer process, mean (% of one core) | {res['writer_cpu_pct_mean']} |",
          f"| MCAP finished after the daemon exited | {res['writer_finished_after_exit_s']} s |",
          f"| per-frame latency p50 / p90 / p99 / p99.9 / max (ms) | {lat.get('p50')} / {lat.get('p90')} / "
          f"{lat.get('p99')} / {lat.get('p99.9')} / {res.get('latency_max_ms')} |",
          f"| backlog worked off after the load stopped | {res['drain_s']} s |",
          f"| stop after SIGTERM | {res['stop_after_sigterm_s']} s, exit {res['exit_code']} |",
          "", "RSS is the daemon's plus its child processes' (the MCAP writer). Latency percentiles over the whole run are bin upper edges of a log histogram (20 bins per "
          "decade, about 12 % resolution); max is exact.", "",
          "| check | ok | measured |", "|---|---|---|"]
    L += [f"| {c['check']} | {'yes' if c['ok'] else '**NO**'} | {c['measured']} |" for c in res["checks"]]
    L += ["", "| t s | RSS MiB | CPU % | writer CPU % | sent/s | sent | processed | lat p50 ms | lat p99 ms | lat max ms |",
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    step = max(1, len(samples) // 24)
    for s in samples[::step] + ([samples[-1]] if (len(samples) - 1) % step else []):
        L.append(f"| {s['t_s']} | {s['rss_mib']} | {s['cpu_pct']} | {s['writer_cpu_pct']} | {s['sent_per_s']} | {s['sent']} | "
                 f"{s['processed']} | {s['lat_p50_ms']} | {s['lat_p99_ms']} | {s['lat_max_ms']} |")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
