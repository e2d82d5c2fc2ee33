"""The honesty contract's figures (benchmarks/honesty.py) on small hand-computed arrays."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import honesty_report  # noqa: E402
from honesty import checkpoint_indices, pooled, score, score_windows  # noqa: E402


def test_series_coverage_rmse_and_valid_share():
    t = 1000.0 + np.arange(10.0)
    err = np.array([0.0, 1.0, 2.0, 3.0, 5.0, -1.0, -2.5, 10.0, 1000.0, -1000.0])
    truth = np.full(10, 0.0)
    valid = np.array([True] * 8 + [False] * 2)     # the wild last two are invalid: not counted
    s = score(t, truth + err, np.ones(10), valid, truth)
    assert s.n_valid == 8 and s.n_cov == 8
    assert s.valid_share == pytest.approx(0.8)
    assert s.cov2 == pytest.approx(4 / 8)          # 0, 1, 2 (on the boundary: inside), -1
    assert s.cov4 == pytest.approx(6 / 8)          # and 3, -2.5
    assert s.rmse == pytest.approx(math.sqrt(146.25 / 8))
    assert math.isnan(s.nrmse)                     # RMS truth 0
    assert s.std_ratio == pytest.approx(1 / math.sqrt(146.25 / 8))
    assert s.t_first_valid_s == [0.0]


def test_nrmse_normalises_by_the_rms_of_the_truth_on_valid_samples():
    t = np.arange(3.0)
    truth = np.array([3.0, 4.0, 100.0])
    value = np.array([4.0, 3.0, 0.0])
    s = score(t, value, np.full(3, 0.5), np.array([True, True, False]), truth)
    assert s.rmse == pytest.approx(1.0)
    assert s.nrmse == pytest.approx(1.0 / math.sqrt(12.5))
    assert s.cov2 == 1.0 and s.cov4 == 1.0       # |±1| with σ = 0.5 is 2σ: on the boundary, inside


def test_checkpoints_every_30_s_after_the_first_valid_sample():
    t = 1000.0 + 0.1 * np.arange(1001)            # 100 s at 10 Hz
    valid = np.ones(1001, bool)
    valid[:73] = False                             # first valid at 7.3 s
    assert list(checkpoint_indices(t, valid)) == [73, 373, 673, 973]
    valid[350:401] = False                         # invalid at 37.3 s: that checkpoint is dropped
    assert list(checkpoint_indices(t, valid)) == [73, 673, 973]
    assert len(checkpoint_indices(t, np.zeros(1001, bool))) == 0


def test_parameter_coverage_counts_only_checkpoints():
    t = 1000.0 + 0.1 * np.arange(1001)
    valid = np.ones(1001, bool)
    valid[:73] = False
    valid[350:401] = False
    truth = np.full(1001, 10.0)
    value = truth + 100.0                          # far off between checkpoints
    value[73], value[673], value[973] = 10.5, 13.0, 15.0
    s = score(t, value, np.ones(1001), valid, truth, parameter=True)
    assert s.n_cov == 3
    assert s.cov2 == pytest.approx(1 / 3)
    assert s.cov4 == pytest.approx(2 / 3)
    assert s.t_first_valid_s == [pytest.approx(7.3)]
    assert s.valid_share == pytest.approx((1001 - 73 - 51) / 1001)
    # the RMSE is over every valid tick, not the checkpoints
    assert s.rmse > 90.0
    series = score(t, value, np.ones(1001), valid, truth)
    assert series.n_cov == 1001 - 73 - 51 and series.cov2 < 0.01


def test_pooling_adds_samples_not_ratios():
    t = np.arange(10.0)
    truth = np.full(10, 10.0)
    a = score(t, truth + 1.0, np.ones(10), np.ones(10, bool), truth)     # all within 2σ
    b = score(t, truth + 3.0, np.ones(10), np.ones(10, bool), truth)     # none within 2σ
    c = score(t, truth, np.ones(10), np.zeros(10, bool), truth)          # never valid
    p = pooled([a, b, c])
    assert p.drives == 3 and p.drives_never_valid == 1
    assert p.cov2 == pytest.approx(0.5)
    assert p.cov4 == pytest.approx(1.0)
    assert p.nrmse == pytest.approx(math.sqrt(5.0) / 10.0)             # not (0.1 + 0.3) / 2
    assert p.valid_share == pytest.approx(20 / 30)


def test_selection_zero_and_nonfinite_std():
    t = np.arange(6.0)
    truth = np.array([0.0, 1.0, 2.0, 6.0, 7.0, 8.0])
    value = truth + np.array([0.0, 0.1, 0.0, 9.0, 9.0, 9.0])
    std = np.array([0.0, 0.0, np.nan, 1.0, 1.0, 1.0])
    s = score(t, value, std, np.ones(6, bool), truth, select=truth < 5.0)
    assert s.n == 3 and s.n_valid == 3
    assert s.n_bad == 1                              # NaN std: outside, not in the RMSE
    assert s.n_in2 == 1 and s.n_cov == 3             # std 0 covers only the exact value
    assert s.rmse == pytest.approx(math.sqrt(0.01 / 2))


def test_windows_and_verdicts():
    w = score_windows([(1.0, 0.02, 1.03, True), (0.9, 0.01, 1.0, True), (None, None, 1.0, False)])
    assert (w.n, w.n_valid, w.n_cov, w.n_in2, w.n_in4) == (3, 2, 2, 1, 1)
    t = np.arange(100.0)
    truth = np.full(100, 100.0)
    value = truth + np.where(np.arange(100) < 95, 1.0, 3.0)   # 95 % within 2σ, all within 4σ
    s = score(t, value, np.ones(100), np.ones(100, bool), truth)
    assert honesty_report.verdict(s, ("nrmse", 0.05))[0] == "PASS"
    v, why = honesty_report.verdict(s, ("nrmse", 0.01))        # NRMSE ≈ 1.1 %
    assert v == "FAIL" and any("NRMSE" in x for x in why)
    wide = score(t, value, np.full(100, 10.0), np.ones(100, bool), truth)
    v, why = honesty_report.verdict(wide, ("nrmse", 0.01))
    assert any("std/RMSE" in x for x in why)
    never = score(t, value, np.ones(100), np.zeros(100, bool), truth)
    assert honesty_report.verdict(never, None) == ("FAIL", ["never valid"])
    v, why = honesty_report.verdict(s, None, (15, 16), "l_f seatbelt")     # one checkpoint farther
    assert v == "FAIL" and why == ["1 of 16 checkpoints farther than nominal"]
    assert honesty_report.verdict(s, None, (16, 16), "l_f seatbelt") == ("PASS", [])
