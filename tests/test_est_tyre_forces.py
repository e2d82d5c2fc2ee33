"""F_x per wheel, F_z per wheel, F_y per axle and wheel, brake gains — against the synthetic car.

NRMSE here is RMS error over the range of the truth (F_x, F_y), and RMS error over the mean load
for F_z (whose range is only the load transfer).
"""
import math

import numpy as np
import pytest

from est_physics import PAYLOADS, W, run_chain


def nrmse(est, truth, sel):
    e = est[sel] - truth[sel]
    return float(np.sqrt(np.mean(e ** 2)) / (truth[sel].max() - truth[sel].min()))


@pytest.mark.parametrize("case", list(PAYLOADS))
def test_fx_per_wheel_and_fy_per_axle(case):
    d, rec, _ = run_chain(case)
    tr = d["truth"]
    mv = tr["moving"]
    for i, w in enumerate(W):
        sel = mv & rec.valid[f"fx_{w}_n"]
        assert sel.mean() > 0.6 * mv.mean()
        assert nrmse(rec.value[f"fx_{w}_n"], tr["Fx"][:, i], sel) <= 0.05, w
    for name, key in (("fy_front_n", "Fyf"), ("fy_rear_n", "Fyr")):
        sel = mv & rec.valid[name] & (tr["vx"] > 3)
        assert nrmse(rec.value[name], tr[key], sel) <= 0.08, name


@pytest.mark.parametrize("case", list(PAYLOADS))
def test_fz_per_wheel(case):
    d, rec, _ = run_chain(case)
    tr = d["truth"]
    mv = tr["moving"] & rec.valid["mass_kg"]   # F_z needs the mass: from when it is known
    for i, w in enumerate(W):
        e = rec.value[f"fz_{w}_n"][mv] - tr["Fz"][mv, i]
        assert np.sqrt(np.mean(e ** 2)) / tr["Fz"][mv, i].mean() < 0.05, w


def test_fx_during_friction_braking():
    d, rec, _ = run_chain("family")
    tr = d["truth"]
    braking = (d["sig"]["brake_pressure_fl"] > 5e5) & tr["moving"]
    assert braking.sum() > 200
    for i, w in enumerate(W):
        sel = braking & rec.valid[f"fx_{w}_n"]
        assert sel.sum() > 0.8 * braking.sum()
        e = rec.value[f"fx_{w}_n"][sel] - tr["Fx"][sel, i]
        assert np.sqrt(np.mean(e ** 2)) < 0.08 * np.abs(tr["Fx"][sel, i]).mean(), w


def test_brake_gain_total_torque():
    """With equal pressures front and rear only the total is identified: check the total, and the
    front gain within the std that carries the unidentified split."""
    d, rec, _ = run_chain("full")
    car = d["car"]
    k = len(d["t"]) - 1
    gf, gr = rec.value["brake_gain_fl"][k], rec.value["brake_gain_rl"][k]
    assert rec.valid["brake_gain_fl"][k] and rec.valid["brake_gain_rr"][k]
    braking = d["sig"]["brake_pressure_fl"] > 5e5
    pf, pr = d["truth"]["p_f"][braking], d["truth"]["p_r"][braking]
    est_total = gf * pf + gr * pr
    true_total = car.gain_f * pf + car.gain_r * pr
    assert abs(est_total.sum() / true_total.sum() - 1) < 0.05
    assert abs(gf - car.gain_f) < 3 * rec.std["brake_gain_fl"][k]


def test_lateral_distribution_by_vertical_load_is_reported():
    """Paper A: distributing F_y by F_z is the common approach and is weak. The synthetic tyres
    have a load-sensitive cornering stiffness; the per-wheel estimates are finite and valid but
    their error is larger, relative to the wheel force, than the axle estimate's."""
    d, rec, _ = run_chain("full")
    tr = d["truth"]
    sel = tr["moving"] & rec.valid["fy_fl_n"] & (np.abs(tr["ay"]) > 1.0)
    assert sel.sum() > 100
    axle_rel = np.sqrt(np.mean((rec.value["fy_front_n"][sel] - tr["Fyf"][sel]) ** 2)) / np.abs(tr["Fyf"][sel]).mean()
    wheel_rel = np.sqrt(np.mean((rec.value["fy_fr_n"][sel] - tr["Fy_w"][sel, 1]) ** 2)) / np.abs(tr["Fy_w"][sel, 1]).mean()
    assert wheel_rel > axle_rel


def test_no_valid_output_is_nan():
    for case in PAYLOADS:
        _, rec, _ = run_chain(case)
        for name in rec.value:
            assert not np.any(rec.valid[name] & ~np.isfinite(rec.value[name])), name



