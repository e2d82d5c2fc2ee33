"""Tyre-road friction μ and slip stiffness per excitation (Albinsson 2015, sec. 3.6, ch. 6, Paper C).

During an active excitation (Paper C) one axle is driven and the other holds the speed: the two
axles' forces have opposite signs at a near-constant speed, and no wheel rolls freely. The
estimator detects such windows from the signals (:mod:`.friction_windows`), buffers per tick the excited axle's mean wheel
ground speed ω R, its tyre force ``F_x`` (``fx_<w>_n`` of :mod:`.tyre_forces`: EM torque and
wheel dynamics, eq. 3.30–3.31) and load ``F_z``, and at the window's end fits the tyre curve to
force versus slip (:mod:`.friction_fit`):

- **baseline** — the thesis method: the brush model, eq. 3.36, by nonlinear least squares;
- **improved** — a Magic-Formula curve whose shape factor c is learned across the vehicle's
  well-excited windows and persisted (``state_dict``/``load_state``); before any is learned a
  generic passenger-car shape is used.

The velocity is fitted with them (Paper C): the slip uses
``v_x = v̂_x(t₀) + ∫(a_x − β̂ − g(θ − θ₀)) dt + δv``, the velocity estimate at the window's
start (when the wheels still rolled freely) carried through the window by the accelerometer,
the grade change taken out by the integrated pitch rate θ once standstills measured the gyro's
offset (:class:`.friction_windows.PitchIntegrator`), with the offset ``δv`` fitted too (prior:
the velocity estimate's std). What the grade tracking leaves, a drift ``δq g t²/2`` (δq: the
gyro offset's error, or the road's grade rate where the grade is not tracked), enters the std.
The velocity estimator itself is weak while all wheels slip.

The excited axle's force scale (motor torque gain) is corrected by the vehicle's force balance
(eq. 3.23): the holding axle keeps the speed, so the balance's residual against the excited
axle's force measures the two axles' relative scale, split between them by their priors
(:meth:`FrictionEstimator.axle_scale`, :mod:`.friction_balance`); the improved fit uses the
corrected force, the baseline the force as read (the thesis method as it is).

The published std of μ (and C) is the fit's ``σ̂²(JᵀJ)⁻¹`` (residual autocorrelation included)
combined with the model error (baseline: its distance to the shape model; improved: the
likelihood-weighted spread of μ over the tyre shapes (c, E) the data cannot tell apart, eq.
3.35 — wide where the data stop below the peak, narrow through it — and the change of μ with
the velocity drift two prior stds either side) and the sensors' scale errors (the torque scale — after the force balance its posterior std — and the
F_z estimate scale μ). The CRLB (:func:`.crlb.crlb`) for the same N and utilization is reported
beside it: a floor, not the std.

Passive windows: when one axle's utilization ``|F_x|/F_z`` happens to be high in ordinary
driving, the same fit runs and the record is flagged ``passive``.

Outputs (estimate names; ``dbc/canest.dbc`` CANEST_FRICTION): ``mu``, ``slip_stiffness``,
``axle`` (0 front, 1 rear), ``passive`` — the latest valid window's (improved method). The
per-window list (both methods) is ``summary()["friction"]``.
"""
from __future__ import annotations

import logging
import math
from typing import Any, Mapping, Optional

import numpy as np

from ._common import VehicleConstants, estimate, finite, options
from .base import Estimate, Estimator, TickInputs
from .crlb import crlb
from .friction_balance import axle_scale
from .friction_fit import DEFAULT_SHAPE, MU_BOUNDS, fit_shape, fit_window, shape_grid, shape_spread
from .friction_windows import (AxleSignals, PitchIntegrator, Window, axle_signals, opposite,
                               load_rel_std, passive_ref, window_rows)

log = logging.getLogger(__name__)

