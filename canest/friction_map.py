"""Friction map: μ by position from the friction estimates of many drives (Albinsson 2015, sec. 5.2).

Section 5.2 of the thesis proposes to collect the friction estimates that vehicles make along
their routes into a map, so that every vehicle knows the friction ahead of it from what the
others measured. This module aggregates the per-window records of the friction estimator
(``estimates.friction`` of a replay summary, :mod:`canest.estimators.friction`) into a grid of
cells and writes them as GeoJSON (RFC 7946: WGS 84 longitude/latitude, Polygon features).

**Grid.** Cells are about ``cell_m`` × ``cell_m`` true metres on a spherical Earth
(``R = 6371008.8 m``, the IUGG mean radius): row ``i = ⌊R φ / cell_m⌋`` counts bands of
``cell_m`` metres along the meridian, and each band is cut into columns
``j = ⌊R λ cos φ_i / cell_m⌋`` along its centre parallel ``φ_i``. The key ``"i,j"`` is global —
it needs no local origin — so maps made by different vehicles, machines or days merge cell by
cell when their ``cell_m`` agrees (a Web-Mercator grid would be global too, but its cells shrink
to ``cell_m cos φ`` true metres: 27 m instead of 50 m at Gothenburg's latitude).

**Per cell** (inverse-variance weighting, ``w = 1/σ²`` with the record's ``mu_std``, which
already holds the model and sensor-scale error, not only the noise)::

    μ = Σ w μₖ / Σ w,   σ = max(1, √(χ²/(n − 1))) / √Σw,   χ² = Σ w (μₖ − μ)²

The factor on σ is the Birge ratio: when the estimates scatter more than their stds say (the
road changed between drives, or two vehicles' scale errors differ), the cell's std grows with
the scatter instead of shrinking as 1/√n. ``mu_spread`` is the weighted std of the single
estimates (what one more drive through the cell would see around ``mu``). The sums ``Σw``, ``Σwμ``, ``Σwμ²`` are kept in each
feature's properties, so merging maps is exact: a merged map equals the map of all the
estimates together (up to rounding).

**Passive estimates** (``passive: true``: ordinary driving that happened to use the tyre
enough) are accumulated apart from the active excitations. A cell's ``mu``/``mu_std`` come from
its active estimates when it has any, else from its passive ones, and ``source`` says which
(``"active"`` or ``"passive"``); ``mu_passive``/``mu_passive_std``/``count_passive`` are always
given. A passive estimate never changes the value of a cell an excitation measured.

**Skipped.** Records with ``valid: false`` (short, aborted, not excited enough) and records
without a GPS position are counted but not placed (:class:`MapStats`).

Per-recording work (a replay through the estimator chain) runs in this process, on a process
pool, or on a Dask distributed cluster (:func:`build_map` with ``scheduler=``); partial maps are
reduced by the same pairwise tree in every case, so the result does not depend on where it ran.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence

from .errors import CanestError, InputError

__all__ = ["FrictionMap", "MapStats", "cell_key", "cell_polygon", "map_from_records",
           "partial_map", "build_map", "read_map", "write_map", "classify_input", "EARTH_RADIUS_M"]

EARTH_RADIUS_M = 6371008.8
FORMAT = "canest-friction-map"
FORMAT_VERSION = 1
DEFAULT_CELL_M = 50.0
RECORDING_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".db", ".mf4", ".mdf", ".trc", ".mcap")


# ---- the grid ------------------------------------------------------------------------------------
def _row(lat: float, cell_m: float) -> int:
    return math.floor(EARTH_RADIUS_M * math.radians(lat) / cell_m)


def _row_lat(i: int, cell_m: float) -> tuple[float, float, float]:
    """(south, centre, north) latitude of row i, degrees."""
    s = math.degrees(i * cell_m / EARTH_RADIUS_M)
    n = math.degrees((i + 1) * cell_m / EARTH_RADIUS_M)
    return s, 0.5 * (s + n), n


def _col_width_deg(i: int, cell_m: float) -> float:
    c = math.cos(math.radians(_row_lat(i, cell_m)[1]))
    return math.degrees(cell_m / (EARTH_RADIUS_M * max(c, 1e-6)))


def cell_key(lat: float, lon: float, cell_m: float) -> str:
    """The grid cell ``"i,j"`` holding (lat, lon) in degrees."""
    i = _row(lat, cell_m)
    j = math.floor(lon / _col_width_deg(i, cell_m))
    return f"{i},{j}"


def cell_polygon(key: str, cell_m: float) -> list[list[list[float]]]:
    """GeoJSON Polygon coordinates of a cell: one closed counter-clockwise [lon, lat] ring."""
    i, j = (int(x) for x in key.split(","))
    s, _c, n = _row_lat(i, cell_m)
    wd = _col_width_deg(i, cell_m)
    w, e = j * wd, (j + 1) * wd
    return [[[w, s], [e, s], [e, n], [w, n], [w, s]]]


# ---- accumulation --------------------------------------------------------------------------------
_ACC = ("w", "wmu", "wmu2", "n")


def _acc() -> dict[str, float]:
    return {k: 0.0 for k in _ACC}


def _acc_add(a: dict, mu: float, sd: float) -> None:
    w = 1.0 / (sd * sd)
    a["w"] += w
    a["wmu"] += w * mu
    a["wmu2"] += w * mu * mu
    a["n"] += 1


def _acc_merge(a: dict, b: Mapping) -> None:
    for k in _ACC:
        a[k] += float(b[k])


def _acc_stats(a: Mapping) -> tuple[Optional[float], Optional[float], Optional[float]]:
    """(μ, σ, spread) of one accumulator: σ the std of the weighted mean, inflated by the Birge
    ratio when n > 1; spread the weighted std of the single estimates (None for n < 2)."""
    if a["n"] <= 0 or a["w"] <= 0:
        return None, None, None
    mu = a["wmu"] / a["w"]
    sd = 1.0 / math.sqrt(a["w"])
    spread = None
    if a["n"] > 1:
        chi2 = max(a["wmu2"] - a["wmu"] * a["wmu"] / a["w"], 0.0)
        sd *= max(1.0, math.sqrt(chi2 / (a["n"] - 1)))
        spread = math.sqrt(chi2 / a["w"] * a["n"] / (a["n"] - 1))
    return mu, sd, spread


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

    def _cell(self, key: str) -> dict[str, Any]:
        c = self.cells.get(key)
        if c is None:
            c = self.cells[key] = {"active": _acc(), "passive": _acc(), "last_seen": None,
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
        if not (_finite(lat) and _finite(lon)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            st.no_position += 1
            return False
        mu, sd = rec.get("mu"), rec.get("mu_std")
        if not (_finite(mu) and _finite(sd) and mu > 0 and sd > 0):
            st.bad += 1
            return False
        passive = bool(rec.get("passive", False))
        c = self._cell(cell_key(float(lat), float(lon), self.cell_m))
        _acc_add(c["passive" if passive else "active"], float(mu), float(sd))
        t = rec.get("t_end")
        if _finite(t):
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
            c = self._cell(key)
            _acc_merge(c["active"], oc["active"])
            _acc_merge(c["passive"], oc["passive"])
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

    # ---- GeoJSON ----------------------------------------------------------------------------------
    def feature(self, key: str) -> dict[str, Any]:
        c = self.cells[key]
        mu_a, sd_a, sp_a = _acc_stats(c["active"])
        mu_p, sd_p, sp_p = _acc_stats(c["passive"])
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
                "geometry": {"type": "Polygon", "coordinates": cell_polygon(key, self.cell_m)},
                "properties": props}

    def to_geojson(self) -> dict[str, Any]:
        keys = sorted(self.cells, key=lambda k: tuple(int(x) for x in k.split(",")))
        vehicles: dict[str, int] = {}
        for c in self.cells.values():
            for v, n in c["vehicles"].items():
                vehicles[v] = vehicles.get(v, 0) + n
        return {"type": "FeatureCollection",
                "features": [self.feature(k) for k in keys],
                # a foreign member (RFC 7946 sec. 6.1): what reads the map back needs the grid
                "canest": {"format": FORMAT, "version": FORMAT_VERSION, "cell_m": self.cell_m,
                           "grid": "latitude bands of cell_m metres, columns of cell_m metres "
                                   "along each band's centre parallel; sphere R = 6371008.8 m",
                           "weighting": "inverse variance (record mu_std), Birge-ratio inflated",
                           "vehicles": dict(sorted(vehicles.items())),
                           "stats": {k: v for k, v in self.totals().as_dict().items()
                                     if k not in ("errors", "merged_cells")}}}

    @classmethod
    def from_geojson(cls, obj: Mapping[str, Any], source: str = "map") -> "FrictionMap":
        meta = obj.get("canest") if isinstance(obj, Mapping) else None
        if obj.get("type") != "FeatureCollection" or not isinstance(meta, Mapping) \
                or meta.get("format") != FORMAT:
            raise InputError(f"{source}: not a canest friction map (a GeoJSON FeatureCollection "
                             f"with a \"canest\" member of format {FORMAT!r})")
        if meta.get("version") != FORMAT_VERSION:
            raise InputError(f"{source}: friction map version {meta.get('version')!r}, expected "
                             f"{FORMAT_VERSION}")
        cell_m = meta.get("cell_m")
        if not (_finite(cell_m) and cell_m > 0):
            raise InputError(f"{source}: bad cell_m {cell_m!r}")
        m = cls(float(cell_m))
        for n, f in enumerate(obj.get("features") or []):
            try:
                p = f["properties"]
                key = str(p["cell"])
                i, j = (int(x) for x in key.split(","))
                acc = p["acc"]
                c = m._cell(f"{i},{j}")
                for kind in ("active", "passive"):
                    a = {k: float(acc[kind][k]) for k in _ACC}
                    if not all(math.isfinite(x) and x >= 0 for x in (a["w"], a["n"])):
                        raise ValueError("negative or non-finite weight")
                    _acc_merge(c[kind], a)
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


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _utc(t) -> Optional[str]:
    if not _finite(t) or t < 1e8:     # a recording clock, not the UNIX epoch
        return None
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def map_from_records(records: Iterable[Mapping], cell_m: float = DEFAULT_CELL_M,
                     vehicle: str = "unknown") -> FrictionMap:
    m = FrictionMap(cell_m)
    for r in records:
        m.add(r, vehicle)
    return m


# ---- inputs ----------------------------------------------------------------------------------
def classify_input(path: Path) -> str:
    """``"map"``, ``"summary"`` or ``"recording"`` from the file name (JSON content decides
    between map and summary)."""
    name = path.name.lower()
    if name.endswith(".gz"):
        name = name[:-3]
    if name.endswith(".geojson"):
        return "map"
    if name.endswith(".json"):
        return "summary"
    return "recording"


def _load_json(path: Path) -> Any:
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


def _summary_records(obj: Any, path: Path) -> list:
    if not isinstance(obj, Mapping) or not isinstance(obj.get("estimates"), Mapping):
        raise InputError(f"{path}: not a canest replay summary (no \"estimates\" object) "
                         f"nor a friction map")
    recs = obj["estimates"].get("friction", [])
    if not isinstance(recs, list) or not all(isinstance(r, Mapping) for r in recs):
        raise InputError(f"{path}: estimates.friction is not a list of records")
    return recs


def partial_map(path: str, config_path: Optional[str] = None, cell_m: float = DEFAULT_CELL_M,
                vehicle: Optional[str] = None, tick_hz: Optional[float] = None) -> FrictionMap:
    """The map of one input file: a recording (replayed through the estimator chain with the
    config), a replay summary JSON, or a friction map GeoJSON. Runs on a Dask worker as it runs
    here (paths must be readable there). Raises :class:`InputError` for a bad file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    kind = classify_input(p)
    if kind == "map" or kind == "summary":
        obj = _load_json(p)
        if isinstance(obj, Mapping) and obj.get("type") == "FeatureCollection":
            m = FrictionMap.from_geojson(obj, str(p))
            if not math.isclose(m.cell_m, cell_m, rel_tol=1e-12):
                raise InputError(f"{p}: a map of {m.cell_m:g} m cells, this map has {cell_m:g} m "
                                 f"(give --cell-m {m.cell_m:g})")
            m.stats.files = 1
            return m
        if kind == "map":
            raise InputError(f"{p}: not a GeoJSON FeatureCollection")
        recs = _summary_records(obj, p)
        vid = vehicle or _vehicle_of(config_path) or _vehicle_of(obj.get("config"), quiet=True) \
            or "unknown"
        m = map_from_records(recs, cell_m, vid)
        m.stats.summaries = 1
    else:
        if not config_path:
            raise InputError(f"{p}: a recording needs --config (to decode and run the estimators)")
        from .config import load_config
        from .pipeline import DEFAULT_TICK_HZ, replay
        loaded = load_config(config_path)
        try:
            res = replay(p, loaded, tick_hz=tick_hz or DEFAULT_TICK_HZ)
        except CanestError:
            raise
        except (OSError, ValueError, EOFError) as e:
            raise InputError(f"{p}: cannot replay: {e}") from None
        recs = res.summary["estimates"].get("friction", [])
        m = map_from_records(recs, cell_m, vehicle or loaded.vehicle.id)
        m.stats.recordings = 1
    m.stats.files = 1
    return m


