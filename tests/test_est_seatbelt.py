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


# ---- the occupants/cargo split as uncertainty, against the load model's physics -------------

def _truth(occupants: dict, cargo_kg: float, cargo_x: float, m0=1800.0, lf0=1.30, iz0=2900.0):
    """l_f, I_z and mass of a car of unladen (m0, lf0, iz0) with point-mass occupants and cargo,
    computed independently of the estimator (parallel-axis theorem)."""
    pts = [(mk, *SEAT_XY[s]) for s, mk in occupants.items()] + [(cargo_kg, cargo_x, 0.0)]
    m = m0 + sum(p[0] for p in pts)
    lf = (m0 * lf0 + sum(p[0] * p[1] for p in pts)) / m
    iz = iz0 + m0 * (lf0 - lf) ** 2 + sum(p[0] * ((p[1] - lf) ** 2 + p[2] ** 2) for p in pts)
    return m, lf, iz


from est_physics import SEATS as SEAT_XY  # noqa: E402

LOAD_CASES = {
    # boot luggage: the mass alone could be heavy occupants; the truth is cargo
    "boot 150": ({"driver": 78.0}, 150.0),
    "boot 90, two aboard": ({"driver": 80.0, "passenger": 70.0}, 90.0),
    # heavy occupants, no cargo: the excess is on the seats
    "five heavy": ({s: 88.0 for s in SEATS}, 0.0),
    # lightly laden: a bag the mass barely shows
    "light 30": ({"driver": 75.0}, 30.0),
    "light 25, lighter passenger": ({"driver": 75.0, "passenger": 62.0}, 25.0),
}


@pytest.mark.parametrize("case", list(LOAD_CASES))
@pytest.mark.parametrize("mass_err_sigma", [-1.0, 0.0, 1.0])
def test_split_as_uncertainty_covers_the_truth_and_never_beats_nominal_the_wrong_way(case, mass_err_sigma):
    """The estimator gets the seat belts and a mass estimate with a 1.5 % std, off by up to ±1σ;
    the truth must be inside ±2σ, the estimate never farther from it than the nominal value (a
    tie within 0.1σ allowed: a 25 kg bag and a -1σ mass error cancel, the data cannot tell), and
    where truth and nominal differ by more than the std the estimate is closer."""
    occ, cargo = LOAD_CASES[case]
    m, lf_t, iz_t = _truth(occ, cargo, 3.1)
    est = SeatbeltInertiaEstimator(vehicle_config())
    sm = 0.015 * m
    lf, slf, iz, siz = est._compute(m + mass_err_sigma * sm, sm, [s in occ for s in SEATS])
    for val, std, truth, nom in ((lf, slf, lf_t, NOMINAL_LF), (iz, siz, iz_t, NOMINAL_IZ)):
        assert abs(val - truth) <= 2.0 * std
        assert abs(val - truth) <= abs(nom - truth) + 0.1 * std
        if abs(nom - truth) > std:
            assert abs(val - truth) < abs(nom - truth)


def test_boot_cargo_moves_lf_most_of_the_way():
    """150 kg in the boot of a car weighed unladen (its mass known exactly) is beyond what one
    driver's spread explains: l_f moves at least 3/4 of the way from nominal to the truth
    (deciding 'occupants first' moved it the wrong way)."""
    occ, cargo = LOAD_CASES["boot 150"]
    m, lf_t, _ = _truth(occ, cargo, 3.1)
    est = SeatbeltInertiaEstimator(vehicle_config(), unladen_mass_rel_std=0.0)
    lf, slf, _, _ = est._compute(m, 0.015 * m, [s in occ for s in SEATS])
    assert (lf - NOMINAL_LF) >= 0.75 * (lf_t - NOMINAL_LF)


