"""canest's user-facing contracts on a vehicle it was not written for.

``tests/data/foreign/`` describes the demo car (same geometry) through another DBC: other message
and signal names, IDs (one 29-bit), byte orders, scalings and units (wheel speeds in rad/s and mph,
accelerations in g, yaw rate clockwise-positive in deg/s, front torque at the wheel, brake pressure
in kPa), a multiplexed IMU message, an IEEE float, a message without a cycle time, counters and
CRCs under other names, seats with other names and DBC tables with ``channels``. The simulator
drives the same scenario and seed through both configs; every command is run the way a user runs
it, and the foreign drive must give what the demo drive gives (within quantization), with the
simulator's truth as the reference.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import re
import shutil
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from canest.cli import main
from canest.config import ConfigError, load_config
from canest.decode import Decoder
from canest.estimators.chain import std_key
from canest.frame import Frame, FrameBatch
from canest.sim.recording import T0
from canest.sim.run import run_scenario
from canest.sim.scenarios import load_scenario_file
from canest.sim.sensors import build_frames

ROOT = Path(__file__).resolve().parents[1]
FOREIGN = ROOT / "tests" / "data" / "foreign"
FCFG = FOREIGN / "foreign.toml"
DEMO_CFG = ROOT / "config" / "demo-ev.toml"
SEATS = {"pilot": "driver", "copilot": "passenger", "back_l": "rear_left", "back_m": "rear_center",
         "back_r": "rear_right"}          # foreign seat → demo seat (same positions)
SEED = 3


def run_cli(argv):
    """``canest ARGV`` in process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:          # argparse
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def demo_scenario(tmp: Path) -> Path:
    """The foreign drive with the demo config's seat names."""
    text = (FOREIGN / "drive.toml").read_text()
    for f, d in SEATS.items():
        text = re.sub(rf"\b{f} =", f"{d} =", text)
    p = tmp / "drive_demo.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def fcfg():
    return load_config(FCFG)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """The same scenario and seed simulated through both configs (``canest simulate``) and
    replayed (``canest replay --out --summary``)."""
    tmp = tmp_path_factory.mktemp("drives")
    res = {}
    for name, cfg, scen in (("foreign", FCFG, FOREIGN / "drive.toml"),
                            ("demo", DEMO_CFG, demo_scenario(tmp))):
        log = tmp / f"{name}.log"
        rc, _, err = run_cli(["simulate", "--scenario", scen, "--config", cfg, "--seed", SEED,
                              "--out", log, "--no-progress"])
        assert rc == 0, err
        rc, _, err = run_cli(["replay", log, "--config", cfg, "--out", tmp / f"{name}.mcap",
                              "--summary", tmp / f"{name}.json", "--no-progress"])
        assert rc == 0, err
        res[name] = dict(log=log, mcap=tmp / f"{name}.mcap", cfg=cfg,
                         summary=json.loads((tmp / f"{name}.json").read_text()),
                         truth=json.loads((tmp / f"{name}.truth.json").read_text()))
    res["tmp"] = tmp
    return res


