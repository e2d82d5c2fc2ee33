"""The planar inertia estimator's whole tick as one kernel: :func:`step` over plain arrays.

The method is :class:`canest.estimators.seatbelt.PlanarInertiaEstimator`'s (its module docstring
has eq. 3.23–3.25 of Paper B); this is its arithmetic: the sample of eq. 3.25,
``y = L F_yr``, ``h = [m a_y, −ψ̈]`` with ``F_yf`` from the longitudinal balance (eq. 3.23) and
``F_yr`` from the lateral one (eq. 3.24), its gate, the block average (:mod:`.arrays`), the RLS
update (:mod:`.rls`) and the outputs ``(l_f, I_z)`` with the model's own error in their stds and
the agreement with the seatbelt method. Runs as Python or compiled (:mod:`.jit`), the same bits
both ways: ``math.hypot`` is :mod:`.fp`'s. Its arrays:

- ``prm`` (float64, :data:`N_PRM`): the options and vehicle constants it uses (:func:`params`);
- ``sf`` (float64, :data:`N_SF`): the time of the last RLS update (NaN: never), then the block
  average's scalars (:mod:`.arrays`);
- the RLS filter's arrays (:mod:`.rls`), ``blk`` the block's samples, ``smp`` and ``mean``
  (1 + 2 each: ``y``, ``h``), ``keys`` (2 × :data:`N_KEY`: what the outputs are of, now and
  when last computed);
- the tick's inputs ``vals`` and ``valid`` over :data:`ROLES`, and ``up`` (3 per name of
  :data:`UPSTREAM`, :func:`~.arrays.fill_upstream`);
- ``out`` (2 × 4, flat): value, std, valid, t_updated of :data:`OUTPUTS`.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .arrays import B_N, block_add, get, same_bits, scalars, up_there, up_valid
from .fp import hypot
from .inertial import put
from .jit import kernel
from .rls import N_UPDATES, update

WHEELS = ("fl", "fr", "rl", "rr")
ROLES = ("accel_x", "accel_y", "steering_wheel_angle")
IN_AX, IN_AY, IN_STEER = range(3)

UPSTREAM = ("roll_gradient_rad_per_g", "vx_mps", "yaw_accel_radps2", "accel_x_plausible") + tuple(
    f"fx_{w}_n" for w in WHEELS) + ("mass_kg", "drag_area_m2", "rolling_resistance_coeff",
                                    "accel_offset_x_mps2", "cog_to_front_axle_m",
                                    "yaw_inertia_kgm2")
(UP_ROLL, UP_VX, UP_YAW_ACCEL, UP_PLAUSIBLE, UP_FX, _, _, _, UP_MASS, UP_CDA, UP_FR, UP_OFFSET,
 UP_LF, UP_IZ, N_UP) = range(15)

OUTPUTS = ("cog_to_front_axle_m_planar", "yaw_inertia_kgm2_planar")

OPTION_KEYS = ("min_steer_rad", "min_ay_mps2", "v_min_mps", "block_s", "rho_air", "fx_rel_std",
               "accel_x_std_mps2", "max_fy_error_share", "consistency_sigma", "fy_model_rel_std")
(MIN_STEER, MIN_AY, V_MIN, BLOCK_S, RHO_AIR, FX_REL_STD, ACCEL_X_STD, MAX_FY_ERROR_SHARE,
 CONSISTENCY_SIGMA, FY_MODEL_REL_STD, VEH_I_S, VEH_M, VEH_A_F, VEH_G, VEH_L, N_PRM) = range(16)
MIN_SAMPLES = 3

T_LEARNED, BLOCK = 0, 1
N_SF = BLOCK + 3
BLOCK_N = BLOCK + B_N           # sf index of the block's sample count
N_KEY = 10                      # θ, P, the updates, t_learned, the two agreements

_NAN = math.nan
_isfinite = math.isfinite


def params(opt: Mapping[str, Any], vc: Any) -> np.ndarray:
    """``prm`` from the options dict and the vehicle constants."""
    return np.array([float(opt[k]) for k in OPTION_KEYS] + [vc.i_s, vc.m, vc.A_f, vc.g, vc.L])


def new_state() -> np.ndarray:
    """A fresh estimator's ``sf``: never updated, no block begun."""
    return np.full(N_SF, _NAN)


