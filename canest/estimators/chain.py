"""The estimators canest runs, in the order they must run.

Each later estimator reads the earlier ones' estimates of the same tick through ``upstream``::

    velocity        v_x, slips, ω̇ per wheel, accelerometer offset, grade     (Paper C, sec. 5.1)
    inertial        m, f_r, C_dA by RLS on eq. 3.32                           (Paper B)
    brake_torque    pressure-to-torque gains by RLS, eq. 3.26–3.31            (sec. 3.4.2)
    seatbelt        l_f, I_z from the mass estimate and the seatbelts         (Paper B)
    tyre_forces     F_x, F_z per wheel, F_y per axle and wheel                (Paper A, eq. 3.17–3.25)
    planar_inertia  l_f, I_z from the planar equations (for comparison)       (Paper B)
    friction        μ, slip stiffness per excitation window (brush + shape)   (Paper C, sec. 3.6)
    excitation      the excitation planner: gates, CRLB-sized ramp, requests (sec. 3.6.3, ch. 6)
                    (:mod:`canest.control.planner`)

:class:`EstimatorChain` steps them on each tick (an estimator that raises is logged and counted,
the others run on) and builds the summary's ``estimates``. Learned parameters persist per ``vehicle.id`` (:mod:`canest.estimators.persistence`).
"""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Iterable, Optional, Union

import numpy as np

from ..control.planner import ExcitationPlanner
from .base import Estimate, Estimator, TickInputs
from .blocks import EstimateBlock, TickBlock, UpstreamBlocks, step_ticks
from .brake_torque import BrakeTorqueEstimator
from .friction import FrictionEstimator
from .inertial import InertialEstimator
from .seatbelt import PlanarInertiaEstimator, SeatbeltInertiaEstimator
from .tyre_forces import TyreForceEstimator
from .velocity import VelocityEstimator

log = logging.getLogger(__name__)


def default_estimators(loaded_config: Any) -> list[Estimator]:
    """The estimator chain for a loaded config, in run order (see the module docstring)."""
    friction, planner = FrictionEstimator(loaded_config), ExcitationPlanner(loaded_config)
    friction.follow(planner)     # windows the planner aborted as unusable are not fitted
    return [VelocityEstimator(loaded_config), InertialEstimator(loaded_config),
            BrakeTorqueEstimator(loaded_config), SeatbeltInertiaEstimator(loaded_config),
            TyreForceEstimator(loaded_config), PlanarInertiaEstimator(loaded_config),
            friction, planner]


def load_learned(estimators: Iterable[Estimator], loaded_config: Any,
                 path: Optional[Union[str, Path]] = None) -> list[str]:
    """Restore the learned parameters of ``vehicle.id`` (``[state] path`` or ``path``) into the
    estimators; returns the names restored. A missing or corrupt file restores nothing."""
    from .persistence import open_store, restore

    return restore(estimators, open_store(loaded_config, path), loaded_config.vehicle.id)


def save_learned(estimators: Iterable[Estimator], loaded_config: Any,
                 path: Optional[Union[str, Path]] = None) -> None:
    """Store the learned parameters of ``vehicle.id`` atomically (non-finite states are skipped)."""
    from .persistence import open_store, save

    save(estimators, open_store(loaded_config, path), loaded_config.vehicle.id)


