"""Control: what canest asks of the car, not what it estimates.

- :mod:`.planner`  :class:`~.planner.ExcitationPlanner`, the active-excitation state machine and its
  torque requests (CANEST_EXCITATION_REQ)
- :mod:`.gates`    its safety gates: entry gates, abort conditions, their ABORT_REASON codes
- :mod:`.plan`     the ramp the CRLB sizes: peak utilization, samples, torque and rate limits

The planner runs last in the estimator chain (:mod:`canest.estimators.chain`), reading the
estimates of the same tick; the gateway (:mod:`canest.gateway`) sends its requests only when
``[gateway]`` enables actuation.
"""
