"""The brake-torque estimator's whole tick as one kernel: :func:`step` over plain arrays.

The method is :mod:`canest.estimators.brake_torque`'s (its docstring has eq. 3.26–3.31, the
gains' prior and the consider parameters); this is its arithmetic: the pressures, the sample
``y = Σ_i (T_EM,i − I_w ω̇_i)/R − m (a_m − b) − f_r m g − ½ ρ C_dA v_x²`` (eq. 3.26) against
``h = Aᵀ p / R`` (eq. 3.27–3.28) with the consider parameters' regressor ``φ = ∂y/∂κ``, the
gate, the block average, the RLS update (:mod:`.rls`), the prior following the learnt level,
and the outputs: the gains ``A θ`` with their stds and the torques ``G_i p_i`` (eq. 3.30–3.31).
Its arrays:

- ``prm`` (float64, :data:`N_PRM`): the options and vehicle constants it uses (:func:`params`);
- ``sf`` (float64, :data:`N_SF`): the time of the last update, the highest level so far, the
  block average's scalars (:mod:`.arrays`);
- the RLS filter's arrays (:mod:`.rls`); ``A`` (4×n, ``G = A θ``), ``Q`` (4×4, the prior
  covariance of what the model does not learn), ``g0`` (the prior gains), ``P0`` (the prior
  covariance of θ); ``kappa`` (6, the consider parameters' stds, the upstream ones as last
  seen);
- ``blk`` the block's samples, ``smp`` and ``mean`` (1 + n + 6 each: ``y``, ``h``, ``φ``),
  ``keys`` (2 × (n + n² + 6n + 7): what the gains are of, now and when last computed),
  ``press`` (4, the tick's pressures);
- the tick's inputs ``vals`` and ``valid`` over :data:`ROLES`, ``up`` (3 per name of
  :data:`UPSTREAM`);
- ``out`` (8 × 4, flat): value, std, valid, t_updated of :data:`OUTPUTS`.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .arrays import B_N, block_add, get, motor_torque, same_bits, scalars, up_there, up_valid
from .fp import sq
from .inertial import pitch_corrected, put
from .jit import kernel
from .rls import BOUND_L, BOUND_LI, HAS_BOUND, bounded, scale_bound, update

WHEELS = ("fl", "fr", "rl", "rr")
ROLES = ("accel_x",) + tuple(f"brake_pressure_{w}" for w in WHEELS) + (
    "brake_pressure", "em_torque_front", "em_torque_rear", "steering_wheel_angle", "abs_active",
    "esc_active") + tuple(f"wheel_speed_{w}" for w in WHEELS) + ("ice_torque",)
(IN_AX, IN_BPW, _, _, _, IN_BP, IN_EMF, IN_EMR, IN_STEER, IN_ABS, IN_ESC, IN_WS, _, _, _,
 IN_ICE, N_IN) = range(17)

UPSTREAM = ("vx_mps", "accel_x_plausible") + tuple(f"slip_{w}" for w in WHEELS) + tuple(
    f"wheel_accel_{w}_radps2" for w in WHEELS) + (
    "mass_kg", "rolling_resistance_coeff", "drag_area_m2", "accel_offset_x_mps2",
    "pitch_gradient_rad_per_g")
(UP_VX, UP_PLAUSIBLE, UP_SLIP, _, _, _, UP_WDOT, _, _, _, UP_MASS, UP_FR, UP_CDA, UP_OFFSET,
 UP_PITCH, N_UP) = range(16)

OUTPUTS = tuple(f"brake_gain_{w}" for w in WHEELS) + tuple(f"brake_torque_{w}_nm" for w in WHEELS)
N_KAPPA = 6       # the consider parameters (canest.estimators.brake_torque._CONSIDER)

OPTION_KEYS = ("p_min_pa", "v_min_mps", "max_steer_rad", "max_lock_slip", "rho_air",
               "valid_rel_std", "gain_rel_std_floor", "stopped_wheel_radps", "block_s")
(P_MIN, V_MIN, MAX_STEER, MAX_LOCK_SLIP, RHO_AIR, VALID_REL_STD, GAIN_REL_STD_FLOOR,
 STOPPED_WHEEL, BLOCK_S, VEH_M, VEH_G, VEH_R, VEH_I_F, VEH_I_R, VEH_I_W, VEH_I_S, VEH_A_F,
 N_PRM) = range(18)
MIN_SAMPLES = 2

T_LEARNED, K_MAX, BLOCK = range(3)
N_SF = BLOCK + 4
BLOCK_N = BLOCK + B_N

_NAN = math.nan
_isfinite = math.isfinite


def params(opt: Mapping[str, Any], vc: Any) -> np.ndarray:
    """``prm`` from the options dict and the vehicle constants."""
    return np.array([float(opt[k]) for k in OPTION_KEYS]
                    + [vc.m, vc.g, vc.R, vc.i_f, vc.i_r, vc.I_w, vc.i_s, vc.A_f])


def new_state() -> np.ndarray:
    """A fresh estimator's ``sf``: never learnt, the level at the prior's."""
    sf = np.full(N_SF, _NAN)
    sf[K_MAX] = 1.0
    return sf


def n_key(n: int) -> int:
    return n + n * n + N_KAPPA * n + N_KAPPA + 1


@kernel
def step(t, theta, P, S, rf, rp, p_max, bound, sf_a, prm_a, vals_a, valid_a, up_a, A, Q, g0,
         P0, kappa, blk, smp_a, mean, keys, press_a, out_a):
    """One tick: the pressures, the sample of eq. 3.26–3.28 if the gate passes, the block, the
    RLS update when a block completes (and the prior following the level); the gains into
    ``out`` when what they are of changed (returns whether they did), the torques always."""
    sf, prm, smp, press = scalars(sf_a), scalars(prm_a), scalars(smp_a), scalars(press_a)
    vals, valid, up = scalars(vals_a), scalars(valid_a), scalars(up_a)
    pressures(vals, valid, press)
    has = sample(prm, vals, valid, up, A, kappa, press, smp)
    n = theta.shape[0]
    if block_add(t, sf, BLOCK, blk, smp, has, prm[BLOCK_S], MIN_SAMPLES, mean):
        if update(theta, P, S, rf, rp, p_max, bound, mean[1:1 + n].copy(), mean[0], _NAN,
                  False, mean[1 + n:].copy(), True):
            sf[T_LEARNED] = t
            follow_level(theta, P, rp, bound, sf, A, g0, P0)
    sf_a[:] = sf
    out = scalars(out_a)
    changed = gains(theta, P, S, kappa, sf, prm, A, Q, g0, keys, out)
    torques(t, prm, vals, valid, press, out)
    out_a[:] = out
    return changed


@kernel
def step_block(k, ts, theta, P, S, rf, rp, p_max, bound, sf, prm, vals, valid, up, A, Q, g0,
               P0, kappa, blk, smp, mean, keys, press, out, outs, pub):
    """:func:`step` for the ticks ``k`` … of ``ts`` (row ``k`` of ``vals``, ``valid``, ``up``),
    ``out`` into ``outs[k]``: the torques always, the gains once they were ever computed
    (``pub[0]``, set here). Stops where ``blk`` has no row free (the caller grows it); returns
    the tick it stopped at."""
    n = ts.shape[0]
    while k < n:
        if sf[BLOCK_N] >= blk.shape[0]:
            return k
        if step(ts[k], theta, P, S, rf, rp, p_max, bound, sf, prm, vals[k], valid[k], up[k], A,
                Q, g0, P0, kappa, blk, smp, mean, keys, press, out):
            pub[0] = 1.0
        if pub[0] != 0.0:
            outs[k, :] = out
        else:
            outs[k, 16:] = out[16:]
        k += 1
    return k


@kernel
def pressures(vals, valid, press):
    """Each wheel's brake pressure (the common one where a wheel has none), ≥ 0; NaN where
    not valid."""
    common = get(vals, valid, IN_BP, _NAN)
    for i in range(4):
        r = IN_BPW + i
        p = get(vals, valid, r, _NAN) if valid[r] != -1 else common
        press[i] = (p if p > 0.0 else 0.0) if _isfinite(p) else _NAN


@kernel
def pressed(press, p_min):
    """Every pressure valid and their sum at least ``p_min`` (braking)."""
    psum = 0.0
    for i in range(4):
        if not _isfinite(press[i]):
            return False
        psum += press[i]
    return psum >= p_min


@kernel
def braking(vals, valid, press_a, p_min):
    """Whether this tick's pressures pass the gate's first check (:func:`pressed`): only then
    does :func:`step` read the upstream estimates."""
    press = scalars(press_a)
    pressures(vals, valid, press)
    return pressed(press, p_min)


@kernel
def upstream_value(up, i, default, default_std):
    """(value, std, from upstream) of upstream estimate ``i``, the defaults where it is not
    valid: :func:`canest.estimators._common.upstream_value`."""
    v, s = up[3 * i], up[3 * i + 1]
    if up_valid(up, i) and _isfinite(v):
        return v, (s if _isfinite(s) else default_std), True
    return default, default_std, False


@kernel
def gate(prm, vals, valid, up, press):
    """Braking (pressure above ``p_min``), above ``v_min``, straight ahead, no ABS/ESC, a
    plausible a_x, no locked wheel."""
    if not pressed(press, prm[P_MIN]):
        return False
    if not up_valid(up, UP_VX) or up[3 * UP_VX] < prm[V_MIN]:
        return False
    if get(vals, valid, IN_ABS, 0.0) > 0.5 or get(vals, valid, IN_ESC, 0.0) > 0.5:
        return False
    if up_there(up, UP_PLAUSIBLE) and (not up_valid(up, UP_PLAUSIBLE)
                                       or up[3 * UP_PLAUSIBLE] < 0.5):
        return False
    if abs(get(vals, valid, IN_STEER, 0.0) / prm[VEH_I_S]) > prm[MAX_STEER]:
        return False
    for i in range(UP_SLIP, UP_SLIP + 4):
        if not up_valid(up, i) or up[3 * i] < -prm[MAX_LOCK_SLIP]:
            return False
    return True


@kernel
def sample(prm, vals, valid, up, A, kappa, press, smp):
    """The sample of eq. 3.26 into ``smp`` (``y``, ``h = Aᵀ p / R``, ``φ``) and the upstream
    consider parameters' stds into ``kappa``; whether the gate passes."""
    if not gate(prm, vals, valid, up, press):
        return False
    a_m = get(vals, valid, IN_AX, _NAN)
    tf = motor_torque(vals, valid, IN_EMF, IN_EMF, IN_EMR, IN_ICE)
    tr = motor_torque(vals, valid, IN_EMR, IN_EMF, IN_EMR, IN_ICE)
    if not (_isfinite(a_m) and _isfinite(tf) and _isfinite(tr)):
        return False
    for i in range(UP_WDOT, UP_WDOT + 4):
        if not up_valid(up, i):
            return False
    vm, g, R = prm[VEH_M], prm[VEH_G], prm[VEH_R]
    m, sm, _ = upstream_value(up, UP_MASS, vm, 0.1 * vm)
    fr, sfr, fr_learnt = upstream_value(up, UP_FR, 0.012, 0.005)
    cda, scda, _ = upstream_value(up, UP_CDA, 0.3 * prm[VEH_A_F], 0.2)
    b, sb, _ = upstream_value(up, UP_OFFSET, 0.0, 0.3)
    if fr_learnt:
        # the inertial estimator's f_r is θ₂/m + b/g: its std holds the offset's, which
        # cancels in y (m b − f_r m g = −θ₂ g); the rest is the fit's own
        sfr, sb = math.sqrt(max(sfr * sfr - sq(sb / g), 0.0)), 0.0
    v = up[3 * UP_VX]
    wsum = 0.0
    for i in range(UP_WDOT, UP_WDOT + 4):
        wsum += up[3 * i]
    a_c = pitch_corrected(a_m, up, UP_PITCH, wsum, R)
    f_f, f_r = tf * prm[VEH_I_F] / R, tr * prm[VEH_I_R] / R
    drag = 0.5 * prm[RHO_AIR] * v * v
    y = f_f + f_r - prm[VEH_I_W] * wsum / R - m * (a_c - b) - fr * m * g - cda * drag
    kappa[2], kappa[3], kappa[4], kappa[5] = sm, sb, sfr, scda
    n = A.shape[1]
    p = np.empty(4)
    for i in range(4):
        p[i] = press[i]
    h = at_times(A, p / R)
    smp[0] = y
    for j in range(n):
        smp[1 + j] = h[j]
    # ∂y/∂κ of each consider parameter, block-averaged with h
    smp[1 + n], smp[2 + n], smp[3 + n] = f_f, f_r, -(a_c - b)
    smp[4 + n], smp[5 + n], smp[6 + n] = m, -m * g, -drag
    return True


