"""v_x and slip against synthetic truth: mixed driving, excitation (all four wheels slip),
GPS at 1 Hz with dropouts/outage, and the accelerometer offset learnt at standstill."""
from functools import lru_cache

import math
import numpy as np
import pytest

from canest.estimators.velocity import VelocityEstimator
from est_physics import Recorder, Sensors, simulate, vehicle_config

# accelerate, cruise, excite (front drive vs rear brake at constant speed), brake, stop, again
SCHEDULE = [(4, 0, 0, 0), (10, 2.0, 0, 0), (12, 0, 0.02, 0.02), (None, -1.2, 0, 0), (4, 0, 0, 0),
            (8, 2.5, 0, 0), (30, 0, 0, 0), (10, -1, 0, 0), (5, 1, 0, 0), (20, 0, 0, 0.03),
            (None, -2, 0, 0), (5, 0, 0, 0)]
EXCITATION = [(62.0, 69.0, 0.9), (102.0, 108.0, 0.8)]


@lru_cache(maxsize=None)
def run(outage: bool):
    sen = Sensors(gps_outages=[(58.0, 75.0)] if outage else [])
    d = simulate(T=118, seed=2, schedule=SCHEDULE, excitation=EXCITATION, sensors=sen)
    est = VelocityEstimator(vehicle_config())
    rec = Recorder([est], len(d["t"])).run(d)
    return d, rec, est


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.parametrize("outage", [False, True])
def test_vx_accuracy_inside_and_outside_excitation(outage):
    d, rec, _ = run(outage)
    tr = d["truth"]
    assert np.abs(tr["slip"][tr["exc"]]).max() > 0.05      # the excitation really slips all four
    err = rec.value["vx_mps"] - tr["vx"]
    exc = tr["exc"]
    assert rms(err[~exc]) <= 0.1
    assert rms(err[exc]) <= 0.3
    assert rec.valid["vx_mps"][200:].all()


def test_vx_std_is_honest():
    d, rec, _ = run(True)
    err = rec.value["vx_mps"] - d["truth"]["vx"]
    z = np.abs(err) / rec.std["vx_mps"]
    ks = np.arange(100, len(z), 100)        # 1 Hz checkpoints
    assert np.mean(z[ks] <= 2.0) >= 0.9


def test_slip_ratios_outside_and_during_excitation():
    d, rec, _ = run(False)
    tr = d["truth"]
    for i, w in enumerate(("fl", "fr", "rl", "rr")):
        ok = rec.valid[f"slip_{w}"] & (tr["vx"] > 3.0)
        e = rec.value[f"slip_{w}"][ok] - tr["slip"][ok, i]
        assert rms(e) < 0.01, w
    # during the excitation the front wheels spin and the rear ones are braked
    k = np.flatnonzero(tr["exc"])[-50]
    assert rec.value["slip_fl"][k] > 0.03 and rec.value["slip_rl"][k] < -0.03


def test_accelerometer_offset_learnt_at_standstill():
    d, rec, est = run(False)
    truth = d["truth"]["accel_bias"]           # offset + g sin(mount pitch)
    b, sb = rec.value["accel_offset_x_mps2"][-1], rec.std["accel_offset_x_mps2"][-1]
    assert abs(b - truth) < 0.02     # two level stops, pulled a little towards the prior 0
    assert abs(b - truth) < 2 * sb
    # grade from the accelerometer against the wheel-speed derivative
    tr = d["truth"]
    sel = rec.valid["road_grade_rad"] & (tr["vx"] > 5) & ~tr["exc"]
    assert rms(rec.value["road_grade_rad"][sel] - tr["theta"][sel]) < 0.004


