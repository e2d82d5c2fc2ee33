"""The output contract: which estimate goes into which signal of ``dbc/canest.dbc``, and how.

An estimate maps to signals by upper-casing its name: estimate ``mass_kg`` → ``MASS_KG`` (value),
``MASS_KG_STD`` (standard deviation) and ``MASS_KG_VALID`` (its valid bit). A message with a
single ``*_VALID`` signal that is not an estimate's own (``FX_VALID``, ``SLIP_VALID``) carries one
group bit: set only when every value of the message is valid and fresh. Every message ends with a
4-bit ``COUNTER`` and an 8-bit ``CRC`` (the DBC attribute ``CanestChecksum`` names the algorithm).

Units: SI inside canest; a signal whose DBC unit differs from SI is converted here, at the edge
(``BRAKE_GAIN_*`` is in Nm/bar while the estimate is N·m/Pa). The conversion factors come from
:mod:`canest.units`; units canest does not know (``N``, ``kg``, ``m^2``) are taken as SI.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from .. import units as U

STATUS_MESSAGE = "CANEST_STATUS"
ACTUATION_MESSAGE = "CANEST_EXCITATION_REQ"
COUNTER = "COUNTER"
CRC = "CRC"


def dbc_unit_to_si(unit: str) -> float:
    """Factor turning a value in the DBC ``unit`` into SI (``si = dbc * factor``)."""
    u = (unit or "").strip()
    if not u:
        return 1.0
    found = U.find_unit(u)
    if found is not None:
        return found[1]
    if u.count("/") == 1:  # a quotient of known units, e.g. Nm/bar
        num, den = (U.find_unit(p) for p in u.split("/"))
        if num is not None and den is not None:
            return num[1] / den[1]
    return 1.0


@dataclass(frozen=True)
class Slot:
    """One signal filled from an estimate: ``dbc = si * factor``, clipped to [minimum, maximum]."""

    signal: str
    estimate: str
    factor: float
    minimum: float
    maximum: float
    step: float = 0.0        # one raw step in DBC units


@dataclass
class OutputMessage:
    """One message of the output DBC with its signals sorted by role."""

    name: str
    frame_id: int
    is_extended: bool
    length: int
    cycle_s: float
    db_message: Any                                   # cantools Message
    values: list[Slot] = field(default_factory=list)
    stds: list[Slot] = field(default_factory=list)
    own_valid: dict[str, str] = field(default_factory=dict)     # signal -> estimate
    group_valid: list[str] = field(default_factory=list)        # signals covering every value
    counter: Optional[str] = None
    crc: Optional[str] = None
    crc_byte: int = 7
    checksum: str = "crc8_sae_j1850"
    defaults: dict[str, float] = field(default_factory=dict)

    @property
    def estimates(self) -> list[str]:
        return [s.estimate for s in self.values]


def _limits(sig) -> tuple[float, float]:
    lo = sig.minimum
    hi = sig.maximum
    scale = float(sig.scale)
    offset = float(sig.offset)
    raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    a, b = sorted((raw_lo * scale + offset, raw_hi * scale + offset))
    lo = a if lo is None else max(float(lo), a)
    hi = b if hi is None else min(float(hi), b)
    return lo, hi


def _attr(msg, name: str, default=None):
    try:
        a = msg.dbc.attributes.get(name)
    except AttributeError:
        return default
    return a.value if a is not None else default


def build_outputs(db) -> dict[str, OutputMessage]:
    """The output messages of a cantools database (``dbc/canest.dbc``), by name."""
    out: dict[str, OutputMessage] = {}
    for m in db.messages:
        cycle_ms = m.cycle_time or 0
        if cycle_ms <= 0:
            raise ValueError(f"output message {m.name} (0x{m.frame_id:X}) has no GenMsgCycleTime")
        om = OutputMessage(name=m.name, frame_id=m.frame_id, is_extended=m.is_extended_frame,
                           length=m.length, cycle_s=cycle_ms / 1000.0, db_message=m)
        om.checksum = _attr(m, "CanestChecksum", "crc8_sae_j1850") or "crc8_sae_j1850"
        names = {s.name for s in m.signals}
        valid_sigs = [s for s in m.signals if s.name.endswith("_VALID")]
        for s in m.signals:
            om.defaults[s.name] = 0.0 if (s.minimum is None or s.minimum <= 0 <= (s.maximum or 0)) \
                else float(s.minimum)
            if s.name == COUNTER:
                om.counter = s.name
            elif s.name == CRC:
                if s.length != 8 or s.start % 8 != 0:
                    raise ValueError(f"{m.name}.CRC must be one byte-aligned byte")
                om.crc, om.crc_byte = s.name, s.start // 8
            elif s.name.endswith("_VALID"):
                continue
            elif s.name.endswith("_STD") and s.name[:-4] in names:
                lo, hi = _limits(s)
                om.stds.append(Slot(s.name, s.name[:-4].lower(), 1.0 / dbc_unit_to_si(s.unit), lo, hi,
                                    abs(float(s.scale))))
            else:
                lo, hi = _limits(s)
                om.values.append(Slot(s.name, s.name.lower(), 1.0 / dbc_unit_to_si(s.unit), lo, hi,
                                      abs(float(s.scale))))
        value_names = {v.signal for v in om.values}
        for s in valid_sigs:
            prefix = s.name[:-6]
            if prefix in value_names and len(valid_sigs) > 1:
                om.own_valid[s.name] = prefix.lower()
            else:
                om.group_valid.append(s.name)
        out[m.name] = om
    return out


def default_output_dbc(config_path: Optional[Path] = None) -> Path:
    """The shipped ``dbc/canest.dbc``: next to the config's ``../dbc``, the source tree, or ./dbc."""
    cands = []
    if config_path is not None:
        cands.append(Path(config_path).resolve().parent.parent / "dbc" / "canest.dbc")
    cands.append(Path(__file__).resolve().parents[2] / "dbc" / "canest.dbc")
    cands.append(Path.cwd() / "dbc" / "canest.dbc")
    cands.append(Path("/app/dbc/canest.dbc"))
    for c in cands:
        if c.is_file():
            return c
    raise FileNotFoundError("output DBC canest.dbc not found (looked in: "
                            + ", ".join(str(c) for c in cands) + "); set gateway.dbc in the config")


def finite_or(x: float, default: float) -> float:
    return x if x is not None and math.isfinite(x) else default
