"""The velocity filter's measurements, screened, as kernels over the arrays of :mod:`.velocity_layout`.

What :mod:`.velocity`'s step feeds its Kalman filter, before the filter sees it:

- :func:`read_inputs` — the wheel speeds, ``a_x`` (an ``|a_x|`` beyond ``accel_max_mps2``, a
  sensor stuck at full scale, is no measurement), ψ̇ and the road-wheel angle;
- :func:`screen_wheels` — each wheel's raw speed over time: a step faster than
  ``wheel_jump_mps2`` at the tread is a sensor fault (the wheel is no reference until it agrees
  with the estimate again), a value unchanged while at least two other wheels moved is a frozen
  sensor (at exactly 0 a locked wheel first, after ``frozen_zero_s`` a failed sensor);
  :func:`wheel_accels`, ω̇ of each usable wheel (eq. 3.32's ω̇_i);
- :func:`ground_speeds` — the ground speed each wheel sees, the left side of the measurement
  equation ``ω_i R cos δ_i ± ψ̇ S/2 = v_x (1 + s_i)``, divided by ``1 + s_i`` expected from the
  known motor torque (``s ≈ F_x / (C_x F_z)``) or from friction braking, with its variance (the
  slip that cannot be predicted adds to it; too much of it and the wheel is no reference);
- :func:`axles_disagree` — one axle driven, the other braked: no wheel is a reference;
- :func:`detect_standstill` — zero wheel speed and a confirmed standstill (``v_x = 0``);
- :func:`gate_passing` — the innovation gate (with hysteresis) a wheel passes to be used;
- :func:`accel_check` — is a_x the derivative of the wheel speeds (a wrong sign or scale in the
  config, a dead sensor)?
"""
from __future__ import annotations

import math

from .fp import hypot, sq
from .jit import kernel
from .velocity_layout import (
    ACC_DV, ACCEL_CHECK_MIN_VAR, ACCEL_CHECK_SLOPE_RANGE_HI, ACCEL_CHECK_SLOPE_RANGE_LO,
    ACCEL_CHECK_TIME_CONSTANT_S, ACCEL_IN_RANGE, ACCEL_MAX_MPS2, A_LP, AXLE_SPLIT_HOLD_S,
    AXLE_SPLIT_MPS, AXLE_SPLIT_REL, AXLE_SPLIT_T, BAD, BRAKE_SLIP_PER_BAR, BRAKE_SLIP_UNCERTAINTY,
    CHANGED_T, DW, FROZEN, FROZEN_S, FROZEN_ZERO_S, FZ_FRONT, FZ_REAR, GATE_MIN_MPS, GATE_REL,
    GATE_SIGMA, GOOD_SINCE, IN_ACCEL_X, IN_BRAKE_PRESSURE, IN_BRAKE_PRESSURE_W, IN_EM_TORQUE_FRONT,
    IN_EM_TORQUE_REAR, IN_ICE_TORQUE, IN_STEERING_WHEEL_ANGLE, IN_WHEEL_SPEED, IN_YAW_RATE, JUMPED,
    LAST_RAW, MAX_WHEEL_SLIP_UNCERTAINTY, PLAUSIBLE, SLIP_COMPENSATION_UNCERTAINTY,
    SLIP_STIFFNESS_PER_LOAD, SLOPE, STANDSTILL_CONFIRM_S, STANDSTILL_MAX_ACCEL_MPS2,
    STANDSTILL_SPEED_RADPS, ST_N, ST_X, ST_XX, ST_XY, ST_Y, T_A, T_RAW, VEH_G, VEH_HALF_S, VEH_I_F,
    VEH_I_R, VEH_I_S, VEH_R, WHEEL_EDGE_LAG_MAX_S, WHEEL_JUMP_MPS2, WHEEL_SPEED_LATENCY_S,
    WHEEL_SPEED_LATENCY_STD_S, WHEEL_SPEED_STD_MPS, WHEEL_TOOTH_ANGLE_RAD, ZERO_SINCE)

_isfinite = math.isfinite
_NAN = math.nan
_INF = math.inf


