"""Friction windows that must not be confidently wrong (thesis sec. 3.6.2, eq. 3.35–3.36):
Magic-Formula tyres of shapes the fit does not assume, and a road whose grade changes through
the window. Data made here with known μ, C, shape and grade."""
from __future__ import annotations

import math

import numpy as np
import pytest

from canest.estimators.base import Estimate, TickInputs
from canest.estimators.friction import FrictionEstimator
from canest.estimators.friction_fit import fit_window, shape_grid, shape_spread
from canest.estimators.friction_windows import PitchIntegrator

from test_est_friction import VC, magic_formula

FZ = 9800.0


def mf_rows(mu, C, c, E, util, n=450, noise=40.0, seed=0, past_peak=False):
    """Window rows (t, ω R, v, F_x, F_z) of a torque ramp (the force rising linearly, as the
    planner ramps the motor) on a Magic-Formula tyre up to the utilization ``util`` of its peak
    (``past_peak``: on past the peak's slip, the window cut at its peak force as the estimator
    cuts it)."""
    k = np.linspace(0.0, 0.5, 20000)
    f = magic_formula(k, mu, C, FZ, c, E)
    i_pk = int(np.argmax(f))
    kap = np.interp(np.linspace(0.0, min(util, 1.0) * f[i_pk], n), f[:i_pk + 1], k[:i_pk + 1])
    if past_peak:
        kap = np.concatenate([kap, k[i_pk] * np.linspace(1.0, 1.3, 40)[1:]])
    fx = magic_formula(kap, mu, C, FZ, c, E) + np.random.default_rng(seed).normal(0, noise, kap.size)
    if past_peak:
        keep = int(np.argmax(fx)) + 1
        kap, fx = kap[:keep], fx[:keep]
    m = kap.size
    return np.column_stack([np.arange(m) * 0.01, 13.9 * (1 + kap), np.full(m, 13.9), fx,
                            np.full(m, FZ)])


SHAPES = [(1.3, -0.2), (1.3, 0.5), (1.5, 0.0), (1.7, 0.5), (1.7, -0.2), (1.45, 0.3)]


@pytest.mark.parametrize("c,E", SHAPES)
def test_a_soft_tyre_whose_peak_is_not_reached_is_invalid_or_covered(c, E):
    """Half the peak on a soft tyre (C = 12 F_z): the curvature seen cannot tell μ from the
    shape, so the window is invalid or its ±2σ covers the truth — never confidently wrong."""
    for seed in range(3):
        rec = FrictionEstimator(vehicle=VC).refit(mf_rows(1.0, 12 * FZ, c, E, 0.5, seed=seed),
                                                  "excitation", 0.01)
        assert math.isfinite(rec["mu_std"]) and rec["mu_std"] > 0
        if rec["valid"]:
            assert abs(rec["mu"] - 1.0) <= 2 * rec["mu_std"], rec


@pytest.mark.parametrize("c,E", SHAPES)
@pytest.mark.parametrize("mu,C", [(1.0, 150000.0), (0.6, 120000.0), (0.3, 80000.0)])
def test_a_tyre_driven_to_its_peak_is_within_0_05(mu, C, c, E):
    """Past the peak (the window cut at its peak force), whatever the shape: valid, within
    0.05, the truth inside ±2σ."""
    rec = FrictionEstimator(vehicle=VC).refit(mf_rows(mu, C, c, E, 1.0, past_peak=True),
                                              "excitation", 0.01)
    assert rec["valid"] and abs(rec["mu"] - mu) <= 0.05, rec
    assert abs(rec["mu"] - mu) <= 2 * rec["mu_std"]


def test_shape_spread_is_wide_below_the_peak_and_narrow_past_it():
    """The likelihood-weighted spread over shapes (eq. 3.35): at half the peak every shape fits
    the data alike and μ spreads by more than 0.05; a window through the peak rules the wrong
    shapes out."""
    spread = {}
    for util in (0.5, 1.0):
        rows = mf_rows(1.0, 150000.0, 1.45, 0.3, util, noise=30.0, past_peak=util >= 1.0)
        t, wr, v, f, fz = rows.T
        kw = dict(t_rel=t, dv_prior_std=0.01)
        best = fit_window(wr, v, f, fz, model="mf", shape=(1.5, 0.0), **kw)
        others = [fit_window(wr, v, f, fz, model="mf", shape=sh, **kw)
                  for sh in shape_grid((1.5, 0.0), 0.2, 0.5)]
        spread[util] = shape_spread(best, others)
    assert spread[0.5][0] > 0.05 and min(spread[0.5][2]) > 0.3
    assert spread[1.0][0] < 0.01 and sorted(spread[1.0][2])[-2] < 0.01


def test_pitch_integrator_learns_the_offset_at_standstill_and_integrates_nose_up():
    """ISO 8855 pitch rate (positive nose-down) with an offset: the standstill mean is the
    offset; climbing onto a steeper grade (nose up) integrates to a positive θ."""
    pi = PitchIntegrator(0.0002)
    moving0 = {"standstill": Estimate("standstill", 0.0, 0.0, True, 0.0)}
    ti = TickInputs(0.0, {"pitch_rate": 0.001}, {"pitch_rate": True}, {"pitch_rate": 0.0})
    assert math.isnan(pi.step(0.0, ti, moving0)) and math.isnan(pi.offset_std())  # not yet known
    still = {"standstill": Estimate("standstill", 1.0, 0.0, True, 0.0)}
    moving = {"standstill": Estimate("standstill", 0.0, 0.0, True, 0.0)}
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(1000):
        q = 0.003 + rng.normal(0, 0.002)
        pi.step(t, TickInputs(t, {"pitch_rate": q}, {"pitch_rate": True}, {"pitch_rate": 0.0}), still)
        t += 0.01
    assert pi.offset() == pytest.approx(0.003, abs=2e-4) and pi.offset_std() < 5e-4
    th0 = pi.step(t, TickInputs(t, {"pitch_rate": 0.003}, {"pitch_rate": True}, {"pitch_rate": 0.0}),
                  moving)
    for _ in range(500):           # 5 s nose-up at 0.004 rad/s: +0.02 rad
        t += 0.01
        th = pi.step(t, TickInputs(t, {"pitch_rate": 0.003 - 0.004}, {"pitch_rate": True},
                                   {"pitch_rate": 0.0}), moving)
    assert th - th0 == pytest.approx(0.02, abs=1e-3)
    nan = pi.step(t + 0.01, TickInputs(t, {"pitch_rate": 0.0}, {"pitch_rate": False},
                                       {"pitch_rate": 0.0}), moving)
    assert math.isnan(nan)


