"""The gateway's encoder against an independent reader: cantools decoding of ``dbc/canest.dbc`` and a
bitwise CRC-8 SAE J1850; values, std, valid bits, units, counters, staleness."""
import math

import pytest

from canest.config import load_config
from canest.estimators.base import Estimate
from canest.gateway import Gateway, build_outputs

from gateway_helpers import ROOT, counter_of, crc8_sae_j1850, e2e_ok, output_db


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


class ListBus:
    """A python-can-like bus that keeps what was sent."""

    def __init__(self):
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)


def make_gateway(tmp_path, body="", clock=None):
    cfg = (ROOT / "config" / "demo-ev.toml").read_text().replace(
        'files = ["../dbc/vehicle.dbc"]', f'files = ["{ROOT / "dbc" / "vehicle.dbc"}"]')
    p = tmp_path / "gw.toml"
    p.write_text(cfg + "\n[gateway]\nenabled = true\nlisten_only = false\n"
                 f'dbc = "{ROOT / "dbc" / "canest.dbc"}"\n' + body)
    bus = ListBus()
    gw = Gateway.from_config(load_config(p), bus=bus, clock=clock or Clock())
    return gw, bus


def E(name, value, std=0.0, valid=True, t=0.0):
    return Estimate(name, value, std, valid, t, "test")


def test_crc_reference_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850


def test_values_std_valid_units_and_e2e(tmp_path):
    clock = Clock()
    gw, bus = make_gateway(tmp_path, clock=clock)
    ests = [E("vx_mps", 23.456, 0.12), E("mass_kg", 1987.3, 41.0),
            E("brake_gain_fl", 2.1e-4, 0.0, True), E("brake_gain_fr", 2.2e-4), E("brake_gain_rl", 1.1e-4),
            E("brake_gain_rr", 1.0e-4, valid=False),
            E("rolling_resistance_coeff", 0.0112, 0.0008), E("drag_area_m2", 0.71, math.nan)]
    gw.publish(ests)
    db = output_db()
    by_id = {m.arbitration_id: m for m in bus.sent}
    for m in bus.sent:
        assert e2e_ok(m.arbitration_id, m.data)
        assert counter_of(db, m.arbitration_id, m.data) == 0
    v = db.decode_message(0x6A1, by_id[0x6A1].data)
    assert v["VX_MPS"] == pytest.approx(23.46, abs=0.005) and v["VX_MPS_STD"] == pytest.approx(0.12, abs=0.005)
    assert v["VX_MPS_VALID"] == 1
    mass = db.decode_message(0x6A6, by_id[0x6A6].data)
    assert mass["MASS_KG"] == pytest.approx(1987.3, abs=0.05) and mass["MASS_KG_STD"] == pytest.approx(41.0)
    bg = db.decode_message(0x6A9, by_id[0x6A9].data)
    assert bg["BRAKE_GAIN_FL"] == pytest.approx(21.0, abs=0.05)  # 2.1e-4 N·m/Pa = 21 Nm/bar
    assert (bg["BRAKE_GAIN_FL_VALID"], bg["BRAKE_GAIN_RR_VALID"]) == (1, 0)
    res = db.decode_message(0x6A7, by_id[0x6A7].data)
    assert res["ROLLING_RESISTANCE_COEFF_VALID"] == 1 and res["DRAG_AREA_M2_VALID"] == 1
    assert res["DRAG_AREA_M2_STD"] == pytest.approx(1.023)  # unknown std: the largest it can carry
    # nothing published for the slips or forces: sent, but with the group bit cleared
    assert db.decode_message(0x6A2, by_id[0x6A2].data)["SLIP_VALID"] == 0
    assert db.decode_message(0x6A3, by_id[0x6A3].data)["FX_VALID"] == 0
    # actuation is off by default: the excitation request is never among the output
    assert 0x6AB not in by_id