@kernel
def read_inputs(sb, prm, vals, valid, omega, w_ok):
    """Fill ω and which are finite; returns (a_x, a_x finite, ψ̇, road-wheel angle δ). A role
    reads NaN (ψ̇ and the steering angle 0) where it is not valid."""
    for i in range(4):
        w = vals[IN_WHEEL_SPEED + i] if valid[IN_WHEEL_SPEED + i] == 1 else _NAN
        omega[i] = w
        w_ok[i] = _isfinite(w)
    a_m = vals[IN_ACCEL_X] if valid[IN_ACCEL_X] == 1 else _NAN
    a_ok = _isfinite(a_m)
    in_range = not (a_ok and abs(a_m) > prm[ACCEL_MAX_MPS2])
    sb[ACCEL_IN_RANGE] = in_range
    if not in_range:
        a_m, a_ok = _NAN, False
    psi_dot = vals[IN_YAW_RATE] if valid[IN_YAW_RATE] == 1 else 0.0
    if psi_dot != psi_dot:
        psi_dot = 0.0
    sw = vals[IN_STEERING_WHEEL_ANGLE] if valid[IN_STEERING_WHEEL_ANGLE] == 1 else 0.0
    if sw != sw:
        sw = 0.0
    return a_m, a_ok, psi_dot, sw / prm[VEH_I_S]


@kernel
def screen_wheels(t, omega, w_ok, have_v, v_now, sf, sb, prm, usable):
    """Track the raw values, mark jumped and frozen sensors, release a jumped wheel whose
    ground speed agrees with ``v_now`` (the estimate, if ``have_v``) again; fill ``usable``."""
    R = prm[VEH_R]
    jump_max = prm[WHEEL_JUMP_MPS2]
    for i in range(4):          # when each raw value last changed; steps too fast: jumped
        if not w_ok[i]:
            sf[LAST_RAW + i] = _NAN
            continue
        w = omega[i]
        prev = sf[LAST_RAW + i]
        if w != prev:
            h = t - sf[T_RAW + i]
            if _isfinite(prev) and _isfinite(h) and 0.0 < h <= 0.25 and \
                    abs(w - prev) * R / h > jump_max:
                sb[JUMPED + i] = True
            sf[CHANGED_T + i] = t
            sf[T_RAW + i] = t
            sb[FROZEN + i] = False
        sf[LAST_RAW + i] = w
    mark_frozen(t, omega, w_ok, sf, sb, prm)
    if have_v and (sb[JUMPED] or sb[JUMPED + 1] or sb[JUMPED + 2] or sb[JUMPED + 3]):
        # a wheel that jumped is back when its ground speed agrees with the estimate again
        for i in range(4):
            if sb[JUMPED + i] and w_ok[i] and \
                    abs(omega[i] * R - v_now) <= max(1.0, 0.2 * abs(v_now)):
                sb[JUMPED + i] = False
    for i in range(4):
        usable[i] = w_ok[i] and not sb[FROZEN + i] and not sb[JUMPED + i]


@kernel
def mark_frozen(t, omega, w_ok, sf, sb, prm):
    """Frozen sensors: value unchanged while at least two other wheels moved."""
    n_moved = 0
    for i in range(4):
        c = sf[CHANGED_T + i]
        if _isfinite(c) and t - c < 0.1:
            n_moved += 1
    for i in range(4):
        if not w_ok[i]:
            continue
        c = sf[CHANGED_T + i]
        moved = _isfinite(c) and t - c < 0.1
        others = n_moved - (1 if moved else 0)
        # a wheel at exactly 0 while the others turn is a locked wheel (plausible for a
        # moment); held at 0 for long, or held at any other value, it is a failed sensor
        hold = prm[FROZEN_ZERO_S] if abs(omega[i]) < 1e-9 else prm[FROZEN_S]
        if _isfinite(c) and t - c > hold and others >= 2:
            sb[FROZEN + i] = True


