"""The daemon's hot path: the MCAP writer process (raw frames shipped, signals decoded there in
batches) logs what the per-frame path decoded, survives the daemon's death with a finished file,
and the estimator ticks run off the frame thread with the inline path's inputs and results."""
import json
import math
import os
import threading
import time

import pytest

from canest.config import load_config
from canest.daemon.writer import LogRotator, ProcessSink
from canest.decode import Decoder
from canest.estimators.base import Estimate
from canest.pipeline import LivePipeline, TickWorker

from daemon_helpers import log_messages, mcap_records, recorded_frames, write_demo_config


def _loaded(tmp_path):
    return load_config(write_demo_config(tmp_path))


@pytest.mark.parametrize("shipment", [None, 20], ids=["batched", "small-shipments-per-frame"])
def test_writer_process_logs_the_live_decode_in_order(tmp_path, shipment):
    """Large shipments are decoded with decode_batch, small ones frame by frame: both log exactly
    what the live per-frame path decoded."""
    loaded = _loaded(tmp_path)
    frames = recorded_frames(3000)
    # a damaged frame (bad checksum byte) among them: invalid in both paths
    bad = frames[500]
    frames[500] = bad._replace(data=bytes([bad.data[0] ^ 0xFF]) + bad.data[1:])
    rot = LogRotator(tmp_path / "logs", min_free_mb=0)
    sink = ProcessSink(rot, Decoder.from_config(loaded))
    live = Decoder.from_config(loaded)
    expect = []
    for k, fr in enumerate(frames):
        sink.write_frame(fr)
        df = live.decode_frame(fr)
        if df is not None:
            expect.append((df.message.name, df.timestamp, df.valid, df.values))
        if shipment and k % shipment == shipment - 1:
            sink.ship()
        if k == 1500:
            sink.log(fr.timestamp, "info", "halfway", name="test")
            sink.write_estimates(fr.timestamp, "e", [Estimate("x_m", 1.5, 0.1, True, fr.timestamp, "e")])
    sink.close(timeout=10.0)
    recs = mcap_records(rot.path)
    raw = [d for topic, _t, d in recs if topic == "/can/frames"]
    assert [(d["t"], d["id"], d["data"]) for d in raw] == \
        [(f.timestamp, f.arbitration_id, f.data.hex()) for f in frames]
    got = [(topic[len("/signals/"):], d["t"], d["valid"], d["signals"]) for topic, _t, d in recs
           if topic.startswith("/signals/")]
    assert len(got) == len(expect) > 2000
    by_msg = {}
    for name, t, valid, sig in got:
        by_msg.setdefault(name, []).append((t, valid, sig))
    for name, t, valid, values in expect:
        t2, valid2, sig = by_msg[name].pop(0)  # per message in time order
        assert (t2, valid2) == (t, valid)
        assert sig.keys() == {k for k, v in values.items() if math.isfinite(v)}
        for k, v in values.items():
            assert (k not in sig and not math.isfinite(v)) or sig[k] == pytest.approx(v, rel=1e-12, abs=1e-12)
    assert sum(1 for *_x, valid, _v in expect if not valid) >= 1
    msgs = log_messages([rot.path])
    assert "halfway" in msgs and any(m.startswith("invalid frame") for m in msgs)
    est = [d for topic, _t, d in recs if topic == "/estimates/e"]
    assert est[0]["estimates"]["x_m"]["value"] == 1.5


def test_writer_finishes_the_file_when_the_daemon_dies(tmp_path):
    """kill -9 of the daemon closes the pipe: the writer writes what it was sent and finishes the
    file (here the 'daemon' is a forked child that exits without closing anything)."""
    frames = recorded_frames(2000)
    logs = tmp_path / "logs"
    pid = os.fork()
    if pid == 0:
        try:
            rot = LogRotator(logs, min_free_mb=0)
            sink = ProcessSink(rot)
            for fr in frames:
                sink.write_frame(fr)
            time.sleep(3 * sink.ship_interval_s)  # shipped after one interval
        finally:
            os._exit(0)  # no close, no flush: like kill -9
    os.waitpid(pid, 0)
    deadline = time.monotonic() + 10
    while True:
        files = sorted(logs.glob("canest-*.mcap"))
        raw = [d for f in files for topic, _t, d in mcap_records(f) if topic == "/can/frames"]
        if len(raw) == len(frames) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert len(files) == 1 and len(raw) == len(frames)
    from mcap.reader import make_reader
    with open(files[0], "rb") as f:  # finished: the summary is there
        assert make_reader(f).get_summary() is not None


