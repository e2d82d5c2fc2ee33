"""The gateway and the daemon on real SocketCAN vcan (inside the QEMU VM when the host has none):

- round trip: canest's output, received by another python-can bus and decoded by cantools, equals
  the published estimates, with counters and CRCs checked by an independent CRC;
- ``kill -9`` of ``canest run`` while frames flow: the last MCAP reads back to within about a
  second of the kill (what is lost is counted);
- ``ip link set vcan1 down/up`` under the running daemon: it keeps running, logs the gap, sends the
  estimates as invalid meanwhile, and recovers when the interface returns; vcan9, missing at start,
  is picked up when it is created.
"""
import bisect
import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from canest.config import load_config
from canest.estimators.base import Estimate
from canest.gateway import Gateway

from daemon_helpers import log_messages, mcap_records, recorded_frames, write_demo_config
from gateway_helpers import counter_of, e2e_ok, output_db
from daemon_process import Capture
from live_helpers import vcan_available

pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(not vcan_available(), reason="no vcan0 here (run scripts/vcan-vm.sh)")]


def Collector(channel):
    """Every frame on ``channel``, read by a bus of its own in a thread (see :class:`Capture`)."""
    return Capture(can.Bus(interface="socketcan", channel=channel))


def E(name, v, sd=0.0, ok=True):
    return Estimate(name, v, sd, ok, 0.0, "test")


def test_vcan_round_trip_equals_the_estimates(tmp_path):
    cfg = write_demo_config(tmp_path, gateway="enabled = true\nlisten_only = false\n"
                            'messages = ["CANEST_VELOCITY", "CANEST_MASS", "CANEST_BRAKE_GAIN", "CANEST_FX"]')
    tx_bus = can.Bus(interface="socketcan", channel="vcan0")
    gw = Gateway.from_config(load_config(cfg), bus=tx_bus)
    col = Collector("vcan0")
    col.start()
    sets = [[E("vx_mps", 12.34, 0.05), E("mass_kg", 1876.5, 12.3), E("brake_gain_fl", 2.5e-4),
             E("brake_gain_fr", 2.4e-4), E("brake_gain_rl", 1.2e-4, ok=False), E("brake_gain_rr", 1.1e-4),
             E("fx_fl_n", 1000.0), E("fx_fr_n", 996.0), E("fx_rl_n", -400.0), E("fx_rr_n", -404.0)],
            [E("vx_mps", -3.21, 0.3), E("mass_kg", 2100.0, 150.0), E("brake_gain_fl", 0.0),
             E("brake_gain_fr", 1e-3, ok=False), E("brake_gain_rl", 1e-4), E("brake_gain_rr", 3e-4),
             E("fx_fl_n", 0.0), E("fx_fr_n", 4.0), E("fx_rl_n", 8.0), E("fx_rr_n", float("nan"))]]
    gw.start()
    marks = []
    pubs = []  # wall time of every publish: a frame long after the last one may rightly be stale
    try:
        for ests in sets:
            marks.append(time.time())
            t_end = time.monotonic() + 0.6
            while time.monotonic() < t_end:
                gw.publish(ests)
                pubs.append(time.time())
                time.sleep(0.01)
    finally:
        gw.stop()
        time.sleep(0.1)
        got = col.finish()
        tx_bus.shutdown()
    db = output_db()
    expect = [{e.name: e for e in s} for s in sets]
    last, n_checked = {}, 0
    for _t_rx, m in got:
        t = m.timestamp  # the kernel's receive time (≈ sent): the collector thread may run late
        assert e2e_ok(m.arbitration_id, m.data), m
        c = counter_of(db, m.arbitration_id, m.data)
        if m.arbitration_id in last:
            assert c == (last[m.arbitration_id] + 1) % 16
        last[m.arbitration_id] = c
        phase = 1 if t > marks[1] + 0.15 else 0 if marks[0] + 0.15 < t < marks[1] else None
        k = bisect.bisect_right(pubs, t) - 1
        if phase is None or k < 0 or t - pubs[k] > 0.05:
            continue  # between the phases, or the VM stalled the publisher for 5 cycles (stale)
        d, ex = db.decode_message(m.arbitration_id, m.data), expect[phase]
        n_checked += 1
        if m.arbitration_id == 0x6A1:
            assert d["VX_MPS"] == pytest.approx(ex["vx_mps"].value, abs=0.005) and d["VX_MPS_VALID"] == 1
            assert d["VX_MPS_STD"] == pytest.approx(ex["vx_mps"].std, abs=0.005)
        elif m.arbitration_id == 0x6A6:
            assert d["MASS_KG"] == pytest.approx(ex["mass_kg"].value, abs=0.05)
            assert d["MASS_KG_STD"] == pytest.approx(ex["mass_kg"].std, abs=0.05)
        elif m.arbitration_id == 0x6A9:
            for w in ("FL", "FR", "RL", "RR"):
                e = ex[f"brake_gain_{w.lower()}"]
                assert d[f"BRAKE_GAIN_{w}"] == pytest.approx(e.value * 1e5, abs=0.05)  # Nm/bar
                assert d[f"BRAKE_GAIN_{w}_VALID"] == int(e.valid)
        elif m.arbitration_id == 0x6A3:
            for w in ("FL", "FR", "RL"):
                assert d[f"FX_{w}_N"] == pytest.approx(ex[f"fx_{w.lower()}_n"].value, abs=2.0)
            assert d["FX_VALID"] == (1 if phase == 0 else 0)  # one NaN force invalidates the group
    ids = {m.arbitration_id for _t, m in got}
    assert ids == {0x6A1, 0x6A6, 0x6A9, 0x6A3} and n_checked > 40


