"""Longitudinal CoG position l_f and yaw inertia I_z: the seatbelt method and the planar method.

Albinsson (2015) sec. 3.5 and Paper B propose two estimators; both are here so they can be
compared on the same data.

**Seatbelt method** (:class:`SeatbeltInertiaEstimator`, the one the thesis recommends). The
unladen vehicle (``m_0, l_f0, I_z0``) carries point masses. The config's ``mass_kg``,
``cog_to_front_axle_m``, ``yaw_inertia_kgm2`` are taken as the vehicle in running order, i.e. with
a driver of the first seat's ``occupant_mass_kg`` in the first seat (``nominal_load = "driver"``,
the default; ``"empty"`` takes them as the unladen car), and the unladen values follow by the
parallel-axis theorem; ``[estimators.seatbelt] unladen_*`` override them. The point masses are: an
occupant at each seat whose belt is buckled (``seatbelt_<seat>`` roles, seat positions ``x_m``
behind the front axle and ``y_m`` from the config) and a cargo mass at ``cargo_x_m`` (default:
0.3 m behind the rear axle). The thesis (sec. 3.5, sec. 4.2) needs the mean occupant mass known
and gives no rule for what the mass estimate (eq. 3.32) finds beyond it; the mass alone cannot
tell heavier occupants from luggage in the boot, so the split is a posterior, not a decision::

    Δ = m̂ - m_0 - Σ_j m_j,nom = D + c + e         (e: mass-estimate error, std σ_m)
    D ~ N(0, σ_o² n (1 + ρ (n - 1)))                 (occupants' total deviation, n buckled seats,
                                                      deviations correlated by ρ: a car of adults)
    c:  0 with probability p_0, else uniform on (0, c_max]          (cargo mass)
    p(c | Δ) ∝ p(c) N(Δ - c; 0, σ_D² + σ_m²),   D | c ~ N(k (Δ - c), σ_D² σ_m² / (σ_D² + σ_m²))
    with σ_D² = Var D, k = σ_D² / (σ_D² + σ_m²), and for each (D, c):
    m_j = m_j,nom (1 + D / Σ m_j,nom)
    l_f = (m_0 l_f0 + Σ m_j x_j + c x_c) / (m_0 + Σ m_j + c)
    I_z = I_z0 + m_0 (l_f0 - l_f)² + Σ m_j ((x_j - l_f)² + y_j²) + c (x_c - l_f)²   (parallel axes)

Published: the posterior means of l_f and I_z (quadrature over a cargo-mass grid); the std by the
law of total variance — the spread over the split, plus within each split the remaining occupant
mass (σ_D), the cargo position (``cargo_x_std_m``), the occupants' uneven share among the seats
(covariance σ_o² (1 - ρ) (I - 11ᵀ/n)), and the unladen reference (``unladen_cog_std_m``,
``unladen_yaw_inertia_rel_std``). Options: σ_o = ``occupant_std_kg``, ρ =
``occupant_correlation``, p_0 =
``cargo_prior_none``, c_max = ``cargo_max_kg``. So an excess that the occupants' spread explains
leaves l_f near the occupants-only value with a std that admits some cargo; an excess far beyond it
goes to the boot; an ambiguous one moves l_f part of the way with a std covering both ends.
Without a valid mass estimate nothing has measured a load: the nominal occupants' l_f and I_z,
with a std that covers the prior's loads (the prior's mean is a cargo nobody saw). The
thesis found the method better than the nominal values on average, with the error for a given
load case unknown; the std says how unknown. The unladen reference's error is common to both (no
load model sees it: with the nominal load the method returns about the nominal values); a measured
reference (``unladen_*``, e.g. from axle scales) removes it.

**Planar method** (:class:`PlanarInertiaEstimator`, Paper B's first approach, found not robust).
With the longitudinal forces known from the motor torque (Paper A), the planar equations of motion
(eq. 3.23–3.25, single track) give, per sample, the front axle lateral force from the longitudinal
balance and the rear one from the lateral balance::

    F_yf = (F_x,f cos δ + F_x,r - f_r m g - ½ ρ C_dA v² - m a_x) / sin δ   (eq. 3.23)
    F_yr = m a_y - F_yf cos δ - F_x,f sin δ                              (eq. 3.24)
    L F_yr = l_f m a_y - I_z ψ̈                                           (eq. 3.25, rearranged)

which is linear in θ = [l_f, I_z]: RLS with ``y = L F_yr``, ``h = [m a_y, -ψ̈]``. F_yf is a small
difference of large forces divided by ``sin δ``: a small steering-angle or acceleration error
ruins it, which is the thesis's finding (uncertain steering angles, weak coupling between the
front lateral force and the longitudinal acceleration). The single-track model's own error is
systematic, so the RLS std does not shrink below it: l_f and I_z are never surer than
``fy_model_rel_std`` of their value (a relative error of F_yr is one of l_f at steady state).

The same point masses place the CoG laterally (left positive; the cargo on the centre line, the
unladen car at ``unladen_cog_lateral_m`` ± ``unladen_cog_lateral_std_m``)::

    y_cg = (m_0 y_0 + Σ m_j y_j) / (m_0 + Σ m_j + c)

with its std over the same split and the occupants' uneven share: a driver alone puts more of the
static load on the left wheels (:mod:`canest.estimators.tyre_forces`).

Outputs: ``cog_to_front_axle_m`` (m), ``yaw_inertia_kgm2`` (kg·m²), ``cog_lateral_m`` (m) from the
seatbelt method;
``cog_to_front_axle_m_planar``, ``yaw_inertia_kgm2_planar`` from the planar method.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ..kernels import planar_inertia as planar
from ..kernels.arrays import TickLists, block_rows, grow_block
from ..units import SEATBELT_PREFIX
from .base import Estimate, Estimator, TickInputs, make_estimate
from .blocks import EstimateBlock
from ._common import RHO_AIR, VehicleConstants, estimate, finite, options
from .rls import RecursiveLeastSquares

SEATBELT_DEFAULTS = {
    "nominal_load": "driver",          # what the config's nominal mass/l_f/I_z include:
                                       # "driver" (mass in running order: a driver in the first
                                       # seat, of that seat's occupant mass) or "empty"
    "unladen_mass_kg": 0.0,            # 0: from vehicle.mass_kg and nominal_load
    "unladen_cog_to_front_axle_m": 0.0,
    "unladen_yaw_inertia_kgm2": 0.0,
    "cargo_x_m": 0.0,                  # 0: 0.3 m behind the rear axle
    "occupant_correlation": 0.3,       # between the occupants' deviations (a car of adults)
    "cargo_prior_none": 0.8,           # prior probability of no cargo (an empty boot)
    "cargo_max_kg": 300.0,             # else the cargo mass is uniform on (0, this]
    "cargo_grid_points": 120,          # quadrature of the cargo mass posterior
    "cargo_x_std_m": 0.5,
    "unladen_cog_std_m": 0.04,         # how well the nominal l_f is known
    "unladen_cog_lateral_m": 0.0,      # the unladen car's lateral CoG, left positive
    "unladen_cog_lateral_std_m": 0.015, # how well that is known (a car is not quite symmetric)
    "unladen_yaw_inertia_rel_std": 0.10, # how well the nominal I_z is known: a config's I_z is
                                         # mostly an approximation (k² m, m l_f l_r), ~10 %
    "occupant_std_kg": 15.0,
    "update_period_s": 0.5,
    "valid_rel_std_lf": 0.1,
    "valid_rel_std_iz": 0.2,
}


class SeatbeltInertiaEstimator(Estimator):
    name = "seatbelt"
    inputs = ()

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "seatbelt", SEATBELT_DEFAULTS)
        self.opt.update(overrides)
        o = self.opt
        v = getattr(loaded_config, "vehicle", loaded_config)
        self.seats = [(s.name, s.x_m, s.y_m, s.occupant_mass_kg) for s in getattr(v, "seats", [])]
        self.optional_inputs = tuple(SEATBELT_PREFIX + s[0] for s in self.seats)
        if o["nominal_load"] not in ("driver", "empty"):
            from ..config import ConfigError
            raise ConfigError(f"estimators.seatbelt.nominal_load: expected 'driver' or 'empty', "
                              f"got {o['nominal_load']!r}")
        m0, lf0, Iz0 = self.vc.m, self.vc.l_f, self.vc.I_z
        if o["nominal_load"] == "driver" and self.seats:
            # remove the driver the nominal values include (parallel-axis theorem backwards)
            _, xd, yd, md = self.seats[0]
            m0 = self.vc.m - md
            lf0 = (self.vc.m * self.vc.l_f - md * xd) / m0
            Iz0 = self.vc.I_z - md * ((xd - self.vc.l_f) ** 2 + yd ** 2) - m0 * (lf0 - self.vc.l_f) ** 2
        self.m0 = o["unladen_mass_kg"] or m0
        self.lf0 = o["unladen_cog_to_front_axle_m"] or lf0
        self.Iz0 = o["unladen_yaw_inertia_kgm2"] or Iz0
        self.cargo_x = o["cargo_x_m"] or self.vc.L + 0.3
        self._t_calc = -math.inf
        self._key = None
        self._cached = (self.lf0, 0.0, self.Iz0, 0.0, 0.0, 0.0, False)
        self._last: list[Estimate] = []
        self._loads_of: dict[tuple, tuple] = {}
        self._split_of: tuple = (None, None)    # the last split and what it was of

    def _loads(self, buckled: list[bool]):
        """Arrays (mass, x, y) of the buckled seats' nominal occupants (made once per set of
        buckled seats, read-only)."""
        key = tuple(bool(b) for b in buckled)
        got = self._loads_of.get(key)
        if got is None:
            occ = [(mo, x, y) for (n, x, y, mo), b in zip(self.seats, key) if b]
            got = tuple(np.array([p[i] for p in occ], float) for i in range(3))
            for a in got:
                a.setflags(write=False)
            self._loads_of[key] = got
        return got

    def point_masses(self, buckled: list[bool], dev_kg, cargo_kg, cargo_x):
        """(l_f, I_z) of the unladen car plus the buckled seats' occupants, heavier in total by
        ``dev_kg`` (shared in proportion to their nominal masses, never below zero), plus
        ``cargo_kg`` at ``cargo_x``; arrays broadcast (parallel-axis theorem)."""
        mo, xo, yo = self._loads(buckled)
        dev, c, xc = np.broadcast_arrays(np.asarray(dev_kg, float), np.asarray(cargo_kg, float),
                                         np.asarray(cargo_x, float))
        M_O = mo.sum()
        scale = np.maximum(0.0, 1.0 + dev / M_O) if M_O > 0 else np.zeros_like(dev)
        mj = scale[..., None] * mo                      # occupant masses, per seat
        M = self.m0 + mj.sum(-1) + c
        lf = (self.m0 * self.lf0 + (mj * xo).sum(-1) + c * xc) / M
        Iz = (self.Iz0 + self.m0 * (self.lf0 - lf) ** 2
              + (mj * ((xo - lf[..., None]) ** 2 + yo ** 2)).sum(-1) + c * (xc - lf) ** 2)
        return lf, Iz

    def distribute(self, m_hat: float, buckled: list[bool], cargo_kg: float = 0.0,
                   cargo_x: float | None = None) -> tuple[float, float]:
        """(l_f, I_z) for total mass ``m_hat``: ``cargo_kg`` at the cargo position, the rest of
        the mass above the unladen car on the buckled seats' occupants."""
        M_O = self._loads(buckled)[0].sum()
        cx = self.cargo_x if cargo_x is None else cargo_x
        dev = m_hat - self.m0 - M_O - cargo_kg if M_O > 0 else 0.0
        c = cargo_kg if M_O > 0 else max(0.0, m_hat - self.m0)
        lf, Iz = self.point_masses(buckled, dev, c, cx)
        return float(lf), float(Iz)

    def cargo_posterior(self, excess_kg: float, var_kg2: float) -> tuple[np.ndarray, np.ndarray]:
        """Cargo masses and their posterior weights, given the mass above the unladen car and the
        nominal occupants ``excess_kg`` = (occupants' deviation) + cargo + (mass-estimate error),
        the first and last Gaussian of total variance ``var_kg2``; prior: no cargo with
        probability ``cargo_prior_none``, else uniform on (0, ``cargo_max_kg``]."""
        o = self.opt
        n, cmax, p0 = int(o["cargo_grid_points"]), o["cargo_max_kg"], o["cargo_prior_none"]
        dc = cmax / n
        c = np.concatenate(([0.0], (np.arange(n) + 0.5) * dc))
        logw = -0.5 * (excess_kg - c) ** 2 / var_kg2
        logw[0] += math.log(max(p0, 1e-300))
        logw[1:] += math.log(max(1.0 - p0, 1e-300) * dc / cmax)
        w = np.exp(logw - logw.max())
        return c, w / w.sum()

    def _split(self, m_hat: float, sm: float, mo: np.ndarray):
        """The occupants/cargo split of the mass above the unladen car, ``mo`` the buckled seats'
        nominal occupant masses: the cargo masses ``c`` and their posterior weights ``w``, the
        occupants' total deviation ``dev`` for each and its std ``s_dev``, the occupants' std and
        correlation (the last one kept: :meth:`_compute` and :meth:`lateral` split alike)."""
        key = (m_hat, sm, mo.tobytes())
        if self._split_of[0] == key:
            return self._split_of[1]
        o = self.opt
        n_occ, M_O = len(mo), float(mo.sum())
        so, rho = o["occupant_std_kg"], o["occupant_correlation"]
        so2 = so ** 2 * n_occ * (1.0 + rho * (n_occ - 1))   # occupants' total deviation, variance
        sm2 = max(sm, 1e-3) ** 2
        c, w = self.cargo_posterior(m_hat - self.m0 - M_O, so2 + sm2)
        k = so2 / (so2 + sm2)                            # share of a residual the occupants take
        dev = (m_hat - self.m0 - M_O - c) * k
        for a in (c, w, dev):
            a.setflags(write=False)
        out = c, w, dev, math.sqrt(so2 * sm2 / (so2 + sm2)), so, rho
        self._split_of = (key, out)
        return out

    def lateral(self, m_hat: float, sm: float, buckled: list[bool]) -> tuple[float, float]:
        """Posterior mean and std of the lateral CoG (left positive, m): the unladen car's
        (``unladen_cog_lateral_m``) and the buckled seats' occupants, the cargo on the centre line;
        the std over the occupants/cargo split, the occupants' spread among the seats and the
        unladen car's own (``unladen_cog_lateral_std_m``)."""
        o = self.opt
        mo, _, yo = self._loads(buckled)
        c, w, dev, s_dev, so, rho = self._split(m_hat, sm, mo)
        M_O = float(mo.sum())

        def y_of(d):
            scale = np.maximum(0.0, 1.0 + d / M_O) if M_O > 0 else np.zeros_like(d)
            return (self.m0 * o["unladen_cog_lateral_m"] + scale * float(mo @ yo)) \
                / (self.m0 + scale * M_O + c)
        y, y_d = y_of(dev), y_of(dev + s_dev)
        y_m = float(w @ y)
        var = float(w @ ((y - y_m) ** 2 + (y_d - y) ** 2))
        M = self.m0 + M_O + float(w @ (dev + c))
        if len(mo) > 1:   # a fixed total shared unevenly among the seats
            var += so ** 2 * (1.0 - rho) * float(((yo / M - (yo / M).mean()) ** 2).sum())
        var += (o["unladen_cog_lateral_std_m"] * self.m0 / M) ** 2
        return y_m, math.sqrt(var)

    def _compute(self, m_hat: float, sm: float, buckled: list[bool]):
        """Posterior mean and std of (l_f, I_z) over the occupants/cargo split (law of total
        variance), the cargo position, the occupants' spread among the seats and the reference."""
        o = self.opt
        mo, xo, yo = self._loads(buckled)
        n_occ, M_O = len(mo), float(mo.sum())
        c, w, dev, s_dev, so, rho = self._split(m_hat, sm, mo)
        lf, Iz = self.point_masses(buckled, dev, c, self.cargo_x)
        lf_d, Iz_d = self.point_masses(buckled, dev + s_dev, c, self.cargo_x)
        lf_x, Iz_x = self.point_masses(buckled, dev, c, self.cargo_x + o["cargo_x_std_m"])
        lf_m, Iz_m = float(w @ lf), float(w @ Iz)
        var_lf = float(w @ ((lf - lf_m) ** 2 + (lf_d - lf) ** 2 + (lf_x - lf) ** 2))
        var_iz = float(w @ ((Iz - Iz_m) ** 2 + (Iz_d - Iz) ** 2 + (Iz_x - Iz) ** 2))
        if n_occ > 1:   # a fixed total shared unevenly among the seats: cov σ²(1-ρ)(I - 11ᵀ/n)
            M = self.m0 + M_O + float(w @ (dev + c))
            g, h = (xo - lf_m) / M, (xo - lf_m) ** 2 + yo ** 2
            var_lf += so ** 2 * (1.0 - rho) * float(((g - g.mean()) ** 2).sum())
            var_iz += so ** 2 * (1.0 - rho) * float(((h - h.mean()) ** 2).sum())
        # the unladen reference itself (the config's nominal values are not the truth)
        var_lf += (o["unladen_cog_std_m"] * self.m0 / m_hat) ** 2
        var_iz += (o["unladen_yaw_inertia_rel_std"] * self.Iz0) ** 2 \
            + (2 * self.m0 * abs(self.lf0 - lf_m) * o["unladen_cog_std_m"]) ** 2
        return lf_m, math.sqrt(var_lf), Iz_m, math.sqrt(var_iz)

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        buckled, belts_ok = [], True
        for name, *_ in self.seats:
            b = u.get(SEATBELT_PREFIX + name)
            belts_ok &= finite(b)
            buckled.append(finite(b) and b > 0.5)
        e = upstream.get("mass_kg")
        mass = (e.value, e.std) if e is not None and e.valid and finite(e.value) else None
        self._refresh(t, buckled, belts_ok, mass)
        self._last = out = self._estimates(t)
        return out

    def _refresh(self, t: float, buckled: list[bool], belts_ok: bool, mass) -> None:
        """The cached (l_f, I_z, y_cg) for this tick's belts and mass estimate (``mass``: its
        value and std where it is valid, else None), recomputed when they are due."""
        n_occ_mass = sum(s[3] for s, bk in zip(self.seats, buckled) if bk)
        # without a valid mass estimate: the unladen vehicle plus nominal occupants, wide std
        if mass is None:
            m_hat, sm, from_est = self.m0 + n_occ_mass, 0.1 * self.m0, False
        else:
            m_hat, sm, from_est = mass[0], mass[1] if finite(mass[1]) else 0.1 * self.m0, True
        key = (tuple(buckled), from_est)
        # recomputed every update period, on a change of occupancy or mass source, and after the
        # clock stepped back (a logger clock reset must not hold the old result until it catches up)
        if key != self._key or not 0.0 <= t - self._t_calc < self.opt["update_period_s"]:
            lf, slf, Iz, sIz = self._compute(m_hat, sm, buckled)
            y, sy = self.lateral(m_hat, sm, buckled)
            if not from_est:
                # no mass estimate, no evidence of a load: the nominal occupants, and a std that
                # covers the prior's loads (its mean would be a load nothing has measured)
                lf_n, Iz_n = self.distribute(m_hat, buckled)
                slf, sIz = math.hypot(slf, lf - lf_n), math.hypot(sIz, Iz - Iz_n)
                lf, Iz = lf_n, Iz_n
            self._cached = (lf, slf, Iz, sIz, y, sy, belts_ok or bool(self.seats) is False)
            self._key, self._t_calc = key, t

    def _estimates(self, t: float) -> list[Estimate]:
        """The cached values as this tick's estimates."""
        o = self.opt
        lf, slf, Iz, sIz, y, sy, ok = self._cached
        src = self.name
        return [estimate("cog_to_front_axle_m", lf, slf,
                         ok and 0 < lf < self.vc.L and slf < o["valid_rel_std_lf"] * lf, t, src),
                estimate("yaw_inertia_kgm2", Iz, sIz,
                         ok and Iz > 0 and sIz < o["valid_rel_std_iz"] * Iz, t, src),
                estimate("cog_lateral_m", y, sy, ok, t, src)]

    def _key_code(self) -> int:
        """The cache's key (:meth:`_refresh`) as :meth:`step_block`'s codes number it (-1:
        none)."""
        if self._key is None:
            return -1
        belts, from_est = self._key
        return sum(1 << i for i, b in enumerate(belts) if b) | (int(from_est) << len(belts))

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`, the upstream mass as a column): the
        ticks where :meth:`step` recomputes found over the columns (a change of the belts or of
        the mass source, the update period over, the clock stepped back), :meth:`_refresh` run
        at those, the cached values published at every tick. Where the computation raises, that
        tick publishes nothing (``on_error(self, t)``; without it the exception propagates)."""
        n, t = len(ticks), ticks.t
        vals, valid, _ = ticks.columns(self.optional_inputs)
        held = np.where(valid == 1, vals, math.nan)          # TickInputs.get
        fin = np.isfinite(held)
        buckled, belts_ok = fin & (held > 0.5), fin.all(axis=1)
        mass = upstream.columns(("mass_kg",))
        from_est = mass[:, 2] == 1.0
        ns = len(self.seats)
        codes = (buckled.astype(np.int64) << np.arange(ns)).sum(axis=1) \
            | (from_est.astype(np.int64) << ns)
        data = np.empty((n, 3, 4))
        data[:, :, 3] = t[:, None]
        period, ts, i, last = self.opt["update_period_s"], t.tolist(), 0, -1
        while i < n:
            d = t[i:] - self._t_calc
            due = np.flatnonzero((codes[i:] != self._key_code()) | ~((d >= 0.0) & (d < period)))
            j = i + int(due[0]) if len(due) else n
            data[i:j, :, :3] = self._rows()
            last = j - 1 if j > i else last
            if j == n:
                break
            try:
                self._refresh(ts[j], buckled[j].tolist(), bool(belts_ok[j]),
                              (mass[j, 0].item(), mass[j, 1].item()) if from_est[j] else None)
            except Exception:
                if on_error is None:
                    raise
                on_error(self, ts[j])
                data[j] = (math.nan, math.nan, -1.0, math.nan)
                i = j + 1
                continue
            data[j, :, :3] = self._rows()
            last, i = j, j + 1
        if last >= 0:
            self._last = self._estimates(ts[last])
        return EstimateBlock(self.name, ("cog_to_front_axle_m", "yaw_inertia_kgm2",
                                         "cog_lateral_m"), data)

    def _rows(self) -> list[list[float]]:
        """(value, std, valid) of each cached estimate, as :meth:`_estimates` publishes them."""
        return [[e.value, e.std, 1.0 if e.valid else 0.0] for e in self._estimates(0.0)]

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last}


PLANAR_DEFAULTS = {
    "min_steer_rad": 0.02,
    "min_ay_mps2": 1.0,
    "v_min_mps": 5.0,
    "block_s": 0.1,
    "rho_air": RHO_AIR,
    "std_inflation": 2.0,
    "residual_std_n": 3000.0,
    "lf_prior_std_m": 0.5,
    "iz_prior_rel_std": 0.5,
    "fx_rel_std": 0.03,              # relative error of the F_x sum (torque scale, mass, pitch)
    "accel_x_std_mps2": 0.01,        # error of a_x - b beyond the offset's std (noise, pitch)
    "max_fy_error_share": 0.25,      # a sample's F_yf error from those, / m a_y, at most this
    "consistency_sigma": 2.0,        # valid only within this many σ of the seatbelt estimate
    "fy_model_rel_std": 0.08,        # the single-track equations' own error in F_yr (no load
                                     # transfer, linear tyres): l_f and I_z no surer than this
}


class PlanarInertiaEstimator(Estimator):
    """The planar method (module docstring). The whole tick is one kernel,
    :func:`canest.kernels.planar_inertia.step`, over plain arrays (the RLS filter's, the block
    average's, the options, the tick's inputs and the upstream estimates), run as Python or
    compiled (``CANEST_JIT``); this class puts the inputs into its arrays and its outputs into
    estimates."""

    name = "planar_inertia"
    inputs = ("accel_x", "accel_y", "yaw_rate", "steering_wheel_angle")

    def __init__(self, loaded_config: Any = None, vehicle: VehicleConstants | None = None,
                 **overrides: Any):
        self.vc = vehicle or VehicleConstants.from_config(loaded_config)
        self.opt = options(loaded_config, "planar_inertia", PLANAR_DEFAULTS)
        self.opt.update(overrides)
        o = self.opt
        th0 = np.array([self.vc.l_f, self.vc.I_z])
        p0 = [o["lf_prior_std_m"] ** 2, (o["iz_prior_rel_std"] * self.vc.I_z) ** 2]
        self.rls = RecursiveLeastSquares(th0, p0, r=o["residual_std_n"] ** 2, learn_r=True,
                                         r_floor=(0.2 * o["residual_std_n"]) ** 2,
                                         outlier_sigma=5.0, r_inflation=o["std_inflation"] ** 2)
        self._prm = planar.params(o, self.vc)
        self._sf = planar.new_state()
        self._inputs = TickLists(planar.step, planar.ROLES, planar.UPSTREAM, 0)
        self._blk = np.zeros((block_rows(o["block_s"]), 3))
        self._smp, self._mean = np.zeros(3), np.zeros(3)
        self._keys = np.full((2, planar.N_KEY), math.nan)   # what the outputs are of
        self._out = np.zeros(4 * len(planar.OUTPUTS))
        self._last: list[Estimate] = []

    @property
    def t_learned(self) -> float:
        """The time of the last RLS update (the estimates' t_updated; NaN: never)."""
        return float(self._sf[planar.T_LEARNED])

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into arrays, :func:`canest.kernels.planar_inertia.step`, its
        outputs as estimates (the same objects again while they do not change)."""
        vals, valid, _, up = self._inputs.fill(u, upstream)
        self._grow()
        if planar.step(float(t), *self.rls.arrays(), self._sf, self._prm, vals, valid, up,
                       self._blk, self._smp, self._mean, self._keys, self._out):
            self._last = self._estimates()
        return self._last

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`, the upstream estimates as columns):
        :func:`canest.kernels.planar_inertia.step_block` over the rows (as Python,
        :func:`~canest.kernels.planar_inertia.step` on each), the outputs :meth:`step` gives
        tick by tick."""
        n = len(ticks)
        vals, valid, _ = ticks.columns(planar.ROLES)
        up = upstream.columns(planar.UPSTREAM)
        outs = np.empty((n, 4 * len(planar.OUTPUTS)))
        rls, st = self.rls.arrays(), (self._sf, self._prm)
        if planar.step_block.runs_python:
            vals_l, valid_l, up_l = vals.tolist(), valid.tolist(), up.tolist()
            for k, t in enumerate(ticks.t.tolist()):
                self._grow()
                planar.step(t, *rls, *st, vals_l[k], valid_l[k], up_l[k], self._blk, self._smp,
                            self._mean, self._keys, self._out)
                outs[k] = self._out
        else:
            k = 0
            while k < n:
                self._grow()
                k = planar.step_block(k, ticks.t, *rls, *st, vals, valid, up, self._blk,
                                      self._smp, self._mean, self._keys, self._out, outs)
        if n:
            self._last = self._estimates()
        return EstimateBlock(self.name, planar.OUTPUTS, outs.reshape(n, -1, 4))

    def _grow(self) -> None:
        if self._sf[planar.BLOCK_N] >= self._blk.shape[0]:
            self._blk = grow_block(self._blk, self._sf[planar.BLOCK_N])

    def _estimates(self) -> list[Estimate]:
        vals = self._out.tolist()
        return [make_estimate(name, vals[4 * i], vals[4 * i + 1], vals[4 * i + 2] == 1.0,
                              vals[4 * i + 3], self.name)
                for i, name in enumerate(planar.OUTPUTS)]

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last}