@kernel
def step(t, theta, P, S, rf, rp, p_max, bound, sf_a, prm_a, vals_a, valid_a, up_a, blk, smp_a,
         mean, keys, out_a):
    """One tick: the sample of eq. 3.25 if the gate passes, the block, the RLS update when a
    block completes; the outputs into ``out`` when what they are of changed (returns whether
    they did)."""
    sf, prm, smp = scalars(sf_a), scalars(prm_a), scalars(smp_a)
    vals, valid, up = scalars(vals_a), scalars(valid_a), scalars(up_a)
    has = sample(prm, vals, valid, up, smp)
    if block_add(t, sf, BLOCK, blk, smp, has, prm[BLOCK_S], MIN_SAMPLES, mean):
        if update(theta, P, S, rf, rp, p_max, bound, mean[1:].copy(), mean[0], _NAN, False,
                  mean[:0], False):
            sf[T_LEARNED] = t
    sf_a[:] = sf
    return outputs(theta, P, rf, sf, prm, up, keys, out_a)


@kernel
def step_block(k, ts, theta, P, S, rf, rp, p_max, bound, sf, prm, vals, valid, up, blk, smp,
               mean, keys, out, outs):
    """:func:`step` for the ticks ``k`` … of ``ts`` (row ``k`` of ``vals``, ``valid``, ``up``),
    ``out`` into ``outs[k]``. Stops where ``blk`` has no row free (the caller grows it);
    returns the tick it stopped at."""
    n = ts.shape[0]
    while k < n:
        if sf[BLOCK_N] >= blk.shape[0]:
            return k
        step(ts[k], theta, P, S, rf, rp, p_max, bound, sf, prm, vals[k], valid[k], up[k], blk,
             smp, mean, keys, out)
        outs[k, :] = out
        k += 1
    return k


@kernel
def roll_corrected(a_m, up):
    """The lateral acceleration ``a_m / (1 + K)``, ``K`` the roll gradient upstream
    (:func:`canest.estimators._common.roll_corrected_accel`)."""
    K = up[3 * UP_ROLL]
    if not up_valid(up, UP_ROLL) or not _isfinite(K) or not _isfinite(a_m):
        return a_m
    return a_m / (1.0 + K)


@kernel
def value_or(up, i, default):
    """Upstream estimate ``i``'s value where it is valid, else ``default``
    (:func:`canest.estimators._common.upstream_value`)."""
    v = up[3 * i]
    return v if up_valid(up, i) and _isfinite(v) else default


