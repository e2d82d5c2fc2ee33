"""Latency and load of ``canest run``: frame in → estimate out on the bus, and frames dropped.

Three modes (figures in docs/performance.md say which machine each comes from):

``--mode loopback`` (the host): the real daemon (:class:`canest.daemon.loop.Daemon`: the frame
path polling the four buses, the estimator chain on its tick thread, the MCAP writer process, the
gateway sending on the first bus) fed through canest's in-process ``canest_loopback`` interface
(pollable, like a socket) from a sender thread (each message ID on a fixed bus of the four), at
each ``--rates`` total frames/s for ``--seconds``. ``--mode virtual``: the same through
python-can's ``virtual`` interface, which the daemon reads with a reader thread per bus (the
message put into the receivers' queues as ``VirtualBus.send`` does, without its deepcopy:
``--slow-send`` keeps it). Reported per rate:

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

    python benchmarks/latency.py --mode loopback --rates 1000,8000,32000 --seconds 5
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


class Stages:
    """``--stages``: where a frame's latency goes, per stage, and what the slow frames coincide with.

    Per frame (keyed by its receive timestamp): receive time → in the inbox (the virtual bus's tee
    on the sending thread, or a reader thread's batch) → taken by the frame path → processing
    starts → processed; a histogram (p50/p90/p99/max) of each stage. Also: how many items the
    frame path takes per wake-up, the gc pauses by generation, the estimator ticks, the MCAP
    shipments and the status work timed, the share of slow frames (> ``slow_ms``) whose wait
    overlaps each of them, and each thread's CPU and run-queue wait (``/proc/self/task/*/schedstat``:
    time runnable but not on a CPU). The bookkeeping itself costs a few µs per frame.
    """

    def __init__(self, slow_ms: float = 1.0):
        self.slow_ms = slow_ms
        self.put, self.get, self.start, self.end = {}, {}, {}, {}
        self.wakes = []
        self.acts = {"tick": [], "mcap_ship": [], "gc": [], "status": []}
        self._gc_t = None
        self._undo = []
        self.sched0, self.sched1, self.names = {}, {}, {}

    def _timed(self, obj, name, key):
        f = getattr(obj, name)
        acts = self.acts[key]

        def timed(*a, **k):
            t0 = time.time()
            try:
                return f(*a, **k)
            finally:
                acts.append((t0, time.time()))
        setattr(obj, name, timed)
        self._undo.append((obj, name, f))

    def _gc(self, phase, info):
        if phase == "start":
            self._gc_t = (time.time(), info["generation"])
        elif self._gc_t is not None:
            self.acts["gc"].append((self._gc_t[0], time.time(), self._gc_t[1]))

    def install_classes(self):
        import gc

        from canest import pipeline
        from canest.daemon import status
        from canest.io import live as link
        from canest.daemon import writer as logwriter
        from canest.frame import Frame
        put_t = self.put

        orig_put = link.Hub.put

        def hub_put(hub, item):
            t = time.time()
            if type(item) is list:
                for f in item:
                    put_t[f.timestamp] = t
            elif type(item) is Frame:
                put_t[item.timestamp] = t
            orig_put(hub, item)
        link.Hub.put = hub_put
        self._undo.append((link.Hub, "put", orig_put))
        self._timed(pipeline.LivePipeline, "step", "tick")
        self._timed(logwriter.ProcessSink, "ship", "mcap_ship")
        self._timed(status, "publish_status", "status")
        gc.callbacks.append(self._gc)

    def install_daemon(self, d):
        """Before ``d.run``: time what the frame path takes off the inbox, per wake-up."""
        from canest.frame import Frame
        get_t, wakes = self.get, self.wakes
        q = d.inbox

        class Inbox:
            def _mark(self, item, first):
                t = time.time()
                if type(item) is list:
                    for f in item:
                        get_t[f.timestamp] = t
                elif type(item) is Frame:
                    get_t[item.timestamp] = t
                if first:
                    wakes.append(0)
                if wakes:
                    wakes[-1] += len(item) if type(item) is list else 1
                return item

            def get(self, block=True, timeout=None):
                return self._mark(q.get(block, timeout), True)

            def get_nowait(self):
                return self._mark(q.get_nowait(), False)

            def put(self, item):
                q.put(item)

            def qsize(self):
                return q.qsize()
        d.inbox = Inbox()

    def install_pipe(self, pipe):
        start, end = self.start, self.end
        orig = pipe.process

        def process(fr):
            start[fr.timestamp] = time.time()
            df = orig(fr)
            end[fr.timestamp] = time.time()
            return df
        pipe.process = process

    def sample_threads(self, first: bool):
        for t in threading.enumerate():
            if t.native_id:
                self.names[t.native_id] = t.name
        for tid in os.listdir("/proc/self/task"):
            try:
                ex, wait, n = map(int, Path(f"/proc/self/task/{tid}/schedstat").read_text().split())
            except (OSError, ValueError):
                continue
            (self.sched0 if first else self.sched1)[int(tid)] = (ex, wait, n)
            if first:
                self.sched1[int(tid)] = (ex, wait, n)

    def uninstall(self):
        import gc
        for obj, name, f in self._undo:
            setattr(obj, name, f)
        if self._gc in gc.callbacks:
            gc.callbacks.remove(self._gc)

    def report(self, skip_s: float = 0.5) -> dict:
        ts = sorted(self.end)
        if not ts:
            return {}
        t_lo = ts[0] + skip_s
        ts = np.array([t for t in ts if t >= t_lo])
        out = {"stages_ms": {}}
        rec = {"receive": None, "inbox": self.put, "taken": self.get, "start": self.start, "processed": self.end}
        names = list(rec)
        for a, b in zip(names, names[1:]):
            ra, rb = rec[a], rec[b]
            x = np.array([rb[t] - (t if ra is None else ra[t]) for t in ts
                          if t in rb and (ra is None or t in ra)]) * 1e3
            if len(x):
                out["stages_ms"][f"{a}→{b}"] = {k: round(float(v), 3) for k, v in (
                    ("p50", np.percentile(x, 50)), ("p90", np.percentile(x, 90)),
                    ("p99", np.percentile(x, 99)), ("max", x.max()))}
        done = np.array([self.end[t] for t in ts])
        lat = (done - ts) * 1e3
        slow = lat > self.slow_ms
        out["slow_ms"] = self.slow_ms
        out["slow_share"] = round(float(slow.mean()), 4)
        w = np.array(self.wakes[len(self.wakes) // 16:] or [0])
        out["items_per_wakeup"] = {"mean": round(float(w.mean()), 2), "p99": float(np.percentile(w, 99))}
        span = float(done[-1] - ts[0]) if len(ts) else 1.0
        s0, s1 = ts[slow], done[slow]
        out["activities"] = {}
        for k, iv in self.acts.items():
            iv = [x for x in iv if x[1] >= ts[0]]
            if not iv:
                continue
            a = np.array([x[:2] for x in iv])
            dur = (a[:, 1] - a[:, 0]) * 1e3
            ov = np.zeros(len(s0), bool)
            for i in range(0, len(s0), 1000):
                ov[i:i + 1000] = ((a[None, :, 0] < s1[i:i + 1000, None]) & (a[None, :, 1] > s0[i:i + 1000, None])).any(1)
            rec_k = {"n": len(a), "p50_ms": round(float(np.percentile(dur, 50)), 3),
                     "p99_ms": round(float(np.percentile(dur, 99)), 3), "max_ms": round(float(dur.max()), 2),
                     "busy_share": round(float(dur.sum() / 1e3 / span), 4),
                     "slow_frames_overlapping": round(float(ov.mean()) if len(ov) else 0.0, 3)}
            if k == "gc":
                rec_k["by_generation"] = {g: sum(1 for x in iv if x[2] == g) for g in (0, 1, 2)}
            out["activities"][k] = rec_k
        thr = {}
        for tid, (ex1, w1, n1) in self.sched1.items():
            ex0, w0, n0 = self.sched0.get(tid, (ex1, w1, n1))
            if ex1 - ex0 > 2e7:
                thr[self.names.get(tid, str(tid))] = {"cpu_s": round((ex1 - ex0) / 1e9, 3),
                                                      "runqueue_wait_s": round((w1 - w0) / 1e9, 3),
                                                      "switch_ins": n1 - n0}
        out["threads"] = thr
        return out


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
RT_PRIORITY = 0    # --rt-priority: the daemon's frame path at SCHED_FIFO (0: normal scheduling)
SENDER_RT = False  # --sender-rt: the sender thread at SCHED_FIFO too (rt_priority - 1)


def run_daemon_thread(loaded, interface, channels, out_dir, seconds, profile=None, stages=None):
    from canest.daemon.loop import Daemon
    d = Daemon(loaded, interface, channels, out_dir, estimators=ESTIMATORS, rt_priority=RT_PRIORITY)
    if stages is not None:
        stages.install_daemon(d)
    inst = {}
    orig_attach = d._attach_gateway   # the pipeline and the gateway both exist from here

    def attach():
        orig_attach()
        inst["i"] = Instrumented(d)
        inst["i"].install()
        if stages is not None:
            stages.install_pipe(d.pipe)
    d._attach_gateway = attach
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


# ---- host: in-process buses (canest_loopback, python-can virtual) ---------------------------------
def bench_virtual(rate, seconds, profile=None, tx=True, signals=True, stages=False, interface="virtual"):
    import tempfile

    import can
    pool = frames_pool()
    load0 = os.getloadavg()[0]
    tag = uuid.uuid4().hex[:6]
    channels = [f"b{i}-{tag}" for i in range(4)]
    with tempfile.TemporaryDirectory() as tmp:
        loaded = config(Path(tmp), tx=tx, signals=signals)
        st = Stages() if stages else None
        if st is not None:
            st.install_classes()
        d, th, inst, result = run_daemon_thread(loaded, interface, channels, Path(tmp) / "logs", seconds + 60.0,  # stopped by request_stop; the duration is only a guard (start-up can take seconds)
                                                profile=profile, stages=st)
        senders = [can.Bus(interface=interface, channel=c) for c in channels]
        msgs = [(senders[bus_of(cid)], can.Message(arbitration_id=cid, data=data, is_extended_id=False))
                for cid, data in pool]
        send = virtual_send if FAST_SEND and interface == "virtual" else (lambda b, m: b.send(m))
        if SENDER_RT:  # the sender stands for the bus: a preempted sender holding the GIL stalls the daemon too
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, RT_PRIORITY - 1)))
        # the sender's messages are the benchmark's, not the daemon's: out of the cyclic collector
        # (as the daemon does with what it loads at start), or its full passes would walk them
        import gc
        gc.freeze()
        sent = 0
        tids = daemon_tids(d, result["main_tid"])
        if st is not None:
            st.sample_threads(first=True)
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
        if SENDER_RT:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if st is not None:
            st.sample_threads(first=False)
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
    extra = {}
    if st is not None:
        st.uninstall()
        extra["stages"] = st.report()
    return extra | {"load_avg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)], "rate_target": rate, "sent": sent, "send_rate": round(sent / t_send), "processed": processed,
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
        if out["mode"] in ("loopback", "virtual"):
            rows.append(f"| {r['rate_target']:,} | {r['sent']:,} ({r['send_rate']:,}/s) | {r['processed']:,} "
                        f"| {r['sent'] - r['processed']:,} | {r['sustained_fps']:,} | {r['catch_up_s']:.2f} "
                        f"| {_lat(r['per_frame'])} | {_lat(r['frame_to_can_out'])} | {r['daemon_cpu_per_frame_us']:.0f} "
                        f"| {r['writer_process_cpu_per_frame_us']:.0f} | {r['log_queue_at_end']:,} / {r['log_dropped']:,} "
                        f"| {r['ticks_skipped']} | {r['load_avg_1min'][0]:.1f}–{r['load_avg_1min'][1]:.1f} |")
        else:
            b, c = r["bare_python_can"], r["canest"]
            rows.append(f"| {r['rate_target']:,} | {b['received']:,} of {b['sent']:,} ({b['send_rate']}/s), "
                        f"{b['cpu_per_frame_us'] / 1e3:.2f} ms | {c['received']:,} of {c['sent']:,} "
                        f"({c['send_rate']}/s), {c['cpu_per_frame_us'] / 1e3:.2f} ms "
                        f"| {r['canest_throughput_vs_bare']} | {_lat(c['per_frame'])} | {_lat(c['frame_to_can_out'])} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=["loopback", "virtual", "vcan"], default="loopback")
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
    ap.add_argument("--stages", action="store_true", help="virtual mode: time every stage of every frame, "
                    "the gc pauses, ticks and MCAP shipments, and each thread's run-queue wait (see Stages)")
    ap.add_argument("--rt-priority", type=int, default=0, help="the daemon's frame path thread at "
                    "SCHED_FIFO with this priority (canest run --rt-priority; needs CAP_SYS_NICE)")
    ap.add_argument("--sender-rt", action="store_true", help="virtual mode with --rt-priority: the sender "
                    "thread at SCHED_FIFO too (it stands for the bus; in-process it shares the daemon's GIL)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    import logging
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("canest.daemon").setLevel(logging.WARNING)
    rates = [int(float(r)) for r in args.rates.split(",")]
    global ESTIMATORS, SWITCH_INTERVAL, FAST_SEND, RT_PRIORITY, SENDER_RT
    RT_PRIORITY = args.rt_priority
    SENDER_RT = bool(args.sender_rt and args.rt_priority)
    FAST_SEND = not args.slow_send
    SWITCH_INTERVAL = args.switch_interval
    if args.no_estimators:
        ESTIMATORS = []
    out = {"machine": machine(), "mode": args.mode, "seconds": args.seconds, "rt_priority": args.rt_priority, "sender_rt": bool(args.sender_rt and args.rt_priority),
           "write_signals": not args.no_signals, "estimators": not args.no_estimators, "results": []}
    for k, r in enumerate(rates):
        res = bench_virtual(r, args.seconds, profile=args.profile if k == 0 else None,
                            signals=not args.no_signals, stages=args.stages,
                            interface="canest_loopback" if args.mode == "loopback" else "virtual") \
            if args.mode in ("loopback", "virtual") \
            else bench_vcan(r, args.seconds, signals=not args.no_signals)
        out["results"].append(res)
        print(json.dumps(res), flush=True)
    print(f"machine: {out['machine']}; load average {os.getloadavg()[0]:.1f} at the end")
    print(markdown(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
