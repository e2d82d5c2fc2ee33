"""The CRLB of (μ, C) (thesis sec. 3.6.2, Appendix A): analytic checks, Monte Carlo with the
least-squares fit, and the ``canest crlb`` command."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from canest.cli import main
from canest.errors import InputError
from canest.estimators.crlb import Z95, crlb, crlb_table, fisher_information, slip_ramp
from canest.estimators.tyres.brush import brush_fx, slip_at_utilization
from canest.estimators.tyres.brush_fit import fit_brush

MU, C, FZ, VAR = 1.0, 110000.0, 7400.0, 8500.0     # thesis sec. 3.6.2
UTILS = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
SAMPLES = [10, 60, 110, 160, 210, 260, 310, 360, 410, 460]


# --- the slip ramp ---------------------------------------------------------------------------
def test_slip_ramp_starts_at_zero_and_ends_at_max_utilization():
    s = slip_ramp(MU, C, FZ, 0.7, 50)
    assert s.size == 50 and s[0] == 0.0
    assert s[-1] == pytest.approx(float(slip_at_utilization(0.7, MU, C, FZ)))
    np.testing.assert_allclose(np.diff(s), s[-1] / 49)
    # the last force sample is at 70 % of the friction limit
    assert brush_fx(s[-1], MU, C, FZ) == pytest.approx(-0.7 * MU * FZ)


def test_slip_ramp_without_zero_sample():
    s = slip_ramp(MU, C, FZ, 0.7, 50, include_zero=False)
    assert s.size == 50 and s[0] > 0
    np.testing.assert_allclose(s, np.arange(1, 51) * s[-1] / 50)
    # its bound is a little lower (the zero-slip sample carries no information), by O(1/N)
    a = crlb(MU, C, FZ, VAR, 0.7, 50).std_mu
    b = crlb(MU, C, FZ, VAR, 0.7, 50, include_zero=False).std_mu
    assert b < a < 1.05 * b


# --- the Fisher information against Appendix A -----------------------------------------------
def test_fisher_information_matches_appendix_a():
    s = slip_ramp(MU, C, FZ, 0.6, 37)
    # eqs. A.6-A.8 as printed (σ_x >= 0 on the ramp)
    a = C ** 2 * s ** 2 / (3 * MU ** 2 * FZ) - 2 * C ** 3 * s ** 3 / (27 * MU ** 3 * FZ ** 2)
    b = s - 2 * C * s ** 2 / (3 * MU * FZ) + 3 * C ** 2 * s ** 3 / (27 * MU ** 2 * FZ ** 2)
    I_thesis = np.array([[a @ a, a @ b], [a @ b, b @ b]]) / VAR
    np.testing.assert_allclose(fisher_information(s, MU, C, FZ, VAR), I_thesis, rtol=1e-12)
    r = crlb(MU, C, FZ, VAR, 0.6, 37)
    P = np.linalg.inv(I_thesis)
    assert r.std_mu == pytest.approx(math.sqrt(P[0, 0]), rel=1e-9)
    assert r.std_slip_stiffness == pytest.approx(math.sqrt(P[1, 1]), rel=1e-9)
    np.testing.assert_allclose(r.cov, P, rtol=1e-9)


def test_crlb_with_finite_difference_jacobian():
    """The bound from a numerically differentiated model equals the analytic one."""
    s = slip_ramp(MU, C, FZ, 0.5, 80)
    hm, hc = 1e-6, 1e-1
    J = np.column_stack([(brush_fx(s, MU + hm, C, FZ) - brush_fx(s, MU - hm, C, FZ)) / (2 * hm),
                         (brush_fx(s, MU, C + hc, FZ) - brush_fx(s, MU, C - hc, FZ)) / (2 * hc)])
    P = np.linalg.inv(J.T @ J / VAR)
    r = crlb(MU, C, FZ, VAR, 0.5, 80)
    assert r.std_mu == pytest.approx(math.sqrt(P[0, 0]), rel=1e-5)
    assert r.std_slip_stiffness == pytest.approx(math.sqrt(P[1, 1]), rel=1e-5)


# --- trends ----------------------------------------------------------------------------------
def test_std_falls_like_one_over_sqrt_n():
    for u in (0.3, 0.7):
        r1, r4 = crlb(MU, C, FZ, VAR, u, 1000), crlb(MU, C, FZ, VAR, u, 4000)
        assert r4.std_mu / r1.std_mu == pytest.approx(0.5, rel=2e-3)
        assert r4.std_slip_stiffness / r1.std_slip_stiffness == pytest.approx(0.5, rel=2e-3)
    stds = [crlb(MU, C, FZ, VAR, 0.7, n).std_mu for n in SAMPLES]
    assert all(b < a for a, b in zip(stds, stds[1:]))
    # already close at the thesis's sizes: 110 -> 440 samples halves the std within 1 %
    assert crlb(MU, C, FZ, VAR, 0.7, 440).std_mu / crlb(MU, C, FZ, VAR, 0.7, 110).std_mu == \
        pytest.approx(0.5, rel=0.01)


def test_std_falls_with_utilization():
    for n in (10, 110, 460):
        stds = [crlb(MU, C, FZ, VAR, u, n).std_mu for u in UTILS]
        assert all(b < a for a, b in zip(stds, stds[1:]))
        stds_c = [crlb(MU, C, FZ, VAR, u, n).std_slip_stiffness for u in UTILS]
        assert all(b < a for a, b in zip(stds_c, stds_c[1:]))
    # μ is nearly unobservable in the linear region: a 10x lower utilization costs far more
    # than 10x in std
    assert crlb(MU, C, FZ, VAR, 0.05, 460).std_mu > 10 * crlb(MU, C, FZ, VAR, 0.5, 460).std_mu


def test_std_scales_with_noise_std():
    for var_factor in (0.25, 4.0, 100.0):
        a, b = crlb(MU, C, FZ, VAR, 0.6, 160), crlb(MU, C, FZ, VAR * var_factor, 0.6, 160)
        assert b.std_mu == pytest.approx(a.std_mu * math.sqrt(var_factor), rel=1e-12)
        assert b.std_slip_stiffness == pytest.approx(a.std_slip_stiffness * math.sqrt(var_factor),
                                                     rel=1e-12)


def test_relative_bound_depends_only_on_noise_over_friction_limit():
    """F_x = μF_z h(σ/σ_sl): on a ramp defined by utilization, C only stretches the slip axis,
    so std_mu/μ and std_C/C depend on σ/(μF_z), util and N alone."""
    a = crlb(1.0, 110000.0, 7400.0, 8500.0, 0.5, 110)
    b = crlb(1.0, 40000.0, 7400.0, 8500.0, 0.5, 110)                        # other C
    c = crlb(0.5, 70000.0, 14800.0, 8500.0, 0.5, 110)                       # same μF_z
    d = crlb(0.3, 110000.0, 7400.0, 8500.0 * 0.3 ** 2, 0.5, 110)           # noise ∝ μ
    for r in (b, c, d):
        assert r.std_mu / r.mu == pytest.approx(a.std_mu / a.mu, rel=1e-9)
        assert r.std_slip_stiffness / r.slip_stiffness == \
            pytest.approx(a.std_slip_stiffness / a.slip_stiffness, rel=1e-9)


def test_result_dataclass_and_95_interval():
    r = crlb(MU, C, FZ, VAR, 0.7, 360)
    assert r.ci95_mu == pytest.approx(1.96 * r.std_mu, rel=1e-3)
    assert r.ci95_slip_stiffness == pytest.approx(Z95 * r.std_slip_stiffness)
    # thesis: at util 0.7 and 360 samples "within a few hundredths with 95 % certainty"
    assert 0.01 < r.ci95_mu < 0.05
    d = r.as_dict()
    assert d["samples"] == 360 and d["util"] == 0.7 and d["ci95_mu"] == r.ci95_mu
    assert -1 < r.corr < 0          # a larger μ is traded for a smaller C
    assert r.slip_max == pytest.approx(float(slip_at_utilization(0.7, MU, C, FZ)))


def test_crlb_table_rows_and_order():
    rows = crlb_table(MU, C, FZ, VAR, UTILS, SAMPLES)
    assert len(rows) == 60
    assert [(r["samples"], r["util"]) for r in rows] == [(n, u) for n in SAMPLES for u in UTILS]
    for r in rows[::7]:
        ref = crlb(MU, C, FZ, VAR, r["util"], r["samples"])
        assert r["std_mu"] == ref.std_mu and r["std_slip_stiffness"] == ref.std_slip_stiffness
        assert r["ci95_mu"] == pytest.approx(Z95 * r["std_mu"])


@pytest.mark.parametrize("kwargs,match", [
    (dict(util_of_mu=0.0), "util_of_mu"), (dict(util_of_mu=1.0), "util_of_mu"),
    (dict(util_of_mu=-0.2), "util_of_mu"), (dict(util_of_mu=1.5), "util_of_mu"),
    (dict(samples=1), "samples"), (dict(samples=2.5), "samples"),
    (dict(noise_var=-1.0), "noise_var"), (dict(noise_var=0.0), "noise_var"),
    (dict(mu=-1.0), "mu"), (dict(slip_stiffness=0.0), "slip_stiffness"), (dict(fz=-7400), "fz"),
    (dict(mu=float("nan")), "mu"),
])
def test_bad_input_raises_input_error(kwargs, match):
    args = dict(mu=MU, slip_stiffness=C, fz=FZ, noise_var=VAR, util_of_mu=0.5, samples=10)
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        crlb(**args)


# --- Monte Carlo: the least-squares fit against the bound ------------------------------------
def _mc_mu(util, n, runs, seed):
    """μ estimates of ``fit_brush`` on ``runs`` noisy copies of the thesis ramp."""
    rng = np.random.default_rng(seed)
    s = slip_ramp(MU, C, FZ, util, n)
    f = brush_fx(s, MU, C, FZ)
    fits = [fit_brush(s, f + rng.normal(0.0, math.sqrt(VAR), n), FZ) for _ in range(runs)]
    return np.array([r.mu for r in fits]), fits


def _var_and_se(x):
    """Sample variance and its standard error from the sample's own fourth moment (the
    estimates are not exactly Gaussian at low utilization)."""
    d = x - x.mean()
    v = d @ d / (x.size - 1)
    return v, math.sqrt(max(np.mean(d ** 4) - v ** 2, 0.0) / x.size)


@pytest.mark.parametrize("n,util", [(10, 0.8), (60, 0.7), (110, 0.5), (460, 0.4), (110, 0.3),
                                    (460, 0.7)])
def test_fit_variance_is_not_below_the_bound(n, util):
    mu_hat, _ = _mc_mu(util, n, runs=300, seed=1000 + n + int(100 * util))
    v, se = _var_and_se(mu_hat)
    bound = crlb(MU, C, FZ, VAR, util, n).std_mu ** 2
    assert v >= bound - 3 * se, (v / bound, se / bound)


def test_fit_attains_the_bound_for_large_n():
    mu_hat, fits = _mc_mu(0.7, 460, runs=300, seed=7)
    v, se = _var_and_se(mu_hat)
    r = crlb(MU, C, FZ, VAR, 0.7, 460)
    ratio = v / r.std_mu ** 2
    assert abs(ratio - 1) < max(3 * se / r.std_mu ** 2, 0.05) and 0.75 < ratio < 1.3
    assert abs(mu_hat.mean() - MU) < 3 * math.sqrt(v / mu_hat.size)     # unbiased
    # the fit's own covariance (σ̂²(JᵀJ)⁻¹) estimates the bound
    assert np.median([f.std_mu for f in fits]) == pytest.approx(r.std_mu, rel=0.05)


def test_fit_variance_is_above_the_bound_at_low_utilization():
    lo, _ = _mc_mu(0.3, 110, runs=400, seed=21)
    v_lo, _ = _var_and_se(lo)
    ratio_lo = v_lo / crlb(MU, C, FZ, VAR, 0.3, 110).std_mu ** 2
    hi, _ = _mc_mu(0.7, 110, runs=400, seed=22)
    v_hi, _ = _var_and_se(hi)
    ratio_hi = v_hi / crlb(MU, C, FZ, VAR, 0.7, 110).std_mu ** 2
    assert ratio_lo > 1.1
    assert ratio_lo > ratio_hi
    # and the nonlinear estimator is biased there (μ is overestimated: the force curve bends
    # too little for the noise to tell a high μ from the true one)
    assert lo.mean() - MU > 3 * math.sqrt(v_lo / lo.size)


def test_bounded_fit_is_biased_where_the_bound_is_wider_than_the_mu_range():
    """At util 0.3 with 10 samples the CRLB std of μ (~0.8) spans most of the allowed μ range
    (0.05, 2]: estimates pile up on the bounds, the estimator is biased and its variance drops
    below the bound, which holds for unbiased estimators only."""
    mu_hat, fits = _mc_mu(0.3, 10, runs=200, seed=5)
    v, _ = _var_and_se(mu_hat)
    assert crlb(MU, C, FZ, VAR, 0.3, 10).std_mu > 0.5
    assert np.mean([f.at_bound for f in fits]) > 0.1
    assert v < crlb(MU, C, FZ, VAR, 0.3, 10).std_mu ** 2


# --- the command -----------------------------------------------------------------------------
EXAMPLE = ["crlb", "--mu", "1.0", "--slip-stiffness", "110000", "--fz", "7400", "--noise-var",
           "8500", "--util", "0.3,0.4,0.5,0.6,0.7,0.8", "--samples",
           "10,60,110,160,210,260,310,360,410,460"]


def test_cli_json(capsys):
    assert main(EXAMPLE + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["rows"]
    rows = out["rows"]
    assert len(rows) == 60
    for r in rows:
        assert set(r) == {"samples", "util", "std_mu", "std_slip_stiffness"}
        assert isinstance(r["samples"], int)
    assert {(r["samples"], r["util"]) for r in rows} == {(n, u) for n in SAMPLES for u in UTILS}
    cell = next(r for r in rows if r["samples"] == 360 and r["util"] == 0.7)
    ref = crlb(MU, C, FZ, VAR, 0.7, 360)
    assert cell["std_mu"] == pytest.approx(ref.std_mu)
    assert cell["std_slip_stiffness"] == pytest.approx(ref.std_slip_stiffness)


def test_cli_two_samples_is_unbounded_and_json_stays_valid(capsys):
    """With the zero-slip sample, N = 2 leaves one informative sample for two unknowns."""
    assert math.isinf(crlb(MU, C, FZ, VAR, 0.5, 2).std_mu)
    assert math.isfinite(crlb(MU, C, FZ, VAR, 0.5, 3).std_mu)
    assert main(["crlb", "--util", "0.5", "--samples", "2,3", "--json"]) == 0

    def no_constants(name):
        raise AssertionError(f"invalid JSON constant {name}")

    rows = json.loads(capsys.readouterr().out, parse_constant=no_constants)["rows"]
    assert rows[0]["std_mu"] is None and rows[0]["std_slip_stiffness"] is None
    assert rows[1]["std_mu"] > 0


def test_cli_table(capsys):
    assert main(EXAMPLE) == 0
    out = capsys.readouterr().out
    for u in ("0.3", "0.8"):
        assert u in out
    assert "460" in out
    assert f"{crlb(MU, C, FZ, VAR, 0.7, 360).std_mu:.4f}" in out
    assert f"{crlb(MU, C, FZ, VAR, 0.7, 360).ci95_mu:.4f}" in out     # the 95 % table


@pytest.mark.parametrize("extra,match", [
    (["--util", "0.3,1.2"], "--util"), (["--util", "0"], "--util"),
    (["--util", "0.3,abc"], "--util"), (["--util", "0.3,,0.5"], "--util"),
    (["--samples", "1,10"], "--samples"), (["--samples", "10,x"], "--samples"),
    (["--samples", "10.5"], "--samples"), (["--noise-var", "-8500"], "--noise-var"),
    (["--mu", "-1"], "--mu"), (["--fz", "heavy"], "--fz"), (["--slip-stiffness", "0"], "--slip"),
    (["--show", "std_mu,nope"], "--show"),
])
def test_cli_bad_input_exit_2(capsys, extra, match):
    assert main(["crlb", "--json"] + extra) == 2
    err = capsys.readouterr().err
    assert "canest crlb: error:" in err and match in err


def test_cli_help_explains_options_with_units(capsys):
    with pytest.raises(SystemExit) as e:
        main(["crlb", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--mu", "--slip-stiffness", "--fz", "--noise-var", "--util", "--samples",
                "--json"):
        assert opt in out
    for unit in ("N/-", "N^2", "in N", "dimensionless"):
        assert unit in out


def test_console_script_subprocess():
    exe = Path(sys.executable).parent / "canest"
    assert exe.exists(), f"the console script {exe} is not installed"
    p = subprocess.run([str(exe)] + EXAMPLE + ["--json"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)["rows"]
    assert len(rows) == 60
    assert rows[0]["samples"] == 10 and rows[0]["util"] == 0.3
    p = subprocess.run([str(exe), "crlb", "--util", "1.5"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "--util" in p.stderr
