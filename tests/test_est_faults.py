"""Faults: NaN and invalid inputs, stale signals, a frozen wheel-speed sensor, a locked wheel,
missing wheel speeds, a bad GPS sample — valid flags right, no NaN valid, recovery afterwards."""
import math

import numpy as np
import pytest

from canest.estimators.chain import default_estimators
from est_physics import Recorder, loaded_car, simulate, vehicle_config

SCHEDULE = [(3, 0, 0, 0), (8, 2.0, 0, 0), (20, 0, 0, 0.02), (6, -1.0, 0, 0), (10, 0.5, 0, 0),
            (20, 0, 0.01, 0.02), (8, -1.2, 0, 0), (8, 1.0, 0, 0), (None, -1.5, 0, 0), (8, 0, 0, 0)]
T = 100.0

FREEZE = (28.0, 38.0)
LOCK = (45.0, 46.5)
NO_WHEELS = (55.0, 58.0)
NO_ACCEL = (20.0, 22.0)
NAN_TORQUE = (65.0, 67.0)
BAD_GPS = (72.0, 74.0)


def _inside(t, win):
    return win[0] <= t < win[1]


def make_faults(data):
    frozen = {}

    def freeze(t, v, ok):
        if _inside(t, FREEZE):
            frozen.setdefault("v", v)
            return frozen["v"], ok
        return v, ok

    def lock(t, v, ok):
        return (0.0, ok) if _inside(t, LOCK) else (v, ok)

    def no_wheel(t, v, ok):
        return (v, False) if _inside(t, NO_WHEELS) else (v, ok)

    def no_accel(t, v, ok):
        return (math.nan, False) if _inside(t, NO_ACCEL) else (v, ok)

    def nan_torque(t, v, ok):
        return (math.nan, True) if _inside(t, NAN_TORQUE) else (v, ok)

    def rl(t, v, ok):
        v, ok = lock(t, v, ok)
        return no_wheel(t, v, ok)

    def fr(t, v, ok):
        v, ok = freeze(t, v, ok)
        return no_wheel(t, v, ok)

    return {"wheel_speed_fr": fr, "wheel_speed_rl": rl, "wheel_speed_fl": no_wheel,
            "wheel_speed_rr": no_wheel, "accel_x": no_accel, "em_torque_front": nan_torque}


_CACHE = {}


def run():
    if not _CACHE:
        car = loaded_car({"driver": 80.0, "passenger": 70.0})
        d = simulate(T=T, seed=21, schedule=SCHEDULE, car=car)
        # a GPS sample reading 0 m/s while driving (a receiver glitch), fresh
        g = d["sig"]["gps_speed"]
        ages = d["ages"]["gps_speed"]
        t = d["t"]
        sel = (t >= BAD_GPS[0]) & (t < BAD_GPS[1])
        g[sel] = 0.0
        ages[sel] = np.minimum(ages[sel], 0.0)
        chain = default_estimators(vehicle_config())
        rec = Recorder(chain, len(t)).run(d, faults=make_faults(d))
        _CACHE["r"] = (d, rec, chain)
    return _CACHE["r"]


def window(d, win, pad=0.0):
    t = d["t"]
    return (t >= win[0] + pad) & (t < win[1])


def test_scenario_moves_through_the_faults():
    d, _, _ = run()
    for win in (FREEZE, LOCK, NO_WHEELS, NAN_TORQUE, BAD_GPS):
        assert d["truth"]["vx"][window(d, win)].min() > 3.0


def test_no_valid_output_is_ever_nan():
    _, rec, _ = run()
    for name in rec.value:
        bad = rec.valid[name] & ~np.isfinite(rec.value[name])
        assert not bad.any(), name
        assert not np.any(rec.valid[name] & ~np.isfinite(rec.std[name]) & ~np.isnan(rec.std[name])), name


