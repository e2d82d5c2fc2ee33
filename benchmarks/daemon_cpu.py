"""Where the daemon's CPU goes at a low, steady rate (the VM soak's settings), on the host.

    python benchmarks/daemon_cpu.py --rate 100 --tick-hz 10 --seconds 60
    python benchmarks/daemon_cpu.py --rate 100 --tick-hz 10 --seconds 60 --profile-writer out/writer.prof
    python benchmarks/daemon_cpu.py --rate 100 --tick-hz 10 --seconds 60 --py-spy out/daemon.txt

The real daemon (:class:`canest.daemon.loop.Daemon` on ``config/demo-ev.toml``, its reader thread, the
frame path, the tick thread, the MCAP shipper thread, the gateway, the forked MCAP writer process)
reads one python-can ``virtual`` bus; a sender thread in the same process puts the simulated drive
``recordings/mixed_light`` on it at ``--rate`` frames/s (as ``benchmarks/soak.py`` does on vcan:
below the drive's own 762 frames/s, ``[dbc] timeout_cycles`` is stretched by the same factor, and
``--tick-hz`` overrides ``[daemon] tick_hz``). After ``--warmup`` s it measures, over ``--seconds``:

- CPU (user + system, /proc) of each of the daemon's threads (not the sender's) and of the writer
  process, as % of one core and µs per frame;
- the writer's records handled and the daemon's queue (``log_pending``/``log_behind``) at the end;
- RSS of the daemon process and of the writer at the start and the end of the window;
- time in the cyclic garbage collector per generation: the daemon process in the window, the
  writer over its whole life.

``--profile-writer FILE``: cProfile of the writer process (its whole life; the stats are dumped when
it finishes the file). ``--py-spy FILE``: ``py-spy record`` of the daemon process (all threads,
``--format raw``, collapsed stacks) over the window; the sender thread is in it too.
``--profile-main FILE``: cProfile of the daemon's main loop (the frame path and its housekeeping).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402
from _traffic import load_frames  # noqa: E402  (benchmarks/_traffic.py)


def config(speed: float, tick_hz: float, tmp: Path):
    from canest.config import load_config

    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    m = loaded.model
    upd = {"daemon": m.daemon.model_copy(update={"tick_hz": tick_hz, "min_free_mb": 0,
                                                   "status_file": str(tmp / "status.json")})}
    if speed < 1.0:
        upd["dbc"] = m.dbc.model_copy(update={"timeout_cycles": m.dbc.timeout_cycles / speed})
    return dataclasses.replace(loaded, model=m.model_copy(update=upd))


def cpu_s(path: str) -> float:
    try:
        f = Path(path).read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def rss_mib(pid: int) -> float:
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def threads_cpu(skip: set) -> dict:
    out = {}
    for th in threading.enumerate():
        if th.native_id is None or th.name in skip:
            continue
        name = th.name if th is not threading.main_thread() else "bench-main"
        out[name] = out.get(name, 0.0) + cpu_s(f"/proc/self/task/{th.native_id}/stat")
    return out


def gc_timer() -> dict:
    """Install a gc callback summing the collector's wall time per generation (in this process)."""
    import gc
    acc = {"s": [0.0, 0.0, 0.0], "n": [0, 0, 0]}
    t = [0.0]

    def cb(phase, info):
        if phase == "start":
            t[0] = time.perf_counter()
        else:
            g = info["generation"]
            acc["s"][g] += time.perf_counter() - t[0]
            acc["n"][g] += 1
    gc.callbacks.append(cb)
    return acc


