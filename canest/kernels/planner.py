"""The excitation planner's tick as kernels: the clock, the distance travelled, the latest μ,
the gates, the running excitation (its integrals, abort conditions, ramp and ramp down), the
entry gates and the state machine, over the arrays of :mod:`.planner_layout`.

:func:`step` runs a tick. When every entry gate but ``crlb`` holds it returns
:data:`~.planner_layout.NEED_PLAN` and stops there: the ramp's size (the CRLB of μ,
:func:`canest.control.plan.plan_ramp`, cached per rounded input) is the planner's Python, and
:func:`finish` completes the tick with that plan. Each tick's events (armed, ramp started, its
end, an attempt finished or disarmed) are left in ``sf`` for the planner's bookkeeping of its
attempts. :func:`fault` drops a request at once (an internal error).

As Python the kernels compute on lists (:func:`~.planner_gates.view`): the state's elements are
Python floats, as in the code they replace, not numpy scalars. Where every kernel runs as Python
(``CANEST_JIT=off``) the planner holds its state and inputs as lists from the start.
"""
from __future__ import annotations

import math

from .fp import hypot
from .jit import kernel
from .planner_gates import (blank_gates, brakes_small, get, instant_gates, pmax, pmin, store,
                            tcs_near, trusted, view, yaw_ref)
from .planner_layout import (ABORT, ABORTS, ABORT_CODE, ABORT_HOLD_S, ACCEL_PEDAL, ACCEL_X, ARMED,
                             ARM_S, BLOCKED_BY, BRAKE_N, BRAKE_P_RL, BRAKE_P_RR, BRAKE_REAR_PA,
                             COOLDOWN, COOLDOWN_S, CS_HAT, DISTANCE, DONE, D_LAST_MU, EM_FRONT,
                             ENABLED, END_PEAK, END_TARGET, END_TCS, ENTRY, EV0, EV_ARM, EV_DISARM,
                             EV_END, EV_FINISH, EV_RAMP, FRONT_SLIP, GATE_CODES, GPS_LAT, GPS_LON,
                             G_ACCEL_PEDAL, G_BRAKE, G_COOLDOWN, G_CRLB, G_ENABLED, G_FAULT,
                             G_FRONT_SLIP, G_GRADE, G_GRADE_CHANGE, G_HEADING_CHANGE,
                             G_LATERAL_DEVIATION, G_LONG_ACCEL, G_REAR_SLIP, G_RECENT_ESTIMATE,
                             G_SIGNALS, G_SPEED_CHANGE, G_SPEED_WINDOW, HALF_TICKS, IDLE, LAT0,
                             LON0, MAX_ACCEL_PEDAL_CHANGE, MAX_BRAKE_PRESSURE_PA,
                             MAX_FRONT_TORQUE_NM, MAX_GRADE_CHANGE_RAD, MAX_HEADING_CHANGE_RAD,
                             MAX_LATERAL_DEVIATION_M, MAX_LONG_ACCEL_MPS2, MAX_PITCH_RATE_RAD_S,
                             MAX_REAR_BRAKE_PA, MAX_REAR_SLIP, MAX_REAR_TORQUE_NM, MAX_SLIP,
                             MAX_SPEED_CHANGE_MPS, MAX_SPEED_MPS, MIN_SPEED_MPS, MU_HAT,
                             MU_SEEN_OK, MU_SEEN_T, MU_SEEN_V, NEED_PLAN, N_EV,
                             OUT_ABORTED, OUT_DONE, PEAK_REQ, PEDAL0, PITCH_BIAS, PITCH_EMA,
                             PITCH_N, PITCH_RATE, PLAN_BRAKE, PLAN_GAIN, PLAN_PEAK, PLAN_RATE,
                             POS_OK, PSI, RAMP, RAMP_DOWN_S, REAR_SLIP, REFRESH_DISTANCE_M,
                             REFRESH_TIME_S, R_DISABLED, R_FAULT, SLIP_CAP, SLIP_N, STATE,
                             TARGET_SLIP, THETA, TORQUE_FRONT, TORQUE_REAR, TQ_DONE, TQ_FRONT0,
                             T_COOL_END, T_DONE, T_LAST_MU, T_PREV, T_PREV_OK, T_RAMP0, T_STATE,
                             UP_AXLE, UP_BIAS, UP_CS, UP_MU, UP_VX, V0, VEH_I_F, VEH_I_R, VEH_R,
                             V_HAT, V_INT, WS_FL, WS_FR, WS_RL, WS_RR, Y, YAW_BIAS, YAW_EMA,
                             YAW_RATE)

