"""Friction map: μ by position from the friction estimates of many drives (Albinsson 2015, sec. 5.2).

Section 5.2 of the thesis proposes to collect the friction estimates that vehicles make along
their routes into a map, so that every vehicle knows the friction ahead of it from what the
others measured. This package aggregates the per-window records of the friction estimator
(``estimates.friction`` of a replay summary, :mod:`canest.estimators.friction`) into a grid of
cells and writes them as GeoJSON (RFC 7946: WGS 84 longitude/latitude, Polygon features).

- :mod:`.grid`     the global grid of about ``cell_m`` × ``cell_m`` metre cells keyed ``"i,j"``,
  and the inverse-variance accumulator of a cell (Birge-ratio inflated std)
- :mod:`.model`    :class:`FrictionMap` (place records, merge maps exactly, totals) and
  :class:`MapStats` (what went in, what was skipped); active and passive estimates apart
- :mod:`.geojson`  the file format: :func:`to_geojson`, :func:`from_geojson`, :func:`read_map`,
  :func:`write_map`
- :mod:`.jobs`     the inputs (recordings, replay summaries, maps), one job per file in this
  process, on a process pool or on a Dask cluster, the partial maps reduced by one pairwise tree
  (:func:`build_map`)
"""
from __future__ import annotations

from .geojson import FORMAT, FORMAT_VERSION, from_geojson, read_map, to_geojson, write_map
from .grid import EARTH_RADIUS_M, cell_key, cell_polygon
from .jobs import build_map, classify_input, partial_map, tree_reduce
from .model import DEFAULT_CELL_M, FrictionMap, MapStats, map_from_records

__all__ = ["FrictionMap", "MapStats", "cell_key", "cell_polygon", "map_from_records",
           "partial_map", "build_map", "read_map", "write_map", "to_geojson", "from_geojson",
           "classify_input", "tree_reduce", "EARTH_RADIUS_M", "DEFAULT_CELL_M", "FORMAT",
           "FORMAT_VERSION"]
