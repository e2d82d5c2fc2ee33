"""Tyre forces: longitudinal F_x per wheel, vertical F_z per wheel, lateral F_y per axle and wheel.

Albinsson (2015) sec. 3.4 and Paper A.

Longitudinal, per wheel i, from its rotational dynamics with the known motor torque (Paper A;
the wheel terms of eq. 3.26/3.32, and eq. 3.30–3.31 for the friction brake)::

    F_x,i = (T_EM,i - T_B,i - I_w ω̇_i) / R                     (N)

``T_EM,i = T_EM,axle · gear ratio / 2`` (an open differential splits the axle torque equally),
``T_B,i = G_i p_i`` from :mod:`canest.estimators.brake_torque`, ``ω̇_i`` from
:mod:`canest.estimators.velocity`. ``F_x`` is the tyre's slip force (what the brush model of
eq. 3.36 relates to the slip ratio); eq. 3.30–3.31 also subtract the rolling resistance,
``F_x,3.30 = F_x - f_r F_z`` (``f_r`` from :mod:`canest.estimators.inertial`), and then
``Σ (F_x - f_r F_z) = m a_x + ½ ρ C_dA v²`` (eq. 3.23 for small δ). An ``|F_x|`` beyond
``max_fx_per_static_load`` times the wheel's static load is no tyre force (an implausible torque
input) and is published invalid. Its std adds to the torque scale's, the brake torque's and
ω̇'s the inputs' timing: the torques are samples up to a CAN period old and ω̇ a low-passed
derivative, so while the force changes at ``Ḟ_x`` the estimate trails it by about
``Ḟ_x · fx_timing_std_s`` (``|Ḟ_x|`` of the estimate, held over ``fx_rate_hold_s``).

A wheel that stands still under brake pressure is held by static friction in the brake: ``G p``
is then the most the brake could hold, not what it transmits, and
:mod:`canest.estimators.brake_torque` publishes its torque invalid, so F_x is invalid too. At a
standstill the force balance gives only the sum, ``Σ F_x,i = m (a_x,meas − b)`` (no drag, no
acceleration: gravity along a grade); how the held wheels share it, and what internal forces they
keep from the stop (one axle pulling against the other), is statically indeterminate. A stopped
wheel without pressure keeps the wheel equation (``F_x = T_EM,i / R``).

Vertical, quasi-static load transfer with the measured specific forces (the accelerometer includes
the grade and bank, Paper A)::

    F_z,f = (m g l_r - m a_x h) / L,   F_z,r = (m g l_f + m a_x h) / L
    F_z,fl/fr = F_z,f / 2 ∓ χ_f m (a_y h - g y) / S
    F_z,rl/rr = F_z,r / 2 ∓ (1 - χ_f) m (a_y h - g y) / S

with the front roll-stiffness share ``χ_f`` (default: the static front load share) and the
lateral CoG ``y`` (left positive, :mod:`canest.estimators.seatbelt`: a driver alone loads the left
wheels; 0 ± 3 cm without that estimate), a static roll moment shared like the transfer. Their std
propagates σ_m (``F_z,i σ_m / m`` at the static load) and σ_lf, which moves load between the axles
(``∂F_z,i/∂l_f = ∓ m g / 2L``: a boot load the seatbelt estimate cannot place is the rear wheels'
uncertainty) and σ_y, plus the quasi-static model's own error (``fz_model_rel_std`` of the
transfer).

Lateral, per axle from the single-track equations (eq. 3.2–3.3; the thesis's eq. 3.19–3.20 are
their steady-state form)::

    F_yf = ((m a_y l_r + I_z ψ̈) / L - F_x,f sin δ) / cos δ
    F_yr = (m a_y l_f - I_z ψ̈) / L

and to the wheels in proportion to their vertical loads (sec. 3.4.1) — the approach the thesis
evaluates and finds weak (a load-sensitive cornering stiffness or toe breaks the proportionality);
the per-wheel values are published for comparison, not as trusted estimates, and their std
carries the split's error: the true share lies between the load's and an equal split, half
their difference its std.

``m``, ``l_f``, ``I_z`` come from upstream estimates when valid (inertial, seatbelt), else the
config's nominal values with a wide std — Paper A's point: the inertial parameters dominate the
axle-force error (eq. 3.21–3.22). All outputs in N.

The whole tick is one kernel, :func:`canest.kernels.tyre_forces.step`, over plain arrays (the
options and vehicle constants, the yaw rate's derivative as state, the tick's inputs and the
upstream estimates; named in :mod:`canest.kernels.tyre_forces_layout`), run as Python or compiled
(``CANEST_JIT``). This module is the estimator around it: the inputs into the kernel's arrays, its
outputs into estimates.
"""
from __future__ import annotations