# --------------------------------------------------------------------------------------------
def test_the_foreign_vehicle_is_foreign(fcfg):
    """The fixture itself: the DBC features and unit conversions the other tests rely on."""
    db = cantools.database.load_file(str(FOREIGN / "foreign.dbc"))
    msgs = {m.name: m for m in db.messages}
    assert msgs["WhlRotFront"].is_extended_frame and msgs["WhlRotFront"].frame_id > 0x7FF
    assert msgs["ImuMux"].is_multiplexed()
    assert msgs["Belts"].cycle_time is None
    assert msgs["GnssVel"].get_signal_by_name("SpdKmh").is_float
    assert msgs["SteerEps"].get_signal_by_name("SteerAngDeg").byte_order == "big_endian"
    demo = {m.name for m in cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc")).messages}
    assert not demo & set(msgs)
    r = fcfg.roles
    assert r["wheel_speed_rr"].per_radius and r["wheel_speed_rr"].factor == pytest.approx(0.44704)
    assert not r["wheel_speed_fl"].per_radius and r["wheel_speed_fl"].factor == 1.0
    assert r["accel_z"].factor == pytest.approx(9.80665)          # DBC unit "g", no unit key
    assert r["yaw_rate"].scale == -1.0
    assert r["em_torque_front"].to_si(900.0, 0.33) == pytest.approx(100.0)   # wheel → shaft
    assert r["brake_pressure_fl"].to_si(5.0, 0.33) == pytest.approx(5000.0)  # kPa
    assert r["gps_speed"].to_si(36.0, 0.33) == pytest.approx(10.0)           # km/h float
    assert {b.role for b in r.values() if b.role.startswith("seatbelt_")} == {f"seatbelt_{s}" for s in SEATS}
    assert fcfg.dbc_files[0].channels == ["can0", "vcan0", "veh"]


def test_bulk_encoder_multiplexed_equals_cantools():
    """The simulator's bulk encoder on the multiplexed IMU: bit-identical to cantools' ``encode``
    with the page's signals, for random values on both pages."""
    from canest.decode.encode import MessageEncoder

    msg = cantools.database.load_file(str(FOREIGN / "foreign.dbc")).get_message_by_name("ImuMux")
    enc = MessageEncoder(msg)
    assert enc.multiplexer_values() == {"ImuPage": [0, 1]}
    rng = np.random.default_rng(7)
    n = 64
    page = rng.integers(0, 2, n).astype(float)
    vals = {"ImuPage": page, "Imu_RollingCounter": rng.integers(0, 16, n).astype(float)}
    for s in msg.signals:
        if s.multiplexer_ids:
            vals[s.name] = np.round(rng.uniform(s.minimum, s.maximum, n) / s.scale) * s.scale
    data = enc.encode(vals, n=n)
    for i in range(n):
        sel = {s.name: float(vals[s.name][i]) for s in msg.signals
               if not s.multiplexer_ids or int(page[i]) in s.multiplexer_ids}
        assert bytes(data[i]) == msg.encode(sel, strict=True), i
        back = msg.decode(bytes(data[i]))
        assert set(back) == set(sel)


def _decode_si(cfg, mframes):
    """Frames → canest's batched decoder → {role: (t, SI value)} through the config's bindings."""
    frames = []
    for mf in mframes:
        for t, row in zip(mf.t, mf.data):
            frames.append(Frame(timestamp=float(t), channel="can0", arbitration_id=mf.frame_id,
                                is_extended=mf.is_extended, is_fd=False, data=bytes(row)))
    frames.sort(key=lambda f: f.timestamp)
    dec = Decoder.from_config(cfg)
    cols = {c.message.name: c for c in dec.decode_batch(FrameBatch.from_frames(frames))}
    out = {}
    for role, b in cfg.roles.items():
        c = cols[b.message]
        ok = c.present[b.signal] & c.valid
        out[role] = (c.timestamp[ok], b.to_si(c.values[b.signal][ok], cfg.vehicle.wheel_radius_m))
    return out, dec.stats.as_dict(), cols


@pytest.fixture(scope="module")
def short_runs():
    """The foreign drive through both configs, kept in memory (frames + SI roles)."""
    sc = load_scenario_file(FOREIGN / "drive.toml")
    res = {}
    for name, path in (("foreign", FCFG), ("demo", DEMO_CFG)):
        cfg = load_config(path)
        s = sc
        if name == "demo":
            from dataclasses import replace
            from canest.sim.params import LoadCase
            s = replace(sc, load=LoadCase({SEATS[k]: v for k, v in sc.load.occupants.items()},
                                          sc.load.cargo_kg))
        run = run_scenario(s, seed=SEED, config=cfg)
        mframes = build_frames(run, SEED)
        si, stats, cols = _decode_si(cfg, mframes)
        res[name] = dict(cfg=cfg, run=run, frames=mframes, si=si, stats=stats, cols=cols)
    return res


def test_simulated_foreign_frames_decode_back_within_quantization(short_runs):
    """Every mapped signal reads back (canest decoder, SI through the role) as the sensor value the
    simulator wrote, within half a quantization step; counters, CRCs (also on the 29-bit ID) and
    multiplexed pages all pass the decoder's checks."""
    r = short_runs["foreign"]
    cfg, stats = r["cfg"], r["stats"]
    assert stats["invalid_frames"] == 0 and stats["unknown_id_frames"] == 0
    assert stats["decoded"] == sum(len(mf.t) for mf in r["frames"])
    by_name = {mf.name: mf for mf in r["frames"]}
    assert "Belts" in by_name and np.median(np.diff(by_name["Belts"].t)) == pytest.approx(0.1, abs=2e-3)
    db = cantools.database.load_file(str(FOREIGN / "foreign.dbc"))
    for role, b in cfg.roles.items():
        mf, sig = by_name[b.message], db.get_message_by_name(b.message).get_signal_by_name(b.signal)
        want_dbc = np.clip(mf.values[b.signal], sig.minimum, sig.maximum)
        if sig.multiplexer_ids:
            page = mf.values[sig.multiplexer_signal]
            want_dbc = want_dbc[np.isin(page, sig.multiplexer_ids)]
        t, got = r["si"][role]
        want = b.to_si(want_dbc, cfg.vehicle.wheel_radius_m)
        assert len(got) == len(want), role
        step = 0.0 if sig.is_float else abs(b.to_si(sig.scale, cfg.vehicle.wheel_radius_m) - b.to_si(0.0, cfg.vehicle.wheel_radius_m))
        tol = step / 2 * 1.0001 + (1e-6 * np.abs(want) if sig.is_float else 0.0) + 1e-9
        assert np.all(np.abs(got - want) <= tol), f"{role}: max error {np.max(np.abs(got - want))} > {step / 2}"
    # the multiplexed IMU carries each page every other frame: 100 Hz per signal at a 5 ms cycle
    t_ax, _ = r["si"]["accel_x"]
    t_az, _ = r["si"]["accel_z"]
    assert np.median(np.diff(t_ax)) == pytest.approx(0.01, abs=1e-3)
    assert abs(len(t_ax) - len(t_az)) <= 1


def test_foreign_dbc_values_follow_the_dbc_conventions(short_runs):
    """Read with cantools alone (not canest), the foreign frames carry the physics in the DBC's own
    conventions: yaw rate clockwise positive in deg/s, front torque at the wheel (9 × shaft),
    rear wheel speeds in mph, accelerations in g, GNSS speed in km/h. This pins the config's
    ``scale``/``unit`` to the DBC: the simulator writes through the config, so a wrong sign or
    scale there would pass the round trips but not this."""
    from canest.sim.params import G
    from canest.sim.vehicle import SRC

    r = short_runs["foreign"]
    src, radius = r["run"].out.src, r["cfg"].vehicle.wheel_radius_m
    db = cantools.database.load_file(str(FOREIGN / "foreign.dbc"))
    by_name = {mf.name: mf for mf in r["frames"]}

    def read(msg, sig):
        mf, m = by_name[msg], db.get_message_by_name(msg)
        vals, rows = [], []
        for row, data in zip(mf.sample_rows, mf.data):
            d = m.decode(bytes(data), decode_choices=False)
            if sig in d:
                vals.append(d[sig])
                rows.append(row)
        return np.array(vals, float), np.array(rows)

    yaw, rows = read("ImuMux", "YawRtCw")
    truth = np.degrees(src[rows, SRC["yaw_rate"]])
    assert np.ptp(truth) > 10.0                                  # the drive turns left
    assert np.corrcoef(yaw, truth)[0, 1] < -0.99 and np.median(np.abs(yaw + truth)) < 0.5
    tq, rows = read("Inverters", "FrontWheelTq")
    shaft = src[rows, SRC["motor_torque_front"]]
    big = np.abs(shaft) > 20
    assert big.sum() > 100 and np.median(tq[big] / shaft[big]) == pytest.approx(9.0, rel=0.04)
    mph, rows = read("WhlSpdRear", "RearLeftMph")
    v = np.abs(src[rows, SRC["omega_rl"]]) * radius / 0.44704
    moving = v > 5
    assert np.median(np.abs(mph[moving] - v[moving])) < 0.1
    acc, rows = read("ImuMux", "LongAcc_g")
    ax = src[rows, SRC["a_x"]] / G
    assert np.corrcoef(acc, ax)[0, 1] > 0.9 and np.median(np.abs(acc - ax)) < 0.03
    kmh, rows = read("GnssVel", "SpdKmh")
    assert np.median(np.abs(kmh - 3.6 * np.hypot(src[rows, SRC["v_x"]], src[rows, SRC["v_y"]]))) < 1.5


@pytest.mark.parametrize("role", ["wheel_speed_fl", "wheel_speed_rr", "accel_x", "accel_y", "yaw_rate",
                                  "steering_wheel_angle", "em_torque_front", "em_torque_rear",
                                  "em_speed_rear", "gps_speed"])
def test_foreign_roles_equal_the_demo_roles_in_si(short_runs, role):
    """The same physics through two DBCs: each role's SI series agrees between the two cars
    (a wrong sign, unit or gear-ratio scale would differ by the signal's own size)."""
    tf, vf = short_runs["foreign"]["si"][role]
    td, vd = short_runs["demo"]["si"][role]
    lo, hi = max(tf[0], td[0]) + 0.5, min(tf[-1], td[-1]) - 0.5
    m = (tf > lo) & (tf < hi)
    ref = np.interp(tf[m], td, vd)
    noise = np.std(np.diff(vd)) / math.sqrt(2)       # white sensor noise + quantization, per sample
    spread = np.std(ref)
    assert spread > 5 * noise, f"{role}: the drive does not excite it"
    rms = np.sqrt(np.mean((vf[m] - ref) ** 2))
    assert rms < 0.1 * spread + 2 * noise, f"{role}: RMS {rms:.4g} vs spread {spread:.4g}, noise {noise:.3g}"
    if role == "yaw_rate":
        assert np.corrcoef(vf[m], ref)[0, 1] > 0.9


def test_single_brake_pressure_role(tmp_path):
    """``brake_pressure`` (one pressure for every wheel) in bar from a 7-bit signal: the simulator
    writes the master pressure and it decodes back within quantization."""
    text = FCFG.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("brake_pressure_")]
    lines.append('brake_pressure = { signal = "BrakePrs.MasterPrs", unit = "bar" }')
    for f in ("foreign.dbc", "foreign_diag.dbc"):
        shutil.copy(FOREIGN / f, tmp_path / f)
    (tmp_path / "single.toml").write_text("\n".join(lines) + "\n")
    cfg = load_config(tmp_path / "single.toml")
    assert "brake_pressure" in cfg.roles and "brake_pressure_fl" not in cfg.roles
    sc = load_scenario_file(FOREIGN / "drive.toml")
    run = run_scenario(sc, seed=SEED, duration_s=30.0, config=cfg)
    si, stats, _ = _decode_si(cfg, build_frames(run, SEED))
    assert stats["invalid_frames"] == 0
    t, p = si["brake_pressure"]
    assert p.max() > 5e5                     # the drive brakes from 60 to 30 km/h
    assert np.all(p >= 0) and np.all(np.abs(p / 2e5 - np.round(p / 2e5)) < 1e-6)   # 2 bar steps


