"""Faults of the learned-parameter file and of the config, on the real ``canest run`` process fed
over python-can's ``udp_multicast`` (a sender thread here plays a recorded drive at its own pace):
a state file of random bytes, of the wrong layout or cut off, a state path that is a directory or
cannot be created, a ``kill -9``, and config errors of ``[state]`` and ``[daemon] status_file``.
What a user sees is checked: the files left on the disk, ``status.json`` while it runs, the
daemon's stderr and its exit code."""
import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from daemon_helpers import log_messages, write_demo_config
from daemon_process import DaemonProcess

VEHICLE = "demo-ev"
# a learned-parameter file as the daemon writes it (its estimators' states after a drive)
SAVED = {"version": 1, "vehicles": {VEHICLE: {"saved_at": 1.0, "estimators": {
    "velocity": {"accel_offset_x_mps2": 0.03, "accel_offset_x_var": 1e-4, "stops": 2}}},
    "other-car": {"saved_at": 1.0, "estimators": {"velocity": {"accel_offset_x_mps2": 0.1,
                                                               "accel_offset_x_var": 1e-4}}}}}
CORRUPT = {
    "random_bytes": bytes(np.random.default_rng(16).integers(0, 256, 4096, dtype=np.uint8)),
    "estimators_list": json.dumps({"version": 1, "vehicles": {VEHICLE: {"estimators": [
        {"name": "velocity", "accel_offset_x_mps2": 0.03}]}}}).encode(),
    "truncated": json.dumps(SAVED, indent=1).encode()[:150],
}


def start(tmp_path, state, daemon_cfg: str = "", extra: str = "") -> DaemonProcess:
    """``canest run`` on a fresh multicast group with the recorded drive looped at its own pace,
    once it counts frames."""
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.3\n" + daemon_cfg)
    if extra:
        cfg.write_text(cfg.read_text() + extra)
    return DaemonProcess.fed(tmp_path, cfg, state=state)


@pytest.fixture
def run_daemon():
    runs = []

    def run(*a, **k):
        r = start(*a, **k)
        runs.append(r)
        return r
    yield run
    for r in runs:
        r.close()


def saved(state) -> dict:
    return json.loads(state.read_text())["vehicles"][VEHICLE]


def no_traceback(text: str) -> None:
    assert "Traceback" not in text, text


# ---- the state file --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(CORRUPT))
def test_corrupt_state_file_is_moved_aside_and_learning_persists(tmp_path, run_daemon, kind):
    state = tmp_path / "params.json"
    state.write_bytes(CORRUPT[kind])
    r = run_daemon(tmp_path, state, "persist_interval_s = 2\npersist_min_interval_s = 1\n")
    # saves go on while it runs, into a fresh file of the right layout
    r.wait_for(lambda s: state.is_file() and _readable(state) and s["uptime_s"] > 0, 30, "a save")
    first = saved(state)["saved_at"]
    r.wait_for(lambda s: saved(state)["saved_at"] > first, 30, "a second save")
    assert r.status()["degraded_reasons"] == []
    time.sleep(8)                                    # enough of the drive to learn from
    assert r.sigterm() == 0
    err = r.stderr()
    no_traceback(err)
    moved = [ln for ln in err.splitlines() if "corrupt learned-parameter file" in ln]
    assert len(moved) == 1 and "moved aside" in moved[0] and str(state) in moved[0], err
    (backup,) = tmp_path.glob("params.json.corrupt-*")
    assert backup.read_bytes() == CORRUPT[kind]       # the corrupt file kept as it was
    assert backup.name in moved[0]
    mine = saved(state)["estimators"]
    assert {"velocity", "inertial", "brake_torque"} <= set(mine)
    assert mine["brake_torque"]["rls"]["n_updates"] > 0 or mine["inertial"]["rls"]["n_updates"] > 0, mine
    (f,) = r.out.glob("*.mcap")
    assert any("moved aside" in m for m in log_messages([f]))


def _readable(p) -> bool:
    try:
        return VEHICLE in json.loads(p.read_text())["vehicles"]
    except (OSError, ValueError, KeyError):
        return False


def test_restored_lists_only_accepted_states_rejected_the_others(tmp_path, run_daemon):
    state = tmp_path / "params.json"
    data = json.loads(json.dumps(SAVED))
    data["vehicles"][VEHICLE]["estimators"]["inertial"] = {
        "rls": {"theta": [50.0, 0.5, 0.7], "P": np.eye(3).tolist()}}            # a 50 kg car
    state.write_text(json.dumps(data))
    r = run_daemon(tmp_path, state)
    assert r.sigterm() == 0
    (f,) = r.out.glob("*.mcap")
    (start,) = [m for m in log_messages([f]) if m.startswith("canest run: interface=")]
    assert start.endswith("restored=velocity rejected=inertial"), start
    assert "stored state of inertial rejected" in r.stderr(), r.stderr()
    assert saved(state)["estimators"]["inertial"]["rls"]["theta"][0] > 1000   # priors saved over it
    assert json.loads(state.read_text())["vehicles"]["other-car"] == SAVED["vehicles"]["other-car"]


