"""The velocity filter: its state ``x`` and covariance ``P`` and the Kalman equations of
:mod:`canest.kernels.kalman` on them — the time update, the Schmidt–Kalman *consider* update
(Schmidt 1966; Simon, *Optimal State Estimation*, 2006, §7.5) that leaves some states' gains at
zero while their uncertainty stays in the covariance, and covariance repairs after ad-hoc resets.
A filterpy ``KalmanFilter`` in shape (``x``, ``P``, ``predict``), whose math is a kernel that runs
as Python or compiled."""
from __future__ import annotations

import numpy as np

from ..kernels import kalman


class ConsiderKalmanFilter:
    """State ``x`` (n×1), covariance ``P`` (n×n); the updates change both in place."""

    __slots__ = ("x", "P")

    def __init__(self, dim_x: int):
        self.x = np.zeros((dim_x, 1))
        self.P = np.eye(dim_x)

    def predict(self, F: np.ndarray, Q: np.ndarray, B: np.ndarray, u: np.ndarray) -> None:
        """``x ← F x + B u``, ``P ← F P Fᵀ + Q``."""
        kalman.predict(self.x, self.P, F, Q, B, u)

    def update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray, consider: int = 2) -> None:
        """The measurement ``z = H x + v``, ``v ~ N(0, R)``, with the states from ``consider`` on
        as consider parameters. For the velocity filter: 2 leaves the scale ε and the slip-model
        error e unmoved by the wheels and the zero-speed constraints (through the accelerometer ε
        would learn the accelerometer's own scale and pitch errors, and e has no mean to learn)
        while their uncertainty still enters v_x's; GPS speed updates ε too (3: e alone)."""
        kalman.consider_update(self.x, self.P, z, R, H, consider)


def set_variance(P: np.ndarray, i: int, var: float) -> None:
    """:func:`canest.kernels.kalman.set_variance`: state ``i``'s variance set, its correlations kept."""
    kalman.set_variance(P, i, float(var))


def keep_psd(P: np.ndarray, floor: float = 1e-12) -> None:
    """:func:`canest.kernels.kalman.keep_psd`: ``P`` symmetric, floored, positive definite."""
    kalman.keep_psd(P, float(floor))
