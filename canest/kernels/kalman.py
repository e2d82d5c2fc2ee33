"""The Kalman filter's equations for a filter whose state is partly *considered*, over plain arrays.

State ``x`` (n×1) and covariance ``P`` (n×n), updated in place (Simon, *Optimal State
Estimation*, 2006: §5.1 for the time and measurement updates, §7.5 for the Schmidt–Kalman
consider filter)::

    x ← F x + B u,            P ← F P Fᵀ + Q                      (time update)
    S = H P Hᵀ + R,           K = P Hᵀ S⁻¹,   K[c:] = 0             (gain; states c.. considered)
    x ← x + K (z − H x),      P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ    (Joseph form)

The consider states' gain rows are zero, so a measurement does not move them, while their
uncertainty still enters the others' covariance; the Joseph form keeps ``P`` the exact covariance
for that (not optimal) gain. With ``c = n`` it is the ordinary update, filterpy's
``KalmanFilter.update`` (the tests compare the two). The functions are kernels
(:mod:`canest.kernels.jit`): the same arithmetic as Python and compiled.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel


@kernel
def predict(x, P, F, Q, B, u):
    """The time update: ``x ← F x + B u``, ``P ← F P Fᵀ + Q``."""
    x[:] = F @ x + B @ u
    P[:] = (F @ P) @ F.T + Q


@kernel
def consider_update(x, P, z, R, H, c):
    """The measurement update ``z = H x + v``, ``v ~ N(0, R)``, with states ``c..`` considered
    (their gain rows zero). A 1×1 innovation covariance inverts by one division (what LAPACK's
    solve computes for it, bit for bit); a larger one by LAPACK's ``gesv`` against the identity
    (what ``numpy.linalg.inv`` computes, and numba's ``solve``; numba's ``inv`` takes another
    route)."""
    PHt = P @ H.T
    S = H @ PHt + R
    if S.shape[0] == 1:
        K = PHt @ (1.0 / S)
    else:
        K = PHt @ np.linalg.solve(S, np.eye(S.shape[0]))
    K[c:, :] = 0.0
    x[:] = x + K @ (z - H @ x)
    IKH = np.eye(P.shape[0]) - K @ H
    P[:] = IKH @ P @ IKH.T + K @ R @ K.T


@kernel
def set_variance(P, i, var):
    """Set the variance of state ``i`` in place, scaling its covariances with it (the
    correlations stay), so that ``P`` stays positive semi-definite — writing only the diagonal
    element can make it indefinite, and then a later update yields a negative variance."""
    var = max(var, 1e-12)
    old = P[i, i]
    if old > 0.0 and math.isfinite(old):
        s = math.sqrt(var / old)
        P[i, :] *= s
        P[:, i] *= s
        P[i, i] = var
    else:
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = var


@kernel
def keep_psd(P, floor):
    """Symmetrize ``P`` in place and floor its variances; if it is then not positive definite
    (its Cholesky factorization fails), clip its eigenvalues at ``floor`` — so that it stays a
    covariance after any sequence of updates and ad-hoc resets."""
    n = P.shape[0]
    if not np.isfinite(P).all():
        d = np.diag(P).copy()
        for i in range(n):
            if not math.isfinite(d[i]):
                d[i] = 1.0
        P[:] = np.diag(d)
    if not (P == P.T).all():
        P[:] = 0.5 * P + 0.5 * P.T
    for i in range(n):
        if not P[i, i] > floor:
            P[i, i] = floor
    definite = True
    try:
        np.linalg.cholesky(P)
    except Exception:     # numpy's LinAlgError (numba raises it as an exception too)
        definite = False
    if not definite:
        w, V = np.linalg.eigh(P)
        # clipped well above the rounding of the reconstruction, which is then symmetrized
        Q = (V * np.maximum(w, max(floor, 1e-9 * np.abs(w).max()))) @ V.T
        P[:] = 0.5 * (Q + Q.T)

