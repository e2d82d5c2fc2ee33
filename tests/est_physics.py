"""Synthetic ground truth for the estimator tests: simple, independent vehicle physics.

Nothing here imports canest's estimators. The longitudinal motion is prescribed (a speed profile
from an acceleration schedule) and the forces that make it happen are solved from Newton's law,
so the truth is exact by construction:

- point mass ``m`` on a grade ``θ`` with rolling resistance ``f_r`` and drag ``½ ρ C_dA v²``;
- four wheels with rotational inertia ``I_w`` and radius ``R``: ``I_w ω̇ = T - T_b - R F_x``
  (``F_x`` the tyre slip force; rolling resistance ``f_r F_z`` a separate contact force on the body);
- tyres ``F_x = μ F_z tanh(C_n s / μ)`` (slip from force by the inverse), so slips are realistic
  and the excitation manoeuvre saturates them;
- quasi-static load transfer (roll-stiffness split ``chi_f`` not equal to the weight split);
- a linear single-track (bicycle) model for the lateral motion; per-wheel lateral forces from a
  load-sensitive cornering stiffness ``C_α(F_z) = c1 F_z - c2 F_z²``;
- motor torque reported 2 % high, accelerometer with an offset and a mounting pitch, noise and
  quantization on the wheel speeds, GPS speed at 1 Hz with dropouts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from canest.estimators.base import TickInputs

G = 9.80665
RHO = 1.2
W = ("fl", "fr", "rl", "rr")


@dataclass
class Car:
    m: float = 1900.0
    f_r: float = 0.011
    C_dA: float = 0.70
    L: float = 2.77
    l_f: float = 1.35
    S: float = 1.60
    h: float = 0.55
    R: float = 0.33
    I_w: float = 1.2
    I_z: float = 3000.0
    i_f: float = 9.0
    i_r: float = 9.0
    i_s: float = 15.0
    C_n: float = 18.0          # longitudinal slip stiffness per unit load
    mu: float = 1.0
    C_f: float = 1.1e5         # front axle cornering stiffness, N/rad
    C_r: float = 1.2e5
    chi_f: float = 0.58        # roll-stiffness share of the front axle
    y_cg: float = 0.0          # lateral CoG, left positive: a static roll moment m g y_cg
    gain_f: float = 3.0e-4     # brake gain, N·m/Pa (30 N·m/bar)
    gain_r: float = 1.6e-4
    gain_lr: tuple = (0.0, 0.0)   # left/right asymmetry per axle: G_left = g (1 + a), G_right = g (1 - a)
    # "split": 65 % of the friction braking on the front axle, equal pressures left/right;
    # "equal": one master-cylinder pressure on all four wheels (the split is the gains');
    # "per_wheel": brake-by-wire, the four pressures modulated independently (and the front share)
    brake_mode: str = "split"
    drive_front_share: float = 0.4   # of the drive and regen force (1.0: front motor only)


SEATS = {"driver": (1.2, 0.4), "passenger": (1.2, -0.4), "rear_left": (2.1, 0.45),
         "rear_center": (2.1, 0.0), "rear_right": (2.1, -0.45)}


def _with_driver(m0, l_f0, I_z0, md=75.0, xd=1.2, yd=0.4):
    m = m0 + md
    lf = (m0 * l_f0 + md * xd) / m
    return dict(mass_kg=m, cog_to_front_axle_m=lf,
                yaw_inertia_kgm2=I_z0 + m0 * (l_f0 - lf) ** 2 + md * ((xd - lf) ** 2 + yd ** 2))


# the config's nominal values: an unladen car of 1800 kg, l_f 1.30 m, I_z 2900 kg·m² with a 75 kg
# driver (mass in running order); the synthetic truth's curb car differs from it on purpose
NOMINAL = _with_driver(1800.0, 1.30, 2900.0)


def loaded_car(occupants: dict, cargo_kg: float = 0.0, cargo_x: float = 3.2, m0: float = 1790.0,
               l_f0: float = 1.28, I_z0: float = 2850.0, **kw) -> Car:
    """A car of unladen (m0, l_f0, I_z0) with occupants {seat: kg} and cargo (point masses)."""
    pts = [(mk, SEATS[s][0], SEATS[s][1]) for s, mk in occupants.items()]
    if cargo_kg:
        pts.append((cargo_kg, cargo_x, 0.0))
    m = m0 + sum(p[0] for p in pts)
    l_f = (m0 * l_f0 + sum(p[0] * p[1] for p in pts)) / m
    I_z = I_z0 + m0 * (l_f0 - l_f) ** 2 + sum(p[0] * ((p[1] - l_f) ** 2 + p[2] ** 2) for p in pts)
    car = Car(m=m, l_f=l_f, I_z=I_z, y_cg=sum(p[0] * p[2] for p in pts) / m, **kw)
    car.belts = {s: (1.0 if s in occupants else 0.0) for s in SEATS}
    return car


@dataclass
class Sensors:
    torque_scale: float = 1.02
    torque_scale_rear: float | None = None   # the rear motor's own scale (None: torque_scale)
    accel_offset: float = 0.04
    mount_pitch: float = math.radians(0.5)
    body_pitch_gradient: float = 0.025   # rad/g: the body pitches nose down by K a_x / g braking
    body_roll_gradient: float = 0.07     # rad/g: it rolls by K a_y / g in a turn
    accel_noise: float = 0.03
    wheel_noise: float = 0.015     # rad/s
    wheel_quant: float = 0.01 / 3.6 / 0.33
    gps_noise: float = 0.05
    gps_dropout: float = 0.15
    gps_outages: list = field(default_factory=list)   # [(t0, t1)]
    wheel_floor_mps: float = 0.3   # wheel-speed sensors read 0 below this
    gps_latency: float = 0.15
    yaw_offset: float = 0.001
    ay_offset: float = 0.02


def mixed_schedule(T: float, seed: int = 0, excitation: list | None = None):
    """Acceleration schedule (t_end, a, grade, steer_amp) of mixed driving, stops on level ground."""
    rng = np.random.default_rng(seed)
    segs, t = [(4.0, 0.0, 0.0, 0.0)], 4.0
    while t < T:
        block = [(rng.uniform(5, 9), rng.uniform(1.0, 2.2), 0.0, 0.0),
                 (rng.uniform(5, 10), 0.0, rng.uniform(-0.03, 0.03), rng.uniform(0, 0.04)),
                 (rng.uniform(4, 7), rng.uniform(0.5, 1.2), rng.uniform(-0.02, 0.02), 0.0),
                 (rng.uniform(6, 12), 0.0, rng.uniform(-0.03, 0.03), rng.uniform(0, 0.05)),
                 (rng.uniform(3, 5), rng.uniform(-1.2, -0.5), 0.0, 0.0),
                 (rng.uniform(4, 8), 0.0, rng.uniform(-0.02, 0.02), 0.0),
                 (rng.uniform(3, 5), rng.uniform(0.8, 1.6), 0.0, rng.uniform(0, 0.03)),
                 (rng.uniform(5, 8), 0.0, 0.0, 0.0),
                 (None, rng.uniform(-2.5, -1.0), 0.0, 0.0),   # brake to a stop
                 (rng.uniform(4, 8), 0.0, 0.0, 0.0)]
        for d, a, gr, st in block:
            segs.append((d, a, gr, st))
            t += d if d else 12.0
    return segs


def brake_gains(car: Car) -> np.ndarray:
    """The four brake gains fl, fr, rl, rr (N·m/Pa)."""
    af, ar = car.gain_lr
    return np.array([car.gain_f * (1 + af), car.gain_f * (1 - af), car.gain_r * (1 + ar), car.gain_r * (1 - ar)])


def _wheel_shares(car: Car, gains: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Each wheel's share of its axle's brake torque (times 2): the gains' own at equal
    pressures, modulated left/right (two frequencies, one per axle) for ``per_wheel``."""
    sf = 2 * gains[0] / (gains[0] + gains[1])
    sr = 2 * gains[2] / (gains[2] + gains[3])
    left = np.stack([np.full(t.size, sf), np.full(t.size, sr)], axis=1)
    if car.brake_mode == "per_wheel":
        left = left + np.stack([0.3 * np.sin(2 * np.pi * t / 5.3), 0.3 * np.sin(2 * np.pi * t / 3.7 + 1.0)], axis=1)
    return np.stack([left[:, 0], 2 - left[:, 0], left[:, 1], 2 - left[:, 1]], axis=1)


