"""The honesty contract's figures for one estimate against its truth (pure NumPy).

An estimate is a per-tick series ``(value, std, valid)``; its truth is a series on the same ticks.
Over the samples flagged valid:

- **RMSE** and **NRMSE** = RMSE / RMS of the truth (a stop flagged invalid does not count, one
  flagged valid does);
- **coverage**: the share of scored samples with ``|value - truth| <= k * std`` for k = 2 and 4
  (the contract: >= 90 % within 2σ, >= 99 % within 4σ). A time series (v_x, forces) scores every
  valid sample; a parameter (mass, f_r, C_dA, l_f, I_z, brake gains) scores checkpoints every
  30 s from its first valid sample on (the first valid sample is the first checkpoint; a
  checkpoint where the estimate is invalid is not scored);
- **valid share** (valid samples / samples), **time to first valid** (from the first sample);
- **std ratio** = RMS std / RMSE over the valid samples (honest is not wide: about 0.5–2).

A valid sample whose value or std is not finite (or whose std is negative) counts as outside
both bands and is left out of the RMSE; ``n_bad`` counts them. A std of 0 covers only an exact
value. :class:`Score` holds sums, so the
scores of several drives pool by adding them (:func:`pooled`): pooled coverage counts every scored
sample of every drive, pooled NRMSE is the pooled RMS error over the pooled RMS truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

CHECKPOINT_S = 30.0


def checkpoint_indices(t, valid, every_s: float = CHECKPOINT_S) -> np.ndarray:
    """Indices of the checkpoints of a parameter: the first tick at or after ``t_first + k·every_s``
    (k = 0, 1, ...; ``t_first`` the first valid tick), kept where the estimate is valid there."""
    t = np.asarray(t, float)
    valid = np.asarray(valid, bool)
    if not valid.any():
        return np.zeros(0, int)
    t_first = t[int(np.argmax(valid))]
    marks = np.arange(t_first, t[-1] + 1e-9, every_s)
    idx = np.unique(np.searchsorted(t, marks - 1e-9, side="left"))
    idx = idx[idx < len(t)]
    return idx[valid[idx]]


@dataclass
class Score:
    """Sums over one or more drives; the figures are properties."""
    n: int = 0              # samples considered (the selection)
    n_valid: int = 0        # of them flagged valid
    n_err: int = 0          # valid samples with a finite error (in the RMSE)
    n_bad: int = 0          # valid samples with a non-finite value or std
    sum_e2: float = 0.0
    sum_t2: float = 0.0
    sum_s2: float = 0.0
    n_cov: int = 0          # scored for coverage (valid samples, or valid checkpoints)
    n_in2: int = 0
    n_in4: int = 0
    drives: int = 0
    drives_never_valid: int = 0
    t_first_valid_s: list = field(default_factory=list)   # per drive that became valid

    @property
    def rmse(self) -> float:
        return math.sqrt(self.sum_e2 / self.n_err) if self.n_err else math.nan

    @property
    def rms_truth(self) -> float:
        return math.sqrt(self.sum_t2 / self.n_err) if self.n_err else math.nan

    @property
    def nrmse(self) -> float:
        rt = self.rms_truth
        return self.rmse / rt if self.n_err and rt > 0 else math.nan

    @property
    def rms_std(self) -> float:
        return math.sqrt(self.sum_s2 / self.n_err) if self.n_err else math.nan

    @property
    def std_ratio(self) -> float:
        r = self.rmse
        return self.rms_std / r if self.n_err and r > 0 else math.nan

    @property
    def cov2(self) -> float:
        return self.n_in2 / self.n_cov if self.n_cov else math.nan

    @property
    def cov4(self) -> float:
        return self.n_in4 / self.n_cov if self.n_cov else math.nan

    @property
    def valid_share(self) -> float:
        return self.n_valid / self.n if self.n else math.nan

    @property
    def t_first_valid_max_s(self) -> float:
        return max(self.t_first_valid_s) if self.t_first_valid_s else math.nan

    def __add__(self, other: "Score") -> "Score":
        out = Score()
        for f in fields(Score):
            setattr(out, f.name, getattr(self, f.name) + getattr(other, f.name))
        return out


def pooled(scores) -> Score:
    out = Score()
    for s in scores:
        out = out + s
    return out


def _inside(err, std, k: float) -> np.ndarray:
    ok = np.isfinite(err) & np.isfinite(std) & (std >= 0)
    return ok & (np.abs(np.where(ok, err, 0.0)) <= k * np.where(ok, std, 0.0))


def score(t, value, std, valid, truth, parameter: bool = False, select=None,
          every_s: float = CHECKPOINT_S) -> Score:
    """The contract's sums for one drive. ``parameter`` scores coverage at checkpoints
    (:func:`checkpoint_indices`) instead of every valid sample; ``select`` (a mask) restricts
    every figure to those samples (e.g. v_x below 5 m/s)."""
    t = np.asarray(t, float)
    value, std, truth = (np.asarray(x, float) for x in (value, std, truth))
    valid = np.asarray(valid, bool)
    sel = np.ones(len(t), bool) if select is None else np.asarray(select, bool)
    s = Score(drives=1)
    s.n = int(sel.sum())
    v = valid & sel
    s.n_valid = int(v.sum())
    if s.n_valid == 0:
        s.drives_never_valid = 1
        return s
    s.t_first_valid_s = [float(t[int(np.argmax(v))] - t[0])]
    err = value - truth
    good = v & np.isfinite(err) & np.isfinite(std) & (std >= 0)
    s.n_err = int(good.sum())
    s.n_bad = s.n_valid - s.n_err
    s.sum_e2 = float(np.sum(err[good] ** 2))
    s.sum_t2 = float(np.sum(truth[good] ** 2))
    s.sum_s2 = float(np.sum(std[good] ** 2))
    ks = checkpoint_indices(t, v, every_s) if parameter else np.flatnonzero(v)
    s.n_cov = int(len(ks))
    s.n_in2 = int(_inside(err[ks], std[ks], 2.0).sum())
    s.n_in4 = int(_inside(err[ks], std[ks], 4.0).sum())
    return s


def score_windows(windows) -> Score:
    """The contract over windows (μ of the friction estimator): each valid window
    ``(value, std, truth)`` is one scored sample; ``windows`` holds every window, valid or not,
    as ``(value, std, truth, valid)``."""
    s = Score(drives=1)
    for value, std, truth, valid in windows:
        s.n += 1
        if not valid:
            continue
        s.n_valid += 1
        e = (value if value is not None else math.nan) - truth
        sd = std if std is not None else math.nan
        s.n_cov += 1
        if math.isfinite(e) and math.isfinite(sd) and sd >= 0:
            s.n_err += 1
            s.sum_e2 += e * e
            s.sum_t2 += truth * truth
            s.sum_s2 += sd * sd
            s.n_in2 += abs(e) <= 2 * sd
            s.n_in4 += abs(e) <= 4 * sd
        else:
            s.n_bad += 1
    if s.n_valid == 0:
        s.drives_never_valid = 1
    return s
