"""Frames as sources yield them: one at a time (live) or as columnar batches (replay).

A frame is ``(timestamp, channel, arbitration_id, is_extended, is_fd, data)``. Downstream code
accepts a :class:`FrameBatch`; a single frame is a batch of one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, NamedTuple, Optional, Sequence

import numpy as np


class Frame(NamedTuple):
    """One frame. A named tuple: cheap to build on the per-frame path, immutable."""

    timestamp: float
    channel: str
    arbitration_id: int
    is_extended: bool
    is_fd: bool
    data: bytes
    is_remote: bool = False
    is_error: bool = False

    @classmethod
    def from_can_message(cls, msg, channel: Optional[str] = None) -> "Frame":
        ch = channel if channel is not None else (str(msg.channel) if msg.channel is not None else "can0")
        return cls(float(msg.timestamp), ch, int(msg.arbitration_id), bool(msg.is_extended_id),
                   bool(msg.is_fd), bytes(msg.data), bool(msg.is_remote_frame), bool(msg.is_error_frame))


@dataclass
class FrameBatch:
    """Columnar frames. ``data`` is (N, W) uint8, zero padded; ``dlc`` the real byte counts.

    ``channel`` holds indices into ``channels``. Remote and error frames are not data frames: a
    source counts them and leaves them out of the batch.
    """

    timestamp: np.ndarray           # float64 (N,)
    channel: np.ndarray             # int16 (N,)
    channels: list[str]
    arbitration_id: np.ndarray      # uint32 (N,)
    is_extended: np.ndarray         # bool (N,)
    is_fd: np.ndarray               # bool (N,)
    dlc: np.ndarray                 # uint8 (N,) payload length in bytes
    data: np.ndarray                # uint8 (N, W)
    source_rows: Optional[np.ndarray] = None   # line numbers / record indices in the source, if known

    def __len__(self) -> int:
        return int(self.timestamp.shape[0])

    @classmethod
    def empty(cls) -> "FrameBatch":
        return cls(np.zeros(0), np.zeros(0, np.int16), [], np.zeros(0, np.uint32), np.zeros(0, bool),
                   np.zeros(0, bool), np.zeros(0, np.uint8), np.zeros((0, 8), np.uint8))

    @classmethod
    def from_frames(cls, frames: Sequence[Frame]) -> "FrameBatch":
        chans: list[str] = []
        idx: dict[str, int] = {}
        n = len(frames)
        w = max([8] + [len(f.data) for f in frames])
        data = np.zeros((n, w), np.uint8)
        ch = np.zeros(n, np.int16)
        for i, f in enumerate(frames):
            if f.channel not in idx:
                idx[f.channel] = len(chans)
                chans.append(f.channel)
            ch[i] = idx[f.channel]
            if f.data:
                data[i, :len(f.data)] = np.frombuffer(f.data, np.uint8)
        return cls(np.array([f.timestamp for f in frames], np.float64), ch, chans,
                   np.array([f.arbitration_id for f in frames], np.uint32),
                   np.array([f.is_extended for f in frames], bool),
                   np.array([f.is_fd for f in frames], bool),
                   np.array([len(f.data) for f in frames], np.uint8), data)

    def frames(self) -> Iterable[Frame]:
        # columns to Python objects in bulk (C loops), then one tuple per frame
        w = self.data.shape[1]
        raw = np.ascontiguousarray(self.data).tobytes()
        names = self.channels
        for i, (t, c, a, x, f, n) in enumerate(zip(self.timestamp.tolist(), self.channel.tolist(),
                                                    self.arbitration_id.tolist(), self.is_extended.tolist(),
                                                    self.is_fd.tolist(), self.dlc.tolist())):
            o = i * w
            yield Frame(t, names[c], a, x, f, raw[o:o + n])

    def take(self, rows) -> "FrameBatch":
        """The frames at ``rows`` (a slice or an index array)."""
        return FrameBatch(self.timestamp[rows], self.channel[rows], self.channels,
                          self.arbitration_id[rows], self.is_extended[rows], self.is_fd[rows],
                          self.dlc[rows], self.data[rows],
                          None if self.source_rows is None else self.source_rows[rows])

    @staticmethod
    def concat(batches: Sequence["FrameBatch"]) -> "FrameBatch":
        batches = [b for b in batches if len(b)]
        if not batches:
            return FrameBatch.empty()
        chans: list[str] = []
        idx: dict[str, int] = {}
        for b in batches:
            for c in b.channels:
                if c not in idx:
                    idx[c] = len(chans)
                    chans.append(c)
        w = max(b.data.shape[1] for b in batches)
        data = np.zeros((sum(len(b) for b in batches), w), np.uint8)
        pos = 0
        chs = []
        for b in batches:
            data[pos:pos + len(b), :b.data.shape[1]] = b.data
            pos += len(b)
            remap = np.array([idx[c] for c in b.channels] or [0], np.int16)
            chs.append(remap[b.channel])
        rows = None
        if all(b.source_rows is not None for b in batches):
            rows = np.concatenate([b.source_rows for b in batches])
        return FrameBatch(np.concatenate([b.timestamp for b in batches]), np.concatenate(chs), chans,
                          np.concatenate([b.arbitration_id for b in batches]),
                          np.concatenate([b.is_extended for b in batches]),
                          np.concatenate([b.is_fd for b in batches]),
                          np.concatenate([b.dlc for b in batches]), data, rows)
