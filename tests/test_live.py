"""The per-frame live path on python-can's ``virtual`` interface (in-process bus, no mock):
frames sent by a second bus come out decoded exactly as the batched replay decodes them."""
import time

import can
import pytest

from canest.config import load_config
from canest.decode import Decoder
from canest.frame import Frame, FrameBatch
from canest.io.live import open_live
from canest.pipeline import LivePipeline

from live_helpers import rav4_messages


def test_live_virtual_bus_decodes_like_replay():
    from canest.config import config_from_dbc

    from conftest import RAV4

    loaded = config_from_dbc([RAV4 / "toyota_new_mc_pt_generated.dbc"])  # DBC on every channel
    msgs = rav4_messages(600)
    src = open_live("virtual", ["canest-test-a"])
    tx = can.Bus(interface="virtual", channel="canest-test-a")
    pipe = LivePipeline(loaded)
    got, decoded = [], []
    try:
        for m in msgs:
            tx.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False,
                                timestamp=m.timestamp))
        deadline = time.monotonic() + 10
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
    assert all(f.channel == "canest-test-a" for f in got)
    assert [f.data for f in got] == [bytes(m.data) for m in msgs]
    assert all(d is not None for d in decoded) and pipe.decoder.stats.invalid == 0
    # the batched path on the same frames gives the same values
    bat = Decoder.from_config(loaded)
    cols = bat.decode_batch(FrameBatch.from_frames(got))
    n = 0
    for c in cols:
        rows = [d for d in decoded if d.message.name == c.message.name]
        assert len(rows) == len(c)
        for j, d in enumerate(rows):
            for k, v in d.values.items():
                assert c.values[k][j] == v
                n += 1
    assert n > 1000


def test_live_ticks_follow_frame_time(demo_config_path):
    """Ticks fire as frame time passes, at t0 + k/tick_hz, and restart after a gap or a clock reset."""
    from canest.estimators.base import Estimate, Estimator

    seen = []

    class Probe(Estimator):
        name = "probe"
        inputs = ("accel_x",)

        def step(self, t, u, upstream):
            seen.append((t, u.valid("accel_x")))
            return [Estimate("probe", 0.0, 0.0, True, t)]

    loaded = load_config(demo_config_path)
    pipe = LivePipeline(loaded, estimators=[Probe()], tick_hz=100)
    import cantools
    from canest.decode import checksum as cks

    db = cantools.database.load_file("dbc/vehicle.dbc")
    m = db.get_message_by_name("IMU")

    def imu(t, k):
        d = bytearray(m.encode({"ACCEL_X": 0.1, "ACCEL_Y": 0, "ACCEL_Z": 9.8, "YAW_RATE": 0, "COUNTER": k % 16,
                                "CHECKSUM": 0}))
        cks.fill(m.frame_id, d, 7, "crc8_sae_j1850")
        return Frame(t, "can0", m.frame_id, False, False, bytes(d))

    for k in range(11):
        pipe.process(imu(10.0 + 0.01 * k, k))
    assert [round(t, 6) for t, _ in seen] == [round(10.0 + 0.01 * k, 6) for k in range(11)]
    assert all(ok for _, ok in seen)
    seen.clear()
    pipe.process(imu(5.0, 11))  # logger clock reset: time goes backwards
    assert [t for t, _ in seen] == [5.0]


def test_monitor_shows_live_roles(capsys, rav4_config_path):
    """canest monitor on a virtual bus: the table shows the roles decoded from frames a second bus sends."""
    import threading

    from canest.cli import main

    msgs = rav4_messages(2000)
    stop = threading.Event()

    def sender():
        with can.Bus(interface="virtual", channel="canest-mon") as tx:
            time.sleep(0.5)
            while not stop.is_set():  # keep the bus busy until the monitor has drawn its last table
                for m in msgs:
                    if stop.is_set():
                        break
                    tx.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
                    time.sleep(0.0005)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    # the RAV4 config binds its DBC to can0: map this test's bus name onto it with a config copy
    import tempfile
    from pathlib import Path

    cfg = Path(rav4_config_path).read_text().replace('channels = ["can0"]', 'channels = ["canest-mon"]')
    with tempfile.TemporaryDirectory(dir=Path(rav4_config_path).parent) as d:
        p = Path(d) / "mon.toml"
        p.write_text(cfg.replace("../recordings", "../../recordings"))
        rc = main(["monitor", "-i", "virtual", "-C", "canest-mon", "-c", str(p), "--duration", "2.5"])
    stop.set()
    th.join(timeout=5)
    out = capsys.readouterr().out
    assert rc == 0
    assert "wheel_speed_fl" in out and "rad/s" in out
    line = next(ln for ln in out.splitlines()[::-1] if "wheel_speed_fl" in ln)
    assert " ok" in line
