"""The excitation planner's gates as kernels: each a function of the tick's input arrays
(``x`` values, ``ok`` valid flags, ``age`` ages over :data:`.planner_layout.ROLES`), the
upstream estimates ``up`` and the parameters ``p`` (:mod:`.planner_layout`).

What each gate means is :mod:`canest.control.gates`'s; these compute it. The arrays may also be
Python lists (the kernels' Python path reads them as lists, :func:`view`): only indexing.
"""
from __future__ import annotations

import math

from .fp import sq
from .jit import kernel
from .planner_layout import (ABS_ACTIVE, ACCEL_PEDAL, ACCEL_Y, BRAKE_P, BRAKE_P_FL, BRAKE_P_FR,
                             BRAKE_P_RL, BRAKE_P_RR, BRAKE_PEDAL, EM_FRONT, EM_REAR, ESC_ACTIVE,
                             FX_MAX_FRONT, FX_MAX_REAR, G_ABS, G_ACCEL_PEDAL, G_BRAKE, G_ESC,
                             G_LATERAL_ACCEL, G_SIGNALS, G_SPEED_WINDOW, G_STEERING, G_TCS,
                             G_YAW_RATE, MAX_ACCEL_PEDAL, MAX_BRAKE_PRESSURE_PA,
                             MAX_LATERAL_ACCEL_MPS2, MAX_SIGNAL_AGE_S, MAX_SPEED_MPS,
                             MAX_STEERING_WHEEL_ANGLE_RAD, MAX_YAW_RATE_RAD_S, MIN_SPEED_MPS,
                             N_CHECKED, N_REQUIRED, SLIP_LEAD_S, STEERING, TCS_ACTIVE,
                             TCS_MIN_SLIP_SPEED_MPS, TCS_SLIP_MARGIN, TCS_SLIP_THRESHOLD, UP_SLIP_FL,
                             UP_VX, UNDERSTEER_GRADIENT, VEH_I_F, VEH_I_R, VEH_I_S, VEH_L, VEH_R,
                             WS_FL, WS_FR, WS_RL, WS_RR, YAW_RATE)


def _tolist(a):
    return a if a.__class__ is list else a.tolist()


@kernel(python=_tolist)
def view(a):
    """The array to compute on: compiled, the array itself; as Python, its elements as a list
    (Python floats and ints: the arithmetic of the Python code the kernels replace, at its
    speed, not numpy scalars'), or the list itself where the caller holds lists.
    :func:`store` writes a list back."""
    return a


def _store_list(a, s):
    if a is not s:
        a[:] = s


@kernel(python=_store_list)
def store(a, s):
    """Write ``s`` (what :func:`view` gave for ``a``) back into ``a``: compiled, ``s`` is ``a``."""
    return None


def _blank_list(g):
    return [-1] * len(g)


@kernel(python=_blank_list)
def blank_gates(g):
    """This tick's gates, none evaluated yet (-1), to compute on as :func:`view` gives them."""
    g[:] = -1
    return g


@kernel
def pmax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN first stays)."""
    return b if b > a else a


@kernel
def pmin(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@kernel
def get(x, ok, i):
    """``TickInputs.get``: the value when valid, else NaN."""
    return x[i] if ok[i] == 1 else math.nan


@kernel
def small(x, ok, i, lim):
    v = x[i] if ok[i] == 1 else math.nan
    return math.isfinite(v) and abs(v) <= lim


@kernel
def flag_off(x, ok, i):
    """A flag that is not mapped, or reads below 0.5."""
    if ok[i] == -1:
        return True
    v = x[i] if ok[i] == 1 else math.nan
    return math.isfinite(v) and v < 0.5


@kernel
def signals_fresh(ok, age, lim):
    """Every required input valid and at most ``lim`` old, every optional one that is mapped
    too, and both motors' torque mapped."""
    for i in range(N_CHECKED):
        if ok[i] == 1:
            if not age[i] <= lim:
                return False
        elif i < N_REQUIRED or ok[i] == 0:
            return False
    return ok[EM_FRONT] != -1 and ok[EM_REAR] != -1


@kernel
def brakes_small(x, ok, lim, rear_allow):
    """Every mapped brake pressure within ``lim`` (the rear ones and a single line pressure
    within ``lim + rear_allow``) and the brake pedal off."""
    if not flag_off(x, ok, BRAKE_PEDAL):
        return False
    for i in (BRAKE_P, BRAKE_P_FL, BRAKE_P_FR, BRAKE_P_RL, BRAKE_P_RR):
        if ok[i] != -1:
            rear = i == BRAKE_P or i == BRAKE_P_RL or i == BRAKE_P_RR
            if not small(x, ok, i, lim + (rear_allow if rear else 0.0)):
                return False
    return True


