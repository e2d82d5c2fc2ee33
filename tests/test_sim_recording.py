"""The simulator's CAN log: it decodes back to the sensor values within their quantization, with
valid counters and checksums, at the DBC cycle times, deterministically, and the truth files hold
what the estimators are judged against."""
from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from canest.cli import main
from canest.config import load_config
from canest.decode import checksum as cks
from canest.sim.params import G
from canest.sim.recording import T0, write_recording
from canest.sim.run import run_scenario
from canest.sim.sensors import build_frames
from canest.sim.vehicle import TRUTH

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "config" / "demo-ev.toml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(CFG)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))


@pytest.fixture(scope="module")
def braking(cfg):
    return run_scenario("braking", seed=3, duration_s=14.0, config=cfg)


@pytest.fixture(scope="module")
def braking_log(braking, tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "braking.log"
    res = write_recording(braking, out)
    return res


def _read(path):
    return list(can.LogReader(str(path)))


def test_frames_decode_back_to_the_sensor_values(braking, braking_log, db):
    frames = {f.frame_id: f for f in build_frames(braking, braking.seed)}
    msgs = _read(braking_log["log"])
    assert len(msgs) == braking_log["frames"] == sum(len(f.t) for f in frames.values())
    by_id: dict[int, list] = {}
    for m in msgs:
        by_id.setdefault(m.arbitration_id, []).append(m)
    assert set(by_id) == set(frames)
    for fid, ms in by_id.items():
        mf = frames[fid]
        msg = db.get_message_by_frame_id(fid)
        ts = np.array([m.timestamp for m in ms])
        np.testing.assert_allclose(ts, mf.t + T0, atol=1e-6)       # one clock, microseconds
        dec = [msg.decode(bytes(m.data), decode_choices=False) for m in ms]
        for sig in msg.signals:
            if sig.name not in mf.values:
                continue
            want = np.clip(mf.values[sig.name], sig.minimum, sig.maximum)
            got = np.array([d[sig.name] for d in dec], dtype=float)
            np.testing.assert_allclose(got, want, atol=sig.scale / 2 * 1.0001 + 1e-9,
                                       err_msg=f"{msg.name}.{sig.name}")
        # counters count, checksums check
        names = {s.name for s in msg.signals}
        if "COUNTER" in names:
            c = np.array([d["COUNTER"] for d in dec], dtype=int)
            assert np.all(np.diff(c) % 16 == 1), msg.name
        if "CHECKSUM" in names:
            byte = 7
            for m in ms[:50]:
                assert cks.get("crc8_sae_j1850").compute(fid, bytes(m.data), byte) == m.data[byte]


def test_canest_decoder_accepts_every_frame(braking_log, cfg):
    from canest.decode import Decoder
    from canest.frame import FrameBatch, Frame

    dec = Decoder.from_config(cfg)
    batch = FrameBatch.from_frames([Frame.from_can_message(m) for m in _read(braking_log["log"])])
    dec.decode_batch(batch)
    s = dec.stats.as_dict()
    assert s["invalid_frames"] == 0 and s["unknown_id_frames"] == 0
    assert s["decoded"] == braking_log["frames"]


def test_messages_at_their_cycle_times(braking_log, db):
    msgs = _read(braking_log["log"])
    for fid in {m.arbitration_id for m in msgs}:
        ts = np.array([m.timestamp for m in msgs if m.arbitration_id == fid])
        cyc = db.get_message_by_frame_id(fid).cycle_time / 1000.0
        d = np.diff(ts)
        assert np.median(d) == pytest.approx(cyc, abs=5e-4)
        assert d.min() > 0.5 * cyc


def test_sensor_values_follow_the_truth(braking, braking_log, db):
    """Decoded wheel speeds (km/h) and accelerations against the truth series."""
    tr = braking.out.truth
    t = tr[:, TRUTH["t"]] + T0
    msgs = _read(braking_log["log"])
    ws = db.get_message_by_name("WHEEL_SPEEDS")
    m = [x for x in msgs if x.arbitration_id == ws.frame_id]
    tm = np.array([x.timestamp for x in m])
    fl = np.array([ws.decode(bytes(x.data))["WHEEL_SPEED_FL"] for x in m])
    truth_fl = np.interp(tm, t, np.abs(tr[:, TRUTH["omega_fl"]])) * braking.params.wheel_radius_m * 3.6
    moving = truth_fl > 3.0
    err = fl[moving] - truth_fl[moving]
    assert abs(err.mean()) < 0.05 and err.std() < 0.1          # noise 0.008 m/s + 1/32 km/h steps
    imu = db.get_message_by_name("IMU")
    m = [x for x in msgs if x.arbitration_id == imu.frame_id]
    tm = np.array([x.timestamp for x in m])
    ax = np.array([imu.decode(bytes(x.data))["ACCEL_X"] for x in m])
    truth_ax = np.interp(tm, t, tr[:, TRUTH["a_x"]] + G * np.sin(tr[:, TRUTH["grade"]]))
    S = braking.params.sensors
    resid = ax - truth_ax
    # bias + the mounting pitch (−g φ) + IMU lever arm (no yaw here) + noise
    assert resid.mean() == pytest.approx(S.accel_bias[0] - G * S.imu_mount_pitch_rad, abs=0.02)
    assert resid.std() < 0.08


def test_deterministic_for_a_seed(cfg, tmp_path):
    logs = []
    for i, seed in enumerate((5, 5, 6)):
        r = run_scenario("city", seed=seed, duration_s=8.0, config=cfg)
        res = write_recording(r, tmp_path / f"c{i}.log.gz")
        logs.append(res["log"].read_bytes() + res["truth_csv"].read_bytes())
    assert logs[0] == logs[1]
    assert logs[0] != logs[2]


def test_seatbelts_follow_occupancy_and_truth_files(cfg, tmp_path, db):
    r = run_scenario("standstill", seed=0, duration_s=14.0, config=cfg)
    res = write_recording(r, tmp_path / "s.log.gz")
    assert res["truth_csv"].name == "s.truth.csv.gz"
    truth = json.loads(res["truth_json"].read_text())
    lc = truth["load_cases"]
    assert [c["seatbelts"]["passenger"] for c in lc] == [False, True]
    t_in = lc[1]["t"]
    assert lc[1]["mass_kg"] == pytest.approx(lc[0]["mass_kg"] + 64.0)
    assert lc[1]["cog_to_front_axle_m"] != lc[0]["cog_to_front_axle_m"]
    sb = db.get_message_by_name("SEATBELTS")
    rows = [(m.timestamp, sb.decode(bytes(m.data), decode_choices=False)) for m in _read(res["log"])
            if m.arbitration_id == sb.frame_id]
    for ts, d in rows:
        assert d["SEATBELT_DRIVER"] == 1
        if ts > t_in + 0.01:
            assert d["SEATBELT_PASSENGER"] == 1
        elif ts < t_in - 0.01:
            assert d["SEATBELT_PASSENGER"] == 0
    for key in ("mass_kg", "rolling_resistance_coeff", "drag_area_m2", "cog_to_front_axle_m",
                "yaw_inertia_kgm2", "wheel_inertia_kgm2"):
        assert key in truth["vehicle"]
    assert truth["seed"] == 0 and truth["scenario"] == "standstill" and truth["t0"] == T0
    assert set(truth["brakes"]["gain_nm_per_pa"]) == {"fl", "fr", "rl", "rr"}
    with gzip.open(res["truth_csv"], "rt") as fh:
        rd = csv.reader(fh)
        head = next(rd)
        first = next(rd)
    for c in ("t", "v_x", "v_y", "yaw_rate", "a_x", "a_y", "grade", "mu_fl", "slip_rr", "fx_fl",
              "fy_rr", "fz_rl", "fy_front", "fy_rear", "brake_torque_fl", "motor_torque_front",
              "motor_torque_front_reported", "mass", "l_f", "yaw_inertia", "occupied_passenger"):
        assert c in head
    assert float(first[0]) == pytest.approx(T0)


def test_excitation_windows_in_the_truth(cfg, tmp_path):
    r = run_scenario("excitation_wet", seed=0, config=cfg)
    res = write_recording(r, tmp_path / "e.log")
    ex = json.loads(res["truth_json"].read_text())["excitations"]
    assert [e["hold"] for e in ex] == ["brake", "regen"]
    for e in ex:
        assert e["mu"] == pytest.approx(0.6)
        assert e["t_end"] - e["t_start"] > 3.0
        assert e["max_friction_utilization"] > 0.6       # into the tyre's nonlinear range
        assert 0.5e5 < e["slip_stiffness_n"] < 3e5
        assert e["max_slip"] > 0.05


def test_cli_simulate(tmp_path, capsys):
    out = tmp_path / "x.asc"
    assert main(["simulate", "--scenario", "lane_change", "--duration", "3", "--out", str(out),
                 "--no-progress"]) == 0
    assert (tmp_path / "x.truth.json").is_file() and (tmp_path / "x.truth.csv").is_file()
    assert len(list(can.LogReader(str(out)))) > 2000
    assert main(["simulate", "--list"]) == 0
    assert "excitation_snow" in capsys.readouterr().out
    assert main(["simulate", "--scenario", "nope", "--out", str(out)]) == 2
    assert main(["simulate", "--scenario", "city", "--out", str(tmp_path / "no" / "x.log")]) == 2


def test_scenario_from_toml(tmp_path, cfg):
    p = tmp_path / "s.toml"
    p.write_text('name = "toml-drive"\nduration_s = 6\n[load]\noccupants = { driver = 70.0 }\n'
                 'cargo_kg = 30.0\n[[road.segments]]\nstart_m = 0.0\nsurface = "snow"\n'
                 '[[drive]]\nkind = "accelerate"\nto_kmh = 20\n[[drive]]\nkind = "cruise"\n'
                 'speed_kmh = 20\nduration_s = 2\n')
    r = run_scenario(str(p), seed=0, config=cfg)
    assert r.scenario.name == "toml-drive"
    assert r.out.truth[:, TRUTH["mu_fl"]].max() == pytest.approx(0.3)
    assert r.out.truth[-1, TRUTH["v_x"]] > 4.0
    bad = tmp_path / "b.toml"
    bad.write_text('name = "b"\nduration_s = 1\n[[drive]]\nkind = "fly"\n')
    with pytest.raises(ValueError, match="unknown manoeuvre"):
        run_scenario(str(bad), config=cfg)


def test_mcap_output_holds_the_same_frames(braking, braking_log, tmp_path):
    from canest.io.mcap import iter_mcap_frames

    res = write_recording(braking, tmp_path / "b.mcap")
    got = [r.batch for r in iter_mcap_frames(res["log"])]
    ts = np.concatenate([b.timestamp for b in got])
    data = np.concatenate([b.data[:, :8] for b in got])
    ids = np.concatenate([b.arbitration_id for b in got])
    ref = _read(braking_log["log"])
    assert len(ts) == len(ref)
    np.testing.assert_allclose(ts, [m.timestamp for m in ref], atol=1e-6)
    assert ids.tolist() == [m.arbitration_id for m in ref]
    for k in range(0, len(ref), 997):
        n = len(ref[k].data)
        assert bytes(data[k, :n]) == bytes(ref[k].data)


def test_gnss_yaw_rate_and_steering_follow_the_truth(cfg, db, tmp_path):
    """GNSS (1 Hz, late by its latency), yaw rate and steering wheel angle on a left circle."""
    import math

    r = run_scenario("cornering", seed=1, duration_s=14.0, config=cfg)
    res = write_recording(r, tmp_path / "c.log")
    tr = r.out.truth
    t = tr[:, TRUTH["t"]] + T0
    S = r.params.sensors
    msgs = _read(res["log"])

    def decoded(name):
        m = db.get_message_by_name(name)
        rows = [(x.timestamp, m.decode(bytes(x.data), decode_choices=False)) for x in msgs
                if x.arbitration_id == m.frame_id]
        return np.array([a for a, _ in rows]), rows

    ts, rows = decoded("GPS_POSITION")
    lat = np.array([d["GPS_LATITUDE"] for _, d in rows])
    lon = np.array([d["GPS_LONGITUDE"] for _, d in rows])
    lat0, lon0 = S.gps_origin_deg
    yn = np.radians(lat - lat0) * 6_378_137.0
    xe = np.radians(lon - lon0) * 6_378_137.0 * math.cos(math.radians(lat0))
    tf = ts - S.tx_latency_s - S.gps_latency_s          # when the fix was taken
    ex = xe - np.interp(tf, t, tr[:, TRUTH["x_east"]])
    ey = yn - np.interp(tf, t, tr[:, TRUTH["y_north"]])
    assert len(ts) >= 13 and np.hypot(ex, ey).max() < 6.0
    ts, rows = decoded("GPS_VELOCITY")
    spd = np.array([d["GPS_SPEED"] for _, d in rows])
    hdg = np.array([d["GPS_HEADING"] for _, d in rows])
    tf = ts - S.tx_latency_s - S.gps_latency_s
    np.testing.assert_allclose(spd, np.interp(tf, t, tr[:, TRUTH["v_x"]]), atol=0.25)
    # compass course: north at the start, turning left (counter-clockwise) = decreasing course
    psi = np.interp(tf, t, tr[:, TRUTH["heading"]])
    want = np.degrees(math.pi / 2 - psi) % 360.0
    dh = (hdg - want + 180.0) % 360.0 - 180.0
    assert np.abs(dh).max() < 3.0
    ts, rows = decoded("IMU")
    yaw = np.radians([d["YAW_RATE"] for _, d in rows])
    np.testing.assert_allclose(yaw - np.interp(ts - S.tx_latency_s, t, tr[:, TRUTH["yaw_rate"]]),
                               S.gyro_bias_rad_s[2], atol=6 * S.gyro_noise_rad_s)
    assert np.interp(ts, t, tr[:, TRUTH["yaw_rate"]]).max() > 0.15     # a left turn: r > 0
    ts, rows = decoded("STEERING")
    sw = np.radians([d["STEERING_WHEEL_ANGLE"] for _, d in rows])
    want = np.interp(ts - S.tx_latency_s, t, tr[:, TRUTH["delta"]]) * r.params.steering_ratio
    np.testing.assert_allclose(sw, want, atol=6 * S.steering_noise_rad + np.radians(0.1) + 0.01)


@pytest.mark.parametrize("name", sorted(__import__("canest.sim.scenarios", fromlist=["LIBRARY"]).LIBRARY))
def test_every_library_scenario_starts_cleanly(name, cfg):
    r = run_scenario(name, seed=0, duration_s=3.0, config=cfg)
    assert np.all(np.isfinite(r.out.truth)) and np.all(np.isfinite(r.out.src))
    assert r.manoeuvres and r.manoeuvres[0]["t_start"] == 0.0


def test_mu_by_segment_under_each_wheel_and_excitations_per_surface(cfg):
    from canest.sim.recording import truth_json

    r = run_scenario("excitation_surfaces", seed=0, config=cfg)
    d = truth_json(r, t0=0.0)
    assert [e["mu"] for e in d["excitations"]] == [1.0, 0.6, 0.3]
    segs = d["road"]["segments"]
    for e, s in zip(d["excitations"], segs):
        assert s["t_start"] <= e["t_start"] and e["t_end"] <= s["t_end"]
    tr = r.out.truth
    dist, lf = tr[:, TRUTH["distance"]], tr[:, TRUTH["l_f"]]
    L = r.params.wheelbase_m
    for w, pos in (("fl", dist + lf), ("rr", dist - (L - lf))):
        mu = tr[:, TRUTH["mu_" + w]]
        k = int(np.argmax(mu < 1.0))                      # this wheel reaches the wet segment
        assert pos[k - 1] < 400.0 <= pos[k] + 0.2
    assert segs[1]["t_start"] == pytest.approx(tr[int(np.argmax(dist >= 400.0)), TRUTH["t"]], abs=0.011)


@pytest.mark.parametrize("body, needle", [
    ('[load]\noccupants = { pilot = 80.0 }\n', "no seat named 'pilot'"),
    ('[vehicle]\nwings = 2\n', "vehicle.wings"),
    ('[[drive]]\nkind = "standstill"\noccupants = { trunk = 1.0 }\n', "drive[0]"),
    ('[[drive]]\nkind = "cruise"\nspeed = 3\n', "drive[0] (cruise)"),
])
def test_cli_rejects_bad_scenarios_with_a_message(tmp_path, capsys, body, needle):
    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\nduration_s = 1\n' + body)
    assert main(["simulate", "--scenario", str(p), "--out", str(tmp_path / "x.log"), "--no-progress"]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "x.log").exists()


def test_cli_rejects_bad_numbers(tmp_path):
    out = str(tmp_path / "x.log")
    assert main(["simulate", "--scenario", "city", "--seed", "-1", "--out", out]) == 2
    assert main(["simulate", "--scenario", "city", "--duration", "0", "--out", out]) == 2


def test_optional_body_roll_and_pitch_reach_the_imu(cfg):
    """With roll/pitch gradients the accelerometer sees g·φ laterally and −g·θ_b longitudinally
    (a production car's lateral accelerometer over-reads in a steady turn by K_φ a_y)."""
    from dataclasses import replace

    sc = __import__("canest.sim.scenarios", fromlist=["get_scenario"]).get_scenario("cornering")
    sc = replace(sc, vehicle={"sensors": {"body_roll_gradient_rad_per_g": 0.07,
                                          "body_pitch_gradient_rad_per_g": 0.025}})
    r = run_scenario(sc, seed=0, duration_s=14.0, config=cfg)
    imu = {f.name: f for f in build_frames(r, 0)}["IMU"]
    rows = imu.sample_rows
    ay_true = r.out.src[rows, __import__("canest.sim.vehicle", fromlist=["SRC"]).SRC["a_y"]]
    steady = (rows * r.out.dt > 6.0) & (rows * r.out.dt < 11.0)
    S = r.params.sensors
    meas = imu.values["ACCEL_Y"][steady] - S.accel_bias[1]
    assert ay_true[steady].mean() > 1.5
    assert meas.mean() == pytest.approx(ay_true[steady].mean() * (1 + 0.07), rel=0.01)
    rates = {f.name: f for f in build_frames(r, 0)}["IMU_RATES"]
    roll = np.radians(rates.values["ROLL_RATE"]) - S.gyro_bias_rad_s[0]
    tr = rates.sample_rows * r.out.dt
    phi = np.cumsum(roll) * 0.01                          # the body rolled in at the corner entry
    k = int(np.searchsorted(tr, 8.0))
    assert phi[k] == pytest.approx(0.07 * ay_true[steady].mean() / G, rel=0.2)
