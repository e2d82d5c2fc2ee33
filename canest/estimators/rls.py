"""Recursive least squares with a forgetting factor, shared by the parameter estimators.

Albinsson (2015), sec. 3.3.1, eq. 3.10–3.14, with the forgetting factor λ of sec. 3.4.2
(eq. 3.29 uses α = λ = 0.5 for the brake torque) folded into eq. 3.13–3.14 as in Ljung &
Söderström, *Theory and Practice of Recursive Identification* (1983), ch. 2::

    s[k] = hᵀ[k] θ                                   (3.10)
    y[k] = s[k] + w[k],   w ~ N(0, r)                  (3.11)
    θ̂[k] = θ̂[k-1] + K[k] (y[k] - hᵀ[k] θ̂[k-1])        (3.12)
    K[k] = P[k-1] h (λ r + hᵀ P[k-1] h)⁻¹               (3.13, with λ)
    P[k] = (P[k-1] - K hᵀ P[k-1]) / λ                   (3.14, with λ)

With the measurement variance ``r`` in eq. 3.13, ``P`` is the covariance of θ̂ (units of θ²), so
``sqrt(P[i, i])`` is a standard deviation — the estimators publish it. ``r`` can be given per
update or learned from the a-priori residuals (``learn_r=True``; an exponentially weighted mean of
``e² - hᵀPh``, floored), which keeps ``P`` honest when the noise level is not known in advance.

Systematic errors in ``y`` that the data cannot reveal (a scale error of a sensor, an upstream
estimate's error: ``y = hᵀθ + φᵀκ + w`` with ``κ ~ N(0, diag(σ_κ²))`` fixed over the data) are
*consider* parameters (Schmidt 1966; Bierman, *Factorization Methods for Discrete Sequential
Estimation*, 1977, ch. VIII): θ̂ is linear in ``y``, so its sensitivity ``S = ∂θ̂/∂κ`` follows
the same recursion as θ̂ with ``y`` replaced by ``φ``::

    S[k] = S[k-1] + K[k] (φᵀ[k] - hᵀ[k] S[k-1])

and ``P + S diag(σ_κ²) Sᵀ`` (:meth:`RecursiveLeastSquares.consider_cov`) is the covariance of θ̂
with those errors included — they do not average out over updates, unlike ``w``.

Only updates that pass :meth:`RecursiveLeastSquares.update`'s checks change the state: a
non-finite ``h`` or ``y``, or an innovation beyond ``outlier_sigma`` standard deviations, is
rejected and the estimate is left as it was (openpilot paramsd: bad input never poisons θ).
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np


class RecursiveLeastSquares:
    """RLS for a linear-in-parameters model ``y = hᵀ θ + w`` (scalar y, vector θ).

    Parameters
    ----------
    theta0, P0
        Prior estimate and its covariance (a vector, or a diagonal given as a vector).
    lam
        Forgetting factor λ in (0, 1]; 1 is ordinary RLS, the memory is about 1/(1-λ) updates.
    r
        Measurement noise variance (units of y²) used when ``update`` gets none.
    learn_r
        Learn ``r`` from the residuals (``r_floor`` bounds it from below).
    outlier_sigma
        Reject an update whose innovation exceeds this many standard deviations (None: never).
    P_max
        Upper bound on the diagonal of P (guards against covariance wind-up with λ < 1).
    r_inflation
        Factor on ``r`` in the gain (eq. 3.13): residuals correlated in time carry less
        information than white ones; ``r_inflation = k²`` makes P about k² times the white-noise
        covariance (the learnt ``r`` itself stays the plain residual variance).
    P_bound
        A covariance P may never exceed (``P ≤ P_bound`` as matrices; usually the prior). With
        λ < 1 the directions the data does not excite grow by 1/λ every update (wind-up): the
        bound keeps each of them at its prior while the excited ones forget as usual (the
        bounded-covariance forgetting of Salgado, Goodwin & Middleton, Int. J. Control 47(2),
        1988). :meth:`scale_bound` scales it (a prior given in relative terms follows the
        learnt level).
    n_consider
        The number of consider parameters κ (module docstring): :meth:`update` takes their
        regressor ``phi`` and keeps ``S = ∂θ̂/∂κ``.
    directional
        Forget only along the measured direction ``h`` (restricted exponential forgetting,
        Kulhavý, Automatica 23(5), 1987): before each update
        ``P ← P + ((1 − λ)/λ) P h hᵀ P / (hᵀ P h)``, then eq. 3.13–3.14 with λ = 1. The gain
        ``K`` is the same as with exponential forgetting; what a direction the data does not
        measure has learnt is kept instead of forgotten.
    """

    def __init__(self, theta0: Sequence[float], P0, lam: float = 1.0, r: float = 1.0,
                 learn_r: bool = False, r_floor: float = 0.0, r_time_constant: float = 200.0,
                 outlier_sigma: Optional[float] = None, P_max: Optional[Sequence[float]] = None,
                 r_inflation: float = 1.0, P_bound=None, directional: bool = False,
                 n_consider: int = 0):
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"forgetting factor lam must be in (0, 1], got {lam}")
        self.theta = np.array(theta0, dtype=float)
        n = self.theta.size
        P0 = np.asarray(P0, dtype=float)
        self.P = np.diag(P0) if P0.ndim == 1 else P0.copy()
        if self.P.shape != (n, n):
            raise ValueError(f"P0 must be {n}x{n} or a length-{n} diagonal, got shape {P0.shape}")
        self.lam = float(lam)
        self.r = float(r)
        self.learn_r = learn_r
        self.r_floor = float(r_floor)
        self._r_alpha = 1.0 / max(1.0, r_time_constant)
        self.outlier_sigma = outlier_sigma
        self.P_max = None if P_max is None else np.asarray(P_max, dtype=float)
        self.r_inflation = float(r_inflation)
        self._bound = None
        if P_bound is not None:
            B = np.asarray(P_bound, dtype=float)
            B = np.diag(B) if B.ndim == 1 else B
            L = np.linalg.cholesky(B)
            self._bound = (L, np.linalg.inv(L))
        self._bound0 = self._bound
        self.directional = bool(directional)
        self.S = np.zeros((n, int(n_consider)))    # ∂θ̂/∂κ of the consider parameters
        self.n_updates = 0
        self.n_rejected = 0
        self.last_residual = math.nan

    @property
    def n(self) -> int:
        return self.theta.size

    def std(self) -> np.ndarray:
        # np.maximum: the same bits as np.clip(.., 0.0, None) (NaN and -0.0 included), half the cost
        return np.sqrt(np.maximum(self.P.diagonal(), 0.0))

    def predict(self, h: Sequence[float]) -> float:
        return float(np.dot(np.asarray(h, dtype=float), self.theta))

    def update(self, h: Sequence[float], y: float, r: Optional[float] = None,
               phi: Optional[Sequence[float]] = None) -> bool:
        """One RLS step (eq. 3.12–3.14); ``phi`` the consider parameters' regressor (zeros when
        not given). Returns False (and changes nothing) if rejected."""
        h = np.asarray(h, dtype=float)
        if h.shape != self.theta.shape or not np.all(np.isfinite(h)) or not math.isfinite(y):
            self.n_rejected += 1
            return False
        r_meas = self.r if r is None else float(r)
        rr = r_meas * self.r_inflation
        if not (math.isfinite(rr) and rr >= 0.0):
            self.n_rejected += 1
            return False
        Ph = self.P @ h
        hPh = float(h @ Ph)
        e = float(y - h @ self.theta)
        s = self.lam * rr + hPh
        if s <= 0.0 or not math.isfinite(s):
            self.n_rejected += 1
            return False
        if self.outlier_sigma is not None and e * e > (self.outlier_sigma ** 2) * (rr + hPh):
            self.n_rejected += 1
            self.last_residual = e
            return False
        K = Ph / s
        theta = self.theta + K * e
        if self.directional and hPh > 0.0:
            Pb = self.P + ((1.0 - self.lam) / self.lam) * np.outer(Ph, Ph) / hPh
            P = Pb - np.outer(K, Ph / self.lam)         # P̄ h = P h / λ
        else:
            P = (self.P - np.outer(K, Ph)) / self.lam
        P = 0.5 * (P + P.T)
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P))):
            self.n_rejected += 1
            return False
        if self.P_max is not None:
            d = np.sqrt(np.clip(np.diag(P), 1e-300, None))
            scale = np.minimum(1.0, np.sqrt(self.P_max) / d)
            if np.any(scale < 1.0):
                P = P * np.outer(scale, scale)
        if self._bound is not None:
            P = self._bounded(P)
        if self.S.shape[1]:
            ph = np.zeros(self.S.shape[1]) if phi is None else np.asarray(phi, dtype=float)
            if ph.shape == (self.S.shape[1],) and np.all(np.isfinite(ph)):
                self.S = self.S + np.outer(K, ph - h @ self.S)
            else:
                self.S = self.S - np.outer(K, h @ self.S)
        self.theta, self.P = theta, P
        self.last_residual = e
        if self.learn_r:
            # E[e²] = r + hᵀPh for the a-priori residual: learn r from the excess
            sample = max(e * e - hPh, 0.0)
            self.r = max(self.r_floor, (1.0 - self._r_alpha) * self.r + self._r_alpha * sample)
        self.n_updates += 1
        return True

    def scale_bound(self, k: float) -> None:
        """Make the bound ``k² P_bound`` (``P_bound`` as given)."""
        if self._bound0 is not None and math.isfinite(k) and k > 0.0:
            L, Li = self._bound0
            self._bound = (k * L, Li / k)

    def _bounded(self, P: np.ndarray) -> np.ndarray:
        """``P`` with every eigenvalue of ``L⁻¹ P L⁻ᵀ`` (``L Lᵀ = P_bound``) clipped at 1."""
        L, Li = self._bound
        w, V = np.linalg.eigh(Li @ P @ Li.T)
        if w[-1] <= 1.0:
            return P
        LV = L @ V
        P = (LV * np.minimum(w, 1.0)) @ LV.T
        return 0.5 * (P + P.T)

    def consider_cov(self, sigma: Sequence[float]) -> np.ndarray:
        """``S diag(σ²) Sᵀ``: θ̂'s covariance from the consider parameters of std ``sigma``."""
        Ss = self.S * np.asarray(sigma, dtype=float)
        return Ss @ Ss.T

    def widen(self, added_cov) -> None:
        """Add process noise to P (a vector is a diagonal), e.g. when the vehicle may have changed."""
        Q = np.asarray(added_cov, dtype=float)
        self.P = self.P + (np.diag(Q) if Q.ndim == 1 else Q)

    def reset(self, theta0: Sequence[float], P0) -> None:
        self.theta = np.array(theta0, dtype=float)
        P0 = np.asarray(P0, dtype=float)
        self.P = np.diag(P0) if P0.ndim == 1 else P0.copy()
        self.S = np.zeros_like(self.S)
        self.n_updates = 0

    # -- persistence -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        st = {"theta": self.theta.tolist(), "P": self.P.tolist(), "r": self.r,
              "n_updates": self.n_updates}
        if self.S.shape[1]:
            st["S"] = self.S.tolist()
        return st

    def load_state(self, state: Mapping[str, Any]) -> bool:
        """Restore θ, P, r; returns False (and keeps the current state) if anything is off."""
        try:
            theta = np.asarray(state["theta"], dtype=float)
            P = np.asarray(state["P"], dtype=float)
            r = float(state.get("r", self.r))
            n = int(state.get("n_updates", 0) or 0)
        except (KeyError, TypeError, ValueError):
            return False
        if theta.shape != self.theta.shape or P.shape != self.P.shape:
            return False
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P)) and math.isfinite(r)):
            return False
        if np.any(np.diag(P) < 0) or r < 0:
            return False
        try:
            np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]) * max(1.0, float(np.max(np.abs(P)))))
        except np.linalg.LinAlgError:
            return False
        S = np.zeros_like(self.S)
        if self.S.shape[1] and state.get("S") is not None:
            try:
                S_in = np.asarray(state["S"], dtype=float)
            except (TypeError, ValueError):
                return False
            if S_in.shape != S.shape or not np.all(np.isfinite(S_in)):
                return False
            S = S_in
        self.theta, self.P, self.r = theta, 0.5 * (P + P.T), r
        self.S = S
        self.n_updates = n
        return True