def simulate(T: float = 120.0, car: Car | None = None, sensors: Sensors | None = None,
             seed: int = 0, dt: float = 0.01, excitation: list | None = None,
             lateral: bool = True, schedule=None) -> dict:
    """Run the scenario; returns dict with ``t``, ``truth`` and ``sig`` (sensor roles, SI)."""
    car = car or Car()
    sen = sensors or Sensors()
    rng = np.random.default_rng(seed + 1000)
    n = int(round(T / dt))
    t = np.arange(n) * dt
    segs = schedule or mixed_schedule(T, seed)
    a_cmd = np.zeros(n)
    grade_cmd = np.zeros(n)
    steer_amp = np.zeros(n)
    # integrate the schedule; "None" duration = brake until stopped
    v = 0.0
    k = 0
    for d, a, gr, st in segs:
        if k >= n:
            break
        if d is None:
            while k < n and v > 0.0:
                a_cmd[k], grade_cmd[k], steer_amp[k] = a, gr, st
                v = max(0.0, v + a * dt)
                k += 1
            continue
        kend = min(n, k + int(d / dt))
        for j in range(k, kend):
            aa = a if (v > 0.0 or a > 0.0) else 0.0
            if v > 33.0 and aa > 0:
                aa = 0.0
            a_cmd[j], grade_cmd[j], steer_amp[j] = aa, gr, st
            v = max(0.0, v + aa * dt)
        k = kend
    # smooth (jerk limit) and integrate speed
    a_s = np.zeros(n)
    tau = 0.4
    for j in range(1, n):
        a_s[j] = a_s[j - 1] + dt / tau * (a_cmd[j] - a_s[j - 1])
    vx = np.zeros(n)
    for j in range(1, n):
        vx[j] = max(0.0, vx[j - 1] + a_s[j - 1] * dt)
    ax = np.gradient(vx, dt)
    ax[vx <= 0.0] = 0.0
    theta = np.zeros(n)
    for j in range(1, n):    # grade follows its command smoothly in time (stops are level)
        theta[j] = theta[j - 1] + dt / 3.0 * (grade_cmd[j] - theta[j - 1])
    moving = vx > 0.05

    # lateral: linear bicycle model
    delta = np.zeros(n)
    if lateral:
        ph = rng.uniform(0, 2 * np.pi, 3)
        delta = steer_amp * (0.6 * np.sin(2 * np.pi * 0.15 * t + ph[0]) + 0.4 * np.sin(2 * np.pi * 0.4 * t + ph[1]))
        delta = np.where(vx > 3.0, delta, 0.0)
    vy = np.zeros(n)
    r = np.zeros(n)
    ay = np.zeros(n)
    rdot = np.zeros(n)
    Fyf = np.zeros(n)
    Fyr = np.zeros(n)
    l_r = car.L - car.l_f
    for j in range(n):
        V = vx[j]
        if V < 1.0:
            vy_j, r_j = 0.0, 0.0
            if j + 1 < n:
                vy[j + 1], r[j + 1] = 0.0, 0.0
            continue
        vy_j, r_j = vy[j], r[j]
        af = delta[j] - (vy_j + car.l_f * r_j) / V
        ar = -(vy_j - l_r * r_j) / V
        Fyf[j] = car.C_f * af
        Fyr[j] = car.C_r * ar
        Fy_tot = Fyf[j] * math.cos(delta[j]) + Fyr[j]
        ay[j] = Fy_tot / car.m
        rdot[j] = (car.l_f * Fyf[j] * math.cos(delta[j]) - l_r * Fyr[j]) / car.I_z
        if j + 1 < n:
            vy[j + 1] = vy_j + (ay[j] - V * r_j) * dt
            r[j + 1] = r_j + rdot[j] * dt

    # required net longitudinal force; split front/rear, regen vs friction brake
    drag = 0.5 * RHO * car.C_dA * vx ** 2
    fx_spec = ax + G * np.sin(theta)           # specific force along x (what an ideal accel reads)
    Fz_tot = car.m * G * np.cos(theta)
    F_need = car.m * fx_spec + drag + car.f_r * Fz_tot * moving + Fyf * np.sin(delta)
    # F_need is the sum of ground forces *plus* rolling resistance; the rolling part is per wheel
    Fzf = (Fz_tot * l_r - car.m * fx_spec * car.h) / car.L
    Fzr = Fz_tot - Fzf
    dFf = car.m * (ay * car.h - G * car.y_cg) * car.chi_f / car.S
    dFr = car.m * (ay * car.h - G * car.y_cg) * (1 - car.chi_f) / car.S
    Fz = np.stack([Fzf / 2 - dFf, Fzf / 2 + dFf, Fzr / 2 - dFr, Fzr / 2 + dFr], axis=1)
    regen_max = 0.12 * car.m * G
    # drive/regen share of the front axle; friction braking front 65 %
    F_front = np.zeros(n)
    F_rear = np.zeros(n)
    brake_f = np.zeros(n)   # friction-brake force on the axle, N (>0 retarding)
    brake_r = np.zeros(n)
    gains = brake_gains(car)
    if car.brake_mode == "equal":
        share_f = np.full(n, (gains[0] + gains[1]) / gains.sum())
    elif car.brake_mode == "per_wheel":
        share_f = 0.65 + 0.15 * np.sin(2 * np.pi * t / 9.0)
    else:
        share_f = np.full(n, 0.65)
    for j in range(n):
        Fn = F_need[j]              # the slip forces carry the resistances too
        if not moving[j]:
            continue
        sf = car.drive_front_share
        if Fn >= 0:
            F_front[j], F_rear[j] = sf * Fn, (1 - sf) * Fn
        else:
            regen = max(Fn, -regen_max)
            fric = Fn - regen
            rf = 0.5 if sf < 1.0 else 1.0
            F_front[j], F_rear[j] = rf * regen, (1 - rf) * regen
            brake_f[j], brake_r[j] = -share_f[j] * fric, -(1.0 - share_f[j]) * fric
            F_front[j] -= brake_f[j]
            F_rear[j] -= brake_r[j]
    # excitation: front drive force ramps up, rear brake balances it (Paper C)
    exc = np.zeros(n, dtype=bool)
    for (t0, t1, frac) in (excitation or []):
        sel = (t >= t0) & (t < t1) & moving
        exc |= sel
        ramp = np.clip((t[sel] - t0) / max(1e-3, (t1 - t0)), 0, 1)
        extra = frac * car.mu * (Fzf[sel]) * ramp
        F_front[sel] += extra
        F_rear[sel] -= extra
        brake_r[sel] += extra
    # per-wheel ground forces (equal left/right), slip from the tyre curve
    Fx = np.stack([F_front / 2, F_front / 2, F_rear / 2, F_rear / 2], axis=1)
    u = np.clip(Fx / (car.mu * Fz), -0.995, 0.995)
    slip = car.mu / car.C_n * np.arctanh(u)
    # wheel speeds: ground speed of each wheel (yaw, steer) times (1 + s)
    half = car.S / 2
    v_fl = (vx - r * half) * np.cos(delta) + (vy + car.l_f * r) * np.sin(delta)
    v_fr = (vx + r * half) * np.cos(delta) + (vy + car.l_f * r) * np.sin(delta)
    v_rl = vx - r * half
    v_rr = vx + r * half
    vg = np.stack([v_fl, v_fr, v_rl, v_rr], axis=1)
    omega = vg * (1 + slip) / car.R
    omega[~moving] = 0.0
    omega_dot = np.gradient(omega, dt, axis=0)
    # wheel torques from the wheel dynamics: T = I_w ω̇ + R F_x
    T_w = car.I_w * omega_dot + car.R * Fx
    # friction brake torque on each wheel (drive side stays the motor's): T_w = T_mot - T_brake
    Tb = np.stack([brake_f / 2, brake_f / 2, brake_r / 2, brake_r / 2], axis=1) * car.R * _wheel_shares(car, gains, t)
    T_mot = T_w + Tb
    # an open differential gives equal torque left/right: the axle motor torque is the sum
    T_em_f = (T_mot[:, 0] + T_mot[:, 1]) / car.i_f
    T_em_r = (T_mot[:, 2] + T_mot[:, 3]) / car.i_r
    # left/right difference in the truth from the (small) ω̇ difference only:
    T_axle_f = T_em_f * car.i_f
    T_axle_r = T_em_r * car.i_r
    T_mot_eq = np.stack([T_axle_f / 2, T_axle_f / 2, T_axle_r / 2, T_axle_r / 2], axis=1)
    Fx_true = (T_mot_eq - Tb - car.I_w * omega_dot) / car.R
    p_w = Tb / gains                      # the line pressure of each wheel
    p_f, p_r = 0.5 * (p_w[:, 0] + p_w[:, 1]), 0.5 * (p_w[:, 2] + p_w[:, 3])
    # per-wheel lateral forces from a load-sensitive cornering stiffness
    def c_alpha(fz):
        return 30.0 * fz - 1.2e-3 * fz ** 2
    Fy_w = np.zeros((n, 4))
    cf = c_alpha(Fz[:, 0]) + c_alpha(Fz[:, 1])
    cr = c_alpha(Fz[:, 2]) + c_alpha(Fz[:, 3])
    for i in range(2):
        Fy_w[:, i] = Fyf * c_alpha(Fz[:, i]) / np.where(cf > 0, cf, 1)
        Fy_w[:, 2 + i] = Fyr * c_alpha(Fz[:, 2 + i]) / np.where(cr > 0, cr, 1)

    # ---- sensors ----
    sig: dict[str, np.ndarray] = {}
    wn = omega + rng.normal(0, sen.wheel_noise, omega.shape) * moving[:, None]
    wn = np.round(wn / sen.wheel_quant) * sen.wheel_quant
    wn[np.abs(wn) * car.R < sen.wheel_floor_mps] = 0.0
    for i, w in enumerate(W):
        sig[f"wheel_speed_{w}"] = wn[:, i]
    phi = sen.mount_pitch + sen.body_pitch_gradient * ax / G   # mounting and body pitch (nose up > 0)
    sig["accel_x"] = (fx_spec * np.cos(phi) + G * np.cos(theta) * np.sin(phi)
                      + sen.accel_offset + rng.normal(0, sen.accel_noise, n))
    sig["accel_y"] = (ay * np.cos(sen.body_roll_gradient * ay / G)
                      + G * np.sin(sen.body_roll_gradient * ay / G) + sen.ay_offset
                      + rng.normal(0, sen.accel_noise, n))
    sig["yaw_rate"] = r + sen.yaw_offset + rng.normal(0, 0.002, n)
    sig["steering_wheel_angle"] = delta * car.i_s + rng.normal(0, 0.002, n)
    sig["em_torque_front"] = T_em_f * sen.torque_scale + rng.normal(0, 0.5, n)
    rear_scale = sen.torque_scale if sen.torque_scale_rear is None else sen.torque_scale_rear
    sig["em_torque_rear"] = T_em_r * rear_scale + rng.normal(0, 0.5, n)
    for i, w in enumerate(W):
        p = p_w[:, i]
        sig[f"brake_pressure_{w}"] = np.maximum(0.0, p + rng.normal(0, 2000.0, n) * (p > 0))
    sig["brake_pedal"] = ((p_f > 1e4) | (p_r > 1e4)).astype(float)
    # GPS 1 Hz, dropouts; held value with age
    gps_t = np.arange(0.0, T, 1.0)
    keep = rng.uniform(size=gps_t.size) > sen.gps_dropout
    for (a0, a1) in sen.gps_outages:
        keep &= ~((gps_t >= a0) & (gps_t < a1))
    gps_t = gps_t[keep]
    gps_v = np.interp(gps_t - sen.gps_latency, t, vx) + rng.normal(0, sen.gps_noise, gps_t.size)
    idx = np.searchsorted(gps_t, t + 1e-9, side="right") - 1
    gps_val = np.where(idx >= 0, gps_v[np.clip(idx, 0, None)], np.nan)
    gps_age = np.where(idx >= 0, t - gps_t[np.clip(idx, 0, None)], np.inf)
    sig["gps_speed"] = gps_val
    for seat, b in getattr(car, "belts", {}).items():
        sig[f"seatbelt_{seat}"] = np.full(n, b)
    ages = {"gps_speed": gps_age}
    truth = dict(vx=vx, ax=ax, theta=theta, omega=omega, omega_dot=omega_dot, slip=slip,
                 Fx=Fx_true, Fz=Fz, Fyf=Fyf, Fyr=Fyr, Fy_w=Fy_w, delta=delta, r=r, ay=ay,
                 rdot=rdot, exc=exc, moving=moving, brake_torque=Tb, p_f=p_f, p_r=p_r,
                 brake_gains=gains,
                 accel_bias=sen.accel_offset + G * math.sin(sen.mount_pitch))
    return dict(t=t, truth=truth, sig=sig, ages=ages, car=car, sensors=sen, dt=dt)