def test_covariance_resets_keep_it_positive_semidefinite():
    """Resetting a variance (start-up, standstill floor) must not leave the covariance
    indefinite: with only the diagonal written, the next Kalman update can give a negative
    variance (seen as ``math.sqrt`` of a negative number in the innovation gate)."""
    from hypothesis import given, settings, strategies as st

    from canest.kernels.kalman import keep_psd as _keep_psd, set_variance as _set_variance

    def set_variance(P, i, var):
        _set_variance(P, i, float(var))

    def keep_psd(P):
        _keep_psd(P, 1e-12)

    pos = st.floats(1e-6, 1e4)

    @settings(max_examples=300, deadline=None)
    @given(pos, pos, st.floats(-0.999, 0.999), st.floats(1e-9, 1e4), st.integers(0, 1))
    def check(v0, v1, rho, new, i):
        P = np.array([[v0, rho * np.sqrt(v0 * v1)], [rho * np.sqrt(v0 * v1), v1]])
        set_variance(P, i, new)
        assert P[i, i] == pytest.approx(max(new, 1e-12))
        assert np.all(np.linalg.eigvalsh(P) >= -1e-9 * max(1.0, np.abs(P).max()))
        # an indefinite matrix (what the diagonal-only write produced) is repaired
        Q = np.array([[new, rho * np.sqrt(v0 * v1)], [rho * np.sqrt(v0 * v1), -v1]])
        keep_psd(Q)
        assert np.all(np.linalg.eigvalsh(Q) >= 0.0)
        assert Q[0, 1] == Q[1, 0]
        # a valid covariance is left as it is
        R = P.copy()
        keep_psd(R)
        np.testing.assert_allclose(R, P, rtol=1e-2, atol=1e-9)
        # the filter's 3×3 covariance (v_x, β, ε): an indefinite one is repaired too
        T = np.array([[v0, rho * np.sqrt(v0 * v1), 0.9 * np.sqrt(v0 * new)],
                      [rho * np.sqrt(v0 * v1), v1, -0.9 * np.sqrt(v1 * new)],
                      [0.9 * np.sqrt(v0 * new), -0.9 * np.sqrt(v1 * new), new]])
        keep_psd(T)
        assert np.all(np.linalg.eigvalsh(T) >= 0.0)
        assert np.array_equal(T, T.T)

    check()


def test_held_wheel_speed_samples_are_aged_to_the_tick(demo_config_path):
    """A wheel-speed frame every 20 ms, ticks at 100 Hz, the car accelerating at 2 m/s² from
    1 m/s: the sample a tick holds is up to 20 ms old, i.e. up to 0.04 m/s behind. The wheel
    measurement is taken at the sample's time (z + v̇ τ), so v_x at the tick has no lag: the
    mean error stays below 0.004 m/s and the truth is within ±2σ at ≥ 90 % of the ticks. (The
    synthetic sensor is continuous: ``wheel_tooth_angle_rad = 0`` says it has no edge lag.)"""
    import math

    from canest.config import load_config
    from canest.estimators.base import TickInputs

    loaded = load_config(demo_config_path)
    est = VelocityEstimator(loaded, wheel_tooth_angle_rad=0.0)
    R = est.vc.R
    a, v0, dt = 2.0, 1.0, 0.01
    errs, stds = [], []
    t_frame = 0.0
    for k in range(200):
        t = k * dt
        if k % 2 == 0:
            t_frame = t                  # a frame every 20 ms, read right away
        held_t = t_frame                 # the sample held at this tick
        v_sample = v0 + a * held_t
        vals = {f"wheel_speed_{w}": v_sample / R for w in ("fl", "fr", "rl", "rr")}
        vals["accel_x"] = a
        ages = {r: (t - held_t) for r in vals}
        ages["accel_x"] = 0.0
        u = TickInputs(t, vals, {r: True for r in vals}, ages)
        out = {e.name: e for e in est.step(t, u, {})}
        vx = out["vx_mps"]
        if t > 0.5 and vx.valid:
            errs.append(vx.value - (v0 + a * t))
            stds.append(vx.std)
    errs, stds = np.array(errs), np.array(stds)
    assert len(errs) > 100
    assert abs(errs.mean()) < 0.004, errs.mean()
    assert np.mean(np.abs(errs) <= 2 * stds) >= 0.9, (errs[:10], stds[:10])
    assert all(math.isfinite(s) for s in stds)


def _scale_drive(loaded, with_gps: bool, radius_error: float = -0.012, seconds: float = 240.0):
    """Speed changes between 10 and 30 m/s; the tyres' rolling radius is ``radius_error`` off the
    nominal one (worn tyres), GPS speed at 1 Hz (noise 0.05 m/s) if ``with_gps``."""
    from canest.estimators.base import TickInputs

    est = VelocityEstimator(loaded)
    R = est.vc.R
    rng = np.random.default_rng(3)
    dt, v, out, hist = 0.01, 10.0, [], []
    gps_t, gps_v = -1.0, math.nan
    for k in range(int(seconds / dt)):
        t = k * dt
        a = 1.0 if (t % 60.0) < 20.0 else (-1.0 if (t % 60.0) < 40.0 else 0.0)
        v += a * dt
        hist.append(v)
        omega = v / (R * (1.0 + radius_error))
        vals = {f"wheel_speed_{w}": omega + rng.normal(0, 0.01) for w in ("fl", "fr", "rl", "rr")}
        vals["accel_x"] = a + rng.normal(0, 0.03)
        ages = {r: 0.0 for r in vals}
        if with_gps:
            if t - gps_t >= 1.0:     # a fix of 0.15 s ago (the receiver's latency) arrives
                gps_t, gps_v = t, hist[max(k - 15, 0)] + rng.normal(0, 0.05)
            vals["gps_speed"] = gps_v
            ages["gps_speed"] = t - gps_t
        u = TickInputs(t, vals, {r: True for r in vals}, ages)
        out.append((t, v, {e.name: e for e in est.step(t, u, {})}))
    return out


