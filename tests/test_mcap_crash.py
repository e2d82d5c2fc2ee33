"""The MCAP sink bounds what a crash loses: a writer killed with SIGKILL leaves a file that reads
back (linearly, without its summary) up to about one second before the kill."""
import os
import signal
import subprocess
import sys
import textwrap
import time

from canest.io.mcap import McapReadIssue, iter_mcap_records


def test_kill_9_loses_at_most_about_a_second(tmp_path):
    out = tmp_path / "crash.mcap"
    stamp = tmp_path / "last.txt"
    code = textwrap.dedent(f"""
        import time
        from canest.frame import Frame, FrameBatch
        from canest.io.mcap import McapSink
        s = McapSink({str(out)!r})
        k = 0
        while True:
            t = time.time()
            s.write_frames(FrameBatch.from_frames([Frame(t, "can0", 0x123, False, False, bytes(8))]))
            k += 1
            if k % 50 == 0:
                open({str(stamp)!r}, "w").write(repr(t))
            time.sleep(0.001)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(4.0)
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    last = None
    n = 0
    try:
        for topic, schema, log_time, _data in iter_mcap_records(out):
            if topic == "/can/frame_batches":
                n += 1
                last = log_time * 1e-9
    except McapReadIssue:
        pass  # the cut-off tail: expected after a SIGKILL
    assert n > 100, "nothing readable after the kill"
    lost = t_kill - last
    print(f"kill -9: {n} frames readable, last {lost:.2f} s before the kill")
    assert lost < 1.5
