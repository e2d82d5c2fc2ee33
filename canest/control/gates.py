"""The excitation planner's safety gates: when a ramp may start, and when it must stop.

Entry gates (each named, thresholds in ``[planner]``, :class:`canest.config.Planner`):
``signals`` (every input valid and refreshed within ``max_signal_age_s``, both motors' torque
mapped), ``steering``,
``yaw_rate``, ``lateral_accel`` (straight driving), ``long_accel`` (near-constant speed),
``grade`` (the recent mean pitch rate, τ 0.5 s: a steady road grade),
``speed_window``, ``accel_pedal``, ``brake`` (small driver inputs), ``abs``, ``esc``, ``tcs`` (no
stability-system activity), ``recent_estimate`` (no valid μ within ``refresh_time_s`` *and*
``refresh_distance_m``), ``cooldown``, ``crlb`` (a ramp within the torque and rate limits meets
``target_std_mu``) and ``enabled``.

Abort conditions (RAMP and DONE; each drops the request at once, the reason is published):
the entry gates that are instantaneous (signals — also a motor torque beyond what a tyre can
transmit, or a wheel the velocity estimator distrusts —, steering, yaw rate, a_y, speed window,
pedal, brake — during a brake hold the rear pressures up to the recent requests —, ABS/ESC/TCS),
and, relative to the ramp start, ``accel_pedal`` change, ``speed_change``
(v̂ₜ₀ + ∫(a_x − β̂) dt), ``heading_change`` (∫ (r − r_ref) dt: the yaw the driver did not steer, r_ref = v δ/(L + K v²),
the gyro offset seen while armed removed), ``lateral_deviation`` (∫ v sin ψ dt), ``grade_change``
(∫ pitch rate dt: a grade change would read as acceleration in the ramp's velocity),
``front_slip``/``rear_slip`` against that velocity, and ``fault`` (the measured front motor
torque does not follow the request, the rear brake lines do not follow a brake hold's, a gap in
the ticks, an internal error).

Each gate is a function of the tick's inputs, the planner's options (a
:class:`canest.config.Planner`) and the vehicle constants, computed by the planner's kernels
(:mod:`canest.kernels.planner_gates`, :mod:`canest.kernels.planner`), which also hold the state
the ramp-relative conditions integrate. This module names them and their codes.
"""
from __future__ import annotations

#: ABORT_REASON codes of CANEST_EXCITATION_REQ (0: none)
ABORT_CODES = {"steering": 1, "yaw_rate": 2, "lateral_accel": 3, "lateral_deviation": 4,
               "heading_change": 5, "speed_window": 6, "speed_change": 7, "accel_pedal": 8,
               "brake": 9, "abs": 10, "esc": 11, "tcs": 12, "front_slip": 13, "rear_slip": 14,
               "signals": 15, "fault": 16, "long_accel": 17, "disabled": 18, "grade_change": 19}

REQUIRED = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "yaw_rate",
            "steering_wheel_angle", "accel_x", "accel_y")
#: checked when the config maps them (a car without the signal cannot report that input)
CHECKED_IF_MAPPED = ("accel_pedal", "brake_pedal", "brake_pressure", "brake_pressure_fl",
                     "brake_pressure_fr", "brake_pressure_rl", "brake_pressure_rr", "abs_active",
                     "esc_active", "tcs_active", "em_torque_front", "em_torque_rear", "pitch_rate")
BRAKE_ROLES = ("brake_pressure", "brake_pressure_fl", "brake_pressure_fr", "brake_pressure_rl",
               "brake_pressure_rr")
#: entry gates in the order they are reported (the first failing one is ``blocked_by``)
ENTRY_GATES = ("enabled", "signals", "speed_window", "steering", "yaw_rate", "lateral_accel",
               "long_accel", "grade", "accel_pedal", "brake", "abs", "esc", "tcs", "cooldown",
               "recent_estimate", "crlb")
#: the instantaneous gates that also abort a running excitation
INSTANT_GATES = ("signals", "speed_window", "steering", "yaw_rate", "lateral_accel", "accel_pedal",
                 "brake", "abs", "esc", "tcs")
#: a motor torque whose wheel force would exceed this × the wheel's static load is no measurement
#: (a sensor at full scale): the ``signals`` gate fails (as tyre_forces' max_fx_per_static_load)
MAX_FX_PER_STATIC_LOAD = 2.5