def run(rate: float, tick_hz: float, seconds: float, warmup: float, profile_writer=None, py_spy=None,
        profile_main=None, ship_interval=None) -> dict:
    import can

    import canest.daemon.writer as lw
    from canest.daemon.loop import Daemon

    frames = load_frames()
    natural = len(frames) / (frames[-1][0] - frames[0][0])
    speed = rate / natural
    if profile_writer:
        orig = lw.writer_process

        def profiled(*a, **k):
            import cProfile
            pr = cProfile.Profile()
            pr.enable()
            try:
                orig(*a, **k)
            finally:
                pr.disable()
                pr.dump_stats(profile_writer)
        lw.writer_process = profiled
    tmp = Path(tempfile.mkdtemp(prefix="canest-cpu-"))
    # time in the cyclic garbage collector, per generation, in the writer process (written to a
    # file when it finishes) and in the daemon process
    gc_file = tmp / "writer-gc.json"
    orig_w = lw.writer_process

    def gc_timed(*a, **k):
        g = gc_timer()
        try:
            orig_w(*a, **k)
        finally:
            gc_file.write_text(json.dumps(g))
    lw.writer_process = gc_timed
    daemon_gc = gc_timer()
    if ship_interval:
        defaults = list(lw.ProcessSink.__init__.__defaults__)
        defaults[-1] = ship_interval
        lw.ProcessSink.__init__.__defaults__ = tuple(defaults)
    loaded = config(speed, tick_hz, tmp)
    ch = f"soak-{uuid.uuid4().hex[:6]}"
    d = Daemon(loaded, "virtual", [ch], tmp / "logs")
    def main_loop():
        if not profile_main:
            return d.run()
        import cProfile
        pr = cProfile.Profile()
        pr.enable()
        try:
            d.run()
        finally:
            pr.disable()
            pr.dump_stats(profile_main)
    th = threading.Thread(target=main_loop, name="daemon-main", daemon=True)
    th.start()
    while not d.links or any(lk.state != "up" for lk in d.links.values()):
        time.sleep(0.01)
    stop = threading.Event()
    sent = [0]

    def sender():
        bus = can.Bus(interface="virtual", channel=ch)
        msgs = [can.Message(arbitration_id=a, data=dd, is_extended_id=False) for _t, a, dd in frames]
        t0 = time.monotonic()
        i = 0
        while not stop.is_set():
            due = int((time.monotonic() - t0) * rate)
            while sent[0] < due:
                bus.send(msgs[i])
                i = (i + 1) % len(msgs)
                sent[0] += 1
            time.sleep(0.002)
        bus.shutdown()

    st = threading.Thread(target=sender, name="bench-sender", daemon=True)
    st.start()
    time.sleep(warmup)
    skip = {"bench-sender", "bench-main"}
    c0, w0, f0 = threads_cpu(skip), cpu_s(f"/proc/{d.out.pid}/stat"), d.frames
    r0 = (rss_mib(os.getpid()), rss_mib(d.out.pid))
    wr0 = d.out._written.value
    g0 = json.loads(json.dumps(daemon_gc))
    spy = None
    if py_spy:
        spy = subprocess.Popen([str(Path(sys.executable).with_name("py-spy")), "record", "-p", str(os.getpid()), "-d", str(int(seconds)), "-r", "200",
                                "--format", "raw", "-o", str(py_spy), "--threads", "--nonblocking"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    time.sleep(seconds)
    el = time.monotonic() - t0
    c1, w1, f1 = threads_cpu(skip), cpu_s(f"/proc/{d.out.pid}/stat"), d.frames
    r1 = (rss_mib(os.getpid()), rss_mib(d.out.pid))
    wr1 = d.out._written.value
    pending, behind = d.out.pending, d.out.behind
    if spy is not None:
        spy.wait(timeout=seconds + 60)
    stop.set()
    st.join(5)
    d.request_stop()
    th.join(20)
    g1 = json.loads(json.dumps(daemon_gc))
    n = max(f1 - f0, 1)
    try:
        wgc = json.loads(gc_file.read_text())   # the writer's whole life
    except (OSError, ValueError):
        wgc = None
    per = {k: c1[k] - c0.get(k, 0.0) for k in c1}
    per = {k: v for k, v in sorted(per.items(), key=lambda kv: -kv[1])}
    dcpu = sum(per.values())
    wcpu = w1 - w0
    shutil.rmtree(tmp, ignore_errors=True)
    return {
        "machine": _machine.machine(), "rate": rate, "tick_hz": tick_hz, "seconds": round(el, 1),
        "frames": f1 - f0, "fps": round((f1 - f0) / el, 1),
        "daemon_cpu_pct": round(100 * dcpu / el, 2), "daemon_us_per_frame": round(1e6 * dcpu / n, 1),
        "threads_cpu_pct": {k: round(100 * v / el, 2) for k, v in per.items()},
        "writer_cpu_pct": round(100 * wcpu / el, 2), "writer_us_per_frame": round(1e6 * wcpu / n, 1),
        "writer_records": wr1 - wr0, "log_pending_end": pending, "log_behind_end": behind,
        "rss_daemon_mib": [round(r0[0], 1), round(r1[0], 1)], "rss_writer_mib": [round(r0[1], 1), round(r1[1], 1)],
        "daemon_gc_ms_per_s": [round(1e3 * (b - a) / el, 3) for a, b in zip(g0["s"], g1["s"])],
        "daemon_gc_collections": [b - a for a, b in zip(g0["n"], g1["n"])],
        "writer_gc_s_total": [round(x, 4) for x in wgc["s"]] if wgc else None,
        "writer_gc_collections_total": wgc["n"] if wgc else None,
        "log_dropped": d.out.dropped, "ticks": d.pipe.chain.steps, "ticks_skipped": d.ticker.skipped,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--tick-hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--warmup", type=float, default=10.0)
    ap.add_argument("--profile-writer", type=Path)
    ap.add_argument("--py-spy", type=Path)
    ap.add_argument("--profile-main", type=Path, help="cProfile of the daemon's main loop (its thread only)")
    ap.add_argument("--ship-interval", type=float, help="ProcessSink ship_interval_s (default: its own)")
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args()
    res = run(a.rate, a.tick_hz, a.seconds, a.warmup,
              str(a.profile_writer.resolve()) if a.profile_writer else None, a.py_spy,
              str(a.profile_main) if a.profile_main else None, a.ship_interval)
    print(json.dumps(res, indent=1))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