@pytest.mark.parametrize("win", [FREEZE, LOCK, NO_ACCEL, BAD_GPS, NAN_TORQUE])
def test_vx_stays_right_through_the_fault(win):
    d, rec, _ = run()
    sel = window(d, win)
    err = rec.value["vx_mps"][sel] - d["truth"]["vx"][sel]
    assert rec.valid["vx_mps"][sel].all()
    assert np.sqrt(np.mean(err ** 2)) < 0.1


def test_vx_without_any_wheel_speed_coasts_on_the_accelerometer():
    d, rec, _ = run()
    sel = window(d, NO_WHEELS)
    err = rec.value["vx_mps"][sel] - d["truth"]["vx"][sel]
    assert np.abs(err).max() < 0.3
    assert rec.std["vx_mps"][sel][-1] > rec.std["vx_mps"][sel][0]    # and says it is less sure
    assert not rec.valid["slip_fl"][sel].any()
    # F_x needs ω̇ only for the small I_w ω̇ / R term: the vehicle's acceleration stands in, with
    # a wider std
    assert rec.valid["fx_fl_n"][sel].all()
    e = rec.value["fx_fl_n"][sel] - d["truth"]["Fx"][sel, 0]
    assert np.sqrt(np.mean(e ** 2)) < 60.0
    # (the steady std: F_x's std also follows how fast the force changes, in both windows)
    assert np.median(rec.std["fx_fl_n"][sel]) > 1.5 * np.median(rec.std["fx_fl_n"][window(d, (50.0, 54.0))])


def test_frozen_sensor_is_detected_and_recovers():
    d, rec, _ = run()
    sel = window(d, FREEZE, pad=1.0)
    assert not rec.valid["slip_fr"][sel].any()
    assert rec.valid["slip_fl"][sel].all()
    after = window(d, (FREEZE[1] + 1.0, FREEZE[1] + 5.0))
    assert rec.valid["slip_fr"][after].all()
    e = rec.value["slip_fr"][after] - d["truth"]["slip"][after, 1]
    assert np.abs(e).max() < 0.01


def test_locked_wheel_shows_full_slip():
    d, rec, chain = run()
    sel = window(d, LOCK, pad=0.1)
    s = rec.value["slip_rl"][sel]
    assert rec.valid["slip_rl"][sel].all() and np.all(s < -0.9)
    after = window(d, (LOCK[1] + 0.5, LOCK[1] + 3.0))
    assert rec.valid["slip_rl"][after].all()
    assert np.abs(rec.value["slip_rl"][after] - d["truth"]["slip"][after, 2]).max() < 0.01


def test_a_wheel_stuck_at_zero_for_long_is_a_failed_sensor():
    d = simulate(T=20, seed=3, schedule=[(2, 0, 0, 0), (6, 2.0, 0, 0), (12, 0, 0, 0)], lateral=False)
    from canest.estimators.velocity import VelocityEstimator
    est = VelocityEstimator(vehicle_config())
    dead = {"wheel_speed_rr": lambda t, v, ok: (0.0, ok) if t >= 10.0 else (v, ok)}
    rec = Recorder([est], len(d["t"])).run(d, faults=dead)
    t = d["t"]
    assert rec.valid["slip_rr"][(t > 10.2) & (t < 12.5)].all()     # a lock, at first
    assert not rec.valid["slip_rr"][t > 13.5].any()                # then a failed sensor
    err = rec.value["vx_mps"][t > 10] - d["truth"]["vx"][t > 10]
    assert np.abs(err).max() < 0.1


def test_nan_torque_invalidates_fx_and_recovers():
    d, rec, _ = run()
    sel = window(d, NAN_TORQUE)
    assert not rec.valid["fx_fl_n"][sel].any() and not rec.valid["fx_fr_n"][sel].any()
    assert rec.valid["fx_rl_n"][sel].all()
    after = window(d, (NAN_TORQUE[1] + 0.2, NAN_TORQUE[1] + 3.0))
    assert rec.valid["fx_fl_n"][after].all()


