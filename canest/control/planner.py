"""The excitation planner: when an active tyre excitation is allowed and useful, and its torques.

Albinsson (2015), sec. 3.6.3 (system-induced longitudinal excitation), ch. 6 (when it is safe to
start one, how to abort it) and Paper C (the manoeuvre): at a near-constant speed on a straight
road the front axle's torque is ramped while the rear axle regenerates the same force, so the
sum of the axle forces stays ≈ 0 (vehicle-force neutral) and the front tyres are driven into
their nonlinear range, where μ is identifiable. The friction estimator
(:mod:`canest.estimators.friction`) detects the window from the signals and fits it; the planner only decides
and requests.

State machine (one step per chain tick, after ``friction``)::

    IDLE ──all entry gates hold──▶ ARMED ──held arm_s──▶ RAMP ──peak torque or target slip──▶ DONE
      ▲                              │ a gate fails          │ abort condition                │ ramp down
      │                              ▼                       ▼                                ▼
      └──── cooldown_s ───── COOLDOWN ◀── abort_hold_s ── ABORT ◀── abort condition ─────── (DONE)

Entry gates and abort conditions: :mod:`canest.control.gates`; the size of the ramp (the CRLB of μ,
the torque, power and rate limits, the rear axle's hold by regeneration or friction brakes):
:mod:`canest.control.plan`.

The ramp ends (DONE) at the peak torque, at ``target_slip`` (the axle's mean slip), or before the
car's traction control would cut it: when the highest front wheel's slip, extrapolated
``slip_lead_s`` ahead by its rate over the last 0.1 s, reaches ``max(tcs_slip_threshold,
tcs_min_slip_speed_mps / v) − tcs_slip_margin``.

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
from typing import Any, Mapping, Optional

from ..estimators._common import WHEELS, VehicleConstants, estimate, finite
from ..estimators.base import Estimate, Estimator, TickInputs
from .gates import (ABORT_CODES, CHECKED_IF_MAPPED, ENTRY_GATES, INSTANT_GATES, REQUIRED, brake_gate,
                    instant_gates, tcs_near, trusted, yaw_ref)
from .plan import Plan, plan_ramp, rear_brake_gain

log = logging.getLogger(__name__)

IDLE, ARMED, RAMP, DONE, ABORT, COOLDOWN = range(6)
STATE_NAMES = ("IDLE", "ARMED", "RAMP", "DONE", "ABORT", "COOLDOWN")
#: ramps kept in the summary's ``attempts``
KEEP_ATTEMPTS = 500

__all__ = ["IDLE", "ARMED", "RAMP", "DONE", "ABORT", "COOLDOWN", "STATE_NAMES", "ABORT_CODES",
           "ExcitationPlanner", "planner_options"]


def planner_options(loaded_config: Any = None, **overrides):
    """The ``[planner]`` section (defaults when there is no config), with overrides applied and
    validated like the config (:func:`canest.config.section_options`)."""
    from ..config import Planner, section_options

    return section_options(loaded_config, ("planner",), Planner, overrides)



def _value(upstream: Mapping[str, Estimate], name: str) -> float:
    """An upstream estimate's value when it is valid and finite, else NaN."""
    e = upstream.get(name)
    return e.value if e is not None and e.valid and finite(e.value) else math.nan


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
        """One tick: the clock and the distance travelled, this tick's gates, then either the
        running excitation (abort conditions, ramp, ramp down) or the entry gates and arming."""
        dt, gap = self._advance_clock(t)
        om = [u.get(f"wheel_speed_{w}") for w in WHEELS]
        v_hat = _value(upstream, "vx_mps")
        self._travel(t, u, upstream, om, v_hat, dt)
        g = instant_gates(u, self.opt, self.vc)
        g["signals"] = g["signals"] and trusted(u, upstream, self.vc)
        if self.state in (RAMP, DONE):
            self._run_excitation(t, u, upstream, g, om, dt, gap)
            return
        # ---- not excited: zero request, entry gates ---------------------------------------------
        self._idle_zero()
        if self.state == ABORT:
            if t - self.t_state >= self.opt.abort_hold_s:
                self._set(COOLDOWN, t)
            self.gates = g
            return
        plan, failing = self._entry_gates(t, u, upstream, g, v_hat, dt)
        self._transition(t, u, plan, failing, v_hat)

    def _advance_clock(self, t: float) -> tuple[float, bool]:
        """The tick's dt (clamped to [0, 0.1] s) and whether it is a gap in the ticks."""
        dt = 0.0 if self.t_prev is None else t - self.t_prev
        self.t_prev = t
        gap = not (0.0 <= dt <= 0.1)
        return min(max(dt, 0.0), 0.1), gap

    def _travel(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate], om: list[float],
                v_hat: float, dt: float) -> None:
        """The distance travelled (v̂, else the mean wheel speed) and the latest μ estimate."""
        v_wheels = 0.25 * sum(om) * self.vc.R if finite(*om) else math.nan
        v_now = v_hat if finite(v_hat) else v_wheels
        if finite(v_now):
            self.distance_m += abs(v_now) * dt
        self._track_friction(t, u, upstream)

    # ---- running excitation: abort conditions, ramp, ramp down -----------------------------------
    def _run_excitation(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate],
                        g: dict[str, bool], om: list[float], dt: float, gap: bool) -> None:
        self._integrate_ramp(t, u, upstream, om, dt)
        if self._aborted(t, u, g, gap):
            return
        if self.state == RAMP:
            self._ramp(t)
        else:
            self._ramp_down(t)

    def _integrate_ramp(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate],
                        om: list[float], dt: float) -> None:
        """The ramp's references since its start: velocity v̂ₜ₀ + ∫(a_x − β̂) dt, heading
        ∫(r − r_ref) dt, lateral deviation ∫ v sin ψ dt, grade ∫ pitch rate dt; the axles' slips
        against that velocity and the highest front wheel's."""
        R = self.vc.R
        a_x, r = u.get("accel_x"), u.get("yaw_rate")
        beta = _value(upstream, "accel_bias_x_mps2")
        beta = beta if finite(beta) else 0.0
        if finite(a_x):
            self._v_int += (a_x - beta) * dt
        r_ref = yaw_ref(u, self._v_int, self.opt, self.vc)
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

    def _aborted(self, t: float, u: TickInputs, g: dict[str, bool], gap: bool) -> bool:
        """The abort conditions: the instantaneous gates and those relative to the ramp start;
        the first that fails aborts (True)."""
        o = self.opt
        # the brake hold: the rear pressures may read up to the recent requests (line lag)
        self._brake_hist = [(tb, pb) for tb, pb in self._brake_hist if t - tb <= 0.15]
        allow = max((pb for _, pb in self._brake_hist), default=0.0)
        if allow > 0.0:
            g["brake"] = brake_gate(u, o, allow)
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
            return True
        for name in INSTANT_GATES + tuple(rel):
            if not self.gates.get(name, True):
                self._abort(t, name)
                return True
        return False

    def _ramp(self, t: float) -> None:
        """RAMP: the front torque rises at the plan's rate; at the peak torque, the target slip
        or near the car's TCS threshold the ramp is DONE."""
        o = self.opt
        tq = self.plan.rate_nms * (t - self._t_ramp0)
        tcs = tcs_near(self._slip_hist, self._v_int, o)
        if tq >= self.plan.peak_torque_nm or self.front_slip >= o.target_slip or tcs:
            self._cur["end"] = ("peak_torque" if tq >= self.plan.peak_torque_nm else
                                "target_slip" if self.front_slip >= o.target_slip else "tcs_margin")
            self._set(DONE, t)
            self._t_done, self._tq_done = t, min(tq, self.plan.peak_torque_nm)
            tq = self._tq_done
        self._request(tq)

    def _ramp_down(self, t: float) -> None:
        """DONE: the torque falls to 0 over ``ramp_down_s``, then COOLDOWN for ``cooldown_s``."""
        o = self.opt
        tq = self._tq_done * (1.0 - (t - self._t_done) / o.ramp_down_s)
        if tq <= 0.0:
            self._request(0.0)
            self._finish(t, "done", "")
            self._set(COOLDOWN, t)
            self._t_cool_end = t + o.cooldown_s
        else:
            self._request(tq)

    # ---- not excited: entry gates, arming -----------------------------------------------------------
    def _entry_gates(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate],
                     g: dict[str, bool], v_hat: float, dt: float) -> tuple[Optional[Plan], list[str]]:
        """The entry gates on top of the instantaneous ones, and the plan when all others hold
        (the ``crlb`` gate); returns the plan and the failing gates in report order."""
        o = self.opt
        a_x = u.get("accel_x")
        beta = _value(upstream, "accel_bias_x_mps2")
        g["long_accel"] = finite(a_x) and abs(a_x - (beta if finite(beta) else 0.0)) <= o.max_long_accel_mps2
        g["enabled"] = bool(o.enabled)
        g["signals"] = g["signals"] and finite(v_hat)
        g["speed_window"] = g["speed_window"] and finite(v_hat) and o.min_speed_mps <= v_hat <= o.max_speed_mps
        g["cooldown"] = t >= self._t_cool_end
        self._update_means(u, v_hat, dt)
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
        return plan, failing

    def _update_means(self, u: TickInputs, v_hat: float, dt: float) -> None:
        """The recent means of the pitch rate (τ 0.5 s) and of the yaw rate the driver did not
        steer (τ 2 s)."""
        q = u.get("pitch_rate")
        if finite(q):
            self._pitch_ema = q if not finite(self._pitch_ema) else \
                self._pitch_ema + dt / (0.5 + dt) * (q - self._pitch_ema)
            self._pitch_n += 1
        else:
            self._pitch_ema, self._pitch_n = math.nan, 0
        er = u.get("yaw_rate") - yaw_ref(u, v_hat, self.opt, self.vc)
        if finite(er):
            self._yaw_ema = er if not finite(self._yaw_ema) else \
                self._yaw_ema + dt / (2.0 + dt) * (er - self._yaw_ema)

    def _transition(self, t: float, u: TickInputs, plan: Optional[Plan], failing: list[str],
                    v_hat: float) -> None:
        """COOLDOWN ends when its gate holds; a failing gate disarms; IDLE arms; ARMED held for
        ``arm_s`` starts the ramp."""
        if self.state == COOLDOWN:
            if self.gates["cooldown"]:
                self._set(IDLE, t)
            return
        if failing:
            if self.state == ARMED:
                self._cur["end"] = f"disarmed: {self.blocked_by}"
                self._finish(t, "disarmed", self.blocked_by, keep=False)
                self._set(IDLE, t)
            return
        if self.state == IDLE:
            self._arm(t, u)
        elif self.state == ARMED and t - self.t_state >= self.opt.arm_s:
            self._start_ramp(t, u, plan, v_hat)

    def _arm(self, t: float, u: TickInputs) -> None:
        self._set(ARMED, t)
        self._cur = {"t_armed": t, "t_ramp": None, "t_end": None, "outcome": None, "reason": "",
                     "end": None, "plan": None, "peak_request_nm": 0.0}
        p = u.get("accel_pedal") if u.has("accel_pedal") else math.nan
        self._pedal0 = p

    def _start_ramp(self, t: float, u: TickInputs, plan: Plan, v_hat: float) -> None:
        """ARMED → RAMP: the plan, and the ramp's references (time, speed, pedal, motor torque,
        the gyros' offsets)."""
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

    # ---- state the gates read ------------------------------------------------------------------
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
