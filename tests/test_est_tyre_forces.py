"""F_x per wheel, F_z per wheel, F_y per axle and wheel, brake gains — against the synthetic car.

NRMSE here is RMS error over the range of the truth (F_x, F_y), and RMS error over the mean load
for F_z (whose range is only the load transfer).
"""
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
    """With the thesis's known front/rear ratio only the total is identified: check the total."""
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
