"""The tyre-force kernel (canest.kernels.tyre_forces): compiled and as Python over real recordings'
ticks, bit for bit; the estimator's state across a switch between them; its physics against
hand-computed loads and forces (Paper A: the quasi-static load transfer, the wheel equation and
the force balance of eq. 3.23, the steady-state axle forces of eq. 3.19–3.20 and 3.24); and
fp.hypot4 against CPython's math.hypot."""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from canest.estimators._common import VehicleConstants, estimate
from canest.estimators.base import TickInputs
from canest.estimators.tyre_forces import DEFAULTS, TyreForceEstimator, fill_inputs
from canest.kernels import fp, tyre_forces as K, tyre_forces_layout as L
from recorded_ticks import ROOT, compiled as _compiled, kernel_path
G = 9.80665


def path(kind: str):
    """The tyre-force step runs as Python (``"python"``) or compiled, whatever CANEST_JIT says."""
    return kernel_path(K.step, kind)


def chain_inputs(recording: str, config: str, seconds: float = 30.0):
    """The loaded config and ``(t, tick inputs, upstream estimates, the kernel's inp)`` of each
    tick of the first ``seconds`` of a shipped recording, the upstream estimates from the whole
    chain as ``canest replay`` runs it (batched decode, sample-and-hold on the 100 Hz grid)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from tick_cost import build_ticks
    from canest.estimators.chain import EstimatorChain, default_estimators

    loaded, ticks = build_ticks(ROOT / recording, ROOT / config)
    t0 = ticks[0][0]
    chain = EstimatorChain(default_estimators(loaded))
    est = next(e for e in chain.estimators if e.name == "tyre_forces")
    seen = []
    step = est.step

    def spy(t, u, upstream):
        seen.append((t, u, dict(upstream), fill_inputs(u, upstream)))
        return step(t, u, upstream)
    est.step = spy
    for t, u in ticks:
        if t > t0 + seconds:
            break
        chain.step(t, u)
    return loaded, seen


@pytest.mark.parametrize("recording,config", [
    ("recordings/mixed_light.log.gz", "config/demo-ev.toml"),      # EV: motor torques, brakes
    ("recordings/rav4/can.log", "config/rav4.toml")])              # engine: no drive torque
def test_compiled_step_is_the_python_step_over_a_real_recording(recording, config):
    """30 s of a shipped recording: every output of every tick and the state after, compiled
    (numpy arrays) and as Python (lists of floats), the same bits."""
    loaded, seen = chain_inputs(recording, config)
    est = TyreForceEstimator(loaded)
    py, c = K.step.python(), _compiled(K.step)
    prm_l, st_l, out_l = est._prm.tolist(), est._st.tolist(), [0.0] * (3 * L.N_OUT)
    prm_a, st_a, out_a, inp_a = est._prm.copy(), est._st.copy(), np.zeros(3 * L.N_OUT), \
        np.empty(L.N_IN)
    py_out, c_out = [], []
    for t, _, _, inp in seen:
        py(t, prm_l, st_l, inp, out_l)
        inp_a[:] = inp
        c(t, prm_a, st_a, inp_a, out_a)
        py_out.append(list(out_l))
        c_out.append(out_a.tolist())
    py_out, c_out = np.array(py_out), np.array(c_out)
    np.testing.assert_array_equal(c_out, py_out)
    np.testing.assert_array_equal(st_a, np.array(st_l))
    valid = py_out[:, 2::3]
    assert valid.shape == (len(seen), L.N_OUT)
    assert valid[:, :4].mean() > 0.9            # F_z: valid nearly throughout
    assert valid[:, L.OUT_FY_REAR].mean() > 0.5
    fx_valid = valid[:, L.OUT_FX:L.OUT_FX + 4].mean()
    if "rav4" in recording:      # an engine's torque at the wheels is unknown: no F_x
        assert fx_valid == 0.0
    else:
        assert fx_valid > 0.5


def test_the_state_carries_across_a_switch_between_python_and_compiled():
    """An estimator whose kernel switches between Python and compiled every few ticks (as
    ``canest replay`` switches once, CANEST_JIT=auto) publishes the same estimates as one that
    stays Python: the yaw rate's derivative state moves with the switch."""
    loaded, seen = chain_inputs("recordings/mixed_light.log.gz", "config/demo-ev.toml", 10.0)
    ticks = [(t, u, up) for t, u, up, _ in seen]
    ref, mixed = TyreForceEstimator(loaded), TyreForceEstimator(loaded)
    with path("python"):
        want = [[(e.name, e.value, e.std, e.valid) for e in ref.step(t, u, up)]
                for t, u, up in ticks]
    got = []
    for k, (t, u, up) in enumerate(ticks):
        with path("compiled" if (k // 7) % 2 else "python"):
            got.append([(e.name, e.value, e.std, e.valid) for e in mixed.step(t, u, up)])
    assert repr(got) == repr(want)
    assert sum(e[3] for e in sum(want, [])) > 0


def _twice(x):
    return 2.0 * x


def test_runs_python_says_which_path_the_next_call_takes():
    """``Kernel.runs_python``: True before a first Python call and after it, False once the
    kernel is to be compiled (``use_compiled``, ``CANEST_JIT=on``) and once it is."""
    from canest.kernels.jit import Kernel

    k = Kernel(_twice)
    k._fn = k._as_python
    assert k.runs_python
    assert k(2.0) == 4.0 and k.runs_python
    k._fn = k._switch
    assert not k.runs_python
    assert k(2.0) == 4.0
    assert not k.runs_python and k.is_compiled
    k._fn = k.python()
    assert k.runs_python


def test_layout_names_the_estimators_options_inputs_and_outputs(demo_config_path):
    from canest.config import load_config

    assert L.OPTION_KEYS == tuple(DEFAULTS)
    assert L.N_PRM == len(DEFAULTS) + 12         # the vehicle constants
    assert L.UPSTREAM.index("wheel_accel_fl_radps2") * 3 == L.U_WHEEL_ACCEL
    assert L.UPSTREAM.index("brake_torque_fl_nm") * 3 == L.U_BRAKE_TORQUE
    assert L.UPSTREAM.index("roll_gradient_rad_per_g") * 3 == L.U_ROLL
    assert 3 * len(L.UPSTREAM) == L.IN_ACCEL_X and L.N_IN == L.IN_BRAKE_PRESSURE + 4
    est = TyreForceEstimator(load_config(demo_config_path))
    assert est._prm[L.MAX_FX_PER_STATIC_LOAD] == est.opt["max_fx_per_static_load"]
    assert est._prm[L.VEH_I_W] == est.vc.I_w and est._prm[L.VEH_L] == est.vc.L
    names = [e.name for e in est.step(0.0, TickInputs(0.0, {}, {}, {}), {})]
    assert tuple(names) == L.OUTPUTS


# ---- physics against hand-computed values -----------------------------------------------------
# a car of m = 2000 kg, L = 2.8 m (l_f 1.2, l_r 1.6), CoG h = 0.5 m, track S = 1.6 m, R = 0.3 m,
# I_w = 1.2 kg m², gear ratios 10, I_z = 3000 kg m²; m g = 19613.3 N

VC = VehicleConstants(id="t", L=2.8, S=1.6, R=0.3, h=0.5, m=2000.0, l_f=1.2, I_z=3000.0,
                      A_f=2.3, i_f=10.0, i_r=10.0, i_s=15.0, I_w=1.2)


def _estimator(demo_config_path):
    from canest.config import load_config
    return TyreForceEstimator(load_config(demo_config_path), vehicle=VC)


def _tick(est, t, *, a_x=0.0, a_y=0.0, yaw_rate=0.0, wheel_accel=0.0, torque_rear=0.0,
          brake_torque=(0.0, 0.0, 0.0, 0.0)):
    """One tick on level ground, m, l_f and I_z known exactly upstream (std 0), no body pitch or
    roll gradient, a_x plausible; the estimates by name."""
    roles = {"em_torque_front": 0.0, "em_torque_rear": torque_rear, "accel_x": a_x,
             "accel_y": a_y, "yaw_rate": yaw_rate, "steering_wheel_angle": 0.0}
    u = TickInputs(t, roles, {r: True for r in roles}, {r: 0.0 for r in roles})
    up = {n: estimate(n, v, 0.0, True, t, "test") for n, v in (
        ("mass_kg", VC.m), ("cog_to_front_axle_m", VC.l_f), ("yaw_inertia_kgm2", VC.I_z),
        ("accel_x_plausible", 1.0))}
    for i, w in enumerate(L.WHEELS):
        for n, v, s in ((f"wheel_accel_{w}_radps2", wheel_accel, 0.1),
                        (f"brake_torque_{w}_nm", brake_torque[i], 5.0)):
            up[n] = estimate(n, v, s, True, t, "test")
    return {e.name: e for e in est.step(t, u, up)}


@pytest.mark.parametrize("kind", ["python", "compiled"])
def test_static_loads_sum_to_the_weight_split_by_the_cog(demo_config_path, kind):
    """Standing level: F_z,f = m g l_r / L = 11207.6 N, F_z,r = m g l_f / L = 8405.7 N, each
    wheel half of its axle; the four sum to m g."""
    with path(kind):
        out = _tick(_estimator(demo_config_path), 0.0)
    fz = [out[f"fz_{w}_n"] for w in L.WHEELS]
    assert all(e.valid for e in fz)
    assert [e.value for e in fz] == pytest.approx(
        [5603.8, 5603.8, 4202.85, 4202.85], rel=1e-12)
    assert sum(e.value for e in fz) == pytest.approx(19613.3, rel=1e-12)


@pytest.mark.parametrize("kind", ["python", "compiled"])
def test_braking_moves_m_ax_h_over_l_to_the_front(demo_config_path, kind):
    """Braking at a_x = −4 m/s²: ΔF_z,f = −m a_x h / L = 1428.571428571 N onto the front axle
    from the rear, the total still m g."""
    with path(kind):
        out = _tick(_estimator(demo_config_path), 0.0, a_x=-4.0)
    fz = [out[f"fz_{w}_n"].value for w in L.WHEELS]
    assert fz == pytest.approx([6318.085714285714, 6318.085714285714, 3488.564285714286,
                                3488.564285714286], rel=1e-12)
    assert sum(fz) == pytest.approx(19613.3, rel=1e-12)


@pytest.mark.parametrize("kind", ["python", "compiled"])
def test_steady_cornering_loads_and_axle_forces(demo_config_path, kind):
    """Steady cornering at a_y = 5 m/s², δ ≈ 0, constant yaw rate (ψ̈ = 0): m a_y h / S =
    3125 N moves from the left to the right wheels, the front axle's share χ_f = l_r / L
    (1785.714 N); F_yf = m a_y l_r / L = 5714.286 N and F_yr = m a_y l_f / L = 4285.714 N
    (eq. 3.19–3.20), together m a_y (eq. 3.24); each axle's force split by the wheels' loads."""
    est = _estimator(demo_config_path)
    with path(kind):
        for k in range(5):             # the yaw rate's derivative settles at 0
            out = _tick(est, 0.01 * k, a_y=5.0, yaw_rate=0.4)
    fz = [out[f"fz_{w}_n"].value for w in L.WHEELS]
    # 5603.8 ∓ 1785.714285714, 4202.85 ∓ 1339.285714286
    assert fz == pytest.approx([3818.085714285714, 7389.514285714286, 2863.564285714286,
                                5542.135714285714], rel=1e-12)
    assert out["yaw_accel_radps2"].valid and out["yaw_accel_radps2"].value == 0.0
    fyf, fyr = out["fy_front_n"], out["fy_rear_n"]
    assert fyf.valid and fyr.valid
    assert fyf.value == pytest.approx(5714.285714285714, rel=1e-12)
    assert fyr.value == pytest.approx(4285.714285714286, rel=1e-12)
    assert fyf.value + fyr.value == pytest.approx(2000.0 * 5.0, rel=1e-12)
    assert out["fy_fl_n"].value == pytest.approx(5714.285714285714 * 3818.085714285714
                                                 / 11207.6, rel=1e-12)
    assert out["fy_rr_n"].value == pytest.approx(4285.714285714286 * 5542.135714285714
                                                 / 8405.7, rel=1e-12)


@pytest.mark.parametrize("kind", ["python", "compiled"])
def test_wheel_forces_balance_newton_while_accelerating(demo_config_path, kind):
    """Accelerating at a_x = 1.5 m/s² against 300 N of drag and f_r = 0.012 of rolling
    resistance, the rear motor's shaft torque what Newton needs: Σ F_x = m a_x + drag + f_r m g
    = 3535.3596 N (eq. 3.23 for δ = 0, eq. 3.30–3.31), each front wheel −I_w ω̇ / R = −20 N
    (ω̇ = a_x / R = 5 rad/s²); with 50 N·m of friction brake on each front wheel, those lose
    50 / R = 166.667 N each."""
    a_x, drag, f_r = 1.5, 300.0, 0.012
    need = 2000.0 * a_x + drag + f_r * 19613.3        # Σ F_x, N
    # Σ_i (T_i − I_w ω̇) / R = need: the rear wheels' torque 10 T_m / 2 each
    T_m = (need * 0.3 + 4 * 1.2 * 5.0) / 10.0
    for brake, front in ((0.0, -20.0), (50.0, -20.0 - 50.0 / 0.3)):
        with path(kind):
            out = _tick(_estimator(demo_config_path), 0.0, a_x=a_x, wheel_accel=5.0,
                        torque_rear=T_m, brake_torque=(brake, brake, 0.0, 0.0))
        fx = [out[f"fx_{w}_n"] for w in L.WHEELS]
        assert all(e.valid for e in fx)
        assert [e.value for e in fx[:2]] == pytest.approx([front, front], rel=1e-12)
        assert sum(e.value for e in fx) == pytest.approx(need + 2 * (front + 20.0), rel=1e-12)
    assert need == pytest.approx(3535.3596, rel=1e-12)


# ---- fp.hypot4 ---------------------------------------------------------------------------------
_any = st.floats(allow_nan=True, allow_infinity=True)
_tiny = st.floats(min_value=-3e-308, max_value=3e-308)      # subnormal maxima included


@settings(max_examples=400, deadline=None)
@given(st.tuples(_any, _any, _any, _any) | st.tuples(_tiny, _tiny, _tiny, _tiny)
       | st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.just(0.0), st.just(5.0)))
def test_hypot4_is_cpythons_math_hypot(v):
    want = math.hypot(*v)
    for fn in (fp.hypot4.py, _compiled(fp.hypot4), fp.hypot4.__wrapped__):
        got = fn(*v)
        assert (math.isnan(got) and math.isnan(want)) or got == want, (fn, v)
