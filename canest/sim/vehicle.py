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
"""
from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Callable, Optional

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

    T = p.tyre
    mu_at, _grade_at = road.lookup()
    seg_bounds = road.segment_bounds
    seg_f = seg_r = (1.0, 0.0)   # empty: look up on the first step
    grade_piece = road.grade_piece
    g_lo, g_hi, g_ref, g_th0, dtheta_ds = 1.0, 0.0, 0.0, 0.0, 0.0
    L, tw = p.wheelbase_m, p.track_width_m
    Jw = p.wheel_inertia_kgm2
    radii = list(p.radii)
    fr = p.rolling_resistance
    half_rho_cda = 0.5 * p.air_density * p.drag_area_m2
    lam_f = p.roll_stiffness_front
    kys = [p.ky_scale_front, p.ky_scale_front, p.ky_scale_rear, p.ky_scale_rear]
    sig_x, sig_y = T.relax_x_m, T.relax_y_m
    c_lo_x, c_lo_y, v_low = T.low_speed_damping_x, T.low_speed_damping_y, T.v_low
    Gf, Gr = p.front.gear_ratio, p.rear.gear_ratio
    mf, mr = p.front, p.rear
    a_mf = 1.0 - math.exp(-dt / mf.time_constant_s)
    a_mr = 1.0 - math.exp(-dt / mr.time_constant_s)
    B = p.brakes
    a_p = 1.0 - math.exp(-dt / B.pressure_time_constant_s)
    a_b = 1.0 - math.exp(-dt / B.torque_time_constant_s)
    a_d = 1.0 - math.exp(-dt / 0.04)      # steering actuator (EPS) lag
    kb0 = list(B.gain_nm_per_pa)
    heat_c = list(B.heat_capacity_j_per_k)
    wind_e, wind_n = wind_east_north
    mf_fn = scalar_forces(T)
    sin, cos, atan, tanh, exp = math.sin, math.cos, math.atan, math.tanh, math.exp

    def set_load(lc: LoadCase):
        inr = inertia_of(p, lc)
        return inr, inr.mass_kg, inr.cog_x_m, L - inr.cog_x_m, inr.cog_y_m, inr.cog_height_m, inr.yaw_inertia_kgm2

    inr, m, lf, lr, ycg, hcg, Iz = set_load(load)
    load_changes = [(0.0, load, inr)]

    # state
    vx, vy, r = init.v_x, 0.0, 0.0
    psi, xe, yn, dist = init.heading, init.x_east, init.y_north, 0.0
    om = [vx / radii[i] for i in range(4)]
    kap = [0.0] * 4
    alp = [0.0] * 4
    Tmf = Tmr = 0.0
    pr = [0.0] * 4          # line pressures
    tbc = [0.0] * 4         # brake torque capacity
    temp = [B.initial_temp_c] * 4
    delta = 0.0
    FXg = 0.0               # ground forces of the previous step (for load transfer)
    FYg = 0.0
    ax_prev = 0.0
    fz = list(inr.static_wheel_loads(p))
    obs = Observation(inertia=inr)
    cmd = Command()
    fx = [0.0] * 4
    fy = [0.0] * 4
    tb_act = [0.0] * 4
    tdr = [0.0] * 4
    mu_w = [1.0] * 4
    ks_w = [1.0] * 4
    slip_k = [0.0] * 4
    slip_a = [0.0] * 4
    kb = [kb0[i] * (1.0 + B.fade_per_kelvin * (B.initial_temp_c - B.reference_temp_c)) for i in range(4)]
    dt_ctl = dt * control_every
    pitch_rate = 0.0
    rec_i = 0
    prog_every = max(1, n // 200)

    for k in range(n):
        t = k * dt
        o0, o1, o2, o3 = om
        # ---------------- road under each wheel ----------------
        if not (g_lo <= dist < g_hi):
            g_lo, g_hi, g_ref, g_th0, dtheta_ds = grade_piece(dist)
        theta = g_th0 + dtheta_ds * (dist - g_ref)
        sf, sr = dist + lf, dist - lr
        if not (seg_f[0] <= sf < seg_f[1] and seg_r[0] <= sr < seg_r[1]):
            seg_f, seg_r = seg_bounds(sf), seg_bounds(sr)
            for i in range(4):
                mu_w[i], ks_w[i] = mu_at(sf if i < 2 else sr, i % 2 == 1)
        # ---------------- controllers ----------------
        ctl_step = k % control_every == 0
        if ctl_step:
            obs.t, obs.v_x, obs.v_y, obs.yaw_rate, obs.a_x = t, vx, vy, r, ax_prev
            obs.distance, obs.grade = dist, theta
            obs.omega[:] = om
            obs.slip[:] = slip_k
            obs.fz[:] = fz
            obs.fx[:] = fx
            obs.mu[:] = mu_w
            obs.motor_speed_front = Gf * 0.5 * (om[0] + om[1])
            obs.motor_speed_rear = Gr * 0.5 * (om[2] + om[3])
            obs.inertia = inr
            cmd = driver(obs)
            if cmd.load is not None:
                inr, m, lf, lr, ycg, hcg, Iz = set_load(cmd.load)
                load_changes.append((t, cmd.load, inr))
                obs.inertia = inr
                cmd.load = None
            # motor limits: torque and power at the present motor speed
            wmf = abs(obs.motor_speed_front) + 1e-3
            wmr = abs(obs.motor_speed_rear) + 1e-3
            tf_cmd = min(cmd.motor_torque_front, mf.torque_max_nm, mf.power_max_w / wmf)
            tf_cmd = max(tf_cmd, -mf.regen_torque_max_nm, -mf.regen_power_max_w / wmf)
            tr_cmd = min(cmd.motor_torque_rear, mr.torque_max_nm, mr.power_max_w / wmr)
            tr_cmd = max(tr_cmd, -mr.regen_torque_max_nm, -mr.regen_power_max_w / wmr)
            p_cmd = [max(0.0, x) for x in cmd.brake_pressure]
            d_cmd = cmd.delta
        # ---------------- actuators (exact first-order steps) ----------------
        Tmf += (tf_cmd - Tmf) * a_mf
        Tmr += (tr_cmd - Tmr) * a_mr
        delta += (d_cmd - delta) * a_d
        for i in range(4):
            pr[i] += (p_cmd[i] - pr[i]) * a_p
            tbc[i] += (kb[i] * pr[i] - tbc[i]) * a_b
        tdr[0] = tdr[1] = 0.5 * Gf * Tmf
        tdr[2] = tdr[3] = 0.5 * Gr * Tmr
        # ---------------- vertical loads (quasi-static, previous step's ground forces) ----------
        cth, sth = cos(theta), sin(theta)
        fzf = (m * G * cth * lr - hcg * FXg) / L
        fzr = m * G * cth - fzf
        left = 0.5 + ycg / tw
        dff = lam_f * hcg * FYg / tw
        dfr = (1.0 - lam_f) * hcg * FYg / tw
        fz[0] = max(0.0, fzf * left - dff)
        fz[1] = max(0.0, fzf * (1.0 - left) + dff)
        fz[2] = max(0.0, fzr * left - dfr)
        fz[3] = max(0.0, fzr * (1.0 - left) + dfr)
        # ---------------- tyres ----------------
        cd, sd = cos(delta), sin(delta)
        ylw, yrw = 0.5 * tw - ycg, -0.5 * tw - ycg
        FX = FY = MZ = 0.0
        froll = 0.0
        FYf = FYr = 0.0
        blend_v = abs(vx)
        w_lo = 0.5 * (1.0 + cos(math.pi * blend_v / v_low)) if blend_v < v_low else 0.0
        for i in range(4):
            xi = lf if i < 2 else -lr
            yi = ylw if i % 2 == 0 else yrw
            vwx = vx - r * yi
            vwy = vy + r * xi
            if i < 2:
                vcx = vwx * cd + vwy * sd
                vcy = -vwx * sd + vwy * cd
            else:
                vcx, vcy = vwx, vwy
            ri = radii[i]
            fzi = fz[i]
            fxi, fyi = mf_fn(kap[i], alp[i], fzi, mu_w[i], ks_w[i], ks_w[i] * kys[i])
            if w_lo > 0.0:
                # never beyond the tyre's peak force D = μ (1 + p_D2 df_z) F_z
                dfz = (fzi - T.fz0) / T.fz0
                lim = mu_w[i] * fzi * (1.0 + T.pdx2 * dfz)
                fxi = min(lim, max(-lim, fxi + w_lo * c_lo_x * (om[i] * ri - vcx)))
                lim = mu_w[i] * fzi * (1.0 + T.pdy2 * dfz)
                fyi = min(lim, max(-lim, fyi - w_lo * c_lo_y * vcy))
            fx[i], fy[i] = fxi, fyi
            # kinematic slip (truth) with a small floor on the speed
            den = abs(vcx) if abs(vcx) > 0.1 else 0.1
            slip_k[i] = (om[i] * ri - vcx) / den
            slip_a[i] = -atan(vcy / den)
            # rolling resistance along the wheel heading
            frr = fr * fzi * tanh(vcx / 0.3)
            froll += frr
            fxn = fxi - frr
            # wheel (Coulomb brake, implicit)
            w_free = om[i] + dt / Jw * (tdr[i] - fxi * ri)
            cap = dt / Jw * tbc[i]
            if abs(w_free) <= cap:
                tb_act[i] = w_free * Jw / dt
                om_new = 0.0
            else:
                sgn = 1.0 if w_free > 0 else -1.0
                tb_act[i] = sgn * tbc[i]
                om_new = w_free - sgn * cap
            # transient slip, implicit in the decay term, with the new wheel speed
            kap[i] = (kap[i] + dt / sig_x * (om_new * ri - vcx)) / (1.0 + dt * abs(vcx) / sig_x)
            alp[i] = (alp[i] - dt / sig_y * vcy) / (1.0 + dt * abs(vcx) / sig_y)
            if kap[i] > 5.0:
                kap[i] = 5.0
            elif kap[i] < -5.0:
                kap[i] = -5.0
            if alp[i] > 2.0:
                alp[i] = 2.0
            elif alp[i] < -2.0:
                alp[i] = -2.0
            if ctl_step:
                # disc temperature (minutes) and the brake gain's fade, every control period
                temp[i] += dt_ctl * (abs(tb_act[i] * om[i]) - B.cooling_w_per_k * (temp[i] - B.ambient_temp_c)) / heat_c[i]
                kb[i] = kb0[i] * (1.0 + B.fade_per_kelvin * (temp[i] - B.reference_temp_c))
            om[i] = om_new
            # body-frame components
            if i < 2:
                fbx = fxn * cd - fyi * sd
                fby = fxn * sd + fyi * cd
                FYf += fyi
            else:
                fbx, fby = fxn, fyi
                FYr += fyi
            FX += fbx
            FY += fby
            MZ += xi * fby - yi * fbx
        rel = vx - (wind_e * cos(psi) + wind_n * sin(psi))   # air speed along the body x
        fdrag = half_rho_cda * rel * abs(rel)
        fgrade = m * G * sth
        ax = (FX - fdrag - fgrade) / m          # = v̇_x − r v_y  (CoG acceleration, body x)
        ay = FY / m                             # = v̇_y + r v_x
        rdot = MZ / Iz
        FXg, FYg = FX, FY
        # ---------------- record (state at t, forces of this step) ----------------
        pitch_rate = -dtheta_ds * vx          # ISO 8855: positive nose-down
        src_buf.extend((o0, o1, o2, o3, vx, vy, r, rdot, ax, ay, theta, pitch_rate, xe, yn, psi, delta,
                  Tmf, Tmr, Gf * 0.5 * (o0 + o1), Gr * 0.5 * (o2 + o3), pr[0], pr[1], pr[2], pr[3],
                  cmd.accel_pedal, cmd.brake_pedal, cmd.abs_active, cmd.esc_active, cmd.tcs_active,
                  cmd.gear, cmd.drive_mode, lf, ycg))
        if k % record_every == 0:
            cs = [cos(T.cxa * atan(T.rbx1 * slip_a[i])) * fz[i] * T.pkx1
                  * exp(T.pkx3 * (fz[i] - T.fz0) / T.fz0) * ks_w[i] for i in range(4)]
            tru[rec_i] = (
                t, xe, yn, psi, dist, vx, vy, r, ax, ay, rdot, theta, delta,
                o0, o1, o2, o3, *mu_w, *slip_k, *slip_a, *fx, *fy, *fz, *tb_act, *tdr, *kb, *cs, *pr,
                fx[0] + fx[1], fx[2] + fx[3], fy[0] + fy[1], fy[2] + fy[3], cs[0] + cs[1], cs[2] + cs[3],
                fdrag, froll, fgrade,
                Tmf, (1.0 + mf.torque_gain_error) * Tmf + mf.torque_offset_nm,
                Tmr, (1.0 + mr.torque_gain_error) * Tmr + mr.torque_offset_nm,
                Gf * 0.5 * (o0 + o1), Gr * 0.5 * (o2 + o3),
                m, lf, ycg, hcg, Iz)
            rec_i += 1
        # ---------------- integrate the body ----------------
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
    src = np.frombuffer(src_buf, dtype=np.float32).reshape(n, len(SRC_COLUMNS))
    return KernelOutput(dt=dt, src=src, truth=tru, load_changes=load_changes)
