"""The friction map: cells of accumulated friction estimates, mergeable, and what went into them.

**Passive estimates** (``passive: true``: ordinary driving that happened to use the tyre
enough) are accumulated apart from the active excitations. A cell's ``mu``/``mu_std`` come from
its active estimates when it has any, else from its passive ones, and ``source`` says which
(``"active"`` or ``"passive"``); ``mu_passive``/``mu_passive_std``/``count_passive`` are always
given. A passive estimate never changes the value of a cell an excitation measured.

**Skipped.** Records with ``valid: false`` (short, aborted, not excited enough) and records
without a GPS position are counted but not placed (:class:`MapStats`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from ..errors import InputError
from .grid import acc_add, acc_merge, acc_new, cell_key, finite

DEFAULT_CELL_M = 50.0


@dataclass
class MapStats:
    """What went into a map and what was left out."""

    files: int = 0
    recordings: int = 0
    summaries: int = 0
    maps: int = 0
    records: int = 0          # friction records seen (windows)
    used: int = 0             # placed in a cell
    used_passive: int = 0
    invalid: int = 0          # valid: false — counted, not placed
    no_position: int = 0      # valid, but no GPS position — counted, not placed
    bad: int = 0              # valid with a non-finite or non-positive μ or std
    merged_cells: int = 0     # cells read from input maps
    errors: list[str] = field(default_factory=list)

    def merge(self, o: "MapStats") -> None:
        for k in ("files", "recordings", "summaries", "maps", "records", "used", "used_passive",
                  "invalid", "no_position", "bad", "merged_cells"):
            setattr(self, k, getattr(self, k) + getattr(o, k))
        self.errors += o.errors

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def line(self) -> str:
        src = ", ".join(f"{n} {w}" for n, w in ((self.recordings, "recordings"),
                                                (self.summaries, "summaries"), (self.maps, "maps")) if n)
        return (f"{self.files} files ({src or 'none'}); {self.records} friction estimates: "
                f"{self.used} placed ({self.used - self.used_passive} active, {self.used_passive} "
                f"passive), skipped {self.invalid} invalid, {self.no_position} without position"
                + (f", {self.bad} with a bad μ/std" if self.bad else "")
                + (f"; {self.merged_cells} cells merged from maps" if self.merged_cells else "")
                + (f"; {len(self.errors)} files failed" if self.errors else ""))


@dataclass
class FrictionMap:
    """Cells keyed ``"i,j"`` with their accumulators; mergeable (:meth:`merge`)."""

    cell_m: float = DEFAULT_CELL_M
    cells: dict[str, dict[str, Any]] = field(default_factory=dict)
    stats: MapStats = field(default_factory=MapStats)       # what this run read and placed
    carried: MapStats = field(default_factory=MapStats)     # the input maps' own totals

    def cell(self, key: str) -> dict[str, Any]:
        """The cell ``key``, created empty when the map has none there."""
        c = self.cells.get(key)
        if c is None:
            c = self.cells[key] = {"active": acc_new(), "passive": acc_new(), "last_seen": None,
                                   "first_seen": None, "vehicles": {}}
        return c

    def add(self, rec: Mapping[str, Any], vehicle: str = "unknown") -> bool:
        """Place one ``estimates.friction`` record; False (and counted) when it is skipped."""
        st = self.stats
        st.records += 1
        if not rec.get("valid"):
            st.invalid += 1
            return False
        lat, lon = rec.get("gps_latitude"), rec.get("gps_longitude")
        if not (finite(lat) and finite(lon)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            st.no_position += 1
            return False
        mu, sd = rec.get("mu"), rec.get("mu_std")
        if not (finite(mu) and finite(sd) and mu > 0 and sd > 0):
            st.bad += 1
            return False
        passive = bool(rec.get("passive", False))
        c = self.cell(cell_key(float(lat), float(lon), self.cell_m))
        acc_add(c["passive" if passive else "active"], float(mu), float(sd))
        t = rec.get("t_end")
        if finite(t):
            c["last_seen"] = t if c["last_seen"] is None else max(c["last_seen"], t)
            c["first_seen"] = t if c["first_seen"] is None else min(c["first_seen"], t)
        c["vehicles"][vehicle] = c["vehicles"].get(vehicle, 0) + 1
        st.used += 1
        st.used_passive += passive
        return True

    def merge(self, other: "FrictionMap") -> "FrictionMap":
        """Add another map's cells (same ``cell_m``) into this one; returns self."""
        if not math.isclose(other.cell_m, self.cell_m, rel_tol=1e-12):
            raise InputError(f"cannot merge maps with different cell sizes: {self.cell_m:g} m and "
                             f"{other.cell_m:g} m")
        for key, oc in other.cells.items():
            c = self.cell(key)
            acc_merge(c["active"], oc["active"])
            acc_merge(c["passive"], oc["passive"])
            for k, f in (("last_seen", max), ("first_seen", min)):
                if oc[k] is not None:
                    c[k] = oc[k] if c[k] is None else f(c[k], oc[k])
            for v, n in oc["vehicles"].items():
                c["vehicles"][v] = c["vehicles"].get(v, 0) + n
        self.stats.merge(other.stats)
        self.carried.merge(other.carried)
        return self

    def totals(self) -> MapStats:
        """Everything in the map: this run's estimates and those of the maps merged into it."""
        t = MapStats()
        t.merge(self.stats)
        t.merge(self.carried)
        t.errors = []
        return t


def map_from_records(records: Iterable[Mapping], cell_m: float = DEFAULT_CELL_M,
                     vehicle: str = "unknown") -> FrictionMap:
    m = FrictionMap(cell_m)
    for r in records:
        m.add(r, vehicle)
    return m
