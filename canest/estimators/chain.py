"""The estimators canest runs, in the order they must run.

Each later estimator reads the earlier ones' estimates of the same tick through ``upstream``::

    velocity        v_x, slips, ω̇ per wheel, accelerometer offset, grade     (Paper C, sec. 5.1)
    inertial        m, f_r, C_dA by RLS on eq. 3.32                           (Paper B)
    brake_torque    pressure-to-torque gains by RLS, eq. 3.26–3.31            (sec. 3.4.2)
    seatbelt        l_f, I_z from the mass estimate and the seatbelts         (Paper B)
    tyre_forces     F_x, F_z per wheel, F_y per axle and wheel                (Paper A, eq. 3.17–3.25)
    planar_inertia  l_f, I_z from the planar equations (for comparison)       (Paper B)
    friction        μ, slip stiffness per excitation window (brush + shape)   (Paper C, sec. 3.6)
    excitation      the excitation planner: gates, CRLB-sized ramp, requests (sec. 3.6.3, ch. 6)

Learned parameters persist per ``vehicle.id`` (:mod:`canest.estimators.persistence`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional, Union

from ..control.planner import ExcitationPlanner
from .base import Estimator
from .brake_torque import BrakeTorqueEstimator
from .friction import FrictionEstimator
from .inertial import InertialEstimator
from .persistence import open_store, restore, save
from .seatbelt import PlanarInertiaEstimator, SeatbeltInertiaEstimator
from .tyre_forces import TyreForceEstimator
from .velocity import VelocityEstimator


def default_estimators(loaded_config: Any) -> list[Estimator]:
    """The estimator chain for a loaded config, in run order (see the module docstring)."""
    friction, planner = FrictionEstimator(loaded_config), ExcitationPlanner(loaded_config)
    friction.follow(planner)     # windows the planner aborted as unusable are not fitted
    return [VelocityEstimator(loaded_config), InertialEstimator(loaded_config),
            BrakeTorqueEstimator(loaded_config), SeatbeltInertiaEstimator(loaded_config),
            TyreForceEstimator(loaded_config), PlanarInertiaEstimator(loaded_config),
            friction, planner]


def load_learned(estimators: Iterable[Estimator], loaded_config: Any,
                 path: Optional[Union[str, Path]] = None) -> list[str]:
    """Restore the learned parameters of ``vehicle.id`` (``[state] path`` or ``path``) into the
    estimators; returns the names restored. A missing or corrupt file restores nothing."""
    return restore(estimators, open_store(loaded_config, path), loaded_config.vehicle.id)


def save_learned(estimators: Iterable[Estimator], loaded_config: Any,
                 path: Optional[Union[str, Path]] = None) -> None:
    """Store the learned parameters of ``vehicle.id`` atomically (non-finite states are skipped)."""
    save(estimators, open_store(loaded_config, path), loaded_config.vehicle.id)
