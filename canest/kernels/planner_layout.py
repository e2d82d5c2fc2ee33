"""The excitation planner kernel's arrays: what each index of its parameters, state, inputs and
outputs is.

:mod:`.planner`'s ``step`` takes plain 1-D arrays only; this module names their entries (module
constants, which numba compiles as constants) and builds them:

- ``prm`` (float64): the ``[planner]`` options the tick uses and the vehicle constants, built
  once by :func:`params` (the expressions the thresholds need computed here, once, as Python
  computes them).
- the state (:func:`new_state`): ``sf`` (float64) for everything the planner carries from tick
  to tick (its state, the ramp's references and integrals, the recent means, the latest μ, the
  request, this tick's events), ``hist``: the ramp's recent highest front wheel slips
  (:data:`SLIP_CAP` rows of ``(t, slip)``) then its recent rear brake requests
  (``(t, pressure)``, as many rows as :func:`brake_cap` gives), each list oldest first, its
  length in ``sf``.
- ``g`` (int8, :data:`GATES`): this tick's gates, 1 holds, 0 fails, -1 not evaluated.
- the tick's inputs: ``vals``, ``valid``, ``ages`` over :data:`ROLES` (as
  :meth:`~canest.estimators.base.TickInputs.fill` fills them: ``valid`` 1 valid, 0 invalid, -1
  not mapped), ``up`` the upstream estimates of :data:`UPSTREAM`, three entries each (value,
  valid 1/0 or -1 when absent, t_updated).
- ``out`` (float64, :data:`OUTPUTS`): the published values.
"""
from __future__ import annotations

import math

import numpy as np

from ..control.gates import ABORT_CODES, MAX_FX_PER_STATIC_LOAD

# ---- inputs ------------------------------------------------------------------------------------
ROLES = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "yaw_rate",
         "steering_wheel_angle", "accel_x", "accel_y",
         "accel_pedal", "brake_pedal", "brake_pressure", "brake_pressure_fl", "brake_pressure_fr",
         "brake_pressure_rl", "brake_pressure_rr", "abs_active", "esc_active", "tcs_active",
         "em_torque_front", "em_torque_rear", "pitch_rate", "gps_latitude", "gps_longitude")
(WS_FL, WS_FR, WS_RL, WS_RR, YAW_RATE, STEERING, ACCEL_X, ACCEL_Y,
 ACCEL_PEDAL, BRAKE_PEDAL, BRAKE_P, BRAKE_P_FL, BRAKE_P_FR, BRAKE_P_RL, BRAKE_P_RR,
 ABS_ACTIVE, ESC_ACTIVE, TCS_ACTIVE, EM_FRONT, EM_REAR, PITCH_RATE, GPS_LAT, GPS_LON,
 N_IN) = range(24)
N_REQUIRED = 8              # ROLES[:8]: gates.REQUIRED; ROLES[8:21]: gates.CHECKED_IF_MAPPED
N_CHECKED = 21

UPSTREAM = ("vx_mps", "accel_bias_x_mps2", "mu", "axle", "slip_stiffness", "slip_fl", "slip_fr",
            "slip_rl", "slip_rr")
UP_VX, UP_BIAS, UP_MU, UP_AXLE, UP_CS, UP_SLIP_FL, N_UP = 0, 3, 6, 9, 12, 15, 27   # × 3 entries

# ---- gates -------------------------------------------------------------------------------------
GATES = ("signals", "speed_window", "steering", "yaw_rate", "lateral_accel", "accel_pedal",
         "brake", "abs", "esc", "tcs", "long_accel", "enabled", "cooldown", "grade",
         "recent_estimate", "crlb", "speed_change", "heading_change", "lateral_deviation",
         "grade_change", "front_slip", "rear_slip", "fault")
(G_SIGNALS, G_SPEED_WINDOW, G_STEERING, G_YAW_RATE, G_LATERAL_ACCEL, G_ACCEL_PEDAL, G_BRAKE,
 G_ABS, G_ESC, G_TCS, G_LONG_ACCEL, G_ENABLED, G_COOLDOWN, G_GRADE, G_RECENT_ESTIMATE, G_CRLB,
 G_SPEED_CHANGE, G_HEADING_CHANGE, G_LATERAL_DEVIATION, G_GRADE_CHANGE, G_FRONT_SLIP,
 G_REAR_SLIP, G_FAULT, N_GATES) = range(24)