@kernel
def sample(prm, vals, valid, up, smp):
    """The regressor of eq. 3.25 into ``smp`` (``y = L F_yr``, ``h = [m a_y, −ψ̈]``); whether
    the sample passes the gate: steering and lateral acceleration large enough, the speed, the
    yaw acceleration and every wheel's F_x valid, an accelerometer that follows the wheels, and
    an F_yf whose error (the F_x sum's and the accelerometer offset's, grown by 1/sin δ) is a
    small share of F_y."""
    delta = get(vals, valid, IN_STEER, _NAN) / prm[VEH_I_S]
    a_x = get(vals, valid, IN_AX, _NAN)
    a_y = roll_corrected(get(vals, valid, IN_AY, _NAN), up)
    if not (_isfinite(delta) and _isfinite(a_x) and _isfinite(a_y)) \
            or not up_valid(up, UP_VX) or not up_valid(up, UP_YAW_ACCEL):
        return False
    v = up[3 * UP_VX]
    if abs(delta) < prm[MIN_STEER] or abs(a_y) < prm[MIN_AY] or v < prm[V_MIN]:
        return False
    if up_there(up, UP_PLAUSIBLE) and (not up_valid(up, UP_PLAUSIBLE)
                                       or up[3 * UP_PLAUSIBLE] < 0.5):
        return False
    for i in range(UP_FX, UP_FX + 4):
        if not up_valid(up, i):
            return False
    m = value_or(up, UP_MASS, prm[VEH_M])
    cda = value_or(up, UP_CDA, 0.3 * prm[VEH_A_F])
    fr = value_or(up, UP_FR, 0.012)
    b, sb = 0.0, 0.1
    if up_valid(up, UP_OFFSET) and _isfinite(up[3 * UP_OFFSET + 1]):
        b, sb = up[3 * UP_OFFSET], up[3 * UP_OFFSET + 1]
    Fxf = up[3 * UP_FX] + up[3 * (UP_FX + 1)]
    Fxr = up[3 * (UP_FX + 2)] + up[3 * (UP_FX + 3)]
    s_fx = prm[FX_REL_STD] * (abs(Fxf) + abs(Fxr)) + m * hypot(sb, prm[ACCEL_X_STD])
    if s_fx / abs(math.sin(delta)) > prm[MAX_FY_ERROR_SHARE] * m * abs(a_y):
        return False
    # F_x are slip forces: the rolling resistance f_r m g is a separate force on the body
    Fyf = (Fxf * math.cos(delta) + Fxr - fr * m * prm[VEH_G] - 0.5 * prm[RHO_AIR] * cda * v * v
           - m * (a_x - b)) / math.sin(delta)
    Fyr = m * a_y - Fyf * math.cos(delta) - Fxf * math.sin(delta)
    smp[0], smp[1], smp[2] = prm[VEH_L] * Fyr, m * a_y, -up[3 * UP_YAW_ACCEL]
    return True


@kernel
def agrees(up, i, value, std, sigma):
    """The planar value is within ``sigma`` σ of the seatbelt method's (upstream estimate
    ``i``); true where there is no valid seatbelt estimate to compare with."""
    ov, os_ = up[3 * i], up[3 * i + 1]
    if not up_valid(up, i) or not (_isfinite(ov) and _isfinite(os_) and _isfinite(value)
                                   and _isfinite(std)):
        return True
    return abs(value - ov) <= sigma * hypot(std, os_)


@kernel
def outputs(theta, P, rf, sf, prm, up, keys, out_a):
    """The estimates into ``out``, if what they are of (θ, P, the updates, t_learned, the
    agreements with the seatbelt method: ``keys[0]``) is not what they were last computed of
    (``keys[1]``). The stds are never below ``fy_model_rel_std`` of the value: eq. 3.25 at
    steady state is ``l_f = L F_yr / (m a_y)``, so a relative error of the model's F_yr is
    l_f's, the same in every sample."""
    lf, Iz = theta[0], theta[1]
    p0, p1 = P[0, 0], P[1, 1]
    eps = prm[FY_MODEL_REL_STD]
    # the RLS std: sqrt of P's diagonal, negative entries as 0 (NaN kept)
    slf = hypot(math.sqrt(p0 if p0 >= 0.0 or p0 != p0 else 0.0), eps * lf)
    sIz = hypot(math.sqrt(p1 if p1 >= 0.0 or p1 != p1 else 0.0), eps * Iz)
    agree_lf = agrees(up, UP_LF, lf, slf, prm[CONSISTENCY_SIGMA])
    agree_iz = agrees(up, UP_IZ, Iz, sIz, prm[CONSISTENCY_SIGMA])
    n_up, tl = rf[N_UPDATES], sf[T_LEARNED]
    key = keys[0]
    key[0:2] = theta
    key[2:6] = P.ravel()
    key[6], key[7] = n_up, tl
    key[8], key[9] = 1.0 if agree_lf else 0.0, 1.0 if agree_iz else 0.0
    if same_bits(key, keys[1]):
        return False
    keys[1] = key
    out = scalars(out_a)
    L = prm[VEH_L]
    put(out, 0, lf, slf, n_up > 20 and 0 < lf < L and slf < 0.1 * L and agree_lf, tl)
    put(out, 1, Iz, sIz, n_up > 20 and Iz > 0 and sIz < 0.3 * abs(Iz) and agree_iz, tl)
    out_a[:] = out
    return True
