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

The arithmetic is the kernels' (:mod:`canest.kernels.rls`, Python or compiled): this class
holds the filter's arrays, checks the shapes of what it is given, and persists the state; the
parameter estimators' tick kernels update the same arrays.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from ..kernels import rls as K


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
        self._theta = np.array(theta0, dtype=float)
        n = self._theta.size
        P0 = np.asarray(P0, dtype=float)
        self._P = np.diag(P0) if P0.ndim == 1 else P0.copy()
        if self._P.shape != (n, n):
            raise ValueError(f"P0 must be {n}x{n} or a length-{n} diagonal, got shape {P0.shape}")
        self._S = np.zeros((n, int(n_consider)))    # ∂θ̂/∂κ of the consider parameters
        self.rf = np.array([float(r), math.nan, 0.0, 0.0])        # kernels.rls: R_VAR ..
        self.rp = np.zeros(K.N_RP)
        self.rp[[K.LAM, K.R_INFLATION, K.LEARN_R, K.R_FLOOR, K.R_ALPHA]] = (
            float(lam), float(r_inflation), bool(learn_r), float(r_floor),
            1.0 / max(1.0, r_time_constant))
        self.rp[K.OUTLIER_SIGMA] = math.nan if outlier_sigma is None else float(outlier_sigma)
        self.rp[K.DIRECTIONAL] = bool(directional)
        self.p_max = np.zeros(n) if P_max is None else np.asarray(P_max, dtype=float)
        self.rp[K.HAS_P_MAX] = P_max is not None
        self.bound = np.zeros((4, n, n))
        if P_bound is not None:
            B = np.asarray(P_bound, dtype=float)
            B = np.diag(B) if B.ndim == 1 else B
            L = np.linalg.cholesky(B)
            self.bound[[K.BOUND_L0, K.BOUND_L]] = L
            self.bound[[K.BOUND_LI0, K.BOUND_LI]] = np.linalg.inv(L)
            self.rp[K.HAS_BOUND] = 1.0

    # the filter's arrays (kernels update them in place: a new value is copied into them)
    @property
    def theta(self) -> np.ndarray:
        return self._theta

    @theta.setter
    def theta(self, value) -> None:
        self._theta[:] = value

    @property
    def P(self) -> np.ndarray:
        return self._P

    @P.setter
    def P(self, value) -> None:
        self._P[:] = value

    @property
    def S(self) -> np.ndarray:
        return self._S

    @S.setter
    def S(self, value) -> None:
        self._S[:] = value

    @property
    def r(self) -> float:
        return float(self.rf[K.R_VAR])

    @r.setter
    def r(self, value: float) -> None:
        self.rf[K.R_VAR] = value

    @property
    def n_updates(self) -> int:
        return int(self.rf[K.N_UPDATES])

    @n_updates.setter
    def n_updates(self, value: int) -> None:
        self.rf[K.N_UPDATES] = value

    @property
    def n_rejected(self) -> int:
        return int(self.rf[K.N_REJECTED])

    @property
    def last_residual(self) -> float:
        return float(self.rf[K.LAST_RESIDUAL])

    @property
    def lam(self) -> float:
        return float(self.rp[K.LAM])

    @property
    def has_bound(self) -> bool:
        return bool(self.rp[K.HAS_BOUND])

    def arrays(self) -> tuple:
        """``(theta, P, S, rf, rp, p_max, bound)``: the arguments of :func:`canest.kernels.rls.
        update` and of the tick kernels that update this filter."""
        return (self._theta, self._P, self._S, self.rf, self.rp, self.p_max, self.bound)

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
        if h.shape != self._theta.shape:
            self.rf[K.N_REJECTED] += 1.0
            return False
        nc = self._S.shape[1]
        ph = np.zeros(nc) if phi is None else np.asarray(phi, dtype=float)
        use_phi = ph.shape == (nc,)
        if not use_phi:
            ph = np.zeros(nc)
        return bool(K.update(self._theta, self._P, self._S, self.rf, self.rp, self.p_max,
                             self.bound, np.ascontiguousarray(h), float(y),
                             math.nan if r is None else float(r), r is not None,
                             np.ascontiguousarray(ph), use_phi))

    def scale_bound(self, k: float) -> None:
        """Make the bound ``k² P_bound`` (``P_bound`` as given)."""
        K.scale_bound(self.bound, self.has_bound, float(k))

    def _bounded(self, P: np.ndarray) -> np.ndarray:
        """``P`` with every eigenvalue of ``L⁻¹ P L⁻ᵀ`` (``L Lᵀ = P_bound``) clipped at 1."""
        return K.bounded(np.ascontiguousarray(P), self.bound[K.BOUND_L], self.bound[K.BOUND_LI])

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
        self.P = np.diag(P0) if P0.ndim == 1 else P0
        self.S = 0.0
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