def test_an_ambiguous_excess_widens_the_std():
    """An excess (60 kg over one driver) the occupants' spread can barely explain (the split is in doubt) gives a wider
    l_f std from the load model (the unladen reference's share set to zero) than no excess, and its
    value lies between the two readings (all on the driver, all in the boot)."""
    est = SeatbeltInertiaEstimator(vehicle_config(), unladen_cog_std_m=0.0)
    b = [s == "driver" for s in SEATS]
    m_nom = est.m0 + 75.0
    s0 = est._compute(m_nom, 28.0, b)[1]
    lf_amb, s_amb, _, _ = est._compute(m_nom + 60.0, 28.0, b)
    assert s_amb > 2.0 * s0
    lf_occ = est.distribute(m_nom + 60.0, b)[0]               # all 60 kg on the driver
    lf_cargo = est.distribute(m_nom + 60.0, b, cargo_kg=60.0)[0]   # all 60 kg in the boot
    assert lf_occ + 0.2 * (lf_cargo - lf_occ) < lf_amb < lf_cargo - 0.2 * (lf_cargo - lf_occ)


def test_random_loads_honesty_contract():
    """Random cars (unladen reference off by its configured std), occupants N(75, 15) kg on
    random seats, cargo none or uniform up to 300 kg at 0.3 ± 0.5 m behind the rear axle, mass
    estimate with a 1.5 % std: over them the truth is within ±2σ ≥ 90 % and ±4σ ≥ 99 %, and the
    estimate never goes the wrong way from nominal by more than its std."""
    rng = np.random.default_rng(3)
    est = SeatbeltInertiaEstimator(vehicle_config())
    z_lf, z_iz, wrong = [], [], 0
    for _ in range(600):
        seats = [s for s in SEATS if s == "driver" or rng.random() < 0.4]
        occ = {s: float(np.clip(rng.normal(75.0, 15.0), 25.0, 140.0)) for s in seats}
        cargo = 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, 300.0))
        lf0 = 1.30 + rng.normal(0.0, 0.04)
        iz0 = 2900.0 * (1.0 + rng.normal(0.0, 0.05))
        m, lf_t, iz_t = _truth(occ, cargo, 3.07 + rng.normal(0.0, 0.5), lf0=lf0, iz0=iz0)
        sm = 0.015 * m
        lf, slf, iz, siz = est._compute(m + rng.normal(0.0, sm), sm, [s in occ for s in SEATS])
        z_lf.append(abs(lf - lf_t) / slf)
        z_iz.append(abs(iz - iz_t) / siz)
        # the truth's shift from the nominal value, without the (unseen) reference error
        _, lf_t_ref, _ = _truth(occ, cargo, 3.07)
        shift_t, shift_e = lf_t_ref - NOMINAL_LF, lf - NOMINAL_LF
        wrong += shift_t * shift_e < 0 and abs(shift_e) > slf
    for z in (np.array(z_lf), np.array(z_iz)):
        assert np.mean(z <= 2.0) >= 0.90 and np.mean(z <= 4.0) >= 0.99
    assert wrong == 0


def _random_load(rng, unladen_rel_err: float):
    """A random car (unladen mass off its nominal 1800 kg by ``unladen_rel_err``, that extra at
    its own CoG; l_f and I_z of the reference off by about their configured std), occupants and cargo
    as in the test above: (belts, true m, l_f, I_z)."""
    seats = [s for s in SEATS if s == "driver" or rng.random() < 0.4]
    occ = {s: float(np.clip(rng.normal(75.0, 15.0), 25.0, 140.0)) for s in seats}
    cargo = 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, 300.0))
    m0 = 1800.0 * (1.0 + unladen_rel_err)
    lf0 = 1.30 + rng.normal(0.0, 0.04)
    iz0 = 2900.0 * (1.0 + rng.normal(0.0, 0.05))
    m, lf, iz = _truth(occ, cargo, 3.07 + rng.normal(0.0, 0.5), m0=m0, lf0=lf0, iz0=iz0)
    return [s in occ for s in SEATS], m, lf, iz