_DEG2RAD = math.pi / 180.0       # math.radians: x · (π / 180)
_EARTH_R = 6_378_137.0
_BRAKE0 = 2 * SLIP_CAP           # hist: the brake requests' rows after the slips'


@kernel
def value(up, i):
    """An upstream estimate's value when it is valid and finite, else NaN."""
    v = up[i]
    return v if up[i + 1] == 1.0 and math.isfinite(v) else math.nan


@kernel
def event(s, kind, code):
    k = int(s[N_EV])
    s[EV0 + 2 * k] = kind
    s[EV0 + 2 * k + 1] = code
    s[N_EV] = k + 1


@kernel
def set_state(s, state, t):
    s[STATE] = state
    s[T_STATE] = t


@kernel
def idle_zero(s):
    s[TORQUE_FRONT] = 0.0
    s[TORQUE_REAR] = 0.0
    s[BRAKE_REAR_PA] = 0.0


@kernel
def abort(t, s, p, code):
    """Drop the request at once: ABORT with the reason's ``code``."""
    idle_zero(s)
    s[ABORT_CODE] = code
    event(s, EV_FINISH, OUT_ABORTED * 100 + code)
    set_state(s, ABORT, t)
    s[T_COOL_END] = t + p[ABORT_HOLD_S] + p[COOLDOWN_S]


@kernel
def request(s, h, p, tq_front):
    """The front torque request (within its limit) and the rear axle's hold: the rear motor
    regenerating ``T i_f / i_r`` or, in a brake hold, the rear line pressure (kept in ``h`` for
    the brake gate's allowance)."""
    tq = pmin(pmax(tq_front, 0.0), p[MAX_FRONT_TORQUE_NM])
    s[TORQUE_FRONT] = tq
    if s[PLAN_BRAKE] == 1.0:
        s[TORQUE_REAR] = 0.0
        b = pmin(tq * p[VEH_I_F] / (2.0 * s[PLAN_GAIN]), p[MAX_REAR_BRAKE_PA])
        s[BRAKE_REAR_PA] = b
        if s[T_PREV_OK] == 1.0:
            n = int(s[BRAKE_N])
            if _BRAKE0 + 2 * n + 2 > len(h):      # full: the oldest row goes
                for i in range(_BRAKE0, _BRAKE0 + 2 * n - 2):
                    h[i] = h[i + 2]
                n -= 1
            h[_BRAKE0 + 2 * n] = s[T_PREV]
            h[_BRAKE0 + 2 * n + 1] = b
            s[BRAKE_N] = n + 1
    else:
        s[TORQUE_REAR] = -pmin(tq * p[VEH_I_F] / p[VEH_I_R], p[MAX_REAR_TORQUE_NM])
        s[BRAKE_REAR_PA] = 0.0
    s[PEAK_REQ] = pmax(s[PEAK_REQ], tq)


