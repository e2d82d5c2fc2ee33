"""The two meanings of "friction utilization" in the CRLB (thesis sec. 3.6.2).

The thesis's utilization is the share of the normal load, |F_x|/F_z, in (0, μ): its μ = 0.3
table has columns 0.1 and 0.2, and at μ ≈ 1.15 "a friction utilization of 0.8 corresponds to
around 70 % of the maximum friction coefficient". ``canest crlb --util`` and
:func:`crlb_at_util` take that one; :func:`crlb` (the planner, the friction estimator) takes the
share of the friction limit, |F_x|/(μF_z).

The reference here is the thesis itself, written out in this file: eq. 3.36 for the force, the
end of the ramp where that force reaches util·F_z (a root of eq. 3.36, not the library's inverse),
a linear ramp k = 0 … N-1 and the Fisher information of eqs. A.6–A.8 as printed.
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from canest.cli import main
from canest.errors import InputError
from canest.estimators.crlb import crlb, crlb_at_util, crlb_table

C, FZ, VAR = 110000.0, 7400.0, 8500.0          # thesis sec. 3.6.2: one axle, noise 8500 N²
UTILS = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8]           # Table 3.1 columns (μ = 1)
UTILS_MU03 = [0.1, 0.2]                          # Table 3.2 columns (μ = 0.3)
SAMPLES = [10, 60, 110, 160, 210, 260, 310, 360, 410, 460]


def eq_3_36(s, mu, c=C, fz=FZ):
    """The brush model, eq. 3.36, for slip 0 <= s <= 3μF_z/C (thesis sign: F_x < 0)."""
    s = np.asarray(s, dtype=float)
    return -c * s + c ** 2 * s * np.abs(s) / (3 * mu * fz) - c ** 3 * s ** 3 / (27 * mu ** 2 * fz ** 2)


def thesis_ramp_end(mu, util, c=C, fz=FZ):
    """The slip at which the eq. 3.36 tyre carries |F_x| = util·F_z (the thesis's utilization)."""
    return brentq(lambda s: float(eq_3_36(s, mu, c, fz)) + util * fz, 0.0, 3.0 * mu * fz / c,
                  xtol=1e-16, rtol=1e-15)


def thesis_std_mu(mu, util, n, c=C, fz=FZ, var=VAR):
    """std of μ at the bound: eqs. A.6–A.8 summed over the linear ramp k = 0 … N-1 from zero slip
    to the slip of |F_x|/F_z = util, then eq. 3.33."""
    s = np.linspace(0.0, thesis_ramp_end(mu, util, c, fz), n)
    a = c ** 2 * s ** 2 / (3 * mu ** 2 * fz) - 2 * c ** 3 * s ** 3 / (27 * mu ** 3 * fz ** 2)
    b = s - 2 * c * s ** 2 / (3 * mu * fz) + 3 * c ** 2 * s ** 3 / (27 * mu ** 2 * fz ** 2)
    info = np.array([[a @ a, a @ b], [a @ b, b @ b]]) / var
    return math.sqrt(np.linalg.inv(info)[0, 0])


# --- the thesis's utilization: |F_x|/F_z -----------------------------------------------------
@pytest.mark.parametrize("util", UTILS_MU03)
@pytest.mark.parametrize("n", SAMPLES)
def test_low_mu_table_is_the_bound_of_a_ramp_to_that_share_of_the_normal_load(util, n):
    """Table 3.2 (μ = 0.3, columns 0.1 and 0.2): the ramp ends where the tyre carries util·F_z,
    i.e. util/μ of its friction limit, and the bound is that of this ramp."""
    r = crlb_at_util(0.3, C, FZ, VAR, util, n)
    assert r.util == util and r.util_of_mu == pytest.approx(util / 0.3, rel=1e-12)
    assert r.slip_max == pytest.approx(thesis_ramp_end(0.3, util), rel=1e-9)
    assert -float(eq_3_36(r.slip_max, 0.3)) == pytest.approx(util * FZ, rel=1e-9)
    assert r.std_mu == pytest.approx(thesis_std_mu(0.3, util, n), rel=1e-9)


def test_low_mu_table_trend():
    """Sec. 3.6.2: "high tyre utilization and a large number of samples should be used" — in the
    μ = 0.3 table the bound falls down every column and from 0.1 to 0.2 in every row."""
    rows = crlb_table(0.3, C, FZ, VAR, UTILS_MU03, SAMPLES)
    grid = np.array([[r["std_mu"] for r in rows if r["util"] == u] for u in UTILS_MU03])
    assert np.all(np.diff(grid, axis=1) < 0)
    assert np.all(grid[1] < grid[0])


@pytest.mark.parametrize("n", [10, 110, 460])
def test_low_mu_reading_matters(n):
    """At μ = 0.3, taking 0.1 or 0.2 as a share of μF_z instead of F_z ends the ramp 1/μ ≈ 3.3
    times lower on the force curve, where μ is barely observable: the bound is 14-22 times wider
    (the factor between the thesis's table and a μ-relative reading of its columns)."""
    for util in UTILS_MU03:
        thesis = thesis_std_mu(0.3, util, n)
        misread = thesis_std_mu(0.3, util * 0.3, n)
        assert 10 * thesis < misread < 25 * thesis
        assert crlb_at_util(0.3, C, FZ, VAR, util, n).std_mu == pytest.approx(thesis, rel=1e-9)
        # the μ-relative entry point with the same number is the other reading
        assert crlb(0.3, C, FZ, VAR, util, n).std_mu == pytest.approx(misread, rel=1e-9)


def test_high_mu_example_utilization_is_seventy_percent_of_mu():
    """Sec. 3.6.2: at μ ≈ 1.15 a utilization of 0.8 "corresponds to around 70 % of the maximum
    friction coefficient", which the thesis compares with utilization 0.7 at 360 samples in
    Table 3.1 (μ = 1): "within a few hundredths with 95 % certainty"."""
    r = crlb_at_util(1.15, C, FZ, VAR, 0.8, 360)
    assert r.util == 0.8
    assert r.util_of_mu == pytest.approx(0.70, abs=0.01)
    assert -float(eq_3_36(r.slip_max, 1.15)) / (1.15 * FZ) == pytest.approx(0.8 / 1.15, rel=1e-9)
    assert r.std_mu == pytest.approx(thesis_std_mu(1.15, 0.8, 360), rel=1e-9)
    table_cell = crlb_at_util(1.0, C, FZ, VAR, 0.7, 360)
    assert table_cell.std_mu == pytest.approx(thesis_std_mu(1.0, 0.7, 360), rel=1e-9)
    assert r.std_mu == pytest.approx(table_cell.std_mu, rel=0.05)
    for cell in (r, table_cell):
        assert 0.01 <= cell.ci95_mu < 0.05                   # "a few hundredths", 95 %
    # the share-of-μ reading (80 % of the limit) would promise a bound a third tighter
    assert crlb(1.15, C, FZ, VAR, 0.8, 360).std_mu < 0.75 * r.std_mu


def test_measured_error_is_far_outside_the_bound():
    """Sec. 3.6.2: the fit to the measured ramp gave μ = 1 against 1.15 from ABS braking — "the
    actual error is much larger" than the CRLB's few hundredths (brush-model and wheel-speed
    errors are not in the bound)."""
    r = crlb_at_util(1.15, C, FZ, VAR, 0.8, 360)
    assert abs(1.0 - 1.15) > 4 * r.ci95_mu


def test_bound_depends_on_the_share_of_the_friction_limit_only():
    """Eq. 3.36 is F_x = μF_z h(Cσ/(3μF_z)): with F_z and the noise fixed, std(μ) depends on
    util/μ and N alone — Table 3.2 at util 0.2 is Table 3.1 at util 2/3, for any C."""
    for n in (10, 160, 460):
        low = crlb_at_util(0.3, C, FZ, VAR, 0.2, n).std_mu
        for mu, c in ((1.0, C), (1.0, 40000.0), (0.6, 80000.0)):
            assert crlb_at_util(mu, c, FZ, VAR, 0.2 / 0.3 * mu, n).std_mu == \
                pytest.approx(low, rel=1e-9)


@pytest.mark.parametrize("n", SAMPLES)
def test_at_mu_one_both_meanings_agree(n):
    """Table 3.1 (μ = 1): |F_x|/F_z and |F_x|/(μF_z) are the same number, and so are the bounds."""
    for u in UTILS:
        a, b = crlb_at_util(1.0, C, FZ, VAR, u, n), crlb(1.0, C, FZ, VAR, u, n)
        assert a == b
        assert a.util == a.util_of_mu == u
        assert a.std_mu == pytest.approx(thesis_std_mu(1.0, u, n), rel=1e-9)


def test_share_of_mu_callers_are_consistent_with_the_thesis_reading():
    for mu in (0.3, 0.8, 1.15):
        for share in (0.5, 0.9):
            a = crlb(mu, C, FZ, VAR, share, 200)
            b = crlb_at_util(mu, C, FZ, VAR, share * mu, 200)
            assert a.util == pytest.approx(share * mu) and a.util_of_mu == share
            assert b.std_mu == pytest.approx(a.std_mu, rel=1e-9)
            assert b.std_slip_stiffness == pytest.approx(a.std_slip_stiffness, rel=1e-9)


@pytest.mark.parametrize("util", [0.3, 0.35, 1.0, 0.0, -0.1, float("nan"), float("inf")])
def test_utilization_at_or_above_mu_is_refused(util):
    with pytest.raises(InputError, match="util"):
        crlb_at_util(0.3, C, FZ, VAR, util, 10)
    with pytest.raises(InputError, match="util"):
        crlb_table(0.3, C, FZ, VAR, [0.1, util], [10])


def test_unreachable_message_names_mu():
    with pytest.raises(InputError, match=r"unreachable.*mu = 0\.3"):
        crlb_at_util(0.3, C, FZ, VAR, 0.3, 10)


def test_table_rows_carry_both():
    rows = crlb_table(0.3, C, FZ, VAR, UTILS_MU03, SAMPLES)
    assert [(r["samples"], r["util"]) for r in rows] == [(n, u) for n in SAMPLES for u in UTILS_MU03]
    for r in rows:
        assert r["util_of_mu"] == pytest.approx(r["util"] / 0.3, rel=1e-12)


# --- the command -----------------------------------------------------------------------------
LOW_MU = ["crlb", "--mu", "0.3", "--slip-stiffness", "110000", "--fz", "7400", "--noise-var",
          "8500", "--util", "0.1,0.2", "--samples", "10,60,460"]


def test_cli_json_keys_and_thesis_utilization(capsys):
    assert main(LOW_MU + ["--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["samples"], r["util"]) for r in rows] == [(n, u) for n in (10, 60, 460)
                                                         for u in (0.1, 0.2)]
    for r in rows:
        assert list(r) == ["samples", "util", "std_mu", "std_slip_stiffness"]
        assert r["std_mu"] == pytest.approx(thesis_std_mu(0.3, r["util"], r["samples"]),
                                            rel=1e-9)


def test_cli_default_utilizations_are_shares_of_mu(capsys):
    assert main(["crlb", "--mu", "0.3", "--samples", "60", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["util"] for r in rows] == pytest.approx([0.3 * u for u in UTILS])
    assert all(r["util"] < 0.3 for r in rows)
    assert main(["crlb", "--samples", "60", "--json"]) == 0      # μ = 1: Table 3.1's columns
    assert [r["util"] for r in json.loads(capsys.readouterr().out)["rows"]] == UTILS


def test_cli_table_shows_both(capsys):
    assert main(LOW_MU) == 0
    out = capsys.readouterr().out
    assert "|F_x|/F_z" in out
    assert "0.2 (0.667)" in out and "0.1 (0.333)" in out


def test_console_script_refuses_unreachable_utilization():
    exe = Path(sys.executable).parent / "canest"
    assert exe.exists(), f"the console script {exe} is not installed"
    p = subprocess.run([str(exe), "crlb", "--mu", "0.3", "--util", "0.1,0.3", "--json"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    err = p.stderr.strip()
    assert len(err.splitlines()) == 1
    assert "--util" in err and "unreachable" in err and "--mu 0.3" in err
    p = subprocess.run([str(exe)] + LOW_MU + ["--json"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    assert {r["util"] for r in json.loads(p.stdout)["rows"]} == {0.1, 0.2}
