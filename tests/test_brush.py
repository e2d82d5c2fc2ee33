"""The brush model (thesis eq. 3.36) against its physics, and the least-squares fit."""
import numpy as np
import pytest

from canest.errors import InputError
from canest.estimators.tyres.brush import (brush_dfx_dslip, brush_fx, brush_jacobian,
                                           brush_partials, sliding_slip, slip_at_utilization,
                                           utilization)
from canest.estimators.tyres.brush_fit import fit_brush, initial_guess

MU, C, FZ = 1.0, 110000.0, 7400.0          # thesis sec. 3.6.2, one axle
SIGMA_SL = 3 * MU * FZ / C                  # ≈ 0.2018


def eq_3_36(sigma, mu, C, fz):
    """Eq. 3.36 exactly as printed (no saturation)."""
    return (-C * sigma + C ** 2 * sigma * np.abs(sigma) / (3 * mu * fz)
            - C ** 3 * sigma ** 3 / (27 * mu ** 2 * fz ** 2))


def test_sliding_slip_value():
    assert sliding_slip(MU, C, FZ) == pytest.approx(3 * 7400 / 110000)


def test_equals_eq_3_36_below_sliding_limit():
    sigma = np.linspace(-SIGMA_SL, SIGMA_SL, 401)
    np.testing.assert_allclose(brush_fx(sigma, MU, C, FZ), eq_3_36(sigma, MU, C, FZ),
                               rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("mu,C,fz", [(1.0, 110000.0, 7400.0), (0.3, 60000.0, 4000.0),
                                     (1.2, 250000.0, 9000.0)])
def test_small_slip_slope_is_minus_slip_stiffness(mu, C, fz):
    h = 1e-7
    slope = (brush_fx(h, mu, C, fz) - brush_fx(-h, mu, C, fz)) / (2 * h)
    assert slope == pytest.approx(-C, rel=1e-5)
    assert brush_dfx_dslip(0.0, mu, C, fz) == pytest.approx(-C)


def test_saturates_at_mu_fz_beyond_sliding_limit():
    sigma = SIGMA_SL * np.array([1.0, 1.001, 1.5, 3.0, 50.0])
    np.testing.assert_allclose(brush_fx(sigma, MU, C, FZ), -MU * FZ, rtol=1e-12)
    np.testing.assert_allclose(brush_fx(-sigma, MU, C, FZ), MU * FZ, rtol=1e-12)
    # whereas the bare cubic of eq. 3.36 would exceed the friction limit there
    assert abs(eq_3_36(3 * SIGMA_SL, MU, C, FZ)) > MU * FZ


def test_force_never_exceeds_friction_limit_and_is_monotone():
    sigma = np.linspace(0, 3 * SIGMA_SL, 3001)
    f = brush_fx(sigma, MU, C, FZ)
    assert np.all(np.abs(f) <= MU * FZ * (1 + 1e-12))
    assert np.all(np.diff(f) <= 1e-9)   # |F_x| never falls with slip (no peak in the brush model)


def test_continuous_at_sliding_limit():
    eps = 1e-9
    below, above = SIGMA_SL * (1 - eps), SIGMA_SL * (1 + eps)
    assert brush_fx(below, MU, C, FZ) == pytest.approx(brush_fx(above, MU, C, FZ), abs=1e-3)
    # zero slope at the limit: the adhesion and sliding branches meet tangentially
    assert brush_dfx_dslip(below, MU, C, FZ) == pytest.approx(0.0, abs=1e-6)
    dmu_b, dc_b = brush_partials(below, MU, C, FZ)
    dmu_a, dc_a = brush_partials(above, MU, C, FZ)
    assert dmu_b == pytest.approx(dmu_a, rel=1e-6)
    assert dc_b == pytest.approx(dc_a, abs=1e-8)


def test_odd_in_slip():
    sigma = np.linspace(0, 2 * SIGMA_SL, 101)
    np.testing.assert_allclose(brush_fx(-sigma, MU, C, FZ), -brush_fx(sigma, MU, C, FZ))


@pytest.mark.parametrize("mu,C,fz", [(1.0, 110000.0, 7400.0), (0.3, 60000.0, 4000.0)])
def test_partials_against_finite_differences(mu, C, fz):
    sl = 3 * mu * fz / C
    # both signs, adhesion and sliding branches, away from the kink at ±σ_sl
    sigma = np.concatenate([np.linspace(-0.95, 0.95, 39) * sl, [-2.0 * sl, 1.3 * sl, 4.0 * sl]])
    d_mu, d_C = brush_partials(sigma, mu, C, fz)
    hm, hc = 1e-6 * mu, 1e-6 * C
    fd_mu = (brush_fx(sigma, mu + hm, C, fz) - brush_fx(sigma, mu - hm, C, fz)) / (2 * hm)
    fd_C = (brush_fx(sigma, mu, C + hc, fz) - brush_fx(sigma, mu, C - hc, fz)) / (2 * hc)
    np.testing.assert_allclose(d_mu, fd_mu, rtol=1e-6, atol=1e-6 * fz)
    np.testing.assert_allclose(d_C, fd_C, rtol=1e-6, atol=1e-9 * sl)
    hs = 1e-7 * sl
    fd_s = (brush_fx(sigma + hs, mu, C, fz) - brush_fx(sigma - hs, mu, C, fz)) / (2 * hs)
    np.testing.assert_allclose(brush_dfx_dslip(sigma, mu, C, fz), fd_s, rtol=1e-5, atol=1e-5 * C)
    J = brush_jacobian(sigma, mu, C, fz)
    assert J.shape == (sigma.size, 2)
    np.testing.assert_array_equal(J[:, 0], d_mu)


def test_slip_at_utilization_inverts_the_force():
    u = np.array([0.0, 0.05, 0.3, 0.5, 0.7, 0.8, 0.99, 1.0])
    s = slip_at_utilization(u, MU, C, FZ)
    np.testing.assert_allclose(brush_fx(s, MU, C, FZ), -u * MU * FZ, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(utilization(s, MU, C, FZ), u, rtol=1e-12, atol=1e-15)
    assert s[-1] == pytest.approx(SIGMA_SL)
    assert np.all(np.diff(s) > 0)
    # small utilization: linear region, σ ≈ u μ F_z / C
    assert slip_at_utilization(1e-6, MU, C, FZ) == pytest.approx(1e-6 * MU * FZ / C, rel=1e-5)


@pytest.mark.parametrize("u", [-0.1, 1.1, float("nan")])
def test_slip_at_utilization_rejects_impossible_utilization(u):
    with pytest.raises(ValueError):
        slip_at_utilization(u, MU, C, FZ)


# --- the fit ---------------------------------------------------------------------------------
def _ramp(util, n):
    return np.linspace(0.0, float(slip_at_utilization(util, MU, C, FZ)), n)


@pytest.mark.parametrize("mu,C,fz,util", [(1.0, 110000.0, 7400.0, 0.7),
                                          (0.3, 60000.0, 4000.0, 0.5),
                                          (1.6, 200000.0, 5000.0, 0.95)])
def test_fit_recovers_noise_free_parameters(mu, C, fz, util):
    sigma = np.linspace(0, float(slip_at_utilization(util, mu, C, fz)), 80)
    r = fit_brush(sigma, brush_fx(sigma, mu, C, fz), fz, noise_var=100.0)
    assert r.success and r.valid
    assert r.mu == pytest.approx(mu, rel=1e-6)
    assert r.slip_stiffness == pytest.approx(C, rel=1e-6)
    assert r.rss == pytest.approx(0.0, abs=1e-6)


def test_fit_with_data_into_the_sliding_region():
    sigma = np.linspace(0, 2.5 * SIGMA_SL, 120)
    rng = np.random.default_rng(3)
    f = brush_fx(sigma, MU, C, FZ) + rng.normal(0, 92.0, sigma.size)
    r = fit_brush(sigma, f, FZ)
    assert r.mu == pytest.approx(MU, abs=5 * r.std_mu)
    assert r.std_mu < 0.01          # reaching the friction limit pins μ down
    assert r.slip_stiffness == pytest.approx(C, abs=5 * r.std_slip_stiffness)


def test_fit_negative_slip_and_unsorted_samples():
    sigma = np.random.default_rng(0).permutation(-_ramp(0.6, 50))
    r = fit_brush(sigma, brush_fx(sigma, MU, C, FZ), FZ)
    assert r.mu == pytest.approx(MU, rel=1e-6)
    assert r.slip_stiffness == pytest.approx(C, rel=1e-6)


def test_fit_covariance_from_given_or_estimated_noise():
    sigma = _ramp(0.7, 200)
    rng = np.random.default_rng(11)
    f = brush_fx(sigma, MU, C, FZ) + rng.normal(0, np.sqrt(8500.0), sigma.size)
    given = fit_brush(sigma, f, FZ, noise_var=8500.0)
    est = fit_brush(sigma, f, FZ)
    assert not given.noise_var_estimated and given.noise_var == 8500.0
    assert est.noise_var_estimated
    assert est.noise_var == pytest.approx(est.rss / (sigma.size - 2))
    assert est.noise_var == pytest.approx(8500.0, rel=0.3)
    # same estimate; the covariance scales with the noise variance used
    assert est.mu == pytest.approx(given.mu)
    np.testing.assert_allclose(est.cov, given.cov * est.noise_var / 8500.0, rtol=1e-9)
    assert given.std_mu == pytest.approx(np.sqrt(given.cov[0, 0]))
    assert given.cov[0, 1] == pytest.approx(given.cov[1, 0])


def test_initial_guess_close_enough_at_low_utilization():
    sigma = _ramp(0.3, 100)
    mu0, C0 = initial_guess(sigma, brush_fx(sigma, MU, C, FZ), FZ)
    # from noise-free data the grid over the sliding slip lands near the truth
    assert mu0 == pytest.approx(MU, rel=0.2)
    assert C0 == pytest.approx(C, rel=0.2)


def test_fit_warm_start():
    sigma = _ramp(0.7, 60)
    f = brush_fx(sigma, MU, C, FZ)
    r = fit_brush(sigma, f, FZ, x0=(0.5, 50000.0))
    assert r.mu == pytest.approx(MU, rel=1e-6)


def test_fit_flags_estimate_on_bound():
    sigma = _ramp(0.7, 60)
    f = brush_fx(sigma, 1.9, C, FZ)
    r = fit_brush(sigma, f, FZ, mu_bounds=(0.05, 1.2))
    assert r.at_bound and not r.valid
    assert r.mu == pytest.approx(1.2)


def test_fit_rejects_the_other_sign_convention():
    sigma = _ramp(0.7, 60)
    with pytest.raises(InputError, match="negated"):
        fit_brush(sigma, -brush_fx(sigma, MU, C, FZ), FZ)


@pytest.mark.parametrize("slip,fx,fz,match", [
    ([0.01, 0.02], [-1.0, -2.0], FZ, "at least 3"),
    ([0.01, 0.02, 0.03], [-1.0, -2.0], FZ, "same length"),
    ([0.01, np.nan, 0.03], [-1.0, -2.0, -3.0], FZ, "finite"),
    ([0.01, 0.02, 0.03], [-1.0, -2.0, -3.0], -5.0, "fz"),
    ([0.0, 0.0, 0.0], [-1.0, -2.0, -3.0], FZ, "zero"),
])
def test_fit_rejects_unusable_data(slip, fx, fz, match):
    with pytest.raises(InputError, match=match):
        fit_brush(slip, fx, fz)
