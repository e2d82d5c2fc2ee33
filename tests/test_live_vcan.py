"""The live path on a real SocketCAN vcan interface (run inside the QEMU VM when the host has none):
frames sent by a second python-can bus are decoded by canest exactly as the batched path does."""
import time

import can
import pytest

from canest.config import config_from_dbc
from canest.decode import Decoder
from canest.frame import FrameBatch
from canest.io.live import open_live
from canest.pipeline import LivePipeline

from conftest import RAV4
from live_helpers import rav4_messages, vcan_available

pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(not vcan_available(), reason="no vcan0 here (run scripts/vcan-vm.sh)")]


def test_vcan_live_decode_matches_batched():
    loaded = config_from_dbc([RAV4 / "toyota_new_mc_pt_generated.dbc"])
    msgs = rav4_messages(500)
    src = open_live("socketcan", ["vcan0"])
    tx = can.Bus(interface="socketcan", channel="vcan0")
    pipe = LivePipeline(loaded)
    got, decoded = [], []
    try:
        time.sleep(0.1)
        for m in msgs:
            tx.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
            time.sleep(0.0005)  # the emulated VM is slow: keep the receive queue short
        deadline = time.monotonic() + 30
        for fr in src.frames(timeout=0.05):
            if fr is not None:
                got.append(fr)
                decoded.append(pipe.process(fr))
            if len(got) >= len(msgs) or time.monotonic() > deadline:
                break
    finally:
        src.stop()
        tx.shutdown()
    assert len(got) == len(msgs)
    assert all(f.channel == "vcan0" for f in got)
    assert [f.data for f in got] == [bytes(m.data) for m in msgs]
    assert all(d is not None and d.valid for d in decoded)
    cols = Decoder.from_config(loaded).decode_batch(FrameBatch.from_frames(got))
    for c in cols:
        rows = [d for d in decoded if d.message.name == c.message.name]
        for j, d in enumerate(rows):
            assert all(c.values[k][j] == v for k, v in d.values.items())

# The daemon on vcan (SIGTERM, kill -9, link down/up) is tested in tests/test_daemon_vcan.py.
