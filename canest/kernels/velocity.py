"""The velocity estimator's whole tick as one kernel: :func:`step` over plain arrays.

The method is :mod:`canest.estimators.velocity`'s (its docstring has the equations); this is its
arithmetic, in the arrays :mod:`.velocity_layout` names: the screened measurements
(:mod:`.velocity_screen`), the filter's start, the prediction (process equation), the
zero-velocity and wheel updates, the a_x check, the GPS update, the accelerometer offset learnt at
stops, and the outputs. The Kalman equations are :mod:`.kalman`'s kernels. Runs as Python or
compiled (:mod:`.jit`); :func:`step_block` steps many ticks in one call.
"""
from __future__ import annotations

import math

import numpy as np

from .fp import hypot, sq
from .jit import kernel
from .kalman import consider_update, keep_psd, predict, set_variance
from .velocity_layout import (
    ACCEL_IN_RANGE, ACCEL_NOISE_STD_MPS2, ACC_DV, A_LP, BAD, BETA_SHORT,
    BIAS_RANDOM_WALK_MPS2_PER_SQRT_S, BUF_HEAD, BUF_LEN, CONSENSUS_SINCE, CORNERING_ACCEL_LEVER_M,
    DIRTY_T, FROZEN, GATE_MIN_MPS, GATE_REL, GPS_LAST_T, GPS_LATENCY_S, GPS_PREV_AGE, GPS_REJECTS,
    GPS_SPEED_STD_MPS, HIST_HEAD, HIST_LEN, INITIALIZED, IN_ACCEL_X, IN_GPS_SPEED, JUMPED,
    LAST_ACCEPT_T, LAST_WHEEL_T, OFFSET, OFFSET_GATE_SIGMA, OFFSET_REJECTED_STOPS, OFFSET_STOPS,
    OFFSET_VAR, OUT_ACCEL_PLAUSIBLE, OUT_ACCEL_SLOPE, OUT_BIAS, OUT_GRADE, OUT_OFFSET,
    OUT_PITCH_GRADIENT, OUT_ROLL_GRADIENT, OUT_SCALE, OUT_SLIP, OUT_STANDSTILL, OUT_VX,
    OUT_VX_WHEEL_FRAME, OUT_WHEEL_ACCEL, PITCH_GRADIENT_RAD_PER_G, PITCH_GRADIENT_STD_RAD_PER_G,
    PLAUSIBLE, RING, ROLL_GRADIENT_RAD_PER_G, ROLL_GRADIENT_STD_RAD_PER_G,
    SLIP_ERROR_TIME_CONSTANT_S, SLIP_REL, SLOPE, STANDSTILL_CREEP_S, STANDSTILL_GRADE_STD_RAD,
    STANDSTILL_MAX_SPEED_MPS, STANDSTILL_STD_MPS, STILL_SINCE, STOP_N, STOP_SUM, TIMING_VAR,
    TURN_SQ, T_PREV, VALID_STD_MPS, VEH_G, VEH_HALF_S, VEH_R, V_DOT,
    WHEEL_RADIUS_RANDOM_WALK_PER_SQRT_S, WHEEL_SPEED_FLOOR_MPS, WHEEL_SPEED_STD_MPS, ZERO_SINCE)
from .velocity_screen import (accel_check, axles_disagree, detect_standstill, gate_passing,
                              ground_speeds, read_inputs, sample_age, screen_wheels,
                              wheel_accels)

_isfinite = math.isfinite
_NAN = math.nan
_INF = math.inf
_R_FLOOR = 0.02 ** 2      # the variance of the constraint 0 <= v_x <= v_floor
_R_STILL = 0.01 ** 2      # ... of v_x = 0 at a standstill
_STOP_NOISE = 0.02 ** 2   # ... of one a_x sample at a stop
_REANCHOR_VAR = 0.3 ** 2  # v_x's variance at least, re-anchored on the wheels
_TURN_MEMORY_S = 5.0      # how long β keeps what it learnt of a turn, about
_BETA_SHORT_S = 0.5       # the direct measurement of β: its low-pass time constant


