"""The simulator against physics: each expectation is computed here from the truth parameters,
independently of the simulator's own equations."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from canest.config import load_config
from canest.sim.params import G, LoadCase, inertia_of, params_from_config
from canest.sim.road import Road, Segment
from canest.sim.tyre import cornering_stiffness
from canest.sim.vehicle import TRUTH, Command, InitialState, simulate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def params():
    return params_from_config(load_config(ROOT / "config" / "demo-ev.toml"))


def col(out, name):
    return out.truth[:, TRUTH[name]]


def speed_holder(v_ref, delta=0.0, front_share=0.0, kp=4000.0):
    """Rear-drive speed controller with a fixed road-wheel angle (a test driver)."""
    state = {"i": 0.0}

    def drive(o):
        e = v_ref - o.v_x
        state["i"] += e * 0.01
        f = kp * e + 800.0 * state["i"] + 300.0
        c = Command(delta=delta)
        c.motor_torque_front = front_share * f * 0.33 / 9.0
        c.motor_torque_rear = (1 - front_share) * f * 0.33 / 9.0
        return c
    return drive


def test_force_balance_holds_at_every_step(params):
    """m a_x = ΣF_x − F_drag − F_roll − m g sin θ, m a_y = ΣF_y, I_z ṙ = ΣM_z (eqs. 3.23–3.25)."""
    def drive(o):
        c = Command()
        if o.t < 4:
            c.motor_torque_front, c.motor_torque_rear = 150.0, 250.0
        elif o.t < 8:
            c.motor_torque_rear, c.delta = 60.0, 0.04 * math.sin(o.t)
        else:
            c.brake_pressure = [25e5] * 4
            c.delta = -0.02
        return c

    road = Road(grade_points=((0.0, 0.0), (40.0, 0.06), (120.0, -0.04)))
    out = simulate(params, road, drive, 11.0, LoadCase({"driver": 80.0, "rear_right": 70.0}),
                   init=InitialState(v_x=5.0))
    v = col(out, "v_x")
    ok = v > 3.0                       # rolling resistance at its full value (no creep blending)
    m, lf, ycg, iz = (col(out, q) for q in ("mass", "l_f", "cog_y", "yaw_inertia"))
    d = col(out, "delta")
    L, tw = params.wheelbase_m, params.track_width_m
    fxb, fyb, mz = 0.0, 0.0, 0.0
    for w in ("fl", "fr", "rl", "rr"):
        fx, fy, fz = col(out, "fx_" + w), col(out, "fy_" + w), col(out, "fz_" + w)
        fx_net = fx - params.rolling_resistance * fz      # rolling resistance along the wheel
        ang = d if w[0] == "f" else 0.0
        bx = fx_net * np.cos(ang) - fy * np.sin(ang)
        by = fx_net * np.sin(ang) + fy * np.cos(ang)
        xi = lf if w[0] == "f" else -(L - lf)
        yi = (0.5 * tw if w[1] == "l" else -0.5 * tw) - ycg
        fxb, fyb, mz = fxb + bx, fyb + by, mz + xi * by - yi * bx
    drag = 0.5 * params.air_density * params.drag_area_m2 * v * np.abs(v)
    grade = m * G * np.sin(col(out, "grade"))
    assert np.abs(col(out, "grade")).max() > 0.03
    lhs = m * col(out, "a_x")
    np.testing.assert_allclose(lhs[ok], (fxb - drag - grade)[ok], atol=1e-6 * 2000 * G)
    np.testing.assert_allclose((m * col(out, "a_y"))[ok], fyb[ok], atol=1e-6 * 2000 * G)
    np.testing.assert_allclose((iz * col(out, "yaw_acc"))[ok], mz[ok], atol=1e-3)
    # the truth's own resistance columns agree with the parameters
    np.testing.assert_allclose(col(out, "f_drag"), drag, rtol=1e-9)
    # the total vertical load carries the weight (no aero lift)
    fz_sum = sum(col(out, "fz_" + w) for w in ("fl", "fr", "rl", "rr"))
    np.testing.assert_allclose(fz_sum, m * G * np.cos(col(out, "grade")), rtol=1e-9)


def test_coast_down_follows_drag_and_rolling_resistance(params):
    """(m + 4 J_w/r²) v̇ = −½ρC_dA v² − f_r m g: the wheels' inertia coasts along."""
    load = LoadCase({"driver": 80.0})
    m = inertia_of(params, load).mass_kg
    out = simulate(params, Road(), lambda o: Command(gear=2), 60.0, load,
                   init=InitialState(v_x=100 / 3.6))
    m_eff = m + 4 * params.wheel_inertia_kgm2 / params.wheel_radius_m ** 2
    k = 0.5 * params.air_density * params.drag_area_m2

    def rhs(t, v):
        return [(-k * v[0] ** 2 - params.rolling_resistance * m * G) / m_eff]

    t = col(out, "t")
    ref = solve_ivp(rhs, (0, t[-1]), [100 / 3.6], t_eval=t, rtol=1e-9, atol=1e-9).y[0]
    v = col(out, "v_x")
    assert v[-1] < 0.8 * v[0]
    np.testing.assert_allclose(v, ref, rtol=2e-3)