def _held_tick(est_b, est_f, wheel_speed: float, pressure_pa: float, t: float):
    """One tick of a car on level ground through brake_torque then tyre_forces: the rear motor
    with 20 N·m at its shaft, every wheel at ``wheel_speed`` under ``pressure_pa``."""
    from canest.estimators._common import estimate
    from canest.estimators.base import TickInputs

    roles = {"em_torque_front": 0.0, "em_torque_rear": 20.0, "accel_x": 0.0, "accel_y": 0.0,
             "yaw_rate": 0.0, "steering_wheel_angle": 0.0}
    roles.update({f"wheel_speed_{w}": wheel_speed for w in W})
    roles.update({f"brake_pressure_{w}": pressure_pa for w in W})
    u = TickInputs(t, roles, {r: True for r in roles}, {r: 0.0 for r in roles})
    up = {f"wheel_accel_{w}_radps2": estimate(f"wheel_accel_{w}_radps2", 0.0, 0.2, True, t, "velocity")
          for w in W}
    bt = {e.name: e for e in est_b.step(t, u, up)}
    up.update(bt)
    fx = {e.name: e for e in est_f.step(t, u, up) if e.name.startswith("fx_")}
    return bt, fx


def test_a_held_wheel_has_no_force_from_its_brake_torque(demo_config_path):
    """Standstill with the brake held: G·p bounds the torque the brake transmits (static friction
    in the brake); the wheel equation would publish −G p / R ≈ −1.5 kN that the tyre does not
    carry. The held wheel's brake torque and F_x are invalid; a stopped wheel without pressure
    keeps F_x = T_EM,i / R; a rolling wheel under the same pressure is the wheel equation again."""
    from canest.config import load_config
    from canest.estimators.brake_torque import BrakeTorqueEstimator
    from canest.estimators.tyre_forces import TyreForceEstimator

    loaded = load_config(demo_config_path)
    est_b = BrakeTorqueEstimator(loaded, gain_prior_rel_std=0.05)   # gains known: valid from the start
    est_f = TyreForceEstimator(loaded)
    vc = est_f.vc
    bt, fx = _held_tick(est_b, est_f, wheel_speed=0.0, pressure_pa=20e5, t=10.0)
    assert not bt["brake_torque_fl_nm"].valid and bt["brake_torque_fl_nm"].value > 400.0
    assert not any(fx[f"fx_{w}_n"].valid for w in W)
    bt, fx = _held_tick(est_b, est_f, wheel_speed=0.0, pressure_pa=0.0, t=10.01)
    assert fx["fx_rl_n"].valid and fx["fx_rl_n"].value == pytest.approx(20.0 * vc.i_r / 2 / vc.R)
    bt, fx = _held_tick(est_b, est_f, wheel_speed=30.0, pressure_pa=20e5, t=10.02)
    g = bt["brake_torque_fl_nm"]
    assert g.valid and fx["fx_fl_n"].valid and fx["fx_fl_n"].value == pytest.approx(-g.value / vc.R)


def test_fx_std_covers_a_torque_sample_one_can_period_old(demo_config_path):
    """A tip-in: the rear motor's torque rises at 300 N·m/s at its shaft and reaches the estimator
    one 10 ms CAN period late. The wheel carries T(t)/R (ω̇ = 0), the estimate is T(t − 10 ms)/R,
    off by Ṫ · 10 ms / R (≈ 45 N): its std must cover that within 2σ through the ramp, and fall
    back to the steady std within 0.3 s after it."""
    from canest.config import load_config
    from canest.estimators._common import estimate
    from canest.estimators.base import TickInputs
    from canest.estimators.brake_torque import BrakeTorqueEstimator
    from canest.estimators.tyre_forces import TyreForceEstimator

    loaded = load_config(demo_config_path)
    est_b, est_f = BrakeTorqueEstimator(loaded), TyreForceEstimator(loaded)
    vc = est_f.vc
    rate, lag, dt = 300.0, 0.01, 0.01

    def shaft(t):
        return 20.0 + rate * min(max(t - 1.0, 0.0), 0.5)    # ramp from t = 1 s to 1.5 s

    z, steady = [], {}
    t_end = shaft(2.0) * vc.i_r / 2        # the wheel's torque after the ramp
    steady["without timing"] = math.hypot(est_f.opt["torque_scale_std"] * t_end / vc.R, 5.0,
                                          vc.I_w * 0.2 / vc.R)
    for k in range(250):
        t = k * dt
        roles = {"em_torque_front": 0.0, "em_torque_rear": shaft(t - lag), "accel_x": 0.0,
                 "accel_y": 0.0, "yaw_rate": 0.0, "steering_wheel_angle": 0.0}
        roles.update({f"wheel_speed_{w}": 30.0 for w in W})
        roles.update({f"brake_pressure_{w}": 0.0 for w in W})
        u = TickInputs(t, roles, {r: True for r in roles}, {r: 0.0 for r in roles})
        up = {f"wheel_accel_{w}_radps2": estimate(f"wheel_accel_{w}_radps2", 0.0, 0.2, True, t,
                                                   "velocity") for w in W}
        up.update({e.name: e for e in est_b.step(t, u, up)})
        fx = {e.name: e for e in est_f.step(t, u, up)}["fx_rl_n"]
        assert fx.valid
        truth = shaft(t) * vc.i_r / 2 / vc.R
        if 1.02 <= t <= 1.5:
            z.append((fx.value - truth) / fx.std)
        if k == 249:
            steady["after"] = fx.std
    z = np.abs(np.array(z))
    assert z.min() > 0.1                 # the lag is there: the estimate trails the truth
    assert np.all(z <= 2.0), z.max()
    assert steady["after"] < 1.1 * steady["without timing"]


