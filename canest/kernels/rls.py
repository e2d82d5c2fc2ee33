"""Recursive least squares with a forgetting factor as kernels over plain arrays.

The method is :mod:`canest.estimators.rls`'s (Albinsson 2015, eq. 3.10–3.14 with the forgetting
factor, the bounded and the directional forgetting, the consider parameters); this is its
arithmetic, in these arrays:

- ``theta`` (n), ``P`` (n×n) and ``S`` (n×c, ``S = ∂θ̂/∂κ`` of the c consider parameters; c may
  be 0), updated in place;
- ``rf`` (float64, :data:`N_RF`): the measurement variance ``r``, the last residual, the updates
  and the rejections counted;
- ``rp`` (float64, :data:`N_RP`): the options — λ, the factor on ``r`` in the gain, whether ``r``
  is learnt, its floor and the weight of a new residual, the outlier gate in standard
  deviations (NaN: none), directional forgetting, whether ``p_max`` and the bound apply;
- ``p_max`` (n): the bound on P's diagonal; ``bound`` (4×n×n): ``L₀`` and ``L₀⁻¹``
  (``L₀ L₀ᵀ = P_bound`` as given), ``L`` and ``L⁻¹`` of the bound as scaled now.

Every product is numpy's (``@``, ``np.outer``): numba's gives the same bits
(tests/test_kernels_rls.py).
"""
from __future__ import annotations

import math

import numpy as np

from .arrays import scalars
from .fp import sq
from .jit import kernel

R_VAR, LAST_RESIDUAL, N_UPDATES, N_REJECTED, N_RF = range(5)
(LAM, R_INFLATION, LEARN_R, R_FLOOR, R_ALPHA, OUTLIER_SIGMA, DIRECTIONAL, HAS_P_MAX, HAS_BOUND,
 N_RP) = range(10)
BOUND_L0, BOUND_LI0, BOUND_L, BOUND_LI = range(4)

_isfinite = math.isfinite


@kernel
def update(theta, P, S, rf, rp, p_max, bound, h, y, r, has_r, phi, use_phi):
    """One RLS step (eq. 3.12–3.14) with the regressor ``h`` and the measurement ``y`` of
    variance ``r`` (``rf``'s when not ``has_r``); ``phi`` the consider parameters' regressor
    (taken if ``use_phi`` and finite, else as zeros' complement: ``S`` then follows ``−h S``).
    Returns False when rejected (only the rejections counted and the outlier's residual
    change)."""
    f = scalars(rf)
    ok = step(theta, P, S, f, scalars(rp), p_max, bound, h, y, r, has_r, phi, use_phi)
    rf[:] = f
    return ok


@kernel
def step(theta, P, S, rf, rp, p_max, bound, h, y, r, has_r, phi, use_phi):
    """:func:`update` on ``rf`` and ``rp`` as :func:`~.arrays.scalars` gives them."""
    for i in range(h.shape[0]):
        if not _isfinite(h[i]):
            rf[N_REJECTED] += 1.0
            return False
    rr = (r if has_r else rf[R_VAR]) * rp[R_INFLATION]
    if not _isfinite(y) or not (_isfinite(rr) and rr >= 0.0):
        rf[N_REJECTED] += 1.0
        return False
    Ph = P @ h
    hPh = h @ Ph
    e = y - h @ theta
    lam = rp[LAM]
    s = lam * rr + hPh
    if s <= 0.0 or not _isfinite(s):
        rf[N_REJECTED] += 1.0
        return False
    sig = rp[OUTLIER_SIGMA]
    if sig == sig and e * e > sq(sig) * (rr + hPh):
        rf[N_REJECTED] += 1.0
        rf[LAST_RESIDUAL] = e
        return False
    K = Ph / s
    th = theta + K * e
    if rp[DIRECTIONAL] != 0.0 and hPh > 0.0:
        # P̄ = P + ((1 − λ)/λ) P h hᵀ P / (hᵀ P h), then eq. 3.14 with λ = 1; P̄ h = P h / λ
        Pb = P + ((1.0 - lam) / lam) * np.outer(Ph, Ph) / hPh
        Pn = Pb - np.outer(K, Ph / lam)
    else:
        Pn = (P - np.outer(K, Ph)) / lam                  # eq. 3.14
    Pn = 0.5 * (Pn + Pn.T)
    if not (np.isfinite(th).all() and np.isfinite(Pn).all()):
        rf[N_REJECTED] += 1.0
        return False
    if rp[HAS_P_MAX] != 0.0:
        d = np.sqrt(np.maximum(np.diag(Pn), 1e-300))
        scale = np.minimum(1.0, np.sqrt(p_max) / d)
        if (scale < 1.0).any():
            Pn = Pn * np.outer(scale, scale)
    if rp[HAS_BOUND] != 0.0:
        Pn = bounded(Pn, bound[BOUND_L], bound[BOUND_LI])
    if S.shape[1] > 0:
        if use_phi and np.isfinite(phi).all():
            S[:] = S + np.outer(K, phi - h @ S)           # S ← S + K (φᵀ − hᵀ S)
        else:
            S[:] = S - np.outer(K, h @ S)
    theta[:] = th
    P[:] = Pn
    rf[LAST_RESIDUAL] = e
    if rp[LEARN_R] != 0.0:
        # E[e²] = r + hᵀPh for the a-priori residual: learn r from the excess
        sample = max(e * e - hPh, 0.0)
        a = rp[R_ALPHA]
        rf[R_VAR] = max(rp[R_FLOOR], (1.0 - a) * rf[R_VAR] + a * sample)
    rf[N_UPDATES] += 1.0
    return True


@kernel
def bounded(P, L, Li):
    """``P`` with every eigenvalue of ``L⁻¹ P L⁻ᵀ`` clipped at 1 (``P ≤ L Lᵀ``; Salgado, Goodwin
    & Middleton 1988): ``P`` itself when it is within the bound."""
    w, V = np.linalg.eigh(Li @ P @ Li.T)
    if w[-1] <= 1.0:
        return P
    LV = L @ V
    Q = (LV * np.minimum(w, 1.0)) @ LV.T
    return 0.5 * (Q + Q.T)


@kernel
def scale_bound(bound, has_bound, k):
    """The bound becomes ``k² P_bound`` (``P_bound`` as given), for a finite ``k > 0``."""
    if has_bound and _isfinite(k) and k > 0.0:
        bound[BOUND_L] = k * bound[BOUND_L0]
        bound[BOUND_LI] = bound[BOUND_LI0] / k