def test_random_loads_on_cars_off_their_nominal_mass_honesty_contract():
    """Cars heavier or lighter than their nominal mass (N(0, 3 %): trim, options), random
    occupants and cargo: the truth is within ±2σ ≥ 90 % and ±4σ ≥ 99 % for l_f and I_z."""
    rng = np.random.default_rng(8)
    est = SeatbeltInertiaEstimator(vehicle_config())
    z = []
    for _ in range(400):
        belts, m, lf_t, iz_t = _random_load(rng, rng.normal(0.0, 0.03))
        sm = 0.01 * m
        lf, slf, iz, siz = est._compute(m + rng.normal(0.0, sm), sm, belts)
        z.append((abs(lf - lf_t) / slf, abs(iz - iz_t) / siz))
    z = np.array(z)
    assert np.all(np.mean(z <= 2.0, axis=0) >= 0.90) and np.all(np.mean(z <= 4.0, axis=0) >= 0.99)


@pytest.mark.parametrize("rel_err", [0.03, -0.03])
def test_an_unladen_mass_off_its_nominal_moves_no_load(rel_err):
    """A car 3 % heavier (lighter) than its nominal mass, a driver aboard, nothing in the boot:
    the extra mass is at the car's own CoG. Taking the nominal mass as exact
    (``unladen_mass_rel_std = 0``) puts a heavier car's excess in the boot; the split keeps
    l_f within 0.6 of that error (the boot is still possible) and the truth inside ±2σ."""
    m0 = 1800.0 * (1.0 + rel_err)
    m, lf_t, iz_t = _truth({"driver": 75.0}, 0.0, 3.1, m0=m0)
    belts = [s == "driver" for s in SEATS]
    lf, slf, iz, siz = SeatbeltInertiaEstimator(vehicle_config())._compute(m, 0.01 * m, belts)
    lf_x = SeatbeltInertiaEstimator(vehicle_config(), unladen_mass_rel_std=0.0)._compute(
        m, 0.01 * m, belts)[0]
    assert abs(lf - lf_t) <= 2.0 * slf and abs(iz - iz_t) <= 2.0 * siz
    if rel_err > 0:
        assert abs(lf - lf_t) < 0.6 * abs(lf_x - lf_t), (lf, lf_x, lf_t)
    else:
        assert abs(lf - lf_t) <= abs(lf_x - lf_t) + 1e-3, (lf, lf_x, lf_t)


def test_without_a_mass_estimate_it_keeps_the_nominal_occupants():
    """No valid mass: nothing has measured a load, so l_f and I_z are the buckled seats' nominal
    occupants (the prior's mean would put a cargo in the boot that nothing has seen), with a std
    wider than with a mass estimate (the prior's loads)."""
    from canest.estimators.base import Estimate, TickInputs

    vc = vehicle_config()
    belts = {"seatbelt_" + s: 1.0 if s == "driver" else 0.0 for s in SEATS}
    u = TickInputs(0.0, belts, {k: True for k in belts}, {k: 0.0 for k in belts})
    exact_reference = dict(unladen_cog_std_m=0.0, unladen_yaw_inertia_rel_std=0.0)
    est = SeatbeltInertiaEstimator(vc, **exact_reference)   # the loads' spread alone
    lf, iz, _ = est.step(0.0, u, {})
    assert lf.value == pytest.approx(NOMINAL_LF) and iz.value == pytest.approx(NOMINAL_IZ)
    m = est.m0 + 75.0
    with_mass = SeatbeltInertiaEstimator(vc, **exact_reference).step(
        0.0, u, {"mass_kg": Estimate("mass_kg", m, 0.015 * m, True, 0.0, "inertial")})
    assert lf.std > 1.3 * with_mass[0].std and iz.std > 1.3 * with_mass[1].std


