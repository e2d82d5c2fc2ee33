"""The recursive least squares and the inertial and brake-torque ticks as kernels
(canest.kernels.rls, .inertial, .brake_torque, .arrays): compiled against Python over a real
recording's ticks, bit for bit; the RLS against the batch least-squares solution it recurses
(numpy/scipy); the consider parameters' sensitivity against the batch map and against a change
of the data; the helpers against numpy's own reductions."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings, strategies as st

from canest.estimators.rls import RecursiveLeastSquares
from canest.kernels import arrays, brake_torque as KB, inertial as KI, jit, rls as KR

ROOT = Path(__file__).resolve().parents[1]


def _compiled(k):
    fn = k.compiled()
    assert fn is not None, f"numba cannot compile {k.__name__}"
    return fn


# ---- the ticks over a real recording --------------------------------------------------------
def recorded_inputs(name: str = "mixed_medium", seconds: float = 60.0):
    """The inertial and brake-torque estimators' kernel inputs at every tick of the first
    ``seconds`` of a shipped recording, as ``canest replay`` builds the ticks and the chain
    steps (the upstream estimates those of the chain's velocity and inertial estimators)."""
    from canest.config import load_config
    from canest.estimators.base import TickInputs
    from canest.estimators.chain import EstimatorChain, default_estimators
    from recorded_ticks import decoded_recording

    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    T, store = decoded_recording(loaded, name, seconds)
    chain = EstimatorChain(default_estimators(loaded)[:3])     # velocity, inertial, brake
    cols = {r: store.sample(r, T) for r in chain.roles if r in loaded.roles}
    ine, brk = chain.estimators[1], chain.estimators[2]
    rows = []
    for i, t in enumerate(T):
        u = TickInputs(float(t), {r: float(c[0][i]) for r, c in cols.items()},
                       {r: bool(c[1][i]) for r, c in cols.items()},
                       {r: float(c[2][i]) for r, c in cols.items()})
        steps = chain.step(float(t), u)
        up = {e.name: e for e in steps[0][1]}
        a = _inputs(u, up, ine._roles, KI.UPSTREAM)
        up.update({e.name: e for e in steps[1][1]})
        b = _inputs(u, up, KB.ROLES, KB.UPSTREAM)
        rows.append((float(t), a, [b[0], b[1], b[3]]))
    return loaded, rows, ine, brk


def _inputs(u, upstream, roles, names):
    n = len(roles)
    vals, valid, ages = np.empty(n), np.empty(n, np.int8), np.empty(n)
    u.fill(roles, vals, valid, ages)
    ages = ages[:3].copy()              # the inertial kernel's aged roles
    up = np.empty(3 * len(names))
    arrays.fill_upstream(upstream, names, up)
    return [vals, valid, ages, up]


@pytest.fixture(scope="module")
def recorded():
    return recorded_inputs()


def _run_inertial(step, est, rows):
    rls = RecursiveLeastSquares(est._prior[0], est._prior[1], **_inertial_rls_options(est))
    state = [a.copy() for a in rls.arrays()] + [KI.new_state(len(est.seats)), est._prm]
    scratch = [np.zeros_like(est._blk), np.zeros(4), np.zeros(4),
               np.full((2, KI.N_KEY), math.nan), np.zeros(12)]
    outs = []
    for t, (vals, valid, ages, up), _ in rows:
        step(t, *state, vals, valid, ages, up, *scratch)
        outs.append(scratch[-1].copy())
    return np.array(outs), state


def _inertial_rls_options(est):
    o = est.opt
    return dict(lam=o["forgetting"], r=o["residual_std_n"] ** 2, learn_r=True,
                r_floor=(0.5 * o["residual_std_n"]) ** 2, r_time_constant=300.0,
                outlier_sigma=6.0, r_inflation=o["std_inflation"] ** 2)


def _run_brake(step, est, rows):
    o = est.opt
    rls = RecursiveLeastSquares(est._prior[0], est._prior[1], lam=o["forgetting"],
                                r=o["residual_std_n"] ** 2, learn_r=True,
                                r_floor=(0.5 * o["residual_std_n"]) ** 2, r_time_constant=100.0,
                                outlier_sigma=6.0, P_bound=est._prior[1], directional=True,
                                r_inflation=o["std_inflation"] ** 2, n_consider=KB.N_KAPPA)
    state = [a.copy() for a in rls.arrays()] + [KB.new_state(), est._prm]
    fixed = [est._A, est._Q, est._g0w, est._prior[1]]
    w = 1 + rls.n + KB.N_KAPPA
    scratch = [np.array([o["torque_scale_std"]] * 2 + [0.1 * est.vc.m, 0.3, 0.005, 0.2]),
               np.zeros_like(est._blk), np.zeros(w), np.zeros(w),
               np.full((2, KB.n_key(rls.n)), math.nan), np.zeros(4), np.zeros(32)]
    outs = []
    for t, _, (vals, valid, up) in rows:
        step(t, *state, vals, valid, up, *fixed, *scratch)
        outs.append(scratch[-1].copy())
    return np.array(outs), state


def test_compiled_inertial_tick_is_the_python_tick_over_a_real_recording(recorded):
    """60 s of recordings/mixed_medium.log.gz (driving, the gate at work, blocks taken): every
    output of every tick and the state after, compiled and as Python, bit for bit."""
    _, rows, est, _ = recorded
    py_out, py_state = _run_inertial(KI.step.python(), est, rows)
    c_out, c_state = _run_inertial(_compiled(KI.step), est, rows)
    np.testing.assert_array_equal(c_out, py_out)
    for a, b in zip(c_state, py_state):
        np.testing.assert_array_equal(a, b)
    rf = py_state[3]
    assert rf[KR.N_UPDATES] > 20 and py_state[7][KI.N_BLOCKS] == rf[KR.N_UPDATES]   # it learnt


def test_compiled_brake_tick_is_the_python_tick_over_a_real_recording(recorded):
    """The same for the brake-torque tick (brakings: blocks, the bound, the consider
    parameters' sensitivity S)."""
    _, rows, _, est = recorded
    py_out, py_state = _run_brake(KB.step.python(), est, rows)
    c_out, c_state = _run_brake(_compiled(KB.step), est, rows)
    np.testing.assert_array_equal(c_out, py_out)
    for a, b in zip(c_state, py_state):
        np.testing.assert_array_equal(a, b)
    assert py_state[3][KR.N_UPDATES] > 5 and np.abs(py_state[2]).max() > 0.0    # it learnt


def test_the_estimators_publish_what_their_kernels_compute(recorded):
    """The chain's estimators (whatever CANEST_JIT runs) ended where the Python kernels end."""
    _, rows, ine, brk = recorded
    _, state = _run_inertial(KI.step.python(), ine, rows)
    np.testing.assert_array_equal(state[0], ine.rls.theta)
    np.testing.assert_array_equal(state[1], ine.rls.P)
    _, state = _run_brake(KB.step.python(), brk, rows)
    np.testing.assert_array_equal(state[0], brk.rls.theta)
    np.testing.assert_array_equal(state[2], brk.rls.S)


# ---- RLS against least squares ---------------------------------------------------------------
def _problem(rng, n, N, lam):
    H = rng.normal(size=(N, n)) * [1.0, 10.0, 0.1][:n]
    theta = rng.normal(size=n)
    y = H @ theta + rng.normal(0, 0.3, N)
    return H, y


@pytest.mark.parametrize("lam", [1.0, 0.97])
@pytest.mark.parametrize("path", ["python", "compiled"])
def test_rls_is_the_weighted_least_squares_solution_with_its_prior(lam, path):
    """After N updates θ̂ and P are the batch solution of the exponentially weighted problem
    (weights λ^(N−k)/r, the prior weighted λ^N), solved by scipy's lstsq on the whitened,
    stacked system, and P its covariance (Ljung & Söderström 1983, ch. 2)."""
    rng = np.random.default_rng(3)
    n, N, r = 3, 200, 0.3 ** 2
    H, y = _problem(rng, n, N, lam)
    th0, P0 = np.array([0.5, -0.2, 0.1]), np.diag([4.0, 1.0, 9.0])
    rls = RecursiveLeastSquares(th0, P0, lam=lam, r=r)
    fn = KR.update.python() if path == "python" else _compiled(KR.update)
    args = rls.arrays()
    for k in range(N):
        assert fn(*args, H[k].copy(), y[k], math.nan, False, np.zeros(0), False)
    w = lam ** np.arange(N - 1, -1, -1) / r
    Lp = np.linalg.cholesky(np.linalg.inv(P0 / lam ** N))       # the prior as rows
    A = np.vstack([H * np.sqrt(w)[:, None], Lp.T])
    b = np.concatenate([y * np.sqrt(w), Lp.T @ th0])
    theta, *_ = scipy.linalg.lstsq(A, b)
    np.testing.assert_allclose(rls.theta, theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rls.P, np.linalg.inv(A.T @ A), rtol=1e-8, atol=1e-15)
    assert rls.n_updates == N and rls.n_rejected == 0


def test_consider_sensitivity_is_the_batch_map_and_the_estimates_response():
    """``S = ∂θ̂/∂κ`` for ``y = hᵀθ + φᵀκ + w``: the batch estimate is ``G y`` with
    ``G = (Hᵀ H / r + P0⁻¹)⁻¹ Hᵀ / r``, so S is ``G Φ``; and a shift ``Φ δκ`` of the data moves
    θ̂ by ``S δκ``; ``consider_cov`` is ``S diag(σ²) Sᵀ``."""
    rng = np.random.default_rng(5)
    n, c, N, r = 2, 3, 150, 0.2
    H = rng.normal(size=(N, n))
    Phi = rng.normal(size=(N, c))
    y = H @ np.array([1.0, -2.0]) + rng.normal(0, math.sqrt(r), N)
    P0 = np.diag([10.0, 10.0])
    fns = (KR.update.python(), _compiled(KR.update))
    for fn in fns:
        a = RecursiveLeastSquares([0.0, 0.0], P0, r=r, n_consider=c)
        dk = np.array([0.3, -0.1, 0.2])
        b = RecursiveLeastSquares([0.0, 0.0], P0, r=r, n_consider=c)
        for k in range(N):
            fn(*a.arrays(), H[k].copy(), y[k], math.nan, False, Phi[k].copy(), True)
            fn(*b.arrays(), H[k].copy(), y[k] + Phi[k] @ dk, math.nan, False, Phi[k].copy(), True)
        G = np.linalg.inv(H.T @ H / r + np.linalg.inv(P0)) @ H.T / r
        np.testing.assert_allclose(a.S, G @ Phi, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(b.theta - a.theta, a.S @ dk, rtol=1e-7, atol=1e-12)
        sig = np.array([0.1, 2.0, 0.5])
        np.testing.assert_allclose(a.consider_cov(sig), a.S @ np.diag(sig ** 2) @ a.S.T,
                                   rtol=1e-12)


def test_consider_regressor_not_given_or_not_finite_is_zero():
    """Without φ (or a non-finite one) the consider parameters enter as zeros: S follows −K hᵀ S
    from zero, so it stays zero, and θ̂ is the plain RLS's."""
    rng = np.random.default_rng(7)
    plain = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0], r=0.1)
    cons = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0], r=0.1, n_consider=2)
    for k in range(50):
        h, y = rng.normal(size=2), rng.normal()
        plain.update(h, y)
        cons.update(h, y, phi=None if k % 2 else [math.nan, 1.0])
    assert np.array_equal(plain.theta, cons.theta) and np.array_equal(plain.P, cons.P)
    assert not cons.S.any()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([1, 2, 4]), st.booleans(), st.booleans(),
       st.booleans())
