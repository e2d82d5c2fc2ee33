"""The vehicle model: a planar two-track body on four Magic-Formula tyres, integrated at a fixed step.

Body (3 DOF: longitudinal, lateral, yaw), in the vehicle frame at the CoG, thesis eqs. 3.23–3.25
extended with resistances and grade (ISO 8855 axes: x forward, y left, z up):

    m (v̇_x − r v_y) = Σ F_x,i^b − F_roll − F_drag − m g sin θ          (3.23)
    m (v̇_y + r v_x) = Σ F_y,i^b                                        (3.24)
    I_z ṙ          = Σ (x_i F_y,i^b − y_i F_x,i^b)                     (3.25)

with the front tyre forces rotated by the road-wheel angle δ (F^b = R(δ) F), F_drag = ½ ρ C_dA
(v_x − w)|v_x − w| (eq. 3.26's ½ρC_DA v_x²), F_roll = Σ f_r F_z,i (eq. 3.32's F_z e / R_e, here as a
force at the contact patch, so the tyre F_x is the slip force alone).

Wheels (one rotational DOF each, the issue's wheel equation):

    J_w ω̇_i = T_drive,i − T_brake,i − F_x,i r_i

the friction brake being a Coulomb element (it can hold a wheel at ω = 0 up to its torque
capacity, solved implicitly so a standstill is exact). Each motor drives its axle through a fixed
gear and an open differential: T_drive = ½ G T_motor per wheel, ω_motor = G (ω_l + ω_r)/2.

Load transfer is quasi-static (roll and pitch neglected), from the ground forces of the previous
step (one-step lag, 1 ms):

    F_z,f = (m g cos θ l_r − h ΣF_x,ground)/L,      F_z,r = m g cos θ − F_z,f
    ΔF_z,axle = λ_axle h ΣF_y,ground / t            (λ_f + λ_r = 1, roll-stiffness share)

Tyre slip is transient (Pacejka 2012 §7.2, first-order relaxation), which keeps the wheel
dynamics well posed at standstill and through zero speed:

    σ_κ dκ'/dt + |v_cx| κ' = ω r − v_cx,        σ_α dα'/dt + |v_cx| α' = −v_cy

and below v_low a contact-slip-velocity damping is added (MF-Tyre's low-speed damping), so a
vehicle at rest settles instead of ringing on its tyre springs. In steady state κ' and α' are the
kinematic slip ratio and tan(slip angle) that the truth reports.

Integration: fixed step (default 1 ms), semi-implicit Euler (velocities from the forces at the
start of the step, positions from the new velocities; relaxation states implicit in their decay
term); first-order actuators use the exact exponential step. The loop is plain Python on floats
(the dynamics are sequential; per-step numpy calls on 4-element arrays would cost more).

Each step, in order (:func:`_run`): the road under the car (grade, surface under each wheel), the
controllers (every control period), the actuators, the vertical loads, the tyre forces, the
wheels, the brake discs' heat (every control period), the body, the record, the integration of the
body. Each step is a function made once per run with its parameters bound (``_*_step``) that works
on the per-wheel state (:class:`_Wheels`) in place, so the loop passes it only the step's scalars.
"""
from __future__ import annotations

import math
import struct
from array import array
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

import numpy as np

from .params import G, Inertia, LoadCase, VehicleParams, inertia_of
from .road import Road
from .tyre import scalar_forces

W = ("fl", "fr", "rl", "rr")

# --- columns recorded at every step (sources of the sensor models) ------------------------------
SRC_COLUMNS = (
    ["omega_" + w for w in W]
    + ["v_x", "v_y", "yaw_rate", "yaw_acc", "a_x", "a_y", "grade", "pitch_rate",
       "x_east", "y_north", "heading", "delta",
       "motor_torque_front", "motor_torque_rear", "motor_speed_front", "motor_speed_rear"]
    + ["brake_pressure_" + w for w in W]
    + ["accel_pedal", "brake_pedal", "abs_active", "esc_active", "tcs_active", "gear",
       "drive_mode", "cog_x", "cog_y"]
)
SRC = {name: i for i, name in enumerate(SRC_COLUMNS)}