# --------------------------------------------------------------------------------------------
CORE_ESTIMATES = ["mass_kg", "rolling_resistance_coeff", "drag_area_m2", "cog_to_front_axle_m",
                  "yaw_inertia_kgm2", "brake_gain_fl", "brake_gain_rl", "mu", "slip_stiffness"]


def _flags_may_differ(ef: dict, ed: dict, k: str) -> bool:
    """A brake gain's front:rear split is learnt only from the few blocks where the pressure
    distribution changes: two encodings of one drive can learn different amounts of it (stds
    more than 1.5× apart) or sit on either side of the validity threshold (20 % of the value)."""
    if not k.startswith("brake_gain"):
        return False
    rf, rd = ef[std_key(k)] / ef[k], ed[std_key(k)] / ed[k]
    return max(rf, rd) > 1.5 * min(rf, rd) or abs(rf / 0.2 - 1.0) < 0.1 or abs(rd / 0.2 - 1.0) < 0.1


@pytest.mark.slow   # shares the two 48 s drives (simulate + replay, ~40 s)
def test_replay_summary_contract_on_the_foreign_drive(drives):
    s = drives["foreign"]["summary"]
    for k in ("frames", "duration_s", "decode_errors", "invalid_frames", "roles", "estimates"):
        assert k in s, k
    assert s["frames"] == drives["demo"]["summary"]["frames"] > 0
    assert s["decode_errors"] == 0 and s["invalid_frames"] == 0 and s["unknown_id_frames"] == 0
    assert s["duration_s"] == pytest.approx(48.0, abs=0.1)
    assert set(s["roles"]) == set(load_config(FCFG).roles)
    demo_roles = drives["demo"]["summary"]["roles"]
    for role, c in s["roles"].items():
        d = demo_roles["seatbelt_" + SEATS[role[9:]]] if role.startswith("seatbelt_") else demo_roles[role]
        assert c["samples"] == d["samples"] and c["valid"] == c["samples"] > 0, role
    e = s["estimates"]
    for k in ("mass_kg", "mass_std_kg", "rolling_resistance_coeff", "drag_area_m2",
              "cog_to_front_axle_m", "yaw_inertia_kgm2"):
        assert isinstance(e[k], float) and math.isfinite(e[k]), k
        assert f"{k}_valid" in e or k.endswith("_std_kg")
    for k in ("mass_kg", "drag_area_m2", "cog_to_front_axle_m", "yaw_inertia_kgm2"):
        assert std_key(k) in e and f"{k}_std" not in e, k           # one name per std: unit last
    assert "rolling_resistance_coeff_std" in e
    fr = e["friction"]
    assert fr, "the excitation of the drive gives a friction estimate"
    for k in ("t_start", "t_end", "axle", "mu", "mu_std", "slip_stiffness", "slip_stiffness_std",
              "max_utilization", "samples", "valid"):
        assert k in fr[0], k


