"""The tyre-force kernel's arrays: what each index of its parameters, state, inputs and outputs is.

:mod:`.tyre_forces`' ``step`` takes plain arrays (compiled: float64 numpy arrays; as Python:
lists of Python floats, whose element access is ~5× cheaper than numpy's scalars); this module
names their entries (module constants, which numba compiles as constants) and builds them:

- ``prm``: the ``[estimators.tyre_forces]`` options, one entry per option key, then the vehicle
  constants; :func:`params` builds it once from the options dict.
- ``st``: the state, the yaw rate's low-passed derivative ``(y, t, value)`` (``y`` NaN: none)
  and each wheel's held F_x rate (:func:`.tyre_forces.held_rate`).
- ``inp``: the tick's inputs. First, for each of :data:`UPSTREAM` (the estimates of the
  estimators before it), its value, std and validity code at ``3 j``, ``3 j + 1``, ``3 j + 2``
  (code 1 or True valid, 0 or False not valid, -1 not published at all; value and std NaN where
  ``None``); then
  the tick's roles (:data:`IN_ACCEL_X` ...: ``TickInputs.get``, NaN where invalid or stale; the
  brake pressures with 0 for that; the torque roles' "mapped at all" as 1/0).
- ``out``: value, std, valid (1/0) of each of :data:`OUTPUTS`, flat (estimate ``k`` at
  ``3 k``, ``3 k + 1``, ``3 k + 2``).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

WHEELS = ("fl", "fr", "rl", "rr")

# ---- prm: the options, in the order of TyreForceEstimator's DEFAULTS, then the vehicle ------
OPTION_KEYS = ("roll_stiffness_front_share", "torque_scale_std", "wheel_accel_std_radps2",
               "accel_y_std_mps2", "yaw_accel_std_radps2", "fz_model_rel_std",
               "max_fx_per_static_load", "fx_timing_std_s", "fx_rate_hold_s")
(ROLL_STIFFNESS_FRONT_SHARE, TORQUE_SCALE_STD, WHEEL_ACCEL_STD_RADPS2, ACCEL_Y_STD_MPS2,
 YAW_ACCEL_STD_RADPS2, FZ_MODEL_REL_STD, MAX_FX_PER_STATIC_LOAD, FX_TIMING_STD_S, FX_RATE_HOLD_S,
 # the vehicle: wheelbase, CoG height, track, wheel radius, g, the nominal m, l_f, I_z, the gear
 # ratios front and rear, the steering ratio, the wheel's inertia
 VEH_L, VEH_H, VEH_S, VEH_R, VEH_G, VEH_M, VEH_L_F, VEH_I_Z, VEH_I_F, VEH_I_R, VEH_I_S,
 VEH_I_W, N_PRM) = range(22)

# ---- st: the state --------------------------------------------------------------------------
YAW_DERIV = 0       # 3 entries: the yaw rate's low-passed derivative (y, t, value)
FX_RATE = 3         # 4 × 3: each wheel's F_x rate, (F_x, t, the held |Ḟ_x|) of wheel i at 3 + 3 i
N_ST = 15

# ---- inp: the upstream estimates (value, std, code each), then the tick's roles ------------
UPSTREAM = (("mass_kg", "cog_to_front_axle_m", "yaw_inertia_kgm2", "accel_offset_x_mps2",
             "accel_x_plausible", "pitch_gradient_rad_per_g", "roll_gradient_rad_per_g")
            + tuple(f"wheel_accel_{w}_radps2" for w in WHEELS)
            + tuple(f"brake_torque_{w}_nm" for w in WHEELS) + ("cog_lateral_m",))
(U_MASS, U_LF, U_IZ, U_OFFSET, U_PLAUSIBLE, U_PITCH, U_ROLL) = range(0, 21, 3)
U_WHEEL_ACCEL = 21          # 4 × 3: ω̇ of each wheel
U_BRAKE_TORQUE = 33         # 4 × 3: the friction brake's torque of each wheel
U_YCG = 45                  # the lateral CoG
STD, CODE = 1, 2            # offsets of an upstream estimate's std and code from its value
(IN_ACCEL_X, IN_ACCEL_Y, IN_YAW_RATE, IN_STEERING_WHEEL_ANGLE, IN_EM_TORQUE_FRONT,
 IN_EM_TORQUE_REAR, IN_HAS_EM_FRONT, IN_HAS_EM_REAR, IN_HAS_ICE) = range(48, 57)
IN_BRAKE_PRESSURE = 57      # 4: each wheel's brake pressure (0 where invalid)
N_IN = 61
ROLES = ("accel_x", "accel_y", "yaw_rate", "steering_wheel_angle", "em_torque_front",
         "em_torque_rear")
PRESSURE_ROLES = tuple(f"brake_pressure_{w}" for w in WHEELS)

# ---- out: the estimates, in the order the estimator publishes them --------------------------
OUTPUTS = (tuple(f"fz_{w}_n" for w in WHEELS) + tuple(f"fx_{w}_n" for w in WHEELS)
           + ("fy_front_n", "fy_rear_n") + tuple(f"fy_{w}_n" for w in WHEELS)
           + ("yaw_accel_radps2",))
(OUT_FZ, _, _, _, OUT_FX, _, _, _, OUT_FY_FRONT, OUT_FY_REAR, OUT_FY, _, _, _, OUT_YAW_ACCEL,
 N_OUT) = range(16)


def params(opt: Mapping[str, Any], vc: Any) -> np.ndarray:
    """``prm`` from the options dict and the :class:`~canest.estimators._common.VehicleConstants`."""
    prm = np.empty(N_PRM)
    prm[:VEH_L] = [float(opt[k]) for k in OPTION_KEYS]
    prm[VEH_L:] = (vc.L, vc.h, vc.S, vc.R, vc.g, vc.m, vc.l_f, vc.I_z, vc.i_f, vc.i_r, vc.i_s,
                   vc.I_w)
    return prm


def new_state() -> np.ndarray:
    """A fresh estimator's ``st``: no yaw rate seen."""
    return np.full(N_ST, math.nan)