# --- truth time series, recorded every ``record_every`` steps ----------------------------------
TRUTH_COLUMNS = (
    ["t", "x_east", "y_north", "heading", "distance", "v_x", "v_y", "yaw_rate", "a_x", "a_y",
     "yaw_acc", "grade", "delta"]
    + [f"{q}_{w}" for q in ("omega", "mu", "slip", "slip_angle", "fx", "fy", "fz",
                            "brake_torque", "drive_torque", "brake_gain", "slip_stiffness",
                            "brake_pressure")
       for w in W]
    + ["fx_front", "fx_rear", "fy_front", "fy_rear", "slip_stiffness_front", "slip_stiffness_rear",
       "f_drag", "f_roll", "f_grade",
       "motor_torque_front", "motor_torque_front_reported", "motor_torque_rear",
       "motor_torque_rear_reported", "motor_speed_front", "motor_speed_rear",
       "mass", "l_f", "cog_y", "cog_height", "yaw_inertia"]
)
TRUTH = {name: i for i, name in enumerate(TRUTH_COLUMNS)}


@dataclass
class Observation:
    """What the driver / vehicle controllers see each control period (truth, for simplicity)."""

    t: float = 0.0
    v_x: float = 0.0
    v_y: float = 0.0
    yaw_rate: float = 0.0
    a_x: float = 0.0
    distance: float = 0.0
    grade: float = 0.0
    omega: list = field(default_factory=lambda: [0.0] * 4)
    slip: list = field(default_factory=lambda: [0.0] * 4)
    fz: list = field(default_factory=lambda: [0.0] * 4)
    fx: list = field(default_factory=lambda: [0.0] * 4)
    mu: list = field(default_factory=lambda: [1.0] * 4)
    motor_speed_front: float = 0.0
    motor_speed_rear: float = 0.0
    inertia: Optional[Inertia] = None


@dataclass
class Command:
    """Actuator commands from the driver and the vehicle's controllers."""

    motor_torque_front: float = 0.0     # shaft N·m
    motor_torque_rear: float = 0.0
    brake_pressure: list = field(default_factory=lambda: [0.0] * 4)   # Pa per wheel
    delta: float = 0.0                  # road-wheel angle, rad, left positive
    accel_pedal: float = 0.0            # 0..1
    brake_pedal: bool = False
    gear: int = 3                       # DBC GEAR: 0 P, 1 R, 2 N, 3 D, 4 B
    drive_mode: int = 1
    abs_active: bool = False
    esc_active: bool = False
    tcs_active: bool = False
    load: Optional[LoadCase] = None     # a new load case (occupants got in/out), else None


Driver = Callable[[Observation], Command]


@dataclass
class InitialState:
    v_x: float = 0.0
    heading: float = math.pi / 2        # rad, counter-clockwise from east (π/2: north)
    x_east: float = 0.0
    y_north: float = 0.0


@dataclass
class KernelOutput:
    dt: float
    src: np.ndarray                # (n_steps, len(SRC_COLUMNS)) float32, row k at t = k dt
    truth: np.ndarray              # (n_rec, len(TRUTH_COLUMNS)) float64
    load_changes: list             # (t, LoadCase, Inertia)