@pytest.mark.slow   # shares the two 48 s drives (simulate + replay, ~40 s)
def test_foreign_estimates_equal_the_demo_drive(drives):
    """Same scenario and seed: the estimates agree within a fraction of their std (or 3 %), and
    both are near the simulator's truth."""
    ef, ed = drives["foreign"]["summary"]["estimates"], drives["demo"]["summary"]["estimates"]
    for k in CORE_ESTIMATES:
        a, b = ef[k], ed[k]
        std = max(ef.get(std_key(k)) or 0.0, ed.get(std_key(k)) or 0.0)
        if not _flags_may_differ(ef, ed, k):
            assert ef[f"{k}_valid"] == ed[f"{k}_valid"], k
        # a brake gain's front:rear split is barely informed while the pressures stay
        # proportional: the two pressure encodings move it within half its (prior) std
        frac = 0.5 if k.startswith("brake_gain") else 0.3
        if k == "slip_stiffness":
            # the fitted slope of the slip curve depends on the wheel-speed encoding (resolution,
            # cycle times) through the slip itself: the two fits agree within their 2σ
            frac = 2.0
        assert abs(a - b) <= max(frac * std, 0.03 * abs(b)), f"{k}: foreign {a:.6g} vs demo {b:.6g} (std {std:.3g})"
    tf, td = drives["foreign"]["truth"], drives["demo"]["truth"]
    assert tf["vehicle"] == td["vehicle"]                  # one car, one load: the same truth
    assert ef["mass_kg"] == pytest.approx(tf["vehicle"]["mass_kg"], rel=0.03)
    assert ef["cog_to_front_axle_m"] == pytest.approx(tf["vehicle"]["cog_to_front_axle_m"], abs=0.05)
    assert ef["vx_mps"] == pytest.approx(ed["vx_mps"], abs=0.05)
    assert len(ef["friction"]) == len(ed["friction"])


