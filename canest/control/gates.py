"""The excitation planner's safety gates: when a ramp may start, and when it must stop.

Entry gates (each named, thresholds in ``[planner]``, :class:`canest.config.Planner`):
``signals`` (every input valid and refreshed within ``max_signal_age_s``, both motors' torque
mapped), ``steering``,
``yaw_rate``, ``lateral_accel`` (straight driving), ``long_accel`` (near-constant speed),
``grade`` (the recent mean pitch rate, τ 0.5 s: a steady road grade),
``speed_window``, ``accel_pedal``, ``brake`` (small driver inputs), ``abs``, ``esc``, ``tcs`` (no
stability-system activity), ``recent_estimate`` (no valid μ within ``refresh_time_s`` *and*
``refresh_distance_m``), ``cooldown``, ``crlb`` (a ramp within the torque and rate limits meets
``target_std_mu``) and ``enabled``.

Abort conditions (RAMP and DONE; each drops the request at once, the reason is published):
the entry gates that are instantaneous (signals — also a motor torque beyond what a tyre can
transmit, or a wheel the velocity estimator distrusts —, steering, yaw rate, a_y, speed window,
pedal, brake — during a brake hold the rear pressures up to the recent requests —, ABS/ESC/TCS),
and, relative to the ramp start, ``accel_pedal`` change, ``speed_change``
(v̂ₜ₀ + ∫(a_x − β̂) dt), ``heading_change`` (∫ (r − r_ref) dt: the yaw the driver did not steer, r_ref = v δ/(L + K v²),
the gyro offset seen while armed removed), ``lateral_deviation`` (∫ v sin ψ dt), ``grade_change``
(∫ pitch rate dt: a grade change would read as acceleration in the ramp's velocity),
``front_slip``/``rear_slip`` against that velocity, and ``fault`` (the measured front motor
torque does not follow the request, the rear brake lines do not follow a brake hold's, a gap in
the ticks, an internal error).

Each gate is a function of the tick's inputs (and the planner's options ``opt``, a
:class:`canest.config.Planner`, and vehicle constants ``vc``); the planner
(:mod:`canest.control.planner`) holds the state the ramp-relative conditions integrate.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

from ..estimators._common import WHEELS, VehicleConstants, finite
from ..estimators.base import Estimate, TickInputs

#: ABORT_REASON codes of CANEST_EXCITATION_REQ (0: none)
ABORT_CODES = {"steering": 1, "yaw_rate": 2, "lateral_accel": 3, "lateral_deviation": 4,
               "heading_change": 5, "speed_window": 6, "speed_change": 7, "accel_pedal": 8,
               "brake": 9, "abs": 10, "esc": 11, "tcs": 12, "front_slip": 13, "rear_slip": 14,
               "signals": 15, "fault": 16, "long_accel": 17, "disabled": 18, "grade_change": 19}

REQUIRED = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "yaw_rate",
            "steering_wheel_angle", "accel_x", "accel_y")
#: checked when the config maps them (a car without the signal cannot report that input)
CHECKED_IF_MAPPED = ("accel_pedal", "brake_pedal", "brake_pressure", "brake_pressure_fl",
                     "brake_pressure_fr", "brake_pressure_rl", "brake_pressure_rr", "abs_active",
                     "esc_active", "tcs_active", "em_torque_front", "em_torque_rear", "pitch_rate")
BRAKE_ROLES = ("brake_pressure", "brake_pressure_fl", "brake_pressure_fr", "brake_pressure_rl",
               "brake_pressure_rr")
#: entry gates in the order they are reported (the first failing one is ``blocked_by``)
ENTRY_GATES = ("enabled", "signals", "speed_window", "steering", "yaw_rate", "lateral_accel",
               "long_accel", "grade", "accel_pedal", "brake", "abs", "esc", "tcs", "cooldown",
               "recent_estimate", "crlb")
#: the instantaneous gates that also abort a running excitation
INSTANT_GATES = ("signals", "speed_window", "steering", "yaw_rate", "lateral_accel", "accel_pedal",
                 "brake", "abs", "esc", "tcs")
#: a motor torque whose wheel force would exceed this × the wheel's static load is no measurement
#: (a sensor at full scale): the ``signals`` gate fails (as tyre_forces' max_fx_per_static_load)
MAX_FX_PER_STATIC_LOAD = 2.5


def _small(u: TickInputs, role: str, lim: float) -> bool:
    x = u.get(role)
    return finite(x) and abs(x) <= lim


def _flag_off(u: TickInputs, role: str) -> bool:
    return (not u.has(role)) or (finite(u.get(role)) and u.get(role) < 0.5)


def instant_gates(u: TickInputs, o, vc: VehicleConstants) -> dict[str, bool]:
    """The gates that hold or fail from this tick's signals alone."""

    def fresh(role):
        return u.valid(role) and u.age(role) <= o.max_signal_age_s

    # both motors must be there to act with (a combustion car, e.g., never arms)
    sig = (all(fresh(r) for r in REQUIRED) and all(fresh(r) for r in CHECKED_IF_MAPPED if u.has(r))
           and u.has("em_torque_front") and u.has("em_torque_rear"))
    v = 0.25 * sum(u.get(f"wheel_speed_{w}") for w in WHEELS) * vc.R
    pedal = (not u.has("accel_pedal")) or _small(u, "accel_pedal", o.max_accel_pedal)
    brake = (all(_small(u, r, o.max_brake_pressure_pa) for r in BRAKE_ROLES if u.has(r))
             and _flag_off(u, "brake_pedal"))
    return {"signals": sig,
            "speed_window": finite(v) and o.min_speed_mps <= v <= o.max_speed_mps,
            "steering": _small(u, "steering_wheel_angle", o.max_steering_wheel_angle_rad),
            "yaw_rate": _small(u, "yaw_rate", o.max_yaw_rate_rad_s),
            "lateral_accel": _small(u, "accel_y", o.max_lateral_accel_mps2),
            "accel_pedal": pedal, "brake": brake,
            "abs": _flag_off(u, "abs_active"), "esc": _flag_off(u, "esc_active"),
            "tcs": _flag_off(u, "tcs_active")}


