"""The ramp of an active excitation: sized by the CRLB of μ, inside the torque, power and rate limits.

The plan (sec. 3.6.2, eq. 3.33–3.36, :func:`canest.estimators.crlb.crlb`): the CRLB of μ from N
samples of a ramp up to the peak utilization u = |F_x|/(μF_z), the share of the friction limit
(``util_of_mu`` of :func:`~canest.estimators.crlb.crlb`; the thesis's utilization |F_x|/F_z is
u μ). With μ̂ (the larger of the latest estimate and ``mu_prior``: a new road may grip better
than the last one measured; a slippery one ends the ramp at the target slip),
Ĉ (the latest estimate, else ``slip_stiffness_per_load`` · F_z) and the front axle
load F_z, the planner takes the *smallest* u in [``min_utilization``, ``max_utilization``] for which
some N ≤ ``max_ramp_s`` · tick rate reaches ``target_std_mu``, and the smallest such N; the peak
front shaft torque is ``T = u μ̂ F_z R / i_f`` and the ramp rate ``T / (N Δt)``, both inside
``max_front_torque_nm``, ``max_rear_torque_nm`` · i_r/i_f, the motors' power at the present speed
(``max_front_power_w``, ``max_rear_power_w``) and ``max_ramp_rate_nms``. The rear request is
``−T_f i_f / i_r`` (equal wheel radii: the axle forces cancel). When regeneration (the rear torque or
power at this speed) caps the plan and ``rear_brake_hold`` is set, the rear friction brakes hold
instead: ``BRAKE_REQ_REAR_BAR = T_f i_f / (2 k_b)`` on both rear lines (k_b: brake_torque's learned
``brake_gain_rl/rr``, else ``rear_brake_gain_nm_per_pa``; at most ``max_rear_brake_pa``), the rear
motor request 0 (eq. 3.26: T_B = k_b p per wheel).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Optional

from ..estimators._common import VehicleConstants, finite
from ..estimators.base import Estimate
from ..estimators.crlb import crlb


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


def _crlb_std_mu(opt, mu: float, slip_stiffness: float, fz: float, util_of_mu: float,
                 samples: int) -> float:
    """The CRLB std of μ for a ramp to ``util_of_mu`` = |F_x|/(μF_z) in ``samples`` samples."""
    return crlb(mu, slip_stiffness, fz, opt.force_noise_var_n2, util_of_mu=util_of_mu,
                samples=samples).std_mu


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
            std = _crlb_std_mu(opt, mu, slip_stiffness, fz, u, n_max)
            if std <= opt.target_std_mu:
                hi = n_max       # bisect the fewest samples (the bound falls with N)
                s_lo = _crlb_std_mu(opt, mu, slip_stiffness, fz, u, lo)
                if s_lo <= opt.target_std_mu:
                    hi, std = lo, s_lo
                while hi - lo > 1 and hi != lo:
                    mid = (lo + hi) // 2
                    s = _crlb_std_mu(opt, mu, slip_stiffness, fz, u, mid)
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