@kernel
def track_friction(t, s, x, ok, up):
    """A new valid μ estimate: when and where (distance travelled, GPS) it came, and μ̂, Ĉ of
    the front axle."""
    mu = up[UP_MU]
    if not (up[UP_MU + 1] == 1.0 and math.isfinite(mu)):
        return
    tu = up[UP_MU + 2]
    if s[MU_SEEN_OK] == 1.0 and tu == s[MU_SEEN_T] and mu == s[MU_SEEN_V]:
        return
    s[MU_SEEN_OK], s[MU_SEEN_T], s[MU_SEEN_V] = 1.0, tu, mu
    s[T_LAST_MU], s[D_LAST_MU] = t, s[DISTANCE]
    lat, lon = get(x, ok, GPS_LAT), get(x, ok, GPS_LON)
    if math.isfinite(lat) and math.isfinite(lon):
        s[POS_OK], s[LAT0], s[LON0] = 1.0, lat, lon
    else:
        s[POS_OK] = 0.0
    if not (up[UP_AXLE + 1] == 1.0) or up[UP_AXLE] < 0.5:          # the front axle's
        cs = up[UP_CS]
        s[MU_HAT] = mu
        s[CS_HAT] = cs if up[UP_CS + 1] == 1.0 and math.isfinite(cs) else math.nan


@kernel
def friction_stale(t, s, x, ok, p):
    """No valid μ both recent (time) and near (distance travelled; the GPS distance when both
    ends have a fix, whichever is shorter)."""
    if t - s[T_LAST_MU] >= p[REFRESH_TIME_S]:
        return True
    d = s[DISTANCE] - s[D_LAST_MU]
    lat, lon = get(x, ok, GPS_LAT), get(x, ok, GPS_LON)
    if s[POS_OK] == 1.0 and math.isfinite(lat) and math.isfinite(lon):
        la0 = s[LAT0]
        dn = ((lat - la0) * _DEG2RAD) * _EARTH_R
        de = ((lon - s[LON0]) * _DEG2RAD) * _EARTH_R * math.cos(la0 * _DEG2RAD)
        d = pmin(d, hypot(dn, de))
    return d >= p[REFRESH_DISTANCE_M]


@kernel
def actuator_fault(t, s, x, ok):
    """The front motor's measured torque does not follow the request (0.5 s into the ramp: at
    least half the requested increase, 20 N·m of slack); in a brake hold, the rear line
    pressures do not follow theirs (half of it, 2 bar of slack)."""
    if not (ok[EM_FRONT] != -1 and math.isfinite(s[TQ_FRONT0])) or s[STATE] != RAMP:
        return False
    if t - s[T_RAMP0] < 0.5:
        return False
    meas = get(x, ok, EM_FRONT)
    if not math.isfinite(meas) or (meas - s[TQ_FRONT0]) < 0.5 * s[TORQUE_FRONT] - 20.0:
        return True
    if s[BRAKE_REAR_PA] > 0.0 and (ok[BRAKE_P_RL] != -1 or ok[BRAKE_P_RR] != -1):
        lo = math.inf
        first = True
        for i in (BRAKE_P_RL, BRAKE_P_RR):
            if ok[i] != -1:
                v = get(x, ok, i)
                if not math.isfinite(v):
                    return True
                lo = v if first else pmin(lo, v)
                first = False
        return lo < 0.5 * s[BRAKE_REAR_PA] - 2e5
    return False


@kernel
def integrate_ramp(t, s, h, p, x, ok, up, dt):
    """The ramp's references since its start: velocity v̂ₜ₀ + ∫(a_x − β̂) dt, heading
    ∫(r − r_ref) dt, lateral deviation ∫ v sin ψ dt, grade ∫ pitch rate dt; the axles' slips
    against that velocity and the highest front wheel's (into ``h``)."""
    R = p[VEH_R]
    a_x, r = get(x, ok, ACCEL_X), get(x, ok, YAW_RATE)
    beta = value(up, UP_BIAS)
    beta = beta if math.isfinite(beta) else 0.0
    if math.isfinite(a_x):
        s[V_INT] += (a_x - beta) * dt
    vi = s[V_INT]
    r_ref = yaw_ref(x, ok, vi, p)
    if math.isfinite(r) and math.isfinite(r_ref):
        s[PSI] += (r - r_ref - s[YAW_BIAS]) * dt
    q = get(x, ok, PITCH_RATE)
    if math.isfinite(q):
        s[THETA] += (q - s[PITCH_BIAS]) * dt
    s[Y] += vi * math.sin(s[PSI]) * dt
    vr = pmax(vi, 1.0)
    f0, f1, r0, r1 = get(x, ok, WS_FL), get(x, ok, WS_FR), get(x, ok, WS_RL), get(x, ok, WS_RR)
    front = math.isfinite(f0) and math.isfinite(f1)
    s[FRONT_SLIP] = (0.5 * (f0 + f1) * R - vi) / vr if front else math.nan
    s[REAR_SLIP] = ((0.5 * (r0 + r1) * R - vi) / vr if math.isfinite(r0) and math.isfinite(r1)
                    else math.nan)
    wheel_slip = (pmax(f0, f1) * R - vi) / vr if front else math.nan
    n = int(s[SLIP_N])
    if n == SLIP_CAP:                                  # the last SLIP_CAP rows are kept
        for i in range(2 * SLIP_CAP - 2):
            h[i] = h[i + 2]
        n -= 1
    h[2 * n] = t
    h[2 * n + 1] = wheel_slip
    s[SLIP_N] = n + 1


