"""Channel names: one rule for every recording format and the live bus.

**The first channel of a recording is ``can0``, in every format.** Formats that number their
channels are mapped to ``can{n}`` counting from 0:

- ASC, BLF, MF4: python-can's readers already count from 0 (the file's channel 1 is 0) -> ``can0``;
- TRC: PCAN numbers buses from 1 and python-can's TRC reader keeps that -> 1 is ``can0``,
  2 is ``can1``; a TRC without a bus column (versions 1.0, 1.1, 2.0) is ``can0``;
- candump logs and live SocketCAN buses name their channels (``vcan0``, ``can1``, ``slcan0``):
  the name is kept as written;
- CSV and SQLite (python-can's writers) have no channel column: every frame is assigned to
  ``can0`` and the replay/decode output warns about it (their frames may come from several
  buses).

``[[dbc.files]] channels`` then binds each DBC to channel names; :func:`channel_warnings` says
loudly when a recording holds frames on a channel no DBC is bound to, with the config line that
would bind it, and when a non-empty recording decoded nothing.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .compression import split_suffix

FIRST = "can0"
NO_CHANNEL_COLUMN = (".csv", ".db")
ONE_BASED = (".trc",)


def channel_name(ch, base: str = "") -> str:
    """The canest name of a channel as python-can's reader for ``base`` (a suffix) returns it."""
    if ch is None or ch == "":
        return FIRST
    if isinstance(ch, str) and ch.isdigit():
        ch = int(ch)
    if isinstance(ch, (int, np.integer)) and not isinstance(ch, bool):
        n = int(ch) - 1 if base in ONE_BASED else int(ch)
        return f"can{max(n, 0)}"
    return str(ch)


class ChannelCounts:
    """Frames, decoded (valid) frames and unknown-ID frames per channel, the lines that carry no
    frame by kind, and the frames of a format with no channel column: what a recording's summary
    says about its channels (replay, ``--realtime`` and ``decode`` alike)."""

    def __init__(self):
        self.frames: dict[str, int] = {}
        self.decoded: dict[str, int] = {}
        self.unassigned = 0          # frames of a format with no channel column (given can0)
        self.skipped: dict[str, int] = {}
        self.notes: list[str] = []    # the readers' notes on the file (a columnar reader's fallback)

    def add_result(self, res, frames: bool = True) -> None:
        """A :class:`~canest.io.candump.ParseResult`: its frames (unless counted one by one with
        :meth:`add_frame`), skipped lines and unassigned frames."""
        if frames:
            self.add_batch(res.batch)
        self.unassigned += res.unassigned
        self.notes += res.notes
        for k, v in res.skipped.items():
            self.skipped[k] = self.skipped.get(k, 0) + v

    def add_batch(self, batch) -> None:
        if not len(batch):
            return
        n = np.bincount(batch.channel.astype(np.int64), minlength=len(batch.channels))
        for name, k in zip(batch.channels, n.tolist()):
            if k:
                self.frames[name] = self.frames.get(name, 0) + k

    def add_frame(self, channel: str) -> None:
        self.frames[channel] = self.frames.get(channel, 0) + 1

    def add_decoded(self, channel: str, n: int = 1) -> None:
        if n:
            self.decoded[channel] = self.decoded.get(channel, 0) + int(n)

    def summary(self, unknown_ids: dict[str, int]) -> dict:
        """``{name: {frames, decoded, unknown_id}}``; ``unknown_ids`` keyed ``"channel:HEXID"``."""
        unknown: dict[str, int] = {}
        for key, n in unknown_ids.items():
            ch = key.rsplit(":", 1)[0]
            unknown[ch] = unknown.get(ch, 0) + n
        return {ch: {"frames": n, "decoded": self.decoded.get(ch, 0), "unknown_id": unknown.get(ch, 0)}
                for ch, n in sorted(self.frames.items())}


    def summary_fields(self, stats, loaded, path=None) -> dict:
        """The summary's ``channels``, ``skipped_lines`` and ``channel_warnings``."""
        chans = self.summary(stats.unknown_ids)
        suffix = split_suffix(path)[0] if path is not None else ""
        return {"channels": chans, "skipped_lines": dict(sorted(self.skipped.items())),
                "channel_warnings": channel_warnings(chans, loaded, path, self.unassigned, suffix)
                + [f"{path}: {n}" if path is not None else n for n in self.notes]}


def configured_channels(loaded) -> Optional[set]:
    """Channel names the config's DBCs are bound to; None when some DBC applies to every channel."""
    out: set = set()
    for f in getattr(loaded, "dbc_files", []) or []:
        if not f.channels:
            return None
        out.update(f.channels)
    return out


def _map_hint(loaded, ch: str) -> str:
    files = getattr(loaded, "dbc_files", []) or []
    if not files:
        return f'list it in a [[dbc.files]] entry: channels = ["{ch}"]'
    f = files[0]
    chans = ", ".join(f'"{c}"' for c in list(f.channels or []) + [ch])
    return (f'to decode it with {f.path}, write in the config: [[dbc.files]] path = "{f.path}", '
            f'channels = [{chans}]' + (" (or add it to another [[dbc.files]] entry)" if len(files) > 1 else ""))


def channel_warnings(summary_channels: dict, loaded, path=None, unassigned: int = 0,
                     suffix: str = "") -> list[str]:
    """Loud warnings on a recording's channels (the same text for replay, decode and the live path).

    ``summary_channels``: :meth:`ChannelCounts.summary`. Warns about each channel with frames
    that no ``[[dbc.files]] channels`` entry names, about frames of a format with no channel
    column (``unassigned``), and when frames were read but none decoded."""
    where = f"{path}: " if path is not None else ""
    out: list[str] = []
    conf = configured_channels(loaded)
    if conf is not None:
        for ch, c in summary_channels.items():
            if ch not in conf and c["frames"]:
                out.append(f"{where}channel {ch}: {c['frames']} frames match no configured channel "
                           f"(configured: {', '.join(sorted(conf)) or 'none'}); {_map_hint(loaded, ch)}")
    if unassigned:
        fmt = suffix.lstrip(".").upper() or "this format"
        out.append(f"{where}{fmt} has no channel column: {unassigned} frames assigned to {FIRST} "
                   f"(a recording of several buses decodes every frame with the DBCs of {FIRST})")
    total = sum(c["frames"] for c in summary_channels.values())
    decoded = sum(c["decoded"] for c in summary_channels.values())
    if total and not decoded:
        names = ", ".join(f"{ch} ({c['frames']})" for ch, c in summary_channels.items())
        out.append(f"{where}0 of {total} frames decoded (channels: {names}): check the DBC and the "
                   f"[[dbc.files]] channels of the config")
    return out


def live_channel_warnings(opened: list[str], loaded) -> list[str]:
    """The same rule for a live bus (``canest run``, ``canest monitor``): the channel names are
    the interfaces' own (``can0``, ``vcan0``); warn about each opened bus no ``[[dbc.files]]
    channels`` entry names (its frames would all be unknown IDs) and about each configured
    channel that is not opened (nothing will decode with its DBC)."""
    out: list[str] = []
    conf = configured_channels(loaded)
    if conf is None:
        return out
    for ch in opened:
        if ch not in conf:
            out.append(f"bus {ch} matches no configured channel (configured: "
                       f"{', '.join(sorted(conf)) or 'none'}); {_map_hint(loaded, ch)}")
    missing = sorted(conf - set(opened))
    if missing and not any(ch in conf for ch in opened):
        out.append(f"no opened bus is a configured channel ({', '.join(missing)}): nothing will decode")
    return out