@pytest.mark.slow   # shares the two 48 s drives (simulate + replay, ~40 s)
def test_decode_formats_on_the_foreign_log(drives):
    log, cfg = drives["foreign"]["log"], FCFG
    rc, out, err = run_cli(["decode", log, "--config", cfg, "--format", "csv",
                            "--signals", "ImuMux.VertAcc_g,ImuMux.YawRtCw,WhlRotFront.WhlRotFL,GnssVel.SpdKmh"])
    assert rc == 0, err
    rows = out.splitlines()
    assert rows[0] == "timestamp,channel,message,signal,value"
    recs = [r.split(",") for r in rows[1:]]
    sigs = {(r[2], r[3]) for r in recs}
    assert sigs == {("ImuMux", "VertAcc_g"), ("ImuMux", "YawRtCw"), ("WhlRotFront", "WhlRotFL"),
                    ("GnssVel", "SpdKmh")}
    assert {r[1] for r in recs} == {"can0"}
    # multiplexed: each ImuMux frame carries one page, so one of the two signals per timestamp
    imu = [r for r in recs if r[2] == "ImuMux"]
    per_t = {}
    for r in imu:
        per_t.setdefault(r[0], set()).add(r[3])
    assert all(len(v) == 1 for v in per_t.values())
    n_fl = sum(1 for r in recs if r[3] == "WhlRotFL")
    assert n_fl == drives["foreign"]["summary"]["roles"]["wheel_speed_fl"]["samples"]
    rc, out, err = run_cli(["decode", log, "--dbc", FOREIGN / "foreign.dbc", "--format", "jsonl",
                            "--signals", "GnssVel.SpdKmh"])
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert lines and all(set(x["signals"]) == {"SpdKmh"} and x["message"] == "GnssVel" for x in lines)
    assert max(x["signals"]["SpdKmh"] for x in lines) == pytest.approx(60.0, abs=3.0)   # km/h
    rc, out, err = run_cli(["decode", log, "--config", cfg, "--signals", "Belts.BeltPilot"])
    assert rc == 0 and "BeltPilot" in out


@pytest.mark.slow   # shares the two 48 s drives (simulate + replay, ~40 s)
def test_inspect_plot_and_friction_map_on_the_foreign_drive(drives):
    tmp, mcap = drives["tmp"], drives["foreign"]["mcap"]
    rc, out, err = run_cli(["inspect", mcap, "--json"])
    assert rc == 0, err
    info = json.loads(out)
    text = json.dumps(info)
    assert "/signals/ImuMux" in text and "/signals/WhlRotFront" in text and "/can/frame_batches" in text
    png = tmp / "mass.png"
    rc, _, err = run_cli(["plot", mcap, "--estimate", "mass_kg", "--truth", drives["foreign"]["log"].with_suffix(".truth.csv"),
                          "--out", png])
    assert rc == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, _, err = run_cli(["plot", mcap, "--estimate", "no_such", "--out", tmp / "p.png"])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "no_such" in err
    gj = tmp / "map.geojson"
    rc, _, err = run_cli(["friction-map", tmp / "foreign.json", "--out", gj, "--no-progress"])
    assert rc == 0, err
    feats = json.loads(gj.read_text())["features"]
    fr = [f for f in drives["foreign"]["summary"]["estimates"]["friction"] if f["valid"]]
    assert len(feats) >= 1 and sum(f["properties"]["count"] for f in feats) == len(fr)
    assert feats[0]["properties"]["mu"] == pytest.approx(fr[0]["mu"], rel=1e-9)


