"""The inertial estimator's whole tick as one kernel: :func:`step` over plain arrays.

The method is :mod:`canest.estimators.inertial`'s (its docstring has eq. 3.32, the regressor
and the gate); this is its arithmetic: the events that widen the mass's covariance (a seatbelt
change, a long stop), the regressor ``y = Σ_i (T_i − I_w ω̇_i) / R``, ``h = [a_m, g, ½ ρ v_x²]``
of eq. 3.32, the gate, the block average, the RLS update (:mod:`.rls`) and the outputs
``(m, f_r, C_dA)`` with their stds. Its arrays:

- ``prm`` (float64, :data:`N_PRM` + 0): the options and vehicle constants it uses
  (:func:`params`);
- ``sf`` (float64): the gear and when it last changed, the stop, the blocks counted, the time of
  the last update, the block average's scalars (:mod:`.arrays`), then each seat's belt as last
  seen (NaN: never);
- the RLS filter's arrays (:mod:`.rls`), ``blk`` the block's samples, ``smp`` and ``mean``
  (1 + 3 each: ``y``, ``h``), ``keys`` (2 × :data:`N_KEY`: what the outputs are of, now and
  when last computed);
- the tick's inputs ``vals`` and ``valid`` over :data:`ROLES` and the seats' roles, ``ages``
  over the first three (the motor torques and a_x), and ``up`` (3 per name of
  :data:`UPSTREAM`, :func:`~.arrays.fill_upstream`);
- ``out`` (3 × 4, flat): value, std, valid, t_updated of :data:`OUTPUTS`.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .arrays import B_N, block_add, get, motor_torque, same_bits, scalars, sealed, up_there, up_valid
from .fp import sq
from .jit import kernel
from .rls import update

WHEELS = ("fl", "fr", "rl", "rr")
ROLES = ("em_torque_front", "em_torque_rear", "accel_x") + tuple(
    f"brake_pressure_{w}" for w in WHEELS) + (
    "brake_pressure", "brake_pedal", "steering_wheel_angle", "accel_y", "gear", "abs_active",
    "tcs_active", "esc_active", "ice_torque")
(IN_EMF, IN_EMR, IN_AX, IN_BPW, _, _, _, IN_BP, IN_PEDAL, IN_STEER, IN_AY, IN_GEAR, IN_ABS,
 IN_TCS, IN_ESC, IN_ICE, IN_SEATS) = range(17)       # the seats' belt roles from IN_SEATS on

UPSTREAM = ("standstill", "accel_x_plausible", "accel_offset_x_mps2", "wheel_radius_scale",
            "vx_mps") + tuple(f"wheel_accel_{w}_radps2" for w in WHEELS) + tuple(
    f"slip_{w}" for w in WHEELS) + ("pitch_gradient_rad_per_g",)
(UP_STILL, UP_PLAUSIBLE, UP_OFFSET, UP_SCALE, UP_VX, UP_WDOT, _, _, _, UP_SLIP, _, _, _,
 UP_PITCH, N_UP) = range(15)

OUTPUTS = ("mass_kg", "rolling_resistance_coeff", "drag_area_m2")

OPTION_KEYS = ("rho_air", "v_min_mps", "v_max_mps", "v_cruise_min_mps", "a_min_mps2",
               "a_max_mps2", "max_steer_rad", "max_ay_mps2", "max_slip", "max_brake_pressure_pa",
               "max_age_s", "gear_settle_s", "radius_scale_std", "torque_scale_std",
               "occupant_std_kg", "load_stop_s", "load_std_kg", "mass_valid_rel_std",
               "f_r_valid_std", "drag_area_valid_std_m2", "block_s")
(RHO_AIR, V_MIN, V_MAX, V_CRUISE_MIN, A_MIN, A_MAX, MAX_STEER, MAX_AY, MAX_SLIP, MAX_BRAKE_P,
 MAX_AGE, GEAR_SETTLE, RADIUS_SCALE_STD, TORQUE_SCALE_STD, OCCUPANT_STD, LOAD_STOP, LOAD_STD,
 MASS_VALID_REL_STD, FR_VALID_STD, CDA_VALID_STD, BLOCK_S,
 VEH_M, VEH_G, VEH_R, VEH_I_F, VEH_I_R, VEH_I_W, VEH_I_S, N_SEATS, N_PRM) = range(30)
MIN_SAMPLES = 3

(GEAR, GEAR_CHANGED_T, STILL_SINCE, STOP_WIDENED, N_BLOCKS, T_LEARNED, BLOCK) = range(7)
BELTS = BLOCK + 4          # one per seat
N_KEY = 17                 # θ, P, the offset and its std, t_learned, the radius scale and its std

_NAN = math.nan
_isfinite = math.isfinite


def params(opt: Mapping[str, Any], vc: Any, n_seats: int) -> np.ndarray:
    """``prm`` from the options dict and the vehicle constants."""
    return np.array([float(opt[k]) for k in OPTION_KEYS]
                    + [vc.m, vc.g, vc.R, vc.i_f, vc.i_r, vc.I_w, vc.i_s, float(n_seats)])


def new_state(n_seats: int) -> np.ndarray:
    """A fresh estimator's ``sf``: nothing seen."""
    sf = np.full(BELTS + n_seats, _NAN)
    sf[GEAR_CHANGED_T] = -math.inf
    sf[STOP_WIDENED] = sf[N_BLOCKS] = 0.0
    return sf