@dataclass
class _Wheels:
    """The per-wheel state (fl, fr, rl, rr) and this step's per-wheel quantities: lists the steps
    update in place."""

    om: list                # wheel speed ω, rad/s
    kap: list               # transient slip ratio κ'
    alp: list               # transient slip angle α' (as tan)
    pr: list                # brake line pressure, Pa
    tbc: list               # brake torque capacity, N·m
    temp: list              # disc temperature, °C
    kb: list                # brake gain at the disc temperature, N·m/Pa
    fz: list                # vertical load, N
    mu: list = field(default_factory=lambda: [1.0] * 4)      # road friction under the wheel
    ks: list = field(default_factory=lambda: [1.0] * 4)      # road's slip-stiffness scale
    fx: list = field(default_factory=lambda: [0.0] * 4)      # tyre forces, N
    fy: list = field(default_factory=lambda: [0.0] * 4)
    vcx: list = field(default_factory=lambda: [0.0] * 4)     # contact-patch velocity, wheel frame
    vcy: list = field(default_factory=lambda: [0.0] * 4)
    slip_k: list = field(default_factory=lambda: [0.0] * 4)  # kinematic slip ratio (truth)
    slip_a: list = field(default_factory=lambda: [0.0] * 4)  # kinematic slip angle (truth)
    tb_act: list = field(default_factory=lambda: [0.0] * 4)  # brake torque acting, N·m
    tdr: list = field(default_factory=lambda: [0.0] * 4)     # drive torque, N·m

    @classmethod
    def at_start(cls, p: VehicleParams, v_x: float, inr: Inertia) -> "_Wheels":
        """Rolling at ``v_x`` without slip, brakes released at their initial temperature."""
        B = p.brakes
        fade = 1.0 + B.fade_per_kelvin * (B.initial_temp_c - B.reference_temp_c)
        return cls(om=[v_x / p.radii[i] for i in range(4)], kap=[0.0] * 4, alp=[0.0] * 4,
                   pr=[0.0] * 4, tbc=[0.0] * 4, temp=[B.initial_temp_c] * 4,
                   kb=[B.gain_nm_per_pa[i] * fade for i in range(4)],
                   fz=list(inr.static_wheel_loads(p)))


def _load_values(p: VehicleParams, lc: LoadCase) -> tuple:
    """``(inertia, m, l_f, l_r, y_cg, h_cg, I_z)`` of a load case."""
    inr = inertia_of(p, lc)
    return (inr, inr.mass_kg, inr.cog_x_m, p.wheelbase_m - inr.cog_x_m, inr.cog_y_m,
            inr.cog_height_m, inr.yaw_inertia_kgm2)


def _surface_step(road: Road, w: _Wheels):
    """The road under each wheel: ``step(s_front, s_rear)`` sets μ and the stiffness scale of the
    wheels from the road's segments at the axles' distances along the road, and returns the two
    segments' ``(start, end)`` (the next lookup is due when an axle leaves its segment)."""
    mu_at, _grade_at = road.lookup()
    seg_bounds = road.segment_bounds
    mu, ks = w.mu, w.ks

    def step(sf: float, sr: float):
        for i in range(4):
            mu[i], ks[i] = mu_at(sf if i < 2 else sr, i % 2 == 1)
        return seg_bounds(sf), seg_bounds(sr)

    return step


class _Controls:
    """The controllers, every control period: the observation, the driver's command, a new load
    case, the motor limits. :meth:`step` returns the targets of the actuators."""

    def __init__(self, p: VehicleParams, driver: Driver, w: _Wheels, load_changes: list):
        self.p, self.driver, self.w, self.load_changes = p, driver, w, load_changes
        self.obs = Observation(inertia=load_changes[0][2])

    def step(self, t, vx, vy, r, ax_prev, dist, theta, inr):
        """``(command, front and rear motor torque, brake pressures, road-wheel angle, load)``
        with ``load`` the :func:`_load_values` of a new load case, else None."""
        cmd = self.driver(self._observe(t, vx, vy, r, ax_prev, dist, theta, inr))
        new_load = None
        if cmd.load is not None:
            new_load = _load_values(self.p, cmd.load)
            self.load_changes.append((t, cmd.load, new_load[0]))
            self.obs.inertia = new_load[0]
            cmd.load = None
        tf_cmd, tr_cmd = self._motor_limits(cmd)
        return cmd, tf_cmd, tr_cmd, [max(0.0, x) for x in cmd.brake_pressure], cmd.delta, new_load

    def _observe(self, t, vx, vy, r, ax_prev, dist, theta, inr) -> Observation:
        obs, w = self.obs, self.w
        obs.t, obs.v_x, obs.v_y, obs.yaw_rate, obs.a_x = t, vx, vy, r, ax_prev
        obs.distance, obs.grade = dist, theta
        obs.omega[:] = w.om
        obs.slip[:] = w.slip_k
        obs.fz[:] = w.fz
        obs.fx[:] = w.fx
        obs.mu[:] = w.mu
        obs.motor_speed_front = self.p.front.gear_ratio * 0.5 * (w.om[0] + w.om[1])
        obs.motor_speed_rear = self.p.rear.gear_ratio * 0.5 * (w.om[2] + w.om[3])
        obs.inertia = inr
        return obs

    def _motor_limits(self, cmd: Command) -> tuple[float, float]:
        """The commanded torques within each motor's torque and power at the present motor speed."""
        mf, mr = self.p.front, self.p.rear
        wmf = abs(self.obs.motor_speed_front) + 1e-3
        wmr = abs(self.obs.motor_speed_rear) + 1e-3
        tf_cmd = min(cmd.motor_torque_front, mf.torque_max_nm, mf.power_max_w / wmf)
        tf_cmd = max(tf_cmd, -mf.regen_torque_max_nm, -mf.regen_power_max_w / wmf)
        tr_cmd = min(cmd.motor_torque_rear, mr.torque_max_nm, mr.power_max_w / wmr)
        tr_cmd = max(tr_cmd, -mr.regen_torque_max_nm, -mr.regen_power_max_w / wmr)
        return tf_cmd, tr_cmd


