"""Friction brake torque: the pressure-to-torque gain by RLS with a forgetting factor.

Albinsson (2015) sec. 3.4.2, eq. 3.26–3.31. The thesis estimates the total brake torque ``T_B``
from the longitudinal equation of motion and the wheel dynamics (eq. 3.26–3.28) with a known
front/rear distribution ``B_ratioF`` and a fast forgetting factor (α = 0.5, eq. 3.29). With brake
pressures on the bus, canest estimates the slowly varying gains instead, ``T_B,i = G_i p_i``, so
the distribution follows from the pressures and the torque is known at every tick::

    y(k) = Σ_i (T_EM,i - I_w ω̇_i) / R - m (a_m - b) - f_r m g - ½ ρ C_dA v_x²    (eq. 3.26)
    h(k) = [(p_fl + p_fr) / R, (p_rl + p_rr) / R]                                 (eq. 3.28)
    θ(k) = [G_F, G_R]   (N·m/Pa; one gain per axle: the thesis's equal pad friction
                           left and right)                                         (eq. 3.27)

By default (``model = "ratio"``) the front/rear gain ratio is taken as known, as eq. 3.28 takes
``B_ratioF`` as known: ``θ = [c]``, ``G = c · [G_F0, G_R0]``, ``h = (G_F0 (p_fl + p_fr) +
G_R0 (p_rl + p_rr)) / R``. With ``model = "axle"`` both gains are estimated.

``y`` is the total brake force (N) the vehicle's deceleration asks for beyond what the motors,
rolling resistance and drag explain; ``m``, ``f_r``, ``C_dA`` come from
:mod:`canest.estimators.inertial` (the nominal mass with its prior std until that is valid), ``b``
is the accelerometer offset. The forgetting factor (``forgetting`` per 0.05 s block of braking,
default 0.995, a memory of about 10 s of braking) lets the gain follow pad temperature. When the
front/rear pressure ratio never changes only the sum is identifiable; the split then stays near
the prior and its std says so.

Updates only while braking (pressure above ``p_min``), above ``v_min``, straight ahead, without
ABS/ESC and without a locked wheel (a locked wheel transmits less than ``G p``), as the thesis
turns the estimator off when the ABS is active.

Outputs: ``brake_gain_fl``.. (N·m/Pa), ``brake_torque_fl_nm``.. (N·m, ``G_i p_i``, eq. 3.30–3.31
use it for the axle forces in :mod:`canest.estimators.tyre_forces`). ``G_i p_i`` is the torque the
brake transmits while the wheel turns (sliding friction in the brake). A wheel that stands still
under pressure is held by static friction: the brake then transmits only what the wheel needs
(on level ground often nothing; the internal forces a stop leaves between the axles), and
``G_i p_i`` is the most it could hold — its ``brake_torque`` is published invalid.
"""
from __future__ import annotations

import math
import struct
from typing import Any, Mapping

import numpy as np

from .base import Estimate, Estimator, TickInputs
from ._common import (WHEELS, RHO_AIR, BlockAverage, VehicleConstants, estimate, finite, motor_torque,
                      options, upstream_value)
from .rls import RecursiveLeastSquares

_isfinite = math.isfinite
_pack = struct.Struct("<d").pack
_PRESSURE_ROLES = tuple(f"brake_pressure_{w}" for w in WHEELS)
_SLIP_NAMES = tuple(f"slip_{w}" for w in WHEELS)
_WHEEL_ACCEL_NAMES = tuple(f"wheel_accel_{w}_radps2" for w in WHEELS)
_WHEEL_SPEED_ROLES = tuple(f"wheel_speed_{w}" for w in WHEELS)
_GAIN_NAMES = tuple(f"brake_gain_{w}" for w in WHEELS)
_TORQUE_NAMES = tuple(f"brake_torque_{w}_nm" for w in WHEELS)