def _grade_ticks(est, pitch: bool, mu=1.0, C=150000.0, v=17.9, n_ramp=800, dtheta_dt=-0.0022):
    """A 10 s standstill (the gyro offset), then a cruise and a slow front-drive / rear-brake ramp
    to half the peak while the road's grade falls at ``dtheta_dt`` (rad/s): the accelerometer
    reads g sin θ, the pitch gyro (offset 0.001 rad/s, ISO 8855) −dθ/dt."""
    g, q_off = 9.81, 0.001
    k = np.linspace(0.0, 0.3, 8000)
    f = magic_formula(k, mu, C, FZ)
    kap = np.linspace(0.0, k[np.argmax(f >= 0.5 * f.max())], n_ramp)
    seq = [(0.0, 0.0, True)] * 1000 + [(v, 0.0, False)] * 300 + [
        (v * (1 + kk), magic_formula(kk, mu, C, FZ), False) for kk in kap] + [(v, 0.0, False)] * 100
    theta = 0.02
    rng = np.random.default_rng(3)
    for i, (w_r, fx, still) in enumerate(seq):
        t = 1000.0 + 0.01 * i
        moving_ramp = 1300 <= i < 1300 + n_ramp
        rate = dtheta_dt if moving_ramp else 0.0
        theta += rate * 0.01
        ax = g * math.sin(theta) + rng.normal(0, 0.02)
        vals = {"wheel_speed_fl": w_r / VC.R, "wheel_speed_fr": w_r / VC.R,
                "wheel_speed_rl": v / VC.R * (0.99 if not still else 0.0),
                "wheel_speed_rr": v / VC.R * (0.99 if not still else 0.0), "accel_x": ax}
        if pitch:
            vals["pitch_rate"] = q_off - rate + rng.normal(0, 0.002)
        valid = {r: True for r in vals}
        u = TickInputs(t, vals, valid, {r: 0.0 for r in vals})
        beta = g * math.sin(0.02)      # the velocity filter's offset+grade, held from the start
        up = {"vx_mps": Estimate("vx_mps", 0.0 if still else v, 0.02, True, t),
              "accel_bias_x_mps2": Estimate("accel_bias_x_mps2", beta, 0.01, True, t),
              "standstill": Estimate("standstill", 1.0 if still else 0.0, 0.0, True, t)}
        for j, w in enumerate(("fl", "fr", "rl", "rr")):
            fw = (fx if j < 2 else -fx) / 2
            up[f"fx_{w}_n"] = Estimate(f"fx_{w}_n", fw, 50.0, True, t)
            up[f"fz_{w}_n"] = Estimate(f"fz_{w}_n", FZ / 2, 100.0, True, t)
        est.step(t, u, up)


def test_a_grade_change_through_the_window_is_taken_out_by_the_pitch_rate():
    """The road's grade falls by 0.018 rad through an 8 s ramp: the accelerometer-carried
    velocity drifts by ≈ 0.7 m/s, which stretches the slip quadratically in time and reads as
    curvature (the grade held: μ 0.50 ± 0.08, valid, against 1.0). With the pitch rate (its
    offset from the standstill) the drift is taken out, the velocity holds and what the offset's
    error leaves is in the std: invalid or covering the truth."""
    without, with_q = FrictionEstimator(vehicle=VC), FrictionEstimator(vehicle=VC)
    _grade_ticks(without, pitch=False)
    _grade_ticks(with_q, pitch=True)
    (a,), (b,) = without.summary()["friction"], with_q.summary()["friction"]
    assert abs(without.window_data[-1][0][-1, 2] - 17.9) > 0.5
    rows = with_q.window_data[-1][0]
    assert abs(rows[-1, 2] - 17.9) < 0.1             # the velocity holds (held grade: 0.7)
    assert rows[0, 5] < 5e-4                         # the gyro offset from the standstill
    assert not b["valid"] or abs(b["mu"] - 1.0) <= 2 * b["mu_std"], b
    assert b["pitch_offset_std_rad_s"] < a["pitch_offset_std_rad_s"]


@pytest.mark.parametrize("rate", [0.0, -0.0004])
def test_without_a_pitch_rate_the_roads_grade_rate_is_in_the_std(rate):
    """No pitch rate: a grade changing at the road prior's rate (0.0005 rad/s) or not at all —
    half the peak is then not enough to publish μ (or its std covers the truth)."""
    est = FrictionEstimator(vehicle=VC)
    _grade_ticks(est, pitch=False, dtheta_dt=rate)
    (r,) = est.summary()["friction"]
    assert r["pitch_offset_std_rad_s"] == est.opt["grade_rate_std_rad_s"]
    assert not r["valid"] or abs(r["mu"] - 1.0) <= 2 * r["mu_std"], r