def test_crlb_json_exact_shape():
    utils = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
    samples = [10, 60, 110, 160, 210, 260, 310, 360, 410, 460]
    rc, out, err = run_cli(["crlb", "--mu", "1.0", "--slip-stiffness", "110000", "--fz", "7400",
                            "--noise-var", "8500", "--util", ",".join(map(str, utils)),
                            "--samples", ",".join(map(str, samples)), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert list(d) == ["rows"] and len(d["rows"]) == len(utils) * len(samples)
    assert [(r["samples"], r["util"]) for r in d["rows"]] == [(n, u) for n in samples for u in utils]
    for r in d["rows"]:
        assert list(r) == ["samples", "util", "std_mu", "std_slip_stiffness"]
        assert isinstance(r["samples"], int) and r["std_mu"] > 0 and r["std_slip_stiffness"] > 0
    g = {(r["samples"], r["util"]): r for r in d["rows"]}
    # more samples → tighter; the bound scales as 1/sqrt(N) for a fixed utilization
    assert g[(460, 0.5)]["std_mu"] < g[(10, 0.5)]["std_mu"]
    assert g[(460, 0.5)]["std_mu"] == pytest.approx(g[(60, 0.5)]["std_mu"] * math.sqrt(60 / 460), rel=0.1)
    assert g[(260, 0.8)]["std_mu"] < g[(260, 0.3)]["std_mu"]


# --------------------------------------------------------------------------------------------
def _live_config(tmp: Path, channel: str) -> Path:
    for f in ("foreign.dbc", "foreign_diag.dbc"):
        shutil.copy(FOREIGN / f, tmp / f)
    text = FCFG.read_text().replace('channels = ["can0", "vcan0", "veh"]', f'channels = ["{channel}"]')
    p = tmp / "live.toml"
    p.write_text(text)
    return p


def _feed(channel: str, log: Path, seconds: float, stop: threading.Event):
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        t0, f0 = time.monotonic(), None
        for fr in can.LogReader(str(log)):
            f0 = fr.timestamp if f0 is None else f0
            wait = (fr.timestamp - f0) - (time.monotonic() - t0)
            if wait > 0:
                time.sleep(wait)
            if time.monotonic() - t0 > seconds or stop.is_set():
                break
            tx.send(can.Message(arbitration_id=fr.arbitration_id, data=fr.data,
                                is_extended_id=fr.is_extended_id))
    finally:
        tx.shutdown()


@pytest.mark.slow
def test_monitor_on_virtual_shows_foreign_roles(drives, tmp_path):
    ch = f"foreign-mon-{time.monotonic_ns()}"
    cfg = _live_config(tmp_path, ch)
    stop = threading.Event()
    th = threading.Thread(target=_feed, args=(ch, drives["foreign"]["log"], 6.0, stop))
    th.start()
    try:
        rc, out, err = run_cli(["monitor", "-i", "virtual", "-C", ch, "-c", cfg, "--duration", "3"])
    finally:
        stop.set()
        th.join()
    assert rc == 0, err
    for role in ("wheel_speed_rr", "accel_z", "yaw_rate", "seatbelt_back_m", "em_torque_front"):
        assert role in out, role
    assert "rad/s" in out and "m/s^2" in out
    head = [ln for ln in out.splitlines() if "frames" in ln and "canest monitor" in ln]
    n = int(head[-1].split("—")[1].split("frames")[0])
    assert n > 0


@pytest.mark.slow
def test_run_on_virtual_status_and_log(drives, tmp_path):
    ch = f"foreign-run-{time.monotonic_ns()}"
    cfg = _live_config(tmp_path, ch)
    out = tmp_path / "logs"
    stop = threading.Event()
    seen = {}

    def side():
        deadline = time.monotonic() + 60
        st = out / "status.json"
        while time.monotonic() < deadline and not stop.is_set():   # wait until the bus is up
            try:
                if json.loads(st.read_text())["buses"][ch]["state"] == "up":
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        feed = threading.Thread(target=_feed, args=(ch, drives["foreign"]["log"], 4.0, stop))
        feed.start()
        time.sleep(2.5)          # while the frames come (once they stop, the signals go stale)
        seen["status"] = run_cli(["status", "--dir", out, "--json"])
        feed.join()

    th = threading.Thread(target=side)
    th.start()
    try:
        rc, _, err = run_cli(["run", "-i", "virtual", "-C", ch, "-c", cfg, "-o", out,
                              "--duration", "14", "--state", tmp_path / "params.json"])
    finally:
        stop.set()
        th.join()
    assert rc == 0, err
    src, sout, serr = seen["status"]
    assert src == 0, serr + sout             # RUNNING while the daemon ran
    st = json.loads(sout)
    assert st["state"] == "RUNNING" and st["buses"][ch]["frames"] > 500
    assert st["invalid_frames"] == 0 and st["unknown_id_frames"] == 0
    logs = sorted(out.glob("*.mcap"))
    assert logs
    rc, iout, err = run_cli(["inspect", logs[0], "--json"])
    assert rc == 0 and "/signals/WhlRotFront" in iout
    saved = json.loads((tmp_path / "params.json").read_text())
    assert "foreign-ev" in json.dumps(saved)


# --------------------------------------------------------------------------------------------
def _variant(tmp: Path, old: str, new: str, name: str = "bad.toml") -> Path:
    for f in ("foreign.dbc", "foreign_diag.dbc"):
        if not (tmp / f).exists():
            shutil.copy(FOREIGN / f, tmp / f)
    text = FCFG.read_text()
    assert old in text, old
    p = tmp / name
    p.write_text(text.replace(old, new, 1))
    return p


ERRORS = [
    # (old, new, words the one-line error must contain)
    ("wheel_speed_fl =", "wheel_speed_fx =", ["bad.toml", "signals.wheel_speed_fx", "unknown role"]),
    ('unit = "g" }', 'unit = "kPa" }', ["bad.toml", "signals.accel_x.unit", "kPa", "m/s^2"]),
    ('"WhlRotFront.WhlRotFL", unit = "rad/s"', '"WhlRotFront.WhlRotFL", unit = "furlong/s"',
     ["signals.wheel_speed_fl.unit", "furlong/s", "rad/s"]),
    ('accel_z = "ImuMux.VertAcc_g"', 'accel_z = "ImuMux.YawRtCw"', ["signals.accel_z", "deg/s", "m/s^2"]),
    ('unit = "kPa" }', 'unit = "rpm" }', ["signals.brake_pressure_fl.unit", "rpm", "Pa"]),
    ("mass_kg = 1900.0", 'mass_kg = "heavy"', ["bad.toml", "vehicle.mass_kg", "number", "heavy"]),
    ("scale = -1.0", 'scale = "minus"', ["signals.yaw_rate.scale", "number", "minus"]),
    ('accel_z = "ImuMux.VertAcc_g"', "accel_z = 5", ["signals.accel_z", "MESSAGE.SIGNAL"]),
    ('channels = ["diag"]', 'channels = "diag"', ["dbc.files[1].channels", "list"]),
    ("foreign_diag.dbc", "missing.dbc", ["bad.toml", "dbc.files[1]", "missing.dbc", "not found"]),
    ("ImuMux.LongAcc_g", "ImuMux.LongAccel", ["signals.accel_x", "ImuMux", "LongAccel"]),
    ("ImuMux.LongAcc_g", "ImuMuxx.LongAcc_g", ["signals.accel_x", "ImuMuxx", "not found"]),
    ("seatbelt_back_r =", "seatbelt_trunk =", ["signals.seatbelt_trunk", "trunk", "vehicle.seats"]),
    ("wheelbase_m = 2.77", "", ["vehicle.wheelbase_m", "missing"]),
    ("[dbc]", "[dbcs]", ["dbc", "missing", "unknown key"]),
    ('scale = -1.0 }', 'scale = -1.0, scael = 2 }', ["signals.yaw_rate.scael", "unknown key"]),
    ("[vehicle]", "[vehicle", ["bad.toml", "TOML"]),
]


def _tiny_log(tmp: Path) -> Path:
    p = tmp / "tiny.log"
    p.write_text("(1700000000.000000) can0 2A1#000000000000\n(1700000000.010000) can0 18FF4521#0000000000000000\n")
    return p


@pytest.mark.parametrize("old,new,words", ERRORS, ids=[e[2][0] + ":" + e[1][:20] for e in ERRORS])
def test_config_errors_are_one_line_exit_2(tmp_path, old, new, words):
    cfg = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError):
        load_config(cfg)
    log = _tiny_log(tmp_path)
    for argv in (["replay", log, "--config", cfg], ["decode", log, "--config", cfg],
                 ["simulate", "--scenario", FOREIGN / "drive.toml", "--config", cfg, "--out", tmp_path / "s.log"]):
        rc, out, err = run_cli(argv)
        assert rc == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert "Traceback" not in err and lines[0].startswith(f"canest {argv[0]}: error: ")
        for w in words:
            assert w in lines[0], (w, lines[0])


def test_file_and_argument_errors_exit_2(tmp_path):
    log = _tiny_log(tmp_path)
    (tmp_path / "bad.dbc").write_text("BO_ garbage\n")
    cases = [
        (["replay", tmp_path / "nothere.log", "--config", FCFG], ["nothere.log"]),
        (["replay", log, "--config", tmp_path / "nothere.toml"], ["nothere.toml", "not found"]),
        (["decode", log, "--dbc", tmp_path / "bad.dbc"], ["bad.dbc"]),
        (["decode", log, "--config", FCFG, "--signals", "Nope.Sig"], ["Nope"]),
        (["inspect", log], ["not an MCAP"]),
        (["inspect", tmp_path / "x.mcap"], ["x.mcap"]),
        (["friction-map", tmp_path / "none.json", "--out", tmp_path / "m.geojson"], ["none.json"]),
        (["status", "--dir", tmp_path / "nodaemon"], ["status.json"]),
        (["crlb", "--mu", "abc", "--slip-stiffness", "1e5", "--fz", "7400", "--noise-var", "8500",
          "--util", "0.5", "--samples", "10"], ["--mu"]),
        (["crlb", "--mu", "1", "--slip-stiffness", "1e5", "--fz", "7400", "--noise-var", "8500",
          "--util", "1.5", "--samples", "10", "--json"], ["--util"]),
        (["simulate", "--scenario", "no_such_scenario", "--config", FCFG, "--out", tmp_path / "x.log"], ["no_such_scenario"]),
        (["simulate", "--scenario", "city", "--config", FCFG, "--out", tmp_path / "x.log"],
         ["no seat named 'driver'", "pilot", "scenario .toml"]),        # library scenarios: demo seats
        (["monitor", "-i", "no_such_interface", "-C", "x", "-c", FCFG, "--duration", "1"], ["no_such_interface"]),
        (["run", "-i", "virtual", "-C", "x", "-c", tmp_path / "nothere.toml", "-o", tmp_path / "o"], ["nothere.toml"]),
    ]
    for argv, words in cases:
        rc, out, err = run_cli(argv)
        assert rc == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, (argv, err)
        for w in words:
            assert w in lines[0], (argv, w, lines[0])
    # argparse errors: usage + one error line, exit 2
    rc, _, err = run_cli(["decode", log, "--config", FCFG, "--format", "xml"])
    assert rc == 2 and err.strip().splitlines()[-1].startswith("canest decode: error:") and "xml" in err
    rc, _, err = run_cli(["replay"])
    assert rc == 2 and "Traceback" not in err


def test_dbc_tables_apply_to_their_channels(tmp_path):
    """``[dbc] files = [{path, channels}]``: each DBC decodes only its buses; the same ID elsewhere
    is an unknown ID, counted per channel; a bad CRC on the 29-bit ID is an invalid frame."""
    log = tmp_path / "ch.log"
    log.write_text("(1700000000.000000) can0 7DF#0201000000000000\n"
                   "(1700000000.001000) diag 7DF#0201000000000000\n"
                   "(1700000000.002000) diag 2A1#000000000000\n"
                   "(1700000000.003000) veh 18FF4521#0000000000000000\n"
                   "(1700000000.004000) other 1F0#0000000000000000\n")
    rc, out, err = run_cli(["decode", log, "--config", FCFG, "--format", "jsonl"])
    assert rc == 0, err
    recs = [json.loads(x) for x in out.splitlines()]
    assert [(r["channel"], r["message"]) for r in recs] == [("diag", "DiagRequest")]
    assert recs[0]["signals"] == {"DiagLen": 2, "DiagService": 1}
    rc, _, err = run_cli(["replay", log, "--config", FCFG, "--summary", tmp_path / "s.json", "--no-progress"])
    assert rc == 0, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["frames"] == 5 and s["decoded_frames"] == 1 and s["invalid_frames"] == 1
    assert s["unknown_ids"] == {"can0:7DF": 1, "diag:2A1": 1, "other:1F0": 1}
    assert s["invalid_by_reason"] == {"checksum": 1}


@pytest.mark.parametrize("dim,unit,factor,per_radius", [
    ("acceleration", "mg", 9.80665e-3, False), ("acceleration", "m/s/s", 1.0, False),
    ("angular_velocity", "U/min", math.pi / 30, False), ("angular_velocity", "deg/sec", math.pi / 180, False),
    ("angular_velocity", "MPH", 0.44704, True), ("angular_velocity", "km/hr", 1 / 3.6, True),
    ("torque", "N*m", 1.0, False), ("pressure", "hPa", 100.0, False), ("pressure", "kPa", 1000.0, False),
    ("angle", "degrees", math.pi / 180, False),
])
def test_unit_spellings_found_in_dbcs(dim, unit, factor, per_radius):
    from canest import units as U

    f, pr = U.si_factor(dim, unit)
    assert f == pytest.approx(factor) and pr == per_radius
    assert U.si_factor(dim, "furlong") is None


@pytest.mark.slow   # ~10 s: the live pipeline in the loop
def test_closed_loop_simulation_on_the_foreign_vehicle(tmp_path):
    """``canest simulate --closed-loop`` streams the car through the live pipeline; on the foreign
    DBC its counters, CRCs, multiplexed pages and cycle-less messages must decode as valid."""
    scen = tmp_path / "cl.toml"
    scen.write_text('name = "cl"\nduration_s = 10\n[load]\noccupants = { pilot = 80.0 }\n'
                    '[[drive]]\nkind = "accelerate"\nto_kmh = 50\n')
    log = tmp_path / "cl.log"
    rc, _, err = run_cli(["simulate", "--scenario", scen, "--config", FCFG, "--closed-loop",
                          "--duration", "4", "--out", log, "--no-progress"])
    assert rc == 0, err
    rc, _, err = run_cli(["replay", log, "--config", FCFG, "--summary", tmp_path / "s.json", "--no-progress"])
    assert rc == 0, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["invalid_frames"] == 0, s["invalid_by_message"]
    # the only unknown ID is canest's own request frame (its DBC is not in the foreign config)
    assert set(s["unknown_ids"]) == {"can0:6AB"}
    assert all(c["samples"] > 0 for c in s["roles"].values()), s["roles"]
    assert s["roles"]["accel_z"]["samples"] == pytest.approx(s["roles"]["accel_x"]["samples"], abs=1)
    assert s["roles"]["seatbelt_pilot"]["samples"] == pytest.approx(40, abs=2)     # 100 ms, no cycle time
