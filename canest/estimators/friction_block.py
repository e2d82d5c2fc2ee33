"""Friction and the excitation planner over a block of ticks: the coupled pair's block step.

The friction estimator follows the planner's published state of the previous tick (an
excitation the planner aborted as unusable is not fitted) and the planner reads friction's μ̂,
axle and Ĉ of the same tick, so the two are stepped together, tick by tick in effect, with the
numbers of as many :meth:`~.friction.FrictionEstimator.step` and
:meth:`~canest.control.planner.ExcitationPlanner.step` calls:

- the signals friction reads each tick (:func:`.friction_windows.axle_signals`: the axles'
  forces, loads, ω R, utilization, brakes; v̂, β̂, the mass) are computed for the whole block
  at once from the upstream estimates' columns (:class:`BlockSignals`), and with them the
  tests that open a window (an excitation: one axle against the other; a passive window);
- friction's pitch integrator runs over the block's pitch rates before the ticks;
- while no window is open and none opens, friction's tick only keeps the pre-trigger buffer (the
  last ``pre_trigger_s`` of valid rows) and publishes the latest window's estimates: those ticks
  are skipped, the buffer made from the columns where a window opens and at the block's end, and
  the planner steps them as one run of its kernel (:meth:`~canest.control.planner.
  ExcitationPlanner.step_rows`: compiled, one loop over the rows, back in Python only where a
  tick needs its plan or has events);
- a tick where a window opens, is open or the clock steps back runs friction's tick in Python
  (:meth:`~.friction.FrictionEstimator.tick`, the window's rows and its fit at its end), then the
  planner's tick.

Where friction raises at a tick it publishes nothing there (``on_error``), as the per-tick chain
steps it.
"""
from __future__ import annotations

import math
from bisect import bisect_left
from typing import Any, Callable, Optional

import numpy as np

from ..kernels import planner_layout as PL
from ._common import WHEELS
from .blocks import VALID, EstimateBlock, unpublished
from .friction_windows import AxleSignals

_NAN = math.nan
ROLES = tuple(f"wheel_speed_{w}" for w in WHEELS) + ("accel_x",) + tuple(
    f"brake_pressure_{w}" for w in WHEELS) + ("pitch_rate",)
UPSTREAM = tuple(f"fx_{w}_n" for w in WHEELS) + tuple(f"fz_{w}_n" for w in WHEELS) + (
    "mass_kg", "vx_wheel_frame_mps", "vx_mps", "accel_bias_x_mps2", "standstill")
OUTPUTS = ("mu", "slip_stiffness", "axle", "passive")
#: the planner's upstream entries friction publishes: (its UPSTREAM index, friction's output)
_TO_PLANNER = ((PL.UP_MU, 0), (PL.UP_AXLE, 2), (PL.UP_CS, 1))