def test_compiled_rls_update_is_the_python_update(seed, n, directional, bounded, p_max):
    """Random sequences with every option (directional forgetting, the bound, P_max, learnt r,
    outliers, non-finite inputs): the same bits compiled and as Python."""
    rng = np.random.default_rng(seed)
    P0 = np.diag(rng.uniform(0.5, 5.0, n))
    kw = dict(lam=0.95, r=0.5, learn_r=True, r_floor=0.01, outlier_sigma=4.0,
              directional=directional, P_bound=P0 if bounded else None,
              P_max=np.full(n, 2.0) if p_max else None, n_consider=2)
    a, b = RecursiveLeastSquares(np.zeros(n), P0, **kw), RecursiveLeastSquares(np.zeros(n), P0, **kw)
    py, nb = KR.update.python(), _compiled(KR.update)
    for k in range(60):
        h = rng.normal(size=n) * (10.0 if k % 7 == 0 else 1.0)
        if k % 11 == 5:
            h[0] = math.nan
        y = float(h @ np.arange(1.0, n + 1) + rng.normal(0, 0.5)) * (50.0 if k % 13 == 3 else 1.0)
        phi = rng.normal(size=2)
        ra = py(*a.arrays(), h, y, math.nan, False, phi, True)
        rb = nb(*b.arrays(), h, y, math.nan, False, phi, True)
        assert ra == rb
        if bounded and k % 10 == 0:
            for est in (a, b):
                est.scale_bound(1.0 + 0.1 * k)
    for x, z in zip(a.arrays(), b.arrays()):
        np.testing.assert_array_equal(x, z)