def compile_kernels(loaded_config: Any) -> bool:
    """Switch the kernels to compiled (:func:`canest.kernels.jit.use_compiled`) and compile them
    now: a throwaway chain steps through one second of steady synthetic driving (10 m/s, every
    role valid), so that numba compiles (or loads from its cache) before the first real tick
    rather than in it, then steps the next second as one block (the kernels of the block steps
    replay runs); the RLS estimators then restore their own state and take one update (the
    kernels they call outside a tick). False (nothing done) where ``CANEST_JIT=off``."""
    from ..kernels.jit import use_compiled

    if not use_compiled():
        return False
    chain = EstimatorChain(default_estimators(loaded_config))
    R = loaded_config.vehicle.wheel_radius_m
    values = {r: (10.0 / R if r.startswith("wheel_speed_") else 0.0) for r in chain.roles}
    valid, age = {r: True for r in values}, {r: 0.0 for r in values}
    for k in range(100):
        chain.step(0.01 * k, TickInputs(0.01 * k, values, valid, age))
    roles = list(values)          # and the block steps' kernels (replay's) on the next second
    n = 100
    chain.step_block(TickBlock(0.01 * np.arange(100, 100 + n), roles,
                               np.tile([values[r] for r in roles], (n, 1)),
                               np.ones((n, len(roles)), np.int8), np.zeros((n, len(roles)))))
    for e in chain.estimators:      # the kernels the RLS estimators call between ticks
        rls = getattr(e, "rls", None)
        if rls is not None:
            e.load_state(e.state_dict())
            rls.update([0.0] * rls.n, 0.0)
            rls.scale_bound(1.0)
    return True


class EstimatorChain:
    """Runs estimators in order on each tick; later ones see earlier ones' estimates."""

    def __init__(self, estimators: Iterable[Estimator]):
        self.estimators = list(estimators)
        self.latest: dict[str, Estimate] = {}
        self.steps = 0
        self.failures: dict[str, int] = {}

    @property
    def roles(self) -> list[str]:
        out: list[str] = []
        for e in self.estimators:
            for r in tuple(e.inputs) + tuple(getattr(e, "optional_inputs", ())):
                if r not in out:
                    out.append(r)
        return out

    def step(self, t: float, u: TickInputs) -> list[tuple[str, list[Estimate]]]:
        upstream: dict[str, Estimate] = {}
        out = []
        for e in self.estimators:
            try:
                ests = e.step(t, u, upstream)
            except Exception:  # one estimator's bug must not stop the gateway; it is logged and counted
                self.failures[e.name] = self.failures.get(e.name, 0) + 1
                if self.failures[e.name] <= 3:
                    log.exception("estimator %s failed at t=%.3f", e.name, t)
                continue
            for est in ests:
                if est.valid and not math.isfinite(est.value):  # never publish NaN as valid
                    est = Estimate(est.name, est.value, est.std, False, est.t_updated, est.source)
                upstream[est.name] = est
                self.latest[est.name] = est
            out.append((e.name, ests))
        self.steps += 1
        return out

    def step_block(self, ticks: TickBlock) -> list[EstimateBlock]:
        """Step the chain over a block of ticks: each estimator (its :meth:`~.base.Estimator.
        step_block`) over the whole block in chain order, fed the earlier ones' estimate blocks;
        the estimates, ``latest``, ``steps`` and the estimators' state are those of as many
        :meth:`step` calls. Returns the estimate blocks in chain order (none of an estimator
        that raised in its block step).

        Estimators that read each other's state beyond ``upstream`` (:meth:`~.base.Estimator.
        coupled`: friction follows the planner after it) are stepped over the block by the
        first's ``step_coupled_block`` where it has one (friction's), else together tick by
        tick, interleaved, as are runs of estimators without a block step of their own. Where a
        tick-by-tick step raises, that estimator publishes nothing at that tick and the failure
        is counted (as :meth:`step` does); where a block step raises, it publishes nothing over
        the block, which counts as a failure at each of its ticks (logged once; a coupled
        group's block step: each of the group)."""
        n = len(ticks)
        up = UpstreamBlocks(n)
        if not n:
            return up.blocks
        for group, own in self._groups():
            if not own:
                blocks = step_ticks(group, ticks, up, self._failed)
            else:
                try:
                    blocks = ([group[0].step_block(ticks, up, self._failed)] if len(group) == 1
                              else group[0].step_coupled_block(ticks, up, self._failed))
                except Exception:   # the block step's bug: nothing of it in this block
                    for e in group:
                        self._failed(e, float(ticks.t[0]), n)
                    continue
            for b in blocks:
                up.add(b)
        for b in up.blocks:
            self.latest.update(b.last())
        self.steps += n
        return up.blocks

    def _failed(self, e: Estimator, t: float, ticks: int = 1) -> None:
        self.failures[e.name] = self.failures.get(e.name, 0) + ticks
        if self.failures[e.name] - ticks < 3:
            log.exception("estimator %s failed at t=%.3f%s", e.name, t,
                          f" (a block of {ticks} ticks)" if ticks > 1 else "")

    def _groups(self) -> list[tuple[list[Estimator], bool]]:
        """The estimators in chain order as ``(group, own)``: one with a block step of its own
        alone, or a coupled group the first of which steps it (:func:`_steps_coupled`), as
        ``own``; else runs of those stepped tick by tick together (an estimator
        :meth:`~.base.Estimator.coupled` to another with all between them)."""
        es = self.estimators
        pos = {id(e): i for i, e in enumerate(es)}
        end = list(range(len(es)))       # the last index each one's group must reach
        for i, e in enumerate(es):
            for other in e.coupled():
                j = pos.get(id(other))
                if j is not None:
                    end[min(i, j)] = max(end[min(i, j)], i, j)
        groups: list[tuple[list[Estimator], bool]] = []
        i = 0
        while i < len(es):
            j, k = end[i], i
            while k <= j:               # a group reaches as far as any member's coupling
                j, k = max(j, end[k]), k + 1
            if j == i and type(es[i]).step_block is not Estimator.step_block:
                groups.append(([es[i]], True))
            elif j > i and _steps_coupled(es[i:j + 1]):
                groups.append((list(es[i:j + 1]), True))
            elif groups and not groups[-1][1]:
                groups[-1][0].extend(es[i:j + 1])
            else:
                groups.append((list(es[i:j + 1]), False))
            i = j + 1
        return groups

    def summary(self) -> dict:
        """The summary's ``estimates``: flat numbers per estimate plus the full records.

        For an estimate ``mass_kg`` it holds ``mass_kg`` (value), ``mass_std_kg`` (the std, unit
        last; a unitless ``rolling_resistance_coeff`` has ``rolling_resistance_coeff_std``),
        ``mass_kg_valid`` and ``mass_kg_t_updated``; ``details`` keeps
        each estimator's records (value, std, valid, t_updated, source). Lists an estimator
        publishes (e.g. ``friction``) are kept as they are.
        """
        detail: dict = {}
        for e in self.estimators:
            try:
                detail.update(e.summary())
            except Exception:
                log.exception("estimator %s summary failed", e.name)
        return flatten_estimates(detail)


