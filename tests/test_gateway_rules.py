"""What the gateway may send, decided at start: no output ID that an input DBC uses on the TX bus
(one-line config error naming the key and the ID), no message faster than its rate cap (a
shorter cycle time clamped, with a warning; the cap holds on the bus)."""
import re
import uuid

import can
import pytest

from canest.config import ConfigError, load_config
from canest.estimators.base import Estimate
from canest.gateway import Gateway, GatewayError

from daemon_helpers import ROOT

CANEST_DBC = (ROOT / "dbc" / "canest.dbc").read_text()
VELOCITY = 0x6A1
WHEEL_SPEEDS = 0x0B0        # dbc/vehicle.dbc


def output_dbc(tmp_path, frame_id=None, cycle_ms=None) -> str:
    """dbc/canest.dbc with CANEST_VELOCITY moved to ``frame_id`` and/or its cycle time changed."""
    text = CANEST_DBC
    if cycle_ms is not None:
        text = text.replace(f'BA_ "GenMsgCycleTime" BO_ {VELOCITY} 20;', f'BA_ "GenMsgCycleTime" BO_ {VELOCITY} {cycle_ms};')
    if frame_id is not None:
        text = re.sub(rf"\b{VELOCITY}\b", str(frame_id), text)
    p = tmp_path / f"out-{uuid.uuid4().hex[:6]}.dbc"
    p.write_text(text)
    return str(p)


def config(tmp_path, gateway: str, dbc_channels=None):
    body = (ROOT / "config" / "demo-ev.toml").read_text()
    files = f'files = [{{ path = "{ROOT / "dbc" / "vehicle.dbc"}"' + \
        (f", channels = {dbc_channels!r}".replace("'", '"') if dbc_channels else "") + " }]"
    body = body.replace('files = ["../dbc/vehicle.dbc"]', files)
    p = tmp_path / f"gw-{uuid.uuid4().hex[:6]}.toml"
    p.write_text(body + "\n[gateway]\nenabled = true\nlisten_only = false\n" + gateway + "\n")
    return p


def test_output_id_used_by_the_input_dbc_is_refused_naming_key_and_id(tmp_path):
    dbc = output_dbc(tmp_path, frame_id=WHEEL_SPEEDS)
    with pytest.raises(GatewayError) as e:
        Gateway.from_config(load_config(config(tmp_path, f'dbc = "{dbc}"')), channel="can0")
    msg = str(e.value)
    assert "\n" not in msg and "gateway.dbc" in msg and "CANEST_VELOCITY (0xB0)" in msg
    assert "WHEEL_SPEEDS (vehicle.dbc)" in msg and "bus can0" in msg
    # listed explicitly: the key is gateway.messages
    cfg = config(tmp_path, f'dbc = "{dbc}"\nmessages = ["CANEST_STATUS", "CANEST_VELOCITY"]')
    with pytest.raises(GatewayError, match=r"gateway\.messages: CANEST_VELOCITY \(0xB0\)"):
        Gateway.from_config(load_config(cfg), channel="can0")
    # not enabled: nothing of it is sent, so nothing to refuse
    ok = Gateway.from_config(load_config(config(tmp_path, f'dbc = "{dbc}"\nmessages = ["CANEST_MASS"]')),
                             channel="can0")
    assert WHEEL_SPEEDS not in ok.own_ids and ok.tx.safety.rules.keys() == {0x6A6}
    # listen-only: nothing is sent, so nothing to refuse (it may decode another canest's output)
    quiet = config(tmp_path, f'dbc = "{dbc}"').read_text().replace("listen_only = false", "listen_only = true")
    (tmp_path / "quiet.toml").write_text(quiet)
    assert not Gateway.from_config(load_config(tmp_path / "quiet.toml"), channel="can0").tx.safety.transmitting


def test_input_ids_count_on_their_own_bus_only_and_by_frame_format(tmp_path):
    dbc = output_dbc(tmp_path, frame_id=WHEEL_SPEEDS)
    cfg = load_config(config(tmp_path, f'dbc = "{dbc}"', dbc_channels=["can1"]))
    assert Gateway.from_config(cfg, channel="can0").own_ids[WHEEL_SPEEDS] is False   # vehicle.dbc is can1's
    with pytest.raises(GatewayError, match="bus can1"):
        Gateway.from_config(cfg, channel="can1")
    # a 29-bit 0x0B0 is another frame than the 11-bit WHEEL_SPEEDS
    ext = output_dbc(tmp_path, frame_id=0x80000000 | WHEEL_SPEEDS)
    gw = Gateway.from_config(load_config(config(tmp_path, f'dbc = "{ext}"')), channel="can0")
    assert gw.own_ids[WHEEL_SPEEDS] is True


