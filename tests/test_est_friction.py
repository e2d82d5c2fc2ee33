"""Friction estimator (thesis sec. 3.6, Paper C) against physics: Magic-Formula data made here
with known μ and C, and the simulator's excitation recordings with their truth."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from canest.estimators._common import VehicleConstants
from canest.estimators.base import Estimate, TickInputs
from canest.estimators.friction import FrictionEstimator
from canest.estimators.friction_fit import fit_window

ROOT = Path(__file__).resolve().parents[1]
VC = VehicleConstants(id="t", L=2.77, S=1.6, R=0.33, h=0.55, m=1900.0, l_f=1.35, I_z=3000.0,
                      A_f=2.3, i_f=9.0, i_r=9.0, i_s=15.0, I_w=1.2)


def magic_formula(kappa, mu, C, fz, c=1.45, E=0.3):
    """An independent Pacejka pure-slip curve (the simulator's shape): slope C, peak μF_z."""
    D = mu * fz
    B = C / (c * D)
    x = B * kappa
    return D * np.sin(c * np.arctan(x - E * (x - np.arctan(x))))


def ramp(mu, C, fz, util, n=500, v=13.9, noise=60.0, dv=0.0, seed=0):
    """A slip ramp to the friction utilization ``util`` of the MF curve; measured forces noisy;
    ``dv``: the velocity the estimator believes is off by this much."""
    rng = np.random.default_rng(seed)
    k = np.linspace(0.0, 0.3, 4000)
    f = magic_formula(k, mu, C, fz)
    kmax = k[np.argmax(f >= util * mu * fz)] if util < 0.999 else k[np.argmax(f)]
    kap = np.linspace(0.0, kmax, n)
    wr = v * (1.0 + kap)
    fx = magic_formula(kap, mu, C, fz) + rng.normal(0.0, noise, n)
    return wr, np.full(n, v - dv), fx, np.full(n, fz)


@pytest.mark.parametrize("mu,C", [(1.0, 150000.0), (0.6, 135000.0), (0.3, 90000.0)])
def test_shape_model_recovers_mu_and_c_from_magic_formula_data(mu, C):
    wr, v, fx, fz = ramp(mu, C, 9800.0, util=0.95)
    fit = fit_window(wr, v, fx, fz, model="mf", shape=(1.45, 0.3))
    assert abs(fit.mu - mu) < 0.02 and abs(fit.slip_stiffness / C - 1) < 0.05


def test_brush_baseline_overestimates_mu_below_the_peak_as_the_issue_says():
    wr, v, fx, fz = ramp(1.0, 150000.0, 9800.0, util=0.7, noise=20.0)
    base = fit_window(wr, v, fx, fz, model="brush", fit_dv=False)
    imp = fit_window(wr, v, fx, fz, model="mf", shape=(1.45, 0.3), fit_dv=False)
    assert base.mu - 1.0 > 0.03          # the brush curve's flat peak: μ too high
    assert abs(imp.mu - 1.0) < abs(base.mu - 1.0)
    assert abs(base.slip_stiffness / 150000.0 - 1) < 0.15


def test_velocity_offset_is_fitted():
    wr, v, fx, fz = ramp(0.6, 135000.0, 9800.0, util=0.95, dv=0.05)
    fit = fit_window(wr, v, fx, fz, model="mf", shape=(1.45, 0.3), dv_prior_std=0.1)
    assert abs(fit.dv - 0.05) < 0.02
    assert abs(fit.mu - 0.6) < 0.02 and abs(fit.slip_stiffness / 135000 - 1) < 0.06


def test_fit_rejects_too_few_or_nan_samples():
    with pytest.raises(ValueError):
        fit_window([14.0] * 5, [14.0] * 5, [0.0] * 5, [9000.0] * 5)
    wr, v, fx, fz = ramp(1.0, 150000.0, 9800.0, util=0.9, n=50)
    fx[3] = np.nan
    with pytest.raises(ValueError):
        fit_window(wr, v, fx, fz)


# ---- the estimator on synthetic ticks --------------------------------------------------------
def _ticks(est, n_ramp, mu=0.6, C=135000.0, util=0.95, v=13.9, rear=-1.0, gap=(), front_scale=1.0):
    """Cruise, then a front drive / rear brake ramp (vehicle-force neutral; ``rear=0``: the rear
    rolls freely, an ordinary hard acceleration), then cruise. ``front_scale``: the front axle's
    force reads this many times the truth (a motor torque gain error)."""
    fz_axle = 9800.0
    wr, _, fx, _ = ramp(mu, C, fz_axle, util=util, n=n_ramp, v=v, noise=40.0)
    seq = [(v, 0.0)] * 300 + list(zip(wr, fx)) + [(v, 0.0)] * 100
    out = []
    for k, (w_r, f) in enumerate(seq):
        t = 1000.0 + 0.01 * k
        om = w_r / VC.R
        vals = {"wheel_speed_fl": om, "wheel_speed_fr": om, "wheel_speed_rl": v / VC.R * 0.99,
                "wheel_speed_rr": v / VC.R * 0.99, "accel_x": 0.0}
        valid = {r: True for r in vals}
        if k in gap:   # the accelerometer's frames stop (stale)
            valid["accel_x"] = False
        u = TickInputs(t, vals, valid, {r: 0.0 for r in vals})
        up = {"vx_mps": Estimate("vx_mps", v, 0.02, True, t),
              "accel_bias_x_mps2": Estimate("accel_bias_x_mps2", 0.0, 0.01, True, t)}
        for i, w in enumerate(("fl", "fr", "rl", "rr")):
            fw = (f * front_scale if i < 2 else rear * f) / 2
            up[f"fx_{w}_n"] = Estimate(f"fx_{w}_n", fw, 50.0, True, t)
            up[f"fz_{w}_n"] = Estimate(f"fz_{w}_n", fz_axle / 2, 100.0, True, t)
        out.append(est.step(t, u, up))
    return out


def test_estimator_publishes_mu_from_a_synthetic_excitation():
    est = FrictionEstimator(vehicle=VC)
    out = _ticks(est, 500)
    last = {e.name: e for e in out[-1]}
    assert last["mu"].valid and abs(last["mu"].value - 0.6) < 0.05
    assert abs(last["slip_stiffness"].value / 135000 - 1) < 0.1
    assert last["axle"].value == 0.0 and last["passive"].value == 0.0
    rec = est.summary()["friction"]
    assert len(rec) == 1 and rec[0]["valid"] and rec[0]["samples"] >= 400
    for k in ("t_start", "t_end", "axle", "mu", "mu_std", "slip_stiffness", "slip_stiffness_std",
              "max_utilization", "samples", "valid", "gps_latitude", "gps_longitude", "passive"):
        assert k in rec[0]
    assert rec[0]["baseline"]["mu"] is not None
    assert rec[0]["crlb_mu_std"] <= rec[0]["mu_std"]      # the CRLB is a floor


def _balance_rows(d_e, d_h, n=600, m=1900.0, res=300.0, rel_std=(0.02, 0.02), seed=0):
    """Force-balance rows (F_e, σF_e, F_h, σF_h, a_x − β, m) of a speed-held excitation whose
    axles read (1 + d_e) and (1 + d_h) times their true forces."""
    rng = np.random.default_rng(seed)
    fe = np.linspace(0.0, 8000.0, n)
    fh = res - fe                         # the holding axle keeps m a_x = F_e + F_h − F_res = 0
    acc = rng.normal(0.0, 0.03, n)        # accelerometer noise (m/s²)
    fe_m, fh_m = (1 + d_e) * fe, (1 + d_h) * fh
    return np.column_stack([fe_m, rel_std[0] * np.abs(fe_m) + 5, fh_m, rel_std[1] * np.abs(fh_m) + 5,
                            acc, np.full(n, m)])


def test_force_balance_measures_the_relative_scale_and_splits_it_by_the_priors():
    est = FrictionEstimator(vehicle=VC)
    # front +1.8 %, rear −1.2 % (the mismatch is 3 %), equal priors: half of it is the front's
    sc = est.axle_scale(_balance_rows(0.018, -0.012))
    assert sc["used"] and sc["mismatch"] == pytest.approx(0.030, abs=0.002)
    assert sc["scale"] == pytest.approx(1.015, abs=0.002)
    assert sc["scale_std"] == pytest.approx(0.02 / math.sqrt(2), rel=0.1)
    assert abs(sc["scale"] - 1.018) < 2 * sc["scale_std"]
    # both axles equally wrong: the balance cannot see it (the absolute scale is unobservable)
    sc = est.axle_scale(_balance_rows(0.02, 0.02))
    assert sc["scale"] == pytest.approx(1.0, abs=0.002)
    # a holding axle known worse (a brake gain, 6 %) takes most of the mismatch
    sc = est.axle_scale(_balance_rows(0.0, -0.05, rel_std=(0.02, 0.06)))
    assert 1.0 < sc["scale"] < 1.01 and abs(sc["scale"] - 1.0) < 2 * sc["scale_std"]
    # an implausible mismatch (30 %) is not used; a hold force unknown: no balance
    assert not est.axle_scale(_balance_rows(0.3, 0.0))["used"]
    rows = _balance_rows(0.02, 0.0)
    rows[:, 2] = np.nan
    sc = est.axle_scale(rows)
    assert not sc["used"] and sc["scale"] == 1.0 and sc["scale_std"] == est.opt["torque_scale_std"]


def test_force_balance_moves_mu_toward_the_truth_in_a_window():
    """A front force reading 4 % high over a rear that reads true: μ without the balance is 4 %
    above the estimate from true forces; with it half the mismatch is removed and the published
    std still covers the truth."""
    recs = {}
    for fb, scale in ((False, 1.0), (False, 1.04), (True, 1.04)):
        est = FrictionEstimator(vehicle=VC, force_balance=fb)
        _ticks(est, 500, front_scale=scale)
        (recs[fb, scale],) = est.summary()["friction"]
    ref, off, on = recs[False, 1.0], recs[False, 1.04], recs[True, 1.04]
    assert off["mu"] == pytest.approx(1.04 * ref["mu"], rel=0.003)
    assert off["torque_scale"] == 1.0 and on["force_balance"]["used"]
    assert on["force_balance"]["mismatch"] == pytest.approx(0.04, abs=0.005)
    assert on["torque_scale"] > 1.01
    assert on["mu"] == pytest.approx(off["mu"] / on["torque_scale"], rel=0.01)
    assert on["mu"] == pytest.approx(1.02 * ref["mu"], rel=0.006)
    assert abs(on["mu"] - 0.6) < 2 * on["mu_std"]
    assert on["baseline"]["mu"] == pytest.approx(off["baseline"]["mu"])   # the thesis method as is


def test_passive_window_from_a_hard_acceleration_is_flagged_passive():
    est = FrictionEstimator(vehicle=VC)
    out = _ticks(est, 400, mu=0.3, C=90000.0, util=0.9, rear=0.0)
    rec = est.summary()["friction"]
    assert len(rec) == 1 and rec[0]["passive"] and rec[0]["valid"]
    assert abs(rec[0]["mu"] - 0.3) < 0.03
    assert {e.name: e for e in out[-1]}["passive"].value == 1.0


def test_published_std_is_honest_on_magic_formula_tyres_of_other_shapes():
    """Truth within ±2σ in ≥ 90 % of windows, tyres whose shape is not the prior's."""
    inside = total = 0
    for c in (1.3, 1.45, 1.65):
        for E in (-0.5, 0.0, 0.3):
            for util in (0.6, 0.8, 0.95):
                for mu, C in ((1.0, 150000.0), (0.3, 90000.0)):
                    k = np.linspace(0.0, 0.4, 8000)
                    fz = 9800.0
                    f = magic_formula(k, mu, C, fz, c, E)
                    kmax = k[np.argmax(f >= util * f.max())]
                    kap = np.linspace(0.0, kmax, 400)
                    rng = np.random.default_rng(total)
                    fx = magic_formula(kap, mu, C, fz, c, E) + rng.normal(0, 50.0, kap.size)
                    v = 13.9 + rng.normal(0, 0.01)          # velocity error at the start
                    rows = np.column_stack([np.arange(400) * 0.01, 13.9 * (1 + kap),
                                            np.full(400, v), fx, np.full(400, fz)])
                    rec = FrictionEstimator(vehicle=VC).refit(rows, "excitation", 0.02)
                    total += 1
                    if rec["valid"]:
                        inside += abs(rec["mu"] - mu) <= 2 * rec["mu_std"]
                    else:
                        inside += 1   # not published
                    assert math.isfinite(rec["mu_std"]) and rec["mu_std"] > 0
    assert inside / total >= 0.9


def test_window_with_lost_inputs_is_aborted_not_published():
    est = FrictionEstimator(vehicle=VC)
    out = _ticks(est, 500, gap=range(500, 560))
    rec = est.summary()["friction"]
    assert rec and all(not r["valid"] for r in rec)
    assert rec[0]["reason"] == "aborted: inputs invalid"
    assert not {e.name: e for e in out[-1]}["mu"].valid


def test_short_window_is_rejected_and_nothing_valid_is_nan():
    est = FrictionEstimator(vehicle=VC, pre_trigger_s=0.0)
    out = _ticks(est, 40)
    rec = est.summary()["friction"]
    assert rec and not rec[0]["valid"] and rec[0]["reason"].startswith("short")
    for ests in out:
        for e in ests:
            assert not (e.valid and not math.isfinite(e.value))
    assert not {e.name: e for e in out[-1]}["mu"].valid


def test_shape_state_round_trip_and_rejects_garbage():
    est = FrictionEstimator(vehicle=VC)
    est.load_state({"shape_c": 1.4, "shape_c_std": 0.05, "shape_count": 3, "t_updated": 5.0})
    assert est.shape[0] == pytest.approx(1.4) and est.shape_std == pytest.approx(0.05)
    other = FrictionEstimator(vehicle=VC)
    other.load_state(est.state_dict())
    assert other.shape[0] == pytest.approx(1.4)
    bad = FrictionEstimator(vehicle=VC)
    bad.load_state({"shape_c": float("nan"), "shape_c_std": 0.1, "shape_count": 2})
    bad.load_state({"shape_c": 5.0, "shape_c_std": 0.1, "shape_count": 2})
    bad.load_state({"shape_c": 1.4, "shape_c_std": -1.0, "shape_count": 2})
    assert bad.shape_count == 0 and bad.state_dict() == {}


def test_shape_learned_from_a_peak_window_removes_the_prior_shape_bias():
    """The tyre (c 1.45, E 0.3) is not the prior (1.5, 0): c learned from one window near the
    peak (E held at 0) brings a later low-utilization window's μ within 0.02."""
    mu, C, fz = 1.0, 150000.0, 9800.0

    def rows(util, n=400):
        k = np.linspace(0.0, 0.4, 8000)
        f = magic_formula(k, mu, C, fz)
        kap = np.linspace(0.0, k[np.argmax(f >= util * f.max())], n)
        fx = magic_formula(kap, mu, C, fz) + np.random.default_rng(1).normal(0, 30.0, n)
        return np.column_stack([np.arange(n) * 0.01, 13.9 * (1 + kap), np.full(n, 13.9), fx,
                                np.full(n, fz)])

    est = FrictionEstimator(vehicle=VC, shape_gap_std=False)
    before = est.refit(rows(0.6), "excitation", 0.01)
    got = est.shape_from_window(rows(0.97), 0.01)
    assert got is not None
    est.learn_shape(*got)
    after = est.refit(rows(0.6), "excitation", 0.01)
    assert abs(after["mu"] - mu) < 0.02 < abs(before["mu"] - mu)
    assert after["mu_std"] < before["mu_std"]
    # by default a shape learned far from the prior is trusted only to that distance: the same μ,
    # a std at least the one the pooled c std gives, and the truth inside it
    cautious = FrictionEstimator(vehicle=VC)
    cautious.learn_shape(*got)
    again = cautious.refit(rows(0.6), "excitation", 0.01)
    assert again["mu"] == pytest.approx(after["mu"], abs=1e-9)
    assert again["mu_std"] >= after["mu_std"] and abs(again["mu"] - mu) <= 2 * again["mu_std"]


# ---- the simulator's recordings through the replay ------------------------------------------
@pytest.fixture(scope="module")
def demo():
    from canest.config import load_config
    return load_config(ROOT / "config" / "demo-ev.toml")


@pytest.mark.parametrize("surface", ["dry", "wet", "snow"])
def test_recordings_through_replay(surface, demo, tmp_path):
    """The shipped excitation drives through ``canest.pipeline.replay``: both windows found,
    valid, at the truth's times; the first (prior shape) within 0.05 of the truth's μ; the second
    uses the c the first taught, whose error is the sensors' scale (the torque reads 1.8 % high,
    half of the regeneration-held window's front/rear mismatch is removed by the force balance,
    and the load estimate is 2.8 % low from the nominal l_f: +3–5 % on μ, inside the std); C
    within 10 %; the truth inside ±2σ."""
    from canest.pipeline import replay
    log = ROOT / "recordings" / f"excitation_{surface}.log.gz"
    truth = json.loads((ROOT / "recordings" / f"excitation_{surface}.truth.json").read_text())
    res = replay(log, demo)
    est = res.summary["estimates"]
    fr = est["friction"]
    ex = [r for r in fr if not r["passive"]]
    assert len(ex) == len(truth["excitations"]) == 2
    for i, (r, tr) in enumerate(zip(ex, truth["excitations"])):
        assert r["valid"] and r["axle"] == "front"
        assert abs(r["t_end"] - tr["t_end"]) < 0.5
        assert tr["t_start"] - 0.5 < r["t_start"] < tr["t_start"] + 2.0
        assert r["t_data_start"] <= tr["t_start"] + 0.1
        assert r["gps_latitude"] is not None and 57 < r["gps_latitude"] < 58
        mu_t, c_t = tr["peak_friction_coeff"], tr["slip_stiffness_n"]
        assert abs(r["mu"] - mu_t) <= (0.05 if i == 0 else 0.05 + 0.05 * mu_t)
        assert abs(r["mu"] - mu_t) <= 2 * r["mu_std"]
        assert abs(r["slip_stiffness"] / c_t - 1) <= 0.10
        assert r["crlb_mu_std"] < r["mu_fit_std"] * 1.5 and r["crlb_mu_std"] < r["mu_std"]
        assert abs(r["baseline"]["mu"] - mu_t) <= 2 * r["baseline"]["mu_std"]
    assert ex[1]["shape_learned"] and not ex[0]["shape_learned"]
    # the force balance: the regeneration-held window (the second) sees the front +1.8 % against
    # the rear −1.2 % and takes about half of the 3 % as the front's scale
    hold = [tr["hold"] for tr in truth["excitations"]]
    regen = ex[hold.index("regen")]
    assert regen["force_balance"]["used"]
    assert regen["force_balance"]["mismatch"] == pytest.approx(0.030, abs=0.006)
    assert 1.008 < regen["torque_scale"] < 1.02
    # the latest window is what the DBC's CANEST_FRICTION carries
    assert est["mu"] == pytest.approx(ex[-1]["mu"]) and est["mu_valid"]
    assert est["slip_stiffness_std"] == pytest.approx(ex[-1]["slip_stiffness_std"])


def test_the_loads_relative_std_is_the_published_fz_std_over_the_load():
    """μ = F_x,peak / F_z carries the load's relative error: the window's rows carry the excited
    axle's published F_z std (seventh column), and the fit takes its mean over the mean load; rows
    without it (a refit of older rows) take the configured ``fz_scale_std``."""
    from canest.estimators.friction_windows import load_rel_std

    n = 50
    fz = np.full(n, 8000.0)
    sfz = np.linspace(300.0, 500.0, n)         # a boot load widening the front axle's load std
    rows = np.column_stack([np.arange(n) * 0.01, np.full(n, 10.0), np.full(n, 10.0),
                            np.full(n, 3000.0), fz, np.full(n, 2e-4), sfz])
    assert load_rel_std(rows, 0.03) == pytest.approx(400.0 / 8000.0)
    assert load_rel_std(rows[:, :6], 0.03) == 0.03
    rows[:, 6] = np.nan                          # no std published
    assert load_rel_std(rows, 0.03) == 0.03