def trusted(u: TickInputs, upstream: Mapping[str, Estimate], vc: VehicleConstants) -> bool:
    """Inputs that are valid and fresh but not measurements: a motor torque beyond what a
    tyre can transmit (a sensor at full scale), or a wheel the velocity estimator no longer
    trusts (``slip_<w>`` invalid while ``vx_mps`` is valid: frozen or jumping)."""
    share = ((vc.L - vc.l_f) / vc.L, vc.l_f / vc.L)
    for k, (role, i) in enumerate((("em_torque_front", vc.i_f), ("em_torque_rear", vc.i_r))):
        if u.has(role):
            tq = u.get(role)
            static = 0.5 * vc.m * vc.g * share[k]       # one wheel's static load
            if finite(tq) and abs(tq) * i / 2.0 / vc.R > MAX_FX_PER_STATIC_LOAD * static:
                return False
    ve = upstream.get("vx_mps")
    if ve is not None and ve.valid:
        for w in WHEELS:
            e = upstream.get(f"slip_{w}")
            if e is not None and not e.valid:
                return False
    return True


def brake_gate(u: TickInputs, o, allow_pa: float) -> bool:
    """``brake`` during a brake hold: the front pressures and the brake pedal as before, the
    rear pressures (and a single line pressure) up to the recent requests plus the limit."""
    rear = ("brake_pressure", "brake_pressure_rl", "brake_pressure_rr")
    ok = all(_small(u, r, o.max_brake_pressure_pa + (allow_pa if r in rear else 0.0))
             for r in BRAKE_ROLES if u.has(r))
    return ok and _flag_off(u, "brake_pedal")


def tcs_near(slip_hist: Sequence[tuple[float, float]], v: float, o) -> bool:
    """The highest front wheel slip (``slip_hist``: recent ``(t, slip)``), extrapolated
    ``slip_lead_s`` ahead by its rate over the last 0.1 s, reaches the car's TCS threshold less
    ``tcs_slip_margin`` (the ramp ends before the car's traction control would cut it)."""
    h = [(tt, x) for tt, x in slip_hist if finite(x)]
    if not h:
        return False
    s_now = h[-1][1]
    rate = 0.0
    if len(h) >= 5:
        tm = sum(tt for tt, _ in h) / len(h)
        xm = sum(x for _, x in h) / len(h)
        den = sum((tt - tm) ** 2 for tt, _ in h)
        if den > 0:
            rate = max(0.0, sum((tt - tm) * (x - xm) for tt, x in h) / den)
    thr = max(o.tcs_slip_threshold, o.tcs_min_slip_speed_mps / max(v, 1.0)) - o.tcs_slip_margin
    return s_now + rate * o.slip_lead_s >= thr


def yaw_ref(u: TickInputs, v: float, o, vc: VehicleConstants) -> float:
    """The yaw rate the driver's steering asks for, r_ref = v δ / (L + K v²) (the reference of
    ``heading_change``)."""
    sw = u.get("steering_wheel_angle")
    if not finite(sw, v):
        return math.nan
    return v * (sw / vc.i_s) / (vc.L + o.understeer_gradient * v * v)