DEFAULTS = {
    "min_axle_util": 0.03,        # |F_x|/F_z each axle must exceed for an excitation
    "max_accel_mps2": 1.0,        # |a_x| during an excitation (near-constant speed)
    "min_speed_mps": 3.0,
    "end_hold_s": 0.2,            # the condition must fail this long to end a window
    "pre_trigger_s": 2.0,         # samples kept from before the trigger (the ramp's low slip)
    "max_window_s": 20.0,         # longer: aborted
    "max_passive_s": 8.0,
    "max_invalid_s": 0.2,         # inputs invalid this long inside a window: aborted
    "min_samples": 100,           # shorter windows are rejected (1 s at 100 Hz)
    "min_utilization": 0.5,       # max |F_x|/(μ̂F_z) a valid window must reach
    "max_mu_std": 0.15,           # a valid μ has at most this std
    "min_ramp_fraction": 0.2,     # of the samples between 25 % and 75 % of the peak force
    "passive_util_on": 0.15,      # passive window opens at this |F_x|/F_z of one axle …
    "passive_util_off": 0.12,     # … and closes below this (validity asks more: see below)
    "passive_min_utilization": 0.6,
    "passive_other_max_util": 0.05,  # passive: the other axle rolls freely (v̂ is reliable)
    "max_utilization": 1.1,       # data above the fitted peak by more: the curve does not fit
    "shape_min_utilization": 0.85,  # windows that teach the tyre shape …
    "shape_max_std": 0.3,         # … when their c is this well determined
    "shape_prior_std": 0.2,       # std of the prior c (passenger-car tyres: about 1.3–1.7)
    "shape_floor_rel": 0.02,      # relative model error left with the shape known
    "shape_e_std": 0.5,           # std of the curvature E about its prior (Pacejka: −1 < E < 1)
    "shape_gap_std": True,        # the learned c's std is at least its distance to the prior
                                  # c (a shape learned far from it is trusted less; docs/friction.md)
    "keep_windows": 20,           # buffered rows of the last windows (``window_data``)
    "torque_scale_std": 0.02,     # relative, as tyre_forces
    "force_balance": True,        # the excited axle's scale from the vehicle's force balance
    "fz_scale_std": 0.03,         # relative: the load's error where its std is not published
    # the excitation planner's aborts after which the window's data cannot be trusted (a grade
    # change reads as acceleration in the window's velocity; implausible or stale signals; not
    # "fault": a motor that did not follow leaves measured data, as a listen-only planner does):
    # such a window is not fitted (kept as aborted)
    "unusable_aborts": ("grade_change", "signals"),
    # valid windows at or above this fitted peak utilization are ``high_utilization``: the ones
    # the ±0.05 accuracy figure is for (below it the published std is honest but about 0.05 on
    # dry, docs/friction.md)
    "claim_min_utilization": 0.7,
    # the floor of the pitch gyro's offset std once standstills measured it (rad/s); where the
    # grade is not tracked (no pitch rate, or its offset not yet measured): the std of the
    # road's grade rate through a window (rad/s; a vertical curve of 1 % per 280 m at 50 km/h)
    "pitch_offset_floor_rad_s": 0.0002,
    "grade_rate_std_rad_s": 0.0005,
}