def test_gps_speed_teaches_the_rolling_radius_scale(demo_config_path):
    """Tyres 1.2 % smaller than nominal make the wheels read 1.2 % fast. With GPS speed the
    filter learns the scale (``wheel_radius_scale`` ≈ 0.988 within 2σ) and v_x loses the bias;
    without GPS the scale keeps its prior and v_x's std covers the 1.2 % (thesis eq. of the wheel
    measurement, with the radius error as a consider state)."""
    from canest.config import load_config

    loaded = load_config(demo_config_path)
    run = _scale_drive(loaded, with_gps=True)
    t, v, last = run[-1]
    sc = last["wheel_radius_scale"]
    assert sc.valid and abs(sc.value - 0.988) <= 2 * sc.std and sc.std < 0.004
    late = [(vv, o["vx_mps"]) for tt, vv, o in run if tt > 120.0]
    errs = np.array([e.value - vv for vv, e in late])
    assert abs(errs.mean()) < 0.05 and np.mean(np.abs(errs) <= 2 * np.array([e.std for _, e in late])) >= 0.9
    blind = _scale_drive(loaded, with_gps=False)
    sc0 = blind[-1][2]["wheel_radius_scale"]
    assert sc0.value == pytest.approx(1.0, abs=1e-9) and sc0.std == pytest.approx(0.01, rel=0.05)
    late = [(vv, o["vx_mps"]) for tt, vv, o in blind if tt > 120.0]
    errs = np.array([e.value - vv for vv, e in late])
    assert errs.mean() > 0.1                      # the wheels' 1.2 % is there ...
    assert np.mean(np.abs(errs) <= 2 * np.array([e.std for _, e in late])) >= 0.95   # ... and in the std


def _edge_timed_stop(loaded, teeth: int = 48, decel: float = 2.0, v0: float = 6.0):
    """A car braking at ``decel`` from ``v0`` to a stop, its wheel speeds from the simulator's
    edge-timing ABS sensor (a ring of ``teeth``, 20 ms messages, 0.2 s timeout: the low-speed
    cut-off), ticks at 100 Hz; returns (truth, value, std, valid) per tick."""
    from canest.estimators.base import TickInputs
    from canest.sim.wheel_sensor import edge_timed_speed

    est = VelocityEstimator(loaded)
    R, dt_k = est.vc.R, 0.001
    t_stop = v0 / decel
    tk = np.arange(0.0, t_stop + 3.0, dt_k)
    v_true = np.maximum(v0 - decel * np.maximum(tk - 1.0, 0.0), 0.0)   # 1 s steady, then braking
    frames = np.arange(0, len(tk), 20)                                   # a frame every 20 ms
    omega = edge_timed_speed(v_true / R, dt_k, frames, teeth, 0.02, 0.2)
    out = []
    for k in range(0, len(tk) - 10, 10):                                 # 100 Hz ticks
        t = tk[k]
        j = int(np.searchsorted(frames, k, side="right")) - 1
        vals = {f"wheel_speed_{w}": float(omega[j]) for w in ("fl", "fr", "rl", "rr")}
        a = -decel if 1.0 <= t < 1.0 + t_stop else 0.0
        vals["accel_x"] = a
        ages = {r: t - tk[frames[j]] for r in vals}
        ages["accel_x"] = 0.0
        ests = {e.name: e for e in est.step(t, TickInputs(t, vals, {r: True for r in vals}, ages), {})}
        vx = ests["vx_mps"]
        out.append((v_true[k], vx.value, vx.std, vx.valid))
    return np.array(out, dtype=float)


