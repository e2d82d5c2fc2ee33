"""RecursiveLeastSquares against known linear models (eq. 3.10-3.14)."""
import math

import numpy as np
import pytest

from canest.estimators.rls import RecursiveLeastSquares


def _data(n, theta, noise, rng):
    H = np.column_stack([rng.normal(size=n), np.ones(n), rng.uniform(0, 5, n)])
    y = H @ theta + rng.normal(0, noise, n)
    return H, y


def test_converges_to_the_truth_with_an_honest_covariance():
    theta = np.array([2.0, -1.0, 0.5])
    z = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        H, y = _data(200, theta, 0.3, rng)
        rls = RecursiveLeastSquares([0, 0, 0], [1e4] * 3, r=0.3 ** 2)
        for h, yy in zip(H, y):
            assert rls.update(h, yy)
        z.append((rls.theta - theta) / rls.std())
    z = np.abs(np.array(z))
    assert np.all(z < 5)
    assert np.mean(z < 2) > 0.9          # ~95 % expected for a Gaussian
    assert np.mean(z < 0.5) < 0.6        # and the std is not grossly inflated either


def test_matches_batch_least_squares_with_a_flat_prior():
    rng = np.random.default_rng(1)
    theta = np.array([1.5, 3.0, -2.0])
    H, y = _data(300, theta, 0.1, rng)
    rls = RecursiveLeastSquares([0, 0, 0], [1e8] * 3, r=0.01)
    for h, yy in zip(H, y):
        rls.update(h, yy)
    batch = np.linalg.lstsq(H, y, rcond=None)[0]
    assert np.allclose(rls.theta, batch, atol=1e-4)


def test_learns_the_noise_variance():
    rng = np.random.default_rng(2)
    theta = np.array([1.0, 2.0, 3.0])
    H, y = _data(3000, theta, 0.5, rng)
    rls = RecursiveLeastSquares([0, 0, 0], [1e4] * 3, r=10.0, learn_r=True, r_time_constant=300)
    for h, yy in zip(H, y):
        rls.update(h, yy)
    assert 0.35 ** 2 < rls.r < 0.7 ** 2


def test_forgetting_tracks_a_change():
    rng = np.random.default_rng(3)
    rls = RecursiveLeastSquares([0.0], [100.0], lam=0.98, r=0.01)
    for k in range(400):
        g = 1.0 if k < 200 else 2.0
        x = rng.uniform(0.5, 1.5)
        rls.update([x], g * x + rng.normal(0, 0.1))
    assert abs(rls.theta[0] - 2.0) < 0.05
    no_forget = RecursiveLeastSquares([0.0], [100.0], lam=1.0, r=0.01)
    for k in range(400):
        g = 1.0 if k < 200 else 2.0
        no_forget.update([1.0], g)
    assert abs(no_forget.theta[0] - 1.5) < 0.01   # plain RLS averages both halves


def test_bad_input_never_changes_the_state():
    rls = RecursiveLeastSquares([1.0, 2.0], [1.0, 1.0], r=1.0, outlier_sigma=5.0)
    before = (rls.theta.copy(), rls.P.copy())
    assert not rls.update([math.nan, 1.0], 3.0)
    assert not rls.update([1.0, 1.0], math.inf)
    assert not rls.update([1.0, 1.0], 1e6)          # a 5-sigma outlier
    assert not rls.update([1.0], 1.0)               # wrong shape
    assert np.array_equal(rls.theta, before[0]) and np.array_equal(rls.P, before[1])
    assert rls.n_rejected == 4


def test_load_state_rejects_nan_and_non_psd():
    rls = RecursiveLeastSquares([1.0, 2.0], [1.0, 1.0])
    good = {"theta": [3.0, 4.0], "P": [[0.1, 0.0], [0.0, 0.2]], "r": 1.0}
    assert rls.load_state(good) and rls.theta.tolist() == [3.0, 4.0]
    for bad in ({"theta": [math.nan, 1.0], "P": [[1, 0], [0, 1]]},
                {"theta": [1.0, 1.0], "P": [[1, 5], [5, 1]]},        # not positive definite
                {"theta": [1.0], "P": [[1.0]]},
                {"P": [[1, 0], [0, 1]]}):
        assert not rls.load_state(bad)
        assert rls.theta.tolist() == [3.0, 4.0]


def test_widen_grows_the_covariance():
    rls = RecursiveLeastSquares([0.0, 0.0], [1.0, 1.0])
    rls.widen([4.0, 0.0])
    assert rls.std().tolist() == pytest.approx([math.sqrt(5.0), 1.0])


def test_p_bound_keeps_an_unexcited_direction_at_its_prior():
    """With forgetting and h always along (1, 1), the difference direction is never measured:
    unbounded it winds up by 1/λ per update; bounded by the prior it stays at the prior while
    the sum direction shrinks."""
    import numpy as np
    from canest.estimators.rls import RecursiveLeastSquares
    P0 = np.diag([1.0, 1.0])
    free = RecursiveLeastSquares([0.0, 0.0], P0, lam=0.95, r=0.01)
    bound = RecursiveLeastSquares([0.0, 0.0], P0, lam=0.95, r=0.01, P_bound=P0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        y = 3.0 + rng.normal(0, 0.1)       # θ = (1, 2): only the sum is seen
        free.update([1.0, 1.0], y)
        bound.update([1.0, 1.0], y)
    d = np.array([1.0, -1.0]) / np.sqrt(2)
    s = np.array([1.0, 1.0]) / np.sqrt(2)
    assert d @ free.P @ d > 100.0
    assert d @ bound.P @ d == pytest.approx(1.0, rel=1e-6)
    assert s @ bound.P @ s < 0.01
    assert bound.theta.sum() == pytest.approx(3.0, abs=0.05)


def test_directional_forgetting_keeps_what_an_unmeasured_direction_learnt():
    """Both parameters learnt, then only the first measured: exponential forgetting loses the
    second (its variance returns to the prior bound), directional forgetting keeps it, and both
    track the first alike."""
    import numpy as np
    from canest.estimators.rls import RecursiveLeastSquares
    P0 = np.diag([1.0, 1.0])
    exp_ = RecursiveLeastSquares([0.0, 0.0], P0, lam=0.95, r=0.01, P_bound=P0)
    dirf = RecursiveLeastSquares([0.0, 0.0], P0, lam=0.95, r=0.01, P_bound=P0, directional=True)
    for est in (exp_, dirf):
        for _ in range(50):
            est.update([1.0, 0.0], 1.0)
            est.update([0.0, 1.0], 2.0)
    p_learnt = dirf.P[1, 1]
    for est in (exp_, dirf):
        for _ in range(300):
            est.update([1.0, 0.0], 1.5)      # the first parameter moved
    assert exp_.P[1, 1] == pytest.approx(1.0, rel=1e-3)
    assert dirf.P[1, 1] == pytest.approx(p_learnt, rel=1e-6)
    assert dirf.theta[1] == pytest.approx(2.0, abs=0.01)
    assert dirf.theta[0] == pytest.approx(1.5, abs=0.01) and exp_.theta[0] == pytest.approx(1.5, abs=0.01)
    assert dirf.P[0, 0] == pytest.approx(exp_.P[0, 0], rel=0.05)
