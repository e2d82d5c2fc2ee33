"""The friction map as a file: GeoJSON (RFC 7946: WGS 84 longitude/latitude, Polygon features).

One feature per cell, its properties the cell's statistics. The sums ``Σw``, ``Σwμ``, ``Σwμ²``
and ``n`` are kept in each feature's properties (``acc``), so merging maps is exact: a merged
map equals the map of all the estimates together (up to rounding). The collection's ``canest``
foreign member (RFC 7946 sec. 6.1) holds the format and its version, the grid, the vehicles and
the totals.
"""
from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Optional

from ..errors import InputError
from .grid import ACC_FIELDS, acc_merge, acc_stats, cell_polygon, finite
from .model import FrictionMap, MapStats

FORMAT = "canest-friction-map"
FORMAT_VERSION = 1


def _utc(t) -> Optional[str]:
    if not finite(t) or t < 1e8:     # a recording clock, not the UNIX epoch
        return None
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def feature(m: FrictionMap, key: str) -> dict[str, Any]:
    """The GeoJSON Feature of cell ``key``."""
    c = m.cells[key]
    mu_a, sd_a, sp_a = acc_stats(c["active"])
    mu_p, sd_p, sp_p = acc_stats(c["passive"])
    active = mu_a is not None
    props = {
        "cell": key,
        "mu": mu_a if active else mu_p,
        "mu_std": sd_a if active else sd_p,
        "mu_spread": sp_a if active else sp_p,
        "source": "active" if active else "passive",
        "count": int(c["active"]["n"] + c["passive"]["n"]),
        "count_active": int(c["active"]["n"]),
        "count_passive": int(c["passive"]["n"]),
        "mu_passive": mu_p,
        "mu_passive_std": sd_p,
        "last_seen": c["last_seen"],
        "last_seen_utc": _utc(c["last_seen"]),
        "first_seen": c["first_seen"],
        "vehicles": dict(sorted(c["vehicles"].items())),
        "vehicle_count": len(c["vehicles"]),
        # the sufficient statistics: a later merge adds these
        "acc": {"active": dict(c["active"]), "passive": dict(c["passive"])},
    }
    return {"type": "Feature", "id": key,
            "geometry": {"type": "Polygon", "coordinates": cell_polygon(key, m.cell_m)},
            "properties": props}


def to_geojson(m: FrictionMap) -> dict[str, Any]:
    """The map as a GeoJSON FeatureCollection, cells in row-then-column order."""
    keys = sorted(m.cells, key=lambda k: tuple(int(x) for x in k.split(",")))
    vehicles: dict[str, int] = {}
    for c in m.cells.values():
        for v, n in c["vehicles"].items():
            vehicles[v] = vehicles.get(v, 0) + n
    return {"type": "FeatureCollection",
            "features": [feature(m, k) for k in keys],
            # a foreign member (RFC 7946 sec. 6.1): what reads the map back needs the grid
            "canest": {"format": FORMAT, "version": FORMAT_VERSION, "cell_m": m.cell_m,
                       "grid": "latitude bands of cell_m metres, columns of cell_m metres "
                               "along each band's centre parallel; sphere R = 6371008.8 m",
                       "weighting": "inverse variance (record mu_std), Birge-ratio inflated",
                       "vehicles": dict(sorted(vehicles.items())),
                       "stats": {k: v for k, v in m.totals().as_dict().items()
                                 if k not in ("errors", "merged_cells")}}}


def from_geojson(obj: Mapping[str, Any], source: str = "map") -> FrictionMap:
    """The map a :func:`to_geojson` document holds; :class:`InputError` naming ``source`` when
    it is not one."""
    meta = obj.get("canest") if isinstance(obj, Mapping) else None
    if obj.get("type") != "FeatureCollection" or not isinstance(meta, Mapping) \
            or meta.get("format") != FORMAT:
        raise InputError(f"{source}: not a canest friction map (a GeoJSON FeatureCollection "
                         f"with a \"canest\" member of format {FORMAT!r})")
    if meta.get("version") != FORMAT_VERSION:
        raise InputError(f"{source}: friction map version {meta.get('version')!r}, expected "
                         f"{FORMAT_VERSION}")
    cell_m = meta.get("cell_m")
    if not (finite(cell_m) and cell_m > 0):
        raise InputError(f"{source}: bad cell_m {cell_m!r}")
    m = FrictionMap(float(cell_m))
    for n, f in enumerate(obj.get("features") or []):
        try:
            p = f["properties"]
            key = str(p["cell"])
            i, j = (int(x) for x in key.split(","))
            acc = p["acc"]
            c = m.cell(f"{i},{j}")
            for kind in ("active", "passive"):
                a = {k: float(acc[kind][k]) for k in ACC_FIELDS}
                if not all(math.isfinite(x) and x >= 0 for x in (a["w"], a["n"])):
                    raise ValueError("negative or non-finite weight")
                acc_merge(c[kind], a)
            c["last_seen"] = p.get("last_seen")
            c["first_seen"] = p.get("first_seen")
            c["vehicles"] = {str(v): int(k) for v, k in (p.get("vehicles") or {}).items()}
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"{source}: feature {n}: not a friction-map cell ({e})") from None
    m.stats.maps = 1
    m.stats.merged_cells = len(m.cells)
    for k, v in (meta.get("stats") or {}).items():
        if k in MapStats.__dataclass_fields__ and k not in ("errors", "merged_cells", "maps") \
                and isinstance(v, int) and v >= 0:
            setattr(m.carried, k, v)
    return m


# ---- files -------------------------------------------------------------------------------------
def load_json(path: Path) -> Any:
    """A JSON file (``.gz`` too); :class:`InputError` naming the file when it is none."""
    try:
        if path.name.lower().endswith(".gz"):
            import gzip
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                return json.loads(fh.read())
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, EOFError):
        raise InputError(f"{path}: not a UTF-8 text file") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None


def read_map(path) -> FrictionMap:
    p = Path(path)
    return from_geojson(load_json(p), str(p))


def write_map(m: FrictionMap, path) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(to_geojson(m), allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(p)