@kernel
def step(t, x, P, sf, si, sb, hist, buf, prm, vals, valid, ages, out):
    """One tick, the method's stages in order: the inputs, the wheels screened (frozen, jumped),
    their ground speeds (the wheel measurement equation), the axle split, zero speed and
    standstill, the filter's start, the prediction (process equation), the zero-velocity and
    wheel updates, the a_x check, the GPS update; the estimates into ``out``."""
    dt = t - sf[T_PREV] if _isfinite(sf[T_PREV]) else 0.0
    gap = not (0.0 < dt <= 0.25)
    sf[T_PREV] = t
    omega, w_ok, usable = np.empty(4), np.empty(4, np.bool_), np.empty(4, np.bool_)
    a_m, a_ok, psi_dot, delta = read_inputs(sb, prm, vals, valid, omega, w_ok)
    screen_wheels(t, omega, w_ok, sb[INITIALIZED], x[0, 0], sf, sb, prm, usable)
    wdot = np.empty(4)
    wheel_accels(t, omega, usable, sf, wdot)
    # dv_x/dt by the process equation, a_x − β (0 before the filter starts or without a
    # plausible a_x): what ages a wheel-speed sample between its measurement and the tick
    v_dot = a_m - x[1, 0] if sb[INITIALIZED] and a_ok and sb[PLAUSIBLE] else 0.0
    sf[V_DOT] = v_dot
    z, r_var = np.empty(4), np.empty(4)
    slip_rel, timing_var = ground_speeds(prm, vals, valid, ages, omega, usable, delta, psi_dot,
                                         a_m, a_ok, sf[OFFSET], v_dot, z, r_var)
    if sb[INITIALIZED] and axles_disagree(t, z, x[0, 0], sf, prm):
        z[:] = _NAN
        r_var[:] = _INF
    n_use = 0
    for i in range(4):
        if usable[i]:
            n_use += 1
    zero, still = detect_standstill(t, omega, usable, n_use, a_m, a_ok, sf[OFFSET], sf, prm)
    if not sb[INITIALIZED] and not start(z, x, P, sb):
        outputs(t, x, P, sf, si, sb, prm, vals, valid, ages, omega, w_ok, wdot, delta, psi_dot,
                still, sb[INITIALIZED], out)    # not started: no estimate valid
        return
    predict_step(dt, gap, a_m, a_ok, psi_dot, x, P, sf, sb, prm)
    v_hat = x[0, 0]
    still = zero_velocity_updates(t, zero, still, v_hat, a_m, a_ok, x, P, sf, si, sb, buf, prm)
    sf[SLIP_REL] = slip_rel
    if P[3, 3] < 0.5 * slip_rel * slip_rel:   # the shared slip error grew at once
        set_variance(P, 3, slip_rel * slip_rel)
    n_used = 0 if zero else wheel_updates(t, z, r_var, v_hat, x, P, sf, sb, prm)
    # the wheels' shared timing error (v̇ σ_τ): the updates take it as each wheel's own noise,
    # white from tick to tick, and average it away; it is in v_x's std until wheels are taken
    # again (the wheels read zero below their cut-off: it stays), 0 at a standstill
    if n_used > 0:
        sf[TIMING_VAR] = timing_var
    elif still:
        sf[TIMING_VAR] = 0.0
    # is a_x the derivative of the wheel speeds? (only while all wheels are clean
    # references: a spinning or braked wheel's dv/dt is not the car's)
    if not (not zero and n_use >= 2 and n_used == n_use):
        sf[DIRTY_T] = t
    accel_check(t, a_m, z, t - sf[DIRTY_T] >= 1.0, zero, sf, sb, prm)
    short_bias(0.0 if gap else dt, sf, prm)
    gps_update(t, x, P, sf, si, hist, prm, vals, valid, ages)
    keep_psd(P, 1e-12)
    outputs(t, x, P, sf, si, sb, prm, vals, valid, ages, omega, w_ok, wdot, delta, psi_dot,
            still, sb[INITIALIZED], out)


