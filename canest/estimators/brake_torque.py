"""Friction brake torque: the pressure-to-torque gain per wheel by RLS with a forgetting factor.

Albinsson (2015) sec. 3.4.2, eq. 3.26–3.31. The thesis estimates the total brake torque ``T_B``
from the longitudinal equation of motion and the wheel dynamics (eq. 3.26–3.28) with a known
front/rear distribution ``B_ratioF`` and a fast forgetting factor (α = 0.5, eq. 3.29). With brake
pressures on the bus, canest estimates the slowly varying gains instead, ``T_B,i = G_i p_i``, so
the distribution follows from the pressures and the torque is known at every tick::

    y(k) = Σ_i (T_EM,i - I_w ω̇_i) / R - m (a_m - b) - f_r m g - ½ ρ C_dA v_x²    (eq. 3.26)
    y(k) = Σ_i G_i p_i / R + w(k)                       (eq. 3.27–3.28 with B_ratioF = the
                                                          pressures' own distribution)

``y`` is the total brake force (N) the vehicle's deceleration asks for beyond what the motors,
rolling resistance and drag explain; ``m``, ``f_r``, ``C_dA`` come from
:mod:`canest.estimators.inertial` (the nominal mass with its prior std until that is valid), ``b``
is the accelerometer offset.

**What the data separates.** Eq. 3.26 sees only ``Σ G_i p_i``: the gains separate only where the
pressure distribution changes (a rear-only brake as in the Paper C excitation, EBD, per-wheel
pressures modulated independently). Where it does not, the split between the wheels is the
prior's, and its uncertainty is part of each gain's std. The prior is written in logarithms::

    log G_i = log G_i0 + c + ½ s_i δ + ½ t_i ε_axle(i)

with ``c`` the common scale (std ``gain_prior_rel_std``), ``δ`` the log front:rear gain ratio
(std ``ratio_rel_std``; ``s_i`` = +1 front, −1 rear) and ``ε_F``, ``ε_R`` the log left:right ratio
of each axle (std ``asymmetry_rel_std``; ``t_i`` = +1 left, −1 right). Linearised, the per-wheel
prior covariance is ``C0 = D B Σ Bᵀ D`` (``D = diag(G_i0)``, ``B`` the 4×4 matrix of the
coefficients above, ``Σ = diag(σ_c², σ_δ², σ_ε², σ_ε²)``). The RLS state is ``θ`` with
``G = A θ``, ``h = Aᵀ p / R``:

- ``model = "wheel"`` (default): ``A = I``, ``θ = [G_fl, G_fr, G_rl, G_rr]``, prior ``C0``;
- ``model = "axle"``: left = right, ``θ = [G_F, G_R]``; the left/right asymmetry is not
  learnt and stays in the std;
- ``model = "ratio"``: eq. 3.28's known ``B_ratioF``, ``θ = [c]``, ``G = c · G_0``; the split and
  the asymmetry stay in the std.

The published covariance of the four gains is ``A (P + S Σ_κ Sᵀ) Aᵀ + Q``, ``Q`` the prior
covariance of what the model does not learn and ``S Σ_κ Sᵀ`` what the errors of eq. 3.26's other
terms leave in the gains (consider parameters, :mod:`canest.estimators.rls`): the two motors'
torque scales (``torque_scale_std`` each; in blended braking ``y`` is a small difference of the
regenerative force and ``m a``, so 1.5 % of the regen force can be 15 % of ``y``), the mass, the
accelerometer offset, ``f_r`` and ``C_dA`` (the upstream estimates' stds; a learnt ``f_r``
carries the offset's share, ``θ₂/m + b/g``, which cancels in ``y``). They do not average out over
brakings. The prior's stds are relative: ``P0`` and ``Q`` are scaled by the learnt
level of the gains (the mean of ``G_i / G_i0``). Forgetting is directional (:class:`~canest.
estimators.rls.RecursiveLeastSquares` ``directional``, Kulhavý 1987): only the direction a block
measures forgets, so a rear-only brake does not erase what the front has learnt, and ``P`` is
bounded by the scaled prior (``P_bound``): a direction the data never excites (the split while
the pressures stay proportional) keeps its prior std. The forgetting factor (``forgetting`` per
0.05 s block of braking, default 0.995, a memory of about 10 s of braking) lets the gains follow
pad temperature. A gain is valid when its std is below ``valid_rel_std`` of its value.

Updates only while braking (pressure above ``p_min``), above ``v_min``, straight ahead, without
ABS/ESC and without a locked wheel (a locked wheel transmits less than ``G p``), as the thesis
turns the estimator off when the ABS is active.

Outputs: ``brake_gain_fl``.. (N·m/Pa), ``brake_torque_fl_nm``.. (N·m, ``G_i p_i``, eq. 3.30–3.31
use it for the axle forces in :mod:`canest.estimators.tyre_forces`). ``G_i p_i`` is the torque the
brake transmits while the wheel turns (sliding friction in the brake). A wheel that stands still
under pressure is held by static friction: the brake then transmits only what the wheel needs
(on level ground often nothing; the internal forces a stop leaves between the axles), and
``G_i p_i`` is the most it could hold — its ``brake_torque`` is published invalid.

The whole tick is one kernel, :func:`canest.kernels.brake_torque.step`, over plain arrays (the
RLS filter's, the model's ``A``, ``Q`` and prior, the rest of the state, the options, the tick's
inputs and the upstream estimates; named in :mod:`canest.kernels.brake_torque`), run as Python
or compiled (``CANEST_JIT``). This module is the estimator around it: the model's prior, the
inputs into the kernel's arrays, its outputs into estimates, the learned state.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..kernels import brake_torque as kernel
from ..kernels.arrays import TickLists, block_rows, grow_block
from .base import Estimate, Estimator, TickInputs
from .blocks import EstimateBlock, unpublished
from ._common import WHEELS, RHO_AIR, VehicleConstants, options
from .rls import RecursiveLeastSquares

_new, _set = object.__new__, object.__setattr__
_GAIN_NAMES = kernel.OUTPUTS[:4]

DEFAULTS = {
    "gain_front_prior": 2.5e-4,      # N·m/Pa (25 N·m/bar)
    "gain_rear_prior": 1.25e-4,      # front:rear 2:1, a common brake bias at equal pressure
    "gain_prior_rel_std": 0.6,       # the common scale of the four gains
    "ratio_rel_std": 0.25,           # log front:rear gain ratio (1σ: 1.56–2.57 around 2:1)
    "asymmetry_rel_std": 0.08,       # log left:right gain ratio of an axle (pads, discs, wear)
    "model": "wheel",                # "wheel": a gain per wheel; "axle": left = right;
                                     # "ratio": known front/rear ratio (eq. 3.28's B_ratioF)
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
    "gain_rel_std_floor": 0.03,      # what else enters y in proportion (pad temperature ...)
    "torque_scale_std": 0.015,       # relative 1σ accuracy of each motor's reported torque
    "stopped_wheel_radps": 0.05,     # a wheel slower than this stands: its brake holds it
}


_MODELS = ("wheel", "axle", "ratio")
# the consider parameters of eq. 3.26 (module docstring): front and rear motor torque scale,
# mass (kg), accelerometer offset (m/s²), f_r, C_dA (m²)
_CONSIDER = ("torque_scale_front", "torque_scale_rear", "mass", "accel_offset", "f_r", "drag_area")
# log G_i = log G_i0 + B[i] · (c, δ, ε_F, ε_R): scale, front:rear ratio, left:right per axle
_LOG_BASIS = np.array([[1.0, 0.5, 0.5, 0.0],
                       [1.0, 0.5, -0.5, 0.0],
                       [1.0, -0.5, 0.0, 0.5],
                       [1.0, -0.5, 0.0, -0.5]])
_LEARNT = {"wheel": 4, "axle": 2, "ratio": 1}    # leading columns of _LOG_BASIS the model learns


def _model_prior(o: Mapping[str, Any]):
    """``(θ0, P0, A, Q)``: the model's prior, its map to the four gains (``G = A θ``) and the
    prior covariance of the gains' components it does not learn (module docstring)."""
    gf, gr = o["gain_front_prior"], o["gain_rear_prior"]
    g0 = np.array([gf, gf, gr, gr])
    sig = np.array([o["gain_prior_rel_std"], o["ratio_rel_std"],
                    o["asymmetry_rel_std"], o["asymmetry_rel_std"]])
    DB = g0[:, None] * _LOG_BASIS * sig            # D B Σ^½
    k = _LEARNT[o["model"]]
    learnt, fixed = DB[:, :k], DB[:, k:]
    if o["model"] == "wheel":
        A, th0 = np.eye(4), g0.copy()
    elif o["model"] == "axle":
        A, th0 = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]), np.array([gf, gr])
    else:
        A, th0 = g0[:, None].copy(), np.ones(1)
    Ai = np.linalg.pinv(A)
    P0 = Ai @ learnt @ learnt.T @ Ai.T
    P0 = 0.5 * (P0 + P0.T) + 1e-9 * np.diag(np.diag(P0))   # the ratio/asymmetry std may be 0
    return th0, P0, A, fixed @ fixed.T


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
        if o["model"] not in _MODELS:
            from ..config import ConfigError
            raise ConfigError("estimators.brake_torque.model: expected 'wheel', 'axle' or 'ratio', "
                              f"got {o['model']!r}")
        th0, P0, self._A, self._Q = _model_prior(o)
        self._prior = (th0, P0)
        self.rls = RecursiveLeastSquares(th0, P0, lam=o["forgetting"],
                                         r=o["residual_std_n"] ** 2, learn_r=True,
                                         r_floor=(0.5 * o["residual_std_n"]) ** 2,
                                         r_time_constant=100.0, outlier_sigma=6.0,
                                         P_bound=P0, directional=True,
                                         r_inflation=o["std_inflation"] ** 2,
                                         n_consider=len(_CONSIDER))
        # the consider parameters' stds (_CONSIDER), the upstream ones as last seen
        self._kappa_std = np.array([o["torque_scale_std"], o["torque_scale_std"],
                                    0.1 * self.vc.m, 0.3, 0.005, 0.2])
        self._g0w = np.array([o["gain_front_prior"]] * 2 + [o["gain_rear_prior"]] * 2)
        self._prm = kernel.params(o, self.vc)
        self._sf = kernel.new_state()
        self._inputs = TickLists(kernel.step, kernel.ROLES, kernel.UPSTREAM, 0)
        self._p_min = float(self._prm[kernel.P_MIN])
        width = 1 + self.rls.n + kernel.N_KAPPA
        self._blk = np.zeros((block_rows(o["block_s"]), width))
        self._smp, self._mean = np.zeros(width), np.zeros(width)
        self._keys = np.full((2, kernel.n_key(self.rls.n)), np.nan)   # what the gains are of
        self._press, self._out = np.zeros(4), np.zeros(4 * len(kernel.OUTPUTS))
        self._last: list[Estimate] = []
        self._gain_ests: list[Estimate] = []

    @property
    def t_learned(self) -> float:
        """The last RLS update (the gains' t_updated; NaN: never)."""
        return float(self._sf[kernel.T_LEARNED])

    @property
    def _k_max(self) -> float:
        return float(self._sf[kernel.K_MAX])

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        """One tick: the inputs into arrays, :func:`canest.kernels.brake_torque.step`, its
        outputs as estimates (the gains' the same objects again while they do not change)."""
        vals, valid, _, up = self._inputs.fill(u, None)
        if kernel.braking(vals, valid, self._press, self._p_min):
            self._inputs.fill_upstream(upstream)     # else the tick reads no upstream estimate
        if self._sf[kernel.BLOCK_N] >= self._blk.shape[0]:
            self._blk = grow_block(self._blk, self._sf[kernel.BLOCK_N])
        rls = self.rls
        changed = kernel.step(float(t), *rls.arrays(), self._sf, self._prm, vals, valid, up,
                              self._A, self._Q, self._g0w, self._prior[1], self._kappa_std,
                              self._blk, self._smp, self._mean, self._keys, self._press,
                              self._out)
        vals = self._out.tolist()
        src = self.name
        if changed:
            self._gain_ests = _estimates(vals, 0, 4, src)
        self._last = out = self._gain_ests + _estimates(vals, 4, 8, src)
        return out

    def step_block(self, ticks, upstream, on_error=None) -> EstimateBlock:
        """A block of ticks (:class:`~.blocks.TickBlock`, the upstream estimates as columns):
        :func:`canest.kernels.brake_torque.step_block` over the rows (as Python, :func:`~canest.
        kernels.brake_torque.step` on each), the outputs those :meth:`step` gives tick by tick
        (the gains none before they were first computed)."""
        n = len(ticks)
        vals, valid, _ = ticks.columns(kernel.ROLES)
        up = upstream.columns(kernel.UPSTREAM)
        outs = unpublished(n, len(kernel.OUTPUTS))
        pub = np.array([1.0 if self._gain_ests else 0.0])
        rls, st = self.rls.arrays(), (self._sf, self._prm)
        model = (self._A, self._Q, self._g0w, self._prior[1], self._kappa_std)
        if kernel.step_block.runs_python:
            for k, t in enumerate(ticks.t.tolist()):
                self._grow()
                if kernel.step(t, *rls, *st, vals[k], valid[k], up[k], *model, self._blk,
                               self._smp, self._mean, self._keys, self._press, self._out):
                    pub[0] = 1.0
                outs[k, 0 if pub[0] else 16:] = self._out[0 if pub[0] else 16:]
        else:
            k = 0
            while k < n:
                self._grow()
                k = kernel.step_block(k, ticks.t, *rls, *st, vals, valid, up, *model, self._blk,
                                      self._smp, self._mean, self._keys, self._press, self._out,
                                      outs, pub)
        vals = self._out.tolist()
        if pub[0]:
            self._gain_ests = _estimates(vals, 0, 4, self.name)
        self._last = self._gain_ests + _estimates(vals, 4, 8, self.name)
        return EstimateBlock(self.name, kernel.OUTPUTS, outs.reshape(n, -1, 4))

    def _grow(self) -> None:
        if self._sf[kernel.BLOCK_N] >= self._blk.shape[0]:
            self._blk = grow_block(self._blk, self._sf[kernel.BLOCK_N])

    def _level(self) -> float:
        """The learnt level of the gains relative to the prior's (the prior's stds are relative:
        its covariance, linearised at the prior, scales with it)."""
        return float(kernel.level(self._A, self.rls.theta, self._g0w))

    def state_dict(self) -> dict[str, Any]:
        return {"rls": self.rls.state_dict()}

    def load_state(self, state: Mapping[str, Any]) -> bool:
        rls = state.get("rls") if isinstance(state, Mapping) else None
        if not isinstance(rls, Mapping):
            return False
        probe = RecursiveLeastSquares(self._prior[0], self._prior[1])
        hi = 20.0 if self.opt["model"] == "ratio" else 0.01   # θ is a scale, or N·m/Pa
        if probe.load_state(rls) and np.all(probe.theta > 0) and np.all(probe.theta < hi):
            ok = self.rls.load_state(rls)
            self._sf[kernel.K_MAX] = self._level()
            self.rls.scale_bound(self._k_max)
            return ok
        return False

    def summary(self) -> dict[str, Any]:
        return {e.name: e.as_dict() for e in self._last if e.name.startswith("brake_gain")}


def _estimates(vals: list, lo: int, hi: int, src: str) -> list[Estimate]:
    """Estimates ``lo..hi`` of the kernel's outputs (value, std, valid, t_updated each):
    :func:`~.base.make_estimate` inlined."""
    ests = []
    for i in range(lo, hi):
        e = _new(Estimate)
        _set(e, "__dict__", {"name": kernel.OUTPUTS[i], "value": vals[4 * i],
                             "std": vals[4 * i + 1], "valid": vals[4 * i + 2] == 1.0,
                             "t_updated": vals[4 * i + 3], "source": src})
        ests.append(e)
    return ests