@kernel
def instant_gates(g, x, ok, age, p):
    """The gates that hold or fail from this tick's signals alone, into ``g``."""
    g[G_SIGNALS] = 1 if signals_fresh(ok, age, p[MAX_SIGNAL_AGE_S]) else 0
    v = 0.25 * (0.0 + get(x, ok, WS_FL) + get(x, ok, WS_FR) + get(x, ok, WS_RL)
                + get(x, ok, WS_RR)) * p[VEH_R]
    g[G_SPEED_WINDOW] = 1 if math.isfinite(v) and p[MIN_SPEED_MPS] <= v <= p[MAX_SPEED_MPS] else 0
    g[G_STEERING] = 1 if small(x, ok, STEERING, p[MAX_STEERING_WHEEL_ANGLE_RAD]) else 0
    g[G_YAW_RATE] = 1 if small(x, ok, YAW_RATE, p[MAX_YAW_RATE_RAD_S]) else 0
    g[G_LATERAL_ACCEL] = 1 if small(x, ok, ACCEL_Y, p[MAX_LATERAL_ACCEL_MPS2]) else 0
    g[G_ACCEL_PEDAL] = 1 if (ok[ACCEL_PEDAL] == -1
                             or small(x, ok, ACCEL_PEDAL, p[MAX_ACCEL_PEDAL])) else 0
    brake = brakes_small(x, ok, p[MAX_BRAKE_PRESSURE_PA], 0.0)
    g[G_BRAKE] = 1 if brake else 0
    g[G_ABS] = 1 if flag_off(x, ok, ABS_ACTIVE) else 0
    g[G_ESC] = 1 if flag_off(x, ok, ESC_ACTIVE) else 0
    g[G_TCS] = 1 if flag_off(x, ok, TCS_ACTIVE) else 0


@kernel
def trusted(x, ok, up, p):
    """Inputs that are valid and fresh but not measurements: a motor torque beyond what a tyre
    can transmit, or a wheel the velocity estimator no longer trusts (``slip_<w>`` invalid
    while ``vx_mps`` is valid)."""
    for i, ratio, lim in ((EM_FRONT, p[VEH_I_F], p[FX_MAX_FRONT]),
                          (EM_REAR, p[VEH_I_R], p[FX_MAX_REAR])):
        if ok[i] != -1:
            tq = x[i] if ok[i] == 1 else math.nan
            if math.isfinite(tq) and abs(tq) * ratio / 2.0 / p[VEH_R] > lim:
                return False
    if up[UP_VX + 1] == 1.0:
        for w in range(4):
            if up[UP_SLIP_FL + 3 * w + 1] == 0.0:
                return False
    return True


@kernel
def tcs_near(h, n, v, p):
    """The highest front wheel slip (``h``: ``n`` rows of ``(t, slip)``, oldest first),
    extrapolated ``slip_lead_s`` ahead by its rate over those rows, reaches the car's TCS
    threshold less ``tcs_slip_margin``."""
    m = 0
    s_now = tsum = xsum = 0.0
    for i in range(n):
        if math.isfinite(h[2 * i + 1]):
            m += 1
            tsum += h[2 * i]
            xsum += h[2 * i + 1]
            s_now = h[2 * i + 1]
    if m == 0:
        return False
    rate = 0.0
    if m >= 5:
        tm, xm = tsum / m, xsum / m
        den = num = 0.0
        for i in range(n):
            if math.isfinite(h[2 * i + 1]):
                den += sq(h[2 * i] - tm)
                num += (h[2 * i] - tm) * (h[2 * i + 1] - xm)
        if den > 0:
            rate = pmax(0.0, num / den)
    thr = pmax(p[TCS_SLIP_THRESHOLD], p[TCS_MIN_SLIP_SPEED_MPS] / pmax(v, 1.0)) - p[TCS_SLIP_MARGIN]
    return s_now + rate * p[SLIP_LEAD_S] >= thr


@kernel
def yaw_ref(x, ok, v, p):
    """The yaw rate the driver's steering asks for, r_ref = v δ / (L + K v²)."""
    sw = x[STEERING] if ok[STEERING] == 1 else math.nan
    if not (math.isfinite(sw) and math.isfinite(v)):
        return math.nan
    return v * (sw / p[VEH_I_S]) / (p[VEH_L] + p[UNDERSTEER_GRADIENT] * v * v)
