"""The excitation planner: when an active tyre excitation is allowed and useful, and its torques.

Albinsson (2015), sec. 3.6.3 (system-induced longitudinal excitation), ch. 6 (when it is safe to
start one, how to abort it) and Paper C (the manoeuvre): at a near-constant speed on a straight
road the front axle's torque is ramped while the rear axle regenerates the same force, so the
sum of the axle forces stays ≈ 0 (vehicle-force neutral) and the front tyres are driven into
their nonlinear range, where μ is identifiable. The friction estimator
(:mod:`.friction`) detects the window from the signals and fits it; the planner only decides
and requests.

State machine (one step per chain tick, after ``friction``)::

    IDLE ──all entry gates hold──▶ ARMED ──held arm_s──▶ RAMP ──peak torque or target slip──▶ DONE
      ▲                              │ a gate fails          │ abort condition                │ ramp down
      │                              ▼                       ▼                                ▼
      └──── cooldown_s ───── COOLDOWN ◀── abort_hold_s ── ABORT ◀── abort condition ─────── (DONE)

Entry gates (each named, thresholds in ``[planner]``, :class:`canest.config.Planner`):
``signals`` (every input valid and refreshed within ``max_signal_age_s``, both motors' torque
mapped), ``steering``,
``yaw_rate``, ``lateral_accel`` (straight driving), ``long_accel`` (near-constant speed),
``grade`` (the recent mean pitch rate, τ 0.5 s: a steady road grade),
``speed_window``, ``accel_pedal``, ``brake`` (small driver inputs), ``abs``, ``esc``, ``tcs`` (no
stability-system activity), ``recent_estimate`` (no valid μ within ``refresh_time_s`` *and*
``refresh_distance_m``), ``cooldown``, ``crlb`` (a ramp within the torque and rate limits meets
``target_std_mu``) and ``enabled``.

The plan (sec. 3.6.2, eq. 3.33–3.36, :func:`.crlb.crlb`): the CRLB of μ from N samples of a ramp
up to the peak utilization u = |F_x|/(μF_z), the share of the friction limit (``util_of_mu`` of
:func:`.crlb.crlb`; the thesis's utilization |F_x|/F_z is u μ). With μ̂ (the larger of the
latest estimate and ``mu_prior``: a new road may grip better than the last one measured; a
slippery one ends the ramp at the target slip), Ĉ (the latest estimate, else
``slip_stiffness_per_load`` · F_z) and the front axle load F_z, the planner takes
the *smallest* u in [``min_utilization``, ``max_utilization``] for which some N ≤
``max_ramp_s`` · tick rate reaches ``target_std_mu``, and the smallest such N; the peak front
shaft torque is ``T = u μ̂ F_z R / i_f`` and the ramp rate ``T / (N Δt)``, both inside
``max_front_torque_nm``, ``max_rear_torque_nm`` · i_r/i_f, the motors' power at the present
speed (``max_front_power_w``, ``max_rear_power_w``) and ``max_ramp_rate_nms``. The rear
request is ``−T_f i_f / i_r`` (equal wheel radii: the axle forces cancel). When regeneration
(the rear torque or power at this speed) caps the plan and ``rear_brake_hold`` is set, the rear
friction brakes hold instead: ``BRAKE_REQ_REAR_BAR = T_f i_f / (2 k_b)`` on both rear lines
(k_b: brake_torque's learned ``brake_gain_rl/rr``, else ``rear_brake_gain_nm_per_pa``; at most
``max_rear_brake_pa``), the rear motor request 0 (eq. 3.26: T_B = k_b p per wheel).

The ramp ends (DONE) at the peak torque, at ``target_slip`` (the axle's mean slip), or before the
car's traction control would cut it: when the highest front wheel's slip, extrapolated
``slip_lead_s`` ahead by its rate over the last 0.1 s, reaches ``max(tcs_slip_threshold,
tcs_min_slip_speed_mps / v) − tcs_slip_margin``.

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

Outputs (estimates named as ``dbc/canest.dbc`` CANEST_EXCITATION_REQ's signals, lower case):
``torque_req_front_nm``, ``torque_req_rear_nm`` (N·m at the motor shafts, added to the driver's
demand), ``brake_req_rear_bar`` (Pa per rear line; 0 when the rear motor holds), ``req_state``, ``req_active``,
``req_abort``, ``abort_reason`` (codes :data:`ABORT_CODES`). They are always valid: the message is
a command, and "inactive, zero torque" is a valid one. The gateway sends them only when
``[gateway]`` enables actuation (listen-only by default).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from ._common import WHEELS, VehicleConstants, estimate, finite
from .base import Estimate, Estimator, TickInputs
from .crlb import crlb

log = logging.getLogger(__name__)

IDLE, ARMED, RAMP, DONE, ABORT, COOLDOWN = range(6)
STATE_NAMES = ("IDLE", "ARMED", "RAMP", "DONE", "ABORT", "COOLDOWN")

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
KEEP_ATTEMPTS = 500
INSTANT_GATES = ("signals", "speed_window", "steering", "yaw_rate", "lateral_accel", "accel_pedal",
                 "brake", "abs", "esc", "tcs")
#: a motor torque whose wheel force would exceed this × the wheel's static load is no measurement
#: (a sensor at full scale): the ``signals`` gate fails (as tyre_forces' max_fx_per_static_load)
MAX_FX_PER_STATIC_LOAD = 2.5


def planner_options(loaded_config: Any = None, **overrides):
    """The ``[planner]`` section (defaults when there is no config), with overrides applied."""
    from ..config import Planner

    model = getattr(loaded_config, "model", loaded_config)
    base = getattr(model, "planner", None) or Planner()
    if overrides:
        base = Planner(**{**base.model_dump(), **overrides})
    return base


@dataclass(frozen=True)
class Plan:
    """One planned ramp: peak utilization, samples, peak front shaft torque, ramp rate."""

    util: float
    samples: int
    duration_s: float
    peak_torque_nm: float
    rate_nms: float
    std_mu: float              # CRLB std of μ for (util, samples)
    mu: float                  # μ̂ the plan assumed
    slip_stiffness: float
    fz: float
    hold: str = "regen"        # the rear axle holds by "regen" (motor) or "brake" (friction brakes)
    brake_gain: float = math.nan   # N·m/Pa per rear wheel the brake hold assumes


def rear_brake_gain(opt, upstream: Optional[Mapping[str, Estimate]] = None) -> float:
    """A rear wheel's brake gain (N·m/Pa): the mean of brake_torque's learned ``brake_gain_rl``/
    ``_rr`` when both are valid, else ``opt.rear_brake_gain_nm_per_pa``."""
    g = []
    for w in ("rl", "rr"):
        e = (upstream or {}).get(f"brake_gain_{w}")
        if e is not None and e.valid and finite(e.value) and e.value > 0:
            g.append(e.value)
    return 0.5 * (g[0] + g[1]) if len(g) == 2 else opt.rear_brake_gain_nm_per_pa


def torque_cap(opt, vc: VehicleConstants, v: Optional[float] = None, hold: str = "regen",
               brake_gain: Optional[float] = None) -> float:
    """The largest front shaft torque the ramp may reach: the front limits, and the holding
    rear axle's — regeneration of ``T i_f / i_r`` by torque and, at speed ``v``, by power; or
    (``hold="brake"``) two rear brakes of ``brake_gain`` N·m/Pa at ``max_rear_brake_pa``."""
    front, rear = opt.max_front_torque_nm, opt.max_rear_torque_nm
    if v is not None and finite(v) and v > 0:
        front = min(front, opt.max_front_power_w / (v / vc.R * vc.i_f))
        rear = min(rear, opt.max_rear_power_w / (v / vc.R * vc.i_r))
    if hold == "brake":
        k = brake_gain if brake_gain is not None and finite(brake_gain) and brake_gain > 0 \
            else opt.rear_brake_gain_nm_per_pa
        return min(front, 2.0 * k * opt.max_rear_brake_pa / vc.i_f)
    return min(front, rear * vc.i_r / vc.i_f)


def plan_ramp(opt, mu: float, slip_stiffness: float, fz: float, vc: VehicleConstants,
              tick_hz: float, v: Optional[float] = None,
              brake_gain: Optional[float] = None) -> Optional[Plan]:
    """The smallest peak utilization, then the fewest samples, whose CRLB std of μ meets
    ``opt.target_std_mu`` inside the torque, power (at speed ``v``) and rate limits; None when
    none does. The rear axle holds by regeneration; when that caps the peak torque and
    ``opt.rear_brake_hold``, by the rear friction brakes (``hold="brake"``) instead."""
    if not (finite(mu, slip_stiffness, fz) and mu > 0 and slip_stiffness > 0 and fz > 0):
        return None
    t_regen = torque_cap(opt, vc, v)
    t_brake = torque_cap(opt, vc, v, "brake", brake_gain) if opt.rear_brake_hold else 0.0
    k_b = brake_gain if brake_gain is not None and finite(brake_gain) and brake_gain > 0 \
        else opt.rear_brake_gain_nm_per_pa
    t_cap = max(t_regen, t_brake)
    n_max = int(opt.max_ramp_s * tick_hz)
    n_min = max(int(math.ceil(opt.min_ramp_s * tick_hz)), 3)
    if n_max < n_min:
        return None
    u = opt.min_utilization
    while u <= opt.max_utilization + 1e-9:
        peak = u * mu * fz * vc.R / vc.i_f
        if peak > t_cap:
            return None          # a higher utilization needs even more torque
        lo = max(n_min, int(math.ceil(peak / opt.max_ramp_rate_nms * tick_hz)))   # rate limit
        if lo <= n_max:
            std = crlb(mu, slip_stiffness, fz, opt.force_noise_var_n2, util_of_mu=u, samples=n_max).std_mu
            if std <= opt.target_std_mu:
                hi = n_max       # bisect the fewest samples (the bound falls with N)
                s_lo = crlb(mu, slip_stiffness, fz, opt.force_noise_var_n2, util_of_mu=u, samples=lo).std_mu
                if s_lo <= opt.target_std_mu:
                    hi, std = lo, s_lo
                while hi - lo > 1 and hi != lo:
                    mid = (lo + hi) // 2
                    s = crlb(mu, slip_stiffness, fz, opt.force_noise_var_n2, util_of_mu=u, samples=mid).std_mu
                    if s <= opt.target_std_mu:
                        hi, std = mid, s
                    else:
                        lo = mid
                dur = hi / tick_hz
                hold = "regen" if peak <= t_regen else "brake"
                return Plan(round(u, 4), hi, dur, peak, peak / dur, std, mu, slip_stiffness, fz,
                            hold, k_b if hold == "brake" else math.nan)
        u += 0.05
    return None


class ExcitationPlanner(Estimator):
    """Decides and shapes active excitations; publishes the CANEST_EXCITATION_REQ signals."""

    name = "excitation"
    inputs = REQUIRED
    optional_inputs = CHECKED_IF_MAPPED + ("gps_latitude", "gps_longitude")

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 tick_hz: Optional[float] = None, **overrides):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = planner_options(loaded_config, **overrides)
        model = getattr(loaded_config, "model", None)
        self.tick_hz = float(tick_hz or getattr(getattr(model, "daemon", None), "tick_hz", 100.0) or 100.0)
        self.state = IDLE
        self.t_state = -math.inf
        self.t_prev: Optional[float] = None
        self.blocked_by = "signals"
        self.abort_reason = ""
        self.gates: dict[str, bool] = {}
        self.distance_m = 0.0
        self.t_last_mu = -math.inf
        self.d_last_mu = -math.inf
        self.pos_last_mu: Optional[tuple[float, float]] = None
        self._mu_seen = None
        self._mu_hat = (math.nan, math.nan)       # latest valid μ, C of the front axle
        self._plan_cache: dict[tuple, Optional[Plan]] = {}
        self.plan: Optional[Plan] = None
        self.attempts: list[dict] = []          # the last KEEP_ATTEMPTS ramps
        self.counts = {"excitations": 0, "aborts": 0}
        self.aborts_by_reason: dict[str, int] = {}
        self._cur: Optional[dict] = None
        self.torque_front = 0.0
        self.torque_rear = 0.0
        self.brake_rear_pa = 0.0                # requested rear line pressure (brake hold)
        self._brake_hist: list[tuple[float, float]] = []   # recent requests (the gate's allowance)
        self._slip_hist: list[tuple[float, float]] = []    # recent highest front wheel slip
        self._t_cool_end = -math.inf
        self._out: list[Estimate] = []
        # ramp reference (set when the ramp starts)
        self._t_ramp0 = self._v0 = self._v_int = self._psi = self._y = self._theta = 0.0
        # recent means (first-order, τ 0.5 s and 2 s) of the pitch rate and of the yaw rate the
        # driver did not steer: the grade gate, and the gyro offsets the ramp's integrals remove
        self._pitch_ema = self._yaw_ema = math.nan
        self._pitch_n = 0
        self._pitch_bias = self._yaw_bias = 0.0
        self._pedal0 = math.nan
        self._tq_front0 = math.nan
        self._t_done = 0.0
        self._tq_done = 0.0
        self.front_slip = self.rear_slip = math.nan

    # ---- per tick -------------------------------------------------------------------------------
    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        try:
            self._step(t, u, upstream)
        except Exception:   # any internal fault drops the request at once
            log.exception("excitation planner failed at t=%.3f", t)
            self._abort(t, "fault") if self.state in (RAMP, DONE) else self._idle_zero()
        self._out = self._outputs(t)
        return self._out

    def _idle_zero(self) -> None:
        self.torque_front = self.torque_rear = 0.0
        self.brake_rear_pa = 0.0

    def _step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> None:
        o = self.opt
        dt = 0.0 if self.t_prev is None else t - self.t_prev
        self.t_prev = t
        gap = not (0.0 <= dt <= 0.1)
        dt = min(max(dt, 0.0), 0.1)

        def up(name):
            e = upstream.get(name)
            return e.value if e is not None and e.valid and finite(e.value) else math.nan

        R = self.vc.R
        om = [u.get(f"wheel_speed_{w}") for w in WHEELS]
        v_hat = up("vx_mps")
        v_wheels = 0.25 * sum(om) * R if finite(*om) else math.nan
        v_now = v_hat if finite(v_hat) else v_wheels
        if finite(v_now):
            self.distance_m += abs(v_now) * dt
        self._track_friction(t, u, upstream)

        g = self._instant_gates(u)
        g["signals"] = g["signals"] and self._trusted(u, upstream)
        ramping = self.state in (RAMP, DONE)
        # ---- running excitation: abort conditions -------------------------------------------
        if ramping:
            a_x, r = u.get("accel_x"), u.get("yaw_rate")
            beta = up("accel_bias_x_mps2")
            beta = beta if finite(beta) else 0.0
            if finite(a_x):
                self._v_int += (a_x - beta) * dt
            r_ref = self._yaw_ref(u, self._v_int)
            if finite(r, r_ref):
                self._psi += (r - r_ref - self._yaw_bias) * dt
            q = u.get("pitch_rate")
            if finite(q):
                self._theta += (q - self._pitch_bias) * dt
            self._y += self._v_int * math.sin(self._psi) * dt
            vr = max(self._v_int, 1.0)
            self.front_slip = (0.5 * (om[0] + om[1]) * R - self._v_int) / vr if finite(om[0], om[1]) else math.nan
            self.rear_slip = (0.5 * (om[2] + om[3]) * R - self._v_int) / vr if finite(om[2], om[3]) else math.nan
            wheel_slip = (max(om[0], om[1]) * R - self._v_int) / vr if finite(om[0], om[1]) else math.nan
            self._slip_hist.append((t, wheel_slip))
            del self._slip_hist[:-10]
            # the brake hold: the rear pressures may read up to the recent requests (line lag)
            self._brake_hist = [(tb, pb) for tb, pb in self._brake_hist if t - tb <= 0.15]
            allow = max((pb for _, pb in self._brake_hist), default=0.0)
            if allow > 0.0:
                g["brake"] = self._brake_gate(u, allow)
            g["speed_window"] = g["speed_window"] and o.min_speed_mps <= self._v_int <= o.max_speed_mps
            rel = {
                "accel_pedal": not (finite(self._pedal0) and u.has("accel_pedal")
                                    and abs(u.get("accel_pedal") - self._pedal0) > o.max_accel_pedal_change),
                "speed_change": abs(self._v_int - self._v0) <= o.max_speed_change_mps,
                "heading_change": abs(self._psi) <= o.max_heading_change_rad,
                "lateral_deviation": abs(self._y) <= o.max_lateral_deviation_m,
                "grade_change": abs(self._theta) <= o.max_grade_change_rad,
                "front_slip": finite(self.front_slip) and self.front_slip <= o.max_slip,
                "rear_slip": finite(self.rear_slip) and self.rear_slip >= -o.max_rear_slip,
                "fault": not gap and not self._actuator_fault(t, u),
            }
            self.gates = {**g, **rel}
            if not o.enabled:
                self._abort(t, "disabled")
                return
            for name in INSTANT_GATES + tuple(rel):
                if not self.gates.get(name, True):
                    self._abort(t, name)
                    return
            if self.state == RAMP:
                tq = self.plan.rate_nms * (t - self._t_ramp0)
                tcs = self._tcs_near(self._v_int)
                if tq >= self.plan.peak_torque_nm or self.front_slip >= o.target_slip or tcs:
                    self._cur["end"] = ("peak_torque" if tq >= self.plan.peak_torque_nm else
                                        "target_slip" if self.front_slip >= o.target_slip else "tcs_margin")
                    self._set(DONE, t)
                    self._t_done, self._tq_done = t, min(tq, self.plan.peak_torque_nm)
                    tq = self._tq_done
                self._request(tq)
            else:
                tq = self._tq_done * (1.0 - (t - self._t_done) / o.ramp_down_s)
                if tq <= 0.0:
                    self._request(0.0)
                    self._finish(t, "done", "")
                    self._set(COOLDOWN, t)
                    self._t_cool_end = t + o.cooldown_s
                else:
                    self._request(tq)
            return
        # ---- not excited: zero request, entry gates ---------------------------------------------
        self._idle_zero()
        if self.state == ABORT:
            if t - self.t_state >= o.abort_hold_s:
                self._set(COOLDOWN, t)
            self.gates = g
            return
        a_x = u.get("accel_x")
        beta = up("accel_bias_x_mps2")
        g["long_accel"] = finite(a_x) and abs(a_x - (beta if finite(beta) else 0.0)) <= o.max_long_accel_mps2
        g["enabled"] = bool(o.enabled)
        g["signals"] = g["signals"] and finite(v_hat)
        g["speed_window"] = g["speed_window"] and finite(v_hat) and o.min_speed_mps <= v_hat <= o.max_speed_mps
        g["cooldown"] = t >= self._t_cool_end
        q = u.get("pitch_rate")
        if finite(q):
            self._pitch_ema = q if not finite(self._pitch_ema) else \
                self._pitch_ema + dt / (0.5 + dt) * (q - self._pitch_ema)
            self._pitch_n += 1
        else:
            self._pitch_ema, self._pitch_n = math.nan, 0
        er = u.get("yaw_rate") - self._yaw_ref(u, v_hat)
        if finite(er):
            self._yaw_ema = er if not finite(self._yaw_ema) else \
                self._yaw_ema + dt / (2.0 + dt) * (er - self._yaw_ema)
        # the recent mean pitch rate (one sample's gyro noise is larger than the limit; before
        # 0.5 s of samples it cannot tell, and arming lasts longer than that)
        g["grade"] = (not u.has("pitch_rate") or self._pitch_n < 0.5 * self.tick_hz
                      or abs(self._pitch_ema) <= o.max_pitch_rate_rad_s)
        g["recent_estimate"] = self._friction_stale(t, u)
        plan = None
        if all(g[k] for k in ENTRY_GATES if k != "crlb"):
            plan = self._plan_for(upstream, v_hat)
        g["crlb"] = plan is not None
        self.gates = g
        failing = [k for k in ENTRY_GATES if not g.get(k, False)]
        self.blocked_by = failing[0] if failing else ""
        if self.state == COOLDOWN:
            if g["cooldown"]:
                self._set(IDLE, t)
            return
        if failing:
            if self.state == ARMED:
                self._cur["end"] = f"disarmed: {self.blocked_by}"
                self._finish(t, "disarmed", self.blocked_by, keep=False)
                self._set(IDLE, t)
            return
        if self.state == IDLE:
            self._set(ARMED, t)
            self._cur = {"t_armed": t, "t_ramp": None, "t_end": None, "outcome": None, "reason": "",
                         "end": None, "plan": None, "peak_request_nm": 0.0}
            p = u.get("accel_pedal") if u.has("accel_pedal") else math.nan
            self._pedal0 = p
            return
        if self.state == ARMED and t - self.t_state >= o.arm_s:
            self.plan = plan
            self._cur["plan"] = {"util": plan.util, "samples": plan.samples,
                                 "duration_s": plan.duration_s, "peak_torque_nm": plan.peak_torque_nm,
                                 "rate_nms": plan.rate_nms, "crlb_std_mu": plan.std_mu,
                                 "mu_assumed": plan.mu, "fz_n": plan.fz, "hold": plan.hold,
                                 "brake_gain": plan.brake_gain}
            self._cur["t_ramp"] = t
            self._t_ramp0, self._v0, self._v_int = t, v_hat, v_hat
            self._psi = self._y = self._theta = 0.0
            self._slip_hist, self._brake_hist = [], []
            # the gyros' offsets as the recent means see them (the grade gate bounds the pitch's)
            self._pitch_bias = self._pitch_ema if finite(self._pitch_ema) else 0.0
            self._yaw_bias = self._yaw_ema if finite(self._yaw_ema) else 0.0
            p = u.get("accel_pedal") if u.has("accel_pedal") else math.nan
            self._pedal0 = p if finite(p) else self._pedal0
            self._tq_front0 = u.get("em_torque_front") if u.has("em_torque_front") else math.nan
            self._set(RAMP, t)
            self._request(0.0)

    # ---- gates -----------------------------------------------------------------------------------
    def _instant_gates(self, u: TickInputs) -> dict[str, bool]:
        """The gates that hold or fail from this tick's signals alone."""
        o = self.opt

        def fresh(role):
            return u.valid(role) and u.age(role) <= o.max_signal_age_s

        # both motors must be there to act with (a combustion car, e.g., never arms)
        sig = (all(fresh(r) for r in REQUIRED) and all(fresh(r) for r in CHECKED_IF_MAPPED if u.has(r))
               and u.has("em_torque_front") and u.has("em_torque_rear"))
        v = 0.25 * sum(u.get(f"wheel_speed_{w}") for w in WHEELS) * self.vc.R

        def small(role, lim):
            x = u.get(role)
            return finite(x) and abs(x) <= lim

        def flag_off(role):
            return (not u.has(role)) or (finite(u.get(role)) and u.get(role) < 0.5)

        pedal = (not u.has("accel_pedal")) or small("accel_pedal", o.max_accel_pedal)
        brake = all(small(r, o.max_brake_pressure_pa) for r in BRAKE_ROLES if u.has(r)) and flag_off("brake_pedal")
        return {"signals": sig,
                "speed_window": finite(v) and o.min_speed_mps <= v <= o.max_speed_mps,
                "steering": small("steering_wheel_angle", o.max_steering_wheel_angle_rad),
                "yaw_rate": small("yaw_rate", o.max_yaw_rate_rad_s),
                "lateral_accel": small("accel_y", o.max_lateral_accel_mps2),
                "accel_pedal": pedal, "brake": brake,
                "abs": flag_off("abs_active"), "esc": flag_off("esc_active"), "tcs": flag_off("tcs_active")}

    def _trusted(self, u: TickInputs, upstream: Mapping[str, Estimate]) -> bool:
        """Inputs that are valid and fresh but not measurements: a motor torque beyond what a
        tyre can transmit (a sensor at full scale), or a wheel the velocity estimator no longer
        trusts (``slip_<w>`` invalid while ``vx_mps`` is valid: frozen or jumping)."""
        vc = self.vc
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

    def _brake_gate(self, u: TickInputs, allow_pa: float) -> bool:
        """``brake`` during a brake hold: the front pressures and the brake pedal as before, the
        rear pressures (and a single line pressure) up to the recent requests plus the limit."""
        o = self.opt

        def below(role, lim):
            x = u.get(role)
            return finite(x) and abs(x) <= lim
        rear = ("brake_pressure", "brake_pressure_rl", "brake_pressure_rr")
        ok = all(below(r, o.max_brake_pressure_pa + (allow_pa if r in rear else 0.0))
                 for r in BRAKE_ROLES if u.has(r))
        return ok and ((not u.has("brake_pedal")) or (finite(u.get("brake_pedal")) and u.get("brake_pedal") < 0.5))

    def _tcs_near(self, v: float) -> bool:
        """The highest front wheel slip, extrapolated ``slip_lead_s`` ahead by its rate over the
        last 0.1 s, reaches the car's TCS threshold less ``tcs_slip_margin`` (the ramp ends
        before the car's traction control would cut it)."""
        o = self.opt
        h = [(tt, x) for tt, x in self._slip_hist if finite(x)]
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

    def _yaw_ref(self, u: TickInputs, v: float) -> float:
        """The yaw rate the driver's steering asks for, r_ref = v δ / (L + K v²)."""
        sw = u.get("steering_wheel_angle")
        if not finite(sw, v):
            return math.nan
        return v * (sw / self.vc.i_s) / (self.vc.L + self.opt.understeer_gradient * v * v)

    def _actuator_fault(self, t: float, u: TickInputs) -> bool:
        """The front motor's measured torque does not follow the request (0.5 s into the ramp:
        at least half the requested increase, 20 N·m of slack)."""
        if not (u.has("em_torque_front") and finite(self._tq_front0)) or self.state != RAMP:
            return False
        if t - self._t_ramp0 < 0.5:
            return False
        meas = u.get("em_torque_front")
        if not finite(meas) or (meas - self._tq_front0) < 0.5 * self.torque_front - 20.0:
            return True
        # the brake hold: the rear line pressures follow the request (half of it, 2 bar of slack)
        rear = [u.get(r) for r in ("brake_pressure_rl", "brake_pressure_rr") if u.has(r)]
        if self.brake_rear_pa > 0.0 and rear:
            return not finite(*rear) or min(rear) < 0.5 * self.brake_rear_pa - 2e5
        return False

    def _track_friction(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> None:
        e = upstream.get("mu")
        if e is None or not e.valid or not finite(e.value):
            return
        key = (e.t_updated, e.value)
        if key != self._mu_seen:
            self._mu_seen = key
            self.t_last_mu, self.d_last_mu = t, self.distance_m
            lat, lon = u.get("gps_latitude"), u.get("gps_longitude")
            self.pos_last_mu = (lat, lon) if finite(lat, lon) else None
            ax = upstream.get("axle")
            c = upstream.get("slip_stiffness")
            front = ax is None or not ax.valid or ax.value < 0.5
            if front:
                cs = c.value if c is not None and c.valid and finite(c.value) else math.nan
                self._mu_hat = (e.value, cs)

    def _friction_stale(self, t: float, u: TickInputs) -> bool:
        """True when no valid μ is both recent (time) and near (distance travelled; the GPS
        distance when both ends have a fix, whichever is shorter)."""
        o = self.opt
        if t - self.t_last_mu >= o.refresh_time_s:
            return True
        d = self.distance_m - self.d_last_mu
        lat, lon = u.get("gps_latitude"), u.get("gps_longitude")
        if self.pos_last_mu is not None and finite(lat, lon):
            la0, lo0 = self.pos_last_mu
            dn = math.radians(lat - la0) * 6_378_137.0
            de = math.radians(lon - lo0) * 6_378_137.0 * math.cos(math.radians(la0))
            d = min(d, math.hypot(dn, de))
        return d >= o.refresh_distance_m

    def _plan_for(self, upstream: Mapping[str, Estimate], v: float) -> Optional[Plan]:
        o = self.opt
        fz = math.nan
        a, b = upstream.get("fz_fl_n"), upstream.get("fz_fr_n")
        if a is not None and b is not None and a.valid and b.valid:
            fz = a.value + b.value
        if not finite(fz) or fz <= 0:
            fz = self.vc.m * self.vc.g * (self.vc.L - self.vc.l_f) / self.vc.L
        mu, cs = self._mu_hat
        # the last estimate only raises the plan: the road here may grip better than the one it
        # measured (that is why it is measured again); a slippery one ends the ramp at the target slip
        mu = max(mu, o.mu_prior) if finite(mu) and mu > 0.05 else o.mu_prior
        cs = cs if finite(cs) and cs > 0 else o.slip_stiffness_per_load * fz
        kb = rear_brake_gain(o, upstream)
        key = (round(mu, 2), round(cs / fz, 1), round(fz, -2), math.ceil(v), round(kb, 6))   # v: 1 m/s up
        if key not in self._plan_cache:
            if len(self._plan_cache) > 256:
                self._plan_cache.clear()
            self._plan_cache[key] = plan_ramp(o, key[0], key[1] * key[2], key[2], self.vc, self.tick_hz,
                                              v=float(key[3]), brake_gain=key[4])
        return self._plan_cache[key]

    # ---- transitions -------------------------------------------------------------------------------
    def _set(self, state: int, t: float) -> None:
        self.state, self.t_state = state, t

    def _request(self, tq_front: float) -> None:
        o = self.opt
        tq = min(max(tq_front, 0.0), o.max_front_torque_nm)
        self.torque_front = tq
        if self.plan is not None and self.plan.hold == "brake":
            # the two rear brakes hold the front's force: 2 k_b p = T_f i_f (equal wheel radii)
            self.torque_rear = 0.0
            self.brake_rear_pa = min(tq * self.vc.i_f / (2.0 * self.plan.brake_gain), o.max_rear_brake_pa)
            if self.t_prev is not None:
                self._brake_hist.append((self.t_prev, self.brake_rear_pa))
        else:
            self.torque_rear = -min(tq * self.vc.i_f / self.vc.i_r, o.max_rear_torque_nm)
            self.brake_rear_pa = 0.0
        if self._cur is not None:
            self._cur["peak_request_nm"] = max(self._cur["peak_request_nm"], tq)

    def _abort(self, t: float, reason: str) -> None:
        self._idle_zero()
        self.abort_reason = reason
        self._finish(t, "aborted", reason)
        self._set(ABORT, t)
        self._t_cool_end = t + self.opt.abort_hold_s + self.opt.cooldown_s

    def _finish(self, t: float, outcome: str, reason: str, keep: bool = True) -> None:
        if self._cur is not None:
            self._cur.update(t_end=t, outcome=outcome, reason=reason)
            if keep:
                self.attempts.append(self._cur)
                del self.attempts[:-KEEP_ATTEMPTS]
                if outcome == "done":
                    self.counts["excitations"] += 1
                elif outcome == "aborted":
                    self.counts["aborts"] += 1
                    self.aborts_by_reason[reason] = self.aborts_by_reason.get(reason, 0) + 1
            self._cur = None

    # ---- outputs -------------------------------------------------------------------------------------
    def published(self) -> dict[str, float]:
        """The last tick's outputs by name (what the gateway sends as CANEST_EXCITATION_REQ)."""
        return {e.name: e.value for e in self._out}

    def _outputs(self, t: float) -> list[Estimate]:
        src = self.name
        active = self.state in (RAMP, DONE)
        nan = math.nan
        code = float(ABORT_CODES.get(self.abort_reason, 0)) if self.abort_reason else 0.0
        return [estimate("torque_req_front_nm", self.torque_front if active else 0.0, nan, True, t, src),
                estimate("torque_req_rear_nm", self.torque_rear if active else 0.0, nan, True, t, src),
                estimate("brake_req_rear_bar", self.brake_rear_pa if active else 0.0, nan, True, t, src),
                estimate("req_state", float(self.state), nan, True, t, src),
                estimate("req_active", 1.0 if active else 0.0, nan, True, t, src),
                estimate("req_abort", 1.0 if self.state == ABORT else 0.0, nan, True, t, src),
                estimate("abort_reason", code, nan, True, t, src)]

    def summary(self) -> dict[str, Any]:
        def clean(x):
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, float):
                return x if math.isfinite(x) else None
            return x
        return {"excitation_planner": {"state": STATE_NAMES[self.state], "blocked_by": self.blocked_by,
                                       "excitations": self.counts["excitations"],
                                       "aborts": self.counts["aborts"],
                                       "aborts_by_reason": dict(self.aborts_by_reason),
                                       "attempts": [clean(a) for a in self.attempts]}}