def _ip(*args):
    r = subprocess.run(["ip", "link", "set", *args], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"ip link set {' '.join(args)} failed: {r.stderr.strip()}")


def test_vcan_daemon_link_down_up_then_kill_9(tmp_path):
    # light load: the emulated VM is 10-20x slower than the host, and this test is about durability
    cfg = write_demo_config(tmp_path, gateway="enabled = true\nlisten_only = false\nchannel = \"vcan0\"\n"
                            'messages = ["CANEST_STATUS", "CANEST_VELOCITY"]',
                            daemon="tick_hz = 10\nstatus_interval_s = 0.5\nreconnect_initial_s = 0.2\n"
                                   "reconnect_max_s = 0.5\nwrite_signals = false")
    out = tmp_path / "logs"
    env = dict(os.environ, CANEST_STATE=str(tmp_path / "params.json"))
    proc = subprocess.Popen([sys.executable, "-m", "canest", "run", "-i", "socketcan", "-C", "vcan0,vcan1,vcan9",
                             "-c", str(cfg), "-o", str(out)], stderr=subprocess.PIPE, text=True, env=env)
    col = Collector("vcan0")
    col.start()
    sent = []  # wall time of every frame sent to the daemon
    history = []  # (status updated_at, frames the daemon had processed by then)
    try:
        deadline = time.monotonic() + 300  # imports alone take minutes in the emulated VM on a loaded host
        while not (out / "status.json").exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "daemon did not start"
            time.sleep(0.2)
        frames = [f for f in recorded_frames(20000) if f.arbitration_id in (0x0B0, 0x130, 0x110, 0x112)]
        tx = can.Bus(interface="socketcan", channel="vcan1")
        k = 0

        def send_for(seconds, rate=30.0):
            nonlocal k
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                f = frames[k % len(frames)]
                k += 1
                try:
                    tx.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
                    sent.append(time.time())
                except can.CanError:
                    pass  # vcan1 is down
                time.sleep(1.0 / rate)
                try:
                    st = json.loads((out / "status.json").read_text())
                    if not history or st["updated_at"] != history[-1][0]:
                        history.append((st["updated_at"], st["frames"]))
                except (OSError, ValueError):
                    pass

        send_for(3.0)
        t_down = time.time()
        _ip("vcan1", "down")
        time.sleep(2.0)
        _ip("vcan1", "up")
        t_up = time.time()
        tx.shutdown()
        tx = can.Bus(interface="socketcan", channel="vcan1")
        time.sleep(1.0)  # the daemon's backoff (≤ 0.5 s) brings the link back
        # vcan9 was missing at start: it appears now and the daemon picks it up
        r = subprocess.run("ip link add dev vcan9 type vcan && ip link set vcan9 up", shell=True,
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        time.sleep(1.0)
        with can.Bus(interface="socketcan", channel="vcan9") as tx9:
            for f in frames[:20]:
                tx9.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
                time.sleep(0.02)
        time.sleep(1.0)
        send_for(3.0)
        assert proc.poll() is None, "the daemon died"
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        tx.shutdown()
    finally:
        if proc.poll() is None:
            proc.kill()
        got = col.finish()
        subprocess.run(["ip", "link", "set", "vcan1", "up"], capture_output=True)
        subprocess.run(["ip", "link", "del", "vcan9"], capture_output=True)
    files = sorted(out.glob("canest-*.mcap"))
    assert len(files) == 1
    recs = mcap_records(files[0])
    logged = [d["t"] for topic, _t, d in recs if topic == "/can/frames"]
    assert logged, "nothing readable after kill -9"
    last = max(logged)
    lost = sum(1 for t in sent if t > last)
    # every frame the daemon had processed a second before the kill is in the file
    done = [n for t, n in history if t <= t_kill - 1.0]
    assert done, "no status from a second before the kill"
    n9 = sum(1 for topic, _t, d in recs if topic == "/can/frames" and d["channel"] == "vcan9")
    print(f"kill -9: {len(logged) - n9} of {len(sent)} frames sent on vcan1 readable (and {n9} from vcan9); "
          f"the last logged frame was received "
          f"{t_kill - last:.2f} s before the kill; {lost} frames sent after it were lost; the daemon "
          f"had processed {done[-1]} frames 1 s before the kill")
    assert len(logged) >= done[-1]
    assert t_kill - last < 3.0  # the emulated VM's processing lag included
    msgs = log_messages(files)
    assert any(m.startswith("gap: bus vcan1 down") for m in msgs), msgs
    assert any(m.startswith("bus vcan1 back after a gap") for m in msgs), msgs
    assert any(m.startswith("gap: bus vcan9 down") and "missing" in m for m in msgs), msgs
    assert any(m.startswith("bus vcan9 back after a gap") for m in msgs), msgs
    assert sum(1 for topic, _t, d in recs if topic == "/can/frames" and d["channel"] == "vcan9") == 20
    assert any(t > t_up + 1.0 for t in logged), "no frames logged after the interface returned"
    # CAN output meanwhile: CRC-checked status frames throughout; velocity invalid while vcan1 was down
    db = output_db()
    assert all(e2e_ok(m.arbitration_id, m.data) for _t, m in got)
    status = [t for t, m in got if m.arbitration_id == 0x6A0]
    assert len(status) >= 5
    # (frames still queued when vcan1 went down are processed late in the slow VM and may give valid
    # estimates for a while; by the end of the 2 s outage every velocity frame is invalid)
    vel_down = [db.decode_message(0x6A1, m.data)["VX_MPS_VALID"] for t, m in got
                if m.arbitration_id == 0x6A1 and t_up - 0.7 < t < t_up]
    assert vel_down and not any(vel_down), vel_down
