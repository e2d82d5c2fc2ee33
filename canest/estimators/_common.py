"""Small helpers shared by the estimators: safe estimates, options, filters, vehicle constants."""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional

import numpy as np

from ..units import G0
from .base import Estimate

WHEELS = ("fl", "fr", "rl", "rr")
RHO_AIR = 1.2  # kg/m³, air density used in eq. 3.32 (configurable per estimator)


_isfinite = math.isfinite
_new = object.__new__
_set = object.__setattr__
_NAN = math.nan
_INF = math.inf


def finite(*xs: float) -> bool:
    """True when every argument is a finite number (``None`` is not).

    Called a few hundred times per tick: a plain loop (a generator in ``all()`` cost 3×)."""
    for x in xs:
        if x is None or not _isfinite(x):
            return False
    return True


def estimate(name: str, value: float, std: float, valid: bool, t_updated: float,
             source: str) -> Estimate:
    """An :class:`Estimate` that is never valid with a non-finite value.

    ``std`` may be NaN (no standard deviation defined); an infinite or negative std makes the
    estimate invalid (nothing is known).
    """
    if std is None:
        s, std_ok = _NAN, True
    else:
        s = float(std)
        std_ok = s != s or (s >= 0.0 and s != _INF)     # NaN, or finite and >= 0
    if value is None:
        v, ok = _NAN, False
    else:
        v = float(value)
        ok = bool(valid) and -_INF < v < _INF and std_ok
    # make_estimate(name, v, s, ok, float(t_updated), source), inlined: ~50 calls a tick
    e = _new(Estimate)
    _set(e, "__dict__", {"name": name, "value": v, "std": s, "valid": ok,
                         "t_updated": float(t_updated), "source": source})
    return e


def options(loaded_config: Any, section: str, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``[estimators.<section>]`` of the config over ``defaults``, typed by them and validated as
    is one config error naming the key). Without such a table: a copy of ``defaults`` (what
    the model gives for an empty table; its model is then not made)."""
    from ..config import option_model, section_options, section_table

    if not section_table(loaded_config, ("estimators", section)):
        return copy.deepcopy(dict(defaults))
    opt = section_options(loaded_config, ("estimators", section), option_model(section, defaults))
    return opt.model_dump()


@dataclass(frozen=True)
class VehicleConstants:
    """The [vehicle] numbers the estimators use, SI."""

    id: str
    L: float          # wheelbase, m
    S: float          # track width, m
    R: float          # wheel radius, m
    h: float          # CoG height, m
    m: float          # nominal mass, kg
    l_f: float        # nominal CoG to front axle, m
    I_z: float        # nominal yaw inertia, kg·m²
    A_f: float        # frontal area, m²
    i_f: float        # gear ratio front (motor shaft -> wheel)
    i_r: float        # gear ratio rear
    i_s: float        # steering ratio
    I_w: float        # wheel rotational inertia, kg·m²
    g: float = G0

    @classmethod
    def from_config(cls, loaded_config: Any) -> "VehicleConstants":
        v = loaded_config.vehicle if hasattr(loaded_config, "vehicle") else loaded_config
        return cls(id=v.id, L=v.wheelbase_m, S=v.track_width_m, R=v.wheel_radius_m,
                   h=v.cog_height_m, m=v.mass_kg, l_f=v.cog_to_front_axle_m,
                   I_z=v.yaw_inertia_kgm2, A_f=v.frontal_area_m2, i_f=v.gear_ratio_front,
                   i_r=v.gear_ratio_rear, i_s=v.steering_ratio, I_w=v.wheel_inertia_kgm2)


class LowPassDerivative:
    """Causal derivative of a sampled signal, low-passed with time constant ``tau`` (s).

    ``ẏ ≈ LPF((y_k - y_{k-1}) / dt)``; resets itself across gaps and non-finite samples.
    """

    __slots__ = ("tau", "_y", "_t", "value")

    def __init__(self, tau: float = 0.04):
        self.tau = tau
        self._y: Optional[float] = None
        self._t: Optional[float] = None
        self.value = math.nan

    def update(self, t: float, y: float) -> float:
        if y is None or not _isfinite(y):
            self._y = None
            self.value = math.nan
            return self.value
        if self._y is None or self._t is None or not 0.0 < t - self._t <= 0.25:
            self._y, self._t = y, t
            self.value = math.nan  # first sample after a gap: no derivative yet
            return self.value
        dt = t - self._t
        d = (y - self._y) / dt
        a = dt / (self.tau + dt)
        self.value = d if not _isfinite(self.value) else self.value + a * (d - self.value)
        self._y, self._t = y, t
        return self.value


class BlockAverage:
    """Averages regression samples ``(y, h)`` over blocks of ``block_s`` seconds of ticks.

    The estimators that fit a regression (eq. 3.32, eq. 3.26–3.28, the planar equations) average
    the ticks of each block before one RLS update: it cuts the per-tick noise and the time
    correlation of the residuals. A block counts only if *every* tick in it gave a sample (one
    gated-out or invalid tick spoils the block: the model may not hold around it) and it has at
    least ``min_samples`` of them.
    """

    __slots__ = ("block_s", "min_samples", "_t0", "_y", "_h", "_ok")

    def __init__(self, block_s: float, min_samples: int = 3):
        self.block_s = block_s
        self.min_samples = min_samples
        self._t0 = math.nan
        self._y: list[float] = []
        self._h: list[Any] = []
        self._ok = True

    def add(self, t: float, sample: Optional[tuple[float, Any]]) -> Optional[tuple[float, Any]]:
        """Add this tick's sample (``None`` or a non-finite ``y``: the tick failed the gate);
        returns the block's mean ``(y, h)`` when a complete, usable block ends here, else None."""
        if not _isfinite(self._t0) or t < self._t0:
            # (a clock that stepped back, a logger reset: the partial block is of another time
            # base; without the restart no block would close until the clock caught up)
            self._t0, self._y, self._h, self._ok = t, [], [], True
        if sample is not None and sample[0] is not None and _isfinite(sample[0]):
            self._y.append(sample[0])
            self._h.append(sample[1])
        else:
            self._ok = False
        if t - self._t0 < self.block_s - 1e-9:
            return None
        out = None
        if self._ok and len(self._y) >= self.min_samples:
            out = (float(np.mean(self._y)), np.mean(self._h, axis=0))
        self._t0, self._y, self._h, self._ok = t, [], [], True
        return out