@kernel
def lpd_update(s, k, tau, t, y):
    """Causal derivative of a sampled signal, low-passed with time constant ``tau`` (s):
    ``ẏ ≈ LPF((y_k − y_{k−1}) / dt)``, its state ``(y, t, value)`` at ``s[k:k+3]`` (y NaN: none);
    resets itself across gaps and non-finite samples. Returns the derivative (NaN: none yet)."""
    if not _isfinite(y):
        s[k] = _NAN
        s[k + 2] = _NAN
        return _NAN
    if s[k] != s[k] or not 0.0 < t - s[k + 1] <= 0.25:
        s[k] = y
        s[k + 1] = t
        s[k + 2] = _NAN     # first sample after a gap: no derivative yet
        return _NAN
    dt = t - s[k + 1]
    d = (y - s[k]) / dt
    a = dt / (tau + dt)
    v = s[k + 2]
    v = d if not _isfinite(v) else v + a * (d - v)
    s[k] = y
    s[k + 1] = t
    s[k + 2] = v
    return v


@kernel
def wheel_accels(t, omega, usable, sf, wdot):
    """ω̇ of each usable wheel (eq. 3.32's ω̇_i), NaN for the others."""
    for i in range(4):
        wdot[i] = lpd_update(sf, DW + 3 * i, 0.04, t, omega[i]) if usable[i] else _NAN


@kernel
def sample_age(ages, i, prm, omega):
    """How long before the tick wheel ``i``'s speed was measured, and the std of that: the held
    sample's age plus the sensor latency (0 when unknown) and its edge lag at ``omega`` — half
    the interval between two tooth edges of the sensor ring (an ABS sensor that times its edges
    reports the speed of its last edge interval; a continuous sensor's sample is not old at all;
    the type is unknown, so half an interval old, give or take as much); the std from the
    latency's unknown part and the edge lag."""
    tooth = prm[WHEEL_TOOTH_ANGLE_RAD]
    lag = 0.0
    if tooth > 0.0 and _isfinite(omega):
        lag = min(0.5 * tooth / max(abs(omega), 1e-3), prm[WHEEL_EDGE_LAG_MAX_S])
    tau = ages[IN_WHEEL_SPEED + i] + prm[WHEEL_SPEED_LATENCY_S] + lag
    return (tau if _isfinite(tau) else lag), hypot(prm[WHEEL_SPEED_LATENCY_STD_S], lag)


@kernel
def motor_torque(vals, valid, i):
    """A motor's torque: 0 when the car has no such motor (role not mapped), NaN when it is
    mapped but invalid, or when the drive torque is not known at all (no EM torque mapped, or
    an engine torque mapped besides)."""
    if valid[IN_ICE_TORQUE] >= 0 or not (valid[IN_EM_TORQUE_FRONT] >= 0
                                         or valid[IN_EM_TORQUE_REAR] >= 0):
        return _NAN
    if valid[i] < 0:
        return 0.0
    v = vals[i] if valid[i] == 1 else _NAN
    return v if v == v else _NAN


