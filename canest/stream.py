"""Streaming ticks for replay: the tick grid and sample-and-hold built chunk by chunk.

:class:`StreamTicker` takes a recording's frame times and role samples chunk by chunk and yields
the ticks with their inputs as soon as they are final, so that a replay holds only a margin of
frames, not the recording. The result is exactly that of building the tick grid over all frame
times (:func:`canest.pipeline.tick_grid`) and sampling the whole series
(:meth:`canest.signals.SeriesStore.sample`), as long as no frame is older than the *frontier*:
the newest frame time of the earlier chunks minus ``margin_s``. Frames out of order by less than
the margin (across buses, within a chunk) are sorted in; the frames of one chunk are all older
than the newest frame before them minus the margin (see below), so none is behind the frontier.

What is kept between chunks: the frame times at or after the frontier (the grid is built up to
it), per role the samples after the last tick stepped, and per role the latest sample and the
latest valid sample (what sample-and-hold needs at later ticks).

A frame older than the newest frame before it by more than the margin (time went backwards: a
logger clock reset) ends the recording's time line there, wherever the chunks are cut: the ticks
up to the newest frame are stepped as at the end of a recording, the held samples are dropped
(the roles are invalid until their first sample of the new time line), and the grid restarts at
the late frame, which starts a new time line (the live path restarts its grid on time going
backwards too). :meth:`late_index` finds the cut and :meth:`restart` makes it. Such a recording
is not replayed as sorting all its frames would (today's whole-recording rule interleaves the two
time lines); each time line is ticked as a recording of its own.
"""
from __future__ import annotations

import math
from typing import Iterator, Optional

import numpy as np

from .estimators.base import TickInputs
from .estimators.blocks import TickBlock

DEFAULT_MARGIN_S = 5.0


class _Hold:
    """Per role: the latest sample and the latest valid sample already consumed."""

    __slots__ = ("ok_last", "t_valid", "v_valid")

    def __init__(self):
        self.ok_last = False
        self.t_valid = -math.inf
        self.v_valid = math.nan