@kernel
def relative_gates(t, s, h, g, p, x, ok, gap):
    """The abort conditions on top of the instantaneous gates: the brake hold's allowance, the
    speed window of the ramp's velocity, and those relative to the ramp start."""
    n, k, allow = int(s[BRAKE_N]), 0, 0.0
    for i in range(n):          # the brake hold: the requests of the last 0.15 s (line lag)
        tb, pb = h[_BRAKE0 + 2 * i], h[_BRAKE0 + 2 * i + 1]
        if t - tb <= 0.15:
            h[_BRAKE0 + 2 * k], h[_BRAKE0 + 2 * k + 1] = tb, pb
            allow = pb if k == 0 else pmax(allow, pb)
            k += 1
    s[BRAKE_N] = k
    if allow > 0.0:
        g[G_BRAKE] = 1 if brakes_small(x, ok, p[MAX_BRAKE_PRESSURE_PA], allow) else 0
    vi = s[V_INT]
    g[G_SPEED_WINDOW] = 1 if g[G_SPEED_WINDOW] == 1 and p[MIN_SPEED_MPS] <= vi <= p[MAX_SPEED_MPS] else 0
    pedal0 = s[PEDAL0]
    moved = (math.isfinite(pedal0) and ok[ACCEL_PEDAL] != -1
             and abs(get(x, ok, ACCEL_PEDAL) - pedal0) > p[MAX_ACCEL_PEDAL_CHANGE])
    g[G_ACCEL_PEDAL] = 0 if moved else 1
    g[G_SPEED_CHANGE] = 1 if abs(vi - s[V0]) <= p[MAX_SPEED_CHANGE_MPS] else 0
    g[G_HEADING_CHANGE] = 1 if abs(s[PSI]) <= p[MAX_HEADING_CHANGE_RAD] else 0
    g[G_LATERAL_DEVIATION] = 1 if abs(s[Y]) <= p[MAX_LATERAL_DEVIATION_M] else 0
    g[G_GRADE_CHANGE] = 1 if abs(s[THETA]) <= p[MAX_GRADE_CHANGE_RAD] else 0
    fs, rs = s[FRONT_SLIP], s[REAR_SLIP]
    g[G_FRONT_SLIP] = 1 if math.isfinite(fs) and fs <= p[MAX_SLIP] else 0
    g[G_REAR_SLIP] = 1 if math.isfinite(rs) and rs >= -p[MAX_REAR_SLIP] else 0
    g[G_FAULT] = 1 if not gap and not actuator_fault(t, s, x, ok) else 0


@kernel
def aborted(t, s, h, g, p, x, ok, gap):
    """The abort conditions; the first that fails aborts (True)."""
    relative_gates(t, s, h, g, p, x, ok, gap)
    if p[ENABLED] == 0.0:
        abort(t, s, p, R_DISABLED)
        return True
    for k in ABORTS:
        if g[k] == 0:
            abort(t, s, p, GATE_CODES[k])
            return True
    return False


