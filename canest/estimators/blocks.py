"""Ticks and estimates as columns: what :meth:`EstimatorChain.step_block
<canest.estimators.chain.EstimatorChain.step_block>` steps on and returns.

- :class:`TickBlock`: ``n`` ticks, their times and per role the held value, valid (1 valid,
  0 not) and age, as :meth:`~canest.estimators.base.TickInputs.fill` fills one row;
  :meth:`TickBlock.columns` gives them over any roles (-1 for a role not in the block: the tick
  has none), :meth:`TickBlock.inputs` one row as the :class:`TickInputs` the per-tick path builds.
- :class:`EstimateBlock`: one estimator's estimates of those ticks, ``data`` ``n × K × 4``
  (value, std, valid, t_updated of each of ``names``; valid 1 or 0, -1 where the estimator
  published no estimate of that name at that tick). An estimator stepped tick by tick keeps
  the published :class:`Estimate` lists themselves too (``lists``), so the sink gets the very
  objects the per-tick chain gave it; a block step's estimates are made from ``data`` when asked.
- :class:`UpstreamBlocks`: the estimate blocks of the estimators earlier in the chain, as the
  per-tick ``upstream`` dict (:meth:`~UpstreamBlocks.tick`: a :class:`TickUpstream`, its
  entries made as they are read) or as columns of value, std and a
  validity code (:meth:`~UpstreamBlocks.columns`, as :func:`canest.kernels.arrays.fill_upstream`
  fills one row; :meth:`~UpstreamBlocks.stamped` with t_updated in place of the std). Both
  see what the per-tick chain's ``upstream`` holds: an estimate published
  valid with a non-finite value is invalid.
- :func:`step_ticks`: estimators stepped tick by tick over a block (the default block step);
  :func:`write_block`: a block's estimates to a sink, tick by tick.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

from .base import Estimate, TickInputs

_NAN, _INF = math.nan, math.inf
_new, _set = object.__new__, object.__setattr__
VALUE, STD, VALID, T_UPDATED = range(4)


class TickBlock:
    """``n`` ticks as columns over ``roles``: ``t`` (n), ``values``, ``valid`` (int8, 1/0) and
    ``ages`` (n × len(roles))."""

    __slots__ = ("t", "roles", "values", "valid", "ages", "_index", "_rows")

    def __init__(self, t: np.ndarray, roles: Sequence[str], values: np.ndarray,
                 valid: np.ndarray, ages: np.ndarray):
        self.t = np.asarray(t, dtype=np.float64)
        self.roles = tuple(roles)
        self.values, self.valid, self.ages = values, valid, ages
        self._index = {r: j for j, r in enumerate(self.roles)}
        self._rows = None

    def __len__(self) -> int:
        return len(self.t)

    def split(self, k: int) -> tuple["TickBlock", "TickBlock"]:
        """The first ``k`` ticks and the rest."""
        def part(s):
            return TickBlock(self.t[s], self.roles, self.values[s], self.valid[s], self.ages[s])
        return part(slice(0, k)), part(slice(k, None))

    def columns(self, roles: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(values, valid, ages)`` over ``roles``, ``n × len(roles)``, each row what
        :meth:`TickInputs.fill` fills for that tick: NaN, -1, ∞ for a role not in the block."""
        n = len(self.t)
        vals, ok = np.full((n, len(roles)), _NAN), np.full((n, len(roles)), -1, np.int8)
        ages = np.full((n, len(roles)), _INF)
        for i, r in enumerate(roles):
            j = self._index.get(r)
            if j is not None:
                vals[:, i], ok[:, i], ages[:, i] = self.values[:, j], self.valid[:, j], \
                    self.ages[:, j]
        return vals, ok, ages

    def inputs(self, i: int) -> TickInputs:
        """Tick ``i`` as the :class:`TickInputs` of the per-tick path (Python floats, bools)."""
        if self._rows is None:
            self._rows = (self.t.tolist(), self.values.tolist(), (self.valid == 1).tolist(),
                          self.ages.tolist())
        t, vals, ok, ages = self._rows
        roles = self.roles
        return TickInputs(t[i], dict(zip(roles, vals[i])), dict(zip(roles, ok[i])),
                          dict(zip(roles, ages[i])))