@kernel
def step_block(ts, vals, valid, ages, out, x, P, sf, si, sb, hist, buf, prm):
    """:func:`step` for each tick ``k`` of ``ts``: inputs ``vals[k]``, ``valid[k]``,
    ``ages[k]``, estimates into ``out[k]``."""
    for k in range(ts.shape[0]):
        step(ts[k], x, P, sf, si, sb, hist, buf, prm, vals[k], valid[k], ages[k], out[k])


@kernel
def median(v, n):
    """The median of ``v[:n]`` (what ``numpy.median`` computes: the middle value, or the mean of
    the two middle ones)."""
    s = v[:n].copy()
    for i in range(1, n):           # insertion sort: n is at most 4
        j = i
        while j > 0 and s[j - 1] > s[j]:
            s[j - 1], s[j] = s[j], s[j - 1]
            j -= 1
    if n % 2 == 1:
        return s[n // 2]
    return (s[n // 2 - 1] + s[n // 2]) / 2.0


@kernel
def start(z, x, P, sb):
    """Start the filter at the median of the wheels' ground speeds (at least two)."""
    v = np.empty(4)
    n = 0
    for i in range(4):
        if _isfinite(z[i]):
            v[n] = z[i]
            n += 1
    if n < 2:
        return False
    x[0, 0] = median(v, n) * (1.0 + x[2, 0])
    set_variance(P, 0, 0.25)
    sb[INITIALIZED] = True
    return True


@kernel
def short_bias(dt, sf, prm):
    """β measured directly over the last seconds: the accelerometer's reading less ``(1 + K)``
    the wheels' dv/dt (both low-passed by the a_x check, :func:`.velocity_screen.accel_check`;
    only while every wheel is a clean reference), low-passed over :data:`_BETA_SHORT_S`, into
    ``sf[BETA_SHORT]``; held otherwise. The filter's β follows a change of grade over tens of
    seconds: the difference is in its std (:func:`outputs`)."""
    dv, a = sf[ACC_DV + 2], sf[A_LP]
    if not (_isfinite(dv) and _isfinite(a) and dt > 0.0):
        return
    b = a - (1.0 + prm[PITCH_GRADIENT_RAD_PER_G]) * dv
    if _isfinite(sf[BETA_SHORT]):
        sf[BETA_SHORT] += dt / (_BETA_SHORT_S + dt) * (b - sf[BETA_SHORT])
    else:
        sf[BETA_SHORT] = b


@kernel
def predict_step(dt, gap, a_m, a_ok, psi_dot, x, P, sf, sb, prm):
    """The process equation ``v_x[k+1] = v_x[k] + (a_x[k] − β[k]) Δt``, β a random walk, a_x the
    accelerometer's reading less the body pitch's share (``pitch_gradient_rad_per_g``); without a
    plausible a_x the filter coasts (a_x taken as β, with a large noise); across a gap in the
    clock the covariance grows instead. In a turn the accelerometer also reads the centripetal
    terms ``−v_y ψ̇`` (the body's sideslip: ``v_y ≈ l ψ̇`` at a point ``l`` ahead of the rear
    axle while its tyres barely slip) and ``−x_a ψ̇²`` (its position ahead of the CoG), neither
    known: ``cornering_accel_lever_m`` ψ̇² more noise, so that β learns less of them; what it
    may have learnt stays in its std (ψ̇² low-passed over :data:`_TURN_MEMORY_S`,
    ``sf[TURN_SQ]``)."""
    if gap:
        P[0, 0] += 1.0
        P[1, 1] += 0.01
        dt = 0.0
    if dt > 0.0:
        beta = x[1, 0]
        if a_ok and sb[PLAUSIBLE]:
            # the body pitches with the acceleration: the accelerometer reads (1 + K) of it
            k = prm[PITCH_GRADIENT_RAD_PER_G]
            a_in = beta + (a_m - beta) / (1.0 + k)
            sa = hypot(prm[ACCEL_NOISE_STD_MPS2],
                       prm[PITCH_GRADIENT_STD_RAD_PER_G] * (a_m - beta))
            if _isfinite(psi_dot):
                sa = hypot(sa, prm[CORNERING_ACCEL_LEVER_M] * psi_dot * psi_dot)
                sf[TURN_SQ] += dt / (_TURN_MEMORY_S + dt) * (psi_dot * psi_dot - sf[TURN_SQ])
        else:
            a_in, sa = beta, 3.0
        F, Q = np.eye(4), np.zeros((4, 4))
        B, u = np.zeros((4, 1)), np.empty((1, 1))
        F[0, 1] = -dt
        Q[0, 0] = sq(sa * dt)
        Q[1, 1] = sq(prm[BIAS_RANDOM_WALK_MPS2_PER_SQRT_S]) * dt
        Q[2, 2] = sq(prm[WHEEL_RADIUS_RANDOM_WALK_PER_SQRT_S]) * dt
        f_e = math.exp(-dt / prm[SLIP_ERROR_TIME_CONSTANT_S])
        F[3, 3] = f_e
        Q[3, 3] = sq(sf[SLIP_REL]) * (1.0 - f_e * f_e)   # first order, stationary σ_e²
        B[0, 0] = dt
        u[0, 0] = a_in
        predict(x, P, F, Q, B, u)


@kernel
def speed_update(x, P, v, r, c):
    """A direct measurement of v_x: ``v = v_x + noise`` of variance ``r``, states ``c..``
    considered."""
    z, R, H = np.empty((1, 1)), np.empty((1, 1)), np.zeros((1, 4))
    z[0, 0] = v
    R[0, 0] = r
    H[0, 0] = 1.0
    consider_update(x, P, z, R, H, c)


@kernel
def zero_velocity_updates(t, zero, still, v_hat, a_m, a_ok, x, P, sf, si, sb, buf, prm):
    """Zero wheels: the constraint ``0 ≤ v_x ≤ v_floor``; a standstill: ``v_x = 0``, and its a_x
    samples for the accelerometer offset b (fused when it ends). Returns whether this is a
    standstill."""
    if still and v_hat > prm[STANDSTILL_MAX_SPEED_MPS] and \
            t - sf[ZERO_SINCE] < prm[STANDSTILL_CREEP_S]:
        still = False     # perhaps creeping below the sensors' cut-off: not yet a stop
    if zero and not still:
        # below the sensors' floor but perhaps moving: the constraint 0 <= v <= v_floor
        vf = prm[WHEEL_SPEED_FLOOR_MPS]
        if v_hat > vf or v_hat < 0.0:
            speed_update(x, P, min(max(v_hat, 0.0), vf), _R_FLOOR, 2)
        set_variance(P, 0, min(P[0, 0], sq(0.5 * vf)))
        sf[LAST_ACCEPT_T] = t
        sb[BAD:BAD + 4] = False
    if still:
        speed_update(x, P, 0.0, _R_STILL, 2)
        # zero wheels and a quiet accelerometer are a stop or a creep below the sensors'
        # cut-off: v_x is 0 within the standstill's own uncertainty, not within noise
        if P[0, 0] < sq(prm[STANDSTILL_STD_MPS]):
            set_variance(P, 0, sq(prm[STANDSTILL_STD_MPS]))
        sf[LAST_ACCEPT_T] = t
        stop_sample(t, a_m, a_ok, sf, si, buf)
    if not still:
        close_stop(sf, si, prm)
    return still


@kernel
def wheel_updates(t, z, r_var, v_hat, x, P, sf, sb, prm):
    """The wheel measurement equation (``v_x − v̂_x ε + v̂_x e``, linearized), one update with
    every wheel that passes the innovation gate (with hysteresis); none passing, re-anchor on
    wheels that agree. Returns the number of wheels used."""
    # the wheels see v_x (1 − ε) (1 + e): the gate compares them with that, at its variance
    z_hat = v_hat * (1.0 - x[2, 0])
    h = np.empty((1, 4))
    h[0, 0], h[0, 1], h[0, 2], h[0, 3] = 1.0, 0.0, -v_hat, v_hat
    p_z = (h @ P @ h.T)[0, 0]
    passed = np.empty(4, np.bool_)
    n = gate_passing(t, z, r_var, z_hat, p_z, sf, sb, prm, passed)
    if n == 0:
        recover_from_wheels(t, z, x, P, sf, sb, prm)
        return 0
    sf[LAST_WHEEL_T] = t
    zs, Rs, H = np.empty((n, 1)), np.zeros((n, n)), np.empty((n, 4))
    j = 0
    for i in range(4):
        if passed[i]:
            zs[j, 0] = z[i]
            Rs[j, j] = r_var[i]
            H[j, 0], H[j, 1], H[j, 2], H[j, 3] = 1.0, 0.0, -v_hat, v_hat
            j += 1
    consider_update(x, P, zs, Rs, H, 2)
    sf[LAST_ACCEPT_T] = t
    sf[CONSENSUS_SINCE] = _NAN
    return n


@kernel
def recover_from_wheels(t, z, x, P, sf, sb, prm):
    """No wheel accepted: re-anchor on wheels that agree across both axles for 0.3 s."""
    if t - sf[LAST_ACCEPT_T] < 0.5 or t - sf[GPS_LAST_T] < 3.0:
        return
    v = np.empty(4)
    n = nf = 0
    for i in range(4):
        if _isfinite(z[i]):
            v[n] = z[i]
            n += 1
            nf += 1 if i < 2 else 0
    if nf == 0 or nf == n or n < 2:
        sf[CONSENSUS_SINCE] = _NAN
        return
    spread = v[:n].max() - v[:n].min()
    med = median(v, n)
    if spread > prm[GATE_MIN_MPS] + 2 * prm[GATE_REL] * abs(med):
        sf[CONSENSUS_SINCE] = _NAN
    elif not _isfinite(sf[CONSENSUS_SINCE]):
        sf[CONSENSUS_SINCE] = t
    elif t - sf[CONSENSUS_SINCE] >= 0.3:
        v_new = med * (1.0 + x[2, 0])
        nu = v_new - x[0, 0]
        x[0, 0] = v_new
        for i in range(4):
            for j in range(4):
                if i != j:
                    P[i, j] = 0.0
        P[0, 0] = max(P[0, 0], _REANCHOR_VAR)
        P[1, 1] = max(P[1, 1], min(1.0, sq(nu / 1.0)))
        sb[BAD:BAD + 4] = False
        sf[LAST_ACCEPT_T] = t
        sf[CONSENSUS_SINCE] = _NAN


@kernel
def gps_update(t, x, P, sf, si, hist, prm, vals, valid, ages):
    """GPS speed (new fixes only): ``v_gps(t − τ) = v_x(t − τ) + noise``, the fix compared with
    the estimate of its time (``hist``: the last 2 s of v̂_x) and applied now; a fix beyond 5σ is
    rejected, the third in a row re-anchors the filter if no wheel speed was taken for a
    second."""
    g_age = ages[IN_GPS_SPEED]
    v_gps = vals[IN_GPS_SPEED] if valid[IN_GPS_SPEED] == 1 else _NAN
    gps_ok = _isfinite(v_gps)
    ring_push(hist, si, HIST_HEAD, t, x[0, 0])
    while si[HIST_LEN] > 0 and t - hist[si[HIST_HEAD], 0] > 2.0:
        si[HIST_HEAD] = (si[HIST_HEAD] + 1) % RING
        si[HIST_LEN] -= 1
    if gps_ok and g_age < sf[GPS_PREV_AGE] and g_age < 0.5:
        # the fix is age + latency old: compare it with the estimate of then, applied now
        t_meas = t - g_age - prm[GPS_LATENCY_S]
        for j in range(si[HIST_LEN] - 1, -1, -1):
            k = (si[HIST_HEAD] + j) % RING
            if hist[k, 0] <= t_meas + 1e-9:
                v_gps = v_gps + (x[0, 0] - hist[k, 1])
                break
        v_hat = x[0, 0]
        Rg = sq(prm[GPS_SPEED_STD_MPS])
        S = P[0, 0] + Rg
        nu = v_gps - v_hat
        # the third fix in a row beyond 5σ re-anchors the filter — unless the wheels are
        # being taken all along: then the filter has not lost track, the GPS is wrong
        lost = si[GPS_REJECTS] >= 2 and t - sf[LAST_WHEEL_T] > 1.0
        if nu * nu <= 25.0 * S or lost:
            # a fix the filter agrees with teaches ε too; a re-anchor moves v_x alone
            reanchor = lost and nu * nu > 25.0 * S
            if reanchor:
                P[0, 0] += nu * nu
            speed_update(x, P, v_gps, Rg, 2 if reanchor else 3)
            si[GPS_REJECTS] = 0
            sf[GPS_LAST_T] = t
        else:
            si[GPS_REJECTS] += 1
    sf[GPS_PREV_AGE] = g_age if _isfinite(v_gps) else _INF


@kernel
def ring_push(ring, si, head, a, b):
    """Append the row ``(a, b)`` to the ring buffer whose head index is ``si[head]`` and length
    ``si[head + 1]``; a full ring drops its oldest row. Returns whether one was dropped."""
    n = si[head + 1]
    dropped = n == RING
    if dropped:
        si[head] = (si[head] + 1) % RING
        n -= 1
    k = (si[head] + n) % RING
    ring[k, 0] = a
    ring[k, 1] = b
    si[head + 1] = n + 1
    return dropped


@kernel
def stop_sample(t, a_m, a_ok, sf, si, buf):
    """A standstill tick: start the stop, or take its a_x (after the first second; a sample
    counts only 0.5 s later: the launch starts before the wheels turn)."""
    if not _isfinite(sf[STILL_SINCE]):
        sf[STILL_SINCE], sf[STOP_SUM], si[STOP_N] = t, 0.0, 0
        si[BUF_LEN] = 0
    elif t - sf[STILL_SINCE] > 1.0 and a_ok:
        if si[BUF_LEN] == RING:     # full (ticks above 2 kHz): the oldest sample counts now
            sf[STOP_SUM] += buf[si[BUF_HEAD], 1]
            si[STOP_N] += 1
        ring_push(buf, si, BUF_HEAD, t, a_m)
        while si[BUF_LEN] > 0 and t - buf[si[BUF_HEAD], 0] > 0.5:
            sf[STOP_SUM] += buf[si[BUF_HEAD], 1]
            si[STOP_N] += 1
            si[BUF_HEAD] = (si[BUF_HEAD] + 1) % RING
            si[BUF_LEN] -= 1


@kernel
def stop_fused(sf, si, prm):
    """The stop's mean a_x fused as one sample of the offset (stops level within
    ``standstill_grade_std_rad``): (a stop of at least 50 samples, passes the gate, the offset,
    its variance); a stop beyond the gate is on a slope and leaves the offset as it is."""
    b, var, n = sf[OFFSET], sf[OFFSET_VAR], si[STOP_N]
    if not (n >= 50 and _isfinite(sf[STILL_SINCE])):
        return False, False, b, var
    mean = sf[STOP_SUM] / n
    r = sq(prm[VEH_G] * prm[STANDSTILL_GRADE_STD_RAD]) + _STOP_NOISE / n
    d2, lim = sq(mean - b), sq(prm[OFFSET_GATE_SIGMA]) * (var + r)
    if d2 > lim:
        return True, False, b, var
    k = var / (var + r)
    return True, True, b + k * (mean - b), var * (1.0 - k)


@kernel
def close_stop(sf, si, prm):
    """End of a standstill: fuse its mean a_x as one sample of the offset b."""
    have, passes, b, var = stop_fused(sf, si, prm)
    if have and passes:
        sf[OFFSET], sf[OFFSET_VAR] = b, var
        si[OFFSET_STOPS] += 1
    elif have:
        si[OFFSET_REJECTED_STOPS] += 1
    sf[STILL_SINCE], sf[STOP_SUM], si[STOP_N] = _NAN, 0.0, 0


@kernel
def seal(out, t):
    """Every estimate's valid flag and time: never valid with a non-finite value or an infinite
    or negative std (a NaN std: none defined)."""
    value, std = out[:, 0], out[:, 1]
    ok = (out[:, 2] != 0.0) & (value > -_INF) & (value < _INF) & \
        ((std != std) | ((std >= 0.0) & (std != _INF)))
    out[:, 2] = ok
    out[:, 3] = t


@kernel
def std_less_scaled(P, v):
    """The std of ``v_x − v ε`` from the covariance of v_x and ε (a speed that carries the
    rolling radius's scale, against v_x)."""
    return math.sqrt(max(P[0, 0] - 2.0 * v * P[0, 2] + v * v * P[2, 2], 0.0))


@kernel
def outputs(t, x, P, sf, si, sb, prm, vals, valid, ages, omega, w_ok, wdot, delta, psi_dot,
            still, ok, out):
    """The estimates (value, std, valid), in the order of :data:`.velocity_layout.OUTPUTS`."""
    v, beta, eps = x[0, 0], x[1, 0], x[2, 0]
    # the scale's and the slip model's uncertainty are in P; the wheels' shared timing error
    sv = math.sqrt(max(P[0, 0], 0.0) + sf[TIMING_VAR])
    v_ok = ok and sv <= prm[VALID_STD_MPS]
    out[OUT_VX, 0] = v
    out[OUT_VX, 1] = sv
    out[OUT_VX, 2] = v_ok
    slip_outputs(x, P, sf, sb, prm, ages, omega, w_ok, delta, psi_dot, v_ok, out)
    in_range = sb[ACCEL_IN_RANGE]
    a_raw = vals[IN_ACCEL_X] if valid[IN_ACCEL_X] == 1 else _NAN
    a_fallback = (a_raw - beta) / prm[VEH_R] if in_range else _NAN
    for i in range(4):
        wd, sd = wdot[i], 1.0
        w_valid = _isfinite(wd)
        if not w_valid and _isfinite(a_fallback):   # frozen/missing wheel: use the vehicle's
            wd, w_valid, sd = a_fallback, ok, 5.0
        out[OUT_WHEEL_ACCEL + i, 0] = wd
        out[OUT_WHEEL_ACCEL + i, 1] = sd
        out[OUT_WHEEL_ACCEL + i, 2] = w_valid
    _, _, b, bvar = stop_fused(sf, si, prm)      # the offset with the current stop
    g = prm[VEH_G]
    # a drive's stops are on its own roads: their grades need not average out over the stops,
    # so the offset is known no better than one stop's grade (g σ_θ) however many were fused
    bvar = max(bvar, sq(g * prm[STANDSTILL_GRADE_STD_RAD]))
    out[OUT_OFFSET, 0] = b
    out[OUT_OFFSET, 1] = math.sqrt(bvar)
    out[OUT_OFFSET, 2] = True
    arg = max(-1.0, min(1.0, (beta - b) / g))
    # β also holds what it learnt of recent turns (their centripetal share of a_x), and it
    # trails a change of grade by as much as the direct measurement of the last seconds differs
    lag_var = sq(prm[CORNERING_ACCEL_LEVER_M] * sf[TURN_SQ])
    if _isfinite(sf[BETA_SHORT]):
        lag_var += sq(beta - sf[BETA_SHORT])
    out[OUT_GRADE, 0] = math.asin(arg)
    out[OUT_GRADE, 1] = math.sqrt(max(P[1, 1] + bvar + lag_var, 0.0)) / g
    out[OUT_GRADE, 2] = v_ok and not still
    out[OUT_BIAS, 0] = beta
    out[OUT_BIAS, 1] = math.sqrt(max(P[1, 1] + lag_var, 0.0))
    out[OUT_BIAS, 2] = v_ok
    out[OUT_SCALE, 0] = 1.0 + eps
    out[OUT_SCALE, 1] = math.sqrt(max(P[2, 2], 0.0))
    out[OUT_SCALE, 2] = v_ok
    # v_x in the wheels' frame (what free-rolling wheels read at the nominal radius): its std
    # leaves out the scale the wheels share, so slips measured against it do not carry it
    out[OUT_VX_WHEEL_FRAME, 0] = v / (1.0 + eps)
    out[OUT_VX_WHEEL_FRAME, 1] = std_less_scaled(P, v) / (1.0 + eps)
    out[OUT_VX_WHEEL_FRAME, 2] = v_ok
    out[OUT_PITCH_GRADIENT, 0] = prm[PITCH_GRADIENT_RAD_PER_G]
    out[OUT_PITCH_GRADIENT, 1] = prm[PITCH_GRADIENT_STD_RAD_PER_G]
    out[OUT_PITCH_GRADIENT, 2] = True
    out[OUT_ROLL_GRADIENT, 0] = prm[ROLL_GRADIENT_RAD_PER_G]
    out[OUT_ROLL_GRADIENT, 1] = prm[ROLL_GRADIENT_STD_RAD_PER_G]
    out[OUT_ROLL_GRADIENT, 2] = True
    out[OUT_STANDSTILL, 0] = 1.0 if still else 0.0
    out[OUT_STANDSTILL, 1] = 0.0
    out[OUT_STANDSTILL, 2] = ok
    out[OUT_ACCEL_PLAUSIBLE, 0] = 1.0 if sb[PLAUSIBLE] and in_range else 0.0
    out[OUT_ACCEL_PLAUSIBLE, 1] = 0.0
    out[OUT_ACCEL_PLAUSIBLE, 2] = True
    out[OUT_ACCEL_SLOPE, 0] = sf[SLOPE]
    out[OUT_ACCEL_SLOPE, 1] = _NAN
    out[OUT_ACCEL_SLOPE, 2] = _isfinite(sf[SLOPE])
    seal(out, t)


@kernel
def slip_outputs(x, P, sf, sb, prm, ages, omega, w_ok, delta, psi_dot, v_ok, out):
    """Each wheel's slip ``(v_w − v_x) / |v_x|`` (SAE sign), v_x taken when ω_i was measured."""
    v, eps = x[0, 0], x[2, 0]
    slips = v_ok and abs(v) >= 1.0
    R = prm[VEH_R] * (1.0 + eps)
    half_s, cos_delta, ws_std = prm[VEH_HALF_S], math.cos(delta), prm[WHEEL_SPEED_STD_MPS]
    for i in range(4):
        s, ss, sok = _NAN, _NAN, False
        if slips and w_ok[i] and not sb[FROZEN + i] and not sb[JUMPED + i]:
            v_w = omega[i] * R * (cos_delta if i < 2 else 1.0) \
                + (half_s if i == 0 or i == 2 else -half_s) * psi_dot
            v_i = v - sf[V_DOT] * sample_age(ages, i, prm, omega[i])[0]
            s = (v_w - v_i) / abs(v_i)
            # v_w and v_x share ε: the std of v_w − v_x, with v_w ∝ 1 + ε
            ss = hypot(std_less_scaled(P, v_w) / abs(v), ws_std / abs(v))
            sok = True
        out[OUT_SLIP + i, 0] = s
        out[OUT_SLIP + i, 1] = ss
        out[OUT_SLIP + i, 2] = sok