def test_a_pressure_reading_zero_leaves_the_brake_torque_uncertain(demo_config_path):
    """A line pressure sensor reads 0 while the line holds 0.06 bar (a release's tail, the
    sensor's zero): the pads carry G · 0.06 bar. The brake torque published at zero pressure must
    have that inside 2σ — never 0 ± 0."""
    from canest.config import load_config
    from canest.estimators.brake_torque import BrakeTorqueEstimator
    from canest.estimators.tyre_forces import TyreForceEstimator

    loaded = load_config(demo_config_path)
    est_b, est_f = BrakeTorqueEstimator(loaded), TyreForceEstimator(loaded)
    bt, _ = _held_tick(est_b, est_f, wheel_speed=30.0, pressure_pa=0.0, t=5.0)
    for w in W:
        tb = bt[f"brake_torque_{w}_nm"]
        gain = bt[f"brake_gain_{w}"].value
        assert tb.valid
        assert abs(tb.value - gain * 0.06e5) <= 2.0 * tb.std, w


@pytest.mark.parametrize("case", ["boot 150", "boot 90, two aboard", "five heavy", "light 30"])
@pytest.mark.parametrize("mass_err_sigma", [-1.0, 1.0])
def test_rear_fz_carries_the_seatbelt_uncertainty(case, mass_err_sigma):
    """Downstream of the seatbelt estimate: the static rear-wheel load m g l_f / 2L of the true
    load case is inside ±2σ of F_z computed from the estimated m and l_f (cruising straight,
    level), and the std holds the l_f share ∂F_z/∂l_f · σ_lf = m g σ_lf / 2L."""
    from canest.estimators.base import Estimate, TickInputs
    from canest.estimators.seatbelt import SeatbeltInertiaEstimator
    from canest.estimators.tyre_forces import TyreForceEstimator
    from est_physics import SEATS, vehicle_config
    from test_est_seatbelt import LOAD_CASES, _truth

    occ, cargo = LOAD_CASES[case]
    m, lf_t, _ = _truth(occ, cargo, 3.1)
    vc = vehicle_config()
    sm = 0.015 * m
    m_hat = m + mass_err_sigma * sm
    lf, slf, iz, siz = SeatbeltInertiaEstimator(vc)._compute(m_hat, sm, [s in occ for s in SEATS])
    up = {"mass_kg": Estimate("mass_kg", m_hat, sm, True, 0.0, "inertial"),
          "cog_to_front_axle_m": Estimate("cog_to_front_axle_m", lf, slf, True, 0.0, "seatbelt"),
          "yaw_inertia_kgm2": Estimate("yaw_inertia_kgm2", iz, siz, True, 0.0, "seatbelt")}
    vals = {"accel_x": 0.0, "accel_y": 0.0, "yaw_rate": 0.0, "steering_wheel_angle": 0.0,
            "em_torque_front": 0.0, "em_torque_rear": 0.0}
    u = TickInputs(0.0, vals, {k: True for k in vals}, {k: 0.0 for k in vals})
    est = TyreForceEstimator(vc)
    out = {e.name: e for e in est.step(0.0, u, up)}
    L, g = est.vc.L, est.vc.g
    truth = m * g * lf_t / (2 * L)
    for w in ("rl", "rr"):
        e = out[f"fz_{w}_n"]
        assert e.valid
        assert abs(e.value - truth) <= 2.0 * e.std, w
        assert e.std >= m_hat * g * slf / (2 * L), w
