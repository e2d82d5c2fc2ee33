"""Cramér–Rao lower bound of the brush-model parameters (μ, C) from a slip ramp.

Albinsson (2015), sec. 3.6.2 and Appendix A. The measurement is the longitudinal force with white
Gaussian noise of variance ``σ²`` (N²), eq. 3.35, around the brush model of eq. 3.36
(:mod:`canest.estimators.tyres.brush`); ``F_z`` is constant and known; ``θ = (μ, C)``.

Fisher information (eq. 3.34 with eq. 3.35; Appendix A, eqs. A.6–A.8)::

    I(θ) = (1/σ²) Σ_k ∇_θ F_x(σ_x[k]) ∇_θ F_x(σ_x[k])ᵀ

and the bound (eq. 3.33) ``var(θ̂_i) >= [I⁻¹(θ)]_ii`` for any unbiased estimator.

Two meanings of "utilization"
-----------------------------
The thesis (sec. 3.6.2, Tables 3.1 and 3.2) counts the friction utilization as the share of the
normal load, ``util = |F_x| / F_z``, which lies in ``(0, μ)``: its μ = 0.3 table has columns 0.1
and 0.2, and at μ ≈ 1.15 "a friction utilization of 0.8 corresponds to around 70 % of the maximum
friction coefficient". The planner and the friction estimator think in the share of the friction
limit, ``util_of_mu = |F_x| / (μ F_z) = util / μ``, in ``(0, 1)``. At μ = 1 the two are the same.

* :func:`crlb` and :func:`slip_ramp` take ``util_of_mu``.
* :func:`crlb_at_util` and :func:`crlb_table` (``canest crlb``) take the thesis's ``util`` and
  refuse ``util >= μ``: the brush tyre cannot carry more than ``μ F_z``.

Every :class:`CrlbResult` carries both.

Slip ramp — how the utilization maps to the samples
---------------------------------------------------
The thesis generates the data "with a linear increase of the slip ratio" and its table rows are
"the number of samples (data points) up to the maximum friction utilization"; Appendix A sums over
``k = 0 … N-1``. canest reads this as a ramp that starts at zero slip and whose last sample is at
the maximum utilization::

    σ_max   = slip_at_utilization(util_of_mu) = (3 μ F_z / C) (1 - (1 - util_of_mu)^(1/3))
    σ_x[k]  = k σ_max / (N - 1),      k = 0, 1, …, N - 1        (``include_zero=True``, default)

so ``N >= 2``; the sample at ``σ_x = 0`` carries no information (∇F_x = 0 there), leaving
``N - 1`` informative samples (N = 2: one sample for two unknowns, the bound is infinite). The alternative ``σ_x[n] = n σ_max / N``, ``n = 1 … N``
(``include_zero=False``) puts all N samples on the ramp; it gives a slightly smaller bound, the
difference vanishing like 1/N (thesis example, util 0.7: std_mu 4 % smaller at N = 10, 0.8 % at
N = 60, 0.1 % at N = 460).

What is reported
----------------
``std_mu = sqrt([I⁻¹]_00)`` and ``std_slip_stiffness = sqrt([I⁻¹]_11)`` — standard deviations.
The thesis describes its tables as "the 95 % interval"; under the Gaussian approximation the 95 %
half-width is ``1.96 std`` (``ci95_mu``, ``ci95_slip_stiffness``). The CLI's JSON carries the std.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Iterable, Sequence

import numpy as np

from ..errors import InputError
from .tyres.brush import brush_jacobian, slip_at_utilization

__all__ = ["Z95", "CrlbResult", "slip_ramp", "fisher_information", "crlb", "crlb_at_util",
           "crlb_table"]

#: two-sided 95 % quantile of the standard normal distribution
Z95 = 1.959963984540054


@dataclass(frozen=True)
class CrlbResult:
    """The CRLB of (μ, C) for one (samples, util) cell. Units: μ (-), C (N/-).

    ``util`` is the ramp's peak ``|F_x|/F_z`` (the thesis's utilization, in (0, μ));
    ``util_of_mu`` the same peak as ``|F_x|/(μF_z)``, in (0, 1).
    """

    samples: int
    util: float
    util_of_mu: float
    mu: float
    slip_stiffness: float
    fz: float
    noise_var: float
    slip_max: float            # σ_max, last slip ratio of the ramp (-)
    std_mu: float              # sqrt(CRLB[0, 0]) (-)
    std_slip_stiffness: float  # sqrt(CRLB[1, 1]) (N/-)
    corr: float                # correlation of the (μ, C) errors at the bound (-)

    @property
    def ci95_mu(self) -> float:
        """95 % half-width ``1.96 std_mu`` (Gaussian approximation) — what the thesis tabulates."""
        return Z95 * self.std_mu

    @property
    def ci95_slip_stiffness(self) -> float:
        """95 % half-width ``1.96 std_slip_stiffness`` (N/-)."""
        return Z95 * self.std_slip_stiffness

    @property
    def cov(self) -> np.ndarray:
        """The bound as a 2×2 covariance matrix, order (μ, C)."""
        c = self.corr * self.std_mu * self.std_slip_stiffness
        return np.array([[self.std_mu ** 2, c], [c, self.std_slip_stiffness ** 2]])

    def as_dict(self) -> dict:
        d = asdict(self)
        d["ci95_mu"] = self.ci95_mu
        d["ci95_slip_stiffness"] = self.ci95_slip_stiffness
        return d


def check_positive(name: str, value: float) -> float:
    """``value`` as a finite float > 0; an InputError naming ``name`` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return v


