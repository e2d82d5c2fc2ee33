"""The tyre-force estimator's whole tick as one kernel: :func:`step` over plain arrays.

The method is :mod:`canest.estimators.tyre_forces`' (its docstring has the equations; Albinsson
(2015) sec. 3.4 and Paper A, eq. 3.17–3.25); this is its arithmetic, in the arrays
:mod:`.tyre_forces_layout` names: the inertial parameters and the accelerations (the upstream
estimates, the body's pitch and roll taken out), the vertical loads, the longitudinal force per
wheel, the lateral force per axle and per wheel. Runs as Python or compiled (:mod:`.jit`), the
same bits both ways: ``x ** 2`` and ``math.hypot`` are :mod:`.fp`'s, sums are sequential.
"""
from __future__ import annotations

import math

from .fp import hypot, hypot4, sq
from .jit import kernel
from .tyre_forces_layout import (
    ACCEL_Y_STD_MPS2, CODE, FZ_MODEL_REL_STD, IN_ACCEL_X, IN_ACCEL_Y, IN_BRAKE_PRESSURE,
    IN_EM_TORQUE_FRONT, IN_EM_TORQUE_REAR, IN_HAS_EM_FRONT, IN_HAS_EM_REAR, IN_HAS_ICE,
    IN_STEERING_WHEEL_ANGLE, IN_YAW_RATE, FX_RATE, FX_RATE_HOLD_S, FX_TIMING_STD_S,
    MAX_FX_PER_STATIC_LOAD, OUT_FX, OUT_FY, OUT_FY_FRONT, OUT_FY_REAR, OUT_FZ, OUT_YAW_ACCEL,
    N_OUT, ROLL_STIFFNESS_FRONT_SHARE, STD, TORQUE_SCALE_STD, U_BRAKE_TORQUE, U_IZ, U_LF, U_MASS,
    U_YCG, U_OFFSET, U_PITCH, U_PLAUSIBLE, U_ROLL, U_WHEEL_ACCEL, VEH_G, VEH_H, VEH_I_F, VEH_I_R,
    VEH_I_S, VEH_I_W, VEH_I_Z, VEH_L, VEH_L_F, VEH_M, VEH_R, VEH_S, WHEEL_ACCEL_STD_RADPS2,
    YAW_ACCEL_STD_RADPS2, YAW_DERIV)
from .velocity_screen import lpd_update

_isfinite = math.isfinite
_NAN = math.nan
_INF = math.inf
_YAW_TAU = 0.05             # the yaw acceleration's low-pass time constant, s
_BRAKED_PA = 0.1e5          # a wheel without a brake-torque estimate is braked above this
_YCG_STD = 0.03             # the lateral CoG's std where no estimate of it is valid, m


@kernel
def step_block(ts, prm, st, inp, out):
    """:func:`step` for each tick ``k`` of ``ts``: inputs ``inp[k]``, outputs into ``out[k]``."""
    for k in range(ts.shape[0]):
        step(ts[k], prm, st, inp[k], out[k])


@kernel
def step(t, prm, st, inp, out):
    """One tick: the inertial parameters (upstream when valid, else the nominal values with a
    wide std), the accelerations, ψ̈; the vertical loads, F_x per wheel, F_y per axle and wheel
    into ``out``."""
    m, sm = upstream_value(inp, U_MASS, prm[VEH_M], 0.1 * prm[VEH_M])
    lf, slf = upstream_value(inp, U_LF, prm[VEH_L_F], 0.1 * prm[VEH_L_F])
    Iz, sIz = upstream_value(inp, U_IZ, prm[VEH_I_Z], 0.15 * prm[VEH_I_Z])
    b = inp[U_OFFSET] if inp[U_OFFSET + CODE] == 1.0 else 0.0
    wsum = 0.0
    for i in range(4):
        j = U_WHEEL_ACCEL + 3 * i
        if inp[j + CODE] == 1.0 and _isfinite(inp[j]):
            wsum += inp[j]
    a_x = pitch_corrected_accel(inp[IN_ACCEL_X], inp, U_PITCH, wsum, prm[VEH_R])[0] - b
    code = inp[U_PLAUSIBLE + CODE]
    ax_bad = code >= 0.0 and (code != 1.0 or inp[U_PLAUSIBLE] < 0.5)
    if ax_bad:      # a_x does not follow the wheels: no longitudinal load transfer from it
        a_x = 0.0
    a_y, ay_roll_std = roll_corrected_accel(inp[IN_ACCEL_Y], inp, U_ROLL)
    delta = inp[IN_STEERING_WHEEL_ANGLE] / prm[VEH_I_S]
    r_dot = lpd_update(st, YAW_DERIV, _YAW_TAU, t, inp[IN_YAW_RATE])
    fz_ok = _isfinite(a_x) and _isfinite(a_y)
    y, sy = upstream_value(inp, U_YCG, 0.0, _YCG_STD)
    Fz = vertical_loads(prm, (m, sm, lf, slf, y, sy), a_x, a_y, ax_bad, fz_ok, out)
    fx0, fx1, ok0, ok1 = longitudinal(t, prm, st, inp, m, lf, fz_ok, out)
    lateral(prm, (m, sm, lf, slf, Iz, sIz), a_y, ay_roll_std, delta, r_dot, fx0 + fx1,
            ok0 and ok1, Fz, out)
    finish(out)


