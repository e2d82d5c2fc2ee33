"""The friction estimator's windows: per-tick axle signals, the tests that hold a window, its rows.

:class:`.friction.FrictionEstimator` detects excitation windows (one axle driven against the
other, Paper C) and passive ones (one axle well used while the other rolls freely) from the
signals read here each tick (:func:`axle_signals`: each axle's tyre force ``F_x`` of
:mod:`.tyre_forces`, eq. 3.30–3.31, its load and mean wheel ground speed), and buffers the open
window's rows (:func:`window_rows`) for the fit at its end.
"""
from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Optional

import numpy as np

from ._common import WHEELS, VehicleConstants, finite
from .base import Estimate, TickInputs


class Window:
    """An open excitation or passive window: its rows, force-balance rows and the velocity
    carried through it."""

    __slots__ = ("kind", "axle", "t0", "t_trigger", "t_last_ok", "t_fail", "rows", "bal", "v0", "v0_std",
                 "beta", "v_int", "t_prev", "a_prev", "aborted", "theta0", "th_prev", "grade_std")

    def __init__(self, kind: str, axle: int, t0: float, v0: float, v0_std: float, beta: float):
        self.kind, self.axle, self.t0 = kind, axle, t0
        self.t_trigger = t0
        self.t_last_ok = t0
        self.t_fail: Optional[float] = None
        self.rows: list[tuple[float, ...]] = []   # t, ωR, v, F_x, F_z, σ(F_z)
        # per row, for the force balance: F_x and its std of the excited and the holding axle,
        # the accelerometer a_x − β̂, the mass
        self.bal: list[tuple[float, float, float, float, float, float]] = []
        self.v0, self.v0_std, self.beta = v0, v0_std, beta
        self.v_int = v0
        self.t_prev: Optional[float] = None
        self.a_prev = math.nan
        self.aborted = ""
        # the road's pitch change through the window (∫ pitch rate): its first value, the previous
        # row's, and the std of the pitch gyro's offset (NaN: no pitch rate, the grade is held)
        self.theta0 = math.nan
        self.th_prev = math.nan
        self.grade_std = math.nan

    def accel(self, a_x: float, theta: float, g: float) -> float:
        """The speed's rate ``a_x − β̂(t₀) − g (θ − θ₀)``: the accelerometer reads the road's
        grade as acceleration, and β̂ holds the grade of the window's start (the velocity
        filter coasts while no wheel rolls freely), so a grade change through the window is
        taken out by the integrated pitch rate when it is known."""
        if finite(theta) and not finite(self.theta0):
            self.theta0 = theta
        dth = theta - self.theta0 if finite(theta, self.theta0) else 0.0
        return a_x - self.beta - g * dth


class AxleSignals(NamedTuple):
    """One tick's signals per axle (front, rear) and the upstream estimates the windows use."""

    F: tuple            # tyre force F_x, N
    sF: tuple           # its std
    Fz: tuple           # load F_z, N
    sFz: tuple          # its std
    wr: tuple           # mean wheel ground speed ω R, m/s
    ax_ok: list         # force, load and ω R finite, load > 0
    util: list          # |F_x| / F_z
    brake: list         # a clear friction-brake pressure
    ok: bool            # a_x finite and one axle at least ax_ok
    a_x: float
    v: float            # v̂_x, its std, β̂, the mass
    v_std: float
    beta: float
    m_est: float
    tau: tuple          # age of each axle's wheel-speed samples at the tick, s