def test_nan_front_torque_leaves_the_rear_axle_lateral_force():
    """F_yf needs F_x,f (its sin δ term); F_yr = (m a_y l_f − I_z ψ̈)/L does not, so it stays
    valid and right while the front torque is unknown (as on a combustion car)."""
    d, rec, _ = run()
    sel = window(d, NAN_TORQUE)
    assert not rec.valid["fy_front_n"][sel].any()
    assert rec.valid["fy_rear_n"][sel].all() and rec.valid["fy_rl_n"][sel].all()
    tr = d["truth"]
    e = rec.value["fy_rear_n"][sel] - tr["Fyr"][sel]
    scale = max(np.abs(tr["Fyr"][sel]).max(), 200.0)
    assert np.sqrt(np.mean(e ** 2)) < 0.1 * scale


def test_parameters_survive_the_faults():
    d, rec, _ = run()
    car = d["car"]
    k = len(d["t"]) - 1
    assert rec.valid["mass_kg"][k]
    assert abs(rec.value["mass_kg"][k] - car.m) < 2 * rec.std["mass_kg"][k]
    assert abs(rec.value["mass_kg"][k] - car.m) < 0.03 * car.m
    end = window(d, (T - 8.0, T))
    assert np.all(np.abs(rec.value["vx_mps"][end] - d["truth"]["vx"][end]) < 0.1)


def _run_inertial(d, faults=None, ages=None, k1=None):
    from canest.estimators.inertial import InertialEstimator
    from canest.estimators.velocity import VelocityEstimator
    from est_physics import tick_inputs
    from canest.estimators.base import TickInputs
    vc = vehicle_config()
    vel, ine = VelocityEstimator(vc), InertialEstimator(vc)
    for k in range(len(d["t"]) if k1 is None else k1):
        u = tick_inputs(d, k, faults)
        if ages:
            u = TickInputs(u.t, u._values, u._valid, {**u._age, **ages})
        up = {}
        for e in (vel, ine):
            for x in e.step(u.t, u, up):
                up[x.name] = x
    return ine


def test_stale_signals_do_not_update_the_mass():
    d = simulate(T=40, seed=8, lateral=False)
    fresh = _run_inertial(d)
    stale = _run_inertial(d, ages={"em_torque_front": 0.5})
    assert fresh.n_blocks > 30 and stale.n_blocks == 0


def test_implausible_torque_never_poisons_the_stored_mass(tmp_path):
    from canest.estimators.persistence import ParameterStore, all_finite
    d = simulate(T=60, seed=9, lateral=False)
    spikes = {"em_torque_rear": lambda t, v, ok: (5e4, ok) if 40.0 <= t < 40.3 else
              ((math.inf, ok) if 41.0 <= t < 41.2 else (v, ok))}
    clean = _run_inertial(d)
    hit = _run_inertial(d, faults=spikes)
    m_clean, m_hit = clean.parameters()[0], hit.parameters()[0]
    assert abs(m_hit - m_clean) < 0.005 * m_clean
    st = hit.state_dict()
    assert all_finite(st)
    store = ParameterStore(tmp_path / "p.json")
    store.save("synthetic", {"inertial": st})
    assert store.load("synthetic")["inertial"]["rls"]["theta"][0] == pytest.approx(m_hit)


def test_an_accelerometer_with_the_wrong_sign_is_detected_and_not_used():
    from canest.estimators.inertial import InertialEstimator
    from canest.estimators.velocity import VelocityEstimator
    d = simulate(T=90, seed=12, lateral=False)
    vc = vehicle_config()
    ests = [VelocityEstimator(vc), InertialEstimator(vc)]
    flip = {"accel_x": lambda t, v, ok: (-v, ok)}
    rec = Recorder(ests, len(d["t"])).run(d, faults=flip)
    t = d["t"]
    plaus = rec.value["accel_x_plausible"]
    assert plaus[t < 5].all() and not plaus[t > 40].any()
    late = t > 40
    err = rec.value["vx_mps"][late] - d["truth"]["vx"][late]
    assert np.sqrt(np.mean(err ** 2)) < 0.15
    assert ests[1].n_blocks < 150      # learnt little before the check, nothing after