@kernel
def at_times(A, x):
    """``Aᵀ x`` as numpy computes it (for one column a dot product, else BLAS's gemv)."""
    if A.shape[1] == 1:
        out = np.empty(1)
        out[0] = np.dot(np.ascontiguousarray(A[:, 0]), x)
        return out
    return A.T @ x


@kernel
def level(A, theta, g0):
    """The learnt level of the gains relative to the prior's, within [0.25, 4] (the mean of
    ``G_i / G_i0``, numpy's sum of four)."""
    r = A @ theta / g0
    k = (((0.0 + r[0]) + r[1]) + r[2]) + r[3]
    k = k / 4
    k = k if k > 0.25 else 0.25
    return k if k < 4.0 else 4.0


@kernel
def follow_level(theta, P, rp, bound, sf, A, g0, P0):
    """Scale the prior with the learnt level ``k``: the bound becomes ``k² P0``, and when ``k``
    rises above the highest level so far ``P`` gets the prior's share of the rise,
    ``(k² − k_max²) P0``."""
    k = level(A, theta, g0)
    scale_bound(bound, rp[HAS_BOUND] != 0.0, k)
    if k > sf[K_MAX]:
        P[:] = P + (k * k - sq(sf[K_MAX])) * P0
        sf[K_MAX] = k
        P[:] = bounded(P, bound[BOUND_L], bound[BOUND_LI])