class EstimateBlock:
    """One estimator's estimates over a block of ticks (module docstring)."""

    __slots__ = ("source", "names", "_data", "lists", "_given", "_rows")

    def __init__(self, source: str, names: Sequence[str], data: Optional[np.ndarray],
                 lists: Optional[list] = None):
        self.source, self.names, self._data, self.lists = source, tuple(names), data, lists
        self._given = lists is not None      # the published lists themselves, not made here
        self._rows: Optional[list] = None

    @classmethod
    def from_lists(cls, source: str, lists: list) -> "EstimateBlock":
        """The block of per-tick estimate lists (None: the estimator raised at that tick);
        ``data`` made from them when first read."""
        names: dict[str, int] = {}
        for ests in lists:
            for e in ests or ():
                if e.name not in names:
                    names[e.name] = len(names)
        return cls(source, tuple(names), None, lists)

    @property
    def data(self) -> np.ndarray:
        if self._data is None:
            names = {n: k for k, n in enumerate(self.names)}
            empty = [_NAN, _NAN, -1.0, _NAN] * len(names)
            rows = []
            for ests in self.lists:
                row = empty[:]
                for e in ests or ():
                    j, v, s = 4 * names[e.name], e.value, e.std
                    row[j:j + 4] = (_NAN if v is None else v, _NAN if s is None else s,
                                    1.0 if e.valid else 0.0, e.t_updated)
                rows.append(row)
            self._data = np.array(rows, dtype=np.float64).reshape(len(rows), len(names), 4)
        return self._data

    def __len__(self) -> int:
        return len(self.lists) if self._given else len(self._data)

    def estimates(self, i: int) -> Optional[list[Estimate]]:
        """Tick ``i``'s estimates as the estimator published them (None: it raised); a block
        step's made from ``data`` at each call."""
        if self.lists is not None:
            return self.lists[i]
        return self._made(i)

    def rows(self, i: int) -> Optional[list]:
        """Tick ``i``'s estimates as :meth:`estimates` gives them, or (for a block step) as
        ``(name, value, std, valid, t_updated)`` tuples: for a sink that reads only those."""
        if self.lists is not None:
            return self.lists[i]
        return [(name, v, s, ok == 1.0, tu)
                for name, (v, s, ok, tu) in zip(self.names, self._data[i].tolist()) if ok != -1.0]

    def _made(self, i: int) -> list[Estimate]:
        src, out = self.source, []
        for name, (v, s, ok, tu) in zip(self.names, self._data[i].tolist()):
            if ok == -1.0:
                continue
            e = _new(Estimate)
            _set(e, "__dict__", {"name": name, "value": v, "std": s, "valid": ok == 1.0,
                                 "t_updated": tu, "source": src})
            out.append(e)
        return out

    def last(self) -> dict[str, Estimate]:
        """Each name's estimate at the last tick it was published (as the chain keeps them in
        ``latest``: a valid non-finite value made invalid)."""
        out: dict[str, Estimate] = {}
        if self._given:
            for ests in self.lists:
                for e in ests or ():
                    out[e.name] = e
            return {n: sanitized(e) for n, e in out.items()}
        there = self._data[:, :, VALID] != -1.0
        for k, name in enumerate(self.names):
            rows = np.flatnonzero(there[:, k])
            if len(rows):
                out[name] = sanitized(self._made_one(int(rows[-1]), k))
        return out

    def upstream(self, i: int, k: int) -> Optional[Estimate]:
        """Estimate ``k`` of tick ``i`` as the per-tick chain's ``upstream`` holds it (valid only
        with a finite value), None where it was not published."""
        name = self.names[k]
        if self._given:
            for e in self.lists[i] or ():
                if e.name == name:
                    return sanitized(e)
            return None
        cols = self._rows
        if cols is None:
            cols = self._rows = [None] * len(self.names)
        col = cols[k]
        if col is None:     # a flat list a name (nested lists would keep the GC busy)
            col = cols[k] = self._data[:, k, :].ravel().tolist()
        v, s, ok, tu = col[4 * i:4 * i + 4]
        if ok == -1.0:
            return None
        e = _new(Estimate)
        _set(e, "__dict__", {"name": name, "value": v, "std": s,
                             "valid": ok == 1.0 and -_INF < v < _INF, "t_updated": tu,
                             "source": self.source})
        return e

    def _made_one(self, i: int, k: int) -> Estimate:
        v, s, ok, tu = self._data[i, k].tolist()
        e = _new(Estimate)
        _set(e, "__dict__", {"name": self.names[k], "value": v, "std": s, "valid": ok == 1.0,
                             "t_updated": tu, "source": self.source})
        return e


