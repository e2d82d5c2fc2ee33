"""The grid of the friction map and the inverse-variance accumulator of a cell.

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
estimates (what one more drive through the cell would see around ``mu``). An accumulator keeps
the sums ``Σw``, ``Σwμ``, ``Σwμ²`` and ``n``, so merging them is exact.
"""
from __future__ import annotations

import math
from typing import Mapping, Optional

EARTH_RADIUS_M = 6371008.8


def finite(x) -> bool:
    """A real number (not a bool) that is finite."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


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
ACC_FIELDS = ("w", "wmu", "wmu2", "n")


def acc_new() -> dict[str, float]:
    return {k: 0.0 for k in ACC_FIELDS}


def acc_add(a: dict, mu: float, sd: float) -> None:
    w = 1.0 / (sd * sd)
    a["w"] += w
    a["wmu"] += w * mu
    a["wmu2"] += w * mu * mu
    a["n"] += 1


def acc_merge(a: dict, b: Mapping) -> None:
    for k in ACC_FIELDS:
        a[k] += float(b[k])


def acc_stats(a: Mapping) -> tuple[Optional[float], Optional[float], Optional[float]]:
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