class BlockSignals:
    """:func:`.friction_windows.axle_signals` of every tick of a block, as columns (arrays of
    ``n``), and the tests on them that open a window (``opens``) and make a tick's pre-trigger
    row (``pre_ok``); :meth:`at` one tick's :class:`~.friction_windows.AxleSignals`."""

    def __init__(self, vc, opt: dict, ticks, upstream):
        vals, valid, ages = ticks.columns(ROLES)
        got = (valid == 1) & (vals == vals)          # TickInputs.get: the value, NaN else
        held = np.where(got, vals, _NAN)
        press = np.where(got[:, 5:9], vals[:, 5:9], 0.0)
        cols = upstream.columns(UPSTREAM)
        code = cols[:, 2::3]
        val = np.where(code == 1.0, cols[:, 0::3], _NAN)   # the value where valid, else NaN
        std, there = cols[:, 1::3], code != -1.0
        fx, sfx, fz, sfz = val[:, 0:4], std[:, 0:4], val[:, 4:8], std[:, 4:8]
        m = val[:, 8]
        wf = there[:, 9]                 # the wheel frame's speed where it is published
        v = np.where(wf, val[:, 9], val[:, 10])
        v_std = np.where(wf, std[:, 9], std[:, 10])
        v_std = np.where((wf | there[:, 10]) & np.isfinite(v_std), v_std, 0.05)
        beta = val[:, 11]
        om, a_x = held[:, 0:4], held[:, 4]
        R = vc.R
        F = (fx[:, 0] + fx[:, 1], fx[:, 2] + fx[:, 3])
        Fz = (fz[:, 0] + fz[:, 1], fz[:, 2] + fz[:, 3])
        wr = (0.5 * (om[:, 0] + om[:, 1]) * R, 0.5 * (om[:, 2] + om[:, 3]) * R)
        ax_ok = [np.isfinite(F[i]) & np.isfinite(Fz[i]) & np.isfinite(wr[i]) & (Fz[i] > 0)
                 for i in (0, 1)]
        with np.errstate(divide="ignore", invalid="ignore"):
            util = [np.where(ax_ok[i], np.abs(F[i]) / Fz[i], 0.0) for i in (0, 1)]
        # Python's max(a, b): b where b > a, else a
        brake = [np.where(press[:, k + 1] > press[:, k], press[:, k + 1], press[:, k]) > 0.5e5
                 for k in (0, 2)]
        ok = np.isfinite(a_x) & (ax_ok[0] | ax_ok[1])
        self.cols = {
            "F0": F[0], "F1": F[1], "sF0": sfx[:, 0] + sfx[:, 1], "sF1": sfx[:, 2] + sfx[:, 3],
            "Fz0": Fz[0], "Fz1": Fz[1], "sFz0": sfz[:, 0] + sfz[:, 1],
            "sFz1": sfz[:, 2] + sfz[:, 3], "wr0": wr[0], "wr1": wr[1], "ax0": ax_ok[0],
            "ax1": ax_ok[1], "u0": util[0], "u1": util[1], "b0": brake[0], "b1": brake[1],
            "ok": ok, "a_x": a_x, "v": v, "v_std": v_std,
            "beta": np.where(np.isfinite(beta), beta, 0.0),
            "m": np.where(np.isfinite(m) & (m > 0), m, vc.m),
            "tau0": 0.5 * (ages[:, 0] + ages[:, 1]), "tau1": 0.5 * (ages[:, 2] + ages[:, 3])}
        self.q = held[:, 9].tolist()
        self.still = ((code[:, 12] == 1.0) & (cols[:, 36] >= 0.5)).tolist()
        self.pre_ok = ok & np.isfinite(v)
        self.opens = self._opens(opt)
        self._lists: Optional[dict] = None

    def _opens(self, o: dict) -> np.ndarray:
        """Where a window opens if none is open: an excitation (:func:`.friction_windows.
        opposite` of either axle at a near-constant speed) or a passive window
        (:func:`.friction_windows.passive_ref` of the better-used axle)."""
        c = self.cols
        F, ax, u, b = (c["F0"], c["F1"]), (c["ax0"], c["ax1"]), (c["u0"], c["u1"]), \
            (c["b0"], c["b1"])
        lo = o["min_axle_util"]

        def opposite(i):
            j = 1 - i
            other = np.where(ax[j], (F[i] * F[j] < 0.0) & (u[j] > lo), (F[i] > 0.0) & b[j])
            return ax[i] & (u[i] > lo) & other

        def passive_ref(j):      # the other axle j rolls freely
            return ax[j] & (u[j] <= o["passive_other_max_util"]) & ~b[j]

        moving = self.pre_ok & (np.abs(c["v"]) >= o["min_speed_mps"])
        excite = moving & (np.abs(c["a_x"] - c["beta"]) < o["max_accel_mps2"]) \
            & (opposite(0) | opposite(1))
        first = u[0] >= u[1]
        passive = moving & (np.where(first, u[0], u[1]) >= o["passive_util_on"]) \
            & np.where(first, passive_ref(1), passive_ref(0))
        return excite | passive

    def lists(self) -> dict:
        if self._lists is None:
            self._lists = {k: v.tolist() for k, v in self.cols.items()}
        return self._lists

    def at(self, i: int) -> AxleSignals:
        """Tick ``i``'s signals as :func:`.friction_windows.axle_signals` gives them."""
        c = self.lists()
        return AxleSignals((c["F0"][i], c["F1"][i]), (c["sF0"][i], c["sF1"][i]),
                           (c["Fz0"][i], c["Fz1"][i]), (c["sFz0"][i], c["sFz1"][i]),
                           (c["wr0"][i], c["wr1"][i]), [c["ax0"][i], c["ax1"][i]],
                           [c["u0"][i], c["u1"][i]], [c["b0"][i], c["b1"][i]], c["ok"][i],
                           c["a_x"][i], c["v"][i], c["v_std"][i], c["beta"][i], c["m"][i],
                           (c["tau0"][i], c["tau1"][i]))

    def pre_rows(self, i: int, j: int, ts: list, theta: list) -> list:
        """Ticks ``i`` … ``j - 1``'s rows of friction's pre-trigger buffer."""
        if j <= i:
            return []
        c = {k: v[i:j].tolist() for k, v in self.cols.items()}
        return list(zip(ts[i:j], c["wr0"], c["wr1"], c["a_x"], c["F0"], c["F1"], c["Fz0"],
                        c["Fz1"], c["v"], c["v_std"], c["beta"], c["sF0"], c["sF1"], c["m"],
                        theta[i:j], c["sFz0"], c["sFz1"]))


