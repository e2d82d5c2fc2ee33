"""The planar inertia kernel (canest.kernels.planar_inertia): compiled and as Python over a real
drive's ticks, bit for bit; its sample against the planar equations of Paper B computed by hand
(eq. 3.23–3.25 of a single-track car of known l_f and I_z), its gate, and its outputs (the
model's error in the std, the agreement with the seatbelt method)."""
from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from canest.config import load_config
from canest.estimators.chain import EstimatorChain, default_estimators
from canest.estimators.seatbelt import PLANAR_DEFAULTS, PlanarInertiaEstimator
from canest.kernels import planar_inertia as K
from canest.kernels.rls import N_UPDATES

from recorded_ticks import ROOT
from test_chain_blocks import _block


def _compiled(kernel):
    fn = kernel.compiled()
    assert fn is not None, f"numba cannot compile {kernel.__name__}"
    return fn


@contextlib.contextmanager
def path(kind: str):
    """The planar step runs as Python (``"python"``) or compiled, whatever CANEST_JIT says."""
    saved = K.step._fn
    K.step._fn = K.step.python() if kind == "python" else _compiled(K.step)
    try:
        yield
    finally:
        K.step._fn = saved


def test_compiled_step_is_the_python_step_over_a_real_drive():
    """60 s of the cornering drive (the RLS takes its blocks): every output of every tick and
    the filter's state after, the live ``step`` compiled and as Python, the same bits."""
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    block = _block(loaded, "cornering_occupancy", 60.0)
    chain = EstimatorChain(default_estimators(loaded))
    seen = []
    planar = chain.estimators[5]
    step = planar.step

    def spy(t, u, upstream):
        seen.append((t, u, dict(upstream)))
        return step(t, u, upstream)
    planar.step = spy
    for i, t in enumerate(block.t.tolist()):
        chain.step(t, block.inputs(i))
    out = {}
    for kind in ("python", "compiled"):
        est = PlanarInertiaEstimator(loaded)
        with path(kind):
            rows = [[(e.value, e.std, e.valid, e.t_updated) for e in est.step(t, u, up)]
                    for t, u, up in seen]
        out[kind] = (np.array(rows, dtype=float), [a.copy() for a in est.rls.arrays()],
                     est._sf.copy())
    (py, py_rls, py_sf), (c, c_rls, c_sf) = out["python"], out["compiled"]
    assert py.tobytes() == c.tobytes()
    for a, b in zip(py_rls, c_rls):
        assert a.tobytes() == b.tobytes()
    assert py_sf.tobytes() == c_sf.tobytes()
    assert py_rls[3][N_UPDATES] > 100               # the RLS took its blocks
    assert len(np.unique(py[:, 0, 0])) > 100


def _single_track(m, lf, Iz, L, a_y, r_dot, delta, Fxf, a_x, b, fr, cda, v, rho, g):
    """The forces of a single-track car in a steady manoeuvre: F_yr from the yaw balance, F_yf
    from the lateral one, F_x,r from the longitudinal one (eq. 3.23–3.25 solved for them)."""
    Fyr = (m * a_y * lf - Iz * r_dot) / L
    Fyf = (m * a_y - Fyr - Fxf * math.sin(delta)) / math.cos(delta)
    Fxr = m * (a_x - b) - Fxf * math.cos(delta) + Fyf * math.sin(delta) + fr * m * g \
        + 0.5 * rho * cda * v * v
    return Fyf, Fyr, Fxr