def test_cycle_times_counters_and_staleness(tmp_path):
    clock = Clock()
    gw, bus = make_gateway(tmp_path, 'messages = ["CANEST_VELOCITY", "CANEST_MASS"]\n', clock=clock)
    db = output_db()
    gw.publish([E("vx_mps", 10.0, 0.1), E("mass_kg", 1900.0, 10.0)])
    # 1 s of wall time in 1 ms steps; estimates refreshed for the first 0.5 s only
    for k in range(1, 1001):
        clock.t = 100.0 + k * 0.001
        if k <= 500:
            if k % 10 == 0:
                gw.publish([E("vx_mps", 10.0 + k * 0.001, 0.1), E("mass_kg", 1900.0, 10.0)])
        else:
            gw.service()
    vel = [m for m in bus.sent if m.arbitration_id == 0x6A1]
    mass = [m for m in bus.sent if m.arbitration_id == 0x6A6]
    assert 49 <= len(vel) <= 51 and 10 <= len(mass) <= 11  # 20 ms and 100 ms cycles
    counters = [counter_of(db, 0x6A1, m.data) for m in vel]
    assert counters == [i % 16 for i in range(len(vel))]
    valid = [db.decode_message(0x6A1, m.data)["VX_MPS_VALID"] for m in vel]
    # stale after 5 cycles (100 ms) without a refresh: invalid from then on, never frozen-valid
    first_invalid = valid.index(0)
    assert all(v == 1 for v in valid[:first_invalid]) and all(v == 0 for v in valid[first_invalid:])
    assert 0.55 <= (first_invalid * 0.02) <= 0.65


def test_out_of_range_and_nan_are_invalid(tmp_path):
    gw, bus = make_gateway(tmp_path, 'messages = ["CANEST_VELOCITY", "CANEST_FZ"]\n')
    db = output_db()
    gw.publish([E("vx_mps", 400.0, 0.1), E("fz_fl_n", math.nan), E("fz_fr_n", 4000.0),
                E("fz_rl_n", 4000.0), E("fz_rr_n", 4000.0)])
    v = db.decode_message(0x6A1, bus.sent[0].data)
    assert v["VX_MPS_VALID"] == 0 and v["VX_MPS"] == pytest.approx(327.67)
    fz = db.decode_message(0x6A4, bus.sent[1].data)
    assert fz["FZ_VALID"] == 0 and fz["FZ_FL_N"] == 0


def test_listen_only_by_default_sends_nothing(tmp_path):
    cfg = (ROOT / "config" / "demo-ev.toml").read_text().replace(
        'files = ["../dbc/vehicle.dbc"]', f'files = ["{ROOT / "dbc" / "vehicle.dbc"}"]')
    p = tmp_path / "c.toml"
    p.write_text(cfg + "\n[gateway]\nenabled = true\n")  # listen_only stays true
    bus = ListBus()
    gw = Gateway.from_config(load_config(p), bus=bus)
    gw.publish([E("vx_mps", 1.0)])
    assert bus.sent == [] and gw.tx.safety.transmitting is False


def test_config_errors_name_the_key(tmp_path):
    from canest.gateway import GatewayError
    with pytest.raises(GatewayError, match="gateway.messages: CANEST_NOPE"):
        make_gateway(tmp_path, 'messages = ["CANEST_NOPE"]\n')
    with pytest.raises(GatewayError, match="actuation"):
        make_gateway(tmp_path, 'messages = ["CANEST_EXCITATION_REQ"]\n')


def test_every_output_signal_is_mapped():
    """The contract: each non-meta signal of canest.dbc maps to an estimate or a status field."""
    outs = build_outputs(output_db())
    assert len(outs) == 12 and all(om.crc == "CRC" and om.counter == "COUNTER" for om in outs.values())
    for om in outs.values():
        assert om.values, om.name
        if om.name not in ("CANEST_STATUS", "CANEST_EXCITATION_REQ"):
            assert om.own_valid or om.group_valid, om.name
