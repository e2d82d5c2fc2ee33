"""Nonlinear least-squares fit of the brush model (μ, C) to force-vs-slip samples.

The estimator of Albinsson (2015), sec. 3.6.2 / Paper C: "an offline nonlinear least squares
method with the force as the measurement" on the brush model of eq. 3.36
(:mod:`canest.estimators.tyres.brush`). With white Gaussian force noise (eq. 3.35) this is the maximum
likelihood estimator, the one whose variance :mod:`canest.estimators.crlb` bounds.

:func:`fit_brush` is meant to be called per excitation window by the friction estimator: it takes
plain arrays, never raises on a poorly excited window (it says so in the result: large std,
``at_bound``) and raises :class:`canest.errors.InputError` only for data it cannot use at all.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.optimize import least_squares

from ...errors import InputError
from .brush import brush_fx, brush_jacobian

__all__ = ["BrushFit", "fit_brush", "initial_guess"]

MU_BOUNDS = (0.05, 2.0)


@dataclass(frozen=True)
class BrushFit:
    """Result of :func:`fit_brush`. Order of ``cov``: (μ, C). Units: μ (-), C (N/-), N²."""

    mu: float
    slip_stiffness: float
    cov: np.ndarray = field(repr=False)
    std_mu: float
    std_slip_stiffness: float
    noise_var: float            # σ² used for cov: given, or RSS/(N-2)
    noise_var_estimated: bool   # True when noise_var came from the residuals
    rss: float                  # Σ residual² at the estimate (N²)
    n: int                      # samples used
    success: bool               # least_squares converged
    at_bound: bool              # μ (or C) ended on a bound: cov/std are not meaningful
    nfev: int
    message: str = ""

    @property
    def valid(self) -> bool:
        """Converged, inside the bounds, with a finite std of μ."""
        return self.success and not self.at_bound and math.isfinite(self.std_mu)

    def as_dict(self) -> dict:
        return {"mu": self.mu, "slip_stiffness": self.slip_stiffness, "std_mu": self.std_mu,
                "std_slip_stiffness": self.std_slip_stiffness, "noise_var": self.noise_var,
                "noise_var_estimated": self.noise_var_estimated, "rss": self.rss, "n": self.n,
                "success": self.success, "at_bound": self.at_bound, "valid": self.valid,
                "nfev": self.nfev, "message": self.message}


def _as_data(slip, fx, fz):
    sigma_x = np.asarray(slip, dtype=float).ravel()
    f = np.asarray(fx, dtype=float).ravel()
    if sigma_x.shape != f.shape:
        raise InputError(f"fit_brush: slip and fx must have the same length, got "
                         f"{sigma_x.size} and {f.size}")
    if sigma_x.size < 3:
        raise InputError(f"fit_brush: need at least 3 samples to fit μ and C, got {sigma_x.size}")
    if not (np.all(np.isfinite(sigma_x)) and np.all(np.isfinite(f))):
        raise InputError("fit_brush: slip and fx must be finite (drop NaN/inf samples first)")
    try:
        fz = float(fz)
    except (TypeError, ValueError):
        raise InputError(f"fit_brush: fz must be a number (N), got {fz!r}") from None
    if not (math.isfinite(fz) and fz > 0.0):
        raise InputError(f"fit_brush: vertical load fz must be > 0 N, got {fz!r}")
    if not np.any(sigma_x != 0.0):
        raise InputError("fit_brush: all slip ratios are zero; nothing to fit")
    return sigma_x, f, fz


def initial_guess(slip, fx, fz, mu_bounds=MU_BOUNDS, n_grid: int = 64) -> tuple[float, float]:
    """Start values (μ₀, C₀) by a grid over the sliding slip ``σ_sl = 3μF_z/C``.

    For a fixed ``σ_sl``, eq. 3.36 is linear in μ: ``F_x = -μ F_z g(σ_x/σ_sl)`` with
    ``g(r) = sgn(r)(1 - (1 - min(|r|, 1))³)``, so μ has a closed-form least-squares value (clipped
    to ``mu_bounds``). The ``σ_sl`` with the smallest residual (log grid from 1/50 to 1000 times
    the largest |σ_x|) gives (μ₀, C₀ = 3μ₀F_z/σ_sl). Unlike "C from the initial slope, μ from the
    peak force" this does not assume the data reach the peak or start in the linear region.
    """
    sigma_x, f, fz = _as_data(slip, fx, fz)
    smax = float(np.max(np.abs(sigma_x)))
    s_sl = smax * np.logspace(math.log10(0.02), 3.0, n_grid)
    r = np.minimum(np.abs(sigma_x)[None, :] / s_sl[:, None], 1.0)
    g = np.sign(sigma_x)[None, :] * (1.0 - (1.0 - r) ** 3)
    gg = np.einsum("ij,ij->i", g, g)
    mu = -(g @ f) / (fz * gg)
    mu = np.clip(mu, mu_bounds[0], mu_bounds[1])
    res = f[None, :] + mu[:, None] * fz * g
    i = int(np.argmin(np.einsum("ij,ij->i", res, res)))
    return float(mu[i]), float(3.0 * mu[i] * fz / s_sl[i])


def _covariance(J: np.ndarray, noise_var: float, scale: np.ndarray) -> np.ndarray:
    """``σ² (JᵀJ)⁻¹``, inverted for relative parameters (μ ~ 1, C ~ 1e5) and scaled back."""
    Js = J * scale
    A = Js.T @ Js
    det = A[0, 0] * A[1, 1] - A[0, 1] ** 2
    if not (det > 1e-12 * A[0, 0] * A[1, 1]):
        return np.full((2, 2), np.inf)
    inv = np.array([[A[1, 1], -A[0, 1]], [-A[0, 1], A[0, 0]]]) / det
    return noise_var * inv * np.outer(scale, scale)


def fit_brush(slip, fx, fz: float, noise_var: Optional[float] = None,
              mu_bounds: tuple[float, float] = MU_BOUNDS,
              x0: Optional[tuple[float, float]] = None) -> BrushFit:
    """Fit μ and C of eq. 3.36 to samples ``(σ_x[k], F_x[k])`` by nonlinear least squares.

    Minimizes ``Σ_k (F_x[k] - F_x(σ_x[k]; μ, C))²`` with ``scipy.optimize.least_squares``
    (trust-region reflective, analytic Jacobian from
    :func:`~canest.estimators.tyres.brush.brush_partials`), bounds ``μ ∈ mu_bounds`` (default
    (0.05, 2]) and ``C > 0``.

    Parameters
    ----------
    slip : array_like
        Slip ratios σ_x (-), thesis sign: positive slip ↔ negative force. For data with force
        = +C·slip at small slip, pass ``-slip``.
    fx : array_like
        Measured longitudinal forces F_x (N).
    fz : float
        Vertical load F_z (N), assumed constant over the window.
    noise_var : float, optional
        Known force-noise variance σ² (N²). Default: ``σ̂² = RSS/(N - 2)`` from the residuals.
    mu_bounds : (float, float)
        Bounds of μ (-).
    x0 : (μ, C), optional
        Start values (e.g. the previous window's estimate). Default: :func:`initial_guess`.

    Returns
    -------
    BrushFit
        Estimates, ``cov = σ² (JᵀJ)⁻¹`` (J at the estimate, the Gauss–Newton approximation of the
        estimator covariance; it tends to the CRLB of :mod:`~canest.estimators.crlb` for large
        N), std, and flags. Raises :class:`InputError` for unusable data (length mismatch,
        < 3 samples, non-finite values, fz <= 0, all-zero slip, force significantly rising
        with slip, i.e. the other sign convention).
    """
    sigma_x, f, fz = _as_data(slip, fx, fz)
    lo, hi = float(mu_bounds[0]), float(mu_bounds[1])
    if not (0.0 < lo < hi):
        raise InputError(f"fit_brush: mu_bounds must satisfy 0 < low < high, got {mu_bounds!r}")
    if noise_var is not None and not (math.isfinite(noise_var) and noise_var > 0.0):
        raise InputError(f"fit_brush: noise_var must be > 0 N², got {noise_var!r}")
    # the origin-slope estimate: eq. 3.36 has dF_x/dσ_x = -C, so a clearly positive slope means
    # the data use the other sign convention
    # the data use the other sign convention (only when significant: noise alone must not raise)
    ss = float(sigma_x @ sigma_x)
    slope = float(sigma_x @ f) / ss
    slope_std = math.sqrt(float(np.sum((f - slope * sigma_x) ** 2)) / (sigma_x.size - 1) / ss)
    if slope > 3.0 * slope_std:
        raise InputError("fit_brush: the force rises with the slip ratio; eq. 3.36 has "
                         "F_x = -C σ_x at small slip (thesis sign) — pass the slip negated")
    if x0 is None:
        mu0, C0 = initial_guess(sigma_x, f, fz, mu_bounds=(lo, hi))
    else:
        mu0, C0 = float(x0[0]), float(x0[1])
        if not (math.isfinite(mu0) and math.isfinite(C0) and C0 > 0.0):
            raise InputError(f"fit_brush: x0 must be finite with C > 0, got {x0!r}")
    mu0 = min(max(mu0, lo), hi)
    # solve for p = (μ, C/C_ref) so both unknowns are O(1)
    C_ref = C0
    scale = np.array([1.0, C_ref])

    def residual(p):
        return brush_fx(sigma_x, p[0], p[1] * C_ref, fz) - f

    def jacobian(p):
        return brush_jacobian(sigma_x, p[0], p[1] * C_ref, fz) * scale

    sol = least_squares(residual, x0=np.array([mu0, 1.0]), jac=jacobian,
                        bounds=([lo, 1e-9], [hi, np.inf]), method="trf")
    mu_hat, C_hat = float(sol.x[0]), float(sol.x[1] * C_ref)
    rss = float(sol.fun @ sol.fun)
    n = sigma_x.size
    estimated = noise_var is None
    var = rss / (n - 2) if estimated else float(noise_var)
    J = brush_jacobian(sigma_x, mu_hat, C_hat, fz)
    cov = _covariance(J, var, np.array([mu_hat, C_hat]))
    at_bound = bool(mu_hat <= lo * (1 + 1e-6) or mu_hat >= hi * (1 - 1e-6)
                    or sol.x[1] <= 1e-6)
    return BrushFit(mu=mu_hat, slip_stiffness=C_hat, cov=cov,
                    std_mu=float(math.sqrt(cov[0, 0])), std_slip_stiffness=float(math.sqrt(cov[1, 1])),
                    noise_var=var, noise_var_estimated=estimated, rss=rss, n=n,
                    success=bool(sol.success), at_bound=at_bound, nfev=int(sol.nfev),
                    message=str(sol.message))
