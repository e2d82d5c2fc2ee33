"""Longitudinal velocity v_x, wheel slip ratios, accelerometer offset and road grade.

A Kalman filter (a Schmidt–Kalman *consider* filter, :mod:`canest.kernels.kalman`) with state ``x = [v_x, β, ε, e]``: ``v_x`` the longitudinal velocity
(m/s), ``β`` the bias of the longitudinal accelerometer (m/s²) — its offset and mounting pitch plus
the gravity component of the road grade, ``β = b + g sin θ`` —, ``ε`` the common-mode error of
the rolling radius, ``R_true = R (1 + ε)`` (tyre wear and pressure, the car's own wheel-speed
scale), and ``e`` the error of the expected-slip correction that all wheels share while driving
or braking (first order, ``slip_error_time_constant_s``; its variance is set each tick from the
slip model's uncertainty, so v_x's std does not shrink below what a biased slip model allows).
The measured specific force ``a_x`` drives the prediction, the wheel speeds and GPS speed correct
it::

    v_x[k+1] = v_x[k] + (a_x[k] - β[k]) Δt           (process; β and ε random walks)
    ω_i R cos δ_i ± ψ̇ S/2 = v_x (1 + s_i + e) (1 - ε) + noise   (each wheel i, s_i its
                                                     expected slip; linearized v_x − v̂_x ε + v̂_x e)
    v_gps(t - τ) = v_x(t - τ) + noise                (1 Hz, with dropouts; latency τ)

Only GPS speed updates ε (a consider update: for the wheel and zero-speed updates ε is a
consider parameter, and e is one for every update). Without a speed reference ε keeps its prior
(``wheel_radius_rel_std``), so the std of v_x carries the scale uncertainty; where GPS speed is on the bus the filter learns ε
(``wheel_radius_scale`` = 1 + ε, persisted) and the std shrinks to what the fixes support.

Wheel-speed sensors read zero below a cut-off of their own (0.2–1 m/s): all-zero wheels only
bound ``0 ≤ v_x ≤ v_floor`` (``wheel_speed_floor_mps``, the highest cut-off a production sensor
has) and the accelerometer carries v_x meanwhile, its std growing; a standstill pins ``v_x = 0``
once the accelerometer is quiet too and the estimate is near zero (or the wheels have read zero
for ``standstill_creep_s``: creeping below the cut-off at a steady speed is not that long).

Albinsson (2015) sec. 5.1 and Paper C motivate the design: during active tyre excitation all four
wheels slip, so no wheel is a reference; the filter then coasts on the accelerometer (whose bias
β it has learnt from free-rolling wheels and GPS) and takes GPS when it comes. A wheel is used
only while its speed agrees with the prediction (innovation gate with hysteresis), its expected
slip from the known motor torque (``s ≈ F_x / (C_x F_z)``) is compensated and adds to its noise,
friction braking adds noise, no wheel is used while the front and rear axles disagree (one
driven, the other braked), and a frozen sensor (value unchanged while the others move) is
dropped. Faults no physics explains are dropped at once: an ``|a_x|`` beyond ``accel_max_mps2``
(a sensor stuck at full scale) is not used that tick and ``accel_x_plausible`` is 0 meanwhile; a
wheel whose speed steps faster than ``wheel_jump_mps2`` at the tread is no reference (nor its
slip and ω̇ valid) until it agrees with the estimate again.

Outputs (SI): ``vx_mps`` (m/s), ``slip_fl``.. (-, SAE sign: ``s = (ω R - v_x) / v_x``, positive
when driving; the thesis's eq. 3.36 uses the opposite sign), ``wheel_accel_fl_radps2``..
(ω̇ of each wheel, rad/s², used by the tyre-force and mass estimators, eq. 3.32),
``accel_x_plausible`` (1 while a_x follows the wheels' dv/dt — regression slope within 0.5–1.5
over ~30 s; a wrong sign or scale in the config, or a dead sensor, makes it 0 and the filter then
runs on the wheels alone; the mass and brake estimators stop using a_x),
``wheel_radius_scale`` (1 + ε), ``vx_wheel_frame_mps`` (``v_x / (1 + ε)``: the speed at the
wheels' nominal radius, whose std leaves out the shared scale — the friction windows pair it with
the wheel speeds), ``pitch_gradient_rad_per_g`` (the body's pitch per g of acceleration, an
option with its std: the accelerometer reads ``(1 + K) a_x``, which the estimators that use ``a_x`` as a force take out,
:func:`~._common.pitch_corrected_accel`), ``roll_gradient_rad_per_g`` (the same for the body's
roll and ``a_y``, :func:`~._common.roll_corrected_accel`),
``accel_offset_x_mps2`` (the accelerometer offset learnt at standstill: each stop's mean a_x is a
sample of ``b + g sin θ_stop``, fused assuming stops are level within ``standstill_grade_std_rad``
(its std never below ``g·standstill_grade_std_rad``: a drive's stops are on its own roads, whose
grades need not average out);
a stop beyond 3σ of the estimate is taken to be on a slope and not used; persisted), ``road_grade_rad`` (``asin((β - b)/g)``), ``standstill`` (0/1).

The whole tick is one kernel, :func:`canest.kernels.velocity.step`, over plain arrays (the
filter's ``x`` and ``P``, the rest of the state, the options and the tick's inputs; named in
:mod:`canest.kernels.velocity_layout`), run as Python or compiled (``CANEST_JIT``); the
measurements are screened in :mod:`canest.kernels.velocity_screen` (wheel-sensor faults, the
wheels' ground speeds, the innovation gate, zero speed and standstill, the a_x check). This
module is the estimator around it: the inputs into the kernel's arrays, its outputs into
estimates, the learned state.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..kernels import velocity as kernel
from ..kernels import velocity_layout as L
from .base import Estimate, Estimator, TickInputs
from .blocks import EstimateBlock
from ._common import WHEELS, VehicleConstants, finite, options

DEFAULTS = {
    "wheel_speed_std_mps": 0.05,       # wheel-speed noise incl. quantization, m/s
    "wheel_speed_latency_s": 0.0,      # sensor time to frame time (known part), s
    "wheel_speed_latency_std_s": 0.01, # its unknown part: the speed change over it is noise
    "wheel_tooth_angle_rad": 0.13,     # 2π / teeth of the sensor ring (48 teeth): its edge lag
                                       # ages the samples; 0: a continuous sensor, no edge lag
    "wheel_edge_lag_max_s": 0.3,       # the edge lag is at most this (the sensor's timeout)
    "gps_speed_std_mps": 0.08,
    "accel_noise_std_mps2": 0.15,      # white noise on a_x driving the prediction
    "bias_random_walk_mps2_per_sqrt_s": 0.02,  # β drift (grade changes), m/s²/√s
    "slip_stiffness_per_load": 18.0,   # C_x / F_z, 1/unit slip, for the expected-slip correction
    "slip_compensation_uncertainty": 0.5,  # relative uncertainty of that correction
    "brake_slip_uncertainty": 0.8,     # ... when braking (surface and brake split unknown)
    "brake_slip_per_bar": 0.0004,      # unknown braking slip per bar of brake pressure (-)
    "max_wheel_slip_uncertainty": 0.015,  # a wheel with more unknown slip is not used
    "wheel_radius_rel_std": 0.01,      # prior of ε: common-mode rolling-radius error (-)
    "wheel_radius_random_walk_per_sqrt_s": 2e-5,  # ε drift (tyre temperature, speed), 1/√s
    "slip_error_time_constant_s": 1.0, # the shared slip-model error e decays over this long
    "axle_split_mps": 0.1,             # front/rear mean wheel speeds further apart than this
    "axle_split_rel": 0.01,            # (+ this fraction of v_x): no wheel is a reference
    "axle_split_hold_s": 0.3,
    "accel_check_time_constant_s": 30.0,  # a_x against the wheels' dv/dt, over this long
    "accel_check_min_var": 0.05,       # (m/s²)² of dv/dt needed to judge
    "accel_check_slope_range": (0.5, 1.5),
    "frozen_s": 0.5,                   # unchanged this long while others move: frozen sensor
    "wheel_jump_mps2": 2000.0,         # a wheel-speed step faster than this (≈ 200 g at the
                                       # tread; a wheel braked to lock reaches ~600 m/s²) is a
                                       # sensor fault: the wheel is dropped until it agrees again
    "accel_max_mps2": 15.0,            # |a_x| above this (1.5 g; no tyre force gives it) is a
                                       # sensor fault: a_x is not used that tick
    "frozen_zero_s": 3.0,              # ... at zero: a locked wheel first, a failed sensor later
    "gate_sigma": 3.5,
    "gate_min_mps": 0.12,
    "gate_rel": 0.01,
    "standstill_speed_radps": 0.05,
    "standstill_max_accel_mps2": 0.3,
    "standstill_confirm_s": 0.3,
    "wheel_speed_floor_mps": 1.0,      # wheel-speed sensors read 0 below at most this
    "standstill_max_speed_mps": 0.15,  # a standstill needs the estimate below this ...
    "standstill_creep_s": 2.0,         # ... or zero wheels with a quiet a_x for this long
    "standstill_std_mps": 0.02,        # v_x's std at a standstill (a creep below the cut-off)
    "gps_latency_s": 0.15,             # fix time to frame time
    "standstill_grade_std_rad": 0.003, # assumed grade spread at stops (offset learning)
    "offset_prior_std_mps2": 0.1,      # offset + mounting pitch of a production IMU
    "offset_gate_sigma": 2.5,          # a stop this far off is on a slope: not used
    "valid_std_mps": 0.5,
    "pitch_gradient_rad_per_g": 0.025,     # body pitch on the suspension per g of a_x (nose down
    "pitch_gradient_std_rad_per_g": 0.01,  # braking): the accelerometer reads (1 + K) a_x
    "roll_gradient_rad_per_g": 0.07,       # body roll per g of a_y: it reads (1 + K) a_y
    "roll_gradient_std_rad_per_g": 0.02,
    "cornering_accel_lever_m": 0.0,        # ψ̇² times this: the turn's share of a_x, unknown
                                           # (0: the wheelbase)
}



_new, _set = object.__new__, object.__setattr__


def _estimates(out: np.ndarray, src: str) -> list[Estimate]:
    """The kernel's outputs (value, std, valid, t_updated rows) as estimates:
    :func:`~.base.make_estimate` inlined (19 a tick)."""
    ests = []
    append = ests.append
    for n, (v, s, ok, tu) in zip(L.OUTPUTS, out.tolist()):
        e = _new(Estimate)
        _set(e, "__dict__", {"name": n, "value": v, "std": s, "valid": ok == 1.0,
                             "t_updated": tu, "source": src})
        append(e)
    return ests


class VelocityEstimator(Estimator):
    name = "velocity"
    inputs = tuple(f"wheel_speed_{w}" for w in WHEELS) + ("accel_x",)
    optional_inputs = ("gps_speed", "yaw_rate", "steering_wheel_angle", "em_torque_front",
                       "em_torque_rear", "brake_pressure_fl", "brake_pressure_fr",
                       "brake_pressure_rl", "brake_pressure_rr", "brake_pressure", "abs_active")
    learned = ("accel_offset_x_mps2", "wheel_radius_scale")
    optional_inputs += ("ice_torque",)  # mapped: the drive torque is unknown (motor_torque)

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "velocity", DEFAULTS)
        self.opt.update(overrides)
        self._prm = L.params(self.opt, self.vc)
        # the filter's x (4×1) and P (4×4), the rest of the state (see velocity_layout)
        self.x, self.P, self._sf, self._si, self._sb, self._hist, self._buf = \
            L.new_state(self._prm)
        self._vals, self._valid = np.empty(L.N_IN), np.empty(L.N_IN, dtype=np.int8)
        self._ages, self._out = np.empty(L.N_IN), np.zeros((L.N_OUT, 4))
        self._last: list[Estimate] = []

    def _state(self) -> tuple:
        return (self.x, self.P, self._sf, self._si, self._sb, self._hist, self._buf)

    # ---------------------------------------------------------------------------------------
    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into arrays, :func:`canest.kernels.velocity.step`, its outputs
        as estimates."""
        u.fill(L.ROLES, self._vals, self._valid, self._ages)
        kernel.step(float(t), self.x, self.P, self._sf, self._si, self._sb, self._hist, self._buf,
                    self._prm, self._vals, self._valid, self._ages, self._out)
        self._last = out = _estimates(self._out, self.name)
        return out

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`; no upstream estimate is read):
        :meth:`step_rows` over its columns."""
        vals, valid, ages = ticks.columns(L.ROLES)
        return EstimateBlock(self.name, L.OUTPUTS, self.step_rows(ticks.t, vals, valid, ages))

    def step_rows(self, ts: np.ndarray, vals: np.ndarray, valid: np.ndarray,
                  ages: np.ndarray) -> np.ndarray:
        """Many ticks in one call: ``vals``, ``valid``, ``ages`` (ticks × :data:`~canest.kernels.
        velocity_layout.ROLES`, as :meth:`TickInputs.fill` fills one row) → the outputs, ticks ×
        :data:`~canest.kernels.velocity_layout.OUTPUTS` × (value, std, valid, t_updated); the
        estimator's state carries on as after as many :meth:`step` calls. Compiled, one call of
        :func:`canest.kernels.velocity.step_block`; as Python, :func:`~canest.kernels.velocity.
        step` on each row (with the tick time a Python float, as :meth:`step` gives it)."""
        n = len(ts)
        out = np.zeros((n, L.N_OUT, 4))
        if not n:
            return out
        vals = np.ascontiguousarray(vals, dtype=float)
        valid = np.ascontiguousarray(valid, dtype=np.int8)
        ages = np.ascontiguousarray(ages, dtype=float)
        if kernel.step_block.runs_python:
            st, prm, step = self._state(), self._prm, kernel.step
            for k, t in enumerate(np.asarray(ts, dtype=float).tolist()):
                step(t, *st, prm, vals[k], valid[k], ages[k], out[k])
        else:
            kernel.step_block(np.ascontiguousarray(ts, dtype=float), vals, valid, ages, out,
                              *self._state(), self._prm)
        self._last = _estimates(out[-1], self.name)
        return out

    # ---- the accelerometer offset b, learnt at stops (persisted) ---------------------------
    @property
    def offset(self) -> float:
        return float(self._sf[L.OFFSET])

    @offset.setter
    def offset(self, b: float) -> None:
        self._sf[L.OFFSET] = b

    @property
    def offset_var(self) -> float:
        return float(self._sf[L.OFFSET_VAR])

    @offset_var.setter
    def offset_var(self, var: float) -> None:
        self._sf[L.OFFSET_VAR] = var

    @property
    def offset_stops(self) -> int:
        return int(self._si[L.OFFSET_STOPS])

    @property
    def offset_rejected_stops(self) -> int:
        return int(self._si[L.OFFSET_REJECTED_STOPS])

    # ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        kernel.close_stop(self._sf, self._si, self._prm)
        return {"accel_offset_x_mps2": self.offset, "accel_offset_x_var": self.offset_var,
                "stops": self.offset_stops, "wheel_radius_scale": 1.0 + float(self.x[2, 0]),
                "wheel_radius_scale_var": float(self.P[2, 2])}

    def load_state(self, state: Mapping[str, Any]) -> bool:
        try:
            b = float(state["accel_offset_x_mps2"])
            var = float(state["accel_offset_x_var"])
            stops = int(state.get("stops", 0) or 0)
        except (KeyError, TypeError, ValueError):
            return False
        if not (finite(b, var) and abs(b) < 2.0 and 0.0 < var < 4.0):
            return False
        self.offset, self.offset_var = b, var
        self._si[L.OFFSET_STOPS] = stops
        self.x[1, 0] = b
        self.P[1, 1] = var + 0.05 ** 2   # the grade where we start is unknown
        scale, s_var = state.get("wheel_radius_scale"), state.get("wheel_radius_scale_var")
        try:
            scale, s_var = float(scale), float(s_var)
        except (TypeError, ValueError):
            return True      # a state without the scale keeps the prior
        prior = self.opt["wheel_radius_rel_std"] ** 2
        if finite(scale, s_var) and abs(scale - 1.0) < 0.1 and 0.0 < s_var <= prior:
            # tyres may have been changed or re-inflated since: the learnt value, a bit wider
            self.x[2, 0] = scale - 1.0
            self.P[2, 2] = min(s_var + 0.002 ** 2, prior)
        return True

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last
                if e.name in ("vx_mps", "accel_offset_x_mps2", "wheel_radius_scale")}