@pytest.mark.parametrize("how", ["directory", "parent_is_a_file"])
def test_unwritable_state_path_is_degraded_in_status_while_running(tmp_path, run_daemon, how):
    if how == "directory":
        state = tmp_path / "params.json"
        state.mkdir()
    else:
        (tmp_path / "not-a-dir").write_text("x")
        state = tmp_path / "not-a-dir" / "params.json"
    r = run_daemon(tmp_path, state, "persist_interval_s = 1\npersist_min_interval_s = 1\n")
    s = r.wait_for(lambda s: s["state"] == "DEGRADED" and s["degraded_reasons"], 30, "DEGRADED")
    (reason,) = s["degraded_reasons"]
    assert reason.startswith("state: ") and str(state) in reason, reason
    shown = subprocess.run([sys.executable, "-m", "canest", "status", "--dir", str(r.out)],
                           capture_output=True, text=True, timeout=60)
    assert shown.returncode == 1 and "canest run: DEGRADED" in shown.stdout, shown
    assert "  degraded: state: " in shown.stdout and str(state) in shown.stdout, shown.stdout
    time.sleep(2.5)                                     # saves fail meanwhile: still said
    assert r.status()["degraded_reasons"] == [reason] or r.status()["degraded_reasons"][0].startswith(
        f"state: cannot save learned parameters to {state}")
    if how == "directory":                              # the path becomes usable: it heals
        state.rmdir()
        r.wait_for(lambda s: not s["degraded_reasons"], 30, "degraded_reasons cleared")
        assert _readable(state)
    assert r.sigterm() == 0
    err = r.stderr()
    no_traceback(err)
    assert sum("learning is not saved" in ln for ln in err.splitlines()) == 1, err


def test_kill_9_keeps_the_last_save(tmp_path, run_daemon):
    """Saved while it runs (every ``persist_interval_s``): a kill -9 loses only what was learned
    since the last save. (The 30 s default and the early saves: SavePolicy's unit tests.)"""
    state = tmp_path / "params.json"
    r = run_daemon(tmp_path, state, "persist_interval_s = 3\npersist_min_interval_s = 1\n")
    r.wait_for(lambda s: _readable(state), 30, "a save")
    first = saved(state)["saved_at"]
    r.wait_for(lambda s: saved(state)["saved_at"] > first, 30, "a second save")
    time.sleep(random.uniform(0.5, 3.0))
    t_kill = time.time()
    os.kill(r.proc.pid, signal.SIGKILL)
    r.kill()
    assert r.proc.returncode == -signal.SIGKILL
    data = saved(state)
    assert t_kill - data["saved_at"] <= 3.0 + 1.0, (t_kill, data["saved_at"])
    assert {"velocity", "inertial", "brake_torque"} <= set(data["estimators"])
    assert not list(tmp_path.glob("params.json.*"))      # no temporary file, nothing moved aside


# ---- config errors: one line naming the key, before anything starts ------------------------
def _run_cli(tmp_path, extra: str = "", daemon_cfg: str = ""):
    cfg = write_demo_config(tmp_path, daemon=daemon_cfg)
    if extra:
        cfg.write_text(cfg.read_text() + extra)
    return subprocess.run([sys.executable, "-m", "canest", "run", "-i", "virtual", "-C", "cfgerr",
                           "-c", str(cfg), "-o", str(tmp_path / "logs"), "--duration", "5"],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("extra, key", [
    ("\n[state]\npath = 5\n", "state.path"),
    ('\n[state]\npaht = "learned.json"\n', "state.paht"),
    ('\n[state]\npath = ""\n', "state.path"),
])
def test_state_config_error_is_one_line_naming_the_key(tmp_path, extra, key):
    p = _run_cli(tmp_path, extra)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "error" in lines[0], p.stderr
    no_traceback(p.stderr)


@pytest.mark.parametrize("how", ["parent_is_a_file", "directory"])
def test_unwritable_status_file_is_an_error_at_start(tmp_path, how):
    if how == "parent_is_a_file":
        (tmp_path / "f").write_text("x")
        target = tmp_path / "f" / "status.json"
    else:
        target = tmp_path / "status-dir"
        target.mkdir()
    t0 = time.monotonic()
    p = _run_cli(tmp_path, daemon_cfg=f'status_file = "{target}"')
    lines = p.stderr.strip().splitlines()
    assert p.returncode != 0 and len(lines) == 1, p.stderr
    assert "daemon.status_file" in lines[0] and str(target) in lines[0], p.stderr
    no_traceback(p.stderr)
    assert time.monotonic() - t0 < 60 and not list((tmp_path / "logs").glob("*.mcap"))