# ---- the helpers against numpy --------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(st.integers(1, 1200), st.integers(0, 2 ** 32 - 1))
def test_pairwise_sum_and_block_mean_are_numpys_mean(n, seed):
    """numpy's pairwise summation (blocks of 8 accumulators, halves above 128) and its sum over
    the first axis: the block's mean is ``numpy.mean`` of its rows, compiled and as Python."""
    rng = np.random.default_rng(seed)
    blk = rng.normal(size=(n, 4)) * 10.0 ** rng.uniform(-6, 6, size=(n, 4))
    ref_y = np.mean(list(blk[:, 0]))
    ref_h = np.mean([row[1:] for row in blk], axis=0)
    for fn, bm in ((arrays.pairwise_sum.python(), arrays.block_mean.python()),
                   (_compiled(arrays.pairwise_sum), _compiled(arrays.block_mean))):
        assert fn(blk[:, 0], n) / n == ref_y
        mean = np.zeros(4)
        bm(blk, n, mean)
        assert mean[0] == ref_y and np.array_equal(mean[1:], ref_h)


def test_block_add_is_block_average():
    """The block kernel against canest.estimators._common.BlockAverage: complete blocks their
    mean, a gated tick spoils its block, a clock that steps back restarts it."""
    from canest.estimators._common import BlockAverage
    rng = np.random.default_rng(1)
    for fn in (arrays.block_add.python(), _compiled(arrays.block_add)):
        ref = BlockAverage(0.1, min_samples=3)
        sf, blk, mean = np.full(4, math.nan), np.zeros((64, 3)), np.zeros(3)
        t = 0.0
        for k in range(400):
            t = t + 0.01 if k != 200 else t - 1.0
            gated = k % 37 == 5
            smp = np.array([rng.normal(), rng.normal(), rng.normal()])
            a = ref.add(t, None if gated else (float(smp[0]), smp[1:]))
            b = fn(t, sf, 0, blk, smp, not gated, 0.1, 3, mean)
            assert (a is not None) == b
            if b:
                assert mean[0] == a[0] and np.array_equal(mean[1:], a[1])


