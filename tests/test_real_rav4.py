"""The real RAV4 drive (comma2k19): canest's decoding reproduces comma.ai's independently decoded
wheel speeds and steering angle, through the CLI contract (CSV long form) and the library."""
import csv
import io
import math

import numpy as np
import pytest

from canest.cli import main
from canest.config import load_config
from canest.pipeline import replay

from conftest import RAV4


def _ref(name):
    with open(RAV4 / name) as f:
        rows = list(csv.DictReader(f))
    return rows


def _decode_csv(capsys, *extra):
    rc = main(["decode", str(RAV4 / "can.log"), "--config", str(RAV4.parents[1] / "config" / "rav4.toml"),
               "--format", "csv", *extra])
    out = capsys.readouterr().out
    assert rc == 0
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["timestamp", "channel", "message", "signal", "value"]
    return rows[1:]


def test_wheel_speeds_reproduce_reference_csv(capsys):
    rows = _decode_csv(capsys, "--signals", "WHEEL_SPEEDS")
    by_t = {}
    for ts, ch, msg, sig, val in rows:
        assert ch == "can0" and msg == "WHEEL_SPEEDS"
        by_t.setdefault(ts, {})[sig] = float(val)
    ref = _ref("wheel_speed.csv")
    assert len(by_t) == len(ref) == 4974
    for (ts, d), r in zip(by_t.items(), ref):
        assert float(ts) == pytest.approx(float(r["t"]), abs=1e-4)
        for w in ("fl", "fr", "rl", "rr"):
            kph = d[f"WHEEL_SPEED_{w.upper()}"]
            # reference in m/s printed with 9 significant digits: exact up to that rounding
            assert kph / 3.6 == pytest.approx(float(r[f"{w}_mps"]), rel=1e-8, abs=6e-9)


def test_steering_angle_reproduces_reference_csv(capsys):
    rows = _decode_csv(capsys, "--signals", "STEER_ANGLE_SENSOR.STEER_ANGLE,STEER_ANGLE_SENSOR.STEER_FRACTION")
    by_t = {}
    for ts, ch, msg, sig, val in rows:
        by_t.setdefault(ts, {})[sig] = float(val)
    ref = _ref("steering_angle.csv")
    assert len(by_t) == len(ref)
    # comma.ai's angle is STEER_ANGLE + STEER_FRACTION (the DBC's coarse and fine parts)
    for d, r in zip(by_t.values(), ref):
        assert d["STEER_ANGLE"] + d["STEER_FRACTION"] == pytest.approx(float(r["angle_deg"]), abs=1e-9)


def test_roles_in_si_match_reference(rav4_config_path):
    loaded = load_config(rav4_config_path)
    from canest.signals import SeriesStore
    from canest.decode import Decoder
    from canest.io.sources import iter_recording

    dec = Decoder.from_config(loaded)
    store = SeriesStore(loaded, dec)
    for r in iter_recording(RAV4 / "can.log"):
        for c in dec.decode_batch(r.batch):
            store.add(c)
    t, w, ok = store.series("wheel_speed_fl")
    ref = _ref("wheel_speed.csv")
    fl = np.array([float(r["fl_mps"]) for r in ref])
    assert ok.all() and len(w) == len(fl)
    np.testing.assert_allclose(w * loaded.vehicle.wheel_radius_m, fl, atol=1e-8)  # rad/s at r_w
    # comma's speed.csv is the mean of the four wheel speeds: check it from our SI roles
    sp = _ref("speed.csv")
    ws = np.mean([store.series(f"wheel_speed_{w}")[1] for w in ("fl", "fr", "rl", "rr")], axis=0)
    v_ref = np.array([float(r["speed_mps"]) for r in sp])
    assert len(v_ref) == len(ws)
    np.testing.assert_allclose(ws * loaded.vehicle.wheel_radius_m, v_ref, rtol=1e-8, atol=1e-8)


def test_replay_main_job_mcap_and_summary(tmp_path, rav4_config_path):
    from mcap.reader import make_reader

    out, summ = tmp_path / "rav4.mcap", tmp_path / "rav4.json"
    res = replay(RAV4 / "can.log", load_config(rav4_config_path), out_mcap=out, summary_path=summ)
    s = res.summary
    assert s["frames"] == 98800 == s["decoded_frames"] + s["invalid_frames"] + s["unknown_id_frames"]
    assert s["decode_errors"] == 0 and s["invalid_frames"] == 0
    assert s["duration_s"] == pytest.approx(59.99, abs=0.01)
    assert s["roles"]["wheel_speed_fl"]["samples"] == 4974
    assert isinstance(s["estimates"], dict)
    # read back with the mcap library's own (seeking) reader
    with open(out, "rb") as f:
        r = make_reader(f)
        summ_rec = r.get_summary()
        counts = summ_rec.statistics.channel_message_counts
        topics = {summ_rec.channels[c].topic: n for c, n in counts.items()}
        import json
        assert "/can/frames" not in topics
        assert sum(json.loads(m.data)["count"] for _s, _c, m in r.iter_messages(topics=["/can/frame_batches"])) == 98800
        assert topics["/signals/WHEEL_SPEEDS"] == 4974
        schemas = {s.name: s.encoding for s in summ_rec.schemas.values()}
        assert schemas["canest.CanFrameBatch"] == "jsonschema"
        for schema, channel, message in r.iter_messages(topics=["/signals/WHEEL_SPEEDS"]):
            d = json.loads(message.data)
            assert set(d["timestamp"]) == {"sec", "nsec"}
            assert message.log_time == d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"]
            assert d["signals"]["WHEEL_SPEED_FL"] == pytest.approx(8.01666667 * 3.6, abs=1e-6)
            break
    # replaying canest's own MCAP gives the same frames and decoded counts
    res2 = replay(out, load_config(rav4_config_path))
    for k in ("frames", "decoded_frames", "invalid_frames", "unknown_id_frames", "roles"):
        assert res2.summary[k] == s[k]


def test_combustion_car_holds_torque_based_priors(rav4_config_path):
    """The RAV4 reports engine torque, not EM torque: the wheels' drive torque is unknown, so the
    torque-as-sensor estimates (mass, f_r, C_dA, brake gains, F_x) must hold their priors,
    invalid — while v_x (wheel speeds + accelerometer) follows the car's own speed."""
    import csv

    loaded = load_config(rav4_config_path)
    e = replay(RAV4 / "can.log", loaded).summary["estimates"]
    assert e["mass_kg"] == pytest.approx(loaded.vehicle.mass_kg) and e["mass_kg_valid"] is False
    assert e["rolling_resistance_coeff_valid"] is False and e["drag_area_m2_valid"] is False
    assert all(e[f"fx_{w}_n_valid"] is False for w in ("fl", "fr", "rl", "rr"))
    sp = list(csv.DictReader(open(RAV4 / "speed.csv")))
    assert e["vx_mps_valid"] is True
    assert e["vx_mps"] == pytest.approx(float(sp[-1]["speed_mps"]), abs=0.3)