def test_a_good_accelerometer_stays_plausible():
    _, rec, _ = run()
    assert rec.value["accel_x_plausible"][np.isfinite(rec.value["accel_x_plausible"])].min() == 1.0


# ---- sensor faults no physics explains (values at a DBC's full scale) --------------------------
STUCK_ACCEL = (30.0, 31.0)     # a_x at +20.47 m/s² (over 2 g)
WHEEL_JUMP = (45.0, 46.0)      # FL wheel speed at 256 km/h, from one sample to the next
RAIL_TORQUE = (65.0, 66.5)     # rear motor torque at 1638 N·m
_CACHE_RAIL = {}


def run_full_scale_faults():
    if not _CACHE_RAIL:
        car = loaded_car({"driver": 80.0, "passenger": 70.0})
        d = simulate(T=75.0, seed=21, schedule=SCHEDULE, car=car)

        def accel(t, v, ok):
            return (20.47, ok) if _inside(t, STUCK_ACCEL) else (v, ok)

        def wheel(t, v, ok):
            return (256.0 / 3.6 / car.R, ok) if _inside(t, WHEEL_JUMP) else (v, ok)

        def torque(t, v, ok):
            return (1638.0, ok) if _inside(t, RAIL_TORQUE) else (v, ok)

        chain = default_estimators(vehicle_config())
        rec = Recorder(chain, len(d["t"])).run(d, faults={"accel_x": accel, "wheel_speed_fl": wheel,
                                                          "em_torque_rear": torque})
        _CACHE_RAIL["r"] = (d, rec)
    return _CACHE_RAIL["r"]


def test_accelerometer_stuck_at_full_scale_is_not_integrated():
    d, rec = run_full_scale_faults()
    sel = window(d, STUCK_ACCEL)
    assert d["truth"]["vx"][sel].min() > 3.0
    after = window(d, (STUCK_ACCEL[0], STUCK_ACCEL[1] + 3.0))
    err = rec.value["vx_mps"][after] - d["truth"]["vx"][after]
    assert rec.valid["vx_mps"][after].all() and np.abs(err).max() < 0.3
    assert (rec.value["accel_x_plausible"][sel] == 0.0).all()   # downstream: do not use a_x
    late = window(d, (STUCK_ACCEL[1] + 0.5, STUCK_ACCEL[1] + 3.0))
    assert (rec.value["accel_x_plausible"][late] == 1.0).all()


def test_a_wheel_speed_jump_is_no_slip_and_no_reference():
    d, rec = run_full_scale_faults()
    sel = window(d, WHEEL_JUMP)
    assert d["truth"]["vx"][sel].min() > 3.0
    assert not rec.valid["slip_fl"][sel].any()
    err = rec.value["vx_mps"][sel] - d["truth"]["vx"][sel]
    assert np.abs(err).max() < 0.2
    # ω̇ of that wheel: the vehicle's acceleration stands in (wide std), so F_x stays right
    assert rec.std["wheel_accel_fl_radps2"][sel].min() >= 5.0
    e = (rec.value["fx_fl_n"] - d["truth"]["Fx"][:, 0])[sel & rec.valid["fx_fl_n"]]
    assert np.abs(e).max() < 300.0
    back = window(d, (WHEEL_JUMP[1] + 0.3, WHEEL_JUMP[1] + 3.0))
    assert rec.valid["slip_fl"][back].all()


def test_a_motor_torque_at_full_scale_is_no_tyre_force():
    d, rec = run_full_scale_faults()
    sel = window(d, RAIL_TORQUE, pad=0.05)
    assert not rec.valid["fx_rl_n"][sel].any() and not rec.valid["fx_rr_n"][sel].any()
    assert rec.valid["fx_fl_n"][sel].all()
    m = rec.value["mass_kg"]
    k0, k1 = np.flatnonzero(window(d, RAIL_TORQUE))[[0, -1]]
    assert abs(m[k1 + 300] - m[k0 - 1]) < 0.01 * m[k0 - 1]    # the mass is not poisoned
