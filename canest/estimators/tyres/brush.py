"""The brush tyre model with parabolic pressure distribution, longitudinal force only.

Albinsson (2015), sec. 3.6.2, eq. 3.36::

    F_x = -C σ_x + C² σ_x |σ_x| / (3 μ F_z) - C³ σ_x³ / (27 μ² F_z²)

with ``C`` = C_{Fσx} the longitudinal slip stiffness (N per unit slip), ``μ`` the maximum
tyre-road friction coefficient (-), ``F_z`` the vertical load (N) and ``σ_x`` the slip ratio (-).

Sign convention (the thesis's, i.e. Pacejka's theoretical slip): a positive slip ratio gives a
negative force, ``dF_x/dσ_x = -C`` at ``σ_x = 0``. The model is odd, ``F_x(-σ_x) = -F_x(σ_x)``,
so data in the opposite convention (force = +C·slip) is used by negating the slip.

With the normalized slip ``s = C |σ_x| / (3 μ F_z)`` eq. 3.36 factors as

    F_x = -sgn(σ_x) μ F_z (1 - (1 - s)³)            for s <= 1,

which shows what eq. 3.36 alone does not: the whole contact patch slides at ``s = 1``, i.e. at the
sliding limit ``σ_sl = 3 μ F_z / C``, where ``|F_x|`` reaches ``μ F_z`` with zero slope. Beyond it
the brush model (Pacejka, *Tyre and Vehicle Dynamics*, sec. 3.2) gives pure sliding,

    F_x = -sgn(σ_x) μ F_z                            for s > 1,

whereas the cubic of eq. 3.36 would rise again without bound. Force and both partial derivatives
are continuous at ``σ_sl``.

Friction utilization ``u = |F_x| / (μ F_z) = 1 - (1 - s)³`` on the adhesion branch, so the slip at
which a utilization ``u`` in [0, 1] is reached is ``σ_x = σ_sl (1 - (1 - u)^(1/3))``
(:func:`slip_at_utilization`).

Everything is vectorized over ``sigma_x`` (numpy broadcasting); SI units throughout.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "sliding_slip",
    "brush_fx",
    "brush_dfx_dslip",
    "brush_partials",
    "brush_jacobian",
    "utilization",
    "slip_at_utilization",
]


def sliding_slip(mu, C, fz):
    """Slip ratio at which the whole contact patch slides: ``σ_sl = 3 μ F_z / C`` (-).

    From eq. 3.36 written as ``-μF_z(1 - (1 - s)³)``, ``s = Cσ_x / (3μF_z) = 1``.
    """
    return 3.0 * np.asarray(mu, dtype=float) * np.asarray(fz, dtype=float) / np.asarray(C, dtype=float)


def _normalized_slip(sigma_x, mu, C, fz):
    """``s = C |σ_x| / (3 μ F_z)`` clipped to the sliding limit 1, and ``sgn(σ_x)``."""
    sigma_x = np.asarray(sigma_x, dtype=float)
    s = np.asarray(C, dtype=float) * np.abs(sigma_x) / (3.0 * np.asarray(mu, dtype=float)
                                                        * np.asarray(fz, dtype=float))
    return np.minimum(s, 1.0), np.sign(sigma_x)


def brush_fx(sigma_x, mu, C, fz):
    """Longitudinal tyre force ``F_x`` (N), eq. 3.36, saturated at ``μ F_z`` beyond ``σ_sl``.

    Parameters
    ----------
    sigma_x : array_like
        Slip ratio σ_x (-); positive gives a negative force (thesis convention).
    mu : float
        Maximum friction coefficient μ (-), > 0.
    C : float
        Slip stiffness C_{Fσx} (N/-), > 0.
    fz : float
        Vertical load F_z (N), > 0.
    """
    s, sgn = _normalized_slip(sigma_x, mu, C, fz)
    return -sgn * np.asarray(mu, dtype=float) * np.asarray(fz, dtype=float) * (1.0 - (1.0 - s) ** 3)


def brush_dfx_dslip(sigma_x, mu, C, fz):
    """``∂F_x/∂σ_x`` (N/-) of eq. 3.36: ``-C (1 - s)²``, zero in the sliding region.

    Equals ``-C`` at zero slip (the slip stiffness is the small-slip slope).
    """
    s, _ = _normalized_slip(sigma_x, mu, C, fz)
    return -np.asarray(C, dtype=float) * (1.0 - s) ** 2


def brush_partials(sigma_x, mu, C, fz):
    """Analytic partial derivatives ``(∂F_x/∂μ, ∂F_x/∂C)`` of eq. 3.36.

    On the adhesion branch (``s < 1``), differentiating eq. 3.36 term by term (these are the
    factors squared and multiplied in Appendix A, eqs. A.6–A.8, with the opposite overall sign,
    which the products there do not see)::

        ∂F_x/∂μ = -C² σ_x|σ_x| / (3 μ² F_z) + 2 C³ σ_x³ / (27 μ³ F_z²)
        ∂F_x/∂C = -σ_x + 2 C σ_x|σ_x| / (3 μ F_z) - 3 C² σ_x³ / (27 μ² F_z²)

    In the sliding region ``F_x = -sgn(σ_x) μ F_z``: ``∂F_x/∂μ = -sgn(σ_x) F_z``, ``∂F_x/∂C = 0``
    (both limits agree at ``σ_sl``, so the derivatives are continuous).

    Returns two arrays shaped like ``sigma_x``: (N per unit μ, N per N/- of C).
    """
    sigma_x = np.asarray(sigma_x, dtype=float)
    mu = float(mu)
    C = float(C)
    fz = float(fz)
    sliding = np.abs(sigma_x) >= 3.0 * mu * fz / C
    # the polynomial forms of eq. 3.36 differentiated; replaced where the patch slides
    sa = sigma_x * np.abs(sigma_x)
    s3 = sigma_x ** 3
    d_mu = -C ** 2 * sa / (3.0 * mu ** 2 * fz) + 2.0 * C ** 3 * s3 / (27.0 * mu ** 3 * fz ** 2)
    d_C = -sigma_x + 2.0 * C * sa / (3.0 * mu * fz) - 3.0 * C ** 2 * s3 / (27.0 * mu ** 2 * fz ** 2)
    d_mu = np.where(sliding, -np.sign(sigma_x) * fz, d_mu)
    d_C = np.where(sliding, 0.0, d_C)
    return d_mu, d_C


def brush_jacobian(sigma_x, mu, C, fz):
    """Jacobian ``∂F_x[k]/∂θ`` with ``θ = (μ, C)``: shape ``(N, 2)``, columns (μ, C)."""
    d_mu, d_C = brush_partials(np.ravel(sigma_x), mu, C, fz)
    return np.column_stack((d_mu, d_C))


def utilization(sigma_x, mu, C, fz):
    """Friction utilization ``u = |F_x| / (μ F_z)`` (-) at slip ``σ_x``: ``1 - (1 - s)³``."""
    s, _ = _normalized_slip(sigma_x, mu, C, fz)
    return 1.0 - (1.0 - s) ** 3


def slip_at_utilization(u, mu, C, fz):
    """Slip ratio (>= 0) at which the friction utilization ``|F_x|/(μF_z)`` reaches ``u``.

    Inverse of :func:`utilization` on the adhesion branch: ``σ_x = σ_sl (1 - (1 - u)^(1/3))``
    with ``σ_sl = 3μF_z/C``. ``u`` must lie in [0, 1]; ``u = 1`` gives ``σ_sl``.
    """
    u = np.asarray(u, dtype=float)
    if np.any((u < 0.0) | (u > 1.0)) or np.any(~np.isfinite(u)):
        raise ValueError(f"friction utilization must lie in [0, 1], got {u!r}")
    return sliding_slip(mu, C, fz) * (1.0 - np.cbrt(1.0 - u))