def test_a_driver_alone_loads_the_left_wheels(demo_config_path):
    """The driver's seat is left of the centre line: a car with its driver alone has its CoG at
    y = m_d y_d / m (moment about the centre line), and its wheels carry that moment, the left
    ones more: Σ (F_z,left − F_z,right) · S / 2 = m g y, whatever the axles' shares. The
    published lateral CoG and the static loads (mass known) must say so, within 2σ."""
    from canest.config import load_config
    from canest.estimators.base import Estimate, TickInputs
    from canest.estimators.tyre_forces import TyreForceEstimator

    loaded = load_config(demo_config_path)
    seats = loaded.vehicle.seats
    assert seats[0].y_m > 0.1
    # the unladen car known to be centred: the std is the occupant's alone
    est_s = SeatbeltInertiaEstimator(loaded, unladen_cog_lateral_std_m=0.0)
    est_f = TyreForceEstimator(loaded)
    m = est_s.m0 + seats[0].occupant_mass_kg
    y_true = seats[0].occupant_mass_kg * seats[0].y_m / m        # the unladen car centred
    roles = {"seatbelt_" + s.name: 1.0 if s is seats[0] else 0.0 for s in seats}
    roles.update({"em_torque_front": 0.0, "em_torque_rear": 0.0, "accel_x": 0.0, "accel_y": 0.0,
                  "yaw_rate": 0.0, "steering_wheel_angle": 0.0})
    u = TickInputs(1.0, roles, {r: True for r in roles}, {r: 0.0 for r in roles})
    up = {"mass_kg": Estimate("mass_kg", m, 1e-6 * m, True, 1.0, "inertial")}
    up.update({e.name: e for e in est_s.step(1.0, u, up)})
    y = up["cog_lateral_m"]
    assert y.valid and abs(y.value - y_true) <= 2.0 * y.std and y.std < 0.5 * y_true
    fz = {e.name: e for e in est_f.step(1.0, u, up) if e.name.startswith("fz_")}
    S, g = est_f.vc.S, est_f.vc.g
    left_minus_right = (fz["fz_fl_n"].value + fz["fz_rl_n"].value
                        - fz["fz_fr_n"].value - fz["fz_rr_n"].value)
    assert left_minus_right * S / 2.0 == pytest.approx(m * g * y.value, rel=1e-9)
    assert abs(left_minus_right * S / 2.0 - m * g * y_true) <= 2.0 * m * g * y.std


def test_planar_l_f_is_no_surer_than_its_model(demo_config_path):
    """A steady turn whose rear axle force is 5 % above the single-track model's (unmodelled load
    transfer, a non-linear tyre): eq. 3.25 then gives an l_f 5 % off in every sample, which no
    number of samples averages away. The planar l_f must hold the truth within its 2σ, and
    still be published valid."""
    from canest.config import load_config
    from canest.estimators._common import estimate
    from canest.estimators.base import TickInputs
    from canest.estimators.seatbelt import PlanarInertiaEstimator

    loaded = load_config(demo_config_path)
    est = PlanarInertiaEstimator(loaded)
    vc = est.vc
    m, lf, v, a_y, delta = 1800.0, 1.40, 15.0, 3.0, 0.05
    fr, cda, rho = 0.011, 0.7, est.opt["rho_air"]
    Fyr = 1.05 * m * a_y * lf / vc.L                 # 5 % above the model's
    Fyf = (m * a_y - Fyr) / math.cos(delta)          # eq. 3.24 with F_x,f = 0
    Fxr = Fyf * math.sin(delta) + fr * m * vc.g + 0.5 * rho * cda * v * v   # eq. 3.23, a_x = 0
    roles = {"steering_wheel_angle": delta * vc.i_s, "accel_x": 0.0, "accel_y": a_y}
    for k in range(6000):
        t = 0.01 * k
        u = TickInputs(t, roles, {r: True for r in roles}, {r: 0.0 for r in roles})
        up = {n: estimate(n, val, sd, True, t, "test") for n, val, sd in (
            ("vx_mps", v, 0.02), ("yaw_accel_radps2", 0.0, 0.01), ("mass_kg", m, 5.0),
            ("drag_area_m2", cda, 0.01), ("rolling_resistance_coeff", fr, 0.001),
            ("accel_offset_x_mps2", 0.0, 0.01), ("fx_fl_n", 0.0, 5.0), ("fx_fr_n", 0.0, 5.0),
            ("fx_rl_n", Fxr / 2, 5.0), ("fx_rr_n", Fxr / 2, 5.0))}
        out = {e.name: e for e in est.step(t, u, up)}
    e = out["cog_to_front_axle_m_planar"]
    assert abs(e.value - 1.05 * lf) < 0.01          # the model's l_f, as eq. 3.25 gives it
    assert e.valid and abs(e.value - lf) <= 2.0 * e.std