import math
import struct
from typing import Any, Mapping

import numpy as np

from ..kernels import tyre_forces as kernel
from ..kernels import tyre_forces_layout as L
from .base import Estimate, Estimator, TickInputs
from .blocks import EstimateBlock
from ._common import VehicleConstants, options

DEFAULTS = {
    "roll_stiffness_front_share": 0.0,   # 0: the static front load share
    "torque_scale_std": 0.015,
    "wheel_accel_std_radps2": 1.0,
    "accel_y_std_mps2": 0.1,             # offset and mounting roll of a production IMU
    "yaw_accel_std_radps2": 0.03,
    "fz_model_rel_std": 0.05,            # quasi-static load transfer vs. a real suspension
    "max_fx_per_static_load": 2.5,       # |F_x| above this × the wheel's static load is no tyre
                                         # force (μ ≤ ~1.3 with load transfer ≤ ~1.5×): an
                                         # implausible torque input, F_x invalid
    "fx_timing_std_s": 0.01,             # the inputs' timing error: F_x changing at Ḟ is
                                         # off by Ḟ × this
    "fx_rate_hold_s": 0.05,              # |Ḟ_x| held, decaying with this time constant
}

_NAN = math.nan
_MISSING = (_NAN, _NAN, -1.0)        # an upstream estimate not published: value, std, code
_BT_CODES = tuple(range(L.U_BRAKE_TORQUE + L.CODE, L.U_BRAKE_TORQUE + 12, 3))
_PRESSURES = tuple(zip(_BT_CODES, L.PRESSURE_ROLES))
_NO_PRESSURES = (0.0,) * 4
_new = object.__new__
_PACK_INPUTS = struct.Struct(f"{L.N_IN}d").pack_into   # list to array, twice numpy's speed


def fill_inputs(u: TickInputs, upstream: Mapping[str, Estimate]) -> list[float]:
    """The kernel's ``inp`` (:mod:`canest.kernels.tyre_forces_layout`) as a list of floats."""
    inp: list = []
    ext = inp.extend
    get = upstream.get
    for n in L.UPSTREAM:
        e = get(n)
        if e is None:
            ext(_MISSING)
        else:
            v, s = e.value, e.std      # the code: the valid flag itself (True == 1.0)
            ext((_NAN if v is None else v, _NAN if s is None else s, e.valid))
    uget, has = u.get, u.has
    ext((uget("accel_x"), uget("accel_y"), uget("yaw_rate"), uget("steering_wheel_angle"),
         uget("em_torque_front"), uget("em_torque_rear"),
         1.0 if has("em_torque_front") else 0.0, 1.0 if has("em_torque_rear") else 0.0,
         1.0 if has("ice_torque") else 0.0))
    # a brake pressure matters only to a wheel without a brake-torque estimate
    if inp[_BT_CODES[0]] < 0.0 or inp[_BT_CODES[1]] < 0.0 or inp[_BT_CODES[2]] < 0.0 \
            or inp[_BT_CODES[3]] < 0.0:
        ext([uget(role, 0.0) if inp[j] < 0.0 else 0.0 for j, role in _PRESSURES])
    else:
        ext(_NO_PRESSURES)
    return inp


def block_inputs(ticks, upstream) -> np.ndarray:
    """:func:`fill_inputs` of every tick of a block (:class:`~.blocks.TickBlock`, the upstream
    estimates as columns): ``n × N_IN``."""
    n = len(ticks)
    inp = np.empty((n, L.N_IN))
    inp[:, :L.IN_ACCEL_X] = upstream.columns(L.UPSTREAM)
    vals, valid, _ = ticks.columns(L.ROLES + ("ice_torque",) + L.PRESSURE_ROLES)
    got = (valid == 1) & (vals == vals)              # TickInputs.get: NaN where not a value
    held = np.where(got, vals, _NAN)
    inp[:, L.IN_ACCEL_X:L.IN_HAS_EM_FRONT] = held[:, :6]
    inp[:, L.IN_HAS_EM_FRONT:L.IN_BRAKE_PRESSURE] = valid[:, 4:7] != -1
    codes = inp[:, list(_BT_CODES)]
    wheel = codes < 0.0                  # a wheel without a brake-torque estimate
    press = np.where(wheel & got[:, 7:], vals[:, 7:], 0.0)
    inp[:, L.IN_BRAKE_PRESSURE:] = np.where(wheel.any(axis=1)[:, None], press, 0.0)
    return inp


