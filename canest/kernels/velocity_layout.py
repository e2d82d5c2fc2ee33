"""The velocity kernel's arrays: what each index of its parameters, state, inputs and outputs is.

:mod:`.velocity`'s ``step`` takes plain arrays only; this module names their entries (module
constants, which numba compiles as constants) and builds them:

- ``prm`` (float64): the ``[estimators.velocity]`` options, one entry per option key (the
  ``accel_check_slope_range`` pair as two), then the vehicle constants the filter uses;
  :func:`params` builds it once from the options dict.
- the state (:func:`new_state`): the filter's ``x`` (4×1) and ``P`` (4×4); ``sf`` (float64),
  ``si`` (int64) and ``sb`` (bool) for everything else the estimator carries from tick to tick;
  ``hist``, the last 2 s of ``(t, v̂_x)`` for the GPS fix's latency, and ``buf``, a stop's
  ``(t, a_x)`` not counted yet, as ring buffers of :data:`RING` rows (their head and length in
  ``si``).
- the tick's inputs: ``vals``, ``valid`` and ``ages`` over :data:`ROLES` (``valid``: 1 valid, 0
  invalid or stale, -1 not mapped at all; ``vals`` is read only where valid).
- ``out`` (:data:`N_OUT` × 4): value, std, valid (0/1), t_updated of each of :data:`OUTPUTS`.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

WHEELS = ("fl", "fr", "rl", "rr")

# ---- prm: the options, in the order of VelocityEstimator's DEFAULTS ---------------------------
OPTION_KEYS = (
    "wheel_speed_std_mps", "wheel_speed_latency_s", "wheel_speed_latency_std_s",
    "wheel_tooth_angle_rad", "wheel_edge_lag_max_s", "gps_speed_std_mps", "accel_noise_std_mps2",
    "bias_random_walk_mps2_per_sqrt_s", "slip_stiffness_per_load", "slip_compensation_uncertainty",
    "brake_slip_uncertainty", "brake_slip_per_bar", "max_wheel_slip_uncertainty",
    "wheel_radius_rel_std", "wheel_radius_random_walk_per_sqrt_s", "slip_error_time_constant_s",
    "axle_split_mps", "axle_split_rel", "axle_split_hold_s", "accel_check_time_constant_s",
    "accel_check_min_var", "accel_check_slope_range", "frozen_s", "wheel_jump_mps2",
    "accel_max_mps2", "frozen_zero_s", "gate_sigma", "gate_min_mps", "gate_rel",
    "standstill_speed_radps", "standstill_max_accel_mps2", "standstill_confirm_s",
    "wheel_speed_floor_mps", "standstill_max_speed_mps", "standstill_creep_s",
    "standstill_std_mps", "gps_latency_s", "standstill_grade_std_rad", "offset_prior_std_mps2",
    "offset_gate_sigma", "valid_std_mps", "pitch_gradient_rad_per_g",
    "pitch_gradient_std_rad_per_g", "roll_gradient_rad_per_g", "roll_gradient_std_rad_per_g",
    "cornering_accel_lever_m")

(WHEEL_SPEED_STD_MPS, WHEEL_SPEED_LATENCY_S, WHEEL_SPEED_LATENCY_STD_S,
 WHEEL_TOOTH_ANGLE_RAD, WHEEL_EDGE_LAG_MAX_S, GPS_SPEED_STD_MPS, ACCEL_NOISE_STD_MPS2,
 BIAS_RANDOM_WALK_MPS2_PER_SQRT_S, SLIP_STIFFNESS_PER_LOAD, SLIP_COMPENSATION_UNCERTAINTY,
 BRAKE_SLIP_UNCERTAINTY, BRAKE_SLIP_PER_BAR, MAX_WHEEL_SLIP_UNCERTAINTY,
 WHEEL_RADIUS_REL_STD, WHEEL_RADIUS_RANDOM_WALK_PER_SQRT_S, SLIP_ERROR_TIME_CONSTANT_S,
 AXLE_SPLIT_MPS, AXLE_SPLIT_REL, AXLE_SPLIT_HOLD_S, ACCEL_CHECK_TIME_CONSTANT_S,
 ACCEL_CHECK_MIN_VAR, ACCEL_CHECK_SLOPE_RANGE, ACCEL_CHECK_SLOPE_RANGE_HI, FROZEN_S,
 WHEEL_JUMP_MPS2, ACCEL_MAX_MPS2, FROZEN_ZERO_S, GATE_SIGMA, GATE_MIN_MPS, GATE_REL,
 STANDSTILL_SPEED_RADPS, STANDSTILL_MAX_ACCEL_MPS2, STANDSTILL_CONFIRM_S,
 WHEEL_SPEED_FLOOR_MPS, STANDSTILL_MAX_SPEED_MPS, STANDSTILL_CREEP_S,
 STANDSTILL_STD_MPS, GPS_LATENCY_S, STANDSTILL_GRADE_STD_RAD, OFFSET_PRIOR_STD_MPS2,
 OFFSET_GATE_SIGMA, VALID_STD_MPS, PITCH_GRADIENT_RAD_PER_G,
 PITCH_GRADIENT_STD_RAD_PER_G, ROLL_GRADIENT_RAD_PER_G, ROLL_GRADIENT_STD_RAD_PER_G,
 CORNERING_ACCEL_LEVER_M,
 # the vehicle: wheel radius, half the track, g, steering ratio, gear ratios, static wheel loads
 VEH_R, VEH_HALF_S, VEH_G, VEH_I_S, VEH_I_F, VEH_I_R, FZ_FRONT, FZ_REAR,
 N_PRM) = range(56)
ACCEL_CHECK_SLOPE_RANGE_LO = ACCEL_CHECK_SLOPE_RANGE     # the range's low end; _HI its high end

# ---- sf: float state ----------------------------------------------------------------------
(T_PREV,            # the last tick's time
 LAST_ACCEPT_T,     # last tick a measurement was taken
 V_DOT,             # dv_x/dt of the last tick (ages the wheel-speed samples)
 SLIP_REL,          # std of the wheels' shared slip-model error, last tick
 LAST_WHEEL_T,      # last tick a wheel speed was taken
 AXLE_SPLIT_T,      # last tick the axles disagreed
 CONSENSUS_SINCE,   # wheels agreeing (a re-anchor) since
 OFFSET, OFFSET_VAR,   # the accelerometer offset b and its variance (persisted)
 ZERO_SINCE,        # all usable wheels at zero and a_x quiet since
 STILL_SINCE,       # the standstill (zero-velocity updates) since
 STOP_SUM,          # Σ a_x of the stop's counted samples
 GPS_PREV_AGE,      # the age of the GPS speed last tick (a new fix is younger)
 GPS_LAST_T,        # last GPS fix taken
 A_LP, T_A,         # the a_x check: a_x low-passed, its time
 ST_X, ST_Y, ST_XX, ST_XY, ST_N,   # its weighted sums: dv/dt, a_x, their squares and product, weight
 SLOPE,             # its regression slope
 DIRTY_T,           # last tick the wheels were not all clean references
 ACC_DV,            # 3 entries: the wheels' mean speed's low-passed derivative (y, t, value)
 ) = range(24)
LAST_RAW = 26       # 4 entries each: the raw wheel speed, when it last changed, its time
CHANGED_T = 30
T_RAW = 34
GOOD_SINCE = 38     # 4: the innovation gate's hysteresis, agreeing since
DW = 42             # 12: each wheel's ω̇ (low-passed derivative: y, t, value of wheel i at DW + 3 i)
TIMING_VAR = 54     # the variance of v̇ σ_τ the wheels taken last shared (edge lag, latency)
TURN_SQ = 55        # ψ̇² low-passed: how much of a turn β may have learnt
BETA_SHORT = 56     # β measured directly over the last seconds (a_x less the wheels' dv/dt)
N_SF = 57

# ---- si: integer state --------------------------------------------------------------------
(STOP_N, GPS_REJECTS, OFFSET_STOPS, OFFSET_REJECTED_STOPS, HIST_HEAD, HIST_LEN, BUF_HEAD,
 BUF_LEN, N_SI) = range(9)

# ---- sb: flags ----------------------------------------------------------------------------
INITIALIZED, ACCEL_IN_RANGE, PLAUSIBLE = range(3)
FROZEN = 3          # 4 each: frozen sensor, implausible step seen, outside the innovation gate
JUMPED = 7
BAD = 11
N_SB = 15

RING = 1024         # rows of hist and buf: 2 s of ticks at up to 500 Hz

# ---- the tick's inputs --------------------------------------------------------------------
ROLES = tuple(f"wheel_speed_{w}" for w in WHEELS) + (
    "accel_x", "gps_speed", "yaw_rate", "steering_wheel_angle", "em_torque_front",
    "em_torque_rear") + tuple(f"brake_pressure_{w}" for w in WHEELS) + (
    "brake_pressure", "abs_active", "ice_torque")
(IN_WHEEL_SPEED, _, _, _, IN_ACCEL_X, IN_GPS_SPEED, IN_YAW_RATE, IN_STEERING_WHEEL_ANGLE,
 IN_EM_TORQUE_FRONT, IN_EM_TORQUE_REAR, IN_BRAKE_PRESSURE_W, _, _, _, IN_BRAKE_PRESSURE,
 IN_ABS_ACTIVE, IN_ICE_TORQUE, N_IN) = range(18)

# ---- out: the estimates, in the order the estimator publishes them --------------------------
OUTPUTS = (("vx_mps",) + tuple(f"slip_{w}" for w in WHEELS)
           + tuple(f"wheel_accel_{w}_radps2" for w in WHEELS)
           + ("accel_offset_x_mps2", "road_grade_rad", "accel_bias_x_mps2", "wheel_radius_scale",
              "vx_wheel_frame_mps", "pitch_gradient_rad_per_g", "roll_gradient_rad_per_g",
              "standstill", "accel_x_plausible", "accel_x_slope"))
(OUT_VX, OUT_SLIP, _, _, _, OUT_WHEEL_ACCEL, _, _, _, OUT_OFFSET, OUT_GRADE, OUT_BIAS,
 OUT_SCALE, OUT_VX_WHEEL_FRAME, OUT_PITCH_GRADIENT, OUT_ROLL_GRADIENT, OUT_STANDSTILL,
 OUT_ACCEL_PLAUSIBLE, OUT_ACCEL_SLOPE, N_OUT) = range(20)


def params(opt: Mapping[str, Any], vc: Any) -> np.ndarray:
    """``prm`` from the options dict and the :class:`~canest.estimators._common.VehicleConstants`."""
    prm = np.empty(N_PRM)
    i = 0
    for key in OPTION_KEYS:
        v = opt[key]
        if key == "accel_check_slope_range":
            prm[i], prm[i + 1] = float(v[0]), float(v[1])
            i += 2
        else:
            prm[i] = float(v)
            i += 1
    if prm[CORNERING_ACCEL_LEVER_M] == 0.0:
        prm[CORNERING_ACCEL_LEVER_M] = vc.L
    static_front = vc.m * vc.g * (vc.L - vc.l_f) / vc.L
    prm[VEH_R:] = (vc.R, vc.S / 2.0, vc.g, vc.i_s, vc.i_f, vc.i_r, static_front / 2,
                   (vc.m * vc.g - static_front) / 2)
    return prm


def new_state(prm: np.ndarray) -> tuple:
    """A fresh estimator's ``(x, P, sf, si, sb, hist, buf)``: nothing seen, the priors."""
    x = np.zeros((4, 1))
    P = np.diag([100.0, prm[OFFSET_PRIOR_STD_MPS2] ** 2 + 0.05 ** 2,
                 prm[WHEEL_RADIUS_REL_STD] ** 2, 1e-8])
    nan, inf = math.nan, math.inf
    sf = np.zeros(N_SF)
    sf[[T_PREV, CONSENSUS_SINCE, ZERO_SINCE, STILL_SINCE, A_LP, T_A, SLOPE, BETA_SHORT]] = nan
    sf[[LAST_ACCEPT_T, LAST_WHEEL_T, AXLE_SPLIT_T, GPS_LAST_T, DIRTY_T]] = -inf
    sf[GPS_PREV_AGE] = inf
    sf[OFFSET_VAR] = prm[OFFSET_PRIOR_STD_MPS2] ** 2
    sf[ACC_DV:ACC_DV + 3] = nan
    sf[LAST_RAW:LAST_RAW + 12] = nan       # LAST_RAW, CHANGED_T, T_RAW
    sf[DW:DW + 12] = nan
    si = np.zeros(N_SI, dtype=np.int64)
    sb = np.zeros(N_SB, dtype=np.bool_)
    sb[ACCEL_IN_RANGE] = sb[PLAUSIBLE] = True
    return x, P, sf, si, sb, np.zeros((RING, 2)), np.zeros((RING, 2))