def _vehicle_of(config_path, quiet: bool = False) -> Optional[str]:
    if not config_path:
        return None
    from .config import load_config
    try:
        return load_config(config_path).vehicle.id
    except (CanestError, OSError):
        if quiet:
            return None
        raise


def _safe_partial(path: str, config_path, cell_m, vehicle, tick_hz) -> FrictionMap:
    """:func:`partial_map` that returns a failed file as an empty map with its error recorded
    (one bad file among many does not stop the others)."""
    try:
        return partial_map(path, config_path, cell_m, vehicle, tick_hz)
    except CanestError as e:
        m = FrictionMap(cell_m)
        m.stats.errors.append(str(e))
        return m
    except Exception as e:  # noqa: BLE001 - a config or decoder error of this file only
        m = FrictionMap(cell_m)
        m.stats.errors.append(f"{path}: {type(e).__name__}: {e}")
        return m


def merge_two(a: FrictionMap, b: FrictionMap) -> FrictionMap:
    """A new map holding both (inputs unchanged: safe on a Dask cluster)."""
    out = FrictionMap(a.cell_m)
    out.merge(a)
    out.merge(b)
    return out


def tree_reduce(items: Sequence, merge: Callable):
    """Pairwise reduction in a fixed order: ((0,1),(2,3)),… — the same tree locally and on Dask,
    so both give bit-identical sums."""
    items = list(items)
    if not items:
        raise ValueError("nothing to reduce")
    while len(items) > 1:
        nxt = [merge(items[k], items[k + 1]) for k in range(0, len(items) - 1, 2)]
        if len(items) % 2:
            nxt.append(items[-1])
        items = nxt
    return items[0]


