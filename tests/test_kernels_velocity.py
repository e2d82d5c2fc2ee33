"""The velocity kernel (canest.kernels.velocity): compiled and as Python over a real recording's
ticks to 1e-9, the block entry against the tick by tick one, and its pieces against their plain
definitions."""
from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from canest.estimators._common import LowPassDerivative
from canest.estimators.velocity import DEFAULTS, VelocityEstimator
from canest.kernels import jit, kalman, velocity as K, velocity_layout as L, velocity_screen

ROOT = Path(__file__).resolve().parents[1]
RTOL, ATOL = 1e-9, 1e-12


@contextlib.contextmanager
def as_python():
    """Every kernel of the velocity step runs as its Python function, whatever CANEST_JIT says."""
    ks = [k for m in (kalman, K, velocity_screen) for k in vars(m).values()
          if isinstance(k, jit.Kernel)]
    saved = [k._fn for k in ks]
    for k in ks:
        k._fn = k.py
    try:
        yield
    finally:
        for k, fn in zip(ks, saved):
            k._fn = fn


def recording_ticks(name: str = "mixed_light", seconds: float = 30.0):
    """The config and the first ``seconds`` of a shipped recording's ticks as ``canest replay``
    builds them (batched decode, sample-and-hold on the 100 Hz grid), as the kernel's input
    arrays (ticks × roles)."""
    from canest.config import load_config
    from canest.estimators.chain import EstimatorChain, default_estimators
    from canest.estimators.base import TickInputs
    from recorded_ticks import decoded_recording

    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    T, store = decoded_recording(loaded, name, seconds)
    roles = [r for r in EstimatorChain(default_estimators(loaded)).roles if r in loaded.roles]
    cols = {r: store.sample(r, T) for r in roles}
    n = len(T)
    vals, valid, ages = np.empty((n, L.N_IN)), np.empty((n, L.N_IN), np.int8), np.empty((n, L.N_IN))
    for i, t in enumerate(T):
        u = TickInputs(float(t), {r: float(c[0][i]) for r, c in cols.items()},
                       {r: bool(c[1][i]) for r, c in cols.items()},
                       {r: float(c[2][i]) for r, c in cols.items()})
        u.fill(L.ROLES, vals[i], valid[i], ages[i])
    return loaded, T.astype(float), vals, valid, ages


@pytest.fixture(scope="module")
def ticks():
    return recording_ticks()


def _run(step, est, T, vals, valid, ages):
    state = [a.copy() for a in est._state()]
    out = np.zeros((len(T), L.N_OUT, 4))
    for k in range(len(T)):
        step(float(T[k]), *state, est._prm, vals[k], valid[k], ages[k], out[k])
    return out, state


def _agree(a, b):
    assert a.shape == b.shape
    np.testing.assert_allclose(a[..., [0, 1, 3]], b[..., [0, 1, 3]], rtol=RTOL, atol=ATOL,
                               equal_nan=True)
    assert np.array_equal(a[..., 2], b[..., 2])     # every valid flag the same


def test_compiled_step_is_the_python_step_over_a_real_recording(ticks):
    """30 s of recordings/mixed_light.log.gz (starting, driving, the accelerometer's check and
    the wheels' gate at work): every output of every tick, compiled and as Python, agree to
    1e-9 relative (1e-12 absolute), every valid flag the same, and so does the state after —
    in fact bit for bit."""
    loaded, T, vals, valid, ages = ticks
    est = VelocityEstimator(loaded)
    compiled = K.step.compiled()
    assert compiled is not None, "numba cannot compile the velocity step"
    with as_python():
        py_out, py_state = _run(K.step.py, est, T, vals, valid, ages)
    c_out, c_state = _run(compiled, est, T, vals, valid, ages)
    _agree(c_out, py_out)
    for a, b in zip(c_state, py_state):
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, equal_nan=True)
    # and bit for bit (what the friction fits downstream need: see canest.kernels.fp)
    np.testing.assert_array_equal(c_out, py_out)
    for a, b in zip(c_state, py_state):
        np.testing.assert_array_equal(a, b)
    vx = py_out[:, L.OUT_VX]
    assert vx[:, 2].sum() > 0.9 * len(T) and np.nanmax(vx[:, 0]) > 5.0    # it drove


