"""Input freshness: an estimate goes out valid only while the input signals it uses are fresh.

The signal bus already decides when a role is stale (:meth:`canest.signals.SignalBus.latest`: the
latest frame invalid, or the held value older than the role's timeout — ``timeout_s`` of the
role, else ``dbc.timeout_cycles`` × the message's cycle time). Every tick samples that into
:class:`~canest.estimators.base.TickInputs` (value, valid, age at the tick). From each tick's
inputs :class:`InputFreshness` keeps, per role, the instant on the gateway's clock until which the
role stays fresh: ``now + timeout − age`` when it was valid at the tick, else already past. No
tick (no frames at all) moves nothing forward, so an estimate's inputs age on the gateway's clock
whether or not ticks still come.

The roles an estimate uses are those of its estimator (``Estimate.source``): the estimator's
required ``inputs`` that the config maps, plus those of every estimator before it in the chain
(an estimator reads the estimates of the ones before it through ``upstream``). Optional inputs do
not count: an estimator does without them when they are stale.
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping, Optional

from ..estimators.base import TickInputs


def chain_uses(estimators: Iterable, mapped: Iterable[str]) -> dict[str, frozenset[str]]:
    """Per estimator name: the mapped roles its estimates use (its own required inputs and those
    of the estimators before it)."""
    mapped = set(mapped)
    acc: set[str] = set()
    uses: dict[str, frozenset[str]] = {}
    for e in estimators:
        acc |= {r for r in e.inputs if r in mapped}
        uses[e.name] = frozenset(acc)
    return uses


class InputFreshness:
    """Until when each input role is fresh, and whether an estimate's inputs all are, now."""

    def __init__(self, uses: Mapping[str, frozenset[str]], timeouts: Mapping[str, float]):
        self.uses = dict(uses)
        self.roles = sorted(set().union(*self.uses.values())) if self.uses else []
        self.timeouts = {r: float(timeouts.get(r, math.inf)) for r in self.roles}
        self.until: dict[str, float] = {r: -math.inf for r in self.roles}

    def update(self, u: TickInputs, now: float) -> None:
        """Take one tick's sampled inputs, seen at ``now`` on the gateway's clock."""
        until = self.until
        for r, timeout in self.timeouts.items():
            if u.valid(r):
                until[r] = now + timeout - u.age(r)
            else:
                until[r] = -math.inf

    def fresh(self, source: Optional[str], now: float) -> bool:
        """Whether every role the estimates of estimator ``source`` use is fresh at ``now``
        (an estimator the chain does not have: never)."""
        roles = self.uses.get(source)
        if roles is None:
            return False
        until = self.until
        return all(until[r] >= now for r in roles)

    def stale(self, now: float) -> list[str]:
        """The roles not fresh at ``now``."""
        return [r for r in self.roles if self.until[r] < now]