@kernel
def finish(out):
    """No estimate valid with a non-finite value or an infinite or negative std
    (:func:`canest.estimators._common.estimate`; a NaN std: none defined)."""
    for k in range(0, 3 * N_OUT, 3):
        v, s = out[k], out[k + 1]
        if not (-_INF < v < _INF and (s != s or 0.0 <= s < _INF)):
            out[k + 2] = 0.0


@kernel
def upstream_value(inp, j, default, default_std):
    """(value, std) of upstream estimate ``j``, or the default when it is not valid
    (:func:`canest.estimators._common.upstream_value`)."""
    v = inp[j]
    if inp[j + CODE] == 1.0 and _isfinite(v):
        s = inp[j + STD]
        return v, (s if _isfinite(s) else default_std)
    return default, default_std


@kernel
def pitch_corrected_accel(a_m, inp, j, wheel_accel_sum, R):
    """(a_m less the body pitch's ``K a_x``, the std of that correction), ``K`` upstream estimate
    ``j``, ``a_x`` the tread's ``¼ Σ ω̇_i R`` (:func:`canest.estimators._common.
    pitch_corrected_accel`)."""
    K = inp[j]
    if inp[j + CODE] != 1.0 or not _isfinite(K):
        return a_m, 0.0
    a_tread = 0.25 * wheel_accel_sum * R
    s = inp[j + STD]
    return a_m - K * a_tread, abs(s * a_tread) if _isfinite(s) else 0.0


@kernel
def roll_corrected_accel(a_m, inp, j):
    """(the lateral acceleration ``a_m / (1 + K)``, the std of the correction), ``K`` upstream
    estimate ``j`` (:func:`canest.estimators._common.roll_corrected_accel`)."""
    K = inp[j]
    if inp[j + CODE] != 1.0 or not _isfinite(K) or not _isfinite(a_m):
        return a_m, 0.0
    a_y = a_m / (1.0 + K)
    s = inp[j + STD]
    return a_y, abs(s * a_y) if _isfinite(s) else 0.0


@kernel
def motor_torque(inp, role):
    """A motor's torque (role ``IN_EM_TORQUE_FRONT`` or ``_REAR``): 0 where the car has no such
    motor, NaN where it is invalid, or where the drive torque is not known at all (no EM torque
    mapped, or an engine torque besides) (:func:`canest.estimators._common.motor_torque`)."""
    if inp[IN_HAS_ICE] == 1.0 or not (inp[IN_HAS_EM_FRONT] == 1.0 or inp[IN_HAS_EM_REAR] == 1.0):
        return _NAN
    has = inp[IN_HAS_EM_FRONT] if role == IN_EM_TORQUE_FRONT else inp[IN_HAS_EM_REAR]
    return inp[role] if has == 1.0 else 0.0


