"""Per-window tyre fits for the friction estimator: μ, slip stiffness C and a velocity offset.

Albinsson (2015), sec. 3.6.2 and Paper C: during an excitation no wheel rolls freely, so the
velocity estimate is weak exactly when the slip must be known. As in Paper C the longitudinal
velocity is estimated together with the tyre parameters: the slip of each sample is computed from
a free ``v_x[k] = v̂_x[k] + δv`` (``δv`` one fitted offset over the window, the velocity
estimator's error is slowly varying on a 5 s window)::

    κ[k] = (ω R[k] − v_x[k]) / |v_x[k]|              driving slip, positive when driving
    F_x[k] = f(κ[k]; μ, C, F_z[k]) + e[k]            θ = (μ, C, δv)

Two tyre curves ``f``:

- ``"brush"`` — the thesis method, eq. 3.36 (:mod:`canest.estimators.tyres.brush`, thesis sign, so
  ``f = brush_fx(−κ, …)`` here).
- ``"mf"`` — a Magic Formula curve with a shape (:mod:`canest.estimators.tyres.mf`; Pacejka, *Tire
  and Vehicle Dynamics*, eq. 4.49):
  ``f = D sin(c atan(Bκ − E(Bκ − atan Bκ)))`` with ``D = μ F_z`` and ``B = C/(c D)`` so that the
  slope at zero slip is ``C`` and the peak ``μ F_z``. The shape is the vehicle's tyre, not the
  road's (μ scales the peak and the surface the stiffness, the shape stays): its factor ``c`` is
  learned across well-excited windows (:func:`fit_shape`, ``E`` held at its prior: below the
  peak ``c`` and ``E`` are not separable, one shape factor is) and kept with the learned
  parameters. The brush curve fixes the shape (its force is flat at the peak, the real tyre's
  peak is rounder), which is why the brush fit overestimates μ when the data stop below the peak.

The parameter covariance is ``σ̂² (JᵀJ)⁻¹`` from the solver's Jacobian (``scipy.optimize.
least_squares``), ``σ̂² = RSS/(N − p)``, multiplied by the residuals' autocorrelation factor
``(1 + ρ₁)/(1 − ρ₁)`` (an AR(1) reading of the residuals: model error and filtered signals make
neighbouring residuals alike, and N correlated samples carry fewer than N samples' information).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .tyres.brush import brush_fx
from .tyres.mf import mf_fx

__all__ = ["WindowFit", "fit_window", "fit_shape", "DEFAULT_SHAPE", "MU_BOUNDS"]

MU_BOUNDS = (0.05, 2.0)
#: prior tyre shape (c, E) of the "mf" curve before any excitation taught the vehicle's own:
#: a generic passenger-car tyre (Pacejka's examples have c ≈ 1.4–1.7, E between −1 and 0.5)
DEFAULT_SHAPE = (1.5, 0.0)
SHAPE_BOUNDS = ((1.05, 1.95), (-2.0, 0.9))


def _curve(model: str, kappa, mu, C, fz, shape):
    if model == "brush":
        return brush_fx(-np.asarray(kappa, dtype=float), mu, C, fz)
    return mf_fx(kappa, mu, C, fz, shape[0], shape[1])


@dataclass(frozen=True)
class WindowFit:
    """One window's fit. ``cov`` order (μ, C, δv, δb [, c]); μ (-), C (N/-), δv (m/s)."""

    model: str
    mu: float
    slip_stiffness: float
    dv: float
    cov: np.ndarray = field(repr=False)
    std_mu: float
    std_slip_stiffness: float
    std_dv: float
    noise_var: float      # σ̂² = RSS/(N − p) (N²)
    rho: float            # lag-1 autocorrelation of the residuals
    n: int
    max_utilization: float   # max |F_x|/(μ̂ F_z) of the data
    max_slip: float          # max κ at the fitted v_x
    success: bool
    at_bound: bool
    shape: tuple = (math.nan, math.nan)
    shape_std: tuple = (math.nan, math.nan)
    rss: float = math.nan    # Σ residual² of the force rows (N²), the priors' rows left out

    @property
    def valid(self) -> bool:
        return (self.success and not self.at_bound and math.isfinite(self.std_mu)
                and math.isfinite(self.std_slip_stiffness))


