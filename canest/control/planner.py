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

The tick is kernels (:mod:`canest.kernels.planner`, run as Python or compiled, ``CANEST_JIT``)
over plain arrays (:mod:`canest.kernels.planner_layout`): the gates, the state machine, the
ramp. This class is the planner around them: the inputs into the kernel's arrays, the ramp's
size (:func:`~.plan.plan_ramp`, the CRLB of μ: Python, computed only for a new rounded set of its
inputs and cached), the attempts it keeps, its outputs as estimates.
"""
from __future__ import annotations

import logging
import math
from typing import Any, Mapping, Optional

import numpy as np

from ..estimators._common import VehicleConstants, finite
from ..estimators.base import Estimate, Estimator, TickInputs
from ..estimators.blocks import EstimateBlock
from ..kernels import jit, planner as K
from ..kernels import planner_layout as L
from .gates import ABORT_CODES, CHECKED_IF_MAPPED, REQUIRED
from .plan import Plan, plan_ramp, rear_brake_gain

log = logging.getLogger(__name__)

IDLE, ARMED, RAMP, DONE, ABORT, COOLDOWN = range(6)
STATE_NAMES = ("IDLE", "ARMED", "RAMP", "DONE", "ABORT", "COOLDOWN")
#: ramps kept in the summary's ``attempts``
KEEP_ATTEMPTS = 500

__all__ = ["IDLE", "ARMED", "RAMP", "DONE", "ABORT", "COOLDOWN", "STATE_NAMES", "ABORT_CODES",
           "ExcitationPlanner", "planner_options"]

_REASONS = {code: name for name, code in ABORT_CODES.items()}
_ENDS = ("peak_torque", "target_slip", "tcs_margin")      # planner_layout.END_*
_NAN, _INF = math.nan, math.inf
_new, _set = object.__new__, object.__setattr__


def _aslist(a) -> list:
    return a if a.__class__ is list else a.tolist()


def planner_options(loaded_config: Any = None, **overrides):
    """The ``[planner]`` section (defaults when there is no config), with overrides applied and
    validated like the config (:func:`canest.config.section_options`)."""
    from ..config import Planner, section_options

    return section_options(loaded_config, ("planner",), Planner, overrides)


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
        # the kernel's parameters, state (see planner_layout), inputs and outputs: arrays, or
        # lists where the kernels always run as Python (CANEST_JIT=off: no conversions a tick)
        arrays = (L.params(self.opt, self.vc, self.tick_hz), *L.new_state(self.tick_hz),
                  np.empty(L.N_IN), np.empty(L.N_IN, dtype=np.int8), np.empty(L.N_IN),
                  np.empty(L.N_UP), np.zeros(L.N_PLAN))
        if jit.mode() == "off":
            arrays = tuple(a.tolist() for a in arrays)
        (self._prm, self._sf, self._hist, self._g, self._vout, self._vals, self._valid,
         self._ages, self._up, self._plan_arr) = arrays
        self._plan_cache: dict[tuple, Optional[Plan]] = {}
        self._pending: Optional[Plan] = None     # this tick's plan (the ramp takes it if it starts)
        self.plan: Optional[Plan] = None         # the plan of the latest ramp
        self.attempts: list[dict] = []          # the last KEEP_ATTEMPTS ramps
        self.counts = {"excitations": 0, "aborts": 0}
        self.aborts_by_reason: dict[str, int] = {}
        self._cur: Optional[dict] = None
        self._out: list[Estimate] = []

    # ---- per tick -------------------------------------------------------------------------------
    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into arrays, :func:`canest.kernels.planner.step` (and, when the
        entry gates but ``crlb`` hold, the plan and :func:`~canest.kernels.planner.finish`), the
        attempts' bookkeeping of its events, its outputs as estimates. Any internal fault drops
        the request at once."""
        t = float(t)
        sf = self._sf
        try:
            u.fill(L.ROLES, self._vals, self._valid, self._ages)
            self._fill_upstream(upstream)
            if K.step(t, sf, self._hist, self._g, self._prm, self._vals, self._valid, self._ages,
                      self._up, self._plan_arr, self._vout):
                self._pending = plan = self._plan_for(upstream)
                self._plan_arr[:] = ([1.0, plan.peak_torque_nm, plan.rate_nms,
                                      1.0 if plan.hold == "brake" else 0.0, plan.brake_gain]
                                     if plan is not None else [0.0, _NAN, _NAN, 0.0, _NAN])
                K.finish(t, sf, self._hist, self._g, self._prm, self._vals, self._valid,
                         self._plan_arr, self._vout)
        except Exception:
            log.exception("excitation planner failed at t=%.3f", t)
            # as Python in every mode: dropping the request never waits for a compile
            K.fault.python()(t, sf, self._prm, self._vout)
        if sf[L.N_EV]:
            self._events(t)
        self._out = out = self._estimates(t)
        return out

    # ---- a block of ticks ------------------------------------------------------------------------
    def block_rows(self, ticks, upstream) -> "BlockRows":
        """A block's inputs as the kernel's rows (:class:`BlockRows`): the tick inputs and the
        upstream estimates of :data:`~canest.kernels.planner_layout.UPSTREAM` of the blocks
        before (:meth:`~canest.estimators.blocks.UpstreamBlocks.stamped`); the friction
        estimator's, of the same tick, are set into ``up`` before the rows are stepped."""
        return BlockRows(ticks, upstream, isinstance(self._sf, list))

    def step_rows(self, rows: "BlockRows", i0: int, i1: int) -> None:
        """Ticks ``i0`` … ``i1 - 1`` of a block as as many :meth:`step` calls:
        :func:`canest.kernels.planner.step_rows` over the rows, the plan, :func:`~canest.
        kernels.planner.finish` and the attempts' bookkeeping in Python where a tick needs
        them; the outputs into ``rows.outs``."""
        sf = self._sf
        ts = rows.t_list if K.step_rows.runs_python else rows.ts   # as Python: Python floats
        up = rows.up_rows(i0, i1)
        i = i0
        while i < i1:
            i, need = divmod(K.step_rows(ts, i, i1, sf, self._hist, self._g, self._prm,
                                         rows.vals, rows.valid, rows.ages, up, self._plan_arr,
                                         self._vout, rows.outs), 2)
            if i == i1:
                break
            t = float(ts[i])
            if need:                # the plan, then the rest of the tick
                try:
                    self._pending = plan = self._plan_for(rows.upstream.tick(i))
                    self._plan_arr[:] = ([1.0, plan.peak_torque_nm, plan.rate_nms,
                                          1.0 if plan.hold == "brake" else 0.0, plan.brake_gain]
                                         if plan is not None else [0.0, _NAN, _NAN, 0.0, _NAN])
                    K.finish(t, sf, self._hist, self._g, self._prm, rows.vals[i], rows.valid[i],
                             self._plan_arr, self._vout)
                except Exception:
                    log.exception("excitation planner failed at t=%.3f", t)
                    K.fault.python()(t, sf, self._prm, self._vout)
                rows.outs[i][:] = _aslist(self._vout)
            if sf[L.N_EV]:
                self._events(t)
            i += 1
        if not self._out:           # stepped: published() reads the outputs
            self._out = self._estimates(float(ts[i1 - 1]))

    def end_rows(self, rows: "BlockRows") -> EstimateBlock:
        """The block's estimates (after its last :meth:`step_rows`); the outputs of its last
        tick published as :meth:`step` leaves them."""
        n = len(rows.ts)
        data = np.empty((n, L.N_OUT, 4))
        outs = np.asarray(rows.outs, dtype=np.float64)
        data[:, :, 0] = outs
        data[:, :, 1] = _NAN
        data[:, :, 2] = np.isfinite(outs)
        data[:, :, 3] = rows.ts[:, None]
        self._out = self._estimates(rows.t_list[-1])
        return EstimateBlock(self.name, L.OUTPUTS, data)

    def _fill_upstream(self, upstream: Mapping[str, Estimate]) -> None:
        """The upstream estimates the tick reads: value, valid (1/0, -1 absent), t_updated."""
        get = upstream.get
        row: list[float] = []
        for n in L.UPSTREAM:
            e = get(n)
            row += (_NAN, -1.0, _NAN) if e is None else (e.value, 1.0 if e.valid else 0.0,
                                                          e.t_updated)
        self._up[:] = row

    def _estimates(self, t: float) -> list[Estimate]:
        """The kernel's outputs as estimates (:func:`~canest.estimators._common.estimate`
        inlined: always valid when finite, no std)."""
        src, ests = self.name, []
        for n, v in zip(L.OUTPUTS, _aslist(self._vout)):
            e = _new(Estimate)
            _set(e, "__dict__", {"name": n, "value": v, "std": _NAN, "valid": -_INF < v < _INF,
                                 "t_updated": t, "source": src})
            ests.append(e)
        return ests

    def _plan_for(self, upstream: Mapping[str, Estimate]) -> Optional[Plan]:
        """The ramp for the latest μ̂, Ĉ, the front axle load, v̂ and the rear brake gain,
        rounded (a new plan for a new rounded set only)."""
        o, sf = self.opt, self._sf
        v = float(sf[L.V_HAT])
        fz = math.nan
        a, b = upstream.get("fz_fl_n"), upstream.get("fz_fr_n")
        if a is not None and b is not None and a.valid and b.valid:
            fz = a.value + b.value
        if not finite(fz) or fz <= 0:
            fz = self.vc.m * self.vc.g * (self.vc.L - self.vc.l_f) / self.vc.L
        mu, cs = float(sf[L.MU_HAT]), float(sf[L.CS_HAT])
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

    # ---- the attempts: the kernel's events ------------------------------------------------------
    def _events(self, t: float) -> None:
        sf = self._sf
        ev = _aslist(sf)[L.EV0:L.EV0 + 2 * int(sf[L.N_EV])]
        for kind, code in zip(ev[::2], ev[1::2]):
            if kind == L.EV_ARM:
                self._cur = {"t_armed": t, "t_ramp": None, "t_end": None, "outcome": None,
                             "reason": "", "end": None, "plan": None, "peak_request_nm": 0.0}
            elif kind == L.EV_RAMP:
                self._start_ramp(t)
            elif kind == L.EV_END:
                self._cur["end"] = _ENDS[int(code)]
            elif kind == L.EV_DISARM:
                gate = L.GATES[int(code)]
                self._cur["end"] = f"disarmed: {gate}"
                self._finish(t, "disarmed", gate, keep=False)
            else:
                outcome, reason = divmod(int(code), 100)
                if self._cur is not None:
                    self._cur["peak_request_nm"] = float(sf[L.PEAK_REQ])
                if outcome == L.OUT_DONE:
                    self._finish(t, "done", "")
                else:
                    self._finish(t, "aborted", _REASONS[reason])

    def _start_ramp(self, t: float) -> None:
        self.plan = plan = self._pending
        self._cur["plan"] = {"util": plan.util, "samples": plan.samples,
                             "duration_s": plan.duration_s, "peak_torque_nm": plan.peak_torque_nm,
                             "rate_nms": plan.rate_nms, "crlb_std_mu": plan.std_mu,
                             "mu_assumed": plan.mu, "fz_n": plan.fz, "hold": plan.hold,
                             "brake_gain": plan.brake_gain}
        self._cur["t_ramp"] = t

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

    # ---- the kernel's state by name --------------------------------------------------------------
    def _f(self, i: int) -> float:
        return float(self._sf[i])

    state = property(lambda self: int(self._sf[L.STATE]), doc="IDLE … COOLDOWN")
    t_state = property(lambda self: self._f(L.T_STATE), doc="when the state was entered")
    torque_front = property(lambda self: self._f(L.TORQUE_FRONT), doc="front request, N·m")
    torque_rear = property(lambda self: self._f(L.TORQUE_REAR), doc="rear request, N·m")
    brake_rear_pa = property(lambda self: self._f(L.BRAKE_REAR_PA), doc="rear line request, Pa")
    distance_m = property(lambda self: self._f(L.DISTANCE), doc="distance travelled")
    t_last_mu = property(lambda self: self._f(L.T_LAST_MU), doc="when the latest valid μ came")
    d_last_mu = property(lambda self: self._f(L.D_LAST_MU), doc="distance_m when it came")
    front_slip = property(lambda self: self._f(L.FRONT_SLIP), doc="the ramp's front axle slip")
    rear_slip = property(lambda self: self._f(L.REAR_SLIP), doc="the ramp's rear axle slip")

    @property
    def t_prev(self) -> Optional[float]:
        return self._f(L.T_PREV) if self._sf[L.T_PREV_OK] else None

    @property
    def pos_last_mu(self) -> Optional[tuple[float, float]]:
        """Where the latest valid μ came (latitude, longitude), None without a fix."""
        return (self._f(L.LAT0), self._f(L.LON0)) if self._sf[L.POS_OK] else None

    @property
    def blocked_by(self) -> str:
        """The first failing entry gate when last evaluated ("" when all held)."""
        i = int(self._sf[L.BLOCKED_BY])
        return L.GATES[i] if i >= 0 else ""

    @property
    def abort_reason(self) -> str:
        """Why the latest excitation aborted ("" before any abort)."""
        return _REASONS.get(int(self._sf[L.ABORT_CODE]), "")

    @property
    def gates(self) -> dict[str, bool]:
        """The gates the last tick evaluated, by name."""
        return {n: bool(v) for n, v in zip(L.GATES, _aslist(self._g)) if v >= 0}

    # ---- outputs -------------------------------------------------------------------------------------
    def published(self) -> dict[str, float]:
        """The last tick's outputs by name (what the gateway sends as CANEST_EXCITATION_REQ;
        nothing before the first tick)."""
        return dict(zip(L.OUTPUTS, _aslist(self._vout))) if self._out else {}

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