@kernel
def ramp(t, s, h, p):
    """RAMP: the front torque rises at the plan's rate; at the peak torque, the target slip or
    near the car's TCS threshold the ramp is DONE."""
    tq = s[PLAN_RATE] * (t - s[T_RAMP0])
    tcs = tcs_near(h, int(s[SLIP_N]), s[V_INT], p)
    peak, fs = s[PLAN_PEAK], s[FRONT_SLIP]
    if tq >= peak or fs >= p[TARGET_SLIP] or tcs:
        event(s, EV_END, END_PEAK if tq >= peak else END_TARGET if fs >= p[TARGET_SLIP] else END_TCS)
        set_state(s, DONE, t)
        s[T_DONE], s[TQ_DONE] = t, pmin(tq, peak)
        tq = s[TQ_DONE]
    request(s, h, p, tq)


@kernel
def ramp_down(t, s, h, p):
    """DONE: the torque falls to 0 over ``ramp_down_s``, then COOLDOWN for ``cooldown_s``."""
    tq = s[TQ_DONE] * (1.0 - (t - s[T_DONE]) / p[RAMP_DOWN_S])
    if tq <= 0.0:
        request(s, h, p, 0.0)
        event(s, EV_FINISH, OUT_DONE * 100)
        set_state(s, COOLDOWN, t)
        s[T_COOL_END] = t + p[COOLDOWN_S]
    else:
        request(s, h, p, tq)


@kernel
def run_excitation(t, s, hist, g, p, x, ok, up, dt, gap):
    """RAMP and DONE: the ramp's integrals, the abort conditions, the ramp or its ramp down."""
    h = view(hist)
    integrate_ramp(t, s, h, p, x, ok, up, dt)
    if not aborted(t, s, h, g, p, x, ok, gap):
        if s[STATE] == RAMP:
            ramp(t, s, h, p)
        else:
            ramp_down(t, s, h, p)
    store(hist, h)


@kernel
def update_means(s, p, x, ok, v_hat, dt):
    """The recent means of the pitch rate (τ 0.5 s) and of the yaw rate the driver did not
    steer (τ 2 s)."""
    q = get(x, ok, PITCH_RATE)
    if math.isfinite(q):
        e = s[PITCH_EMA]
        s[PITCH_EMA] = q if not math.isfinite(e) else e + dt / (0.5 + dt) * (q - e)
        s[PITCH_N] += 1.0
    else:
        s[PITCH_EMA], s[PITCH_N] = math.nan, 0.0
    er = get(x, ok, YAW_RATE) - yaw_ref(x, ok, v_hat, p)
    if math.isfinite(er):
        e = s[YAW_EMA]
        s[YAW_EMA] = er if not math.isfinite(e) else e + dt / (2.0 + dt) * (er - e)


@kernel
def entry_gates(t, s, g, p, x, ok, up, v_hat, dt):
    """The entry gates on top of the instantaneous ones (all but ``crlb``); True when they all
    hold."""
    a_x = get(x, ok, ACCEL_X)
    beta = value(up, UP_BIAS)
    g[G_LONG_ACCEL] = 1 if math.isfinite(a_x) and abs(
        a_x - (beta if math.isfinite(beta) else 0.0)) <= p[MAX_LONG_ACCEL_MPS2] else 0
    g[G_ENABLED] = 1 if p[ENABLED] != 0.0 else 0
    fin = math.isfinite(v_hat)
    g[G_SIGNALS] = 1 if g[G_SIGNALS] == 1 and fin else 0
    g[G_SPEED_WINDOW] = 1 if (g[G_SPEED_WINDOW] == 1 and fin
                              and p[MIN_SPEED_MPS] <= v_hat <= p[MAX_SPEED_MPS]) else 0
    g[G_COOLDOWN] = 1 if t >= s[T_COOL_END] else 0
    update_means(s, p, x, ok, v_hat, dt)
    # the recent mean pitch rate (one sample's gyro noise is larger than the limit; before
    # 0.5 s of samples it cannot tell, and arming lasts longer than that)
    g[G_GRADE] = 1 if (ok[PITCH_RATE] == -1 or s[PITCH_N] < p[HALF_TICKS]
                       or abs(s[PITCH_EMA]) <= p[MAX_PITCH_RATE_RAD_S]) else 0
    g[G_RECENT_ESTIMATE] = 1 if friction_stale(t, s, x, ok, p) else 0
    for k in ENTRY:
        if k != G_CRLB and g[k] != 1:
            return False
    return True