@kernel
def vertical_loads(prm, inertia, a_x, a_y, ax_bad, fz_ok, out):
    """The quasi-static loads with the measured specific forces and the lateral CoG ``y``::

        F_z,f = (m g l_r − m a_x h) / L,   F_z,r = m g − F_z,f
        F_z,fl/fr = F_z,f / 2 ∓ χ_f m (a_y h − g y) / S
        F_z,rl/rr = F_z,r / 2 ∓ (1 − χ_f) m (a_y h − g y) / S

    (``χ_f`` the front roll-stiffness share, default the static front load share: a CoG off the
    centre line is a static roll moment ``m g y``, shared as the lateral transfer's), their std
    from σ_m, σ_lf (``∂F_z,i/∂l_f = ∓ m g / 2L``), σ_y and the model's own error; ``inertia`` is
    ``(m, σ_m, l_f, σ_lf, y, σ_y)``. Into ``out``, returned."""
    m, sm, lf, slf, y, sy = inertia
    L, h, S, g = prm[VEH_L], prm[VEH_H], prm[VEH_S], prm[VEH_G]
    lr = L - lf
    chi = prm[ROLL_STIFFNESS_FRONT_SHARE]
    if chi == 0.0:
        chi = lr / L
    Fzf = (m * g * lr - m * a_x * h) / L
    Fzr = m * g - Fzf
    dyf = chi * m * (a_y * h - g * y) / S
    dyr = (1.0 - chi) * m * (a_y * h - g * y) / S
    Fz = (Fzf / 2.0 - dyf, Fzf / 2.0 + dyf, Fzr / 2.0 - dyr, Fzr / 2.0 + dyr)
    static_f, static_r = m * g * (lr / L) / 2.0, m * g * (lf / L) / 2.0
    s_lf_load = m * g * slf / (2.0 * L)    # ±σ_lf moves load between the axles
    fz_rel = prm[FZ_MODEL_REL_STD]
    for i in range(4):
        static = static_f if i < 2 else static_r
        s_y_load = (chi if i < 2 else 1.0 - chi) * m * g * sy / S
        sfz = hypot(hypot4(fz_rel * abs(Fz[i] - static) + 0.01 * static, static * sm / m,
                           s_lf_load, 0.15 * static if ax_bad else 0.0), s_y_load)
        o = 3 * (OUT_FZ + i)
        out[o], out[o + 1], out[o + 2] = Fz[i], sfz, 1.0 if fz_ok and Fz[i] >= 0.0 else 0.0
    return Fz


@kernel
def held_rate(s, k, t, y, hold):
    """``|ẏ|`` of a sampled signal, held: each new rate ``|Δy / Δt|`` replaces the held one if
    larger, which otherwise decays as ``hold / (hold + Δt)`` per sample; its state ``(y, t,
    held)`` at ``s[k:k+3]``. A non-finite sample or a gap over 0.25 s starts it again (no rate
    from across it; the held one kept). Returns the held rate (0: none yet)."""
    held = s[k + 2] if _isfinite(s[k + 2]) else 0.0
    dt = t - s[k + 1]
    if _isfinite(y) and _isfinite(s[k]) and 0.0 < dt <= 0.25:
        held = max(abs(y - s[k]) / dt, held * (hold / (hold + dt)))
    s[k] = y
    s[k + 1] = t
    s[k + 2] = held
    return held


@kernel
def longitudinal(t, prm, st, inp, m, lf, fz_ok, out):
    """Per wheel from its rotational dynamics, ``F_x,i = (T_EM,i − T_B,i − I_w ω̇_i) / R``, the
    axle's motor torque split equally by its open differential; invalid where an input is, where
    a stopped or unestimated wheel is braked, or beyond ``max_fx_per_static_load`` times the
    wheel's static load. Its std: the torque scale's, the brake torque's and ω̇'s, and the
    inputs' timing — each is a sample up to a CAN period old and ω̇ a low-passed derivative, so
    while the force changes at ``Ḟ_x`` the estimate is off by ``Ḟ_x τ`` (``fx_timing_std_s``,
    ``|Ḟ_x|`` of the estimate held over ``fx_rate_hold_s``: a torque step's force follows the
    step for a few ticks). Into ``out``; returns the front wheels' (F_x, valid)."""
    L, R, g, I_w = prm[VEH_L], prm[VEH_R], prm[VEH_G], prm[VEH_I_W]
    lr = L - lf
    static_f, static_r = m * g * (lr / L) / 2.0, m * g * (lf / L) / 2.0
    tq_f = motor_torque(inp, IN_EM_TORQUE_FRONT) * prm[VEH_I_F] / 2.0
    tq_r = motor_torque(inp, IN_EM_TORQUE_REAR) * prm[VEH_I_R] / 2.0
    ts_std, wa_std = prm[TORQUE_SCALE_STD], prm[WHEEL_ACCEL_STD_RADPS2]
    fx_max = prm[MAX_FX_PER_STATIC_LOAD]
    fx0 = fx1 = _NAN
    ok0 = ok1 = False
    for i in range(4):
        j, k = U_WHEEL_ACCEL + 3 * i, U_BRAKE_TORQUE + 3 * i
        if inp[k + CODE] < 0.0:      # no brake torque estimate: braked or not by the pressure
            tb_v, tb_s, tb_ok = 0.0, 0.0, not inp[IN_BRAKE_PRESSURE + i] > _BRAKED_PA
        else:
            tb_v, tb_s, tb_ok = inp[k], inp[k + STD], inp[k + CODE] == 1.0
        tq_i = tq_f if i < 2 else tq_r
        ok = inp[j + CODE] == 1.0 and tb_ok and _isfinite(tq_i) and fz_ok
        fx = (tq_i - tb_v - I_w * inp[j]) / R
        wds = inp[j + STD] if _isfinite(inp[j + STD]) else wa_std
        rate = held_rate(st, FX_RATE + 3 * i, t, fx, prm[FX_RATE_HOLD_S])
        s = hypot(hypot4(ts_std * tq_i / R, (tb_s if _isfinite(tb_s) else 0.0) / R,
                         I_w * wds / R, 5.0), prm[FX_TIMING_STD_S] * rate)
        static = static_f if i < 2 else static_r
        ok = ok and abs(fx) <= fx_max * static
        o = 3 * (OUT_FX + i)
        out[o], out[o + 1], out[o + 2] = fx, s, 1.0 if ok else 0.0
        if i == 0:
            fx0, ok0 = fx, ok
        elif i == 1:
            fx1, ok1 = fx, ok
    return fx0, fx1, ok0, ok1


