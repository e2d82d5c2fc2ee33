"""The estimator interface: estimators step on fixed-rate ticks with sample-and-hold inputs.

The same ``step`` runs live (a tick fires as time passes) and in replay (all tick inputs are built
at once from the signal bus with ``np.searchsorted``), so a replay is a faithful rehearsal of the
vehicle.

- :class:`TickInputs` is what one tick sees: for each subscribed role its latest SI value, whether
  it is valid (decoded from a valid frame, not stale) and its age in seconds.
- :class:`Estimate` is what leaves an estimator: never a bare float but ``value, std, valid,
  t_updated`` and the estimator that produced it.
- Estimators run in a fixed order; each gets the estimates of those before it (``upstream``), so the
  mass estimator can use the velocity and tyre-force estimators' outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Iterable, Mapping, Optional

NAN = float("nan")
DEFAULT_TICK_HZ = 100.0   # the estimators' tick rate, live and in replay, unless told otherwise


@dataclass(frozen=True)
class Estimate:
    """One published estimate. ``std`` is NaN where no standard deviation is defined."""

    name: str
    value: float
    std: float
    valid: bool
    t_updated: float
    source: str = ""

    def as_dict(self) -> dict[str, Any]:
        def num(x: float):
            return None if x is None or not math.isfinite(x) else float(x)

        return {"value": num(self.value), "std": num(self.std), "valid": bool(self.valid),
                "t_updated": num(self.t_updated), "source": self.source}


_new = object.__new__
_set = object.__setattr__


def make_estimate(name: str, value: float, std: float, valid: bool, t_updated: float,
                  source: str = "") -> Estimate:
    """``Estimate(name, value, std, valid, t_updated, source)`` without the frozen dataclass's
    ``__init__`` (six ``object.__setattr__`` calls, ~1 µs; the chain makes ~56 estimates a tick):
    the same object, its ``__dict__`` set at once. No conversion or check: see
    :func:`canest.estimators._common.estimate` for that."""
    e = _new(Estimate)
    _set(e, "__dict__", {"name": name, "value": value, "std": std, "valid": valid,
                         "t_updated": t_updated, "source": source})
    return e


class TickInputs:
    """Sample-and-hold inputs at one tick: role -> (value SI, valid, age s).

    ``get`` returns NaN for a role that is missing, invalid or stale, so an estimator that forgets
    to check validity still cannot use a bad value as if it were good.
    """

    __slots__ = ("t", "_values", "_valid", "_age")

    def __init__(self, t: float, values: Mapping[str, float], valid: Mapping[str, bool],
                 age: Mapping[str, float]):
        self.t = t
        self._values = values
        self._valid = valid
        self._age = age

    def get(self, role: str, default: float = NAN) -> float:
        if self._valid.get(role, False):
            v = self._values.get(role, default)
            return v if v == v else default  # NaN never passes as a value
        return default

    def raw(self, role: str) -> float:
        """The held value even when invalid (for diagnostics only)."""
        return self._values.get(role, NAN)

    def valid(self, role: str) -> bool:
        return bool(self._valid.get(role, False))

    def all_valid(self, roles: Iterable[str]) -> bool:
        return all(self._valid.get(r, False) for r in roles)

    def age(self, role: str) -> float:
        return self._age.get(role, math.inf)

    def has(self, role: str) -> bool:
        return role in self._values

    def fill(self, roles: Iterable[str], values, valid, ages) -> None:
        """The inputs of ``roles`` as arrays (for a kernel): ``values`` the held values (read only
        where valid), ``valid`` 1 valid, 0 not, -1 the role not there at all (:meth:`has`),
        ``ages`` the ages (∞ where unknown)."""
        vals, ok, age = self._values, self._valid.get, self._age.get
        values[:] = [vals.get(r, NAN) for r in roles]
        valid[:] = [(1 if ok(r, False) else 0) if r in vals else -1 for r in roles]
        ages[:] = [age(r, math.inf) for r in roles]


class Estimator:
    """Base class. Subclasses set ``name``, ``inputs`` (roles) and implement ``step``.

    ``upstream`` maps estimate names (e.g. ``"vx_mps"``) to the :class:`Estimate` objects
    produced earlier in the same tick.
    """

    name: ClassVar[str] = "estimator"
    inputs: ClassVar[tuple[str, ...]] = ()
    optional_inputs: ClassVar[tuple[str, ...]] = ()
    # the published estimates that are learned (persisted) parameters: a move beyond its std or a
    # change of its valid flag makes the daemon save early (persistence.SavePolicy)
    learned: ClassVar[tuple[str, ...]] = ()

    def step(self, t: float, u: TickInputs, upstream: Mapping[str, Estimate]) -> list[Estimate]:
        raise NotImplementedError

    def step_block(self, ticks, upstream, on_error=None):
        """Many ticks: ``ticks`` a :class:`~canest.estimators.blocks.TickBlock`, ``upstream``
        the earlier estimators' :class:`~canest.estimators.blocks.UpstreamBlocks` → this
        estimator's :class:`~canest.estimators.blocks.EstimateBlock`, its state as after as
        many :meth:`step` calls. This default steps :meth:`step` tick by tick
        (:func:`~canest.estimators.blocks.step_ticks`: ``on_error(self, t)`` where it raises);
        an estimator whose tick is a kernel runs the kernel over the rows."""
        from .blocks import step_ticks

        return step_ticks([self], ticks, upstream, on_error)[0]

    def coupled(self) -> tuple:
        """The other estimators whose state this one reads in :meth:`step` beyond ``upstream``
        (the chain steps those and this one tick by tick, interleaved, within a block)."""
        return ()

    # persistence of learned parameters (openpilot paramsd style); default: nothing to keep
    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: Mapping[str, Any]) -> Optional[bool]:  # pragma: no cover - no-op
        """Take a stored state; True when it was accepted, False when it was rejected (the
        estimator keeps its priors)."""
        return None

    def summary(self) -> dict[str, Any]:
        """What goes into the replay summary's ``estimates`` object (latest values)."""
        return {}