def upstream_value(upstream: Mapping[str, Estimate], name: str, default: float,
                   default_std: float) -> tuple[float, float, bool]:
    """(value, std, from_upstream) of an upstream estimate, or the default when it is not valid."""
    e = upstream.get(name)
    if e is not None and e.valid and e.value is not None and _isfinite(e.value):
        std = e.std
        return e.value, (std if std is not None and _isfinite(std) else default_std), True
    return default, default_std, False


def pitch_corrected_accel(a_m: float, upstream: Mapping[str, Estimate], wheel_accel_sum: float,
                          R: float) -> tuple[float, float]:
    """(a_m less the body pitch's ``K a_x``, the std of that correction): the body pitches nose down
    by ``K a_x / g`` when braking, so the accelerometer reads ``(1 + K) a_x``; ``a_x`` is taken as
    the tread's acceleration ``¼ Σ ω̇_i R``, ``K`` from the velocity estimator
    (``pitch_gradient_rad_per_g``, 0 without it)."""
    e = upstream.get("pitch_gradient_rad_per_g")
    if e is None or not e.valid or not _isfinite(e.value):
        return a_m, 0.0
    a_tread = 0.25 * wheel_accel_sum * R
    return a_m - e.value * a_tread, abs(e.std * a_tread) if _isfinite(e.std) else 0.0


def roll_corrected_accel(a_m: float, upstream: Mapping[str, Estimate]) -> tuple[float, float]:
    """(the lateral acceleration, the std of the correction): the body rolls by ``K a_y / g`` in
    a turn, so the accelerometer reads ``(1 + K) a_y``; ``K`` from the velocity estimator
    (``roll_gradient_rad_per_g``, 0 without it)."""
    e = upstream.get("roll_gradient_rad_per_g")
    if e is None or not e.valid or not _isfinite(e.value) or a_m is None or not _isfinite(a_m):
        return a_m, 0.0
    a_y = a_m / (1.0 + e.value)
    return a_y, abs(e.std * a_y) if _isfinite(e.std) else 0.0


def motor_torque(u: Any, role: str) -> float:
    """A motor's torque role: 0 when the car has no such motor (role not mapped), NaN when the
    role is mapped but its value is invalid or stale.

    NaN too when the drive torque at the wheels is not known at all: no EM torque role is mapped
    (a combustion car), or an engine torque is mapped besides (its gear and clutch are unknown).
    The torque-as-sensor estimators then hold their priors instead of fitting to a zero force.
    """
    has = u.has
    if has("ice_torque") or not (has("em_torque_front") or has("em_torque_rear")):
        return math.nan
    return u.get(role) if has(role) else 0.0