class _TickInputs:
    """Tick ``i``'s :class:`~.base.TickInputs`, made only where it is read (a window's close
    reads its position)."""

    __slots__ = ("ticks", "i")

    def __init__(self, ticks, i: int):
        self.ticks, self.i = ticks, i

    def get(self, role: str, default: float = _NAN) -> float:
        return self.ticks.inputs(self.i).get(role, default)


class _Pre:
    """Friction's pre-trigger buffer over a block: the ticks skipped since ``done`` are applied
    (:meth:`upto`) only where a window opens and at the block's end."""

    def __init__(self, fr, sig: BlockSignals, ts: list, theta: list):
        self.fr, self.sig, self.ts, self.theta = fr, sig, ts, theta
        self.done = 0
        self._bad = np.flatnonzero(~sig.pre_ok).tolist()

    def upto(self, i: int) -> None:
        """The buffer as friction's ticks ``done`` … ``i - 1`` leave it (none of them opened a
        window nor stepped the clock back: their times do not decrease): a tick without a valid
        row clears it, a valid one adds its row, then the rows older than ``pre_trigger_s``
        go; so only the last valid run matters, trimmed by the last tick's time."""
        d = self.done
        if i <= d:
            return
        pre, ts, last = self.fr._pre, self.ts, self.ts[i - 1]
        k = bisect_left(self._bad, i) - 1         # the last tick without a valid row
        start = d
        if k >= 0 and self._bad[k] >= d:
            pre.clear()
            start = self._bad[k] + 1
        P = self.fr.opt["pre_trigger_s"]
        while pre and last - pre[0][0] > P:
            pre.pop(0)
        if not pre:
            while start < i and last - ts[start] > P:
                start += 1
        pre.extend(self.sig.pre_rows(start, i, ts, self.theta))
        self.done = i


def _put(data: np.ndarray, i: int, ests) -> None:
    for k, e in enumerate(ests):
        data[i, k] = (e.value, e.std, 1.0 if e.valid else 0.0, e.t_updated)