def unpublished(n: int, k: int) -> np.ndarray:
    """``n × 4k`` (a kernel's flat outputs per tick): NaN, valid -1 (not published) until a
    block step writes a row."""
    out = np.full((n, k, 4), _NAN)
    out[:, :, VALID] = -1.0
    return out.reshape(n, 4 * k)


def sanitized(e: Estimate) -> Estimate:
    """``e``, invalid if it is valid with a non-finite value (the chain never passes that on)."""
    if e.valid and not math.isfinite(e.value):
        return Estimate(e.name, e.value, e.std, False, e.t_updated, e.source)
    return e


class UpstreamBlocks:
    """The estimate blocks of the estimators stepped so far in a block (module docstring)."""

    def __init__(self, n: int):
        self.n = n
        self.blocks: list[EstimateBlock] = []
        self._where: dict[str, tuple[EstimateBlock, int]] = {}

    def add(self, block: EstimateBlock) -> None:
        self.blocks.append(block)
        for k, name in enumerate(block.names):
            self._where[name] = (block, k)

    def tick(self, i: int) -> "TickUpstream":
        """Tick ``i``'s ``upstream`` of the per-tick chain (:class:`TickUpstream`)."""
        return TickUpstream(self._where, i)

    def columns(self, names: Iterable[str]) -> np.ndarray:
        """``n × 3·len(names)``: each name's value, std and code (1 valid, 0 not, -1 none of
        that name at that tick)."""
        names = tuple(names)
        out = np.empty((self.n, len(names), 3))
        by_block: dict[int, tuple[EstimateBlock, list, list]] = {}
        for j, name in enumerate(names):
            where = self._where.get(name)
            if where is None:
                out[:, j, :2] = _NAN
                out[:, j, 2] = -1.0
                continue
            _b, cols, ks = by_block.setdefault(id(where[0]), (where[0], [], []))
            cols.append(j)
            ks.append(where[1])
        for b, cols, ks in by_block.values():       # the names of one block at once
            d = b.data[:, ks]
            code = d[:, :, VALID]
            there = code != -1.0
            ok = (code == 1.0) & np.isfinite(d[:, :, VALUE])
            out[:, cols, 0] = np.where(there, d[:, :, VALUE], _NAN)
            out[:, cols, 1] = np.where(there, d[:, :, STD], _NAN)
            out[:, cols, 2] = np.where(ok, 1.0, np.where(there, 0.0, -1.0))
        return out.reshape(self.n, 3 * len(names))

    def stamped(self, names: Iterable[str]) -> np.ndarray:
        """``n × 3·len(names)``: each name's value, code (as :meth:`columns`) and t_updated
        (NaN where none): as :meth:`canest.control.planner.ExcitationPlanner._fill_upstream`
        fills one row."""
        names = tuple(names)
        cols = self.columns(names)
        out = cols.copy()
        for j, name in enumerate(names):
            out[:, 3 * j + 1] = cols[:, 3 * j + 2]
            where = self._where.get(name)
            out[:, 3 * j + 2] = _NAN if where is None else np.where(
                cols[:, 3 * j + 2] != -1.0, where[0].data[:, where[1], T_UPDATED], _NAN)
        return out