#: gates.ENTRY_GATES, in report order
ENTRY = (G_ENABLED, G_SIGNALS, G_SPEED_WINDOW, G_STEERING, G_YAW_RATE, G_LATERAL_ACCEL,
         G_LONG_ACCEL, G_GRADE, G_ACCEL_PEDAL, G_BRAKE, G_ABS, G_ESC, G_TCS, G_COOLDOWN,
         G_RECENT_ESTIMATE, G_CRLB)
#: the abort conditions in the order they are checked: gates.INSTANT_GATES, then those
#: relative to the ramp start (the pedal's change in place of its instant gate)
ABORTS = (G_SIGNALS, G_SPEED_WINDOW, G_STEERING, G_YAW_RATE, G_LATERAL_ACCEL, G_ACCEL_PEDAL,
          G_BRAKE, G_ABS, G_ESC, G_TCS, G_ACCEL_PEDAL, G_SPEED_CHANGE, G_HEADING_CHANGE,
          G_LATERAL_DEVIATION, G_GRADE_CHANGE, G_FRONT_SLIP, G_REAR_SLIP, G_FAULT)
#: each gate's ABORT_REASON code (0: a gate that does not abort); reasons that are not gates
GATE_CODES = tuple(ABORT_CODES.get(name, 0) for name in GATES)
R_DISABLED, R_FAULT = ABORT_CODES["disabled"], ABORT_CODES["fault"]

# ---- prm ---------------------------------------------------------------------------------------
OPTION_KEYS = (
    "max_signal_age_s", "max_accel_pedal", "max_brake_pressure_pa", "min_speed_mps",
    "max_speed_mps", "max_steering_wheel_angle_rad", "max_yaw_rate_rad_s",
    "max_lateral_accel_mps2", "max_long_accel_mps2", "max_pitch_rate_rad_s", "enabled",
    "abort_hold_s", "cooldown_s", "arm_s", "max_accel_pedal_change", "max_speed_change_mps",
    "max_heading_change_rad", "max_lateral_deviation_m", "max_grade_change_rad", "max_slip",
    "max_rear_slip", "target_slip", "ramp_down_s", "max_front_torque_nm", "max_rear_brake_pa",
    "max_rear_torque_nm", "refresh_time_s", "refresh_distance_m", "understeer_gradient",
    "tcs_slip_threshold", "tcs_min_slip_speed_mps", "tcs_slip_margin", "slip_lead_s")
(MAX_SIGNAL_AGE_S, MAX_ACCEL_PEDAL, MAX_BRAKE_PRESSURE_PA, MIN_SPEED_MPS, MAX_SPEED_MPS,
 MAX_STEERING_WHEEL_ANGLE_RAD, MAX_YAW_RATE_RAD_S, MAX_LATERAL_ACCEL_MPS2, MAX_LONG_ACCEL_MPS2,
 MAX_PITCH_RATE_RAD_S, ENABLED, ABORT_HOLD_S, COOLDOWN_S, ARM_S, MAX_ACCEL_PEDAL_CHANGE,
 MAX_SPEED_CHANGE_MPS, MAX_HEADING_CHANGE_RAD, MAX_LATERAL_DEVIATION_M, MAX_GRADE_CHANGE_RAD,
 MAX_SLIP, MAX_REAR_SLIP, TARGET_SLIP, RAMP_DOWN_S, MAX_FRONT_TORQUE_NM, MAX_REAR_BRAKE_PA,
 MAX_REAR_TORQUE_NM, REFRESH_TIME_S, REFRESH_DISTANCE_M, UNDERSTEER_GRADIENT,
 TCS_SLIP_THRESHOLD, TCS_MIN_SLIP_SPEED_MPS, TCS_SLIP_MARGIN, SLIP_LEAD_S,
 # the vehicle: wheel radius, steering ratio, wheelbase, gear ratios; the largest plausible
 # |torque| · i / 2 / R of each motor (gates.MAX_FX_PER_STATIC_LOAD × a wheel's static load);
 # half the tick rate (the grade gate's samples)
 VEH_R, VEH_I_S, VEH_L, VEH_I_F, VEH_I_R, FX_MAX_FRONT, FX_MAX_REAR, HALF_TICKS,
 N_PRM) = range(42)

