"""l_f and I_z: the seatbelt method against the nominal defaults, and the planar method."""
import math

import numpy as np
import pytest

from canest.estimators.seatbelt import SeatbeltInertiaEstimator
from est_physics import NOMINAL, PAYLOADS, SEATS, run_chain, vehicle_config

NOMINAL_LF, NOMINAL_IZ = NOMINAL["cog_to_front_axle_m"], NOMINAL["yaw_inertia_kgm2"]


@pytest.mark.parametrize("case", ["family", "full"])
def test_seatbelt_method_beats_the_nominal_values_when_laden(case):
    d, rec, _ = run_chain(case)
    car = d["car"]
    lf, iz = rec.value["cog_to_front_axle_m"][-1], rec.value["yaw_inertia_kgm2"][-1]
    assert rec.valid["cog_to_front_axle_m"][-1] and rec.valid["yaw_inertia_kgm2"][-1]
    assert abs(lf - car.l_f) < abs(NOMINAL_LF - car.l_f)
    assert abs(iz - car.I_z) < abs(NOMINAL_IZ - car.I_z)


@pytest.mark.parametrize("case", list(PAYLOADS))
def test_seatbelt_std_covers_the_truth(case):
    d, rec, _ = run_chain(case)
    car = d["car"]
    for name, truth in (("cog_to_front_axle_m", car.l_f), ("yaw_inertia_kgm2", car.I_z)):
        ks = np.arange(3000, len(d["t"]), 500)
        z = np.abs(rec.value[name][ks] - truth) / rec.std[name][ks]
        assert np.mean(z <= 2.0) >= 0.9, name


def test_driver_only_stays_close():
    """Driver only: the truth is within 0.5 % of the nominal values, which no estimate from a
    mass with a 2 % torque-scale bias can beat; it must stay close and say how sure it is."""
    d, rec, _ = run_chain("driver")
    car = d["car"]
    assert abs(rec.value["cog_to_front_axle_m"][-1] - car.l_f) < 0.04
    assert abs(rec.value["yaw_inertia_kgm2"][-1] - car.I_z) < 0.05 * car.I_z


def test_point_masses_with_the_exact_mass():
    """With the exact total mass and occupants of the configured mass, the method is the
    parallel-axis theorem: compare with an independent computation (unladen car 1800 kg,
    l_f 1.30 m, I_z 2900 kg·m², which the nominal values include with a 75 kg driver)."""
    vc = vehicle_config()
    est = SeatbeltInertiaEstimator(vc)
    assert est.m0 == pytest.approx(1800.0) and est.lf0 == pytest.approx(1.30)
    assert est.Iz0 == pytest.approx(2900.0)
    occ = {"driver": 75.0, "rear_right": 75.0}
    m = 1800.0 + 150.0
    lf_true = (1800 * 1.30 + 75 * 1.2 + 75 * 2.1) / m
    iz_true = 2900 + 1800 * (1.30 - lf_true) ** 2 + 75 * ((1.2 - lf_true) ** 2 + 0.4 ** 2) \
        + 75 * ((2.1 - lf_true) ** 2 + 0.45 ** 2)
    buckled = [s in occ for s in SEATS]
    lf, iz = est.distribute(m, buckled)
    assert lf == pytest.approx(lf_true, abs=1e-9) and iz == pytest.approx(iz_true, rel=1e-9)


def test_planar_method_is_not_robust():
    """Paper B: the planar-equation approach is not robust. Here its std stays large (so it is
    flagged invalid) or it is further from the truth than the seatbelt method on some case."""
    worse_or_invalid = 0
    for case in PAYLOADS:
        d, rec, _ = run_chain(case)
        car = d["car"]
        lf_p, ok_p = rec.value["cog_to_front_axle_m_planar"][-1], rec.valid["cog_to_front_axle_m_planar"][-1]
        iz_ok = rec.valid["yaw_inertia_kgm2_planar"][-1]
        lf_s = rec.value["cog_to_front_axle_m"][-1]
        assert math.isfinite(lf_p)
        if not ok_p or not iz_ok or abs(lf_p - car.l_f) > abs(lf_s - car.l_f):
            worse_or_invalid += 1
    assert worse_or_invalid >= 2


def test_a_clock_step_back_does_not_freeze_the_seatbelt_estimate():
    """The logger clock stepping back (an hour) must not hold the l_f/I_z computed before it until
    the clock catches up: a new mass estimate after the step is used at once (not after
    ``update_period_s`` of clock time, i.e. an hour later)."""
    from canest.estimators.base import Estimate, TickInputs

    est = SeatbeltInertiaEstimator(vehicle_config())
    belts = {"seatbelt_" + s: 1.0 if s == "driver" else 0.0 for s in SEATS}
    u = TickInputs(0.0, belts, {k: True for k in belts}, {k: 0.0 for k in belts})

    def lf_at(t, m):
        return est.step(t, u, {"mass_kg": Estimate("mass_kg", m, 20.0, True, t, "inertial")})[0].value

    lf_before = lf_at(1000.0, 1875.0)
    lf_more = lf_at(1000.0 + 1.0, 2100.0)          # 100+ kg more: l_f moves back
    assert lf_more > lf_before + 0.03
    assert lf_at(1000.0 - 3600.0, 1875.0) == pytest.approx(lf_before)   # right after the step
