"""Longitudinal velocity v_x, wheel slip ratios, accelerometer offset and road grade.

A Kalman filter (:class:`.velocity_filter.ConsiderKalmanFilter`) with state ``x = [v_x, β, ε, e]``: ``v_x`` the longitudinal velocity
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
sample of ``b + g sin θ_stop``, fused assuming stops are level within ``standstill_grade_std_rad``;
a stop beyond 3σ of the estimate is taken to be on a slope and not used; persisted), ``road_grade_rad`` (``asin((β - b)/g)``), ``standstill`` (0/1).

The measurements are screened in :mod:`.velocity_inputs` (wheel-sensor faults, the wheels'
ground speeds, the innovation gate, zero speed and standstill, the a_x check); this module is the
filter: its start, prediction, updates and outputs.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Mapping

import numpy as np

from .base import Estimate, Estimator, TickInputs
from ._common import WHEELS, VehicleConstants, estimate, finite, options
from .velocity_filter import ConsiderKalmanFilter, keep_psd, set_variance
from .velocity_inputs import AccelCheck, Standstill, WheelGate, WheelSensors, ground_speeds, sample_age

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
}


_isfinite = math.isfinite
_WHEEL_SPEED_ROLES = tuple(f"wheel_speed_{w}" for w in WHEELS)
_SLIP_NAMES = tuple(f"slip_{w}" for w in WHEELS)
_WHEEL_ACCEL_NAMES = tuple(f"wheel_accel_{w}_radps2" for w in WHEELS)


def _const(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# measurement matrix of a direct speed update (GPS, zero speed; read-only: filterpy only reads it)
_H_V = _const([[1.0, 0.0, 0.0, 0.0]])
_R_FLOOR = _const([[0.02 ** 2]])
_R_STILL = _const([[0.01 ** 2]])
_GAP_Q = _const(np.diag([1.0, 0.01, 0.0, 0.0]))


def _std_less_scaled(p00: float, p02: float, p22: float, x: float) -> float:
    """The std of ``v_x − x ε`` from the covariance of v_x and ε (a speed that carries the
    rolling radius's scale, against v_x)."""
    return math.sqrt(max(p00 - 2.0 * x * p02 + x * x * p22, 0.0))


def _wheel_H(n: int, v_hat: float) -> np.ndarray:
    """n wheel speeds of ``v_x − v̂_x ε + v̂_x e`` (the wheel measurement equation, linearized)."""
    return np.array([[1.0, 0.0, -v_hat, v_hat]] * n)


class _Gps:
    """GPS speed: the last fix's age, the estimate's recent history (for the fix's latency),
    rejections in a row."""

    __slots__ = ("prev_age", "hist", "rejects", "last_t")

    def __init__(self):
        self.prev_age = math.inf
        self.hist: deque = deque()       # (t, v̂_x) of the last 2 s
        self.rejects = 0
        self.last_t = -math.inf          # last fix taken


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
        kf = ConsiderKalmanFilter(4)
        kf.P[:] = np.diag([100.0, self.opt["offset_prior_std_mps2"] ** 2 + 0.05 ** 2,
                        self.opt["wheel_radius_rel_std"] ** 2, 1e-8])
        self.kf = kf
        # the prediction's F, Q, B and u, filled in each tick (see _predict)
        self._pred = (np.eye(4), np.zeros((4, 4)), np.zeros((4, 1)), np.zeros((1, 1)))
        self._initialized = False
        self._t_prev = math.nan
        self._last_accept_t = -math.inf      # last tick a measurement was taken
        self._accel_in_range = True
        self._v_dot = 0.0             # dv_x/dt of the last tick (ages the wheel-speed samples)
        self._slip_rel = 0.0          # std of the wheels' shared slip-model error, last tick
        self._last_wheel_t = -math.inf   # last tick a wheel speed was taken
        self._axle_split_t = -math.inf
        self._consensus_since = math.nan
        self._wheels = WheelSensors()
        self._gate = WheelGate()
        self._accel = AccelCheck()
        self._still = Standstill()
        self._gps = _Gps()
        # the accelerometer offset b (persisted)
        self.offset = 0.0
        self.offset_var = self.opt["offset_prior_std_mps2"] ** 2
        self.offset_stops = 0
        self.offset_rejected_stops = 0
        static_front = self.vc.m * self.vc.g * (self.vc.L - self.vc.l_f) / self.vc.L
        self._fz_nom = [static_front / 2] * 2 + [(self.vc.m * self.vc.g - static_front) / 2] * 2

    # ---------------------------------------------------------------------------------------
    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick, the method's stages in order: the inputs, the wheels screened (frozen,
        jumped), their ground speeds (the wheel measurement equation), the axle split, zero
        speed and standstill, the filter's start, the prediction (process equation), the
        zero-velocity and wheel updates, the a_x check, the GPS update."""
        kf, o = self.kf, self.opt
        dt = t - self._t_prev if _isfinite(self._t_prev) else 0.0
        gap = not (0.0 < dt <= 0.25)
        self._t_prev = t
        omega, w_ok, a_m, a_ok, psi_dot, delta = self._read_inputs(u)
        usable = self._wheels.screen(t, omega, w_ok, self.vc.R, o,
                                     float(kf.x[0, 0]) if self._initialized else None)
        wdot = self._wheels.wheel_accels(t, omega, usable)
        self._v_dot = self._speed_change_rate(a_m, a_ok)
        z, r_var, slip_rel = ground_speeds(self.vc, o, u, omega, usable, delta, psi_dot, a_m, a_ok,
                                           self.offset, self._fz_nom, self._v_dot)
        if self._initialized and self._axles_disagree(t, z):
            z, r_var = [math.nan] * 4, [math.inf] * 4
        n_use = usable[0] + usable[1] + usable[2] + usable[3]
        zero, still = self._still.detect(t, omega, usable, n_use, a_m, a_ok, self.offset, o)
        if not self._initialized and not self._start(z):
            return self._outputs(t, u, z, omega, wdot, delta, psi_dot, still, False, w_ok)
        self._predict(dt, gap, a_m, a_ok)
        v_hat = float(kf.x[0, 0])
        still = self._zero_velocity_updates(t, zero, still, v_hat, a_m, a_ok)
        self._slip_rel = slip_rel
        if float(kf.P[3, 3]) < 0.5 * slip_rel * slip_rel:   # the shared slip error grew at once
            set_variance(kf.P, 3, slip_rel * slip_rel)
        n_used = 0 if zero else self._wheel_updates(t, z, r_var, v_hat)
        # is a_x the derivative of the wheel speeds? (only while all wheels are clean
        # references: a spinning or braked wheel's dv/dt is not the car's)
        clean = (not zero and n_use >= 2 and n_used == n_use)
        acc = self._accel
        if not clean:
            acc.dirty_t = t
        acc.update(t, a_m, z if t - acc.dirty_t >= 1.0 else [math.nan] * 4, zero, o)
        self._gps_update(t, u)
        keep_psd(kf.P)
        return self._outputs(t, u, z, omega, wdot, delta, psi_dot, still, True, w_ok)

    def _speed_change_rate(self, a_m: float, a_ok: bool) -> float:
        """dv_x/dt by the process equation, ``a_x − β`` (0 before the filter starts or without a
        plausible a_x): what ages a wheel-speed sample between its measurement and the tick."""
        if not (self._initialized and a_ok and self._accel.plausible):
            return 0.0
        return a_m - float(self.kf.x[1, 0])

    def _read_inputs(self, u: TickInputs) -> tuple:
        """(ω of each wheel, which are finite, a_x, a_x finite, ψ̇, road-wheel angle δ); an
        ``|a_x|`` beyond ``accel_max_mps2`` (a sensor stuck at full scale) is not a measurement."""
        isf, get = _isfinite, u.get
        omega = [get(r) for r in _WHEEL_SPEED_ROLES]
        w_ok = [w is not None and isf(w) for w in omega]
        a_m = get("accel_x")
        a_ok = a_m is not None and isf(a_m)
        self._accel_in_range = not (a_ok and abs(a_m) > self.opt["accel_max_mps2"])
        if not self._accel_in_range:
            a_m, a_ok = math.nan, False
        psi_dot = get("yaw_rate", 0.0)
        delta = get("steering_wheel_angle", 0.0) / self.vc.i_s
        return omega, w_ok, a_m, a_ok, psi_dot, delta

    def _axles_disagree(self, t: float, z: list[float]) -> bool:
        """The axles disagree (one drives, the other brakes: the Paper C excitation, or a
        split-μ surface): neither is a reference until they agree again."""
        o = self.opt
        zf = [z[i] for i in (0, 1) if _isfinite(z[i])]
        zr = [z[i] for i in (2, 3) if _isfinite(z[i])]
        if not (zf and zr):
            return False
        split = abs(sum(zf) / len(zf) - sum(zr) / len(zr))
        if split > o["axle_split_mps"] + o["axle_split_rel"] * abs(float(self.kf.x[0, 0])):
            self._axle_split_t = t
            return True
        return t - self._axle_split_t < o["axle_split_hold_s"]

    def _start(self, z: list[float]) -> bool:
        """Start the filter at the median of the wheels' ground speeds (at least two)."""
        vals = [z[i] for i in range(4) if _isfinite(z[i])]
        if len(vals) < 2:
            return False
        self.kf.x[0, 0] = float(np.median(vals)) * (1.0 + float(self.kf.x[2, 0]))
        set_variance(self.kf.P, 0, 0.5 ** 2)
        self._initialized = True
        return True

    def _predict(self, dt: float, gap: bool, a_m: float, a_ok: bool) -> None:
        """The process equation ``v_x[k+1] = v_x[k] + (a_x[k] − β[k]) Δt``, β a random walk, a_x
        the accelerometer's reading less the body pitch's share (``pitch_gradient_rad_per_g``);
        without a plausible a_x the filter coasts (a_x taken as β, with a large noise); across a
        gap in the clock the covariance grows instead."""
        kf, o = self.kf, self.opt
        if gap:
            kf.P += _GAP_Q
            dt = 0.0
        if dt > 0.0:
            acc_ok = a_ok and self._accel.plausible
            beta = float(kf.x[1, 0])
            if acc_ok:
                # the body pitches with the acceleration: the accelerometer reads (1 + K) of it
                k = o["pitch_gradient_rad_per_g"]
                a_in = beta + (a_m - beta) / (1.0 + k)
                sa = math.hypot(o["accel_noise_std_mps2"],
                                o["pitch_gradient_std_rad_per_g"] * (a_m - beta))
            else:
                a_in, sa = beta, 3.0
            qb = o["bias_random_walk_mps2_per_sqrt_s"] ** 2 * dt
            # the arrays are reused: the filter reads F, Q, B and u, it keeps none of them
            F, Q, B, u_in = self._pred
            F[0, 1] = -dt
            Q[0, 0] = (sa * dt) ** 2
            Q[1, 1] = qb
            Q[2, 2] = o["wheel_radius_random_walk_per_sqrt_s"] ** 2 * dt
            f_e = math.exp(-dt / o["slip_error_time_constant_s"])
            F[3, 3] = f_e
            Q[3, 3] = self._slip_rel ** 2 * (1.0 - f_e * f_e)   # first order, stationary σ_e²
            B[0, 0] = dt
            u_in[0, 0] = a_in
            kf.predict(F, Q, B, u_in)

    def _zero_velocity_updates(self, t: float, zero: bool, still: bool, v_hat: float,
                               a_m: float, a_ok: bool) -> bool:
        """Zero wheels: the constraint ``0 ≤ v_x ≤ v_floor``; a standstill: ``v_x = 0``, and its
        a_x samples for the accelerometer offset b (fused when it ends). Returns whether this is a
        standstill."""
        kf, st, o = self.kf, self._still, self.opt
        if still and v_hat > o["standstill_max_speed_mps"] and \
                t - st.zero_since < o["standstill_creep_s"]:
            still = False     # perhaps creeping below the sensors' cut-off: not yet a stop
        if zero and not still:
            # below the sensors' floor but perhaps moving: the constraint 0 <= v <= v_floor
            vf = self.opt["wheel_speed_floor_mps"]
            if v_hat > vf or v_hat < 0.0:
                kf.update(np.array([[min(max(v_hat, 0.0), vf)]]), _R_FLOOR, _H_V)
            set_variance(kf.P, 0, min(float(kf.P[0, 0]), (0.5 * vf) ** 2))
            self._last_accept_t = t
            self._gate.reset()
        if still:
            kf.update(np.array([[0.0]]), _R_STILL, _H_V)
            # zero wheels and a quiet accelerometer are a stop or a creep below the sensors'
            # cut-off: v_x is 0 within the standstill's own uncertainty, not within noise
            if float(kf.P[0, 0]) < o["standstill_std_mps"] ** 2:
                set_variance(kf.P, 0, o["standstill_std_mps"] ** 2)
            self._last_accept_t = t
            st.sample(t, a_m, a_ok)
        if not still:
            self._close_stop()
        return still

    def _wheel_updates(self, t: float, z: list[float], r_var: list[float], v_hat: float) -> int:
        """The wheel measurement equation, one update with every wheel that passes the
        innovation gate (with hysteresis); none passing, re-anchor on wheels that agree.
        Returns the number of wheels used."""
        kf, o = self.kf, self.opt
        eps, P = float(kf.x[2, 0]), kf.P
        # the wheels see v_x (1 − ε) (1 + e): the gate compares them with that, at its variance
        z_hat = v_hat * (1.0 - eps)
        h = _wheel_H(1, v_hat)
        p_z = float((h @ P @ h.T)[0, 0])
        zs, Rs = self._gate.passing(t, z, r_var, z_hat, p_z, o)
        n_used = len(zs)
        if zs:
            self._last_wheel_t = t
            kf.update(np.array(zs), np.diag(Rs), _wheel_H(n_used, v_hat))
            self._last_accept_t = t
            self._consensus_since = math.nan
        else:
            self._recover_from_wheels(t, z, r_var)
        return n_used

    def _gps_update(self, t: float, u: TickInputs) -> None:
        """GPS speed (new fixes only): ``v_gps(t − τ) = v_x(t − τ) + noise``, the fix compared
        with the estimate of its time and applied now; a fix beyond 5σ is rejected, the third
        in a row re-anchors the filter if no wheel speed was taken for a second."""
        kf, o, gps = self.kf, self.opt, self._gps
        g_age = u.age("gps_speed")
        v_gps = u.get("gps_speed")
        gps_ok = v_gps is not None and _isfinite(v_gps)
        gps.hist.append((t, float(kf.x[0, 0])))
        while gps.hist and t - gps.hist[0][0] > 2.0:
            gps.hist.popleft()
        if gps_ok and g_age < gps.prev_age and g_age < 0.5:
            # the fix is age + latency old: compare it with the estimate of then, applied now
            t_meas = t - g_age - o["gps_latency_s"]
            v_then = next((v for (tt, v) in reversed(gps.hist) if tt <= t_meas + 1e-9), None)
            if v_then is not None:
                v_gps = v_gps + (float(kf.x[0, 0]) - v_then)
            v_hat = float(kf.x[0, 0])
            Rg = o["gps_speed_std_mps"] ** 2
            S = float(kf.P[0, 0]) + Rg
            nu = v_gps - v_hat
            # the third fix in a row beyond 5σ re-anchors the filter — unless the wheels are
            # being taken all along: then the filter has not lost track, the GPS is wrong
            lost = gps.rejects >= 2 and t - self._last_wheel_t > 1.0
            if nu * nu <= 25.0 * S or lost:
                # a fix the filter agrees with teaches ε too; a re-anchor moves v_x alone
                reanchor = lost and nu * nu > 25.0 * S
                if reanchor:
                    kf.P[0, 0] += nu * nu
                kf.update(np.array([[v_gps]]), np.array([[Rg]]), _H_V, 2 if reanchor else 3)
                gps.rejects = 0
                gps.last_t = t
            else:
                gps.rejects += 1
        gps.prev_age = g_age if v_gps is not None and _isfinite(v_gps) else math.inf

    def _recover_from_wheels(self, t: float, z: list[float], r_var: list[float]) -> None:
        """No wheel accepted: re-anchor on wheels that agree across both axles for 0.3 s."""
        if t - self._last_accept_t < 0.5 or t - self._gps.last_t < 3.0:
            return
        front = [z[i] for i in (0, 1) if finite(z[i])]
        rear = [z[i] for i in (2, 3) if finite(z[i])]
        vals = front + rear
        if not front or not rear or len(vals) < 2:
            self._consensus_since = math.nan
            return
        spread = max(vals) - min(vals)
        med = float(np.median(vals))
        if spread <= self.opt["gate_min_mps"] + 2 * self.opt["gate_rel"] * abs(med):
            if not finite(self._consensus_since):
                self._consensus_since = t
            elif t - self._consensus_since >= 0.3:
                v_new = med * (1.0 + float(self.kf.x[2, 0]))
                nu = v_new - float(self.kf.x[0, 0])
                P = self.kf.P
                self.kf.x[0, 0] = v_new
                P[:] = np.diag(np.diag(P))
                P[0, 0] = max(float(P[0, 0]), 0.3 ** 2)
                P[1, 1] = max(float(P[1, 1]), min(1.0, (nu / 1.0) ** 2))
                self._gate.reset()
                self._last_accept_t = t
                self._consensus_since = math.nan
        else:
            self._consensus_since = math.nan

    # ---- the accelerometer offset b, learnt at stops --------------------------------------
    def _close_stop(self) -> None:
        """End of a standstill: fuse its mean a_x as one sample of the offset b."""
        fused = self._still.fused(self.offset, self.offset_var, self.vc.g, self.opt)
        if fused is not None:
            if fused[0]:
                self.offset, self.offset_var = fused[1], fused[2]
                self.offset_stops += 1
            else:
                self.offset_rejected_stops += 1
        self._still.end()

    def _offset_now(self) -> tuple[float, float]:
        """Offset including the current stop (not yet closed)."""
        fused = self._still.fused(self.offset, self.offset_var, self.vc.g, self.opt)
        if fused is None:
            return self.offset, self.offset_var
        return fused[1], fused[2]

    # ---------------------------------------------------------------------------------------
    def _outputs(self, t, u, z, omega, wdot, delta, psi_dot, still, ok, w_ok) -> list[Estimate]:
        src, o, vc = self.name, self.opt, self.vc
        isf, nan = _isfinite, math.nan
        (v,), (beta,), (eps,), _ = self.kf.x.tolist()
        (p00, _, p02, _), (_, p11, _, _), (_, _, p22, _), _ = self.kf.P.tolist()
        sv = math.sqrt(max(p00, 0.0))      # the scale's and the slip model's uncertainty are in it
        v_ok = ok and sv <= o["valid_std_mps"]
        out = [estimate("vx_mps", v, sv, v_ok, t, src)]
        frozen, jumped = self._wheels.frozen, self._wheels.jumped
        slips = v_ok and abs(v) >= 1.0
        if slips:
            R, half_s, cos_delta, ws_std = vc.R * (1.0 + eps), vc.S / 2, math.cos(delta), o["wheel_speed_std_mps"]
        for i in range(4):
            s, ss, sok = nan, nan, False
            if slips and w_ok[i] and not frozen[i] and not jumped[i]:
                v_w = omega[i] * R * (cos_delta if i < 2 else 1.0) \
                    + (half_s if i in (0, 2) else -half_s) * psi_dot
                v_i = v - self._v_dot * sample_age(u, i, o, omega[i])[0]   # v_x when ω_i was measured
                s = (v_w - v_i) / abs(v_i)
                # v_w and v_x share ε: the std of v_w − v_x, with v_w ∝ 1 + ε
                ss = math.hypot(_std_less_scaled(p00, p02, p22, v_w) / abs(v), ws_std / abs(v))
                sok = True
            out.append(estimate(_SLIP_NAMES[i], s, ss, sok, t, src))
        a_fallback = (u.get("accel_x") - beta) / vc.R if self._accel_in_range else nan
        fallback_ok = isf(a_fallback)
        for i in range(4):
            wd, sd = wdot[i], 1.0
            valid = isf(wd)
            if not valid and fallback_ok:   # frozen/missing wheel: use the vehicle's
                wd, valid, sd = a_fallback, ok, 5.0
            out.append(estimate(_WHEEL_ACCEL_NAMES[i], wd, sd, valid, t, src))
        b, bvar = self._offset_now()
        out.append(estimate("accel_offset_x_mps2", b, math.sqrt(bvar), True, t, src))
        sb = math.sqrt(max(p11 + bvar, 0.0))
        arg = max(-1.0, min(1.0, (beta - b) / vc.g))
        out.append(estimate("road_grade_rad", math.asin(arg), sb / vc.g, v_ok and not still, t, src))
        out.append(estimate("accel_bias_x_mps2", beta, math.sqrt(max(p11, 0.0)), v_ok, t, src))
        out.append(estimate("wheel_radius_scale", 1.0 + eps, math.sqrt(max(p22, 0.0)), v_ok, t, src))
        # v_x in the wheels' frame (what free-rolling wheels read at the nominal radius): its std
        # leaves out the scale the wheels share, so slips measured against it do not carry it
        out.append(estimate("vx_wheel_frame_mps", v / (1.0 + eps),
                            _std_less_scaled(p00, p02, p22, v) / (1.0 + eps), v_ok, t, src))
        out.append(estimate("pitch_gradient_rad_per_g", o["pitch_gradient_rad_per_g"],
                            o["pitch_gradient_std_rad_per_g"], True, t, src))
        out.append(estimate("roll_gradient_rad_per_g", o["roll_gradient_rad_per_g"],
                            o["roll_gradient_std_rad_per_g"], True, t, src))
        out.append(estimate("standstill", 1.0 if still else 0.0, 0.0, ok, t, src))
        acc = self._accel
        out.append(estimate("accel_x_plausible",
                            1.0 if acc.plausible and self._accel_in_range else 0.0, 0.0,
                            True, t, src))
        out.append(estimate("accel_x_slope", acc.slope, nan, isf(acc.slope), t, src))
        self._last = out
        return out

    # ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        self._close_stop()
        return {"accel_offset_x_mps2": self.offset, "accel_offset_x_var": self.offset_var,
                "stops": self.offset_stops, "wheel_radius_scale": 1.0 + float(self.kf.x[2, 0]),
                "wheel_radius_scale_var": float(self.kf.P[2, 2])}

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
        self.offset_stops = stops
        self.kf.x[1, 0] = b
        self.kf.P[1, 1] = var + 0.05 ** 2   # the grade where we start is unknown
        scale, s_var = state.get("wheel_radius_scale"), state.get("wheel_radius_scale_var")
        try:
            scale, s_var = float(scale), float(s_var)
        except (TypeError, ValueError):
            return True      # a state without the scale keeps the prior
        prior = self.opt["wheel_radius_rel_std"] ** 2
        if finite(scale, s_var) and abs(scale - 1.0) < 0.1 and 0.0 < s_var <= prior:
            # tyres may have been changed or re-inflated since: the learnt value, a bit wider
            self.kf.x[2, 0] = scale - 1.0
            self.kf.P[2, 2] = min(s_var + 0.002 ** 2, prior)
        return True

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in getattr(self, "_last", [])
                if e.name in ("vx_mps", "accel_offset_x_mps2", "wheel_radius_scale")}
