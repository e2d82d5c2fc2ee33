"""A Magic Formula longitudinal force curve with a shape, parametrized by μ and the slip stiffness.

Pacejka, *Tire and Vehicle Dynamics*, eq. 4.49: ``F_x = D sin(c atan(Bκ − E(Bκ − atan Bκ)))`` with
``D = μ F_z`` and ``B = C/(c D)``, so that the slope at zero slip is ``C`` and the peak ``μ F_z``;
``c`` and ``E`` are the shape (the friction estimator's ``"mf"`` fit,
:mod:`canest.estimators.friction_fit`). Driving slip κ is positive when driving, and so is the force.
"""
from __future__ import annotations

import numpy as np


def mf_fx(kappa, mu, C, fz, c, E):
    """Magic-Formula longitudinal force (N) at driving slip κ: slope C at κ = 0, peak μ F_z."""
    D = mu * np.asarray(fz, dtype=float)
    B = C / (c * D)
    x = B * np.asarray(kappa, dtype=float)
    return D * np.sin(c * np.arctan(x - E * (x - np.arctan(x))))