def tick_inputs(data: dict, k: int, faults: dict | None = None) -> TickInputs:
    """TickInputs at sample k. ``faults`` maps role -> callable(t, value) -> (value, valid)."""
    t = float(data["t"][k])
    values, valid, age = {}, {}, {}
    gps_age = data["ages"]["gps_speed"][k]
    for role, arr in data["sig"].items():
        v = float(arr[k])
        ok = math.isfinite(v)
        a = 0.0
        if role == "gps_speed":
            a = float(gps_age)
            ok = ok and a < 5.0
        if faults and role in faults:
            v, ok = faults[role](t, v, ok)
        values[role], valid[role], age[role] = v, ok, a
    return TickInputs(t, values, valid, age)


class Recorder:
    """Runs estimators tick by tick and keeps value/std/valid arrays per estimate name."""

    def __init__(self, estimators, n):
        self.estimators = estimators
        self.n = n
        self.value: dict[str, np.ndarray] = {}
        self.std: dict[str, np.ndarray] = {}
        self.valid: dict[str, np.ndarray] = {}

    def _slot(self, name):
        if name not in self.value:
            self.value[name] = np.full(self.n, np.nan)
            self.std[name] = np.full(self.n, np.nan)
            self.valid[name] = np.zeros(self.n, dtype=bool)

    def run(self, data, faults=None, k0=0, k1=None):
        k1 = self.n if k1 is None else k1
        for k in range(k0, k1):
            u = tick_inputs(data, k, faults)
            upstream = {}
            for est in self.estimators:
                for e in est.step(u.t, u, upstream):
                    upstream[e.name] = e
            for name, e in upstream.items():
                self._slot(name)
                self.value[name][k] = e.value
                self.std[name][k] = e.std
                self.valid[name][k] = e.valid
        return self


