"""Latency and load of ``canest run``: frame in → estimate out on the bus, and frames dropped.

Two modes (figures in the README and docs/gateway.md say which machine each comes from):

``--mode virtual`` (the host): the real daemon (:class:`canest.daemon.Daemon`: one reader thread
per bus, the frame path, the estimator chain on its tick thread, the MCAP writer process, the
gateway sending on the first bus) fed through python-can's ``virtual`` interface from a sender
thread (each message ID on a fixed bus of the four; the message put into the receivers' queues as
``VirtualBus.send`` does, without its deepcopy: ``--slow-send`` keeps it), at each ``--rates``
total frames/s for ``--seconds``. Reported per rate:

- frames sent, processed, the backlog 3 s after the sender stopped, the sustained frames/s;
- per-frame latency: from the frame's receive timestamp (set by the bus) to its decoded sample
  being visible on the signal bus (the end of ``LivePipeline.process``), p50/p99/max;
- frame → CAN output latency: for every output frame sent right after a tick, from the receive
  timestamp of the frame that made the tick due to the return of ``bus.send``, p50/p99/max;
- CPU per frame of the daemon's own threads (not the sender's) and of the writer process.

``--mode vcan`` (the VM; needs SocketCAN): a sender *process* paces frames on vcan0..vcan3 at
``--rates``; first a bare python-can receive loop (``bus.recv()`` on four buses, one thread each,
counting), then ``canest run``'s daemon on the same traffic. Reported: frames received and CPU
seconds per frame of each, and canest's throughput as a ratio to the bare loop
(bare CPU per frame / canest CPU per frame), plus canest's latencies as above.

    python benchmarks/latency.py --mode virtual --rates 1000,8000,32000 --seconds 5
    scripts/vcan-vm.sh -- python benchmarks/latency.py --mode vcan --rates 500,1000 --seconds 5

``--profile out.prof`` runs cProfile over the daemon's main loop (the first rate only).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)


def machine() -> str:
    return _machine.machine()


def frames_pool(n=20000):
    from canest.io.sources import iter_recording
    out = []
    for res in iter_recording(ROOT / "recordings" / "mixed_light.log.gz"):
        b = res.batch
        for i in range(len(b)):
            out.append((int(b.arbitration_id[i]), bytes(b.data[i, :int(b.dlc[i])])))
            if len(out) >= n:
                return out
    return out


SWITCH_INTERVAL = None  # --switch-interval: daemon.gil_switch_interval_s (None: the default)


def config(tmp: Path, tx: bool = True, signals: bool = True):
    from canest.config import load_config
    body = (ROOT / "config" / "demo-ev.toml").read_text().replace(
        'files = ["../dbc/vehicle.dbc"]', f'files = ["{ROOT / "dbc" / "vehicle.dbc"}"]')
    body += (f'\n[gateway]\ndbc = "{ROOT / "dbc" / "canest.dbc"}"\nenabled = {str(tx).lower()}\n'
             f'listen_only = {str(not tx).lower()}\n[daemon]\nstatus_interval_s = 1.0\nmin_free_mb = 0\n'
             f'write_signals = {str(signals).lower()}\n')
    if SWITCH_INTERVAL is not None:
        body += f'gil_switch_interval_s = {SWITCH_INTERVAL}\n'
    p = tmp / "bench.toml"
    p.write_text(body)
    return load_config(p)


FAST_SEND = True  # --slow-send: python-can's VirtualBus.send (a deepcopy per message and receiver)


def virtual_send(bus, msg) -> None:
    """What python-can's ``VirtualBus.send`` does — a new message with the send time as its
    timestamp, put into every other receiver's queue of the channel — without its ``deepcopy``
    (≈ 25 µs of the shared GIL per frame: the sender shares the daemon's process)."""
    import can
    t = time.time()
    for q in bus.channel:
        if q is bus.queue:
            continue
        m = object.__new__(can.Message)
        m.timestamp, m.arbitration_id, m.is_extended_id = t, msg.arbitration_id, msg.is_extended_id
        m.is_remote_frame = m.is_error_frame = m.is_fd = m.bitrate_switch = m.error_state_indicator = False
        m.channel, m.dlc, m.data, m.is_rx = bus.channel_id, msg.dlc, msg.data, True
        q.put(m)


def bus_of(cid: int) -> int:
    """Each message on one of the four buses, as on a vehicle (its counter stays consecutive)."""
    return (cid * 2654435761 >> 7) % 4


def pct(xs):
    if not len(xs):
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    a = np.asarray(xs) * 1e3
    return {"p50_ms": round(float(np.percentile(a, 50)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3), "n": int(len(a))}


class Instrumented:
    """Wraps a daemon's pipeline to time every frame and every CAN output frame."""

    def __init__(self, daemon):
        self.d = daemon
        self.per_frame = []
        self.to_output = []

    def install(self):
        pipe = self.d.pipe
        orig = pipe.process
        lat = self.per_frame

        def process(fr):
            df = orig(fr)
            lat.append(time.time() - fr.timestamp)
            return df
        pipe.process = process
        self.d.gateway.on_sent.append(self._sent)

    def _sent(self, om, data, now):
        # sent right after a tick (on the tick thread): from the receive time of the frame that
        # made the tick due; the gateway's timer thread (no new tick) is not counted
        if threading.current_thread().name == "canest-ticks":
            t_in = self.d.ticker.t_frame
            if t_in is not None:
                self.to_output.append(time.time() - t_in)


def thread_cpu(tids) -> dict:
    """CPU seconds (user + system) of these OS threads of this process, from /proc, per thread."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in tids:
        try:
            f = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
            out[tid] = (int(f[11]) + int(f[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return out


def cpu_delta(a: dict, b: dict) -> float:
    """CPU seconds between two :func:`thread_cpu` readings, over the threads in both."""
    return sum(b[t] - a[t] for t in a if t in b)


def process_cpu(pid) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def daemon_tids(d, main_tid):
    """The daemon's own threads: main loop, readers, tick worker, MCAP shipper, gateway timer."""
    ths = [l._thread for l in d.links.values()] + [d.ticker._thread, d.out._thread]
    if d.gateway is not None and d.gateway._thread is not None:
        ths.append(d.gateway._thread)
    return [main_tid] + [t.native_id for t in ths if t.native_id is not None]


ESTIMATORS = None  # None: the default chain; []: no estimators (--no-estimators)


def run_daemon_thread(loaded, interface, channels, out_dir, seconds, profile=None):
    from canest.daemon import Daemon
    d = Daemon(loaded, interface, channels, out_dir, estimators=ESTIMATORS)
    inst = {}
    orig_setup = d._setup_gateway

    def setup():
        orig_setup()
        inst["i"] = Instrumented(d)
        inst["i"].install()
    d._setup_gateway = setup
    result = {}

    def target():
        result["main_tid"] = threading.get_native_id()
        t_cpu = time.thread_time()
        if profile:
            import cProfile
            pr = cProfile.Profile()
            pr.enable()
        d.run(duration=seconds)
        if profile:
            pr.disable()
            pr.dump_stats(profile)
        result["main_cpu_s"] = time.thread_time() - t_cpu
    th = threading.Thread(target=target, name="daemon-main")
    th.start()
    while "i" not in inst or any(l.state != "up" for l in d.links.values()) or len(d.links) < len(channels):
        time.sleep(0.01)
    return d, th, inst, result


# ---- host: python-can virtual ------------------------------------------------------------------
def bench_virtual(rate, seconds, profile=None, tx=True, signals=True):
    import tempfile

    import can
    pool = frames_pool()
    tag = uuid.uuid4().hex[:6]
    channels = [f"b{i}-{tag}" for i in range(4)]
    with tempfile.TemporaryDirectory() as tmp:
        loaded = config(Path(tmp), tx=tx, signals=signals)
        d, th, inst, result = run_daemon_thread(loaded, "virtual", channels, Path(tmp) / "logs", seconds + 60.0,  # stopped by request_stop; the duration is only a guard (start-up can take seconds)
                                                profile=profile)
        senders = [can.Bus(interface="virtual", channel=c) for c in channels]
        msgs = [(senders[bus_of(cid)], can.Message(arbitration_id=cid, data=data, is_extended_id=False))
                for cid, data in pool]
        send = virtual_send if FAST_SEND else (lambda b, m: b.send(m))
        sent = 0
        tids = daemon_tids(d, result["main_tid"])
        t0 = time.monotonic()
        cpu0 = time.process_time()
        dcpu0, wcpu0 = thread_cpu(tids), process_cpu(d.out.pid)
        k = 0
        while True:
            el = time.monotonic() - t0
            if el >= seconds:
                break
            due = int(el * rate)
            while sent < due:  # paced in 0.5 ms steps; each message on its own bus
                b, m = msgs[k % len(msgs)]
                send(b, m)
                k += 1
                sent += 1
            time.sleep(0.0005)
        t_send = time.monotonic() - t0
        deadline = time.monotonic() + 3.0
        while d.frames < sent and time.monotonic() < deadline:
            time.sleep(0.01)
        t_done = time.monotonic() - t0
        processed = d.frames
        dcpu, wcpu = cpu_delta(dcpu0, thread_cpu(tids)), process_cpu(d.out.pid) - wcpu0
        log_queue = d.out.pending  # MCAP records not yet shipped to the writer process
        d.request_stop()
        th.join(10)
        log_dropped = d.out.dropped
        for s in senders:
            s.shutdown()
        cpu = time.process_time() - cpu0
    i = inst["i"]
    skip = int(0.5 * rate)  # leave out the first half second (start-up)
    return {"rate_target": rate, "sent": sent, "send_rate": round(sent / t_send), "processed": processed,
            "dropped": sent - processed, "sustained_fps": round(processed / max(t_done, 1e-9)),
            "catch_up_s": round(t_done - t_send, 3), "per_frame": pct(i.per_frame[skip:]),
            "frame_to_can_out": pct(i.to_output[int(0.5 * 100):]), "log_queue_at_end": log_queue,
            "log_dropped": log_dropped, "ticks_skipped": d.ticker.skipped, "process_cpu_s": round(cpu, 2),
            "cpu_per_frame_us": round(cpu / max(processed, 1) * 1e6, 1),
            # the daemon's own threads (not the sender thread): frames/s one core sustains
            "daemon_cpu_per_frame_us": round(dcpu / max(processed, 1) * 1e6, 1),
            "daemon_capacity_fps_one_core": round(processed / dcpu) if dcpu > 0 else None,
            "writer_process_cpu_per_frame_us": round(wcpu / max(processed, 1) * 1e6, 1)}


# ---- VM: real vcan -------------------------------------------------------------------------------
def _sender(channels, rate, seconds, pool, start_evt, out_q):
    import can
    buses = [can.Bus(interface="socketcan", channel=c) for c in channels]
    start_evt.wait()
    sent = 0
    t0 = time.monotonic()
    k = 0
    while True:
        el = time.monotonic() - t0
        if el >= seconds:
            break
        due = int(el * rate)
        while sent < due:
            cid, data = pool[k % len(pool)]
            try:
                buses[k % len(buses)].send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
                sent += 1
            except can.CanError:
                time.sleep(0.0005)
            k += 1
        time.sleep(0.0005)
    out_q.put((sent, time.monotonic() - t0))
    for b in buses:
        b.shutdown()


def bare_receive(channels, rate, seconds, pool):
    import can
    buses = [can.Bus(interface="socketcan", channel=c) for c in channels]
    counts = [0] * len(buses)
    stop = threading.Event()

    def rx(i):
        b = buses[i]
        while not stop.is_set():
            if b.recv(0.1) is not None:
                counts[i] += 1
    ths = [threading.Thread(target=rx, args=(i,)) for i in range(len(buses))]
    for t in ths:
        t.start()
    ctx = mp.get_context("fork")
    ev, q = ctx.Event(), ctx.Queue()
    p = ctx.Process(target=_sender, args=(channels, rate, seconds, pool, ev, q))
    p.start()
    time.sleep(0.3)
    cpu0 = time.process_time()
    ev.set()
    sent, t_send = q.get()
    time.sleep(1.0)
    stop.set()
    for t in ths:
        t.join()
    cpu = time.process_time() - cpu0
    p.join()
    for b in buses:
        b.shutdown()
    n = sum(counts)
    return {"sent": sent, "send_rate": round(sent / t_send), "received": n, "dropped": sent - n,
            "cpu_s": round(cpu, 2), "cpu_per_frame_us": round(cpu / max(n, 1) * 1e6, 1)}


def canest_receive(channels, rate, seconds, pool, signals=True):
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        loaded = config(Path(tmp), signals=signals)
        d, th, inst, _ = run_daemon_thread(loaded, "socketcan", channels, Path(tmp) / "logs", seconds + 30)
        ctx = mp.get_context("fork")
        ev, q = ctx.Event(), ctx.Queue()
        p = ctx.Process(target=_sender, args=(channels, rate, seconds, pool, ev, q))
        p.start()
        time.sleep(0.3)
        cpu0, wcpu0 = time.process_time(), process_cpu(d.out.pid)
        ev.set()
        sent, t_send = q.get()
        deadline = time.monotonic() + 10
        while d.frames < sent and time.monotonic() < deadline:
            time.sleep(0.05)
        processed = d.frames
        # canest's CPU includes its MCAP writer process
        cpu = time.process_time() - cpu0 + process_cpu(d.out.pid) - wcpu0
        d.request_stop()
        th.join(10)
        p.join()
    i = inst["i"]
    return {"sent": sent, "send_rate": round(sent / t_send), "received": processed, "dropped": sent - processed,
            "cpu_s": round(cpu, 2), "cpu_per_frame_us": round(cpu / max(processed, 1) * 1e6, 1),
            "per_frame": pct(i.per_frame[int(0.5 * rate):]), "frame_to_can_out": pct(i.to_output[50:])}


def bench_vcan(rate, seconds, signals=True):
    channels = ["vcan0", "vcan1", "vcan2", "vcan3"]
    pool = frames_pool(5000)
    bare = bare_receive(channels, rate, seconds, pool)
    ce = canest_receive(channels, rate, seconds, pool, signals=signals)
    ratio = bare["cpu_per_frame_us"] / ce["cpu_per_frame_us"] if ce["cpu_per_frame_us"] else None
    return {"rate_target": rate, "bare_python_can": bare, "canest": ce,
            "canest_throughput_vs_bare": round(ratio, 3) if ratio else None}


def _lat(d) -> str:
    return "—" if d["p50_ms"] is None else f"{d['p50_ms']:.2f} / {d['p99_ms']:.1f} / {d['max_ms']:.0f}"


def markdown(out) -> str:
    """The results as markdown table rows (the docs' tables)."""
    rows = []
    for r in out["results"]:
        if out["mode"] == "virtual":
            rows.append(f"| {r['rate_target']:,} | {r['sent']:,} ({r['send_rate']:,}/s) | {r['processed']:,} "
                        f"| {r['sent'] - r['processed']:,} | {r['sustained_fps']:,} | {r['catch_up_s']:.2f} "
                        f"| {_lat(r['per_frame'])} | {_lat(r['frame_to_can_out'])} | {r['daemon_cpu_per_frame_us']:.0f} "
                        f"| {r['writer_process_cpu_per_frame_us']:.0f} | {r['log_queue_at_end']:,} / {r['log_dropped']:,} "
                        f"| {r['ticks_skipped']} |")
        else:
            b, c = r["bare_python_can"], r["canest"]
            rows.append(f"| {r['rate_target']:,} | {b['received']:,} of {b['sent']:,} ({b['send_rate']}/s), "
                        f"{b['cpu_per_frame_us'] / 1e3:.2f} ms | {c['received']:,} of {c['sent']:,} "
                        f"({c['send_rate']}/s), {c['cpu_per_frame_us'] / 1e3:.2f} ms "
                        f"| {r['canest_throughput_vs_bare']} | {_lat(c['per_frame'])} | {_lat(c['frame_to_can_out'])} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=["virtual", "vcan"], default="virtual")
    ap.add_argument("--rates", default="1000,8000,32000", help="total frames/s over the four buses")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--profile", default=None, help="cProfile output of the daemon main loop (first rate)")
    ap.add_argument("--no-signals", action="store_true", help="daemon.write_signals = false (log raw frames only)")
    ap.add_argument("--no-estimators", action="store_true", help="run the daemon without the estimator chain "
                    "(decode, signal bus, MCAP, gateway only)")
    ap.add_argument("--slow-send", action="store_true",
                    help="host sender: python-can's VirtualBus.send (deepcopy per message) instead of "
                    "the same without the copy")
    ap.add_argument("--switch-interval", type=float, default=None,
                    help="daemon.gil_switch_interval_s (default: the config default)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    import logging
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("canest.daemon").setLevel(logging.WARNING)
    rates = [int(float(r)) for r in args.rates.split(",")]
    global ESTIMATORS, SWITCH_INTERVAL, FAST_SEND
    FAST_SEND = not args.slow_send
    SWITCH_INTERVAL = args.switch_interval
    if args.no_estimators:
        ESTIMATORS = []
    out = {"machine": machine(), "mode": args.mode, "seconds": args.seconds,
           "write_signals": not args.no_signals, "estimators": not args.no_estimators, "results": []}
    for k, r in enumerate(rates):
        res = bench_virtual(r, args.seconds, profile=args.profile if k == 0 else None,
                            signals=not args.no_signals) if args.mode == "virtual" \
            else bench_vcan(r, args.seconds, signals=not args.no_signals)
        out["results"].append(res)
        print(json.dumps(res), flush=True)
    print(f"machine: {out['machine']}; load average {os.getloadavg()[0]:.1f} at the end")
    print(markdown(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