def _inputs(vc, delta, a_x, a_y, fx, v=15.0, m=1900.0, r_dot=0.05, extra=()):
    vals = [a_x, a_y, delta * vc.i_s]
    valid = [1, 1, 1]
    given = {"vx_mps": (v, 0.02), "yaw_accel_radps2": (r_dot, 0.01), "mass_kg": (m, 5.0),
             "drag_area_m2": (0.7, 0.01), "rolling_resistance_coeff": (0.011, 0.001),
             "accel_offset_x_mps2": (0.02, 0.01)}
    given.update(zip(("fx_fl_n", "fx_fr_n", "fx_rl_n", "fx_rr_n"), ((f, 5.0) for f in fx)))
    given.update(extra)
    up = []
    for name in K.UPSTREAM:
        v_, s_ = given.get(name, (math.nan, math.nan))
        up += [v_, s_, 1.0 if name in given else -1.0]
    return np.array(vals), np.array(valid, np.int8), np.array(up)


def test_the_sample_is_the_planar_equations_of_a_single_track_car(demo_config_path):
    """Forces made by a single-track car of known l_f, I_z (a turn with drive torque, an
    accelerometer offset): the sample is ``y = L F_yr``, ``h = [m a_y, −ψ̈]`` and ``hᵀ θ = y``
    for the car's θ = [l_f, I_z] (eq. 3.25), both as Python and compiled."""
    est = PlanarInertiaEstimator(load_config(demo_config_path))
    vc, prm = est.vc, est._prm
    m, lf, Iz, a_y, r_dot, delta, a_x, v = 1900.0, 1.35, 3100.0, 4.0, 0.05, 0.06, 0.3, 15.0
    Fxf = 900.0
    Fyf, Fyr, Fxr = _single_track(m, lf, Iz, vc.L, a_y, r_dot, delta, Fxf, a_x, 0.02, 0.011, 0.7,
                                  v, PLANAR_DEFAULTS["rho_air"], vc.g)
    vals, valid, up = _inputs(vc, delta, a_x, a_y, (Fxf / 2, Fxf / 2, Fxr / 2, Fxr / 2), v, m,
                              r_dot)
    for fn in (K.sample.python(), _compiled(K.sample)):
        smp = np.zeros(3)
        assert fn(prm, vals, valid, up, smp)
        assert smp[0] == pytest.approx(vc.L * Fyr, rel=1e-9)
        assert smp[1] == m * a_y and smp[2] == -r_dot
        assert smp[1] * lf + smp[2] * Iz == pytest.approx(smp[0], rel=1e-9)   # eq. 3.25
    # the lateral acceleration is taken with the body's roll out: a_m = (1 + K) a_y
    vals_r, valid_r, up_r = _inputs(vc, delta, a_x, a_y * 1.04, (Fxf / 2, Fxf / 2, Fxr / 2,
                                                                 Fxr / 2), v, m, r_dot,
                                    {"roll_gradient_rad_per_g": (0.04, 0.01)})
    smp = np.zeros(3)
    assert K.sample.python()(prm, vals_r, valid_r, up_r, smp)
    assert smp[1] == pytest.approx(m * a_y, rel=1e-12)


@pytest.mark.parametrize("change", ["straight", "gentle", "slow", "fx_invalid", "implausible",
                                    "no_speed", "steer_invalid", "fy_error"])
def test_the_gate_takes_no_sample_the_equations_cannot_use(demo_config_path, change):
    """No sample without steering (F_yf divides by sin δ), without lateral acceleration, below
    the speed, without every wheel's F_x, with an accelerometer that does not follow the wheels,
    without a speed estimate or a valid steering angle, or where F_yf's error (the F_x sum's,
    grown by 1/sin δ) is a large share of F_y."""
    est = PlanarInertiaEstimator(load_config(demo_config_path))
    vc, prm = est.vc, est._prm
    kw = dict(delta=0.06, a_x=0.0, a_y=4.0, fx=(400.0, 400.0, 300.0, 300.0))
    extra = {}
    if change == "straight":
        kw["delta"] = 0.01
    elif change == "gentle":
        kw["a_y"] = 0.5
    elif change == "slow":
        kw["v"] = 3.0
    elif change == "implausible":
        extra["accel_x_plausible"] = (0.0, math.nan)
    elif change == "fy_error":
        kw["fx"] = (9000.0, 9000.0, 9000.0, 9000.0)   # 3 % of 36 kN over sin 0.06 ≫ ¼ m a_y
    vals, valid, up = _inputs(vc, extra=extra, **kw)
    if change == "fx_invalid":
        up[3 * (K.UP_FX + 2) + 2] = 0.0
    elif change == "no_speed":
        up[3 * K.UP_VX + 2] = -1.0
    elif change == "steer_invalid":
        valid[K.IN_STEER] = 0
    smp = np.zeros(3)
    base = _inputs(vc, **dict(kw, delta=0.06, a_y=4.0, v=15.0,
                              fx=(400.0, 400.0, 300.0, 300.0)))
    assert K.sample.python()(prm, *base, smp)       # the unchanged tick passes
    for fn in (K.sample.python(), _compiled(K.sample)):
        assert not fn(prm, vals, valid, up, np.zeros(3))