class StreamTicker:
    """Incremental tick grid (restart after gaps > ``gap_s``) and sample-and-hold per role."""

    def __init__(self, roles: list[str], timeouts: dict[str, float], tick_hz: float,
                 gap_s: float, margin_s: float = DEFAULT_MARGIN_S):
        self.roles = list(roles)
        self.timeouts = timeouts
        self.dt = 1.0 / tick_hz
        self.gap_s = gap_s
        self.margin_s = margin_s
        self.restarts = 0
        self._reset()

    def _reset(self) -> None:
        self.frontier = -math.inf
        self.newest = -math.inf                          # newest frame time of this time line
        self._times: list[np.ndarray] = []               # frame times at or after the frontier
        self._pend = {r: [] for r in self.roles}         # role samples after the last tick
        self._hold = {r: _Hold() for r in self.roles}
        self._t0: Optional[float] = None                 # start of the current grid segment
        self._k = 0                                      # next tick index in the segment
        self._t_last: Optional[float] = None             # newest frame time behind the frontier

    def late_index(self, times: np.ndarray) -> Optional[int]:
        """Index of the first frame older than the newest frame before it (in this chunk or an
        earlier one) by more than the margin, or None."""
        if not len(times):
            return None
        before = np.maximum.accumulate(np.concatenate(([self.newest], times[:-1])))
        late = np.flatnonzero(times < before - self.margin_s)
        return int(late[0]) if len(late) else None

    def add_frames(self, times: np.ndarray) -> None:
        if len(times):
            self._times.append(np.asarray(times, np.float64))
            self.newest = max(self.newest, float(times.max()))

    def add_samples(self, role: str, t: np.ndarray, v: np.ndarray, ok: np.ndarray) -> None:
        if role in self._pend and len(t):
            self._pend[role].append((t, v, ok))

    def advance(self) -> Iterator[tuple[float, TickInputs]]:
        """The ticks made final by the frames added so far (behind the new frontier)."""
        return self._ticks(self.advance_block())

    def finish(self) -> Iterator[tuple[float, TickInputs]]:
        """The remaining ticks, as at the end of the recording."""
        return self._ticks(self.finish_block())

    def restart(self) -> Iterator[tuple[float, TickInputs]]:
        """The remaining ticks, then a new time line (nothing held, the grid restarts)."""
        return self._ticks(self.restart_block())

    def advance_block(self) -> Optional[TickBlock]:
        """:meth:`advance`'s ticks as one :class:`~canest.estimators.blocks.TickBlock` (None:
        no tick is final yet)."""
        return self._block(max(self.frontier, self.newest - self.margin_s))

    def finish_block(self) -> Optional[TickBlock]:
        """:meth:`finish`'s ticks as one block."""
        return self._block(math.inf)

    def restart_block(self) -> Optional[TickBlock]:
        """:meth:`restart`'s ticks as one block; the new time line starts."""
        block = self.finish_block()
        self.restarts += 1
        self._reset()
        return block

    @staticmethod
    def _ticks(block: Optional[TickBlock]) -> Iterator[tuple[float, TickInputs]]:
        if block is not None:
            for i, t in enumerate(block.t.tolist()):
                yield t, block.inputs(i)

    def _block(self, frontier: float) -> Optional[TickBlock]:
        self.frontier = frontier
        T = self._grid(frontier)
        if len(T) == 0:
            return None
        n, m = len(T), len(self.roles)
        vals, valid, ages = np.empty((n, m)), np.empty((n, m), np.int8), np.empty((n, m))
        for j, r in enumerate(self.roles):
            vals[:, j], valid[:, j], ages[:, j] = self._sample(r, T)
        return TickBlock(T, self.roles, vals, valid, ages)

    def _grid(self, frontier: float) -> np.ndarray:
        """Tick times made final: frame times behind the frontier extend the grid."""
        if not self._times:
            return np.zeros(0)
        ft = np.sort(np.concatenate(self._times))
        n = int(np.searchsorted(ft, frontier, side="left"))
        self._times = [ft[n:]] if n < len(ft) else []
        if n == 0:
            return np.zeros(0)
        ft = ft[:n]
        if self._t0 is None:
            self._t0, self._k = ft[0], 0
        full = ft if self._t_last is None else np.concatenate(([self._t_last], ft))
        parts = []
        for b in np.flatnonzero(np.diff(full) > self.gap_s) + 1:   # a gap ends the segment
            parts.append(self._ticks_to(full[b - 1], frontier))
            self._t0, self._k = full[b], 0
        self._t_last = full[-1]
        parts.append(self._ticks_to(full[-1], frontier))
        return np.concatenate(parts)

    def _ticks_to(self, t1: float, frontier: float) -> np.ndarray:
        """The segment's ticks not yet made, up to frame time ``t1``, before the frontier."""
        kmax = int(math.floor((t1 - self._t0) / self.dt + 1e-9))
        if kmax < self._k:
            return np.zeros(0)
        T = self._t0 + self.dt * np.arange(self._k, kmax + 1)
        T = T[:int(np.searchsorted(T, frontier, side="left"))]
        self._k += len(T)
        return T

    def _take(self, role: str, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The role's pending samples at or before ``t_end``, in time order (stable: arrival
        order among equal times); the later ones stay pending."""
        parts = self._pend[role]
        if not parts:
            return np.zeros(0), np.zeros(0), np.zeros(0, bool)
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        ok = np.concatenate([p[2] for p in parts])
        o = np.argsort(t, kind="stable")
        t, v, ok = t[o], v[o], ok[o]
        n = int(np.searchsorted(t, t_end, side="right"))
        self._pend[role] = [(t[n:], v[n:], ok[n:])] if n < len(t) else []
        return t[:n], v[:n], ok[:n]

    def _sample(self, role: str, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample-and-hold at ticks ``T`` (the rule of :meth:`SeriesStore.sample`), from the held
        samples and the pending ones up to ``T[-1]``: (value, valid, age)."""
        t, v, ok = self._take(role, float(T[-1]))
        h = self._hold[role]
        j = np.searchsorted(t, T, side="right") - 1            # latest sample at or before T
        vi = np.maximum.accumulate(np.where(ok, np.arange(len(t)), -1)) if len(t) else np.zeros(0, int)
        k = np.where(j >= 0, vi[np.maximum(j, 0)] if len(t) else -1, -1)
        kk = np.maximum(k, 0)
        tk = np.where(k >= 0, t[kk] if len(t) else 0.0, h.t_valid)
        vk = np.where(k >= 0, v[kk] if len(t) else 0.0, h.v_valid)
        has = (k >= 0) | (h.t_valid > -math.inf)
        value = np.where(has, vk, np.nan)
        age = np.where(has, T - tk, np.inf)
        last_ok = np.where(j >= 0, ok[np.maximum(j, 0)] if len(t) else False, h.ok_last)
        valid = has & last_ok & (age <= self.timeouts.get(role, math.inf))
        if len(t):
            h.ok_last = bool(ok[-1])
            if vi[-1] >= 0:
                h.t_valid, h.v_valid = float(t[vi[-1]]), float(v[vi[-1]])
        return value, valid, age
