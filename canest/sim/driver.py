"""The driver and the vehicle's own controllers: speed and path following, torque/brake blending,
ABS and traction control, and the thesis' Paper C active excitation.

The driver sees the true state (a human sees speed and path well enough); what it knows of the
vehicle are the *nominal* config values, not the truth, so its feed-forward is slightly wrong and
its PI loops correct it, as a person's would.

Longitudinal: a force demand F = m_nom (a_ref + k_p e_v + k_i ∫e_v) + F_res,nom(v, θ), allocated to
the motors (front/rear split) when positive; when negative, to regeneration up to a limit and the
friction brakes for the rest (one master-cylinder pressure for all wheels).
Lateral: δ = (L + K_nom v²) κ_ref + k_r (v κ_ref − r) plus a slow band-limited human steering
noise.

Active excitation (thesis §3.6.3, Paper C; §4.3): at constant speed the front-axle propulsion
torque is ramped linearly while the rear axle — its brakes, or its motor regenerating — is
controlled to hold the speed, so the intervention is vehicle-force neutral and the front tyres are
driven into their nonlinear range. The ramp ends when a slip limit, the torque limit or the time
limit is reached; the torque then returns to cruise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .params import G, LoadCase, VehicleParams
from .vehicle import Command, Observation


@dataclass
class Target:
    """What a manoeuvre asks of the driver for the next control period."""

    v: float = 0.0                 # speed target, m/s (the driver rate-limits toward it)
    accel: float = 1.5             # allowed acceleration toward v, m/s²
    decel: float = 2.0             # allowed deceleration toward v, m/s²
    curvature: float = 0.0         # path curvature, 1/m, left positive
    mode: str = "drive"            # drive | coast | hold | hard_brake | full_throttle | excite
    steering_wheel: Optional[float] = None   # fixed steering-wheel angle, rad (overrides path)
    gear: int = 3
    excite_torque: float = 0.0     # front shaft torque during "excite"
    excite_hold: str = "brake"     # rear axle holds the speed with "brake" or "regen"
    load: Optional[LoadCase] = None


@dataclass
class NominalVehicle:
    """What the driver and controllers believe (config values)."""

    mass_kg: float
    wheelbase_m: float
    wheel_radius_m: float
    gear_front: float
    gear_rear: float
    steering_ratio: float
    drag_area_m2: float = 0.7
    rolling_resistance: float = 0.012
    understeer_gradient: float = 0.002    # rad/(m/s²)
    brake_gain_front: float = 2.4e-4      # N·m/Pa
    brake_gain_rear: float = 1.2e-4


class Controllers:
    """Turns a :class:`Target` into a :class:`Command`, every control period ``dt``."""

    def __init__(self, p: VehicleParams, nominal: NominalVehicle, rng: np.random.Generator,
                 dt: float = 0.01, front_share: float = 0.35, regen_max_g: float = 0.18,
                 steering_noise_rad: float = 0.0015):
        self.p, self.nom, self.rng, self.dt = p, nominal, rng, dt
        self.front_share = front_share
        # the VCU knows what its motors can regenerate (at the wheels)
        regen_cap = (p.front.regen_torque_max_nm * nominal.gear_front
                     + p.rear.regen_torque_max_nm * nominal.gear_rear) / nominal.wheel_radius_m
        self.regen_max_force = min(regen_max_g * nominal.mass_kg * G, regen_cap)
        self.v_ref: Optional[float] = None
        self.a_ref = 0.0
        self.jerk_ref = 6.0          # m/s³
        self.e_int = 0.0
        self.force = 0.0
        self.tcs = [1.0, 1.0]        # torque factor per axle
        self.abs = [1.0] * 4         # pressure factor per wheel
        self.hard_p = 0.0
        self.steer_noise = 0.0
        self.steer_noise_std = steering_noise_rad
        self.last_mode = "drive"

    def reset_speed(self, v: float) -> None:
        self.v_ref = v
        self.a_ref = 0.0
        self.e_int = 0.0

    # --- helpers ---------------------------------------------------------------------------
    def _resistance(self, v: float, theta: float) -> float:
        n = self.nom
        return (n.rolling_resistance * n.mass_kg * G * math.cos(theta) * math.tanh(v / 0.5)
                + 0.5 * 1.2 * n.drag_area_m2 * v * abs(v) + n.mass_kg * G * math.sin(theta))

    def _slips(self, o: Observation):
        r = self.nom.wheel_radius_m
        return [o.omega[i] * r - o.v_x for i in range(4)]

    def _tcs(self, o: Observation, enabled=(True, True)) -> bool:
        sv = self._slips(o)
        thr = max(0.08 * abs(o.v_x), 0.8)
        active = False
        for ax in (0, 1):
            if enabled[ax] and max(sv[2 * ax], sv[2 * ax + 1]) > thr:
                self.tcs[ax] *= 0.8
            else:
                self.tcs[ax] = min(1.0, self.tcs[ax] + 0.03)
            active |= self.tcs[ax] < 0.98
        return active

    def _abs(self, o: Observation, enabled=(True, True, True, True)) -> bool:
        sv = self._slips(o)
        thr = max(0.12 * abs(o.v_x), 1.0)
        active = False
        for i in range(4):
            if enabled[i] and o.v_x > 2.0 and -sv[i] > thr:
                self.abs[i] = max(0.1, self.abs[i] * 0.5)
            else:
                self.abs[i] = min(1.0, self.abs[i] + 0.04)
            active |= self.abs[i] < 0.98
        return active

    def _steer(self, o: Observation, tgt: Target) -> float:
        n = self.nom
        # band-limited human steering noise (Ornstein–Uhlenbeck, τ = 1.5 s), at the road wheels
        a = math.exp(-self.dt / 1.5)
        self.steer_noise = a * self.steer_noise + math.sqrt(1 - a * a) * self.steer_noise_std * self.rng.standard_normal()
        if tgt.steering_wheel is not None:
            return tgt.steering_wheel / n.steering_ratio
        v = max(o.v_x, 0.0)
        k = tgt.curvature
        return (n.wheelbase_m + n.understeer_gradient * v * v) * k + 0.08 * (v * k - o.yaw_rate) + (
            self.steer_noise if v > 1.0 else 0.0)

    # --- the control step ----------------------------------------------------------------------
    def command(self, o: Observation, tgt: Target) -> Command:
        n, dt = self.nom, self.dt
        if self.v_ref is None:
            self.reset_speed(o.v_x)
        # speed reference with limited acceleration and jerk (a driver eases in and out)
        dv = tgt.v - self.v_ref
        a_des = min(max(1.5 * dv, -tgt.decel), tgt.accel)
        if tgt.v <= 0.05 and self.v_ref > 0.0:
            a_des = min(a_des, -min(tgt.decel, 1.0))      # finish the stop, don't creep
        jerk = self.jerk_ref * dt
        self.a_ref += min(max(a_des - self.a_ref, -jerk), jerk)
        v_new = self.v_ref + self.a_ref * dt
        if (v_new - tgt.v) * (self.v_ref - tgt.v) < 0.0:  # reached the target
            v_new, self.a_ref = tgt.v, 0.0
        self.v_ref = v_new
        a_ref = self.a_ref
        e = self.v_ref - o.v_x
        c = Command(gear=tgt.gear, delta=self._steer(o, tgt), load=tgt.load)
        rf, gf, gr = n.wheel_radius_m, n.gear_front, n.gear_rear
        if tgt.mode != self.last_mode:
            self.e_int = 0.0 if tgt.mode in ("coast", "hold") else self.e_int
        self.last_mode = tgt.mode
        if tgt.mode == "coast":
            self.force = 0.0
            self.reset_speed(o.v_x)
            return c
        if tgt.mode == "hold":
            self.force = 0.0
            self.reset_speed(0.0)
            c.brake_pressure = [15e5] * 4
            c.brake_pedal = True
            return c
        if tgt.mode == "hard_brake":
            self.hard_p = min(120e5, self.hard_p + 600e5 * dt)
            c.abs_active = self._abs(o)
            c.brake_pressure = [self.hard_p * f for f in self.abs]
            c.brake_pedal = True
            self.reset_speed(o.v_x)
            return c
        self.hard_p = 0.0
        if tgt.mode == "full_throttle":
            c.tcs_active = self._tcs(o)
            c.motor_torque_front = self.p.front.torque_max_nm * self.tcs[0]
            c.motor_torque_rear = self.p.rear.torque_max_nm * self.tcs[1]
            c.accel_pedal = 1.0
            self.reset_speed(o.v_x)
            return c

        self.e_int = min(max(self.e_int + e * dt, -5.0), 5.0)
        f_dem = n.mass_kg * (a_ref + 0.9 * e + 0.25 * self.e_int) + self._resistance(o.v_x, o.grade)
        # a driver's foot: limited jerk
        jerk = 12.0 * n.mass_kg * dt
        self.force += min(max(f_dem - self.force, -jerk), jerk)
        f = self.force

        if tgt.mode == "excite":
            # Paper C: front torque ramp, the rear axle holds the speed (vehicle-force neutral)
            c.motor_torque_front = tgt.excite_torque
            f_rear = f - tgt.excite_torque * gf / rf
            if tgt.excite_hold == "regen":
                c.motor_torque_rear = f_rear * rf / gr
            else:
                c.motor_torque_rear = max(f_rear, 0.0) * rf / gr
                p_rear = max(-f_rear, 0.0) * rf / (2 * n.brake_gain_rear)
                c.brake_pressure = [0.0, 0.0, p_rear, p_rear]
                c.brake_pedal = False     # the controller brakes, not the driver's foot
            c.accel_pedal = min(1.0, max(0.0, f / 8000.0))
            return c

        if f >= 0.0:
            c.tcs_active = self._tcs(o)
            c.motor_torque_front = self.front_share * f * rf / gf * self.tcs[0]
            c.motor_torque_rear = (1 - self.front_share) * f * rf / gr * self.tcs[1]
            fmax = (self.p.front.torque_max_nm * gf + self.p.rear.torque_max_nm * gr) / rf
            c.accel_pedal = min(1.0, f / fmax)
        else:
            # regeneration first (its share on an axle is cut back with ABS, as the friction
            # brakes are), the friction brakes for the rest
            c.abs_active = self._abs(o)
            f_regen = max(f, -self.regen_max_force)
            c.motor_torque_front = 0.45 * f_regen * rf / gf * min(self.abs[0], self.abs[1])
            c.motor_torque_rear = 0.55 * f_regen * rf / gr * min(self.abs[2], self.abs[3])
            f_fric = f - f_regen
            if f_fric < 0.0:
                pres = -f_fric * rf / (2 * n.brake_gain_front + 2 * n.brake_gain_rear)
                c.brake_pressure = [pres * k for k in self.abs]
                c.brake_pedal = True
        if tgt.v <= 0.0 and o.v_x < 0.3 and self.v_ref <= 0.0:
            # stopped: the driver holds the brake
            c.motor_torque_front = c.motor_torque_rear = 0.0
            c.brake_pressure = [15e5] * 4
            c.brake_pedal = True
            c.accel_pedal = 0.0
            self.force = 0.0
            self.e_int = 0.0
        return c