@pytest.mark.parametrize("teeth", [43, 48, 96])
def test_vx_std_holds_through_a_stop_on_edge_timed_wheel_sensors(demo_config_path, teeth):
    """Braking to a stop on an ABS sensor that times its tooth edges: at low speed its samples
    are up to one edge interval stale and the same for every wheel, then below its cut-off it
    reads 0 while the car still rolls. That timing error is not averaged away over the wheels
    and ticks: rolling below 2 m/s the truth is within ±4σ of the valid v_x at ≥ 99 % of the
    ticks and within ±2σ at ≥ 90 %, and v_x stays valid on most of them."""
    from canest.config import load_config

    res = _edge_timed_stop(load_config(demo_config_path), teeth=teeth)
    truth, v, s, ok = res.T
    rolling = (truth < 2.0) & (truth > 0.0)
    low = rolling & ok.astype(bool)
    assert low.sum() >= 0.8 * np.count_nonzero(rolling)
    z = np.abs(v[low] - truth[low]) / s[low]
    assert np.mean(z <= 4.0) >= 0.99, (np.max(z), np.mean(z <= 4.0))
    assert np.mean(z <= 2.0) >= 0.90, np.mean(z <= 2.0)


def test_a_turn_does_not_pass_for_offset_or_grade(demo_config_path):
    """A steady turn on a level road with an accelerometer that has no offset: in the turn it also
    reads the centripetal terms (−v_y ψ̇ of the body's sideslip, −x ψ̇² of its place ahead of
    the CoG), here −1.5 m × ψ̇² = −0.135 m/s² at ψ̇ = 0.3 rad/s. β (offset and grade) is 0 all
    along; through the turn and after it, the published β must hold 0 within its ±2σ on ≥ 90 %
    and within ±4σ on every valid tick."""
    import math

    from canest.config import load_config
    from canest.estimators.base import TickInputs

    loaded = load_config(demo_config_path)
    est = VelocityEstimator(loaded)
    R, half = est.vc.R, est.vc.S / 2.0
    rng = np.random.default_rng(11)
    v, dt, z = 10.0, 0.01, []
    for k in range(int(80.0 / dt)):
        t = k * dt
        r = 0.3 if 30.0 <= t < 60.0 else 0.0
        vals = {}
        for w in ("fl", "fr", "rl", "rr"):
            side = half if w.endswith("l") else -half     # left wheels inside a left turn
            vals[f"wheel_speed_{w}"] = (v - r * side) / R + rng.normal(0, 0.005)
        vals.update(accel_x=-1.5 * r * r + rng.normal(0, 0.03), yaw_rate=r,
                    steering_wheel_angle=0.0)
        u = TickInputs(t, vals, {n: True for n in vals}, {n: 0.0 for n in vals})
        b = {e.name: e for e in est.step(t, u, {})}["accel_bias_x_mps2"]
        if t >= 30.0 and b.valid:
            z.append(b.value / b.std)
    z = np.abs(np.array(z))
    assert len(z) > 4000 and all(math.isfinite(x) for x in z)
    assert np.mean(z <= 2.0) >= 0.9, np.mean(z <= 2.0)
    assert z.max() <= 4.0, z.max()


def test_beta_through_a_change_of_grade(demo_config_path):
    """At a steady 25 m/s over a crest: the grade falls from +0.04 to −0.03 rad at 0.01 rad/s, so
    the accelerometer's reading g sin θ falls by 0.1 m/s² each second while the wheels keep
    their speed. β follows it with a lag; through the change and after it the truth must stay
    within its ±4σ on every valid tick and within ±2σ on ≥ 90 %."""
    import math

    from canest.config import load_config
    from canest.estimators.base import TickInputs

    loaded = load_config(demo_config_path)
    est = VelocityEstimator(loaded, pitch_gradient_rad_per_g=0.0)
    R, g = est.vc.R, est.vc.g
    rng = np.random.default_rng(5)
    v, dt, z = 25.0, 0.01, []
    for k in range(int(40.0 / dt)):
        t = k * dt
        theta = 0.04 - 0.01 * min(max(t - 20.0, 0.0), 7.0)
        vals = {f"wheel_speed_{w}": v / R + rng.normal(0, 0.005) for w in ("fl", "fr", "rl", "rr")}
        vals.update(accel_x=g * math.sin(theta) + rng.normal(0, 0.03), yaw_rate=0.0,
                    steering_wheel_angle=0.0)
        u = TickInputs(t, vals, {n: True for n in vals}, {n: 0.0 for n in vals})
        b = {e.name: e for e in est.step(t, u, {})}["accel_bias_x_mps2"]
        if t >= 20.0 and b.valid:
            z.append((b.value - g * math.sin(theta)) / b.std)
    z = np.abs(np.array(z))
    assert len(z) > 1500
    assert np.mean(z <= 2.0) >= 0.9, np.mean(z <= 2.0)
    assert z.max() <= 4.0, z.max()
