"""Longitudinal velocity v_x, wheel slip ratios, accelerometer offset and road grade.

A Kalman filter (filterpy) with state ``x = [v_x, β]``: ``v_x`` the longitudinal velocity (m/s)
and ``β`` the bias of the longitudinal accelerometer (m/s²) — its offset and mounting pitch plus
the gravity component of the road grade, ``β = b + g sin θ``. The measured specific force ``a_x``
drives the prediction, the wheel speeds and GPS speed correct it::

    v_x[k+1] = v_x[k] + (a_x[k] - β[k]) Δt           (process; β a random walk)
    ω_i R cos δ_i ± ψ̇ S/2 = v_x (1 + s_i) + noise    (each wheel i, s_i its slip ratio)
    v_gps(t - τ) = v_x(t - τ) + noise                (1 Hz, with dropouts; latency τ)

Wheel-speed sensors read zero below about 0.3 m/s: all-zero wheels only bound ``0 ≤ v_x ≤ 0.3``
until the accelerometer is quiet too, then a standstill pins ``v_x = 0``.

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
``accel_offset_x_mps2`` (the accelerometer offset learnt at standstill: each stop's mean a_x is a
sample of ``b + g sin θ_stop``, fused assuming stops are level within ``standstill_grade_std_rad``;
a stop beyond 3σ of the estimate is taken to be on a slope and not used; persisted), ``road_grade_rad`` (``asin((β - b)/g)``), ``standstill`` (0/1).
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Mapping

import numpy as np
from filterpy.kalman import KalmanFilter

from .base import Estimate, Estimator, TickInputs
from ._common import (WHEELS, LowPassDerivative, VehicleConstants, estimate, finite, motor_torque,
                      options)

DEFAULTS = {
    "wheel_speed_std_mps": 0.05,       # wheel-speed noise incl. quantization, m/s
    "gps_speed_std_mps": 0.08,
    "accel_noise_std_mps2": 0.15,      # white noise on a_x driving the prediction
    "bias_random_walk_mps2_per_sqrt_s": 0.02,  # β drift (grade changes), m/s²/√s
    "slip_stiffness_per_load": 18.0,   # C_x / F_z, 1/unit slip, for the expected-slip correction
    "slip_compensation_uncertainty": 0.5,  # relative uncertainty of that correction
    "brake_slip_uncertainty": 0.8,     # ... when braking (surface and brake split unknown)
    "brake_slip_per_bar": 0.0004,      # unknown braking slip per bar of brake pressure (-)
    "max_wheel_slip_uncertainty": 0.015,  # a wheel with more unknown slip is not used
    "wheel_radius_rel_std": 0.001,     # common-mode error of the rolling radius (-)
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
    "wheel_speed_floor_mps": 0.3,      # wheel-speed sensors read 0 below this
    "gps_latency_s": 0.15,             # fix time to frame time
    "standstill_grade_std_rad": 0.003, # assumed grade spread at stops (offset learning)
    "offset_prior_std_mps2": 0.1,      # offset + mounting pitch of a production IMU
    "offset_gate_sigma": 2.5,          # a stop this far off is on a slope: not used
    "valid_std_mps": 0.5,
}


def set_variance(P: np.ndarray, i: int, var: float) -> None:
    """Set the variance of state ``i`` in the 2×2 covariance ``P`` in place, scaling its
    covariances with it (the correlation stays), so that ``P`` stays positive semi-definite —
    writing only the diagonal element can make it indefinite, and then a later update yields a
    negative variance."""
    var = max(float(var), 1e-12)
    old = float(P[i, i])
    if old > 0.0 and math.isfinite(old):
        s = math.sqrt(var / old)
        P[i, :] *= s
        P[:, i] *= s
        P[i, i] = var
    else:
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = var


def keep_psd(P: np.ndarray, floor: float = 1e-12) -> None:
    """Symmetrize the 2×2 covariance ``P`` in place, floor its variances and bound its covariance
    by the Cauchy–Schwarz limit, so that it is positive semi-definite after any sequence of
    updates and ad-hoc resets."""
    p01 = 0.5 * (float(P[0, 1]) + float(P[1, 0]))
    p00 = float(P[0, 0]) if math.isfinite(P[0, 0]) and P[0, 0] > floor else floor
    p11 = float(P[1, 1]) if math.isfinite(P[1, 1]) and P[1, 1] > floor else floor
    lim = 0.999 * math.sqrt(p00 * p11)
    p01 = min(max(p01, -lim), lim) if math.isfinite(p01) else 0.0
    P[0, 0], P[1, 1] = p00, p11
    P[0, 1] = P[1, 0] = p01


class VelocityEstimator(Estimator):
    name = "velocity"
    inputs = tuple(f"wheel_speed_{w}" for w in WHEELS) + ("accel_x",)
    optional_inputs = ("gps_speed", "yaw_rate", "steering_wheel_angle", "em_torque_front",
                       "em_torque_rear", "brake_pressure_fl", "brake_pressure_fr",
                       "brake_pressure_rl", "brake_pressure_rr", "brake_pressure", "abs_active")
    optional_inputs += ("ice_torque",)  # mapped: the drive torque is unknown (motor_torque)

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "velocity", DEFAULTS)
        self.opt.update(overrides)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.zeros((2, 1))
        kf.P = np.diag([100.0, self.opt["offset_prior_std_mps2"] ** 2 + 0.05 ** 2])
        self.kf = kf
        self._initialized = False
        self._t_prev = math.nan
        self._bad = [False] * 4          # wheel rejected (hysteresis)
        self._good_since = [0.0] * 4
        self._last_accept_t = -math.inf
        self._last_raw = [math.nan] * 4
        self._unchanged_since = [math.nan] * 4
        self._changed_t = [math.nan] * 4
        self._frozen = [False] * 4
        self._jumped = [False] * 4        # implausible step seen; cleared when it agrees again
        self._t_raw = [math.nan] * 4
        self._accel_in_range = True
        self._dw = [LowPassDerivative(0.04) for _ in WHEELS]
        self._gps_prev_age = math.inf
        self._hist: deque = deque()
        self._axle_split_t = -math.inf
        self.accel_plausible = True
        self.accel_slope = math.nan
        self._dirty_t = -math.inf
        self._acc_stats = {"x": 0.0, "y": 0.0, "xx": 0.0, "xy": 0.0, "n": 0.0}
        self._wheel_dv = LowPassDerivative(0.3)
        self._a_lp = math.nan
        self._t_a = math.nan
        self._zero_since = math.nan
        self._gps_rejects = 0
        self._last_gps_t = -math.inf
        self._consensus_since = math.nan
        # standstill and the accelerometer offset b (persisted)
        self._still_since = math.nan
        self._still_sum = 0.0
        self._still_n = 0
        self._still_buf: deque = deque()
        self.offset = 0.0
        self.offset_var = self.opt["offset_prior_std_mps2"] ** 2
        self.offset_stops = 0
        self.offset_rejected_stops = 0
        static_front = self.vc.m * self.vc.g * (self.vc.L - self.vc.l_f) / self.vc.L
        self._fz_nom = [static_front / 2] * 2 + [(self.vc.m * self.vc.g - static_front) / 2] * 2

    # ---------------------------------------------------------------------------------------
    def _wheel_torques(self, u: TickInputs) -> list[float]:
        tf = motor_torque(u, "em_torque_front") * self.vc.i_f / 2.0
        tr = motor_torque(u, "em_torque_rear") * self.vc.i_r / 2.0
        return [tf, tf, tr, tr]

    def _pressures(self, u: TickInputs) -> list[float]:
        common = u.get("brake_pressure", 0.0)
        return [u.get(f"brake_pressure_{w}", common) for w in WHEELS]

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        o, vc, kf = self.opt, self.vc, self.kf
        dt = t - self._t_prev if finite(self._t_prev) else 0.0
        gap = not (0.0 < dt <= 0.25)
        self._t_prev = t
        omega = [u.get(f"wheel_speed_{w}") for w in WHEELS]
        a_m = u.get("accel_x")
        # beyond what any tyre force gives (a sensor stuck at full scale): not a measurement
        self._accel_in_range = not (finite(a_m) and abs(a_m) > o["accel_max_mps2"])
        if not self._accel_in_range:
            a_m = math.nan
        psi_dot = u.get("yaw_rate", 0.0)
        delta = u.get("steering_wheel_angle", 0.0) / vc.i_s
        # frozen sensors: value unchanged while at least two other wheels moved
        for i in range(4):
            w = omega[i]
            if not finite(w):
                self._last_raw[i] = math.nan
                continue
            if w != self._last_raw[i]:
                h = t - self._t_raw[i]
                if finite(self._last_raw[i], h) and 0.0 < h <= 0.25 and \
                        abs(w - self._last_raw[i]) * vc.R / h > o["wheel_jump_mps2"]:
                    self._jumped[i] = True
                self._changed_t[i] = t
                self._t_raw[i] = t
                self._frozen[i] = False
            self._last_raw[i] = w
        for i in range(4):
            others = sum(1 for j in range(4) if j != i and finite(self._changed_t[j])
                         and t - self._changed_t[j] < 0.1)
            # a wheel at exactly 0 while the others turn is a locked wheel (plausible for a
            # moment); held at 0 for long, or held at any other value, it is a failed sensor
            hold = o["frozen_zero_s"] if finite(omega[i]) and abs(omega[i]) < 1e-9 else o["frozen_s"]
            if finite(omega[i]) and finite(self._changed_t[i]) and t - self._changed_t[i] > hold \
                    and others >= 2:
                self._frozen[i] = True
        if any(self._jumped) and self._initialized:
            # a wheel that jumped is back when its ground speed agrees with the estimate again
            v_now = float(kf.x[0, 0])
            for i in range(4):
                if self._jumped[i] and finite(omega[i]) and \
                        abs(omega[i] * vc.R - v_now) <= max(1.0, 0.2 * abs(v_now)):
                    self._jumped[i] = False
        usable = [finite(omega[i]) and not self._frozen[i] and not self._jumped[i] for i in range(4)]
        # wheel angular accelerations (eq. 3.32's ω̇_i)
        wdot = [self._dw[i].update(t, omega[i]) if usable[i] else math.nan for i in range(4)]

        # ground speed seen by each wheel, compensated for yaw, steer and expected slip
        torques = self._wheel_torques(u)
        press = self._pressures(u)
        half_s = vc.S / 2.0
        z, r_var = [math.nan] * 4, [math.inf] * 4
        for i in range(4):
            if not usable[i]:
                continue
            v_w = omega[i] * vc.R
            if i < 2:
                v_w *= math.cos(delta)
            v_w += (half_s if i in (0, 2) else -half_s) * psi_dot   # left wheels run slower
            p_bar = max(0.0, press[i]) / 1e5 if finite(press[i]) else 0.0
            if p_bar > 0.5 and finite(a_m):
                # friction braking: unknown split, assume force by load: F_x/F_z ≈ a_x/g
                s_exp = (a_m - self.offset) / (vc.g * o["slip_stiffness_per_load"])
                s_unc = o["brake_slip_uncertainty"] * abs(s_exp)
            elif finite(torques[i]):
                s_exp = (torques[i] / vc.R) / (o["slip_stiffness_per_load"] * self._fz_nom[i])
                s_unc = o["slip_compensation_uncertainty"] * abs(s_exp)
            else:    # the motor's torque is unknown just now: no correction, a moderate doubt
                s_exp, s_unc = 0.0, 0.5 * o["max_wheel_slip_uncertainty"]
            s_exp = max(-0.2, min(0.2, s_exp))
            v_corr = v_w / (1.0 + s_exp)
            # relative uncertainty of the wheel as a speed reference: the slip we cannot predict
            sd_rel = math.hypot(s_unc, o["brake_slip_per_bar"] * p_bar)
            if sd_rel > o["max_wheel_slip_uncertainty"]:
                continue   # too much unknown slip: not a reference now (excitation, hard braking)
            # the slip-model error is common to the wheels: it must not average out over them
            sd = math.sqrt(o["wheel_speed_std_mps"] ** 2 + 4.0 * (sd_rel * v_corr) ** 2)
            z[i], r_var[i] = v_corr, sd * sd

        # the axles disagree (one drives, the other brakes: the Paper C excitation, or a
        # split-μ surface): neither is a reference until they agree again
        zf = [z[i] for i in (0, 1) if finite(z[i])]
        zr = [z[i] for i in (2, 3) if finite(z[i])]
        if zf and zr and self._initialized:
            split = abs(sum(zf) / len(zf) - sum(zr) / len(zr))
            if split > o["axle_split_mps"] + o["axle_split_rel"] * abs(float(kf.x[0, 0])):
                z, r_var = [math.nan] * 4, [math.inf] * 4
                self._axle_split_t = t
            elif t - self._axle_split_t < o["axle_split_hold_s"]:
                z, r_var = [math.nan] * 4, [math.inf] * 4
        # all usable wheels (at least two) read zero: the car is slower than the sensors' floor
        n_use = sum(usable)
        zero = n_use >= 2 and all(abs(omega[i]) < o["standstill_speed_radps"]
                                  for i in range(4) if usable[i])
        # standstill: zero wheels and no acceleration for a while (a launch starts before the
        # wheel-speed sensors see anything)
        quiet = finite(a_m) and abs(a_m - self.offset) < o["standstill_max_accel_mps2"]
        if zero and quiet:
            if not finite(self._zero_since):
                self._zero_since = t
        else:
            self._zero_since = math.nan
        still = zero and finite(self._zero_since) and t - self._zero_since >= o["standstill_confirm_s"]

        if not self._initialized:
            vals = [z[i] for i in range(4) if finite(z[i])]
            if len(vals) >= 2:
                kf.x[0, 0] = float(np.median(vals))
                set_variance(kf.P, 0, 0.5 ** 2)
                self._initialized = True
            else:
                return self._outputs(t, u, z, omega, wdot, delta, psi_dot, still, False)

        # ---- predict -------------------------------------------------------------------------
        if gap:
            kf.P = kf.P + np.diag([1.0, 0.01])
            dt = 0.0
        if dt > 0.0:
            acc_ok = finite(a_m) and self.accel_plausible
            a_in = a_m if acc_ok else float(kf.x[1, 0])
            sa = o["accel_noise_std_mps2"] if acc_ok else 3.0
            qb = o["bias_random_walk_mps2_per_sqrt_s"] ** 2 * dt
            F = np.array([[1.0, -dt], [0.0, 1.0]])
            Q = np.array([[(sa * dt) ** 2, 0.0], [0.0, qb]])
            kf.predict(u=np.array([[a_in]]), B=np.array([[dt], [0.0]]), F=F, Q=Q)

        # ---- standstill: zero-velocity update, and learn the accelerometer offset ----------
        v_hat = float(kf.x[0, 0])
        if zero and not still:
            # below the sensors' floor but perhaps moving: the constraint 0 <= v <= v_floor
            vf = o["wheel_speed_floor_mps"]
            if v_hat > vf or v_hat < 0.0:
                kf.update(np.array([[min(max(v_hat, 0.0), vf)]]), R=np.array([[0.02 ** 2]]),
                          H=np.array([[1.0, 0.0]]))
            set_variance(kf.P, 0, min(float(kf.P[0, 0]), (0.5 * vf) ** 2))
            self._last_accept_t = t
            self._bad = [False] * 4
        if still:
            kf.update(np.array([[0.0]]), R=np.array([[0.01 ** 2]]), H=np.array([[1.0, 0.0]]))
            self._last_accept_t = t
            if not finite(self._still_since):
                self._still_since, self._still_sum, self._still_n = t, 0.0, 0
                self._still_buf.clear()
            elif t - self._still_since > 1.0 and finite(a_m):
                # a sample counts only 0.5 s later: the launch starts before the wheels turn
                self._still_buf.append((t, a_m))
                while self._still_buf and t - self._still_buf[0][0] > 0.5:
                    self._still_sum += self._still_buf.popleft()[1]
                    self._still_n += 1
        if not still:
            self._close_stop()
        zs_used: list = []
        if not zero:
            # ---- wheel updates with an innovation gate and hysteresis -----------------------
            Hs, zs, Rs = [], [], []
            P00 = float(kf.P[0, 0])
            for i in range(4):
                if not finite(z[i]):
                    continue
                nu = z[i] - v_hat
                S = P00 + r_var[i]
                gate = max(o["gate_sigma"] * math.sqrt(max(S, 0.0)), o["gate_min_mps"] + o["gate_rel"] * abs(v_hat))
                if abs(nu) <= gate:
                    if self._bad[i]:
                        if abs(nu) <= 0.5 * gate and t - self._good_since[i] >= 0.3:
                            self._bad[i] = False
                        elif abs(nu) > 0.5 * gate:
                            self._good_since[i] = t
                else:
                    self._bad[i] = True
                    self._good_since[i] = t
                if not self._bad[i]:
                    Hs.append([1.0, 0.0])
                    zs.append([z[i]])
                    Rs.append(r_var[i])
            zs_used = zs
            if zs:
                kf.update(np.array(zs), R=np.diag(Rs), H=np.array(Hs))
                self._last_accept_t = t
                self._consensus_since = math.nan
            else:
                self._recover_from_wheels(t, z, r_var)

        # ---- is a_x the derivative of the wheel speeds? (only while all wheels are clean
        # references: a spinning or braked wheel's dv/dt is not the car's)
        clean = (not zero and n_use >= 2 and len(zs_used) == n_use)
        if not clean:
            self._dirty_t = t
        self._check_accel(t, a_m, z if t - self._dirty_t >= 1.0 else [math.nan] * 4, zero)

        # ---- GPS speed (new samples only) ---------------------------------------------------
        g_age = u.age("gps_speed")
        v_gps = u.get("gps_speed")
        self._hist.append((t, float(kf.x[0, 0])))
        while self._hist and t - self._hist[0][0] > 2.0:
            self._hist.popleft()
        if finite(v_gps) and g_age < self._gps_prev_age and g_age < 0.5:
            # the fix is age + latency old: compare it with the estimate of then, applied now
            t_meas = t - g_age - o["gps_latency_s"]
            v_then = next((v for (tt, v) in reversed(self._hist) if tt <= t_meas + 1e-9), None)
            if v_then is not None:
                v_gps = v_gps + (float(kf.x[0, 0]) - v_then)
            v_hat = float(kf.x[0, 0])
            Rg = o["gps_speed_std_mps"] ** 2
            S = float(kf.P[0, 0]) + Rg
            nu = v_gps - v_hat
            if nu * nu <= 25.0 * S or self._gps_rejects >= 2:
                if self._gps_rejects >= 2 and nu * nu > 25.0 * S:
                    kf.P[0, 0] += nu * nu   # the filter had lost track: re-anchor on GPS
                kf.update(np.array([[v_gps]]), R=np.array([[Rg]]), H=np.array([[1.0, 0.0]]))
                self._gps_rejects = 0
                self._last_gps_t = t
            else:
                self._gps_rejects += 1
        self._gps_prev_age = g_age if finite(v_gps) else math.inf
        keep_psd(kf.P)
        return self._outputs(t, u, z, omega, wdot, delta, psi_dot, still, True)

    def _check_accel(self, t: float, a_m: float, z: list[float], zero: bool) -> None:
        """Is a_x the derivative of the wheel speeds? (a wrong sign or scale in the config, a
        dead sensor): an exponentially weighted regression of a_x on the wheels' dv/dt."""
        vals = [v for v in z if finite(v)]
        dv = self._wheel_dv.update(t, sum(vals) / len(vals)) if len(vals) >= 2 and not zero else \
            self._wheel_dv.update(t, math.nan)
        if not finite(a_m):
            self._a_lp = math.nan
            return
        h = t - self._t_a if finite(self._t_a) else math.nan
        if not finite(self._a_lp) or not (finite(h) and 0 < h <= 0.25):
            self._a_lp = a_m
            h = 0.01
        else:
            self._a_lp += h / (self._wheel_dv.tau + h) * (a_m - self._a_lp)
        self._t_a = t
        if not finite(dv):
            return
        w = min(1.0, h / self.opt["accel_check_time_constant_s"])
        st = self._acc_stats
        for k, val in (("x", dv), ("y", self._a_lp), ("xx", dv * dv), ("xy", dv * self._a_lp)):
            st[k] = (1 - w) * st[k] + w * val
        st["n"] = (1 - w) * st["n"] + w
        if st["n"] < 0.3:
            return
        mx, my = st["x"] / st["n"], st["y"] / st["n"]
        var = st["xx"] / st["n"] - mx * mx
        if var < self.opt["accel_check_min_var"]:
            return
        slope = (st["xy"] / st["n"] - mx * my) / var
        self.accel_slope = slope
        lo, hi = self.opt["accel_check_slope_range"]
        if self.accel_plausible and not (lo <= slope <= hi):
            self.accel_plausible = False
        elif not self.accel_plausible and (lo + 0.1 <= slope <= hi - 0.1):
            self.accel_plausible = True

    def _recover_from_wheels(self, t: float, z: list[float], r_var: list[float]) -> None:
        """No wheel accepted: re-anchor on wheels that agree across both axles for 0.3 s."""
        if t - self._last_accept_t < 0.5 or t - self._last_gps_t < 3.0:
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
                nu = med - float(self.kf.x[0, 0])
                self.kf.x[0, 0] = med
                self.kf.P[0, 0] = max(float(self.kf.P[0, 0]), 0.3 ** 2)
                self.kf.P[1, 1] = max(float(self.kf.P[1, 1]), min(1.0, (nu / 1.0) ** 2))
                self.kf.P[0, 1] = self.kf.P[1, 0] = 0.0
                self._bad = [False] * 4
                self._last_accept_t = t
                self._consensus_since = math.nan
        else:
            self._consensus_since = math.nan

    def _close_stop(self) -> None:
        """End of a standstill: fuse its mean a_x as one sample of the offset b."""
        if finite(self._still_since) and self._still_n >= 50:
            mean = self._still_sum / self._still_n
            r = (self.vc.g * self.opt["standstill_grade_std_rad"]) ** 2 + 0.02 ** 2 / self._still_n
            if (mean - self.offset) ** 2 <= self.opt["offset_gate_sigma"] ** 2 * (self.offset_var + r):
                k = self.offset_var / (self.offset_var + r)
                self.offset += k * (mean - self.offset)
                self.offset_var *= (1.0 - k)
                self.offset_stops += 1
            else:
                self.offset_rejected_stops += 1
        self._still_since, self._still_sum, self._still_n = math.nan, 0.0, 0

    def _offset_now(self) -> tuple[float, float]:
        """Offset including the current stop (not yet closed)."""
        if finite(self._still_since) and self._still_n >= 50:
            mean = self._still_sum / self._still_n
            r = (self.vc.g * self.opt["standstill_grade_std_rad"]) ** 2 + 0.02 ** 2 / self._still_n
            if (mean - self.offset) ** 2 > self.opt["offset_gate_sigma"] ** 2 * (self.offset_var + r):
                return self.offset, self.offset_var
            k = self.offset_var / (self.offset_var + r)
            return self.offset + k * (mean - self.offset), self.offset_var * (1.0 - k)
        return self.offset, self.offset_var

    # ---------------------------------------------------------------------------------------
    def _outputs(self, t, u, z, omega, wdot, delta, psi_dot, still, ok) -> list[Estimate]:
        src = self.name
        v = float(self.kf.x[0, 0])
        # the filter's variance plus the common-mode wheel-radius uncertainty
        sv = math.sqrt(max(float(self.kf.P[0, 0]), 0.0) + (self.opt["wheel_radius_rel_std"] * v) ** 2)
        v_ok = ok and sv <= self.opt["valid_std_mps"]
        out = [estimate("vx_mps", v, sv, v_ok, t, src)]
        vc = self.vc
        for i, w in enumerate(WHEELS):
            s, ss, sok = math.nan, math.nan, False
            if finite(omega[i]) and not self._frozen[i] and not self._jumped[i] and v_ok \
                    and abs(v) >= 1.0:
                v_w = omega[i] * vc.R * (math.cos(delta) if i < 2 else 1.0) \
                    + (vc.S / 2 if i in (0, 2) else -vc.S / 2) * psi_dot
                s = (v_w - v) / abs(v)
                ss = math.hypot(sv * abs(v_w) / (v * v), self.opt["wheel_speed_std_mps"] / abs(v))
                sok = True
            out.append(estimate(f"slip_{w}", s, ss, sok, t, src))
        a_fallback = (u.get("accel_x") - float(self.kf.x[1, 0])) / vc.R if self._accel_in_range \
            else math.nan
        for i, w in enumerate(WHEELS):
            wd, sd = wdot[i], 1.0
            valid = finite(wd)
            if not valid and finite(a_fallback):   # frozen/missing wheel: use the vehicle's
                wd, valid, sd = a_fallback, ok, 5.0
            out.append(estimate(f"wheel_accel_{w}_radps2", wd, sd, valid, t, src))
        b, bvar = self._offset_now()
        out.append(estimate("accel_offset_x_mps2", b, math.sqrt(bvar), True, t, src))
        beta = float(self.kf.x[1, 0])
        sb = math.sqrt(max(float(self.kf.P[1, 1]) + bvar, 0.0))
        arg = max(-1.0, min(1.0, (beta - b) / vc.g))
        out.append(estimate("road_grade_rad", math.asin(arg), sb / vc.g, v_ok and not still, t, src))
        out.append(estimate("accel_bias_x_mps2", beta, math.sqrt(max(float(self.kf.P[1, 1]), 0.0)),
                            v_ok, t, src))
        out.append(estimate("standstill", 1.0 if still else 0.0, 0.0, ok, t, src))
        out.append(estimate("accel_x_plausible",
                            1.0 if self.accel_plausible and self._accel_in_range else 0.0, 0.0,
                            True, t, src))
        out.append(estimate("accel_x_slope", self.accel_slope, math.nan,
                            finite(self.accel_slope), t, src))
        self._last = out
        return out

    # ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        self._close_stop()
        return {"accel_offset_x_mps2": self.offset, "accel_offset_x_var": self.offset_var,
                "stops": self.offset_stops}

    def load_state(self, state: Mapping[str, Any]) -> None:
        try:
            b = float(state["accel_offset_x_mps2"])
            var = float(state["accel_offset_x_var"])
        except (KeyError, TypeError, ValueError):
            return
        if finite(b, var) and abs(b) < 2.0 and 0.0 < var < 4.0:
            self.offset, self.offset_var = b, var
            self.offset_stops = int(state.get("stops", 0) or 0)
            self.kf.x[1, 0] = b
            self.kf.P[1, 1] = var + 0.05 ** 2   # the grade where we start is unknown

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in getattr(self, "_last", [])
                if e.name in ("vx_mps", "accel_offset_x_mps2")}