def test_rotation_through_the_writer_process(tmp_path):
    rot = LogRotator(tmp_path, min_free_mb=0)
    sink = ProcessSink(rot)
    frames = recorded_frames(900)
    first = rot.path
    for fr in frames[:400]:
        sink.write_frame(fr)
    second = sink.rotate("test")
    for fr in frames[400:]:
        sink.write_frame(fr)
    sink.close(timeout=10.0)
    assert sink.behind == 0 and sink.shipped > 900  # the writer handled everything shipped
    assert first != second and rot.files() == [first, second] and rot.files_opened == 2
    n = [sum(1 for topic, _t, _d in mcap_records(p) if topic == "/can/frames") for p in (first, second)]
    assert n == [400, 500]
    # no message indexes (kept per flush in memory until the file ends): the indexed reader
    # still finds every frame through the chunk indexes of the summary
    from mcap.reader import make_reader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader
    for p, k in ((first, 400), (second, 500)):
        with open(p, "rb") as f:
            rd = make_reader(f)
            assert rd.get_summary().chunk_indexes
            assert sum(json.loads(m.data)["count"] for _s, _c, m in rd.iter_messages(topics=["/can/frame_batches"])) == k
        with open(p, "rb") as f:
            assert not any(isinstance(r, MessageIndex) for r in StreamReader(f).records)
    # what canest replay reads (iter_recording of the .mcap): every frame, in order, no issue
    from canest.io.sources import iter_recording
    got = []
    for p in (first, second):
        for res in iter_recording(p):
            assert not res.issues
            got += [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in res.batch.frames()]
    assert got == [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in frames]
    assert any("rotated (test)" in m for m in log_messages([first]))
    assert any(m.startswith(f"continues {first.name}") for m in log_messages([second]))


def test_rotation_does_not_wait_for_a_writer_that_is_behind(tmp_path):
    """The frame path only queues the file switch: with the writer stopped (as a writer far behind
    in a slow VM), rotate() returns at once, and once it runs again both files are complete."""
    import signal

    rot = LogRotator(tmp_path, min_free_mb=0)
    sink = ProcessSink(rot)
    frames = recorded_frames(30000)
    first = rot.path
    os.kill(sink.pid, signal.SIGSTOP)
    try:
        for fr in frames[:20000]:
            sink.write_frame(fr)
        time.sleep(0.3)           # the shipper fills the pipe and then waits on it
        out = {}

        def frame_path():
            t0 = time.monotonic()
            out["second"] = sink.rotate("test")
            for fr in frames[20000:]:
                sink.write_frame(fr)
            out["took"] = time.monotonic() - t0

        th = threading.Thread(target=frame_path, daemon=True)
        th.start()
        th.join(2.0)
        blocked = th.is_alive()
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    th.join(30.0)
    assert not blocked, "rotate() waited for a stopped writer"
    assert out["took"] < 0.1, f"rotate() and writes took {out['took']:.2f} s"
    second = out["second"]
    sink.close(timeout=20.0)
    n = [sum(1 for topic, _t, _d in mcap_records(p) if topic == "/can/frames") for p in (first, second)]
    assert n == [20000, len(frames) - 20000]


def test_queue_for_a_writer_that_is_behind_is_bounded_by_memory(tmp_path):
    """A stopped writer (as one far behind in a slow VM): the queue stops at its memory bound
    (measured with tracemalloc, not only by its own estimate), the rest is dropped and counted and
    the log says when dropping started and stopped; once the writer runs again, every frame is
    either in the file or counted as dropped."""
    import signal
    import tracemalloc

    rot = LogRotator(tmp_path, min_free_mb=0)
    sink = ProcessSink(rot, max_pending_mb=2.0)
    base = recorded_frames(20000)
    span = base[-1].timestamp - base[0].timestamp + 0.01
    frames = [fr._replace(timestamp=fr.timestamp + k * span, data=bytes(fr.data)) for k in range(2) for fr in base]
    ests = [Estimate(f"x{i}", 1.0 + i, 0.1, True, 0.0, "e") for i in range(7)]
    os.kill(sink.pid, signal.SIGSTOP)
    try:
        time.sleep(0.1)
        tracemalloc.start()
        m0 = tracemalloc.get_traced_memory()[0]
        for i, fr in enumerate(frames):
            sink.write_frame(fr)
            if i % 10 == 0:
                sink.write_estimates(fr.timestamp, "e", [Estimate(e.name, e.value * i, e.std, e.valid, fr.timestamp, "e")
                                                         for e in ests])
        time.sleep(3 * sink.ship_interval_s)   # the shipper fills the pipe and then waits on it
        grown = tracemalloc.get_traced_memory()[0] - m0
        tracemalloc.stop()
        assert sink.dropped > 0
        assert sink.pending_bytes <= 2 * 2**20 + 2000
        assert grown < 1.3 * 2 * 2**20, f"the queue holds {grown / 2**20:.1f} MiB"
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    sink.close(timeout=30.0)
    raw = [d for topic, _t, d in mcap_records(rot.path) if topic == "/can/frames"]
    n_est = sum(1 for topic, _t, _d in mcap_records(rot.path) if topic == "/estimates/e")
    assert len(raw) + n_est + sink.dropped == len(frames) + len(frames) // 10
    assert len(raw) < len(frames)
    # what was kept is in order, each frame once: a subsequence of what was written (a piece the
    # blocked shipper holds makes room for later frames)
    it = iter((fr.timestamp, fr.arbitration_id, bytes(fr.data).hex()) for fr in frames)
    assert all(any(k == x for x in it) for k in ((d["t"], d["id"], d["data"]) for d in raw))
    msgs = log_messages([rot.path])
    assert any(m.startswith("MCAP writer behind") for m in msgs)
    assert any(m.startswith("MCAP writer queue below half its bound again") for m in msgs)