def _steps_coupled(group: list) -> bool:
    """Whether the first of a coupled group steps the group over a block itself
    (``step_coupled_block``: friction and the planner it follows)."""
    first = group[0]
    return (getattr(first, "step_coupled_block", None) is not None
            and list(first.coupled()) == group[1:])


_UNIT_SUFFIXES = ("_kgm2", "_kg", "_m2", "_mps2", "_mps", "_m", "_n", "_nm", "_rad", "_s")


def std_key(name: str) -> str:
    """The summary key of an estimate's std: the unit last (``mass_kg`` → ``mass_std_kg``,
    ``vx_mps`` → ``vx_std_mps``), ``<name>_std`` for a unitless estimate."""
    for suf in _UNIT_SUFFIXES:
        if name.endswith(suf) and len(name) > len(suf):
            return f"{name[:-len(suf)]}_std{suf}"
    return f"{name}_std"


def flatten_estimates(detail: dict) -> dict:
    out: dict = {}
    for name, rec in detail.items():
        if not isinstance(rec, dict) or "value" not in rec:
            out[name] = rec
            continue
        out[name] = rec.get("value")
        out[std_key(name)] = rec.get("std")
        out[f"{name}_valid"] = bool(rec.get("valid", False))
        out[f"{name}_t_updated"] = rec.get("t_updated")
    if detail:
        out["details"] = detail
    return out