def _actuator_step(p: VehicleParams, dt: float, w: _Wheels):
    """The actuators, exact first-order steps: ``step(Tmf, Tmr, δ, targets...) -> (Tmf, Tmr, δ)``
    moves the motor torques and the road-wheel angle, the line pressures and the brake torque
    capacities toward their targets, and sets each wheel's drive torque (½ G T_motor)."""
    a_mf = 1.0 - math.exp(-dt / p.front.time_constant_s)
    a_mr = 1.0 - math.exp(-dt / p.rear.time_constant_s)
    a_p = 1.0 - math.exp(-dt / p.brakes.pressure_time_constant_s)
    a_b = 1.0 - math.exp(-dt / p.brakes.torque_time_constant_s)
    a_d = 1.0 - math.exp(-dt / 0.04)      # steering actuator (EPS) lag
    half_gf, half_gr = 0.5 * p.front.gear_ratio, 0.5 * p.rear.gear_ratio
    pr, tbc, kb, tdr = w.pr, w.tbc, w.kb, w.tdr

    def step(Tmf, Tmr, delta, tf_cmd, tr_cmd, d_cmd, p_cmd):
        Tmf += (tf_cmd - Tmf) * a_mf
        Tmr += (tr_cmd - Tmr) * a_mr
        delta += (d_cmd - delta) * a_d
        for i in range(4):
            pr[i] += (p_cmd[i] - pr[i]) * a_p
            tbc[i] += (kb[i] * pr[i] - tbc[i]) * a_b
        tdr[0] = tdr[1] = half_gf * Tmf
        tdr[2] = tdr[3] = half_gr * Tmr
        return Tmf, Tmr, delta

    return step


def _vertical_load_step(p: VehicleParams, w: _Wheels):
    """The vertical loads, quasi-static from the previous step's ground forces (the module
    docstring): ``step(cos θ, m, l_r, y_cg, h_cg, ΣF_x, ΣF_y)`` sets each wheel's F_z."""
    L, tw, lam_f = p.wheelbase_m, p.track_width_m, p.roll_stiffness_front
    lam_r = 1.0 - lam_f
    fz = w.fz

    def step(cth, m, lr, ycg, hcg, FXg, FYg):
        fzf = (m * G * cth * lr - hcg * FXg) / L
        fzr = m * G * cth - fzf
        left = 0.5 + ycg / tw
        dff = lam_f * hcg * FYg / tw
        dfr = lam_r * hcg * FYg / tw
        fz[0] = max(0.0, fzf * left - dff)
        fz[1] = max(0.0, fzf * (1.0 - left) + dff)
        fz[2] = max(0.0, fzr * left - dfr)
        fz[3] = max(0.0, fzr * (1.0 - left) + dfr)

    return step