@kernel
def start_ramp(t, s, h, p, x, ok, plan):
    """ARMED → RAMP: the plan, and the ramp's references (time, speed, pedal, motor torque, the
    gyros' offsets as the recent means see them)."""
    s[PLAN_PEAK], s[PLAN_RATE], s[PLAN_BRAKE], s[PLAN_GAIN] = plan[1], plan[2], plan[3], plan[4]
    event(s, EV_RAMP, 0)
    v_hat = s[V_HAT]
    s[T_RAMP0], s[V0], s[V_INT] = t, v_hat, v_hat
    s[PSI] = s[Y] = s[THETA] = 0.0
    s[SLIP_N] = s[BRAKE_N] = 0.0
    s[PITCH_BIAS] = s[PITCH_EMA] if math.isfinite(s[PITCH_EMA]) else 0.0
    s[YAW_BIAS] = s[YAW_EMA] if math.isfinite(s[YAW_EMA]) else 0.0
    pedal = get(x, ok, ACCEL_PEDAL)
    if math.isfinite(pedal):
        s[PEDAL0] = pedal
    s[TQ_FRONT0] = get(x, ok, EM_FRONT)
    set_state(s, RAMP, t)
    request(s, h, p, 0.0)


@kernel
def transition(t, s, hist, g, p, x, ok, plan):
    """The first failing entry gate (``blocked_by``); COOLDOWN ends when its gate holds; a
    failing gate disarms; IDLE arms; ARMED held for ``arm_s`` starts the ramp."""
    first = -1
    for k in ENTRY:
        if g[k] != 1:
            first = k
            break
    s[BLOCKED_BY] = first
    state = s[STATE]
    if state == COOLDOWN:
        if g[G_COOLDOWN] == 1:
            set_state(s, IDLE, t)
        return
    if first >= 0:
        if state == ARMED:
            event(s, EV_DISARM, first)
            set_state(s, IDLE, t)
        return
    if state == IDLE:
        set_state(s, ARMED, t)
        event(s, EV_ARM, 0)
        s[PEAK_REQ] = 0.0
        s[PEDAL0] = get(x, ok, ACCEL_PEDAL)
    elif state == ARMED and t - s[T_STATE] >= p[ARM_S]:
        h = view(hist)
        start_ramp(t, s, h, p, x, ok, plan)
        store(hist, h)


@kernel
def clock_and_travel(t, s, p, x, ok, up):
    """The tick's dt (clamped to [0, 0.1] s), whether it is a gap in the ticks, and v̂; the
    distance travelled (v̂, else the mean wheel speed)."""
    dt = t - s[T_PREV] if s[T_PREV_OK] == 1.0 else 0.0
    s[T_PREV], s[T_PREV_OK] = t, 1.0
    gap = not (0.0 <= dt <= 0.1)
    dt = pmin(pmax(dt, 0.0), 0.1)
    v_hat = value(up, UP_VX)
    if math.isfinite(v_hat):
        v_now = v_hat
    else:
        w0, w1, w2, w3 = get(x, ok, WS_FL), get(x, ok, WS_FR), get(x, ok, WS_RL), get(x, ok, WS_RR)
        fin = math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2) and math.isfinite(w3)
        v_now = 0.25 * (0.0 + w0 + w1 + w2 + w3) * p[VEH_R] if fin else math.nan
    if math.isfinite(v_now):
        s[DISTANCE] += abs(v_now) * dt
    return dt, gap, v_hat