@pytest.mark.parametrize("shape", [(4, 4), (4, 2), (4, 1)])
def test_quad_diag_is_numpys_einsum(shape):
    rng = np.random.default_rng(2)
    for _ in range(200):
        A = rng.normal(size=shape) * 10.0 ** rng.uniform(-3, 3, shape)
        B = rng.normal(size=(shape[1], shape[1]))
        P = B @ B.T
        ref = np.einsum("ij,jk,ik->i", A, P, A)
        assert np.array_equal(_compiled(KB.quad_diag)(A, P), ref)
        assert np.array_equal(KB.quad_diag.python()(A, P), ref)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_at_times_is_numpys_transposed_product(n):
    rng = np.random.default_rng(n)
    for _ in range(300):
        A = rng.normal(size=(4, n)) * 10.0 ** rng.uniform(-3, 3, (4, n))
        x = rng.normal(size=4) * 10.0 ** rng.uniform(-3, 3, 4)
        assert np.array_equal(_compiled(KB.at_times)(A, x), A.T @ x)


def test_same_bits_tells_signed_zeros_and_nan_apart():
    a = np.array([0.0, math.nan, 1.0])
    for fn in (arrays.same_bits.python(), _compiled(arrays.same_bits)):
        assert fn(a, a.copy())
        assert not fn(a, np.array([-0.0, math.nan, 1.0]))
        assert not fn(a, np.array([0.0, math.nan, 1.0 + 1e-16 * 2]))


def test_scalars_is_the_array_compiled_and_its_values_as_python():
    a = np.array([1.5, 2.5])
    assert arrays.scalars.python()(a) == [1.5, 2.5]
    assert type(arrays.scalars.python()(a)[0]) is float
    assert jit.mode() in jit.MODES