def _tyre_force_step(p: VehicleParams, w: _Wheels):
    """The tyres: ``step(v_x, v_y, r, cos δ, sin δ, l_f, l_r, y_cg)`` sets each wheel's
    contact-patch velocity, its Magic Formula forces from the transient slip (with the low-speed
    damping, never beyond the tyre's peak force) and its kinematic slip (truth)."""
    T = p.tyre
    half_tw, radii = 0.5 * p.track_width_m, list(p.radii)
    kys = [p.ky_scale_front, p.ky_scale_front, p.ky_scale_rear, p.ky_scale_rear]
    c_lo_x, c_lo_y, v_low = T.low_speed_damping_x, T.low_speed_damping_y, T.v_low
    fz0, pdx2, pdy2 = T.fz0, T.pdx2, T.pdy2
    mf_fn, cos, atan, pi = scalar_forces(T), math.cos, math.atan, math.pi
    om, kap, alp, fz, mu, ks = w.om, w.kap, w.alp, w.fz, w.mu, w.ks
    fx, fy, vc_x, vc_y, slip_k, slip_a = w.fx, w.fy, w.vcx, w.vcy, w.slip_k, w.slip_a

    def step(vx, vy, r, cd, sd, lf, lr, ycg):
        ylw, yrw = half_tw - ycg, -half_tw - ycg
        blend_v = abs(vx)
        w_lo = 0.5 * (1.0 + cos(pi * blend_v / v_low)) if blend_v < v_low else 0.0
        for i in range(4):
            yi = ylw if i % 2 == 0 else yrw
            vwx = vx - r * yi
            vwy = vy + r * (lf if i < 2 else -lr)
            if i < 2:
                vcx = vwx * cd + vwy * sd
                vcy = -vwx * sd + vwy * cd
            else:
                vcx, vcy = vwx, vwy
            vc_x[i], vc_y[i] = vcx, vcy
            ri, fzi = radii[i], fz[i]
            fxi, fyi = mf_fn(kap[i], alp[i], fzi, mu[i], ks[i], ks[i] * kys[i])
            if w_lo > 0.0:
                dfz = (fzi - fz0) / fz0
                lim = mu[i] * fzi * (1.0 + pdx2 * dfz)
                fxi = min(lim, max(-lim, fxi + w_lo * c_lo_x * (om[i] * ri - vcx)))
                lim = mu[i] * fzi * (1.0 + pdy2 * dfz)
                fyi = min(lim, max(-lim, fyi - w_lo * c_lo_y * vcy))
            fx[i], fy[i] = fxi, fyi
            avcx = abs(vcx)
            den = avcx if avcx > 0.1 else 0.1     # a small floor on the speed
            slip_k[i] = (om[i] * ri - vcx) / den
            slip_a[i] = -atan(vcy / den)

    return step


def _wheel_step(p: VehicleParams, dt: float, w: _Wheels):
    """The wheels: ``step()`` turns each wheel under its drive torque, tyre force and friction
    brake (a Coulomb element, implicit, so it holds a wheel at ω = 0 up to its capacity), then
    relaxes the transient slip toward the new wheel speed (implicit in the decay term)."""
    Jw, radii = p.wheel_inertia_kgm2, list(p.radii)
    sig_x, sig_y = p.tyre.relax_x_m, p.tyre.relax_y_m
    dt_jw, dt_sx, dt_sy = dt / Jw, dt / sig_x, dt / sig_y
    om, kap, alp, fx, tdr, tbc = w.om, w.kap, w.alp, w.fx, w.tdr, w.tbc
    vc_x, vc_y, tb_act = w.vcx, w.vcy, w.tb_act

    def step():
        for i in range(4):
            ri, vcx = radii[i], vc_x[i]
            w_free = om[i] + dt_jw * (tdr[i] - fx[i] * ri)
            cap = dt_jw * tbc[i]
            if abs(w_free) <= cap:
                tb_act[i] = w_free * Jw / dt
                om_new = 0.0
            else:
                sgn = 1.0 if w_free > 0 else -1.0
                tb_act[i] = sgn * tbc[i]
                om_new = w_free - sgn * cap
            decay = dt * abs(vcx)
            k = (kap[i] + dt_sx * (om_new * ri - vcx)) / (1.0 + decay / sig_x)
            a = (alp[i] - dt_sy * vc_y[i]) / (1.0 + decay / sig_y)
            if k > 5.0:
                k = 5.0
            elif k < -5.0:
                k = -5.0
            if a > 2.0:
                a = 2.0
            elif a < -2.0:
                a = -2.0
            kap[i], alp[i] = k, a
            om[i] = om_new

    return step