@kernel
def step(t, theta, P, S, rf, rp, p_max, bound, sf_a, prm_a, vals_a, valid_a, ages_a, up_a, blk,
         smp_a, mean, keys, out_a):
    """One tick: the events, the sample of eq. 3.32 if the gate passes, the block, the RLS
    update when a block completes; the outputs into ``out`` when what they are of changed
    (returns whether they did)."""
    sf, prm, smp = scalars(sf_a), scalars(prm_a), scalars(smp_a)
    vals, valid, ages, up = scalars(vals_a), scalars(valid_a), scalars(ages_a), scalars(up_a)
    events(t, theta, P, sf, prm, vals, valid, up)
    b, sb = offset(up)
    rs, srs = radius_scale(up, prm)
    has = sample(t, sf, prm, vals, valid, ages, up, b, rs, smp)
    if block_add(t, sf, BLOCK, blk, smp, has, prm[BLOCK_S], MIN_SAMPLES, mean):
        if update(theta, P, S, rf, rp, p_max, bound, mean[1:].copy(), mean[0], _NAN, False,
                  mean[:0], False):
            sf[N_BLOCKS] += 1.0
            sf[T_LEARNED] = t
    sf_a[:] = sf
    return outputs(theta, P, sf, prm, up, b, sb, rs, srs, keys, out_a)


@kernel
def step_block(k, ts, theta, P, S, rf, rp, p_max, bound, sf, prm, vals, valid, ages, up, blk,
               smp, mean, keys, out, outs, pub):
    """:func:`step` for the ticks ``k`` … of ``ts`` (row ``k`` of ``vals``, ``valid``,
    ``ages``, ``up``), ``out`` into ``outs[k]`` once the outputs were ever computed
    (``pub[0]``, set here; before, ``outs[k]`` is left as it is). Stops where ``blk`` has no
    row free (the caller grows it); returns the tick it stopped at."""
    n = ts.shape[0]
    while k < n:
        if sf[BLOCK_N] >= blk.shape[0]:
            return k
        if step(ts[k], theta, P, S, rf, rp, p_max, bound, sf, prm, vals[k], valid[k], ages[k],
                up[k], blk, smp, mean, keys, out):
            pub[0] = 1.0
        if pub[0] != 0.0:
            outs[k, :] = out
        k += 1
    return k


@kernel
def widen_mass(theta, P, sigma):
    """Widen the covariance by ``sigma`` of mass along ``∂θ/∂m = [1, f_r', 0]`` (f_r kept)."""
    J = np.array([1.0, theta[1] / max(theta[0], 1.0), 0.0])
    P[:] = P + np.outer(J, J) * sq(sigma)


@kernel
def events(t, theta, P, sf, prm, vals, valid, up):
    """A seatbelt's change widens the mass by an occupant's, a stop longer than ``load_stop_s``
    by ``load_std_kg``; a gear change is noted."""
    for i in range(int(prm[N_SEATS])):
        b = get(vals, valid, IN_SEATS + i, _NAN)
        if not _isfinite(b):
            continue
        prev = sf[BELTS + i]
        if prev == prev and (b > 0.5) != (prev > 0.5):
            widen_mass(theta, P, prm[OCCUPANT_STD])
        sf[BELTS + i] = b
    if up_valid(up, UP_STILL) and up[3 * UP_STILL] > 0.5:
        if not _isfinite(sf[STILL_SINCE]):
            sf[STILL_SINCE], sf[STOP_WIDENED] = t, 0.0
        elif sf[STOP_WIDENED] == 0.0 and t - sf[STILL_SINCE] >= prm[LOAD_STOP]:
            widen_mass(theta, P, prm[LOAD_STD])
            sf[STOP_WIDENED] = 1.0
    else:
        sf[STILL_SINCE] = _NAN
    g = get(vals, valid, IN_GEAR, _NAN)
    if _isfinite(g):
        if _isfinite(sf[GEAR]) and g != sf[GEAR]:
            sf[GEAR_CHANGED_T] = t
        sf[GEAR] = g