def _initial(kappa, fx, fz):
    """Start values: C from the low-slip slope, μ a little above the largest utilization."""
    fzm = float(np.mean(fz))
    umax = float(np.max(np.abs(fx))) / fzm
    small = np.abs(fx) < 0.3 * umax * fzm
    if np.count_nonzero(small) >= 5 and np.any(kappa[small] != 0):
        k, f = kappa[small], fx[small]
        C0 = float(k @ f / (k @ k))
    else:
        C0 = 15.0 * fzm
    if not (math.isfinite(C0) and C0 > 2.0 * fzm):
        C0 = 15.0 * fzm
    return min(max(1.1 * umax, 0.1), 1.9), min(C0, 60.0 * fzm)


def _cov(J: np.ndarray, var: float) -> np.ndarray:
    A = J.T @ J
    try:
        cov = np.linalg.inv(A) * var
    except np.linalg.LinAlgError:
        return np.full(A.shape, np.inf)
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
        return np.full(A.shape, np.inf)
    return cov


def _rho(res: np.ndarray) -> float:
    r = res - res.mean()
    d = float(r @ r)
    if d <= 0.0 or r.size < 4:
        return 0.0
    return float(np.clip((r[1:] @ r[:-1]) / d, 0.0, 0.95))


def _window_arrays(omega_r, v_ref, fx, fz, t_rel, drift_shape):
    """The window's samples as float arrays (ω R, v_ref, F_x mirrored to positive, F_z, the
    drift's time course) and the mirror's sign; ``ValueError`` for fewer than 8 samples or
    non-finite data."""
    wr = np.asarray(omega_r, float)
    vr = np.asarray(v_ref, float)
    f = np.asarray(fx, float)
    fzv = np.broadcast_to(np.asarray(fz, float), f.shape).astype(float)
    tr = np.zeros_like(f) if t_rel is None else np.asarray(t_rel, float)
    if drift_shape is not None:
        tr = np.broadcast_to(np.asarray(drift_shape, float), f.shape)
    if wr.size < 8 or not (np.all(np.isfinite(wr)) and np.all(np.isfinite(vr))
                           and np.all(np.isfinite(f)) and np.all(np.isfinite(fzv))
                           and np.all(np.isfinite(tr))) or np.any(np.abs(vr) < 1.0):
        raise ValueError("fit_window: need at least 8 finite samples at |v_x| >= 1 m/s")
    sgn = 1.0 if float(np.sum(f)) >= 0.0 else -1.0     # braking windows: mirror (odd curve)
    return wr, vr, sgn * f, fzv, tr, sgn


