"""Estimators: one small module per thesis method, each stepping on fixed-rate ticks.

See :mod:`canest.estimators.base` for the interface (``Estimator.step(t, inputs, upstream)``).
"""
from .base import Estimate, Estimator, TickInputs

__all__ = ["Estimate", "Estimator", "TickInputs"]