@kernel
def radius_scale(up, prm):
    """The rolling radius over the nominal and its std: the velocity estimator's, or 1 and
    ``radius_scale_std``."""
    v, s = up[3 * UP_SCALE], up[3 * UP_SCALE + 1]
    if up_valid(up, UP_SCALE) and _isfinite(v) and _isfinite(s) and 0.9 < v < 1.1:
        return v, s
    return 1.0, prm[RADIUS_SCALE_STD]


@kernel
def offset(up):
    """The accelerometer offset and its std (0 and 0.3 m/s² without a valid estimate)."""
    v, s = up[3 * UP_OFFSET], up[3 * UP_OFFSET + 1]
    if up_valid(up, UP_OFFSET) and _isfinite(v) and _isfinite(s):
        return v, s
    return 0.0, 0.3


@kernel
def pitch_corrected(a_m, up, i, wsum, R):
    """``a_m`` less the body pitch's ``K a_x`` (``K`` upstream estimate ``i``, ``a_x`` the
    tread's ``¼ Σ ω̇ R``): :func:`canest.estimators._common.pitch_corrected_accel`."""
    k = up[3 * i]
    if not up_valid(up, i) or not _isfinite(k):
        return a_m
    return a_m - k * (0.25 * wsum * R)


@kernel
def sample(t, sf, prm, vals, valid, ages, up, b, rs, smp):
    """The regressor of eq. 3.32 into ``smp`` (``y``, ``h``); whether it passes the gate
    (``b`` the accelerometer offset, ``rs`` the rolling radius's scale)."""
    tf = motor_torque(vals, valid, IN_EMF, IN_EMF, IN_EMR, IN_ICE)
    tr = motor_torque(vals, valid, IN_EMR, IN_EMF, IN_EMR, IN_ICE)
    a_m = get(vals, valid, IN_AX, _NAN)
    v = up[3 * UP_VX]
    if not (up_valid(up, UP_VX) and _isfinite(tf) and _isfinite(tr) and _isfinite(a_m)
            and _isfinite(v)):
        return False
    wsum = 0.0
    for i in range(4):
        w = up[3 * (UP_WDOT + i)]
        if not up_valid(up, UP_WDOT + i) or not _isfinite(w):
            return False
        wsum += w
    r_eff = prm[VEH_R] * rs
    y = (tf * prm[VEH_I_F] + tr * prm[VEH_I_R] - prm[VEH_I_W] * wsum) / r_eff
    a_c = pitch_corrected(a_m, up, UP_PITCH, wsum, r_eff)
    smp[0], smp[1], smp[2], smp[3] = y, a_c, prm[VEH_G], 0.5 * prm[RHO_AIR] * v * v
    return _isfinite(y) and abs(y) < 3.0 * prm[VEH_M] * prm[VEH_G] and \
        gate(t, sf, prm, vals, valid, ages, up, a_c, v, b)


