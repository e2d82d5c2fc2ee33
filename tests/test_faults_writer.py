"""Faults of the daemon's MCAP log, on the real ``canest run`` process fed over python-can's
``udp_multicast`` (a sender thread here paces a recorded drive): a disk smaller than the free-space
floor, a full disk, the writer process and the daemon killed, file modes. What a user checks is
checked: the MCAP files read back with the mcap library, ``status.json`` as ``canest status``
reads it, the processes' exit codes and what is left on the disk."""
import errno
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from canest.io.mcap import McapReadIssue, iter_mcap_records

from daemon_helpers import log_messages, mcap_records, write_demo_config
from daemon_process import DaemonProcess

RATE = 500.0   # frames/s the sender paces (the recording's mix of IDs)


@pytest.fixture
def small_disk(tmp_path):
    """A 64 MB tmpfs (a small SD card on a logger); needs root."""
    d = tmp_path / "disk"
    d.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(d)],
                           capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"cannot mount a 64 MB tmpfs: {e}")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a 64 MB tmpfs (needs root): {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=20)


def fed_daemon(tmp_path, out, daemon_cfg: str = "") -> DaemonProcess:
    """``canest run`` on a fresh multicast group, umask 022, fed the recorded drive at :data:`RATE`."""
    cfg = write_demo_config(tmp_path, daemon="status_interval_s = 0.3\n" + daemon_cfg)
    return DaemonProcess.fed(tmp_path, cfg, RATE, out=out, umask=0o022)


def finished(path) -> bool:
    """The mcap library opens the file through its summary (a properly finished MCAP)."""
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:
            return False


def frames_in(path) -> list[float]:
    return [t for topic, t, _d in mcap_records(path) if topic == "/can/frames"]


def test_disk_smaller_than_the_floor_keeps_the_live_log_and_says_why(tmp_path, small_disk):
    """Default floor (min_free_mb 512) on a 64 MB disk: the live MCAP is never deleted."""
    run = fed_daemon(tmp_path, small_disk)
    try:
        st = run.wait_for(lambda s: s["frames"] > 300 and s["state"] == "DEGRADED", 30, "DEGRADED status")
        time.sleep(1.5)  # several passes of the disk floor with traffic
        assert list(small_disk.glob("*.mcap")), "the live MCAP was deleted"
        rc = run.sigterm()
    finally:
        run.kill()
    assert rc == 0, run.stderr()
    reasons = st["degraded_reasons"]
    assert any(r.startswith("disk_floor:") and "min_free_mb 512" in r and "no finished log left" in r
               for r in reasons), reasons
    assert "is more than the whole disk" in run.stderr()  # the floor is a warning at start
    (f,) = small_disk.glob("*.mcap")
    assert finished(f)
    n = len(frames_in(f))
    assert n > 0.5 * run.sender.sent, (n, run.sender.sent)
    assert any("min_free_mb 512 is more than the whole disk" in m for m in log_messages([f]))


def fill(disk) -> None:
    """Write a file until the disk is full."""
    with open(disk / "filler", "wb") as fh:
        block = b"\0" * (1 << 20)
        try:
            while True:
                fh.write(block)
                fh.flush()
        except OSError as e:
            assert e.errno == errno.ENOSPC, e
    # the writer process's next flush meets the full disk


def test_full_disk_writer_survives_reports_and_resumes_when_space_returns(tmp_path, small_disk):
    run = fed_daemon(tmp_path, small_disk, "min_free_mb = 0")
    try:
        st = run.wait_for(lambda s: s["frames"] > 300, 30, "traffic")
        fill(small_disk)
        full = run.wait_for(lambda s: any(r.startswith("disk_full:") for r in s["degraded_reasons"]),
                            15, "disk_full reason")
        assert full["state"] == "DEGRADED"
        later = run.wait_for(lambda s: s["updated_at"] > full["updated_at"] + 0.5, 5,
                             "status update while the disk is full")
        assert later["log_dropped"] > full["log_dropped"] >= 0   # dropped, counted
        assert not (small_disk / "status.json.tmp").exists()
        os.kill(full["writer_pid"], 0)                             # the writer is still there
        (small_disk / "filler").unlink()
        t_back = time.time()
        back = run.wait_for(lambda s: not any(r.startswith("disk_full:") for r in s["degraded_reasons"]),
                            15, "the end of disk_full")
        run.wait_for(lambda s: s["frames"] > back["frames"] + 500, 20, "more traffic")
        rc = run.sigterm()
    finally:
        run.kill()
    assert rc == 0, run.stderr()
    assert "Traceback" not in run.stderr(), run.stderr()
    assert st["writer_pid"] == back["writer_pid"]
    files = sorted(small_disk.glob("*.mcap"))
    assert len(files) >= 2, files
    cut, last = files[0], files[-1]
    assert finished(last)
    after = [t for t in frames_in(last) if t > t_back]
    assert len(after) > 300, len(after)                           # logging resumed
    assert any("logging resumed after a failed write" in m for m in log_messages([last]))
    assert frames_in(cut)                                          # the file the disk cut off is kept
    r = subprocess.run([sys.executable, "-m", "canest", "recover", str(cut), "-o", str(tmp_path / "cut.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert finished(tmp_path / "cut.mcap")


def library_messages(path) -> list:
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.sequence, m.data) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def test_writer_and_daemon_killed_recover_keeps_every_complete_message(tmp_path):
    out = tmp_path / "logs"
    run = fed_daemon(tmp_path, out)
    try:
        st = run.wait_for(lambda s: s["frames"] > 1000, 30, "traffic")
        os.kill(st["writer_pid"], signal.SIGKILL)                   # OOM / cgroup kill of the writer
        gone = run.wait_for(lambda s: any(r.startswith("writer:") for r in s["degraded_reasons"]),
                            5, "the writer-gone reason")
        assert gone["state"] == "DEGRADED"
        run.proc.send_signal(signal.SIGKILL)
        run.proc.wait(timeout=10)
    finally:
        run.kill()
    (f,) = out.glob("*.mcap")
    assert not finished(f)                                          # the mcap library cannot open it
    complete = [(topic, t, d) for topic, t, d in mcap_records(f)]   # linear read up to the cut
    assert sum(1 for topic, _t, _d in complete if topic == "/can/frames") > 500
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run([sys.executable, "-m", "canest", "recover", str(f), "-o", str(fixed)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert finished(fixed)
    got = library_messages(fixed)
    linear = []                                                     # the same records, read linearly
    try:
        for topic, _schema, t, d in iter_mcap_records(f):
            linear.append((topic, t, d))
    except McapReadIssue:
        pass
    assert [(topic, t, d) for topic, t, _seq, d in got] == linear
    with open(fixed, "rb") as fh:
        assert make_reader(fh).get_summary().statistics.message_count == len(linear)
    assert os.stat(fixed).st_mode & 0o777 == 0o640


def test_logs_and_status_are_not_readable_by_other_users(tmp_path):
    out = tmp_path / "logs"
    run = fed_daemon(tmp_path, out)   # umask 022: the modes are canest's own
    try:
        run.wait_for(lambda s: s["frames"] > 100, 30, "traffic")
        rc = run.sigterm()
    finally:
        run.kill()
    assert rc == 0, run.stderr()
    files = list(out.glob("*.mcap")) + [out / "status.json"]
    assert len(files) >= 2
    assert {f.name: oct(os.stat(f).st_mode & 0o777) for f in files} == {f.name: "0o640" for f in files}
    assert not list(out.glob("*.tmp"))
