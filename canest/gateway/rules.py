"""What the gateway may send, decided at start from the config: no ID the input DBCs use on the
TX bus, and no message faster than its minimum period.

- :func:`check_not_input` refuses (one line naming the key and the ID) an enabled output message
  whose frame ID (standard/extended as in the DBC) one of the input DBCs that apply on the TX bus
  defines: canest would send onto the bus frames it decodes as input. (Applied when the gateway
  transmits: a listen-only canest sends nothing, and may decode another canest's output.)
- :func:`capped_periods` gives each enabled message its period: its ``GenMsgCycleTime``, raised to
  ``gateway.message_min_period_s[name]`` or else ``gateway.min_period_s`` (default 10 ms) when
  that is longer. A cycle time below the cap is clamped with a warning (one line naming the key
  and the ID); logging and the other messages go on.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional

from ..config import ConfigError


def input_ids(loaded, channel: Optional[str]) -> dict[tuple[int, bool], str]:
    """``(frame_id, is_extended)`` → ``"MESSAGE (file)"`` of every input DBC message decoded on
    ``channel`` (``None``: the DBCs bound to every channel)."""
    out: dict[tuple[int, bool], str] = {}
    for db, f in zip(loaded.compiled, loaded.dbc_files):
        if f.channels and (channel is None or channel not in f.channels):
            continue
        for m in db.messages:
            out.setdefault((m.frame_id, m.is_extended), f"{m.name} ({Path(f.path).name})")
    return out


def check_not_input(outputs: Mapping, names, inputs: Mapping[tuple[int, bool], str], src: str,
                    key: str, channel: Optional[str]) -> None:
    """Raise a :class:`ConfigError` for the first enabled output message whose ID is an input's."""
    for n in names:
        om = outputs[n]
        hit = inputs.get((om.frame_id, om.is_extended))
        if hit is not None:
            bus = f"bus {channel}" if channel else "every bus"
            raise ConfigError(f"{src}: {key}: {n} (0x{om.frame_id:X}) is an input ID on {bus}: "
                              f"{hit} defines it; canest would transmit what it reads")


def capped_periods(outputs: Mapping, names, min_period_s: float, by_message: Mapping[str, float],
                   src: str) -> tuple[dict[str, float], list[str]]:
    """(period per enabled message, warnings for the clamped ones)."""
    unknown = [n for n in by_message if n not in outputs]
    if unknown:
        raise ConfigError(f"{src}: gateway.message_min_period_s: {', '.join(unknown)} not in the "
                          f"output DBC (messages: {', '.join(outputs)})")
    periods, warnings = {}, []
    for n in names:
        om = outputs[n]
        key = f"gateway.message_min_period_s.{n}" if n in by_message else "gateway.min_period_s"
        cap = by_message.get(n, min_period_s)
        periods[n] = max(om.cycle_s, cap)
        if om.cycle_s < cap:
            warnings.append(f"{src}: {key}: {n} (0x{om.frame_id:X}) has a cycle time of "
                            f"{om.cycle_s * 1e3:g} ms; sent every {cap * 1e3:g} ms")
    return periods, warnings