def axle_signals(vc: VehicleConstants, u: TickInputs, upstream: Mapping[str, Estimate]) -> AxleSignals:
    """Per axle: the tyre force (eq. 3.30–3.31 of :mod:`.tyre_forces`) and its std, the
    load, the mean wheel ground speed ω R, the force utilization and the friction brake;
    the velocity estimate, β̂ and the mass."""
    R = vc.R

    def up(name):
        e = upstream.get(name)
        return e.value if e is not None and e.valid else math.nan

    fx = [up(f"fx_{w}_n") for w in WHEELS]
    sfx = [upstream[f"fx_{w}_n"].std if f"fx_{w}_n" in upstream else math.nan for w in WHEELS]
    m_est = up("mass_kg")
    m_est = m_est if finite(m_est) and m_est > 0 else vc.m
    fz = [up(f"fz_{w}_n") for w in WHEELS]
    sfz = [upstream[f"fz_{w}_n"].std if f"fz_{w}_n" in upstream else math.nan for w in WHEELS]
    om = [u.get(f"wheel_speed_{w}") for w in WHEELS]
    a_x = u.get("accel_x")
    # the speed in the wheels' own frame (their nominal radius): a slip against it does not
    # carry the rolling radius's error, which the wheels and v_x share
    key = "vx_wheel_frame_mps" if "vx_wheel_frame_mps" in upstream else "vx_mps"
    v = up(key)
    ve = upstream.get(key)
    v_std = ve.std if ve is not None and finite(ve.std) else 0.05
    beta = up("accel_bias_x_mps2")
    beta = beta if finite(beta) else 0.0
    # how long before the tick each axle's wheel speeds were measured (the held samples' age):
    # its ω R is paired with the speed of that instant (window_rows)
    tau = tuple(0.5 * (u.age(f"wheel_speed_{a}") + u.age(f"wheel_speed_{b}"))
                for a, b in (("fl", "fr"), ("rl", "rr")))
    F = (fx[0] + fx[1], fx[2] + fx[3])
    # an axle's two wheels share its motor's (and brake gain's) scale error: the stds add
    sF = (sfx[0] + sfx[1], sfx[2] + sfx[3])
    Fz = (fz[0] + fz[1], fz[2] + fz[3])
    # most of a load's std is the mass's and l_f's, which the two wheels of an axle share
    sFz = (sfz[0] + sfz[1], sfz[2] + sfz[3])
    wr = (0.5 * (om[0] + om[1]) * R, 0.5 * (om[2] + om[3]) * R)
    ax_ok = [finite(F[i], Fz[i], wr[i]) and Fz[i] > 0 for i in (0, 1)]
    util = [abs(F[i]) / Fz[i] if ax_ok[i] else 0.0 for i in (0, 1)]
    # an axle's force is unknown while its friction brake's gain is not yet learned: a clear
    # brake pressure there still says "braking" (the other axle of a brake-held excitation)
    brake = [max(u.get(f"brake_pressure_{w}", 0.0) for w in pair) > 0.5e5
             for pair in (("fl", "fr"), ("rl", "rr"))]
    ok = finite(a_x) and (ax_ok[0] or ax_ok[1])
    return AxleSignals(F, sF, Fz, sFz, wr, ax_ok, util, brake, ok, a_x, v, v_std, beta, m_est, tau)


def opposite(s: AxleSignals, i: int, o: dict) -> bool:
    """Axle i driven/braked against the other, clearly."""
    j = 1 - i
    if not s.ax_ok[i] or s.util[i] <= o["min_axle_util"]:
        return False
    if s.ax_ok[j]:
        return s.F[i] * s.F[j] < 0.0 and s.util[j] > o["min_axle_util"]
    return s.F[i] > 0.0 and s.brake[j]


def passive_ref(s: AxleSignals, i: int, o: dict) -> bool:
    """The other axle rolls freely: the velocity estimate holds."""
    j = 1 - i
    return s.ax_ok[j] and s.util[j] <= o["passive_other_max_util"] and not s.brake[j]


def window_rows(w: Window, t: float, s: AxleSignals, cond: bool, max_invalid_s: float,
                theta: float = math.nan, g: float = 9.81) -> None:
    """A row of the open window (while its condition holds) and of the force balance; the
    velocity through the window: v̂(t₀) and the integrated accelerometer (``Window.accel``:
    the grade change from the integrated pitch rate ``theta`` taken out)."""
    if s.ok:
        a_x = w.accel(s.a_x, theta, g)
        if w.t_prev is not None and finite(w.a_prev):
            w.v_int += 0.5 * (w.a_prev + a_x) * (t - w.t_prev)
        w.t_prev, w.a_prev = t, a_x
        w.t_last_ok = t
        # passive: one axle at least rolls freely, the velocity estimate holds (and a long
        # drive changes grade, which a frozen β would integrate as a drift)
        v_row = w.v_int if w.kind == "excitation" else s.v
        tau = s.tau[w.axle]
        if finite(v_row, tau):      # v_x when the axle's ω R was measured
            v_row -= a_x * tau
        if cond and s.ax_ok[w.axle] and finite(v_row):
            F, sF = s.F, s.sF
            w.rows.append((t, s.wr[w.axle], v_row, F[w.axle], s.Fz[w.axle], s.sFz[w.axle]))
            j = 1 - w.axle
            # the balance takes the specific force as read (the grade is no force on the tyres)
            w.bal.append((F[w.axle], sF[w.axle], F[j], sF[j], s.a_x - w.beta, s.m_est))
    elif t - w.t_last_ok > max_invalid_s:
        w.aborted = "inputs invalid"


