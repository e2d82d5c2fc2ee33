"""Estimators: one small module per thesis method, each stepping on fixed-rate ticks.

- :mod:`.base`          the interface: ``Estimator.step(t, inputs, upstream)``, ``Estimate``,
  ``TickInputs``
- :mod:`.chain`         the chain in run order (``default_estimators``, ``EstimatorChain``), the
  summary's flat estimates, learned parameters restored and saved
- :mod:`.velocity`      v_x, wheel slips, accelerometer offset, grade (Paper C, sec. 5.1)
- :mod:`.inertial`      mass, rolling resistance, drag area by RLS on eq. 3.32 (Paper B)
- :mod:`.brake_torque`  brake pressure-to-torque gains (sec. 3.4.2)
- :mod:`.seatbelt`      l_f, I_z from the mass estimate and the seatbelts, and from the planar
  equations (Paper B)
- :mod:`.tyre_forces`   F_x, F_z per wheel, F_y per axle (Paper A)
- :mod:`.friction`      μ and slip stiffness per excitation window (Paper C, sec. 3.6);
  :mod:`.friction_fit` its per-window fits
- :mod:`.tyres`         the tyre models they fit: brush (eq. 3.36), its least-squares fit, a Magic
  Formula curve
- :mod:`.rls`           recursive least squares with forgetting (the parameter estimators' math)
- :mod:`.crlb`          the Cramér–Rao lower bound of the brush model's (μ, C) (sec. 3.6.2)
- :mod:`.persistence`   learned parameters per ``vehicle.id`` on disk
- :mod:`._common`       vehicle constants, options, helpers the estimators share

The excitation planner, which runs last in the chain but drives the car, is in :mod:`canest.control`.
"""
from .base import Estimate, Estimator, TickInputs

__all__ = ["Estimate", "Estimator", "TickInputs"]