class BlockRows:
    """A block of ticks as the planner kernel's input rows (:meth:`ExcitationPlanner.block_rows`):
    ``vals``, ``valid``, ``ages`` over :data:`~canest.kernels.planner_layout.ROLES` (as
    :meth:`~canest.estimators.base.TickInputs.fill` fills a tick), ``up`` (n × N_UP, as
    :meth:`ExcitationPlanner._fill_upstream` fills a tick) and the outputs ``outs`` (n × N_OUT);
    lists of rows where the planner holds lists (its kernels always Python)."""

    def __init__(self, ticks, upstream, as_lists: bool):
        self.upstream = upstream
        self.ts, self.t_list = ticks.t, ticks.t.tolist()
        vals, valid, ages = ticks.columns(L.ROLES)
        self.up = upstream.stamped(L.UPSTREAM)
        n = len(ticks)
        self.outs = np.full((n, L.N_OUT), _NAN)
        self.as_lists = as_lists
        if as_lists:
            vals, valid, ages = vals.tolist(), valid.tolist(), ages.tolist()
            self.outs = self.outs.tolist()
            self._up_list: list = [None] * n
        self.vals, self.valid, self.ages = vals, valid, ages

    def up_rows(self, i0: int, i1: int):
        """``up`` for the kernel, rows ``i0`` … ``i1 - 1`` as they are now."""
        if not self.as_lists:
            return self.up
        self._up_list[i0:i1] = self.up[i0:i1].tolist()
        return self._up_list