def step_with_planner(fr, planner, ticks, upstream,
                      on_error: Optional[Callable[[Any, float], None]] = None) -> list:
    """Friction and the planner it follows over a block (module docstring): their estimate
    blocks, their state as as many ticks leave it."""
    n = len(ticks)
    ts = ticks.t.tolist()
    sig = BlockSignals(fr.vc, fr.opt, ticks, upstream)
    prev = np.concatenate([[fr._t_last], ticks.t[:-1]])
    full = np.flatnonzero(sig.opens | (ticks.t < prev)).tolist()   # ticks friction runs
    theta, pitch = _pitch(fr.pitch, ts, sig, full)
    rows = planner.block_rows(ticks, upstream)
    data = unpublished(n, len(OUTPUTS)).reshape(n, len(OUTPUTS), 4)
    pre = _Pre(fr, sig, ts, theta)
    i, idle = 0, False
    while i < n:
        if fr._win is None:                 # the ticks up to the next one that opens a window
            j = full[bisect_left(full, i)] if full and full[-1] >= i else n
            if j > i:
                _idle(fr, data, ticks, i, j)
                _to_planner(rows, data, i, j)
                planner.step_rows(rows, i, j)
                i, idle = j, True
                continue
        idle = False
        pre.upto(i)
        t = ts[i]
        if i in pitch:                      # a window opening takes the offset of its tick
            fr.pitch.n, fr.pitch.sum, fr.pitch.sum2 = pitch[i]
        try:
            if t < fr._t_last:
                fr._clock_stepped_back(_TickInputs(ticks, i))
            fr._t_last = t
            _put(data, i, fr.tick(t, _TickInputs(ticks, i), sig.at(i), theta[i]))
        except Exception:
            if on_error is None:
                raise
            on_error(fr, t)
        pre.done = i + 1
        _to_planner(rows, data, i, i + 1)
        planner.step_rows(rows, i, i + 1)
        i += 1
    pre.upto(n)
    fr.pitch.n, fr.pitch.sum, fr.pitch.sum2 = pitch[n]
    if idle:
        fr._out = fr._outputs(ts[-1])       # a skipped last tick: what its step publishes
    return [EstimateBlock(fr.name, OUTPUTS, data), planner.end_rows(rows)]


def _pitch(pitch, ts: list, sig: BlockSignals, full: list) -> tuple[list, dict]:
    """The pitch integrator over the block (it reads nothing of friction's state): θ of every
    tick, and its offset's sums (``n``, ``sum``, ``sum2``) after each tick in ``full`` (a window
    opening there takes the offset's std) and after the last (key ``n``)."""
    theta, at = pitch.run(ts, sig.q, sig.still, set(full))
    at[len(ts)] = (pitch.n, pitch.sum, pitch.sum2)
    return theta, at


def _idle(fr, data: np.ndarray, ticks, i: int, j: int) -> None:
    """Ticks ``i`` … ``j - 1`` without a window: the latest window's estimates (t_updated the
    tick's own where there is none yet)."""
    ests = fr._outputs(float(ticks.t[j - 1]))
    _put(data, i, ests)
    data[i + 1:j] = data[i]
    if fr._latest is None:
        data[i:j, :, 3] = ticks.t[i:j, None]
    fr._t_last = float(ticks.t[j - 1])


def _to_planner(rows, data: np.ndarray, i: int, j: int) -> None:
    """Friction's μ̂, axle and Ĉ of ticks ``i`` … ``j - 1`` into the planner's upstream rows:
    value, code (1 valid, 0 not, -1 not published), t_updated."""
    if j == i + 1:                          # one tick: as Python floats (numpy's slices cost)
        row, d = rows.up[i], data[i].tolist()
        for at, k in _TO_PLANNER:
            v, _s, ok, tu = d[k]
            row[at:at + 3] = (v, ok, tu) if ok != -1.0 else (_NAN, -1.0, _NAN)
        return
    for at, k in _TO_PLANNER:
        d = data[i:j, k]
        there = d[:, VALID] != -1.0
        rows.up[i:j, at] = np.where(there, d[:, 0], _NAN)
        rows.up[i:j, at + 1] = d[:, VALID]
        rows.up[i:j, at + 2] = np.where(there, d[:, 3], _NAN)