def vehicle_config(car: Car | None = None, **extra):
    """A canest Vehicle model matching the synthetic car's geometry (nominal inertial values)."""
    from canest.config import Vehicle
    car = car or Car()
    seats = [dict(name="driver", x_m=1.2, y_m=0.4), dict(name="passenger", x_m=1.2, y_m=-0.4),
             dict(name="rear_left", x_m=2.1, y_m=0.45), dict(name="rear_center", x_m=2.1, y_m=0.0),
             dict(name="rear_right", x_m=2.1, y_m=-0.45)]
    d = dict(id="synthetic", wheelbase_m=car.L, track_width_m=car.S, wheel_radius_m=car.R,
             cog_height_m=car.h, mass_kg=NOMINAL["mass_kg"],
             cog_to_front_axle_m=NOMINAL["cog_to_front_axle_m"],
             yaw_inertia_kgm2=NOMINAL["yaw_inertia_kgm2"], frontal_area_m2=2.3, gear_ratio_front=car.i_f,
             gear_ratio_rear=car.i_r, steering_ratio=car.i_s, wheel_inertia_kgm2=car.I_w,
             seats=seats)
    d.update(extra)
    return Vehicle(**d)


PAYLOADS = {
    "driver": dict(occupants={"driver": 82.0}),
    "family": dict(occupants={"driver": 80.0, "passenger": 64.0, "rear_left": 32.0,
                              "rear_right": 38.0}, cargo_kg=40.0),
    "full": dict(occupants={"driver": 92.0, "passenger": 85.0, "rear_left": 70.0,
                            "rear_center": 66.0, "rear_right": 80.0}, cargo_kg=120.0),
    "boot": dict(occupants={"driver": 80.0}, cargo_kg=150.0),
}


_CHAIN_CACHE: dict = {}


def run_chain(case: str, T: float = 180.0, seed: int = 11):
    """The full default chain over mixed driving with payload ``case`` (cached per process)."""
    key = (case, T, seed)
    if key not in _CHAIN_CACHE:
        from canest.estimators.chain import default_estimators
        car = loaded_car(**PAYLOADS[case])
        d = simulate(T=T, seed=seed, car=car)
        ests = default_estimators(vehicle_config())
        rec = Recorder(ests, len(d["t"])).run(d)
        _CHAIN_CACHE[key] = (d, rec, ests)
    return _CHAIN_CACHE[key]
