"""Tyre models the estimators fit: longitudinal force against slip.

- :mod:`.brush`      the brush model, thesis eq. 3.36: force, partial derivatives, sliding limit,
  utilization (used by the CRLB, the friction fits and the excitation plan)
- :mod:`.brush_fit`  nonlinear least-squares fit of the brush model's (μ, C) to force-vs-slip data
- :mod:`.mf`         a Magic Formula curve with a shape (slope C at zero slip, peak μ F_z)

The simulator's truth tyre is :mod:`canest.sim.tyre` (a combined-slip Magic Formula); these are
the models the estimators assume.
"""