def fit_window(omega_r, v_ref, fx, fz, model: str = "brush", shape=DEFAULT_SHAPE,
               t_rel=None, dv_prior_std: float = 0.05, db_prior_std: float = 0.0,
               fit_dv: bool = True, fit_shape_too: bool = False,
               mu_bounds=MU_BOUNDS, drift_shape=None) -> WindowFit:
    """Fit (μ, C, δv, δb) — and the shape factor c with ``fit_shape_too`` — to one window.

    ``omega_r``: the axle's mean wheel ground speed ω R (m/s) per sample; ``v_ref``: the velocity
    through the window (m/s; the friction estimator passes the velocity estimate at the window's
    start plus the integrated accelerometer, which does not depend on the slipping wheels);
    ``fx``: the axle's tyre force (N, positive driving); ``fz``: its load (N); ``t_rel``: time
    since the window's start (s). The velocity is ``v_ref + δv + δb t_rel``: an offset (prior
    std ``dv_prior_std``, m/s) and an accelerometer-bias drift (prior std ``db_prior_std``,
    m/s²; 0, the default, holds it at 0: the accelerometer integrated over a few seconds drifts
    by about 0.01 m/s, and a drift trades against C), both as Gaussian priors (pseudo-measurements weighted by the force noise std, which is
    taken from the sample-to-sample differences, i.e. independent of the model's fit). Without
    the priors a drift and C are not separable in the linear region (both make κ ∝ t).
    ``drift_shape``: the drift's time course instead of ``t_rel`` (per sample; the friction
    estimator passes ``g t²/2`` for a pitch gyro's offset error δq, rad/s, integrated into the
    grade and the velocity — then ``db_prior_std`` is that offset's std).
    ``fit_dv=False``: the velocity is taken as exact (truth-fed reference fits).
    Raises ``ValueError`` for fewer than 8 samples or non-finite data.
    """
    from scipy.optimize import least_squares  # here: a replay without a window does not load it

    wr, vr, f, fzv, tr, sgn = _window_arrays(omega_r, v_ref, fx, fz, t_rel, drift_shape)
    kap0 = sgn * (wr - vr) / np.abs(vr)
    mu0, C0 = _initial(kap0, f, fzv)
    # force noise from the differences (white noise: var(Δf) = 2σ²); floor 5 N
    sig_f = max(float(np.std(np.diff(f))) / math.sqrt(2.0), 5.0)
    n_v = 2 if fit_dv else 0
    x0 = [mu0, 1.0] + [0.0] * n_v
    lo = [mu_bounds[0], 0.05] + [-np.inf] * n_v
    hi = [mu_bounds[1], 20.0] + [np.inf] * n_v
    if fit_shape_too:
        x0 += [shape[0]]
        lo += [SHAPE_BOUNDS[0][0]]
        hi += [SHAPE_BOUNDS[0][1]]
    x0 = np.clip(x0, np.array(lo) + 1e-8, np.array(hi) - 1e-8)
    i_sh = 2 + n_v

    def kappa(p):
        v = vr + (p[2] + p[3] * tr if fit_dv else 0.0)
        return sgn * (wr - v) / np.abs(v)

    def residual(p):
        sh = (p[i_sh], shape[1]) if fit_shape_too else shape
        r = _curve(model, kappa(p), p[0], p[1] * C0, fzv, sh) - f
        if fit_dv:
            r = np.concatenate([r, [sig_f * p[2] / dv_prior_std,
                                    sig_f * p[3] / db_prior_std if db_prior_std > 0 else 1e3 * sig_f * p[3]]])
        return r

    if fit_dv:
        # the priors weigh against the residual scale of a first fit at δv = δb = 0 (model error
        # included), so that a prior std means what it says next to N correlated residuals
        fixed = least_squares(lambda q: residual(np.concatenate([q[:2], [0.0, 0.0], q[2:]]))[:-2],
                              np.concatenate([x0[:2], x0[4:]]),
                              bounds=(np.concatenate([lo[:2], lo[4:]]), np.concatenate([hi[:2], hi[4:]])),
                              method="trf", x_scale="jac")
        r0 = fixed.fun
        sig_f = max(sig_f, math.sqrt(float(r0 @ r0) / max(f.size - 2, 1))
                    * math.sqrt((1.0 + _rho(r0)) / (1.0 - _rho(r0))))
        x0 = np.concatenate([fixed.x[:2], x0[2:4], fixed.x[2:]])
    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale="jac")
    p = sol.x
    n = f.size
    res = sol.fun[:n]
    var = max(float(res @ res) / max(n - 2, 1), sig_f ** 2)
    rho = _rho(res)
    J = sol.jac.copy()
    J[:, 1] /= C0                                    # per unit C (N/-)
    # the residual rows scaled by the inflated variance, the prior rows as they are (σ_f units)
    infl = (1.0 + rho) / (1.0 - rho)
    w = np.ones(J.shape[0])
    w[:n] = sig_f / math.sqrt(var * infl)
    cov = _cov(J * w[:, None], sig_f ** 2)
    mu_hat, C_hat = float(p[0]), float(p[1] * C0)
    sd = np.sqrt(np.abs(np.diag(cov)))
    eps = 1e-4
    at_bound = bool(p[0] <= lo[0] + eps or p[0] >= hi[0] - eps or p[1] <= lo[1] + eps
                    or p[1] >= hi[1] - eps)
    sh = (float(p[i_sh]), float(shape[1])) if fit_shape_too else tuple(float(s) for s in shape)
    sh_sd = (float(sd[i_sh]), 0.0) if fit_shape_too else (math.nan, math.nan)
    if fit_shape_too:
        at_bound = at_bound or not (lo[i_sh] + 0.01 < p[i_sh] < hi[i_sh] - 0.01)
    k = kappa(p)
    return WindowFit(model=model, mu=mu_hat, slip_stiffness=C_hat,
                     dv=float(p[2]) if fit_dv else 0.0, cov=cov,
                     std_mu=float(sd[0]), std_slip_stiffness=float(sd[1]),
                     std_dv=float(sd[2]) if fit_dv else 0.0, noise_var=var, rho=rho, n=n,
                     max_utilization=float(np.max(f / fzv)) / mu_hat,
                     max_slip=float(np.max(k)), success=bool(sol.status > 0),
                     at_bound=at_bound, shape=sh, shape_std=sh_sd, rss=float(res @ res))


