"""MCAP rotation by size and time (no file grows without bound, names sort by time) and the disk
floor (the oldest files go first, never the one being written)."""
import time

from canest.daemon.writer import LogRotator
from canest.frame import Frame, FrameBatch

from daemon_helpers import mcap_records


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def write(sink, n, t0):
    for k in range(n):
        sink.write_frames(FrameBatch.from_frames([Frame(t0 + k * 1e-3, "can0", 0x100 + k % 50, False, False,
                                                        bytes([k % 256] * 8))]))


def test_rotates_by_size_and_time_with_sortable_names(tmp_path):
    clock = Clock()
    r = LogRotator(tmp_path, rotate_size_mb=0.05, rotate_interval_s=10.0, min_free_mb=0, clock=clock)
    sink = r.open()
    written = 0
    for _ in range(40):
        write(sink, 100, 1000.0 + written * 1e-3)
        written += 100
        sink.flush()
        if r.due() == "size":
            sink = r.rotate("size")
            time.sleep(0.002)
    assert r.files_opened >= 3
    clock.t = 11.0
    assert r.due() == "time"
    sink = r.rotate("time")
    r.close()
    files = r.files()
    assert [f.name for f in files] == sorted(f.name for f in files)
    assert all(f.stat().st_size < 0.05e6 + 64 * 1024 for f in files)  # one chunk of overshoot at most
    frames = [(t, d["t"]) for f in files for topic, t, d in mcap_records(f) if topic == "/can/frames"]
    assert len(frames) == written
    times = [t for _lt, t in frames]
    assert times == sorted(times)  # file order is time order


def test_disk_floor_and_budget_delete_the_oldest_first(tmp_path):
    r = LogRotator(tmp_path, rotate_size_mb=1, min_free_mb=0, max_total_mb=0.03)
    for i in range(4):
        sink = r.open() if i == 0 else r.rotate("test")
        write(sink, 400, 1000.0 + i)
        time.sleep(0.002)
    sink.flush()
    before = r.files()
    removed = r.enforce_disk()
    after = r.files()
    assert removed == [p.name for p in before[:len(removed)]] and removed
    assert r.path in after  # the current file is never deleted
    # a floor above the disk's free space: everything but the current file goes
    r.min_free = 1e18
    r.enforce_disk()
    assert r.files() == [r.path]
    r.close()