def _brake_heat_step(p: VehicleParams, dt_ctl: float, w: _Wheels):
    """The discs' temperature (minutes) and the brake gains' fade, every control period:
    ``step(ω at the step's start)``."""
    B = p.brakes
    kb0, heat_c = list(B.gain_nm_per_pa), list(B.heat_capacity_j_per_k)
    cooling, ambient, fade, ref = B.cooling_w_per_k, B.ambient_temp_c, B.fade_per_kelvin, B.reference_temp_c
    temp, kb, tb_act = w.temp, w.kb, w.tb_act

    def step(om):
        for i in range(4):
            temp[i] += dt_ctl * (abs(tb_act[i] * om[i]) - cooling * (temp[i] - ambient)) / heat_c[i]
            kb[i] = kb0[i] * (1.0 + fade * (temp[i] - ref))

    return step


def _body_step(p: VehicleParams, w: _Wheels, wind_east_north: tuple[float, float]):
    """The body (eqs. 3.23–3.25): ``step(cos δ, sin δ, v_x, ψ, θ, m, l_f, l_r, y_cg, I_z)`` sums the
    ground forces (each wheel's tyre force less its rolling resistance along the wheel heading,
    rotated into the body frame, front wheels by δ, with its moment about the CoG), takes off the
    drag and the grade force and returns ``(ΣF_x, ΣF_y, a_x, a_y, ṙ, F_drag, F_roll, F_grade)``."""
    fr, half_tw = p.rolling_resistance, 0.5 * p.track_width_m
    half_rho_cda = 0.5 * p.air_density * p.drag_area_m2
    wind_e, wind_n = wind_east_north
    fx, fy, fz, vc_x = w.fx, w.fy, w.fz, w.vcx
    sin, cos, tanh = math.sin, math.cos, math.tanh

    def step(cd, sd, vx, psi, theta, m, lf, lr, ycg, Iz):
        ylw, yrw = half_tw - ycg, -half_tw - ycg
        FX = FY = MZ = froll = 0.0
        for i in range(4):
            frr = fr * fz[i] * tanh(vc_x[i] / 0.3)
            froll += frr
            fxn, fyi = fx[i] - frr, fy[i]
            if i < 2:
                fbx = fxn * cd - fyi * sd
                fby = fxn * sd + fyi * cd
            else:
                fbx, fby = fxn, fyi
            FX += fbx
            FY += fby
            MZ += (lf if i < 2 else -lr) * fby - (ylw if i % 2 == 0 else yrw) * fbx
        rel = vx - (wind_e * cos(psi) + wind_n * sin(psi))   # air speed along the body x
        fdrag = half_rho_cda * rel * abs(rel)
        fgrade = m * G * sin(theta)
        ax = (FX - fdrag - fgrade) / m          # = v̇_x − r v_y  (CoG acceleration, body x)
        return FX, FY, ax, FY / m, MZ / Iz, fdrag, froll, fgrade     # a_y = v̇_y + r v_x

    return step