def load_rel_std(rows, fallback: float) -> float:
    """The excited axle's load, relative std through a window: its published ``F_z`` std
    (:mod:`.tyre_forces`: the mass's and l_f's — a boot load the seatbelt estimate cannot place —
    and the load transfer's) over the load, both averaged over the rows (the seventh column, as
    :meth:`.friction.FrictionEstimator._close` builds them). μ is the peak force over the load, so
    it carries this relative error. ``fallback`` where the rows carry no load std."""
    if rows.shape[1] > 6:
        s, fz = rows[:, 6], rows[:, 4]
        ok = np.isfinite(s) & np.isfinite(fz) & (fz > 0)
        if ok.any():
            return float(np.mean(s[ok]) / np.mean(fz[ok]))
    return fallback


class PitchIntegrator:
    """The body's nose-up pitch change ``θ = −∫(q − b̂) dt`` from the pitch-rate gyro (ISO 8855:
    ``q`` positive nose-down), for the grade change through a window (:meth:`Window.accel`).

    The gyro's offset ``b̂`` is the mean pitch rate over the standstills seen (the velocity
    estimator's ``standstill``: the body does not pitch then), its std the samples' spread over
    √N, at least ``floor``. Until 50 standstill samples measured it the offset is unknown — a
    gyro's offset (≈ 0.001 rad/s) integrated over a window is as large as the grade change it
    would measure — and ``θ`` is NaN (the grade is held), as it is while the pitch rate is
    missing or invalid; it restarts at 0 after."""

    MIN_SAMPLES = 50

    def __init__(self, floor: float):
        self.floor = floor
        self.n, self.sum, self.sum2 = 0, 0.0, 0.0
        self.theta = math.nan
        self._t: Optional[float] = None

    def offset(self) -> float:
        return self.sum / self.n if self.n else 0.0

    def offset_std(self) -> float:
        """The std of the offset (rad/s); NaN while it is unknown (no standstill yet)."""
        if self.n < self.MIN_SAMPLES:
            return math.nan
        var = max(self.sum2 / self.n - self.offset() ** 2, 0.0)
        return max(math.sqrt(var / self.n), self.floor)

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> float:
        """θ at ``t`` (rad, since the gyro's last restart); NaN where the grade is not tracked."""
        q = u.get("pitch_rate") if u.has("pitch_rate") else math.nan
        st = upstream.get("standstill")
        return self.advance(t, q, st is not None and st.valid and st.value >= 0.5)

    def advance(self, t: float, q: float, still: bool) -> float:
        """:meth:`step` from the tick's pitch rate ``q`` (NaN: none) and whether the vehicle
        stands still."""
        return self.run((t,), (q,), (still,))[0][0]

    def run(self, ts, qs, stills, marks=()) -> tuple[list, dict]:
        """:meth:`advance` over ticks (their times, pitch rates and standstills: a block's
        columns as lists): θ of each, and the offset's sums ``(n, sum, sum2)`` after each tick
        whose index is in ``marks`` (what :meth:`offset_std` reads there)."""
        n, s1, s2, th, tp = self.n, self.sum, self.sum2, self.theta, self._t
        nan, isfinite, low = math.nan, math.isfinite, self.MIN_SAMPLES
        out, at = [], {}
        for t, q, still in zip(ts, qs, stills):
            if q is None or not isfinite(q):
                th, tp = nan, None
            else:
                if still:
                    n += 1
                    s1 += q
                    s2 += q * q
                if n < low:
                    th, tp = nan, None
                else:
                    if tp is None or not isfinite(th) or t < tp:
                        th = 0.0
                    else:        # offset(): n ≥ MIN_SAMPLES here
                        th -= (q - s1 / n) * (t - tp)
                    tp = t
            out.append(th)
            if marks and len(out) - 1 in marks:
                at[len(out) - 1] = (n, s1, s2)
        self.n, self.sum, self.sum2, self.theta, self._t = n, s1, s2, th, tp
        return out, at
