"""The daemon on python-can's ``virtual`` interface (a real python-can bus, in process): several
buses, CAN output read back by an independent reader, status file and ``canest status``, learned
parameters persisted, a bus missing at start and failing mid-run recovering with gap events, and
SIGTERM → exit 0 within 2 s."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest

from canest.config import load_config
from canest.daemon.loop import Daemon
from canest.errors import InputError
from canest.io.interfaces import open_bus

from daemon_helpers import log_messages, mcap_records, recorded_frames, write_demo_config
from daemon_process import play
from gateway_helpers import counter_of, e2e_ok, output_db


def feed(channel, frames, seconds, stop_at=None):
    """Send recorded frames on ``channel`` at their recorded pace for ``seconds``."""
    with can.Bus(interface="virtual", channel=channel) as tx:
        play(tx, frames, seconds=seconds)


def test_daemon_two_buses_gateway_output_status_and_persistence(tmp_path, capsys):
    a, b = f"a-{uuid.uuid4().hex[:6]}", f"b-{uuid.uuid4().hex[:6]}"
    cfg = write_demo_config(tmp_path, gateway="enabled = true\nlisten_only = false",
                            daemon="status_interval_s = 0.5\nrotate_size_mb = 0.1")
    loaded = load_config(cfg)
    out = tmp_path / "logs"
    d = Daemon(loaded, "virtual", [a, b], out, state_path=tmp_path / "params.json")
    rx = can.Bus(interface="virtual", channel=a)  # the independent reader of canest's output
    th = threading.Thread(target=d.run, kwargs={"duration": 7.0})
    th.start()
    deadline = time.monotonic() + 30
    while len(d.links) < 2 or any(link.state != "up" for link in list(d.links.values())):
        assert th.is_alive() and time.monotonic() < deadline, "daemon did not start"
        time.sleep(0.05)
    frames = recorded_frames(6000)
    f2 = threading.Thread(target=feed, args=(b, frames[::7], 3.0))  # a second bus with a little traffic
    f2.start()
    from canest.cli.status import read_status_frame
    st_can = {}  # canest status --interface: the CANEST_STATUS frame, read while the traffic flows
    f3 = threading.Thread(target=lambda: st_can.update(read_status_frame("virtual", a, 3.0)))
    f3.start()
    feed(a, frames, 3.0)
    f2.join()
    f3.join()
    assert st_can["crc_ok"] and st_can["state"] in ("INIT", "RUNNING", "DEGRADED")
    th.join(timeout=10)
    assert not th.is_alive()
    got = []
    while (m := rx.recv(0)) is not None:
        got.append(m)
    rx.shutdown()
    db = output_db()
    outs = [m for m in got if m.arbitration_id >= 0x6A0]
    assert {m.arbitration_id for m in outs} == set(range(0x6A0, 0x6AB))  # every output but the actuation
    last = {}
    for m in outs:
        assert e2e_ok(m.arbitration_id, m.data)
        c = counter_of(db, m.arbitration_id, m.data)
        if m.arbitration_id in last:
            assert c == (last[m.arbitration_id] + 1) % 16
        last[m.arbitration_id] = c
    # the valid velocity frames carry what the estimator logged to the MCAP
    files = sorted(out.glob("canest-*.mcap"))
    assert len(files) >= 2, "0.1 MB rotation did not happen"
    logged_vx = [e["estimates"]["vx_mps"]["value"] for f in files for topic, _t, e in mcap_records(f)
                 if topic == "/estimates/velocity" and e["estimates"]["vx_mps"]["valid"]]
    vel = [db.decode_message(0x6A1, m.data) for m in outs if m.arbitration_id == 0x6A1]
    valid_vel = [v for v in vel if v["VX_MPS_VALID"]]
    assert len(valid_vel) > 50 and logged_vx
    assert all(min(abs(v["VX_MPS"] - x) for x in logged_vx) <= 0.006 for v in valid_vel)
    assert vel[-1]["VX_MPS_VALID"] == 0  # traffic stopped 2 s before the end: sent invalid
    # every frame received is in the logs (split over the rotated files)
    n_logged = sum(1 for f in files for topic, _t, _d in mcap_records(f) if topic == "/can/frames")
    assert n_logged == d.frames == d.links[a].frames + d.links[b].frames
    # each rotated file starts with the role mapping; the GNSS frames are on /gps for the Map
    for f in files:
        recs = mcap_records(f)
        assert recs[0][0] == "/roles" and [r[0] for r in recs].count("/roles") == 1
        assert recs[0][2]["roles"]["gps_latitude"]["signal"] == "GPS_POSITION.GPS_LATITUDE"
    fixes = [d for f in files for topic, _t, d in mcap_records(f) if topic == "/gps"]
    assert len(fixes) >= 2 and all(abs(fx["latitude"] - 57.7089) < 0.05 for fx in fixes)
    assert d.links[b].frames > 0 and d.links[a].dropped == 0
    # status file, canest status, persistence
    st = json.loads((out / "status.json").read_text())
    assert st["state"] == "STOPPED" and set(st["buses"]) == {a, b}
    from canest.cli import main
    assert main(["status", "--dir", str(out)]) == 1  # stopped
    text = capsys.readouterr().out
    assert "STOPPED" in text and f"bus {a}: up" in text and "estimator velocity" in text
    saved = json.loads((tmp_path / "params.json").read_text())
    assert "velocity" in saved["vehicles"]["demo-ev"]["estimators"] or saved["vehicles"]["demo-ev"]["estimators"]


class FailingBus(can.BusABC):
    """A real virtual bus that fails like a bus-off / downed interface after ``n`` frames."""

    def __init__(self, channel, n):
        self._inner = can.Bus(interface="virtual", channel=channel)
        self.n = n
        self.channel_info = channel
        super().__init__(channel=channel)

    def _recv_internal(self, timeout):
        if self.n <= 0:
            raise can.CanOperationError("simulated bus-off")
        m = self._inner.recv(timeout)
        if m is not None:
            self.n -= 1
        return m, False

    def send(self, msg, timeout=None):
        self._inner.send(msg, timeout)

    def shutdown(self):
        self._inner.shutdown()
        super().shutdown()


def test_bus_missing_at_start_then_failing_recovers_with_gap_events(tmp_path):
    a, b = f"a-{uuid.uuid4().hex[:6]}", f"b-{uuid.uuid4().hex[:6]}"
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.3\nreconnect_initial_s = 0.1\n"
                                             "reconnect_max_s = 0.2")
    calls = {"n": 0}

    def open_fn(interface, channel, **kw):
        if channel != b:
            return open_bus(interface, channel)
        calls["n"] += 1
        if calls["n"] <= 2:
            raise InputError(f"cannot open CAN bus channel={channel!r}: No such device")
        if calls["n"] == 3:
            return FailingBus(channel, 300)
        return open_bus(interface, channel)

    d = Daemon(load_config(cfg), "virtual", [a, b], tmp_path / "logs", open_fn=open_fn, estimators=[])
    th = threading.Thread(target=d.run, kwargs={"duration": 4.0})
    th.start()
    deadline = time.monotonic() + 10.0  # b comes up after two failed opens
    while not (b in d.links and d.links[b].state == "up"):
        assert time.monotonic() < deadline and calls["n"] <= 3, "bus b did not come up"
        time.sleep(0.02)
    feed(b, recorded_frames(3000), 2.5)
    th.join(timeout=10)
    assert not th.is_alive()
    assert calls["n"] == 4 and d.links[b].reconnects == 2 and d.links[a].state == "up"
    msgs = log_messages(sorted((tmp_path / "logs").glob("*.mcap")))
    gaps = [m for m in msgs if m.startswith(f"gap: bus {b} down")]
    backs = [m for m in msgs if m.startswith(f"bus {b} back after a gap")]
    assert len(gaps) == 2 and len(backs) == 2, msgs
    assert "No such device" in gaps[0] and "simulated bus-off" in gaps[1]
    n_stale = int(gaps[1].split(";")[1].split()[0])
    assert n_stale >= 20  # every role of the demo EV's bus went stale at once
    assert any(m.startswith("status DEGRADED") or m.startswith("status FAULT") for m in msgs)
    assert d.frames >= 300
    # after the recovery the bus's roles and MESSAGE.SIGNAL samples are valid again
    t_end = d.pipe._last_t
    assert d.pipe.bus.latest("wheel_speed_fl", t_end).valid
    assert d.pipe.bus.latest("WHEEL_SPEEDS.WHEEL_SPEED_FL", t_end).valid


def test_sigterm_exits_0_within_2_s_with_log_and_parameters(tmp_path):
    ch = f"s-{uuid.uuid4().hex[:6]}"
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.2")
    out = tmp_path / "logs"
    state = tmp_path / "params.json"
    proc = subprocess.Popen([sys.executable, "-m", "canest", "run", "-i", "virtual", "-C", ch, "-c", str(cfg),
                             "-o", str(out), "--state", str(state)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "status.json").exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
        dt = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0 and dt < 2.0, (rc, dt, proc.stderr.read())
    (f,) = out.glob("*.mcap")
    from mcap.reader import make_reader
    with open(f, "rb") as fh:
        assert make_reader(fh).get_summary() is not None  # finished properly, not cut off
    assert any("stopping after" in m for m in log_messages([f]))
    assert json.loads(state.read_text())["vehicles"]["demo-ev"]["estimators"]


def test_bus_off_error_frame_of_another_node_is_counted_not_a_reconnect(tmp_path):
    """An error frame with the bus-off class (CAN_ERR_BUSOFF) that another node sends on a
    virtual bus says nothing about this bus's controller: counted, the link stays up and the
    frames after it are processed."""
    ch = f"e-{uuid.uuid4().hex[:6]}"
    cfg = write_demo_config(tmp_path, daemon="reconnect_initial_s = 0.1")
    d = Daemon(load_config(cfg), "virtual", [ch], tmp_path / "logs", estimators=[])
    th = threading.Thread(target=d.run, kwargs={"duration": 2.5})
    th.start()
    deadline = time.monotonic() + 30
    while ch not in d.links or d.links[ch].state != "up":
        assert th.is_alive() and time.monotonic() < deadline
        time.sleep(0.05)
    frames = recorded_frames(200)
    with can.Bus(interface="virtual", channel=ch) as tx:
        for _ in range(50):
            tx.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
        for fr in frames:
            tx.send(can.Message(arbitration_id=fr.arbitration_id, data=fr.data, is_extended_id=fr.is_extended))
    th.join(timeout=10)
    link = d.links[ch]
    assert link.error_frames == 50 and link.bus_off == 0 and link.reconnects == 0 and link.state == "up"
    assert link.frames == d.frames == len(frames)
    msgs = log_messages(sorted((tmp_path / "logs").glob("*.mcap")))
    assert not any(m.startswith(f"gap: bus {ch} down") for m in msgs), msgs


class SocketBus(can.BusABC):
    """Stands in for python-can's SocketCAN bus on the host: ``.socket`` is one end of a UNIX
    datagram socket pair, the test writes ``struct can_frame`` records into the other end (no
    kernel receive timestamp: the daemon takes the time of reading)."""

    def __init__(self, channel):
        import socket
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.channel_info = channel
        super().__init__(channel=channel)

    def _recv_internal(self, timeout):  # the daemon reads .socket itself
        raise AssertionError("the frame path reads the socket, not recv()")

    def send(self, msg, timeout=None):
        pass

    def write(self, can_id, data=b""):
        import struct
        self.peer.send(struct.pack("=IB3x8s", can_id, len(data), bytes(data)))

    def shutdown(self):
        self.socket.close()
        self.peer.close()
        super().shutdown()


def test_socketcan_buses_are_read_by_the_frame_path_with_bus_off_and_interface_down(tmp_path, monkeypatch):
    """The SocketCAN path without a reader thread: the frame path polls the socket; a bus-off
    error frame and the interface going down (IFF_UP) take the link down with a gap event and the
    link reconnects; frames after the recovery are processed."""
    import canest.io.buslink as dm
    up = {"fake0": True, "fake1": True}
    monkeypatch.setattr(dm, "interface_up", lambda ch: up.get(ch))
    buses = {}

    def open_fn(interface, channel, **kw):
        assert interface == "socketcan"
        if not up.get(channel):
            raise InputError(f"cannot open {channel}: down")
        buses[channel] = SocketBus(channel)
        return buses[channel]

    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.3\nreconnect_initial_s = 0.1\n"
                                             "reconnect_max_s = 0.2")
    d = Daemon(load_config(cfg), "socketcan", ["fake0", "fake1"], tmp_path / "logs", open_fn=open_fn,
               estimators=[])
    th = threading.Thread(target=d.run, kwargs={"duration": 6.0})
    th.start()

    def wait(cond, what, s=10.0):
        deadline = time.monotonic() + s
        while not cond():
            assert th.is_alive() and time.monotonic() < deadline, what
            time.sleep(0.02)

    wait(lambda: len(d.links) == 2 and all(lk.mode == "socket" for lk in d.links.values())
         and len(d.hub.readers) == 2, "links did not come up on the socket path")
    frames = recorded_frames(400)
    for fr in frames[:200]:
        buses["fake0"].write(fr.arbitration_id, fr.data)
    for fr in frames[200:300]:
        buses["fake1"].write(fr.arbitration_id, fr.data)
    wait(lambda: d.frames == 300, "frames not processed")
    assert d.links["fake0"].frames == 200 and d.links["fake1"].frames == 100
    # bus-off error frame on fake0
    first = buses["fake0"]
    first.write(0x20000000 | 0x40, bytes(8))
    wait(lambda: buses["fake0"] is not first and d.links["fake0"].mode == "socket"
         and len(d.hub.readers) == 2, "no reconnect after bus-off")
    assert d.links["fake0"].error_frames == 1 and d.links["fake0"].reconnects == 1
    # fake1's interface goes down (nothing on the socket), then comes back
    old1 = buses["fake1"]
    up["fake1"] = False
    wait(lambda: d.links["fake1"].state == "down", "interface down not seen")
    assert len(d.hub.readers) == 1
    up["fake1"] = True
    wait(lambda: buses["fake1"] is not old1 and d.links["fake1"].mode == "socket" and len(d.hub.readers) == 2,
         "no reconnect after the interface came back")
    for fr in frames[300:400]:
        buses["fake1"].write(fr.arbitration_id, fr.data)
    wait(lambda: d.frames == 400, "frames after the recovery not processed")
    th.join(timeout=10)
    assert not th.is_alive()
    msgs = log_messages(sorted((tmp_path / "logs").glob("*.mcap")))
    assert any(m.startswith("gap: bus fake0 down") and "bus-off on fake0" in m for m in msgs), msgs
    assert any(m.startswith("gap: bus fake1 down") and "interface fake1 is down" in m for m in msgs), msgs
    assert sum(m.startswith("bus fake0 back after a gap") for m in msgs) == 1
    assert sum(m.startswith("bus fake1 back after a gap") for m in msgs) == 1
    assert d.status["buses"]["fake0"]["frames"] == 200 and d.status["buses"]["fake1"]["frames"] == 200
    assert not any("AssertionError" in m for m in msgs)  # nothing called recv() on the socket bus
    # the receive buffer was enlarged (SO_RCVBUFFORCE as root, else SO_RCVBUF up to rmem_max)
    import socket
    default = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        assert d.status["buses"]["fake0"]["rcvbuf_bytes"] > default.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        default.close()


def test_frame_path_at_realtime_priority_only_that_thread(tmp_path):
    """rt_priority > 0: the frame path thread runs at SCHED_FIFO (needs CAP_SYS_NICE or an
    RLIMIT_RTPRIO: skipped without), the tick worker, shipper and gateway timer one below, the
    link threads not at all, and the frame thread's policy is restored when the daemon stops."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as e:
        pytest.skip(f"no real-time scheduling here: {e}")
    ch = f"rt-{uuid.uuid4().hex[:6]}"
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.2")
    d = Daemon(load_config(cfg), "virtual", [ch], tmp_path / "logs", estimators=None, rt_priority=5)
    seen = {}

    def target():
        seen["tid"] = threading.get_native_id()
        d.run(duration=4.0)
        seen["after"] = os.sched_getscheduler(0)

    th = threading.Thread(target=target)
    th.start()
    deadline = time.monotonic() + 30
    while d.frame_thread_policy == "SCHED_OTHER":
        assert th.is_alive() and time.monotonic() < deadline, "frame path not raised"
        time.sleep(0.02)
    assert os.sched_getscheduler(seen["tid"]) == os.SCHED_FIFO
    assert os.sched_getparam(seen["tid"]).sched_priority == 5
    # the GIL holders the frame path waits for one below it; the link thread stays normal
    helpers = [t for t in (d.ticker._thread, d.out._thread, d.gateway._thread) if t is not None]
    assert helpers and all(os.sched_getscheduler(t.native_id) == os.SCHED_FIFO
                           and os.sched_getparam(t.native_id).sched_priority == 4 for t in helpers)
    assert os.sched_getscheduler(d.links[ch]._thread.native_id) == os.SCHED_OTHER
    feed(ch, recorded_frames(2000), 0.5)
    th.join(timeout=10)
    assert not th.is_alive() and seen["after"] == os.SCHED_OTHER
    assert d.status["frame_thread_policy"] == "SCHED_FIFO:5" and d.frames > 0