@kernel
def ground_speeds(prm, vals, valid, ages, omega, usable, delta, psi_dot, a_m, a_ok, offset,
                  v_dot, z, r_var):
    """Fill the ground speed seen by each usable wheel at the tick, compensated for yaw, steer
    and expected slip, and its variance: ``z_i = (ω_i R cos δ_i ± ψ̇ S/2) / (1 + s_i) + v̇ τ_i``
    (``τ_i`` the sample's age at the tick plus the sensor's latency; the unknown part of τ, with
    the edge lag, adds ``(v̇ σ_τ)²`` to the variance); NaN (variance ∞) for a wheel that is no
    reference. Returns the relative std of the slip-model error the usable wheels share (the
    largest), which the filter carries as a state, and the largest ``(v̇ σ_τ)²`` of the usable
    wheels: the samples' timing error is the same for every wheel (one latency, one edge lag at
    one speed) and lasts longer than a tick."""
    R, g, half_s = prm[VEH_R], prm[VEH_G], prm[VEH_HALF_S]
    tf = motor_torque(vals, valid, IN_EM_TORQUE_FRONT) * prm[VEH_I_F] / 2.0
    tr = motor_torque(vals, valid, IN_EM_TORQUE_REAR) * prm[VEH_I_R] / 2.0
    common_p = vals[IN_BRAKE_PRESSURE] if valid[IN_BRAKE_PRESSURE] == 1 else 0.0
    if common_p != common_p:
        common_p = 0.0
    common = 0.0
    cos_delta = math.cos(delta)
    c_slip = prm[SLIP_STIFFNESS_PER_LOAD]
    max_unc = prm[MAX_WHEEL_SLIP_UNCERTAINTY]
    ws_var = sq(prm[WHEEL_SPEED_STD_MPS])
    timing_var = 0.0
    for i in range(4):
        z[i], r_var[i] = _NAN, _INF
        if not usable[i]:
            continue
        v_w = omega[i] * R
        if i < 2:
            v_w *= cos_delta
        v_w += (half_s if i == 0 or i == 2 else -half_s) * psi_dot   # left wheels run slower
        p = vals[IN_BRAKE_PRESSURE_W + i] if valid[IN_BRAKE_PRESSURE_W + i] == 1 else common_p
        if p != p:
            p = common_p
        p_bar = max(0.0, p) / 1e5 if _isfinite(p) else 0.0
        torque = tf if i < 2 else tr
        if p_bar > 0.5 and a_ok:
            # friction braking: unknown split, assume force by load: F_x/F_z ≈ a_x/g
            s_exp = (a_m - offset) / (g * c_slip)
            s_unc = prm[BRAKE_SLIP_UNCERTAINTY] * abs(s_exp)
        elif _isfinite(torque):
            s_exp = (torque / R) / (c_slip * (prm[FZ_FRONT] if i < 2 else prm[FZ_REAR]))
            s_unc = prm[SLIP_COMPENSATION_UNCERTAINTY] * abs(s_exp)
        else:    # the motor's torque is unknown just now: no correction, a moderate doubt
            s_exp, s_unc = 0.0, 0.5 * max_unc
        s_exp = max(-0.2, min(0.2, s_exp))
        v_corr = v_w / (1.0 + s_exp)
        # relative uncertainty of the wheel as a speed reference: the slip we cannot predict
        sd_rel = hypot(s_unc, prm[BRAKE_SLIP_PER_BAR] * p_bar)
        if sd_rel > max_unc:
            continue   # too much unknown slip: not a reference now (excitation, hard braking)
        # the slip-model error is common to the wheels (the filter's state e, sized by the
        # largest); each wheel keeps as much again of its own
        common = max(common, sd_rel)
        sd = math.sqrt(ws_var + sq(sd_rel * v_corr))
        age, age_std = sample_age(ages, i, prm, omega[i])
        v_corr += v_dot * age
        t_var = sq(v_dot * age_std)
        timing_var = max(timing_var, t_var)
        z[i], r_var[i] = v_corr, sd * sd + t_var
    return common, timing_var


@kernel
def axles_disagree(t, z, v_hat, sf, prm):
    """The axles disagree (one drives, the other brakes: the Paper C excitation, or a split-μ
    surface): neither is a reference until they agree again."""
    nf = nr = 0
    sf_ = sr = 0.0
    for i in range(2):
        if _isfinite(z[i]):
            sf_ += z[i]
            nf += 1
        if _isfinite(z[i + 2]):
            sr += z[i + 2]
            nr += 1
    if nf == 0 or nr == 0:
        return False
    split = abs(sf_ / nf - sr / nr)
    if split > prm[AXLE_SPLIT_MPS] + prm[AXLE_SPLIT_REL] * abs(v_hat):
        sf[AXLE_SPLIT_T] = t
        return True
    return t - sf[AXLE_SPLIT_T] < prm[AXLE_SPLIT_HOLD_S]


@kernel
def detect_standstill(t, omega, usable, n_use, a_m, a_ok, offset, sf, prm):
    """(zero, still): all usable wheels (at least two) read zero — the car is slower than the
    sensors' floor; a standstill — zero wheels and no acceleration for ``standstill_confirm_s``
    (a launch starts before the wheel-speed sensors see anything)."""
    zero = False
    if n_use >= 2:
        zero = True
        for i in range(4):
            if usable[i] and not abs(omega[i]) < prm[STANDSTILL_SPEED_RADPS]:
                zero = False
                break
    quiet = a_ok and abs(a_m - offset) < prm[STANDSTILL_MAX_ACCEL_MPS2]
    if zero and quiet:
        if not _isfinite(sf[ZERO_SINCE]):
            sf[ZERO_SINCE] = t
    else:
        sf[ZERO_SINCE] = _NAN
    still = zero and _isfinite(sf[ZERO_SINCE]) and \
        t - sf[ZERO_SINCE] >= prm[STANDSTILL_CONFIRM_S]
    return zero, still