def _check_util_of_mu(util_of_mu) -> float:
    try:
        u = float(util_of_mu)
    except (TypeError, ValueError):
        raise InputError(f"util_of_mu: expected a number in (0, 1), got {util_of_mu!r}") from None
    if not (0.0 < u < 1.0):
        raise InputError(f"util_of_mu: the maximum friction utilization |F_x|/(μ F_z) must lie in "
                         f"the open interval (0, 1), got {util_of_mu!r}")
    return u


def check_util(util, mu: float, name: str = "util", mu_name: str = "mu = ") -> float:
    """The thesis's utilization ``|F_x|/F_z``: in (0, μ); at or above μ the tyre cannot reach it.
    The errors name the value as ``name`` and μ as ``mu_name`` (the command's options)."""
    try:
        u = float(util)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number in (0, mu), got {util!r}") from None
    if not (u > 0.0 and math.isfinite(u)):
        raise InputError(f"{name}: the maximum friction utilization |F_x|/F_z must lie in the open "
                         f"interval (0, mu) = (0, {mu:g}), got {util!r}")
    if u >= mu:
        raise InputError(f"{name}: |F_x|/F_z = {util!r} is unreachable with {mu_name}{mu:g}: the tyre "
                         f"carries at most mu F_z, so the utilization must lie in (0, {mu:g})")
    return u


def _check_samples(samples) -> int:
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        if isinstance(samples, float) and samples.is_integer():
            samples = int(samples)
        else:
            raise InputError(f"samples: expected a whole number >= 2, got {samples!r}")
    if samples < 2:
        raise InputError(f"samples: need at least 2 samples on the slip ramp, got {samples}")
    return int(samples)


def slip_ramp(mu: float, slip_stiffness: float, fz: float, util_of_mu: float, samples: int,
              include_zero: bool = True) -> np.ndarray:
    """The linear slip ramp of sec. 3.6.2 up to the slip where ``|F_x|/(μF_z) = util_of_mu``.

    ``include_zero=True``: ``σ_x[k] = k σ_max/(N-1)``, k = 0…N-1 (the reading of Appendix A used
    for the tables); ``False``: ``σ_x[n] = n σ_max/N``, n = 1…N. Positive slip (thesis sign).
    """
    mu = check_positive("mu", mu)
    slip_stiffness = check_positive("slip_stiffness", slip_stiffness)
    fz = check_positive("fz", fz)
    util_of_mu = _check_util_of_mu(util_of_mu)
    n = _check_samples(samples)
    sigma_max = float(slip_at_utilization(util_of_mu, mu, slip_stiffness, fz))
    if include_zero:
        return np.linspace(0.0, sigma_max, n)
    return sigma_max * np.arange(1, n + 1) / n


def fisher_information(sigma_x, mu: float, slip_stiffness: float, fz: float,
                       noise_var: float) -> np.ndarray:
    """``I(θ) = (1/σ²) JᵀJ``, θ = (μ, C), J the brush-model Jacobian (eqs. A.6–A.8)."""
    J = brush_jacobian(sigma_x, mu, slip_stiffness, fz)
    return (J.T @ J) / noise_var


def _inverse_information(sigma_x, mu, slip_stiffness, fz, noise_var) -> np.ndarray:
    # μ ~ 1 and C ~ 1e5: invert the information of the relative parameters (θ_i / θ_i,0), whose
    # entries are of similar size, then scale back — same matrix, better conditioned arithmetic.
    J = brush_jacobian(sigma_x, mu, slip_stiffness, fz) * np.array([mu, slip_stiffness])
    I_rel = (J.T @ J) / noise_var
    det = I_rel[0, 0] * I_rel[1, 1] - I_rel[0, 1] ** 2
    if not det > 0.0:
        return np.full((2, 2), np.inf)
    inv_rel = np.array([[I_rel[1, 1], -I_rel[0, 1]], [-I_rel[0, 1], I_rel[0, 0]]]) / det
    scale = np.array([mu, slip_stiffness])
    return inv_rel * np.outer(scale, scale)