def _truth_step(p: VehicleParams, w: _Wheels, truth: np.ndarray):
    """The truth record: ``step(row, t, ...)`` writes one row of :data:`TRUTH_COLUMNS`."""
    T, mf, mr = p.tyre, p.front, p.rear
    Gf, Gr = mf.gear_ratio, mr.gear_ratio
    cos, atan, exp = math.cos, math.atan, math.exp

    def step(row, t, xe, yn, psi, dist, vx, vy, r, ax, ay, rdot, theta, delta, o0, o1, o2, o3,
             fdrag, froll, fgrade, Tmf, Tmr, m, lf, ycg, hcg, Iz):
        fx, fy, fz, ks = w.fx, w.fy, w.fz, w.ks
        cs = [cos(T.cxa * atan(T.rbx1 * w.slip_a[i])) * fz[i] * T.pkx1
              * exp(T.pkx3 * (fz[i] - T.fz0) / T.fz0) * ks[i] for i in range(4)]
        truth[row] = (
            t, xe, yn, psi, dist, vx, vy, r, ax, ay, rdot, theta, delta,
            o0, o1, o2, o3, *w.mu, *w.slip_k, *w.slip_a, *fx, *fy, *fz, *w.tb_act, *w.tdr, *w.kb,
            *cs, *w.pr,
            fx[0] + fx[1], fx[2] + fx[3], fy[0] + fy[1], fy[2] + fy[3], cs[0] + cs[1], cs[2] + cs[3],
            fdrag, froll, fgrade,
            Tmf, (1.0 + mf.torque_gain_error) * Tmf + mf.torque_offset_nm,
            Tmr, (1.0 + mr.torque_gain_error) * Tmr + mr.torque_offset_nm,
            Gf * 0.5 * (o0 + o1), Gr * 0.5 * (o2 + o3),
            m, lf, ycg, hcg, Iz)

    return step


def simulate(p: VehicleParams, road: Road, driver: Driver, duration_s: float, load: LoadCase,
             dt: float = 0.001, control_every: int = 10, record_every: int = 10,
             init: Optional[InitialState] = None, wind_east_north: tuple[float, float] = (0.0, 0.0),
             progress: Optional[Callable[[float], None]] = None,
             src_buffer: Optional[array] = None) -> KernelOutput:
    """Integrate the vehicle for ``duration_s`` under ``driver`` (called every ``control_every``
    steps with an :class:`Observation`, returning a :class:`Command`).

    ``src_buffer``: an empty ``array("f")`` to record the sensor-source rows into, so a driver
    can read the rows recorded so far while the run goes on (the closed loop,
    :mod:`canest.sim.closed_loop`); by default a private one."""
    init = init or InitialState()
    n = int(round(duration_s / dt))
    n_rec = (n + record_every - 1) // record_every
    src_buf = array("f") if src_buffer is None else src_buffer   # rows of SRC_COLUMNS, appended
    tru = np.zeros((n_rec, len(TRUTH_COLUMNS)), dtype=np.float64)
    ld = _load_values(p, load)
    load_changes = [(0.0, load, ld[0])]
    w = _Wheels.at_start(p, init.v_x, ld[0])
    steps = _Steps(_surface_step(road, w), _Controls(p, driver, w, load_changes).step,
                   _actuator_step(p, dt, w), _vertical_load_step(p, w), _tyre_force_step(p, w),
                   _wheel_step(p, dt, w), _brake_heat_step(p, dt * control_every, w),
                   _body_step(p, w, wind_east_north), _truth_step(p, w, tru))
    _run(p, road, w, steps, ld, init, n, dt, control_every, record_every, src_buf, progress)
    src = np.frombuffer(src_buf, dtype=np.float32).reshape(n, len(SRC_COLUMNS))
    return KernelOutput(dt=dt, src=src, truth=tru, load_changes=load_changes)


class _Steps(NamedTuple):
    """One run's steps, in the order :func:`_run` takes them."""

    surfaces: Callable
    control: Callable
    actuate: Callable
    vertical_loads: Callable
    tyre_forces: Callable
    turn_wheels: Callable
    heat_brakes: Callable
    body: Callable
    record_truth: Callable