def _estimates(res: list, t: float, src: str) -> list[Estimate]:
    """The kernel's outputs (value, std, valid of each, flat) as estimates:
    :func:`~.base.make_estimate` inlined (15 a tick), the fields stored into the new object's
    own ``__dict__`` (faster than replacing it)."""
    ests = []
    append = ests.append
    it = iter(res)
    for name, v, s, ok in zip(L.OUTPUTS, it, it, it):
        e = _new(Estimate)
        d = e.__dict__
        d["name"] = name
        d["value"] = v
        d["std"] = s
        d["valid"] = ok == 1.0
        d["t_updated"] = t
        d["source"] = src
        append(e)
    return ests


class TyreForceEstimator(Estimator):
    name = "tyre_forces"
    inputs = ("em_torque_front", "em_torque_rear", "accel_x", "accel_y", "yaw_rate",
              "steering_wheel_angle")
    optional_inputs = ()
    optional_inputs += ("ice_torque",)  # mapped: the drive torque is unknown (motor_torque)

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "tyre_forces", DEFAULTS)
        self.opt.update(overrides)
        # compiled, the kernel takes numpy arrays; as Python, lists (numpy's scalars are slow)
        self._prm = L.params(self.opt, self.vc)
        self._st = L.new_state()
        self._inp, self._out = np.empty(L.N_IN), np.empty(3 * L.N_OUT)
        self._prm_py, self._st_py, self._out_py = self._prm.tolist(), self._st.tolist(), \
            [0.0] * (3 * L.N_OUT)
        self._on_py = False          # which of _st and _st_py holds the state
        self._last: list[Estimate] = []

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into the kernel's arrays, :func:`canest.kernels.tyre_forces.
        step`, its outputs as estimates."""
        t = float(t)
        inp = fill_inputs(u, upstream)
        py = kernel.step.runs_python
        if py != self._on_py:        # the kernels switched between Python and compiled
            if py:
                self._st_py[:] = self._st.tolist()
            else:
                self._st[:] = self._st_py
            self._on_py = py
        if py:
            res = self._out_py
            kernel.step(t, self._prm_py, self._st_py, inp, res)
        else:
            _PACK_INPUTS(self._inp, 0, *inp)
            kernel.step(t, self._prm, self._st, self._inp, self._out)
            res = self._out.tolist()
        self._last = out = _estimates(res, t, self.name)
        return out

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`, the upstream estimates as columns):
        the inputs of every tick at once (:func:`block_inputs`), then
        :func:`canest.kernels.tyre_forces.step_block` over the rows (as Python, :func:`~canest.
        kernels.tyre_forces.step` on each row as lists, as :meth:`step` runs it)."""
        n = len(ticks)
        inp = block_inputs(ticks, upstream)
        out = np.empty((n, 3 * L.N_OUT))
        py = kernel.step.runs_python
        if py != self._on_py:
            if py:
                self._st_py[:] = self._st.tolist()
            else:
                self._st[:] = self._st_py
            self._on_py = py
        ts = ticks.t.tolist()
        if py:
            res, prm, st = self._out_py, self._prm_py, self._st_py
            for k, row in enumerate(inp.tolist()):
                kernel.step(ts[k], prm, st, row, res)
                out[k] = res
        else:
            kernel.step_block(ticks.t, self._prm, self._st, inp, out)
        data = np.empty((n, L.N_OUT, 4))
        data[:, :, :3] = out.reshape(n, L.N_OUT, 3)
        data[:, :, 3] = ticks.t[:, None]
        self._last = _estimates(out[-1].tolist(), ts[-1], self.name)
        return EstimateBlock(self.name, L.OUTPUTS, data)

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last
                if e.name.startswith(("fx_", "fz_")) or e.name in ("fy_front_n", "fy_rear_n")}
