"""``canest monitor`` keeps up with the bus when the estimator chain is slow: ticks run on a
TickWorker thread (older ticks skipped when behind), frames are taken off the queue in batches.
The same feed with the ticks inline on the frame thread (``inline_ticks=True``) falls behind by
about a second, so the test can tell the two apart."""
import threading
import time
import uuid

import can
import pytest

from canest.cli.monitor import Monitor
from canest.config import load_config
from canest.estimators.base import Estimator, make_estimate
from canest.io.live import open_live

from daemon_helpers import recorded_frames, write_demo_config


class SlowChain(Estimator):
    """An estimator whose tick takes 15 ms (3 ms of CPU, 12 ms waiting): at 100 Hz ticks it needs
    1.5 s per second of bus time."""
    name = "slow"
    inputs = ()

    def step(self, t, u, upstream):
        end = time.perf_counter() + 0.003
        while time.perf_counter() < end:
            pass
        time.sleep(0.012)
        return [make_estimate("slow_value", t, 0.0, True, t, self.name)]


def feed(channel, frames, rate, seconds, sent):
    with can.Bus(interface="virtual", channel=channel) as tx:
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < seconds:
            due = int((time.monotonic() - t0) * rate)
            while k < due:
                fr = frames[k % len(frames)]
                tx.send(can.Message(arbitration_id=fr.arbitration_id, data=fr.data, is_extended_id=False))
                k += 1
            time.sleep(0.001)
    sent.append(k)


@pytest.mark.parametrize("inline", [False, True], ids=["tick-worker", "inline-ticks"])
def test_monitor_keeps_up_with_a_slow_estimator_chain(tmp_path, inline):
    ch = f"mon-{uuid.uuid4().hex[:6]}"
    loaded = load_config(write_demo_config(tmp_path))
    src = open_live("virtual", [ch])
    mon = Monitor(loaded, estimators=[SlowChain()], inline_ticks=inline)
    sent = []
    th = threading.Thread(target=feed, args=(ch, recorded_frames(4000), 2000, 2.5, sent))
    draws = []
    try:
        th.start()
        st = mon.loop(src, duration=4.0, draw=lambda: draws.append(mon.stats()), refresh_s=0.25)
    finally:
        th.join(10)
        src.stop()
    assert sent and sent[0] > 2000
    if inline:  # the old monitor: every tick on the frame thread, 1.5 s of work per s of bus time
        assert st["max_lag_s"] > 0.8, st
        return
    assert st["frames"] == sent[0], st             # every frame processed within the run
    assert st["max_lag_s"] < 0.5, st               # and never far behind the bus (a loaded host: OS stalls)
    assert st["ticks"] >= 50 and st["ticks_skipped"] > 0, st  # the chain still steps, the backlog is skipped
    assert len(draws) >= 10                         # the table was redrawn throughout
    assert mon.pipe.chain.latest["slow_value"].value > 0