def _run(loaded, frames, worker: bool):
    pipe = LivePipeline(loaded)
    outs = []
    pipe.on_estimates.append(lambda T, o: outs.append((T, {e.name: (e.value, e.valid) for _n, es in o for e in es})))
    tw = TickWorker(pipe, max_backlog=10_000).start() if worker else None
    for fr in frames:
        pipe.process(fr)
    if tw is not None:
        tw.stop(timeout=60)
        assert tw.skipped == 0
    return outs


def test_tick_worker_steps_the_inline_ticks(tmp_path):
    """Ticks on the worker thread: same tick times, same inputs, same estimates as inline."""
    loaded = _loaded(tmp_path)
    frames = recorded_frames(8000)
    inline = _run(loaded, frames, False)
    threaded = _run(loaded, frames, True)
    assert len(inline) > 100
    assert [t for t, _ in threaded] == [t for t, _ in inline]
    for (_t, a), (_t2, b) in zip(inline, threaded):
        assert a.keys() == b.keys()
        for k in a:
            va, vb = a[k], b[k]
            assert va[1] == vb[1] and (va[0] == vb[0] or (math.isnan(va[0]) and math.isnan(vb[0])))


class Slow:
    """A test estimator whose tick takes 20 ms of CPU."""

    name = "slow"
    inputs = ("wheel_speed_fl",)

    def step(self, t, u, upstream):
        t_end = time.thread_time() + 0.02
        while time.thread_time() < t_end:
            pass
        return [Estimate("slow_x", 1.0, 0.1, True, t, "slow")]


def test_a_slow_tick_does_not_hold_up_frames_and_estimates_stay_current(tmp_path):
    loaded = _loaded(tmp_path)
    pipe = LivePipeline(loaded, estimators=[Slow()], tick_hz=100)
    stepped = []
    pipe.on_estimates.append(lambda T, outs: stepped.append(T))
    tw = TickWorker(pipe).start()
    frames = recorded_frames(6000)
    f0 = frames[0].timestamp
    per_frame = []
    t0 = time.monotonic()
    for fr in frames:  # at the recorded pace: every tick is 20 ms of CPU per 10 ms of frames
        wait = (fr.timestamp - f0) - (time.monotonic() - t0)
        if wait > 0:
            time.sleep(wait)
        a = time.perf_counter()
        pipe.process(fr)
        per_frame.append(time.perf_counter() - a)
        if fr.timestamp - f0 > 1.5:
            break
    lag = pipe._next_tick() - stepped[-1]
    backlog = tw.backlog
    tw.stop(timeout=2.0)
    per_frame.sort()
    # inline, every frame that makes a tick due would wait 20 ms; with the worker a frame waits at
    # most for the GIL (a few switch intervals)
    assert per_frame[int(0.99 * len(per_frame))] < 0.010
    # the worker skips what it cannot do (at most 75 ticks of 20 ms CPU fit in 1.5 s) and stays
    # a few ticks behind
    assert 5 <= pipe.chain.steps <= 80 and tw.skipped >= 150 - 80 - 5
    assert backlog <= 2 * tw.max_backlog + 1  # the queue stays bounded, so does the lag:
    assert lag < 1.0  # (queued without bound it would grow with the run: ~1 s here)
    assert stepped == sorted(stepped)


def test_close_meets_its_deadline_and_counts_what_was_not_written(tmp_path):
    """A writer far behind at shutdown is hurried: the file is finished within the deadline and
    every frame is either in it or counted as not written."""
    loaded = _loaded(tmp_path)
    base = recorded_frames(20000)
    span = base[-1].timestamp - base[0].timestamp + 0.01
    frames = [fr._replace(timestamp=fr.timestamp + k * span) for k in range(5) for fr in base]
    rot = LogRotator(tmp_path / "logs", min_free_mb=0)
    sink = ProcessSink(rot, Decoder.from_config(loaded), max_pending=10**6, max_pending_mb=1000)
    for fr in frames:  # ~3 s of writer work (JSON, decoded signals) queued at once
        sink.write_frame(fr)
    t0 = time.monotonic()
    unwritten = sink.close(timeout=0.8)
    took = time.monotonic() - t0
    assert took < 1.0
    while sink.writer_alive():  # on a loaded machine the hurried writer may need a moment more
        assert time.monotonic() - t0 < 3.0, "the hurried writer did not finish"
        time.sleep(0.01)
    if not unwritten:  # it finished after close() returned: the count came later
        unwritten = int(sink._back.recv()) if sink._back.poll(1.0) else 0
    raw = sum(1 for topic, _t, _d in mcap_records(rot.path) if topic == "/can/frames")
    assert unwritten > 0 and raw + unwritten == len(frames)
    from mcap.reader import make_reader
    with open(rot.path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert any("not written: the shutdown deadline" in m for m in log_messages([rot.path]))
