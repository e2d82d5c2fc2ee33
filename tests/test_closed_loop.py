"""The closed loop in the simulator: simulated car → CAN → canest (decoder, chain,
planner) → gateway → CANEST_EXCITATION_REQ → the car's VCU → motor torques. Checked against the
simulator's truth (motor torques, μ of the road)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from canest.config import load_config
from canest.sim.closed_loop import friction_vs_truth, run_closed_loop, write_closed_loop
from canest.sim.road import Road, Segment
from canest.sim.scenarios import Cruise, Excitation, Scenario
from canest.sim.vehicle import TRUTH

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "config" / "demo-ev.toml")


def straight(surface="dry", duration=9.0):
    return Scenario("straight", "straight cruise", duration_s=duration, init_speed_kmh=50.0,
                    road=Road((Segment(0.0, surface),)), drive=[Cruise(50.0, 600.0)])


@pytest.fixture(scope="module")
def dry(cfg):
    return run_closed_loop(straight("dry"), seed=1, config=cfg)


def test_closed_loop_excites_and_estimates_mu(dry):
    res = dry
    pl = res.summary["excitation_planner"]
    assert pl["excitations"] == 1 and pl["aborts"] == 0
    att = res.planner.attempts[0]
    assert att["outcome"] == "done"
    # the car received every request intact, applied the active ones
    assert res.vcu.rejected == 0 and res.vcu.received == len(res.tx_frames)
    assert res.vcu.active_frames > 300
    # the truth: the front motor's torque rose by the planned peak, the rear fell by the same
    # (vehicle-force neutral), the speed held
    tr = res.run.out.truth
    t = tr[:, TRUTH["t"]]
    t_ramp = att["t_ramp"] - 1_700_000_000.0
    before = (t > t_ramp - 1.0) & (t < t_ramp)
    win = (t > t_ramp) & (t < att["t_end"] - 1_700_000_000.0)
    tf = tr[:, TRUTH["motor_torque_front"]]
    trr = tr[:, TRUTH["motor_torque_rear"]]
    peak = att["plan"]["peak_torque_nm"]
    assert tf[win].max() - tf[before].mean() == pytest.approx(peak, rel=0.1)
    if att["plan"]["hold"] == "regen":
        assert trr[before].mean() - trr[win].min() == pytest.approx(peak, rel=0.15)
    else:
        # at 50 km/h the rear motor's 100 kW of regeneration cannot hold 0.8 of μ = 1: the rear
        # friction brakes hold (BRAKE_REQ_REAR_BAR), their torque rises by the front's at the wheels
        tb = tr[:, TRUTH["brake_torque_rl"]] + tr[:, TRUTH["brake_torque_rr"]]
        assert abs(tb[win]).max() - abs(tb[before]).mean() == pytest.approx(peak * 9.0, rel=0.15)
        assert abs(np.ptp(trr[win])) < 0.3 * peak       # the rear motor is not the one holding
        after = t > att["t_end"] - 1_700_000_000.0 + 0.3      # released after the ramp down
        assert tr[after, TRUTH["brake_pressure_rl"]].max() < 0.5e5
    # the excitation reached the nonlinear range (docs/friction.md: ≥ 0.8 on dry) and ended as
    # DONE below the car's traction-control threshold, not in its intervention
    assert att["end"] in ("peak_torque", "target_slip", "tcs_margin")
    v = tr[:, TRUTH["v_x"]]
    assert np.ptp(v[win]) < 0.6
    # the friction estimate of that window, against the road's truth
    rows = friction_vs_truth(res)
    assert len(rows) == 1 and rows[0]["valid"]
    assert rows[0]["max_utilization"] >= 0.78
    assert abs(rows[0]["mu_error"]) <= 0.06
    assert abs(rows[0]["slip_stiffness"] / rows[0]["slip_stiffness_true"] - 1) <= 0.15


def test_closed_loop_log_replays(dry, cfg, tmp_path):
    """What a logger saw (the car's frames and canest's requests) replays to the same window."""
    from canest.pipeline import replay

    files = write_closed_loop(dry, tmp_path / "cl.log")
    text = Path(files["log"]).read_text()
    assert " 6AB#" in text
    res = replay(files["log"], cfg)
    recs = [r for r in res.summary["estimates"]["friction"] if not r["passive"]]
    live = [r for r in dry.friction.records if not r["passive"]]
    assert len(recs) == len(live) == 1 and recs[0]["valid"]
    assert recs[0]["mu"] == pytest.approx(live[0]["mu"], abs=0.03)


def test_listen_only_closed_loop_sends_nothing(cfg):
    """Actuation disabled: the planner plans and aborts (the torque does not follow), nothing
    reaches the car, the motors never see an excitation."""
    res = run_closed_loop(straight("dry", 4.0), seed=2, config=cfg, actuation=False)
    assert res.tx_frames == [] and res.vcu.received == 0
    atts = res.planner.attempts
    assert atts and atts[0]["reason"] == "fault"
    tr = res.run.out.truth
    tf = tr[:, TRUTH["motor_torque_front"]]
    assert tf[tr[:, TRUTH["t"]] > 1.0].max() < tf[tr[:, TRUTH["t"]] > 1.0].min() + 15.0


def test_scripted_excitations_are_refused(cfg):
    sc = straight()
    sc.drive = [Cruise(50.0, 2.0), Excitation(50.0)]
    with pytest.raises(ValueError, match="scripts excitations"):
        run_closed_loop(sc, config=cfg, duration_s=1.0)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("CANEST_SLOW"), reason="set CANEST_SLOW=1 (≈ 6 min)")
def test_long_mixed_drive_closed_loop(cfg):
    res = run_closed_loop("mixed_long", seed=0, config=cfg, keep_frames=False)
    rows = friction_vs_truth(res)
    valid = [r for r in rows if r["valid"]]
    assert len(valid) >= 3
    assert {round(r["mu_true"], 1) for r in valid} >= {1.0, 0.6, 0.3}
    assert np.median([abs(r["mu_error"]) for r in valid]) <= 0.05


def test_cli_closed_loop(tmp_path, capsys):
    import json

    from canest.cli import main

    out = tmp_path / "cl.log"
    assert main(["simulate", "--scenario", "mixed_long", "--closed-loop", "--duration", "3",
                 "--out", str(out), "--no-progress"]) == 0
    meta = json.loads((tmp_path / "cl.truth.json").read_text())
    assert meta["closed_loop"]["planner"]["state"] in ("IDLE", "ARMED")
    assert meta["closed_loop"]["vcu"]["received"] > 250          # one request per 10 ms
    assert "excitations" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "excitation_dry", "--closed-loop", "--duration", "1",
                 "--out", str(out)]) == 2
    assert main(["simulate", "--scenario", "mixed_long", "--listen-only", "--out", str(out)]) == 2


def test_vcu_accepts_only_intact_fresh_active_requests():
    """The car's side: CRC, rolling counter, REQ_ACTIVE/REQ_ABORT and a 30 ms timeout."""
    import cantools

    from canest.decode import checksum
    from canest.sim.closed_loop import Vcu

    msg = cantools.database.load_file(str(ROOT / "dbc" / "canest.dbc")).get_message_by_name(
        "CANEST_EXCITATION_REQ")

    def frame(counter, active=1, abort=0, tf=100.0, tr=-100.0, brake=0.0):
        d = bytearray(msg.encode({"TORQUE_REQ_FRONT_NM": tf, "TORQUE_REQ_REAR_NM": tr,
                                  "BRAKE_REQ_REAR_BAR": brake, "REQ_STATE": 2, "REQ_ACTIVE": active,
                                  "REQ_ABORT": abort, "ABORT_REASON": 0, "COUNTER": counter, "CRC": 0}))
        checksum.fill(msg.frame_id, d, 7, "crc8_sae_j1850")
        return bytes(d)

    vcu = Vcu(msg)
    vcu.receive(frame(0), 0.0)
    assert vcu.torques(0.005) == (100.0, -100.0)
    assert vcu.torques(0.05) == (0.0, 0.0)                 # timed out
    bad = bytearray(frame(1, tf=200.0))
    bad[7] ^= 0x01
    vcu.receive(bytes(bad), 0.06)                          # CRC error: ignored
    assert vcu.rejected == 1 and vcu.torques(0.065) == (0.0, 0.0)
    vcu.receive(frame(1, tf=150.0), 0.07)
    assert vcu.torques(0.075) == (150.0, -100.0)
    vcu.receive(frame(1, tf=250.0), 0.08)                  # the same counter again: frozen sender
    assert vcu.rejected == 2 and vcu.torques(0.085) == (150.0, -100.0)
    vcu.receive(frame(2, abort=1, active=0), 0.09)         # abort: zero at once
    assert vcu.torques(0.091) == (0.0, 0.0)
    # a brake hold: BRAKE_REQ_REAR_BAR (0.5 bar steps) on the rear lines, released on abort/timeout
    vcu.receive(frame(3, tf=150.0, tr=0.0, brake=62.5), 0.10)
    assert vcu.torques(0.105) == (150.0, 0.0) and vcu.brake(0.105) == pytest.approx(62.5e5)
    assert vcu.brake(0.2) == 0.0
    vcu.receive(frame(4, abort=1, active=0, brake=62.5), 0.21)
    assert vcu.brake(0.215) == 0.0


def test_grade_change_abort_is_not_fitted(cfg):
    """A road-grade change during the ramp: the planner aborts (grade_change) and the friction
    estimator, following the planner's published state, does not fit the window (its velocity,
    integrated from the accelerometer, would read the grade as acceleration)."""
    sc = Scenario("grade", "a grade change while the planner ramps", duration_s=9.0,
                  init_speed_kmh=50.0, drive=[Cruise(50.0, 600.0)],
                  road=Road((Segment(0.0, "dry"),),
                            grade_points=((0.0, 0.0), (50.0, 0.0), (70.0, 0.04), (200.0, 0.04))))
    res = run_closed_loop(sc, seed=1, config=cfg)
    att = res.planner.attempts
    assert att and att[0]["outcome"] == "aborted" and att[0]["reason"] == "grade_change"
    recs = [r for r in res.friction.records if not r["passive"]]
    assert recs and all(not r["valid"] and r["mu"] is None for r in recs)
    assert recs[0]["reason"] == "aborted: planner aborted: grade_change"
    assert all(kind != "excitation" for _, kind, _, _ in res.friction.window_data)   # not fitted
