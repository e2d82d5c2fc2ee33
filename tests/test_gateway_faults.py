"""Fault injection on the gateway of the real daemon: ``canest run`` as a process on python-can's
``udp_multicast`` (a group of its own per test; the daemon reads its own output back, as on that
interface it does), a sender pacing a recorded drive, a second process-side bus capturing
everything on the group.

- the inputs stop (first with foreign traffic still coming, then silence): no valid bit later
  than the inputs' timeout (``dbc.timeout_cycles`` × the 10 ms cycle of the required inputs);
- an output message whose ID the input DBC uses: refused at start, one line, nothing logged;
- a 1 ms cycle time in the output DBC: clamped to the 10 ms cap, which holds on the bus.
"""
import json
import re
import subprocess
import time

import can
import cantools
import pytest

from daemon_helpers import ROOT, mcap_records, recorded_frames, write_demo_config
from daemon_process import Capture, DaemonProcess, Group, play
from gateway_helpers import e2e_ok, output_db

pytest.importorskip("msgpack")      # python-can's udp_multicast needs it

VEH = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
INPUT_TIMEOUT_S = 5 * 10e-3     # timeout_cycles 5 × the 10 ms of WHEEL_SPEEDS, IMU, EM_*, STEERING
# the daemon's lag from a frame on the group to its tick (reader thread, frame path, tick worker)
# and one output cycle (20 ms), on a loaded shared machine
SLACK_S = 0.25


def start_daemon(tmp_path, grp, gateway="enabled = true\nlisten_only = false", daemon="status_interval_s = 0.5",
                 output_dbc=None) -> DaemonProcess:
    cfg = write_demo_config(tmp_path, gateway=gateway, daemon=daemon + "\nwrite_signals = false")
    if output_dbc is not None:
        cfg.write_text(cfg.read_text().replace(str(ROOT / "dbc" / "canest.dbc"), str(output_dbc)))
    return DaemonProcess(tmp_path, cfg, group=grp)


def wait_started(d, s=120.0):
    d.wait_for(lambda st: True, s, "the first status.json")


def stop(d):
    """SIGTERM (SIGKILL when it has not exited after 15 s); the exit code and stderr."""
    try:
        d.sigterm()
    except subprocess.TimeoutExpired:
        d.kill()
    return d.proc.returncode, d.stderr()


def frames_of(cap):
    """(receive time: the kernel's, wall clock; ID; data) of every frame ``cap`` read."""
    return [(m.timestamp, m.arbitration_id, bytes(m.data)) for _t, m in cap.finish()]


def valid_bits(db, frame_id, data):
    """Every *_VALID signal of an output frame."""
    sig = db.decode_message(frame_id, data, decode_choices=False)
    return {k: int(v) for k, v in sig.items() if k.endswith("_VALID")}


def test_inputs_stop_no_valid_bit_later_than_the_timeout(tmp_path):
    grp = Group()
    run = start_daemon(tmp_path, grp)
    out = run.out
    cap = Capture(grp.bus())
    cap.start()
    tx = grp.bus()
    try:
        wait_started(run)
        t_stop = play(tx, recorded_frames(20000), seconds=8.0)
        # foreign traffic goes on (an ID no DBC knows, 200/s): frames, but no input
        t_end = time.monotonic() + 1.5
        n_foreign = 0
        while time.monotonic() < t_end:
            tx.send(can.Message(arbitration_id=0x7FE, data=bytes(8), is_extended_id=False))
            n_foreign += 1
            time.sleep(0.005)
        time.sleep(1.5)     # then silence
        st = json.loads((out / "status.json").read_text())
    finally:
        tx.shutdown()
        rc, err = stop(run)
        frames = frames_of(cap)
    assert rc == 0, err
    db = output_db()
    outs = [(t, i, d) for t, i, d in frames if 0x6A1 <= i <= 0x6AB]
    assert outs and all(e2e_ok(i, d) for _t, i, d in outs)
    vx = [(t, valid_bits(db, i, d)["VX_MPS_VALID"]) for t, i, d in outs if i == 0x6A1]
    assert sum(b for t, b in vx if t_stop - 1.0 < t <= t_stop) > 20, "v_x not valid before the stop"
    late = [(round(t - t_stop, 3), hex(i), k) for t, i, d in outs for k, b in valid_bits(db, i, d).items()
            if b and t > t_stop + INPUT_TIMEOUT_S + SLACK_S]
    assert not late, late[:10]
    assert max(t for t, _b in vx) > t_stop + 2.8      # sent on, invalid, not silent
    # the status (last written ≥ 1 s into the silence) says the inputs are stale
    assert st["state"] == "DEGRADED" and len(st["stale_signals"]) >= 20, (st["state"], st["stale_signals"])
    # its own frames came back and were told apart, not decoded (not unknown IDs): only the foreign ones are
    assert 0.8 * n_foreign <= st["unknown_id_frames"] <= n_foreign, (st["unknown_id_frames"], n_foreign)
    assert st["buses"][grp.addr]["own_tx_frames"] > 0.8 * len(outs)
    logged = [d["id"] for f in out.glob("*.mcap") for topic, _t, d in mcap_records(f) if topic == "/can/frames"]
    assert 0x7FE in logged and 0x6A1 not in logged


def test_output_id_of_the_input_dbc_refused_at_start(tmp_path):
    text = re.sub(r"\b1697\b", "176", (ROOT / "dbc" / "canest.dbc").read_text())   # CANEST_VELOCITY → 0x0B0
    dbc = tmp_path / "out.dbc"
    dbc.write_text(text)
    run = start_daemon(tmp_path, Group(), output_dbc=dbc)
    out = run.out
    try:
        rc = run.proc.wait(timeout=60)     # a config it accepts would run on
    finally:
        rc, err = stop(run)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, err
    assert "gateway.dbc: CANEST_VELOCITY (0xB0) is an input ID" in lines[0] and "WHEEL_SPEEDS" in lines[0]
    assert not list(out.glob("*.mcap")) if out.exists() else True


def test_rate_cap_holds_for_a_1_ms_cycle_time(tmp_path):
    text = (ROOT / "dbc" / "canest.dbc").read_text().replace(
        'BA_ "GenMsgCycleTime" BO_ 1697 20;', 'BA_ "GenMsgCycleTime" BO_ 1697 1;')
    dbc = tmp_path / "out.dbc"
    dbc.write_text(text)
    grp = Group()
    run = start_daemon(tmp_path, grp, output_dbc=dbc)
    cap = Capture(grp.bus())
    cap.start()
    try:
        wait_started(run)
        time.sleep(3.0)
    finally:
        rc, err = stop(run)
        frames = frames_of(cap)
    assert rc == 0, err
    assert "gateway.min_period_s: CANEST_VELOCITY (0x6A1) has a cycle time of 1 ms; sent every 10 ms" in err
    t = [ts for ts, i, _d in frames if i == 0x6A1]
    t = [x for x in t if t[0] + 0.5 <= x <= t[-1] - 0.5]    # the steady part
    span = t[-1] - t[0]
    assert span > 1.5
    rate = (len(t) - 1) / span
    assert 30 <= rate <= 102, rate      # sent (at the cap on an idle machine), never faster
    assert all(sum(1 for u in t if a <= u < a + 1.0) <= 100 + 2 for a in t[::25])