@kernel
def lateral(prm, inertia, a_y, ay_roll_std, delta, r_dot, Fxf, fx_front_ok, Fz, out):
    """Per axle from the single-track equations (eq. 3.2–3.3; eq. 3.19–3.20 their steady
    state)::

        F_yf = ((m a_y l_r + I_z ψ̈) / L − F_x,f sin δ) / cos δ,   F_yr = (m a_y l_f − I_z ψ̈) / L

    their std by first-order propagation of m, l_f, I_z, a_y and ψ̈ (eq. 3.21–3.22: the inertial
    parameters dominate); per wheel in proportion to its vertical load (sec. 3.4.1, eq. 3.24–3.25
    leave the split open), the split's own error in its std. ``inertia`` is (m, σ_m, l_f, σ_lf,
    I_z, σ_Iz). Into ``out``."""
    m, sm, lf, slf, Iz, sIz = inertia
    L = prm[VEH_L]
    lr = L - lf
    # the rear axle needs no F_x: it is known without a drive torque (a combustion car)
    ok_yr = _isfinite(a_y) and _isfinite(r_dot)
    ok_yf = ok_yr and _isfinite(delta) and fx_front_ok and abs(delta) < 0.6
    cd = math.cos(delta) if _isfinite(delta) else _NAN
    Fyf = ((m * a_y * lr + Iz * r_dot) / L - Fxf * math.sin(delta)) / cd if ok_yf else _NAN
    Fyr = (m * a_y * lf - Iz * r_dot) / L if ok_yr else _NAN
    sFyf = sFyr = _NAN
    ay_s, rd_s = hypot(prm[ACCEL_Y_STD_MPS2], ay_roll_std), prm[YAW_ACCEL_STD_RADPS2]
    if ok_yf:
        sFyf = math.sqrt(sq(a_y * lr / L * sm) + sq((-m * a_y + 0.0) / L * slf)
                         + sq(r_dot / L * sIz) + sq(m * lr / L * ay_s)
                         + sq(Iz / L * rd_s)) / abs(cd)
    if ok_yr:
        sFyr = math.sqrt(sq(a_y * lf / L * sm) + sq(m * a_y / L * slf)
                         + sq(r_dot / L * sIz) + sq(m * lf / L * ay_s)
                         + sq(Iz / L * rd_s))
    o = 3 * OUT_FY_FRONT
    out[o], out[o + 1], out[o + 2] = Fyf, sFyf, 1.0 if ok_yf else 0.0
    o = 3 * OUT_FY_REAR
    out[o], out[o + 1], out[o + 2] = Fyr, sFyr, 1.0 if ok_yr else 0.0
    for i in range(4):
        front = i < 2
        axle, sd, ok = (Fyf, sFyf, ok_yf) if front else (Fyr, sFyr, ok_yr)
        pair = Fz[0] + Fz[1] if front else Fz[2] + Fz[3]
        share = Fz[i] / pair if pair > 0.0 else _NAN
        share_ok = _isfinite(share)
        o = 3 * (OUT_FY + i)
        # a tyre's cornering force grows less than its load: the wheel's true share lies between
        # the load's and an equal split (Paper A), half their difference its std
        out[o] = axle * share
        out[o + 1] = hypot(sd * share, 0.5 * abs(share - 0.5) * abs(axle)) if share_ok else _NAN
        out[o + 2] = 1.0 if ok and share_ok and 0.0 <= share <= 1.0 else 0.0
    o = 3 * OUT_YAW_ACCEL
    out[o], out[o + 1], out[o + 2] = r_dot, rd_s, 1.0 if _isfinite(r_dot) else 0.0