def test_outputs_floor_the_std_at_the_models_error_and_check_the_seatbelt_method(
        demo_config_path):
    """The published std is ``hypot(√P_ii, fy_model_rel_std · value)``; valid only after 20
    updates, within the plausible range and within ``consistency_sigma`` of a valid seatbelt
    estimate; t_updated the time of the last update."""
    est = PlanarInertiaEstimator(load_config(demo_config_path))
    theta, P, S, rf, rp, p_max, bound = est.rls.arrays()
    theta[:] = (1.4, 3000.0)
    P[:] = np.diag([0.02 ** 2, 150.0 ** 2])
    rf[N_UPDATES] = 25.0
    est._sf[K.T_LEARNED] = 12.5
    eps = PLANAR_DEFAULTS["fy_model_rel_std"]
    slf, siz = math.hypot(0.02, eps * 1.4), math.hypot(150.0, eps * 3000.0)
    for seatbelt, agree in (((1.42, 0.03), True), ((1.9, 0.03), False), (None, True)):
        extra = {} if seatbelt is None else {"cog_to_front_axle_m": seatbelt,
                                             "yaw_inertia_kgm2": (3050.0, 200.0)}
        _, _, up = _inputs(est.vc, 0.06, 0.0, 4.0, (0.0,) * 4, extra=extra)
        for fn in (K.outputs.python(), _compiled(K.outputs)):
            keys, out = np.full((2, K.N_KEY), math.nan), np.zeros(8)
            assert fn(theta, P, rf, est._sf, est._prm, up, keys, out)
            assert not fn(theta, P, rf, est._sf, est._prm, up, keys, out)   # nothing changed
            assert out[0] == 1.4 and out[1] == pytest.approx(slf, rel=1e-15)
            assert out[4] == 3000.0 and out[5] == pytest.approx(siz, rel=1e-15)
            assert (out[2] == 1.0) == agree and out[6] == 1.0
            assert out[3] == out[7] == 12.5
            if seatbelt is not None:   # the agreement itself: |Δ| ≤ 2 hypot(σ_planar, σ_seatbelt)
                d = abs(1.4 - seatbelt[0]) <= 2.0 * math.hypot(slf, seatbelt[1])
                assert d == agree
    rf[N_UPDATES] = 20.0
    keys, out = np.full((2, K.N_KEY), math.nan), np.zeros(8)
    K.outputs.python()(theta, P, rf, est._sf, est._prm, up, keys, out)
    assert out[2] == 0.0 and out[6] == 0.0          # 20 updates are not yet enough


def test_layout_names_the_options_and_the_upstream_estimates():
    assert set(K.OPTION_KEYS) <= set(PLANAR_DEFAULTS)
    assert K.N_PRM == len(K.OPTION_KEYS) + 5
    assert K.UPSTREAM.index("fx_fl_n") == K.UP_FX and K.UPSTREAM.index("mass_kg") == K.UP_MASS
    assert K.UPSTREAM.index("cog_to_front_axle_m") == K.UP_LF and len(K.UPSTREAM) == K.N_UP