def fit_shape(omega_r, v_ref, fx, fz, shape0=DEFAULT_SHAPE, **kw) -> WindowFit:
    """The shape factor c (E held at ``shape0[1]``) from one well-excited window, fitted with
    μ, C and the velocity: ``shape``/``shape_std`` of the result (E's std 0: it is held)."""
    return fit_window(omega_r, v_ref, fx, fz, model="mf", shape=shape0, fit_shape_too=True, **kw)


def shape_spread(best: WindowFit, others: list[WindowFit]) -> tuple[float, float, list[float]]:
    """The spread of μ and C over tyre shapes the data cannot tell apart: ``(σ_μ, σ_C, w)``.

    ``best`` is the fit with the shape used, ``others`` the same window fitted with the other
    shapes of the prior (c and E one std away). Each shape is weighed by its likelihood relative
    to the best one under the thesis's Gaussian noise model (eq. 3.35), with the residual
    variance of ``best`` and its AR(1) factor (correlated residuals carry fewer samples'
    information): ``w = exp(−(RSS − RSS_best) / (2 σ̂² (1 + ρ)/(1 − ρ)))``, at most 1. Where the
    data stop far below the peak all shapes fit alike (w ≈ 1) and μ spreads as far as the
    shapes do; near the peak the wrong shapes fit worse and drop out. The result is the
    weighted RMS distance of the shapes' μ (C) from ``best``'s."""
    n = max(best.n - 2, 1)
    var = best.rss / n if math.isfinite(best.rss) and best.rss > 0 else best.noise_var
    infl = (1.0 + best.rho) / (1.0 - best.rho)
    ws, dmu, dc = [1.0], [0.0], [0.0]
    for f in others:
        if not (f.success and math.isfinite(f.mu) and math.isfinite(f.rss)):
            continue
        ws.append(math.exp(-max(f.rss - best.rss, 0.0) / (2.0 * var * infl)))
        dmu.append(f.mu - best.mu)
        dc.append(f.slip_stiffness - best.slip_stiffness)
    w = np.array(ws)
    s_mu = math.sqrt(float(w @ np.square(dmu)) / float(w.sum()))
    s_c = math.sqrt(float(w @ np.square(dc)) / float(w.sum()))
    return s_mu, s_c, ws[1:]


def shape_grid(shape, c_std: float, e_std: float) -> list[tuple[float, float]]:
    """The four shapes (c ± c_std, E ± e_std) around ``shape``, inside ``SHAPE_BOUNDS``."""
    (c_lo, c_hi), (e_lo, e_hi) = SHAPE_BOUNDS
    return [(min(max(shape[0] + dc, c_lo), c_hi), min(max(shape[1] + de, e_lo), e_hi))
            for dc in (-c_std, c_std) for de in (-e_std, e_std)]