@kernel
def gate_passing(t, z, r_var, z_hat, p_z, sf, sb, prm, passed):
    """The wheels' innovation gate with hysteresis: a wheel whose ground speed is off the
    prediction ``z_hat`` (variance ``p_z``) by more than the gate is rejected, and back after
    agreeing within half the gate for 0.3 s. Fills ``passed``; returns how many passed."""
    gate_sigma = prm[GATE_SIGMA]
    gate_floor = prm[GATE_MIN_MPS] + prm[GATE_REL] * abs(z_hat)
    n = 0
    for i in range(4):
        passed[i] = False
        zi = z[i]
        if not _isfinite(zi):
            continue
        nu = zi - z_hat
        S = p_z + r_var[i]
        gate = max(gate_sigma * math.sqrt(max(S, 0.0)), gate_floor)
        if abs(nu) <= gate:
            if sb[BAD + i]:
                if abs(nu) <= 0.5 * gate and t - sf[GOOD_SINCE + i] >= 0.3:
                    sb[BAD + i] = False
                elif abs(nu) > 0.5 * gate:
                    sf[GOOD_SINCE + i] = t
        else:
            sb[BAD + i] = True
            sf[GOOD_SINCE + i] = t
        if not sb[BAD + i]:
            passed[i] = True
            n += 1
    return n


@kernel
def accel_check(t, a_m, z, use_z, zero, sf, sb, prm):
    """Is a_x the derivative of the wheel speeds? An exponentially weighted regression of a_x on
    the wheels' dv/dt (``z`` only if ``use_z``: while all wheels are clean references); its
    slope outside ``accel_check_slope_range`` makes a_x implausible (back 0.1 inside it)."""
    n, s = 0, 0.0
    if use_z:
        for i in range(4):
            if _isfinite(z[i]):
                s += z[i]
                n += 1
    dv = lpd_update(sf, ACC_DV, 0.3, t, s / n if n >= 2 and not zero else _NAN)
    if not _isfinite(a_m):
        sf[A_LP] = _NAN
        return
    h = t - sf[T_A] if _isfinite(sf[T_A]) else _NAN
    if not _isfinite(sf[A_LP]) or not (_isfinite(h) and 0 < h <= 0.25):
        sf[A_LP] = a_m
        h = 0.01
    else:
        sf[A_LP] += h / (0.3 + h) * (a_m - sf[A_LP])
    sf[T_A] = t
    if not _isfinite(dv):
        return
    w = min(1.0, h / prm[ACCEL_CHECK_TIME_CONSTANT_S])
    a_lp, w1 = sf[A_LP], 1 - w
    sf[ST_X] = w1 * sf[ST_X] + w * dv
    sf[ST_Y] = w1 * sf[ST_Y] + w * a_lp
    sf[ST_XX] = w1 * sf[ST_XX] + w * (dv * dv)
    sf[ST_XY] = w1 * sf[ST_XY] + w * (dv * a_lp)
    sf[ST_N] = w1 * sf[ST_N] + w
    n_w = sf[ST_N]
    if n_w < 0.3:
        return
    mx, my = sf[ST_X] / n_w, sf[ST_Y] / n_w
    var = sf[ST_XX] / n_w - mx * mx
    if var < prm[ACCEL_CHECK_MIN_VAR]:
        return
    slope = (sf[ST_XY] / n_w - mx * my) / var
    sf[SLOPE] = slope
    lo, hi = prm[ACCEL_CHECK_SLOPE_RANGE_LO], prm[ACCEL_CHECK_SLOPE_RANGE_HI]
    if sb[PLAUSIBLE] and not (lo <= slope <= hi):
        sb[PLAUSIBLE] = False
    elif not sb[PLAUSIBLE] and (lo + 0.1 <= slope <= hi - 0.1):
        sb[PLAUSIBLE] = True
