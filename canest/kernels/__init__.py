"""canest's kernels: the estimators' per-tick math as pure functions over plain arrays.

A kernel takes its state (a vector, a covariance) and its inputs as numpy arrays and updates the
state in place; it uses only what numba compiles (array arithmetic, ``@``, ``np.linalg``,
loops over scalars), so the one function runs both as Python and compiled (:mod:`.jit`). The
estimators are small classes around them (:mod:`canest.estimators`), as filterpy's filters are
around their equations.

- :mod:`.kalman`: the Kalman filter's time update and the Schmidt–Kalman consider update, and
  the covariance repairs the velocity filter needs.
- :mod:`.velocity`: the velocity estimator's whole tick (and a block of ticks), on
  :mod:`.velocity_screen` (its measurements screened) and :mod:`.velocity_layout` (what each
  entry of its arrays is).
- :mod:`.rls`: recursive least squares with forgetting, the bound and consider parameters;
  :mod:`.inertial` and :mod:`.brake_torque`: those estimators' whole ticks on it, with
  :mod:`.arrays` (what they share: scalar access that is fast as Python too, numpy's
  summation, block averages, the tick's inputs).
- :mod:`.tyre_forces`: the tyre-force estimator's whole tick (F_z, F_x per wheel, F_y per axle
  and wheel), its arrays named in :mod:`.tyre_forces_layout`.
- :mod:`.planar_inertia`: the planar inertia estimator's whole tick (the sample of the planar
  equations, its gate, the block average, the RLS update, l_f and I_z), and a block of ticks.
- :mod:`.fp`: ``x ** 2`` and ``math.hypot`` with CPython's bits, compiled too.
- :mod:`.planner`: the excitation planner's tick (the state machine, the ramp, the abort
  conditions), on :mod:`.planner_gates` (its gates, and the lists its Python path computes on)
  and :mod:`.planner_layout` (its arrays).
"""