_MISS = object()


class TickUpstream(dict):
    """One tick's ``upstream`` in a block: a dict whose entries of the earlier blocks are made
    when read (``get``, ``[]``, ``in``: what estimators ask of ``upstream``), not all at every
    tick; entries set (the estimates of the estimators stepped with it) are as in a dict."""

    __slots__ = ("_where", "_i")

    def __init__(self, where: dict, i: int):
        super().__init__()
        self._where, self._i = where, i

    def _fetch(self, name: str) -> Optional[Estimate]:
        w = self._where.get(name)
        if w is None:
            return None
        b, k = w
        if b._given:
            e = b.upstream(self._i, k)
        else:               # EstimateBlock.upstream inlined: read ~20 times a tick
            cols = b._rows
            col = cols[k] if cols is not None else None
            if col is None:
                b.upstream(self._i, k)
                col = b._rows[k]
            j = 4 * self._i
            ok = col[j + 2]
            if ok == -1.0:
                return None
            v = col[j]
            e = _new(Estimate)
            _set(e, "__dict__", {"name": name, "value": v, "std": col[j + 1],
                                 "valid": ok == 1.0 and -_INF < v < _INF, "t_updated": col[j + 3],
                                 "source": b.source})
        if e is not None:
            dict.__setitem__(self, name, e)
        return e

    def __missing__(self, name: str) -> Estimate:
        e = self._fetch(name)
        if e is None:
            raise KeyError(name)
        return e

    def get(self, name: str, default=None):
        e = dict.get(self, name, _MISS)
        if e is _MISS:
            e = self._fetch(name)
            return default if e is None else e
        return e

    def __contains__(self, name) -> bool:
        return dict.__contains__(self, name) or self._fetch(name) is not None


def step_ticks(estimators: Sequence, ticks: TickBlock, upstream: UpstreamBlocks,
               on_error: Optional[Callable[[Any, float], None]] = None) -> list[EstimateBlock]:
    """Step ``estimators`` tick by tick over the block, as the per-tick chain steps them: one
    :class:`TickInputs` and one ``upstream`` dict a tick (the earlier blocks' estimates, then
    theirs in turn). An estimator that raises publishes nothing at that tick: ``on_error(e,
    t)`` is called, or the exception propagates without it."""
    lists: list[list] = [[None] * len(ticks) for _ in estimators]
    for i, t in enumerate(ticks.t.tolist()):
        u = ticks.inputs(i)
        up = upstream.tick(i)
        for e, out in zip(estimators, lists):
            try:
                ests = e.step(t, u, up)
            except Exception:
                if on_error is None:
                    raise
                on_error(e, t)
                continue
            for est in ests:
                up[est.name] = sanitized(est)
            out[i] = ests
    return [EstimateBlock.from_lists(e.name, out) for e, out in zip(estimators, lists)]


def write_block(sink, t: np.ndarray, blocks: Sequence[EstimateBlock]) -> None:
    """Each tick's estimates to ``sink`` (``write_estimates(t, estimator, estimates)``) in tick
    order, then chain order, as the per-tick chain writes them; a sink with
    ``write_estimate_blocks`` takes the blocks at once instead (no sink: nothing)."""
    if sink is None:
        return
    take = getattr(sink, "write_estimate_blocks", None)
    if take is not None:
        take(t, blocks)
        return
    write = sink.write_estimates
    for i, ti in enumerate(t.tolist()):
        for b in blocks:
            ests = b.estimates(i)
            if ests:
                write(ti, b.source, ests)