@kernel
def outputs(s, out):
    """The published values (:data:`~.planner_layout.OUTPUTS`): the request only while an
    excitation runs."""
    state = s[STATE]
    active = state == RAMP or state == DONE
    out[0] = s[TORQUE_FRONT] if active else 0.0
    out[1] = s[TORQUE_REAR] if active else 0.0
    out[2] = s[BRAKE_REAR_PA] if active else 0.0
    out[3] = float(state)
    out[4] = 1.0 if active else 0.0
    out[5] = 1.0 if state == ABORT else 0.0
    out[6] = float(s[ABORT_CODE])


@kernel
def step(t, sf, hist, g, prm, vals, valid, ages, up, plan, out):
    """One tick up to the plan: returns :data:`~.planner_layout.NEED_PLAN` when every entry gate
    but ``crlb`` holds (then :func:`finish`), else 0 (the tick done, ``out`` written)."""
    s, gg, p, x, ok = view(sf), blank_gates(g), view(prm), view(vals), view(valid)
    u = view(up)
    s[N_EV] = 0.0
    dt, gap, v_hat = clock_and_travel(t, s, p, x, ok, u)
    track_friction(t, s, x, ok, u)
    instant_gates(gg, x, ok, view(ages), p)
    if gg[G_SIGNALS] == 1 and not trusted(x, ok, u, p):
        gg[G_SIGNALS] = 0
    state, need = s[STATE], 0
    if state == RAMP or state == DONE:
        run_excitation(t, s, hist, gg, p, x, ok, u, dt, gap)
    else:
        idle_zero(s)
        if state == ABORT:
            if t - s[T_STATE] >= p[ABORT_HOLD_S]:
                set_state(s, COOLDOWN, t)
        elif entry_gates(t, s, gg, p, x, ok, u, v_hat, dt):
            s[V_HAT] = v_hat
            need = NEED_PLAN
        else:
            gg[G_CRLB] = 0
            transition(t, s, hist, gg, p, x, ok, plan)
    if need == 0:
        outputs(s, out)
    store(sf, s)
    store(g, gg)
    return need


@kernel
def finish(t, sf, hist, g, prm, vals, valid, plan, out):
    """The rest of a tick :func:`step` left for the plan: the ``crlb`` gate (``plan[0]``: 1 when
    a ramp fits, then its peak torque, rate, brake hold and brake gain), the transition."""
    s, gg, p, x, ok = view(sf), view(g), view(prm), view(vals), view(valid)
    gg[G_CRLB] = 1 if plan[0] == 1.0 else 0
    transition(t, s, hist, gg, p, x, ok, plan)
    outputs(s, out)
    store(sf, s)
    store(g, gg)


@kernel
def fault(t, sf, prm, out):
    """An internal error: a running excitation aborts (``fault``), else the request is zero."""
    s, p = view(sf), view(prm)
    s[N_EV] = 0.0
    state = s[STATE]
    if state == RAMP or state == DONE:
        abort(t, s, p, R_FAULT)
    else:
        idle_zero(s)
    outputs(s, out)
    store(sf, s)


@kernel
def step_rows(ts, i0, i1, sf, hist, g, prm, vals, valid, ages, up, plan, out, outs):
    """:func:`step` on the rows ``i0`` … ``i1 - 1`` of a block's inputs (``vals``, ``valid``,
    ``ages``, ``up``: a row a tick), each tick's ``out`` into its row of ``outs``, up to the
    first tick that needs the planner's Python. Returns ``2 i + 1`` where tick ``i`` needs its
    plan (:data:`~.planner_layout.NEED_PLAN`: its row of ``outs`` left for :func:`finish`),
    ``2 i`` where it has events, ``2 i1`` where no tick did."""
    for i in range(i0, i1):
        need = step(ts[i], sf, hist, g, prm, vals[i], valid[i], ages[i], up[i], plan, out)
        if need != 0:
            return 2 * i + 1
        row = outs[i]
        for k in range(len(out)):
            row[k] = out[k]
        if sf[N_EV] != 0.0:
            return 2 * i
    return 2 * i1