def build_map(paths: Sequence[str], config_path: Optional[str] = None,
              cell_m: float = DEFAULT_CELL_M, vehicle: Optional[str] = None,
              scheduler: Optional[str] = None, jobs: int = 1, tick_hz: Optional[float] = None,
              progress: Optional[Callable[[int, int, str], None]] = None,
              client: Any = None) -> FrictionMap:
    """The map of many inputs. ``scheduler`` (an address) or ``client`` (a
    ``dask.distributed.Client``): the per-file work and the pairwise merges run on that Dask
    cluster; else in this process (``jobs > 1``: a process pool). ``progress(done, total, path)``
    is called as files finish. Failed files are in ``stats.errors``."""
    if not (_finite(cell_m) and cell_m > 0):
        raise InputError(f"--cell-m must be a positive number of metres, got {cell_m!r}")
    paths = [str(p) for p in paths]
    if not paths:
        raise InputError("no input files")
    args = [(p, config_path, cell_m, vehicle, tick_hz) for p in paths]
    total = len(paths)
    if scheduler is not None or client is not None:
        return _build_dask(args, scheduler, client, progress)
    parts: list[Optional[FrictionMap]] = [None] * total
    if jobs > 1 and total > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        import multiprocessing as mp
        with ProcessPoolExecutor(min(jobs, total), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_safe_partial, *a): k for k, a in enumerate(args)}
            for done, f in enumerate(as_completed(futs), 1):
                k = futs[f]
                parts[k] = f.result()
                if progress:
                    progress(done, total, paths[k])
    else:
        for k, a in enumerate(args):
            parts[k] = _safe_partial(*a)
            if progress:
                progress(k + 1, total, paths[k])
    return tree_reduce(parts, merge_two)


def _build_dask(args, scheduler, client, progress) -> FrictionMap:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'canest[map]'") from None
    own = client is None
    if own:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"cannot connect to the Dask scheduler {scheduler}: {e}") from None
    try:
        futs = [client.submit(_safe_partial, *a, pure=False) for a in args]
        if progress:
            index = {f.key: k for k, f in enumerate(futs)}
            for done, f in enumerate(as_completed(futs), 1):
                progress(done, len(futs), args[index[f.key]][0])
        # the cell reduction on the cluster: pairwise merges of the partial maps
        root = tree_reduce(futs, lambda a, b: client.submit(merge_two, a, b, pure=False))
        return root.result()
    finally:
        if own:
            client.close()


# ---- files -------------------------------------------------------------------------------------
def read_map(path) -> FrictionMap:
    p = Path(path)
    return FrictionMap.from_geojson(_load_json(p), str(p))


def write_map(m: FrictionMap, path) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(m.to_geojson(), allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(p)