DEFAULTS = {
    "gain_front_prior": 2.5e-4,      # N·m/Pa (25 N·m/bar)
    "gain_rear_prior": 1.25e-4,      # front:rear 2:1, a common brake bias at equal pressure
    "gain_prior_rel_std": 0.6,
    "model": "ratio",                # "ratio": known front/rear gain ratio (eq. 3.28's B_ratioF),
                                     # one scale on both gains; "axle": a gain per axle
    "forgetting": 0.995,
    "block_s": 0.05,
    "p_min_pa": 2.0e5,
    "v_min_mps": 2.0,
    "max_steer_rad": 0.05,
    "max_lock_slip": 0.25,
    "rho_air": RHO_AIR,
    "residual_std_n": 150.0,
    "std_inflation": 1.5,
    "valid_rel_std": 0.2,
    "gain_rel_std_floor": 0.03,      # mass/torque-scale errors enter y in proportion
    "stopped_wheel_radps": 0.05,     # a wheel slower than this stands: its brake holds it
}


class BrakeTorqueEstimator(Estimator):
    name = "brake_torque"
    inputs = ("accel_x",)
    optional_inputs = tuple(f"brake_pressure_{w}" for w in WHEELS) + (
        "brake_pressure", "em_torque_front", "em_torque_rear", "steering_wheel_angle",
        "abs_active", "esc_active") + tuple(f"wheel_speed_{w}" for w in WHEELS)
    optional_inputs += ("ice_torque",)  # mapped: the drive torque is unknown (motor_torque)
    learned = _GAIN_NAMES

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "brake_torque", DEFAULTS)
        self.opt.update(overrides)
        o = self.opt
        if o["model"] not in ("ratio", "axle"):
            from ..config import ConfigError
            raise ConfigError(f"estimators.brake_torque.model: expected 'ratio' or 'axle', got {o['model']!r}")
        self._g0 = np.array([o["gain_front_prior"], o["gain_rear_prior"]])
        th0 = np.ones(1) if o["model"] == "ratio" else self._g0.copy()
        self._prior = (th0, (o["gain_prior_rel_std"] * th0) ** 2)
        self.rls = RecursiveLeastSquares(th0, self._prior[1], lam=o["forgetting"],
                                         r=o["residual_std_n"] ** 2, learn_r=True,
                                         r_floor=(0.5 * o["residual_std_n"]) ** 2,
                                         r_time_constant=100.0, outlier_sigma=6.0,
                                         P_max=self._prior[1] * 4.0, r_inflation=o["std_inflation"] ** 2)
        self._blocks = BlockAverage(o["block_s"], min_samples=2)
        self.t_learned = math.nan      # last RLS update: the gains' t_updated
        self._last: list[Estimate] = []
        self._gain_key = None          # (θ, P, t_learned) bits the cached gain estimates are of
        self._gain_cache = None

    def pressures(self, u: TickInputs) -> list[float]:
        get, has = u.get, u.has
        common = get("brake_pressure")
        out = []
        for r in _PRESSURE_ROLES:
            p = get(r) if has(r) else common
            out.append(max(0.0, p) if p is not None and _isfinite(p) else math.nan)
        return out

    def _sample(self, u: TickInputs, upstream: Mapping[str, Estimate], press: list[float]):
        vc, o = self.vc, self.opt
        if not finite(*press) or sum(press) < o["p_min_pa"]:
            return None
        ve = upstream.get("vx_mps")
        if ve is None or not ve.valid or ve.value < o["v_min_mps"]:
            return None
        if u.get("abs_active", 0.0) > 0.5 or u.get("esc_active", 0.0) > 0.5:
            return None
        ap = upstream.get("accel_x_plausible")
        if ap is not None and (not ap.valid or ap.value < 0.5):
            return None
        if abs(u.get("steering_wheel_angle", 0.0) / vc.i_s) > o["max_steer_rad"]:
            return None
        for name in _SLIP_NAMES:
            s = upstream.get(name)
            if s is None or not s.valid or s.value < -o["max_lock_slip"]:
                return None
        a_m = u.get("accel_x")
        tf, tr = motor_torque(u, "em_torque_front"), motor_torque(u, "em_torque_rear")
        wdot = [upstream.get(name) for name in _WHEEL_ACCEL_NAMES]
        if not finite(a_m, tf, tr) or any(e is None or not e.valid for e in wdot):
            return None
        m, _, _ = upstream_value(upstream, "mass_kg", vc.m, 0.1 * vc.m)
        fr, _, _ = upstream_value(upstream, "rolling_resistance_coeff", 0.012, 0.005)
        cda, _, _ = upstream_value(upstream, "drag_area_m2", 0.3 * vc.A_f, 0.2)
        b = upstream.get("accel_offset_x_mps2")
        b = b.value if b is not None and b.valid else 0.0
        v = ve.value
        y = ((tf * vc.i_f + tr * vc.i_r - vc.I_w * sum(e.value for e in wdot)) / vc.R
             - m * (a_m - b) - fr * m * vc.g - 0.5 * o["rho_air"] * cda * v * v)
        h = np.array([(press[0] + press[1]) / vc.R, (press[2] + press[3]) / vc.R])
        if o["model"] == "ratio":
            h = np.array([float(h @ self._g0)])
        return y, h

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        press = self.pressures(u)
        smp = self._sample(u, upstream, press)
        block = self._blocks.add(t, smp)
        if block is not None and self.rls.update(block[1], block[0]):
            self.t_learned = t
        return self._outputs(t, press, u)

    def _held(self, u: TickInputs, i: int) -> bool:
        """Wheel ``i`` stands still (its brake holds it by static friction)."""
        w = u.get(_WHEEL_SPEED_ROLES[i])
        return _isfinite(w) and abs(w) < self.opt["stopped_wheel_radps"]

    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        fl = self.opt["gain_rel_std_floor"]
        if self.opt["model"] == "ratio":
            th = self._g0 * self.rls.theta[0]
            return th, np.hypot(self._g0 * self.rls.std()[0], fl * th)
        th = self.rls.theta.copy()
        return th, np.hypot(self.rls.std(), fl * th)

    def _gain_estimates(self):
        """(θ per axle, std per axle, valid per axle, the four gain estimates). They change only
        when the RLS state or ``t_learned`` does: cached on their exact bits (an estimate is
        immutable, so the same objects are published again)."""
        rls = self.rls
        key = rls.theta.tobytes() + rls.P.tobytes() + _pack(self.t_learned)
        if key != self._gain_key:
            th, sd = self.gains()
            src = self.name
            gain_ok = [bool(0.0 < th[a] and sd[a] < self.opt["valid_rel_std"] * th[a]) for a in (0, 1)]
            ests = [estimate(_GAIN_NAMES[i], th[a], sd[a], gain_ok[a], self.t_learned, src)
                    for i, a in enumerate((0, 0, 1, 1))]
            self._gain_cache = (th, sd, gain_ok, ests)
            self._gain_key = key
        return self._gain_cache

    def _outputs(self, t: float, press: list[float], u: TickInputs) -> list[Estimate]:
        th, sd, gain_ok, gain_ests = self._gain_estimates()
        src = self.name
        out = list(gain_ests)
        for i in range(4):
            a = 0 if i < 2 else 1
            p = press[i]
            p_ok = p is not None and _isfinite(p)
            if p_ok and p < 0.1e5:      # no pressure: no friction torque, known exactly
                out.append(estimate(_TORQUE_NAMES[i], 0.0, 0.0, True, t, src))
            else:                       # G p; a held wheel's brake transmits less (docstring)
                out.append(estimate(_TORQUE_NAMES[i], th[a] * p, sd[a] * p,
                                    p_ok and gain_ok[a] and not self._held(u, i), t, src))
        self._last = out
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"rls": self.rls.state_dict()}

    def load_state(self, state: Mapping[str, Any]) -> bool:
        rls = state.get("rls") if isinstance(state, Mapping) else None
        if not isinstance(rls, Mapping):
            return False
        probe = RecursiveLeastSquares(self._prior[0], self._prior[1])
        hi = 20.0 if self.opt["model"] == "ratio" else 0.01
        if probe.load_state(rls) and np.all(probe.theta > 0) and np.all(probe.theta < hi):
            return self.rls.load_state(rls)
        return False

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last if e.name.startswith("brake_gain")}