def _run(p: VehicleParams, road: Road, w: _Wheels, steps: _Steps, ld: tuple, init: InitialState,
         n: int, dt: float, control_every: int, record_every: int, src_buf: array,
         progress: Optional[Callable[[float], None]]) -> None:
    """The loop: ``n`` steps of the road, the controllers, the actuators, the vertical loads, the
    tyres, the wheels, the body, the record (state at t, forces of this step) and the
    integration of the body (semi-implicit Euler)."""
    surfaces, control, actuate, vertical_loads, tyre_forces, turn_wheels, heat_brakes, body, record_truth = steps
    grade_piece, sin, cos = road.grade_piece, math.sin, math.cos
    # a row of SRC_COLUMNS as native float32: the bytes array("f").extend stores, packed faster
    append_src, pack_src = src_buf.frombytes, struct.Struct(f"@{len(SRC_COLUMNS)}f").pack
    half_gf, half_gr = p.front.gear_ratio * 0.5, p.rear.gear_ratio * 0.5
    om, pr = w.om, w.pr
    inr, m, lf, lr, ycg, hcg, Iz = ld
    vx, vy, r, psi, xe, yn, dist = init.v_x, 0.0, 0.0, init.heading, init.x_east, init.y_north, 0.0
    Tmf = Tmr = delta = FXg = FYg = ax_prev = 0.0
    g_lo, g_hi, g_ref, g_th0, dtheta_ds = 1.0, 0.0, 0.0, 0.0, 0.0
    seg_f = seg_r = (1.0, 0.0)   # empty: look up on the first step
    prog_every = max(1, n // 200)
    for k in range(n):
        t = k * dt
        o0, o1, o2, o3 = om
        if not (g_lo <= dist < g_hi):                  # the road under the car: its grade,
            g_lo, g_hi, g_ref, g_th0, dtheta_ds = grade_piece(dist)
        theta = g_th0 + dtheta_ds * (dist - g_ref)
        sf, sr = dist + lf, dist - lr                  # the surface under each axle
        if not (seg_f[0] <= sf < seg_f[1] and seg_r[0] <= sr < seg_r[1]):
            seg_f, seg_r = surfaces(sf, sr)
        ctl_step = k % control_every == 0
        if ctl_step:
            cmd, tf_cmd, tr_cmd, p_cmd, d_cmd, new_load = control(t, vx, vy, r, ax_prev, dist, theta, inr)
            if new_load is not None:
                inr, m, lf, lr, ycg, hcg, Iz = new_load
        Tmf, Tmr, delta = actuate(Tmf, Tmr, delta, tf_cmd, tr_cmd, d_cmd, p_cmd)
        vertical_loads(cos(theta), m, lr, ycg, hcg, FXg, FYg)
        cd, sd = cos(delta), sin(delta)
        tyre_forces(vx, vy, r, cd, sd, lf, lr, ycg)
        turn_wheels()
        if ctl_step:
            heat_brakes((o0, o1, o2, o3))
        FXg, FYg, ax, ay, rdot, fdrag, froll, fgrade = body(cd, sd, vx, psi, theta, m, lf, lr, ycg, Iz)
        append_src(pack_src(o0, o1, o2, o3, vx, vy, r, rdot, ax, ay, theta, -dtheta_ds * vx, xe, yn, psi,
                            delta, Tmf, Tmr, half_gf * (o0 + o1), half_gr * (o2 + o3), pr[0], pr[1], pr[2],
                            pr[3], cmd.accel_pedal, cmd.brake_pedal, cmd.abs_active, cmd.esc_active,
                            cmd.tcs_active, cmd.gear, cmd.drive_mode, lf, ycg))
        if k % record_every == 0:
            record_truth(k // record_every, t, xe, yn, psi, dist, vx, vy, r, ax, ay, rdot, theta, delta,
                         o0, o1, o2, o3, fdrag, froll, fgrade, Tmf, Tmr, m, lf, ycg, hcg, Iz)
        vx += dt * (ax + r * vy)
        vy += dt * (ay - r * vx)
        r += dt * rdot
        psi += dt * r
        cps, sps = cos(psi), sin(psi)
        xe += dt * (vx * cps - vy * sps)
        yn += dt * (vx * sps + vy * cps)
        dist += dt * vx
        ax_prev = ax
        if progress is not None and k % prog_every == 0:
            progress(k / n)