@pytest.mark.parametrize("mu", [1.0, 0.6, 0.3, 0.1])
def test_peak_acceleration_is_bounded_by_mu_g(params, mu):
    """Full torque on both axles, then full brakes: |a_x| ≤ μ g (up to the tyre's load
    sensitivity of its peak, p_Dx2, at the lightest wheel)."""
    def drive(o):
        if o.t < 3.0:
            return Command(motor_torque_front=400.0, motor_torque_rear=400.0)
        return Command(brake_pressure=[150e5] * 4)

    out = simulate(params, Road((Segment(0.0, mu=mu),)), drive, 5.0, LoadCase(),
                   init=InitialState(v_x=15.0))
    ax = col(out, "a_x")
    fz_min = min(col(out, "fz_" + w).min() for w in ("fl", "fr", "rl", "rr"))
    bound = mu * G * (1 + params.tyre.pdx2 * (fz_min - params.tyre.fz0) / params.tyre.fz0)
    assert ax.max() <= bound * 1.001
    assert -ax.min() <= bound * 1.001
    # and the limit is actually reached where the actuators are strong enough (spinning or
    # locked wheels slide below the peak: sin(C_x π/2) of it)
    tyre_ax = ax + (col(out, "f_drag") + col(out, "f_roll")) / col(out, "mass")
    assert -tyre_ax.min() >= 0.75 * mu * G
    if mu <= 0.6:
        assert tyre_ax.max() >= 0.75 * mu * G


def test_steady_state_cornering_matches_the_understeer_gradient(params):
    """Bicycle model at low a_y: δ = L/R + K_us a_y, K_us = m/L (l_r/C_αf − l_f/C_αr)."""
    load = LoadCase({})           # curb only: CoG on the centre line
    inr = inertia_of(params, load)
    fz = inr.static_wheel_loads(params)
    cf = 2 * cornering_stiffness(params.tyre, fz[0], params.ky_scale_front)
    cr = 2 * cornering_stiffness(params.tyre, fz[2], params.ky_scale_rear)
    L = params.wheelbase_m
    lf, lr = inr.cog_x_m, L - inr.cog_x_m
    k_us = inr.mass_kg / L * (lr / cf - lf / cr)
    delta = 0.025
    ay, excess = [], []
    for v in (8.0, 12.0, 15.0):
        out = simulate(params, Road(), speed_holder(v, delta), 12.0, load,
                       init=InitialState(v_x=v))
        sl = slice(-100, None)
        r = col(out, "yaw_rate")[sl].mean()
        vv = col(out, "v_x")[sl].mean()
        ay.append(col(out, "a_y")[sl].mean())
        excess.append(delta - L * r / vv)
    slope = np.polyfit(ay, excess, 1)[0]
    assert max(ay) < 4.0
    assert slope == pytest.approx(k_us, rel=0.15)


def test_standstill_on_a_grade_and_start_from_rest(params):
    """Brakes hold the car on an 8 % grade without creeping; it then drives off."""
    def drive(o):
        if o.t < 4.0:
            return Command(brake_pressure=[20e5] * 4)
        return Command(motor_torque_front=120.0, motor_torque_rear=160.0)

    road = Road(grade_points=((-100.0, 0.08), (100.0, 0.08)))
    out = simulate(params, road, drive, 7.0, LoadCase(), init=InitialState(v_x=0.0))
    t, v = col(out, "t"), col(out, "v_x")
    hold = (t > 1.0) & (t < 4.0)
    assert np.all(np.isfinite(out.truth))
    assert np.abs(v[hold]).max() < 0.005
    assert abs(col(out, "distance")[hold][-1]) < 0.02
    assert v[-1] > 2.0
    # wheels at rest while held
    assert np.abs(col(out, "omega_fl")[hold]).max() < 1e-9