def test_step_rows_is_step_tick_by_tick(ticks):
    """The block entry (one compiled loop over the ticks) gives the tick-by-tick outputs and
    leaves the estimator where as many ``step`` calls leave it."""
    loaded, T, vals, valid, ages = ticks
    one, block = VelocityEstimator(loaded), VelocityEstimator(loaded)
    from canest.estimators.base import TickInputs
    per_tick = []
    for k in range(len(T)):
        there = [j for j in range(L.N_IN) if valid[k, j] >= 0]
        u = TickInputs(float(T[k]), {L.ROLES[j]: float(vals[k, j]) for j in there},
                       {L.ROLES[j]: bool(valid[k, j] == 1) for j in there},
                       {L.ROLES[j]: float(ages[k, j]) for j in there})
        per_tick.append([(e.value, e.std, float(e.valid), e.t_updated)
                         for e in one.step(float(T[k]), u, {})])
    out = block.step_rows(T, vals, valid, ages)
    _agree(out, np.array(per_tick))
    assert one.state_dict() == block.state_dict()
    assert one.summary() == block.summary()


def test_layout_names_the_estimators_options_and_outputs():
    assert L.OPTION_KEYS == tuple(DEFAULTS)
    assert L.N_PRM == len(DEFAULTS) + 1 + 8       # the slope range two entries; the vehicle
    est = VelocityEstimator(_demo())
    o = est.opt
    assert est._prm[L.ACCEL_CHECK_SLOPE_RANGE_LO] == o["accel_check_slope_range"][0]
    assert est._prm[L.ACCEL_CHECK_SLOPE_RANGE_HI] == o["accel_check_slope_range"][1]
    assert est._prm[L.ROLL_GRADIENT_STD_RAD_PER_G] == o["roll_gradient_std_rad_per_g"]
    assert est._prm[L.WHEEL_SPEED_STD_MPS] == o["wheel_speed_std_mps"]
    assert est._prm[L.VEH_R] == est.vc.R and est._prm[L.VEH_HALF_S] == est.vc.S / 2
    assert L.ROLES == est.inputs + est.optional_inputs
    from canest.estimators.base import TickInputs
    names = [e.name for e in est.step(0.0, TickInputs(0.0, {}, {}, {}), {})]
    assert tuple(names) == L.OUTPUTS


def _demo():
    from canest.config import load_config
    return load_config(ROOT / "config" / "demo-ev.toml")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 0.4), st.floats(-50, 50) | st.just(math.nan)),
                min_size=1, max_size=40), st.sampled_from([0.04, 0.3]))
def test_lpd_update_is_the_low_pass_derivative(samples, tau):
    """The kernel's low-passed derivative is _common.LowPassDerivative (gaps, NaN samples)."""
    ref = LowPassDerivative(tau)
    for fn in (velocity_screen.lpd_update.py, velocity_screen.lpd_update.compiled()):
        s = np.full(3, math.nan)
        ref.__init__(tau)
        t = 0.0
        for dt, y in samples:
            t += dt
            a, b = fn(s, 0, tau, t, y), ref.update(t, y)
            assert (math.isnan(a) and math.isnan(b)) or a == b


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=4))
def test_median_is_numpys(v):
    a = np.array(v + [0.0] * (4 - len(v)))
    for fn in (K.median.py, K.median.compiled()):
        assert fn(a, len(v)) == float(np.median(v))


def test_ring_buffer_drops_its_oldest_row_when_full():
    for fn in (K.ring_push.py, K.ring_push.compiled()):
        ring, si = np.zeros((L.RING, 2)), np.zeros(L.N_SI, np.int64)
        for k in range(L.RING + 5):
            dropped = fn(ring, si, L.HIST_HEAD, float(k), 10.0 * k)
            assert dropped == (k >= L.RING)
        head, n = si[L.HIST_HEAD], si[L.HIST_LEN]
        assert n == L.RING and ring[head, 0] == 5.0
        assert ring[(head + n - 1) % L.RING, 0] == L.RING + 4


def test_gps_history_keeps_the_last_two_seconds():
    """The GPS update keeps (t, v̂_x) of the last 2 s for a fix's latency: 201 rows at 100 Hz."""
    est = VelocityEstimator(_demo())
    vals, valid, ages = np.zeros(L.N_IN), np.full(L.N_IN, -1, np.int8), np.full(L.N_IN, np.inf)
    for fn in (K.gps_update.py, K.gps_update.compiled()):
        x, P, sf, si, sb, hist, buf = L.new_state(est._prm)
        for k in range(500):
            x[0, 0] = 0.1 * k
            fn(0.01 * k, x, P, sf, si, hist, est._prm, vals, valid, ages)
        head, n = si[L.HIST_HEAD], si[L.HIST_LEN]
        assert n == 201 and hist[head, 0] == pytest.approx(2.99) and hist[head, 1] == pytest.approx(29.9)