def crlb(mu: float, slip_stiffness: float, fz: float, noise_var: float, util_of_mu: float,
         samples: int, include_zero: bool = True) -> CrlbResult:
    """CRLB of (μ, C) for one manoeuvre: ``samples`` force samples on the slip ramp to
    ``util_of_mu`` (the share of the friction limit; :func:`crlb_at_util` takes the thesis's
    share of the normal load).

    Parameters
    ----------
    mu : float
        True maximum friction coefficient μ (-).
    slip_stiffness : float
        True slip stiffness C_{Fσx} (N/-).
    fz : float
        Constant vertical load F_z (N).
    noise_var : float
        Variance σ² of the white Gaussian force noise (N²).
    util_of_mu : float
        Maximum friction utilization |F_x|/(μF_z) of the ramp, in (0, 1).
    samples : int
        Number of samples N >= 2 on the ramp (see the module docstring for the mapping).
    """
    noise_var = check_positive("noise_var", noise_var)
    sigma_x = slip_ramp(mu, slip_stiffness, fz, util_of_mu, samples, include_zero=include_zero)
    P = _inverse_information(sigma_x, float(mu), float(slip_stiffness), float(fz), noise_var)
    std_mu = math.sqrt(P[0, 0])
    std_c = math.sqrt(P[1, 1])
    corr = P[0, 1] / (std_mu * std_c) if math.isfinite(std_mu * std_c) else float("nan")
    return CrlbResult(samples=int(samples), util=float(util_of_mu) * float(mu),
                      util_of_mu=float(util_of_mu), mu=float(mu),
                      slip_stiffness=float(slip_stiffness), fz=float(fz),
                      noise_var=noise_var, slip_max=float(sigma_x[-1]), std_mu=std_mu,
                      std_slip_stiffness=std_c, corr=float(corr))


def crlb_at_util(mu: float, slip_stiffness: float, fz: float, noise_var: float, util: float,
                 samples: int, include_zero: bool = True) -> CrlbResult:
    """:func:`crlb` with the thesis's utilization: the ramp ends where ``|F_x|/F_z = util``.

    ``util`` must lie in ``(0, μ)`` (sec. 3.6.2: at μ = 0.3 the tables stop at 0.2); at or above
    μ the brush tyre cannot reach it and :class:`~canest.errors.InputError` is raised. The ramp
    and the bound are those of ``crlb(..., util_of_mu=util / μ, ...)``; the result's ``util`` is
    ``util`` as given.
    """
    mu = check_positive("mu", mu)
    u = check_util(util, mu)
    r = crlb(mu, slip_stiffness, fz, noise_var, u / mu, samples, include_zero=include_zero)
    return replace(r, util=u)


def crlb_table(mu: float, slip_stiffness: float, fz: float, noise_var: float,
               utils: Iterable[float], samples: Iterable[int],
               include_zero: bool = True) -> list[dict]:
    """One row per (samples, util) pair, samples-major (the thesis tables' rows × columns).

    ``utils`` are the thesis's utilizations ``|F_x|/F_z``, each in ``(0, μ)``
    (:func:`crlb_at_util`). Each row: ``samples, util, util_of_mu, std_mu, std_slip_stiffness,
    ci95_mu, ci95_slip_stiffness, slip_max, corr``.
    """
    mu = check_positive("mu", mu)
    utils = [check_util(u, mu) for u in utils]
    samples = [_check_samples(n) for n in samples]
    if not utils:
        raise InputError("util: need at least one friction utilization")
    if not samples:
        raise InputError("samples: need at least one number of samples")
    rows = []
    for n in samples:
        for u in utils:
            r = crlb_at_util(mu, slip_stiffness, fz, noise_var, u, n, include_zero=include_zero)
            rows.append({"samples": r.samples, "util": r.util, "util_of_mu": r.util_of_mu,
                         "std_mu": r.std_mu, "std_slip_stiffness": r.std_slip_stiffness,
                         "ci95_mu": r.ci95_mu, "ci95_slip_stiffness": r.ci95_slip_stiffness,
                         "slip_max": r.slip_max, "corr": r.corr})
    return rows


def table_grid(rows: Sequence[dict], key: str = "std_mu"):
    """``(samples, utils, grid)`` with ``grid[i][j]`` the ``key`` value for samples[i], utils[j]."""
    samples = list(dict.fromkeys(r["samples"] for r in rows))
    utils = list(dict.fromkeys(r["util"] for r in rows))
    lookup = {(r["samples"], r["util"]): r[key] for r in rows}
    return samples, utils, [[lookup.get((n, u), float("nan")) for u in utils] for n in samples]