class FrictionEstimator(Estimator):
    """μ and slip stiffness per excitation window, baseline (brush) and improved (shape model)."""

    name = "friction"
    inputs = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "accel_x")
    optional_inputs = ("gps_latitude", "gps_longitude", "brake_pressure_fl", "brake_pressure_fr",
                       "brake_pressure_rl", "brake_pressure_rr", "pitch_rate")
    learned = ("mu", "slip_stiffness")   # a new excitation record; the shape c learned with it

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "friction", DEFAULTS)
        self.opt.update(overrides)
        self.records: list[dict] = []
        # per window: rows (t, ω R, v, F_x, F_z, σ_q, σ(F_z)), kind, v0 std, force-balance scale
        self.window_data: list[tuple[np.ndarray, str, float, Any]] = []
        self._win: Optional[Window] = None
        self._latest: Optional[dict] = None
        self.planner = None                 # the excitation planner whose published state we follow
        self._t_last = -math.inf
        # the learned tyre shape factor c: inverse-variance pooled over well-excited windows
        self.shape_info = 0.0               # Σ 1/σ_c²
        self.shape_sum = 0.0                # Σ c/σ_c²
        self.shape_count = 0
        self.shape_t_updated = math.nan
        self._out: list[Estimate] = []
        self._pre: list[tuple] = []         # (t, ωR f, ωR r, a_x, F f, F r, F_z f, F_z r, v, v_std, β,
        #                                     σF f, σF r, m, θ)
        self.pitch = PitchIntegrator(self.opt["pitch_offset_floor_rad_s"])

    # ---- the learned shape ------------------------------------------------------------------
    @property
    def shape(self) -> tuple[float, float]:
        """(c, E) of the improved model: the learned c once a window taught it, else the prior."""
        if self.shape_count == 0 or not self.shape_info > 0:
            return DEFAULT_SHAPE
        return float(self.shape_sum / self.shape_info), DEFAULT_SHAPE[1]

    @property
    def shape_std(self) -> float:
        """Std of the learned c (NaN before any window taught it)."""
        return 1.0 / math.sqrt(self.shape_info) if self.shape_count and self.shape_info > 0 else math.nan

    def shape_from_window(self, rows: np.ndarray, v0_std: float) -> Optional[tuple[float, float]]:
        """(c, σ_c) from one window's rows, or None when the window cannot teach it."""
        rows = np.asarray(rows, float)
        t, wr, v, f, fz = rows[:, :5].T
        sf = fit_shape(wr, v, f, fz, shape0=self.shape, t_rel=t - t[0],
                       dv_prior_std=max(v0_std, 0.005))
        c, sd = sf.shape[0], sf.shape_std[0]
        if sf.success and not sf.at_bound and math.isfinite(sd) and 0.0 < sd < self.opt["shape_max_std"]:
            return c, sd
        return None

    def learn_shape(self, c: float, sd: float, t: float = math.nan) -> None:
        self.shape_info += 1.0 / sd ** 2
        self.shape_sum += c / sd ** 2
        self.shape_count += 1
        self.shape_t_updated = t

    def state_dict(self) -> dict[str, Any]:
        if self.shape_count == 0:
            return {}
        return {"shape_c": self.shape[0], "shape_c_std": self.shape_std,
                "shape_count": int(self.shape_count), "t_updated": self.shape_t_updated}

    def load_state(self, state: Mapping[str, Any]) -> bool:
        try:
            c, sd, n = float(state["shape_c"]), float(state["shape_c_std"]), int(state["shape_count"])
        except (KeyError, TypeError, ValueError):
            return False
        if not (math.isfinite(c) and math.isfinite(sd) and sd > 0 and n > 0 and 1.0 < c < 2.0):
            return False
        self.shape_info = 1.0 / sd ** 2
        self.shape_sum = c * self.shape_info
        self.shape_count = n
        t = state.get("t_updated", math.nan)
        self.shape_t_updated = float(t) if isinstance(t, (int, float)) else math.nan
        return True

    def follow(self, planner) -> None:
        """Follow an excitation planner's published state (``req_state``, ``abort_reason`` of
        :class:`.excitation.ExcitationPlanner`, the previous tick's: it runs after this): an
        excitation window it aborted for a reason in ``unusable_aborts`` is not fitted."""
        self.planner = planner

    def coupled(self) -> tuple:
        return () if self.planner is None else (self.planner,)

    def step_coupled_block(self, ticks, upstream, on_error=None) -> list:
        """This estimator and the planner it follows over a block of ticks
        (:func:`.friction_block.step_with_planner`): their estimate blocks."""
        from .friction_block import step_with_planner
        return step_with_planner(self, self.planner, ticks, upstream, on_error)

    def _planner_abort(self) -> str:
        """The reason the followed planner published an abort with, if it makes the window
        unusable ("" otherwise)."""
        pl = self.planner
        if pl is None:
            return ""
        from ..control.planner import ABORT, ABORT_CODES
        pub = pl.published()
        if pub.get("req_state") != ABORT:
            return ""
        code = pub.get("abort_reason", 0.0)
        name = next((k for k, c in ABORT_CODES.items() if c == code), "")
        return name if name in self.opt["unusable_aborts"] else ""

    # ---- per tick -----------------------------------------------------------------------------
    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the axles' signals, the excitation test, a window opened, the pre-trigger
        buffer, the open window advanced (its rows, aborts and end)."""
        if t < self._t_last:
            self._clock_stepped_back(u)
        self._t_last = t
        return self.tick(t, u, axle_signals(self.vc, u, upstream),
                         self.pitch.step(t, u, upstream))

    def tick(self, t: float, u: TickInputs, s: AxleSignals, theta: float) -> list[Estimate]:
        """The tick after the clock's check, from its signals and pitch change (:meth:`step`;
        :mod:`.friction_block` gives them as a block's columns): ``u`` only where a window
        closes (its position)."""
        excite = (s.ok and finite(s.v) and abs(s.v) >= self.opt["min_speed_mps"]
                  and abs(s.a_x - s.beta) < self.opt["max_accel_mps2"]
                  and (opposite(s, 0, self.opt) or opposite(s, 1, self.opt)))
        w = self._win
        if w is None:
            w = self._maybe_open(t, s, excite)
        self._buffer_pre(t, s, theta)
        if w is not None:
            cond = excite if w.kind == "excitation" else (
                s.ok and finite(s.v) and s.util[w.axle] >= self.opt["passive_util_off"]
                and not excite and passive_ref(s, w.axle, self.opt))
            window_rows(w, t, s, cond, self.opt["max_invalid_s"], theta, self.vc.g)
            self._window_end(w, t, u, cond)
        self._out = self._outputs(t)
        return self._out

    def _clock_stepped_back(self, u: TickInputs) -> None:
        """The clock stepped back: the buffered rows are of another time base."""
        self._pre.clear()
        if self._win is not None:
            self._win.aborted = "clock step"
            self._close(self._win, u)
            self._win = None

    def _maybe_open(self, t: float, s: AxleSignals, excite: bool) -> Optional[Window]:
        """Open an excitation window, or a passive one (one axle well used while the other
        rolls freely)."""
        o, util = self.opt, s.util
        kind = None
        if excite:
            kind = "excitation"
        elif (s.ok and finite(s.v) and abs(s.v) >= o["min_speed_mps"]
              and max(util) >= o["passive_util_on"]
              and passive_ref(s, 0 if util[0] >= util[1] else 1, o)):
            kind = "passive"
        if kind is not None:
            axle = 0 if (util[0] >= util[1] if kind == "passive" else opposite(s, 0, self.opt)) else 1
            self._win = self._open(kind, axle, t, s.v, s.v_std, s.beta)
        return self._win

    def _buffer_pre(self, t: float, s: AxleSignals, theta: float) -> None:
        """The pre-trigger buffer: the last ``pre_trigger_s`` of valid rows."""
        if s.ok and finite(s.v):
            self._pre.append((t, s.wr[0], s.wr[1], s.a_x, s.F[0], s.F[1], s.Fz[0], s.Fz[1], s.v,
                              s.v_std, s.beta, s.sF[0], s.sF[1], s.m_est, theta, s.sFz[0], s.sFz[1]))
        else:
            self._pre.clear()
        while self._pre and t - self._pre[0][0] > self.opt["pre_trigger_s"]:
            self._pre.pop(0)

    def _window_end(self, w: Window, t: float, u: TickInputs, cond: bool) -> None:
        """Abort a window too long or aborted by the planner; close it when aborted or its
        condition has failed for ``end_hold_s``."""
        o = self.opt
        if t - w.t0 > (o["max_window_s"] if w.kind == "excitation" else o["max_passive_s"]):
            w.aborted = "too long"
        why = self._planner_abort() if w.kind == "excitation" else ""
        if why:
            w.aborted = f"planner aborted: {why}"
        if cond:
            w.t_fail = None
        elif w.t_fail is None:
            w.t_fail = t
        if w.aborted or (w.t_fail is not None and t - w.t_fail >= o["end_hold_s"]):
            self._close(w, u)
            self._win = None

    def _open(self, kind: str, axle: int, t: float, v: float, v_std: float, beta: float) -> Window:
        """A new window, started from the pre-trigger buffer: the ramp's first, low-slip part
        (before both axles' forces were clear of zero) is where C and the velocity show best."""
        pre = self._pre
        if not pre:
            w = Window(kind, axle, t, v, v_std, beta)
            w.grade_std = self.pitch.offset_std()
            return w
        t0, v0, v0_std, beta0 = pre[0][0], pre[0][8], pre[0][9], pre[0][10]
        w = Window(kind, axle, t0, v0, v0_std, beta0)
        w.t_trigger = t
        w.grade_std = self.pitch.offset_std()
        for (tk, wf, wrr, ak, Ff, Fr, Zf, Zr, vk, _s, _b, sf, sr, mk, thk, sZf, sZr) in pre:
            ac = w.accel(ak, thk, self.vc.g)
            if w.t_prev is not None:
                w.v_int += 0.5 * (w.a_prev + ac) * (tk - w.t_prev)
            w.t_prev, w.a_prev = tk, ac
            row = (tk, wf if axle == 0 else wrr, w.v_int if kind == "excitation" else vk,
                   Ff if axle == 0 else Fr, Zf if axle == 0 else Zr)
            if finite(*row):
                w.rows.append(row + (sZf if axle == 0 else sZr,))
                w.bal.append((Ff, sf, Fr, sr, ak - w.beta, mk) if axle == 0
                             else (Fr, sr, Ff, sf, ak - w.beta, mk))
        return w

    # ---- window end ---------------------------------------------------------------------------
    def _close(self, w: Window, u: TickInputs) -> None:
        o = self.opt
        rows = np.array(w.rows, dtype=float).reshape(-1, 6)
        # the grade rate's std through the window: the pitch gyro's offset std, or without a
        # pitch rate the road's (an unobserved grade change drifts the velocity alike)
        g_std = ((w.grade_std if finite(w.grade_std) else o["grade_rate_std_rad_s"])
                 if w.kind == "excitation" else math.nan)   # passive: v̂ tracks the grade
        rows = np.column_stack([rows[:, :5], np.full(len(rows), g_std), rows[:, 5]])
        bal = np.array(w.bal, dtype=float).reshape(-1, 6)
        if len(rows) and w.kind == "excitation":
            # the ramp up only: after the peak force the torque returns (relaxation hysteresis)
            sgn = 1.0 if rows[:, 3].sum() >= 0 else -1.0
            rows = rows[: int(np.argmax(sgn * rows[:, 3])) + 1]
            bal = bal[: len(rows)]
        rec: dict[str, Any] = {
            "t_start": float(w.t_trigger),      # detected; the fit's data start earlier:
            "t_data_start": float(rows[0, 0]) if len(rows) else w.t0,   # the pre-trigger ramp
            "t_end": float(rows[-1, 0]) if len(rows) else w.t0,
            "axle": "front" if w.axle == 0 else "rear", "passive": w.kind == "passive",
            "mu": None, "mu_std": None, "slip_stiffness": None, "slip_stiffness_std": None,
            "max_utilization": None, "samples": int(len(rows)), "valid": False, "reason": "",
            "gps_latitude": None, "gps_longitude": None,
        }
        lat, lon = u.get("gps_latitude"), u.get("gps_longitude")
        if finite(lat, lon):
            rec["gps_latitude"], rec["gps_longitude"] = float(lat), float(lon)
        if w.aborted:
            rec["reason"] = f"aborted: {w.aborted}"
        elif len(rows) < o["min_samples"]:
            rec["reason"] = f"short: {len(rows)} samples < {o['min_samples']}"
        else:
            scale = (self.axle_scale(bal) if w.kind == "excitation" and o["force_balance"]
                     else None)
            try:
                self._fit(rows, w.kind, w.v0_std, rec, learn=True, scale=scale)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
                rec["reason"] = f"fit failed: {exc}"
            self.window_data.append((rows, w.kind, w.v0_std, scale))
            del self.window_data[:-self.opt["keep_windows"]]
        if w.kind == "excitation" or rec["valid"]:
            self.records.append(rec)   # passive windows that taught nothing are not kept
        if rec["valid"]:
            self._latest = rec

    def refit(self, rows: np.ndarray, kind: str = "excitation", v0_std: float = 0.02,
              scale: Optional[Mapping[str, Any]] = None) -> dict:
        """Fit one window's buffered rows (``window_data``: rows, kind, v0 std, force-balance
        scale) again with this estimator's present shape, without learning from it (benchmarks:
        a vehicle that learned from other drives)."""
        rec: dict[str, Any] = {"passive": kind == "passive", "valid": False, "reason": ""}
        self._fit(np.asarray(rows, float), kind, v0_std, rec, learn=False, scale=scale)
        return rec

    # ---- the torque scale from the vehicle's force balance -------------------------------------
    def axle_scale(self, bal: np.ndarray) -> dict[str, Any]:
        """The excited axle's force scale from the force balance of the whole vehicle
        (:func:`.friction_balance.axle_scale`, with this estimator's options)."""
        return axle_scale(self.opt, bal)

    def _drift_prior(self, rows: np.ndarray) -> dict:
        """The window velocity's drift left by the grade tracking: the grade rate's error δq
        (rad/s; prior std in the rows' sixth column: the pitch gyro's offset std, or the road's
        grade-rate std where the grade is not tracked) integrates into a velocity error
        ``g δq t²/2``. ``{}`` where no prior is given (rows of five columns)."""
        if rows.shape[1] < 6 or not math.isfinite(rows[0, 5]) or rows[0, 5] <= 0:
            return {}
        t = rows[:, 0] - rows[0, 0]
        return dict(db_prior_std=float(rows[0, 5]), drift_shape=0.5 * self.vc.g * t * t)

    def _model_error(self, imp, data, shape, c_std: float, kw: dict, drift: dict) -> tuple:
        """The improved fit's model error: ``(σ_μ, σ_C, shape σ_μ, shape weights, drift σ_μ)``.

        The spread over the tyre shapes (c ± c_std, E ± ``shape_e_std``) weighed by their
        likelihood (:func:`.friction_fit.shape_spread`, eq. 3.35), and the drift's reach: the
        drift is not fitted (in the linear region it trades against C, and a free drift takes
        up the shape's error), μ is far from linear in the curvature a drift fakes, so the
        window is refitted with the drift two prior stds either side (not weighed by the data:
        the shape's error would pick one), half their RMS distance taken as the std (a secant
        over ±2σ: μ grows without bound as the curvature seen goes to 0, a ±1σ secant would
        understate the tail), as wide as μ's range when a ±2σ fit does not converge inside the
        bounds (μ is then not determined). Plus ``shape_floor_rel``."""
        o = self.opt
        wr, v, f, fz = data
        others = [fit_window(wr, v, f, fz, model="mf", shape=sh, **kw)
                  for sh in shape_grid(shape, c_std, o["shape_e_std"])]
        s_mu, s_c, shape_w = shape_spread(imp, others)
        d_mu = d_c = 0.0
        if drift:
            held = [fit_window(wr, v + sg * drift["db_prior_std"] * drift["drift_shape"], f, fz,
                               model="mf", shape=shape, **kw) for sg in (-2.0, 2.0)]
            d_mu = 0.5 * math.sqrt(sum((h.mu - imp.mu) ** 2 for h in held) / 2.0)
            d_c = 0.5 * math.sqrt(sum((h.slip_stiffness - imp.slip_stiffness) ** 2
                                      for h in held) / 2.0)
            if not all(h.valid for h in held):   # μ not determined: as wide as its range
                d_mu, d_c = max(d_mu, MU_BOUNDS[1]), max(d_c, imp.slip_stiffness)
        fl = o["shape_floor_rel"]
        return (math.sqrt(s_mu ** 2 + d_mu ** 2 + (fl * imp.mu) ** 2),
                math.sqrt(s_c ** 2 + d_c ** 2 + (fl * imp.slip_stiffness) ** 2), s_mu, shape_w, d_mu)

    def _fit(self, rows: np.ndarray, kind: str, v0_std: float, rec: dict, learn: bool,
             scale: Optional[Mapping[str, Any]] = None) -> None:
        o = self.opt
        t, wr, v, f_raw, fz = rows[:, :5].T
        sc = float(scale["scale"]) if scale else 1.0
        sc_std = float(scale["scale_std"]) if scale else o["torque_scale_std"]
        f = f_raw / sc          # the excited axle's force, its scale from the force balance
        drift = self._drift_prior(rows)
        kw = dict(t_rel=t - t[0], dv_prior_std=max(v0_std, 0.005))
        base = fit_window(wr, v, f_raw, fz, model="brush", **kw)   # the thesis method as it is
        shape = self.shape
        imp = fit_window(wr, v, f, fz, model="mf", shape=shape, **kw)
        fzm = float(np.mean(fz))
        fz_rel = load_rel_std(rows, o["fz_scale_std"])
        sens = math.hypot(sc_std, fz_rel)   # relative, on μ
        b_sens = math.hypot(o["torque_scale_std"], fz_rel)
        gap = abs(base.mu - imp.mu * sc)
        gap_c = abs(base.slip_stiffness - imp.slip_stiffness * sc)
        # baseline: its model error is read as its distance to the shape model (the brush curve's
        # fixed shape is the error; the MF curve spans the real tyre's shapes)
        b_mu_std = math.sqrt(base.std_mu ** 2 + gap ** 2 + (b_sens * base.mu) ** 2)
        b_c_std = math.sqrt(base.std_slip_stiffness ** 2 + gap_c ** 2
                            + (o["torque_scale_std"] * base.slip_stiffness) ** 2)
        # improved: the model error is the shape's: μ refitted with c one std away (the learned
        # c's std, else the prior's), plus a floor for the curvature E held at its prior. The
        # learned c's pooled std assumes the single windows' c unbiased, but they come from the
        # same sensors whose scale and slip errors the shape absorbs (and E is held): with
        # ``shape_gap_std`` the learned c moves by at least its distance to the generic prior —
        # near the peak μ hardly depends on c and this costs little, below it the extrapolation's
        # risk shows (held-out seeds: docs/friction.md)
        u_max = min(max(imp.max_utilization, 0.0), 1.0)
        learned = self.shape_count >= 1
        c_std = self.shape_std if learned else o["shape_prior_std"]
        if learned and o["shape_gap_std"]:
            c_std = max(c_std, abs(shape[0] - DEFAULT_SHAPE[0]))
        err = self._model_error(imp, (wr, v, f, fz), shape, c_std, kw, drift)
        ext_mu, ext_c, s_mu, shape_w, d_mu = err
        i_mu_std = math.sqrt(imp.std_mu ** 2 + ext_mu ** 2 + (sens * imp.mu) ** 2)
        i_c_std = math.sqrt(imp.std_slip_stiffness ** 2 + ext_c ** 2
                            + (sc_std * imp.slip_stiffness) ** 2)
        try:
            noise = max(imp.noise_var, 1.0)
            cb = crlb(imp.mu, imp.slip_stiffness, fzm, noise,
                      util_of_mu=min(max(u_max, 0.05), 0.99), samples=len(f))
            crlb_mu, crlb_c = cb.std_mu, cb.std_slip_stiffness
        except Exception:   # noqa: BLE001 - the bound is a diagnostic only
            crlb_mu = crlb_c = math.nan
        min_u = o["passive_min_utilization"] if kind == "passive" else o["min_utilization"]

        # a curve needs a ramp, not a cluster: a steady brake or drive force sits at one
        # operating point, from which μ and C are not separable (whatever the Jacobian says)
        af = np.abs(f_raw)
        ramp = float(np.mean((af > 0.25 * af.max()) & (af < 0.75 * af.max())))

        def ok(fit, mu_std):
            return bool(fit.valid and math.isfinite(mu_std) and mu_std <= o["max_mu_std"]
                        and min_u <= fit.max_utilization <= o["max_utilization"]
                        and ramp >= o["min_ramp_fraction"])

        valid = ok(imp, i_mu_std)
        rec.update(high_utilization=bool(valid and imp.max_utilization >= o["claim_min_utilization"]))
        rec.update(mu=imp.mu, mu_std=i_mu_std, slip_stiffness=imp.slip_stiffness,
                   slip_stiffness_std=i_c_std, max_utilization=imp.max_utilization,
                   valid=valid, velocity_offset_mps=imp.dv, velocity_offset_std_mps=imp.std_dv,
                   mu_fit_std=imp.std_mu, crlb_mu_std=crlb_mu, crlb_slip_stiffness_std=crlb_c,
                   fz_n=fzm, shape=list(shape), shape_learned=learned, ramp_fraction=ramp,
                   torque_scale=sc, torque_scale_std=sc_std, fz_rel_std=fz_rel, shape_mu_std=s_mu,
                   shape_weights=shape_w, drift_mu_std=d_mu,
                   pitch_offset_std_rad_s=drift.get("db_prior_std"),
                   force_balance=dict(scale) if scale else None,
                   reason="" if valid else "not excited enough or uncertain",
                   baseline={"method": "brush eq. 3.36", "mu": base.mu, "mu_std": b_mu_std,
                             "mu_fit_std": base.std_mu, "slip_stiffness": base.slip_stiffness,
                             "slip_stiffness_std": b_c_std,
                             "max_utilization": base.max_utilization,
                             "velocity_offset_mps": base.dv, "valid": ok(base, b_mu_std)})
        # a well-excited excitation teaches the tyre shape (the vehicle's, kept across drives)
        if (learn and kind == "excitation" and valid
                and imp.max_utilization >= o["shape_min_utilization"]):
            got = self.shape_from_window(np.column_stack([t, wr, v, f, fz, rows[:, 5:6]]
                                                         if rows.shape[1] > 5 else
                                                         [t, wr, v, f, fz]), v0_std)
            if got is not None:
                self.learn_shape(got[0], got[1], float(t[-1]))
                rec["shape_fit"] = list(got)

    # ---- outputs ------------------------------------------------------------------------------
    def _outputs(self, t: float) -> list[Estimate]:
        r = self._latest
        src = self.name
        if r is None:
            nan = math.nan
            return [estimate("mu", nan, nan, False, t, src),
                    estimate("slip_stiffness", nan, nan, False, t, src),
                    estimate("axle", nan, nan, False, t, src),
                    estimate("passive", nan, nan, False, t, src)]
        tu = r["t_end"]
        return [estimate("mu", r["mu"], r["mu_std"], True, tu, src),
                estimate("slip_stiffness", r["slip_stiffness"], r["slip_stiffness_std"], True, tu, src),
                estimate("axle", 0.0 if r["axle"] == "front" else 1.0, 0.0, True, tu, src),
                estimate("passive", 1.0 if r["passive"] else 0.0, 0.0, True, tu, src)]

    def finish(self, u: Optional[TickInputs] = None) -> None:
        """Close a window still open at the end of a replay (it is kept as aborted)."""
        if self._win is not None:
            self._win.aborted = "recording ended"
            self._close(self._win, u or TickInputs(math.nan, {}, {}, {}))
            self._win = None

    def summary(self) -> dict[str, Any]:
        def clean(x):
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [clean(v) for v in x]
            if isinstance(x, (float, np.floating)):
                return float(x) if math.isfinite(x) else None
            if isinstance(x, np.bool_):
                return bool(x)
            return x
        out = {e.name: e.as_dict() for e in self._out if e.name in ("mu", "slip_stiffness")}
        out.update({"friction": clean(self.records),
                "friction_shape": {"shape": list(self.shape), "c_std": clean(self.shape_std),
                                   "learned_from": self.shape_count}})
        return out