def test_tyre_kernel_path_equals_the_reference_equations(params):
    from canest.sim.tyre import forces, scalar_forces

    P = params.tyre
    rng = np.random.default_rng(0)
    k, a = rng.uniform(-1, 1, 300), rng.uniform(-0.4, 0.4, 300)
    fz, mu = rng.uniform(500, 9000, 300), rng.uniform(0.1, 1.1, 300)
    fx, fy = forces(P, k, a, fz, mu, 0.8, 0.9)
    f = scalar_forces(P)
    got = np.array([f(*args, 0.8, 0.9) for args in zip(k, a, fz, mu)])
    np.testing.assert_allclose(got[:, 0], fx, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], fy, rtol=1e-12, atol=1e-9)
    # the pure-slip curve peaks at D = mu (1 + p_Dx2 dfz) F_z, its slope at 0 is K_x
    kk = np.linspace(0, 0.5, 20001)
    fxp, _ = forces(P, kk, 0.0, 4500.0, 0.7)
    assert fxp.max() == pytest.approx(0.7 * 4500.0, rel=1e-4)
    assert (fxp[1] - fxp[0]) / (kk[1] - kk[0]) == pytest.approx(P.pkx1 * 4500.0, rel=1e-3)


def test_abs_stop_from_100_kmh_stays_within_the_friction_limit():
    """The library's ABS stop on dry road: the deceleration from the tyres never exceeds the
    peak friction of the truth tyre (μ = 1, with its load sensitivity), down to standstill."""
    from canest.sim.run import run_scenario

    r = run_scenario("braking", seed=0)
    tr = r.out.truth
    c = lambda n: tr[:, TRUTH[n]]
    P = r.params.tyre
    tyre_decel = -(c("a_x") + (c("f_drag") + c("f_roll") + c("f_grade")) / c("mass"))
    peak = sum(c("mu_" + w) * c("fz_" + w) * (1 + P.pdx2 * (c("fz_" + w) - P.fz0) / P.fz0)
               for w in ("fl", "fr", "rl", "rr")) / c("mass")
    assert tyre_decel.max() > 0.8 * G           # it is a hard stop
    assert np.all(tyre_decel <= peak * 1.0005)


def test_brake_gains_fade_as_the_discs_heat():
    """Friction stops heat the discs (C dT/dt = T_b|ω| − h ΔT): the gain k_b drops by β ΔT, and the
    brake torque stays k_b · p once the lags have settled."""
    from canest.sim.run import run_scenario

    r = run_scenario("brake_fade", seed=0, duration_s=40.0)
    tr = r.out.truth
    c = lambda n: tr[:, TRUTH[n]]
    B = r.params.brakes
    g = c("brake_gain_fl")
    assert g[0] == pytest.approx(B.gain_nm_per_pa[0], rel=1e-5)       # starts at T_ref
    assert g.min() < 0.97 * g[0]                                      # ≥ 50 K hotter
    steady = (c("brake_pressure_fl") > 20e5) & (np.abs(np.gradient(c("brake_pressure_fl"))) < 1e3) \
        & (c("omega_fl") > 5.0)
    assert steady.sum() > 100
    np.testing.assert_allclose(c("brake_torque_fl")[steady], (g * c("brake_pressure_fl"))[steady],
                               rtol=0.01)


def test_vehicle_overrides_from_a_scenario(tmp_path):
    from canest.sim.run import run_scenario

    p = tmp_path / "o.toml"
    p.write_text('name = "o"\nduration_s = 2\ninit_speed_kmh = 50\n[vehicle]\nrolling_resistance = 0.02\n'
                 '[vehicle.sensors]\nimu_mount_pitch_rad = 0.0\n[[drive]]\nkind = "coast"\n')
    r = run_scenario(str(p))
    assert r.params.rolling_resistance == 0.02 and r.params.sensors.imu_mount_pitch_rad == 0.0
    fz = sum(r.out.truth[:, TRUTH["fz_" + w]] for w in ("fl", "fr", "rl", "rr"))
    np.testing.assert_allclose(r.out.truth[50:, TRUTH["f_roll"]], 0.02 * fz[50:], rtol=1e-6)