# ---- sf: float state ---------------------------------------------------------------------------
(STATE, T_STATE, T_PREV, T_PREV_OK, BLOCKED_BY, ABORT_CODE, DISTANCE,
 T_LAST_MU, D_LAST_MU, POS_OK, LAT0, LON0,            # the latest valid μ: when, where
 MU_SEEN_OK, MU_SEEN_T, MU_SEEN_V, MU_HAT, CS_HAT,    # its (t_updated, value); μ, C of the front
 T_COOL_END, TORQUE_FRONT, TORQUE_REAR, BRAKE_REAR_PA, PEAK_REQ,
 T_RAMP0, V0, V_INT, PSI, Y, THETA,                   # the ramp's references and integrals
 PITCH_EMA, YAW_EMA, PITCH_N, PITCH_BIAS, YAW_BIAS, PEDAL0, TQ_FRONT0, T_DONE, TQ_DONE,
 FRONT_SLIP, REAR_SLIP, V_HAT,
 PLAN_PEAK, PLAN_RATE, PLAN_BRAKE, PLAN_GAIN,         # the running plan (PLAN_BRAKE: a brake hold)
 SLIP_N, BRAKE_N,                                     # rows of hist in use
 N_EV, EV0,                                           # this tick's events: kind, code pairs
 ) = range(48)
MAX_EV = 3
N_SF = EV0 + 2 * MAX_EV
SLIP_CAP = 10
# event kinds (the planner's bookkeeping of attempts runs on them)
EV_ARM, EV_RAMP, EV_END, EV_FINISH, EV_DISARM = 1, 2, 3, 4, 5
# EV_END codes (how the ramp ended), EV_FINISH codes (outcome · 100 + abort code)
END_PEAK, END_TARGET, END_TCS = 0, 1, 2
OUT_DONE, OUT_ABORTED = 1, 2
IDLE, ARMED, RAMP, DONE, ABORT, COOLDOWN = range(6)
NEED_PLAN = 1               # step's return: the entry gates but crlb hold, finish() with a plan

# ---- out ---------------------------------------------------------------------------------------
OUTPUTS = ("torque_req_front_nm", "torque_req_rear_nm", "brake_req_rear_bar", "req_state",
           "req_active", "req_abort", "abort_reason")
N_OUT = len(OUTPUTS)
# plan: exists, peak torque, rate, brake hold (1/0), brake gain
N_PLAN = 5


def params(opt, vc, tick_hz: float) -> np.ndarray:
    """``prm`` from the ``[planner]`` options (a :class:`canest.config.Planner`), the vehicle
    constants and the tick rate."""
    vals = [float(getattr(opt, k)) for k in OPTION_KEYS]
    share = ((vc.L - vc.l_f) / vc.L, vc.l_f / vc.L)
    fx = [MAX_FX_PER_STATIC_LOAD * (0.5 * vc.m * vc.g * s) for s in share]
    vals += [vc.R, vc.i_s, vc.L, vc.i_f, vc.i_r, fx[0], fx[1], 0.5 * tick_hz]
    assert len(vals) == N_PRM
    return np.array(vals, dtype=float)


def brake_cap(tick_hz: float) -> int:
    """Rows for the recent brake requests: the ticks of 0.15 s twice over, and 8."""
    return 2 * int(math.ceil(0.15 * tick_hz)) + 8


def new_state(tick_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``sf``, ``hist``, ``g`` and ``out`` of a planner that has seen no tick."""
    sf = np.zeros(N_SF)
    nan, inf = math.nan, -math.inf
    sf[[T_STATE, T_LAST_MU, D_LAST_MU, T_COOL_END]] = inf
    sf[[MU_HAT, CS_HAT, PITCH_EMA, YAW_EMA, PEDAL0, TQ_FRONT0, FRONT_SLIP, REAR_SLIP, V_HAT,
        PLAN_GAIN]] = nan
    sf[BLOCKED_BY] = G_SIGNALS
    hist = np.zeros(2 * (SLIP_CAP + brake_cap(tick_hz)))
    g = np.full(N_GATES, -1, dtype=np.int8)
    return sf, hist, g, np.zeros(N_OUT)