def test_daemon_refuses_at_start_before_logging(tmp_path):
    from canest.daemon.loop import Daemon

    dbc = output_dbc(tmp_path, frame_id=WHEEL_SPEEDS)
    d = Daemon(load_config(config(tmp_path, f'dbc = "{dbc}"')), "virtual", [f"r-{uuid.uuid4().hex[:6]}"],
               tmp_path / "logs")
    with pytest.raises(ConfigError, match=r"CANEST_VELOCITY \(0xB0\)"):
        d.run(duration=1.0)
    assert not list((tmp_path / "logs").glob("*.mcap")) and d.out is None


def test_cycle_time_below_the_cap_is_clamped_with_a_warning(tmp_path, caplog):
    dbc = output_dbc(tmp_path, cycle_ms=1)
    gw = Gateway.from_config(load_config(config(tmp_path, f'dbc = "{dbc}"')))
    (w,) = gw.warnings
    assert "gateway.min_period_s: CANEST_VELOCITY (0x6A1)" in w and "1 ms" in w and "10 ms" in w
    assert w in caplog.text
    assert gw.outputs["CANEST_VELOCITY"].cycle_s == 0.01
    assert gw.tx.safety.rules[VELOCITY].window_s == 0.01
    assert gw.outputs["CANEST_MASS"].cycle_s == 0.1        # slower ones as the DBC says
    # per message: slower than the DBC
    gw = Gateway.from_config(load_config(config(tmp_path, "[gateway.message_min_period_s]\nCANEST_FX = 0.05")))
    assert gw.outputs["CANEST_FX"].cycle_s == 0.05 and "gateway.message_min_period_s.CANEST_FX" in gw.warnings[0]
    assert gw.outputs["CANEST_FY"].cycle_s == 0.02


@pytest.mark.parametrize("body, key", [
    ("[gateway.message_min_period_s]\nCANEST_NOPE = 0.05", "gateway.message_min_period_s: CANEST_NOPE"),
    ("min_period_s = 0.0001", "gateway.min_period_s"),
    ("[gateway.message_min_period_s]\nCANEST_FX = 0", "gateway.message_min_period_s.CANEST_FX"),
])
def test_rate_cap_config_errors_are_one_line_naming_the_key(tmp_path, body, key):
    with pytest.raises(ConfigError) as e:
        Gateway.from_config(load_config(config(tmp_path, body)))
    assert key in str(e.value) and "\n" not in str(e.value)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def rate_gateway(tmp_path, bus, clock):
    cfg = config(tmp_path, f'dbc = "{output_dbc(tmp_path, cycle_ms=1)}"\nmessages = ["CANEST_VELOCITY"]')
    return Gateway.from_config(load_config(cfg), bus=bus, clock=clock)


def read_all(rx):
    out = []
    while (m := rx.recv(0)) is not None:
        out.append(m)
    return out


def test_rate_cap_holds_on_the_bus(tmp_path):
    """A 1 ms message (cap 10 ms), refreshed and serviced every 0.1 ms for 2 s: 100 frames/s on
    the bus; frames tried directly at 10 kHz, past the scheduler: at most max_burst (2) in any
    10 ms, none closer than min_interval_fraction × 10 ms, on average one per 10 ms."""
    ch = f"rc-{uuid.uuid4().hex[:6]}"
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        clock = Clock()
        gw = rate_gateway(tmp_path, tx, clock)
        times = []
        gw.on_sent.append(lambda om, data, now: times.append(now))
        for k in range(20000):
            clock.t = 1000.0 + k * 1e-4
            gw.publish([Estimate("vx_mps", 10.0, 0.1, True, clock.t, "velocity")])
        assert len(read_all(rx)) == len(times) and 199 <= len(times) <= 201
        assert min(b - a for a, b in zip(times, times[1:])) >= 0.007 - 1e-9
        clock = Clock()
        gw = rate_gateway(tmp_path, tx, clock)
        tried = []
        for k in range(20000):
            clock.t = 1000.0 + k * 1e-4
            if gw.tx.send(VELOCITY, bytes(8)):
                tried.append(clock.t)
        assert len(read_all(rx)) == len(tried) <= 2 + 200
        assert min(b - a for a, b in zip(tried, tried[1:])) >= 0.005 - 1e-9
        assert all(sum(1 for u in tried if t <= u < t + 0.01) <= 2 for t in tried)
    finally:
        tx.shutdown()
        rx.shutdown()