def _quad_diag_numpy(A, P):
    return np.einsum("ij,jk,ik->i", A, P, A)


# as Python, numpy's einsum itself (the same bits, tests/test_kernels_rls.py)
@kernel(python=_quad_diag_numpy)
def quad_diag(A, P):
    """``diag(A P Aᵀ)`` as ``numpy.einsum("ij,jk,ik->i", A, P, A)`` sums it."""
    out = np.empty(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            for k in range(A.shape[1]):
                acc += A[i, j] * P[j, k] * A[i, k]
        out[i] = acc
    return out


@kernel
def gains(theta, P, S, kappa, sf, prm, A, Q, g0, keys, out):
    """The four gains and their stds (``A θ``, ``sqrt(diag(A (P + S Σ_κ Sᵀ) Aᵀ + k² Q))`` with
    the floor) into ``out``, if what they are of (θ, P, S, κ's stds, t_learned: ``keys[0]``)
    is not what they were last computed of (``keys[1]``)."""
    n = theta.shape[0]
    key = keys[0]
    key[0:n] = theta
    key[n:n + n * n] = P.ravel()
    key[n + n * n:n + n * n + N_KAPPA * n] = S.ravel()
    key[n + n * n + N_KAPPA * n:n + n * n + N_KAPPA * n + N_KAPPA] = kappa
    key[-1] = sf[T_LEARNED]
    if same_bits(key, keys[1]):
        return False
    keys[1] = key
    th = A @ theta
    Ss = S * kappa
    var = quad_diag(A, P + Ss @ Ss.T) + sq(level(A, theta, g0)) * np.diag(Q)
    sd = np.hypot(np.sqrt(np.maximum(var, 0.0)), prm[GAIN_REL_STD_FLOOR] * th)
    tl, lim = sf[T_LEARNED], prm[VALID_REL_STD]
    for i in range(4):
        put(out, i, th[i], sd[i], 0.0 < th[i] and sd[i] < lim * th[i], tl)
    return True


P_SMALL_PA = 0.1e5     # below this pressure the brake's torque is G p ± G P/2


@kernel
def torques(t, prm, vals, valid, press, out):
    """Each wheel's ``G_i p_i``: valid while its gain is and the wheel turns (a held wheel's
    brake transmits less). Below :data:`P_SMALL_PA` (a pedal at rest, or pads just touching)
    valid whatever the gain's state, with the std of a pressure known to within ± that: the
    sensor's zero does not say whether the pads carry none of it."""
    for i in range(4):
        p = press[i]
        j = 4 + i
        if _isfinite(p) and p < P_SMALL_PA:
            G = out[4 * i]
            put(out, j, G * max(p, 0.0), 0.5 * G * P_SMALL_PA, True, t)
        else:
            w = get(vals, valid, IN_WS + i, _NAN)
            held = _isfinite(w) and abs(w) < prm[STOPPED_WHEEL]
            g_ok = out[4 * i + 2] == 1.0
            put(out, j, out[4 * i] * p, out[4 * i + 1] * p, _isfinite(p) and g_ok and not held,
                t)