@kernel
def gate(t, sf, prm, vals, valid, ages, up, a_m, v, b):
    """Paper B's conditions for an informative, model-consistent sample (the module docstring
    of :mod:`canest.estimators.inertial`)."""
    if up_there(up, UP_PLAUSIBLE) and (not up_valid(up, UP_PLAUSIBLE)
                                       or up[3 * UP_PLAUSIBLE] < 0.5):
        return False
    if not (prm[V_MIN] <= v <= prm[V_MAX]) or abs(a_m) > prm[A_MAX]:
        return False
    if abs(a_m - b) < prm[A_MIN] and v < prm[V_CRUISE_MIN]:
        return False
    for i in (IN_EMF, IN_EMR, IN_AX):
        if valid[i] != -1 and ages[i] > prm[MAX_AGE]:
            return False
    p_common = get(vals, valid, IN_BP, 0.0)
    for i in range(IN_BPW, IN_BPW + 4):
        p = get(vals, valid, i, p_common)
        if valid[i] == 0 or (_isfinite(p) and p > prm[MAX_BRAKE_P]):
            return False
    if get(vals, valid, IN_PEDAL, 0.0) > 0.5:
        return False
    for i in (IN_ABS, IN_TCS, IN_ESC):
        if get(vals, valid, i, 0.0) > 0.5:
            return False
    if t - sf[GEAR_CHANGED_T] < prm[GEAR_SETTLE]:
        return False
    sw, ay = get(vals, valid, IN_STEER, 0.0), get(vals, valid, IN_AY, 0.0)
    if not (_isfinite(sw) and _isfinite(ay)) or abs(sw / prm[VEH_I_S]) > prm[MAX_STEER] \
            or abs(ay) > prm[MAX_AY]:
        return False
    for i in range(UP_SLIP, UP_SLIP + 4):
        if not up_valid(up, i) or abs(up[3 * i]) > prm[MAX_SLIP]:
            return False
    return True


@kernel
def parameters_of(theta, P, prm, up):
    """:func:`parameters` with the upstream offset and radius scale."""
    b, sb = offset(up)
    return parameters(theta, P, prm, up, b, sb, radius_scale(up, prm)[1])


@kernel
def parameters(theta_a, P, prm, up, b, sb, s_scale):
    """(m, f_r, C_dA, their stds) with the systematic terms: f_r = θ₂/θ₁ + b/g (``b`` the
    accelerometer offset, ``sb`` its std); the torque and the rolling radius's scale errors
    (``s_scale``) scale m and C_dA, the pitch gradient's m."""
    theta = scalars(theta_a)
    m = theta[0]
    if not _isfinite(m) or m <= 0:
        return _NAN, _NAN, _NAN, _NAN, _NAN, _NAN
    g = prm[VEH_G]
    fr = theta[1] / m + b / g
    J = np.array([-theta[1] / sq(m), 1.0 / m, 0.0])
    var_fr = J @ P @ J + sq(sb / g)
    s_pitch = up[3 * UP_PITCH + 1]
    if not (up_valid(up, UP_PITCH) and _isfinite(s_pitch)):
        s_pitch = 0.0
    tss = prm[TORQUE_SCALE_STD]
    rel_m = sq(tss) + sq(s_scale) + sq(s_pitch)
    sm = math.sqrt(P[0, 0] + rel_m * m * m)
    sc = math.sqrt(P[2, 2] + (sq(tss) + sq(s_scale)) * sq(theta[2]))
    return m, fr, theta[2], sm, math.sqrt(max(var_fr, 0.0)), sc


@kernel
def outputs(theta, P, sf, prm, up, b, sb, rs, srs, keys, out_a):
    """The estimates into ``out``, if what they are of (θ, P, the offset ``b`` and its std,
    t_learned, the radius scale ``rs`` and its std: ``keys[0]``) is not what they were last
    computed of (``keys[1]``)."""
    key = keys[0]
    key[0:3] = theta
    key[3:12] = P.ravel()
    key[12], key[13], key[14], key[15], key[16] = b, sb, sf[T_LEARNED], rs, srs
    if same_bits(key, keys[1]):
        return False
    keys[1] = key
    out = scalars(out_a)
    m, fr, cda, sm, sfr, sc = parameters(theta, P, prm, up, b, sb, srs)
    vm = prm[VEH_M]
    plaus_m = _isfinite(m) and 0.3 * vm < m < 3.0 * vm
    tl = sf[T_LEARNED]
    put(out, 0, m, sm, plaus_m and sm < prm[MASS_VALID_REL_STD] * m, tl)
    put(out, 1, fr, sfr, plaus_m and 0.0 < fr < 0.05 and sfr < prm[FR_VALID_STD], tl)
    put(out, 2, cda, sc, plaus_m and 0.05 < cda < 3.0 and sc < prm[CDA_VALID_STD], tl)
    out_a[:] = out
    return True


@kernel
def put(out, i, value, std, ok, t_updated):
    """Estimate ``i`` (value, std, valid, t_updated) into the flat ``out``, sealed."""
    out[4 * i], out[4 * i + 1] = value, std
    out[4 * i + 2] = 1.0 if sealed(value, std, ok) else 0.0
    out[4 * i + 3] = t_updated


BLOCK_N = BLOCK + B_N      # sf index of the block's sample count
