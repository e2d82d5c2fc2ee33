"""Vehicle mass m, rolling resistance coefficient f_r and drag area C_dA by RLS on eq. 3.32.

Albinsson (2015) sec. 3.5 and Paper B. The longitudinal equation of motion with the wheel
rotational dynamics of each wheel i (eq. 3.32), summed over the wheels with the rolling
resistance ``F_zi e / R_ei = f_r F_zi`` and ``Σ F_zi = m g``::

    m a_x = Σ_i (T_i - I_wi ω̇_i) / R - f_r m g - ½ ρ C_dA v_x²                (3.32)

``a_x`` is the accelerometer's specific force, which contains the grade ``g sin θ`` — the
accelerometer "sees" the slope, so no grade estimate is needed — and its offset ``b`` (offset and
mounting pitch). With the measured ``a_m = a_x + b`` the model is linear in the parameters
(eq. 3.10)::

    y = Σ_i (T_i - I_w ω̇_i) / R            (N; T_i = T_EM · gear ratio / 2 at each driven wheel)
    h = [a_m, g, ½ ρ v_x²]
    θ = [m, m f_r', C_dA],      f_r' = f_r - b/g

so the raw accelerometer can be used and the offset, learnt separately at standstill by
:mod:`canest.estimators.velocity` (``accel_offset_x_mps2``), is added back afterwards:
``f_r = θ₂/θ₁ + b/g``. A naive fit that ignores ``b`` gets ``f_r`` low by ``b/g`` (an offset of
0.02 m/s² is 20 % of ``f_r = 0.01``) while the mass is unaffected.

Gating (Paper B's conditions for an informative, model-consistent sample): speed in
[v_min, v_max]; no friction braking (pressures and pedal), no ABS/TCS/ESC, no gear change in the
last seconds; an accelerometer that follows the wheels' dv/dt (``accel_x_plausible``); small
steering and lateral acceleration (cornering resistance is not modelled);
no large wheel slip (not during tyre excitation); fresh, valid signals; ``|a_x|`` not too large;
and an acceleration level — samples with ``|a_x| < a_min`` are used only at cruising speed, where
they inform f_r and C_dA. Ticks are averaged over blocks of 0.1 s and a block is used only if every
tick in it passed the gate. The RLS (:mod:`canest.estimators.rls`) learns the residual variance,
so its covariance gives the std; a correlation factor and the systematic terms that the data cannot
reveal are added: a motor-torque scale error ``k`` and the rolling radius's error scale ``m`` and
``C_dA`` alike (they are not observable from eq. 3.32; ``f_r`` is immune to them), and the
offset's std adds to ``f_r``'s. The radius is the nominal one times the velocity estimator's
``wheel_radius_scale`` (learnt from GPS speed where it is on the bus). The body pitches on its
suspension with the acceleration (nose down when braking, ``θ_b = −K a_x / g``), so the
accelerometer reads ``(1 + K) a_x``: the regressor takes ``K a_x`` out (the velocity estimator's
``pitch_gradient_rad_per_g``, a typical 0.025 unless the config gives the car's), and the
gradient's std adds to the mass's.

A change of seatbelt state widens the mass covariance by an occupant's mass; a stop longer than
``load_stop_s`` (and a restart from the persisted state) widens it by ``load_std_kg``, keeping
``f_r`` (the covariance grows along ``∂θ/∂m = [1, f_r', 0]``).

Their ``t_updated`` is the time of the last RLS update (restored with the state; NaN if never
learned). Units: kg, - , m²; SI inside.

The whole tick is one kernel, :func:`canest.kernels.inertial.step`, over plain arrays (the RLS
filter's, the rest of the state, the options, the tick's inputs and the upstream estimates;
named in :mod:`canest.kernels.inertial`), run as Python or compiled (``CANEST_JIT``). This
module is the estimator around it: the inputs into the kernel's arrays, its outputs into
estimates, the learned state.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ..kernels import inertial as kernel
from ..kernels.arrays import TickLists, block_rows, fill_upstream, grow_block
from ..units import SEATBELT_PREFIX
from .base import Estimate, Estimator, TickInputs
from .blocks import EstimateBlock, unpublished
from ._common import RHO_AIR, VehicleConstants, finite, options
from .rls import RecursiveLeastSquares

_new, _set = object.__new__, object.__setattr__

DEFAULTS = {
    "rho_air": RHO_AIR,
    "f_r_prior": 0.012,
    "f_r_prior_std": 0.008,
    "drag_area_prior_m2": 0.0,       # 0: 0.3 × frontal area
    "drag_area_prior_std_m2": 0.3,
    "mass_prior_std_kg": 300.0,
    "forgetting": 1.0,               # per 0.1 s block; 1 = the mass is constant between resets
    "block_s": 0.1,
    "v_min_mps": 3.0,
    "v_max_mps": 45.0,
    "v_cruise_min_mps": 8.0,
    "a_min_mps2": 0.25,
    "a_max_mps2": 3.5,
    "max_steer_rad": 0.03,           # road-wheel angle
    "max_ay_mps2": 1.0,
    "max_slip": 0.04,
    "max_brake_pressure_pa": 0.3e5,
    "max_age_s": 0.1,
    "gear_settle_s": 2.0,
    "radius_scale_std": 0.01,         # rolling radius vs nominal, when no estimate comes upstream
    "torque_scale_std": 0.015,        # relative 1σ accuracy of the reported motor torque
    "std_inflation": 2.0,            # residuals are correlated in time: don't trust P as if white
    "residual_std_n": 150.0,         # initial/floor guess of the block residual std, N
    "occupant_std_kg": 75.0,         # widening on a seatbelt change
    "load_stop_s": 60.0,
    "load_std_kg": 150.0,
    "mass_valid_rel_std": 0.03,
    "f_r_valid_std": 0.004,
    "drag_area_valid_std_m2": 0.15,
}


class InertialEstimator(Estimator):
    name = "inertial"
    inputs = ("em_torque_front", "em_torque_rear", "accel_x")
    optional_inputs = ("brake_pressure_fl", "brake_pressure_fr", "brake_pressure_rl",
                       "brake_pressure_rr", "brake_pressure", "brake_pedal", "steering_wheel_angle",
                       "accel_y", "gear", "abs_active", "tcs_active", "esc_active")
    optional_inputs += ("ice_torque",)  # mapped: the drive torque is unknown (motor_torque)
    learned = ("mass_kg", "rolling_resistance_coeff", "drag_area_m2")

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "inertial", DEFAULTS)
        self.opt.update(overrides)
        v = getattr(loaded_config, "vehicle", loaded_config)
        self.seats = [s.name for s in getattr(v, "seats", [])] if v is not None else []
        self.inputs = type(self).inputs
        self.optional_inputs = type(self).optional_inputs + tuple(
            SEATBELT_PREFIX + s for s in self.seats)
        o = self.opt
        cda0 = o["drag_area_prior_m2"] or 0.3 * self.vc.A_f
        self._prior = (np.array([self.vc.m, self.vc.m * o["f_r_prior"], cda0]),
                       np.array([o["mass_prior_std_kg"] ** 2,
                                 (self.vc.m * o["f_r_prior_std"]) ** 2 + (o["f_r_prior"] * o["mass_prior_std_kg"]) ** 2,
                                 o["drag_area_prior_std_m2"] ** 2]))
        self.rls = RecursiveLeastSquares(self._prior[0], self._prior[1], lam=o["forgetting"],
                                         r=o["residual_std_n"] ** 2, learn_r=True,
                                         r_floor=(0.5 * o["residual_std_n"]) ** 2,
                                         r_time_constant=300.0, outlier_sigma=6.0,
                                         r_inflation=o["std_inflation"] ** 2)
        n = len(self.seats)
        self._roles = kernel.ROLES + tuple(SEATBELT_PREFIX + s for s in self.seats)
        self._prm = kernel.params(o, self.vc, n)
        self._sf = kernel.new_state(n)
        self._inputs = TickLists(kernel.step, self._roles, kernel.UPSTREAM, 3)
        self._up = np.empty(3 * kernel.N_UP)
        self._blk = np.zeros((block_rows(o["block_s"]), 4))
        self._smp, self._mean = np.zeros(4), np.zeros(4)
        self._keys = np.full((2, kernel.N_KEY), math.nan)   # what the outputs are of
        self._out = np.zeros(4 * len(kernel.OUTPUTS))
        self._last: list[Estimate] = []

    @property
    def n_blocks(self) -> int:
        """The blocks the RLS took."""
        return int(self._sf[kernel.N_BLOCKS])

    @property
    def t_learned(self) -> float:
        """The time of the last RLS update (the estimates' t_updated; NaN: never)."""
        return float(self._sf[kernel.T_LEARNED])

    @t_learned.setter
    def t_learned(self, t: float) -> None:
        self._sf[kernel.T_LEARNED] = t

    # ---------------------------------------------------------------------------------------
    def _widen_mass(self, sigma_kg: float) -> None:
        kernel.widen_mass(self.rls.theta, self.rls.P, float(sigma_kg))

    def _upstream(self, upstream: Mapping[str, Estimate]) -> np.ndarray:
        fill_upstream(upstream, kernel.UPSTREAM, self._up)
        return self._up

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into arrays, :func:`canest.kernels.inertial.step`, its outputs
        as estimates (the same objects again while they do not change)."""
        vals, valid, ages, up = self._inputs.fill(u, upstream)
        if self._sf[kernel.BLOCK_N] >= self._blk.shape[0]:
            self._blk = grow_block(self._blk, self._sf[kernel.BLOCK_N])
        if kernel.step(float(t), *self.rls.arrays(), self._sf, self._prm, vals, valid, ages, up,
                       self._blk, self._smp, self._mean, self._keys, self._out):
            self._last = out = self._estimates()
            return out
        return list(self._last)

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`, the upstream estimates as columns):
        :func:`canest.kernels.inertial.step_block` over the rows (as Python, :func:`~canest.
        kernels.inertial.step` on each), the outputs those :meth:`step` gives tick by tick
        (none before they were first computed)."""
        n = len(ticks)
        vals, valid, ages = ticks.columns(self._roles)
        ages = np.ascontiguousarray(ages[:, :3])
        up = upstream.columns(kernel.UPSTREAM)
        outs = unpublished(n, len(kernel.OUTPUTS))
        pub = np.array([1.0 if self._last else 0.0])
        rls, st = self.rls.arrays(), (self._sf, self._prm)
        if kernel.step_block.runs_python:
            for k, t in enumerate(ticks.t.tolist()):
                self._grow()
                if kernel.step(t, *rls, *st, vals[k], valid[k], ages[k], up[k], self._blk,
                               self._smp, self._mean, self._keys, self._out):
                    pub[0] = 1.0
                if pub[0]:
                    outs[k] = self._out
        else:
            k = 0
            while k < n:
                self._grow()
                k = kernel.step_block(k, ticks.t, *rls, *st, vals, valid, ages, up, self._blk,
                                      self._smp, self._mean, self._keys, self._out, outs, pub)
        if pub[0]:
            self._last = self._estimates()
        return EstimateBlock(self.name, kernel.OUTPUTS, outs.reshape(n, -1, 4))

    def _grow(self) -> None:
        if self._sf[kernel.BLOCK_N] >= self._blk.shape[0]:
            self._blk = grow_block(self._blk, self._sf[kernel.BLOCK_N])

    def _estimates(self) -> list[Estimate]:
        ests = []
        vals = self._out.tolist()
        for i, name in enumerate(kernel.OUTPUTS):
            e = _new(Estimate)
            _set(e, "__dict__", {"name": name, "value": vals[4 * i], "std": vals[4 * i + 1],
                                 "valid": vals[4 * i + 2] == 1.0, "t_updated": vals[4 * i + 3],
                                 "source": self.name})
            ests.append(e)
        return ests

    # ---------------------------------------------------------------------------------------
    def parameters(self, upstream: Mapping[str, Estimate] | None = None):
        """(m, f_r, C_dA) and their stds, with the systematic terms included."""
        return kernel.parameters_of(self.rls.theta, self.rls.P, self._prm,
                                    self._upstream(upstream or {}))

    # ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        belts = {s: float(self._sf[kernel.BELTS + i]) for i, s in enumerate(self.seats)
                 if finite(float(self._sf[kernel.BELTS + i]))}
        st = {"rls": self.rls.state_dict(), "belts": belts}
        if finite(self.t_learned):
            st["t_learned"] = self.t_learned
        return st

    def load_state(self, state: Mapping[str, Any]) -> bool:
        rls = state.get("rls") if isinstance(state, Mapping) else None
        if not isinstance(rls, Mapping):
            return False
        probe = RecursiveLeastSquares(self._prior[0], self._prior[1])
        if not probe.load_state(rls):
            return False
        m = probe.theta[0]
        if not (0.3 * self.vc.m < m < 3.0 * self.vc.m and -0.2 * m < probe.theta[1] < 0.2 * m
                and 0.0 < probe.theta[2] < 5.0):
            return False
        self.rls.load_state(rls)
        tl = state.get("t_learned")
        if isinstance(tl, (int, float)) and finite(float(tl)):
            self.t_learned = float(tl)
        # the car may have been loaded while parked
        self._widen_mass(self.opt["load_std_kg"])
        belts = state.get("belts") or {}
        if isinstance(belts, Mapping):
            for i, seat in enumerate(self.seats):
                v = belts.get(seat)
                ok = isinstance(v, (int, float)) and finite(float(v))
                self._sf[kernel.BELTS + i] = float(v) if ok else math.nan
        return True

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last}
