"""The friction map (thesis sec. 5.2): grid geometry, inverse-variance cells, passive/invalid
handling, exact merges, GeoJSON validity, the CLI, and Dask giving the local result."""
import json
import math

import geojson
import numpy as np
import pytest

from canest.cli import main
from canest.friction_map import (FrictionMap, build_map, cell_key, cell_polygon, map_from_records,
                                 read_map, to_geojson, write_map)

from conftest import ROOT

LAT0, LON0 = 57.7089, 11.9746


def _haversine(lat1, lon1, lat2, lon2, R=6371008.8):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * R * math.asin(math.sqrt(a))


def _offset(lat, lon, north_m, east_m):
    return (lat + math.degrees(north_m / 6371008.8),
            lon + math.degrees(east_m / (6371008.8 * math.cos(math.radians(lat)))))


def _rec(lat, lon, mu, sd, valid=True, passive=False, t=1.7e9):
    return {"t_start": t - 5, "t_end": t, "axle": "front", "mu": mu, "mu_std": sd,
            "slip_stiffness": 2e5, "slip_stiffness_std": 1e4, "max_utilization": 0.8,
            "samples": 500, "valid": valid, "passive": passive,
            "gps_latitude": lat, "gps_longitude": lon}


def _summary(path, recs, config=None):
    path.write_text(json.dumps({"input": "x.log", "config": config, "estimates": {"friction": recs}}))
    return path


@pytest.mark.parametrize("lat", [0.0, 45.0, LAT0, -33.9, 70.0])
@pytest.mark.parametrize("cell_m", [10.0, 50.0])
def test_cells_are_cell_m_square_and_hold_their_points(lat, cell_m):
    rng = np.random.default_rng(1)
    for _ in range(20):
        la, lo = lat + rng.uniform(-0.01, 0.01), rng.uniform(-179, 179)
        key = cell_key(la, lo, cell_m)
        ring = cell_polygon(key, cell_m)[0]
        (w, s), (e, _), (_, n) = ring[0], ring[1], ring[2]
        assert w <= lo < e and s <= la < n
        # true metres on the sphere (a check independent of the grid's own formulas)
        assert _haversine(s, w, n, w) == pytest.approx(cell_m, rel=1e-6)
        assert _haversine((s + n) / 2, w, (s + n) / 2, e) == pytest.approx(cell_m, rel=1e-3)
        # the neighbours one cell north and east are other cells, one cell's move is one index
        i, j = map(int, key.split(","))
        la2, lo2 = _offset(la, lo, cell_m, 0.0)
        assert cell_key(la2, lo, cell_m).split(",")[0] == str(i + 1)
        assert cell_key(la, _offset(la, lo, 0.0, 1.001 * cell_m)[1], cell_m) != key


def test_cell_values_are_the_inverse_variance_mean_with_birge_inflation():
    rng = np.random.default_rng(2)
    # consistent estimates: std 1/√Σw, no inflation when the scatter matches the stds
    sd = rng.uniform(0.02, 0.08, 400)
    mu = 0.8 + sd * rng.standard_normal(400)
    pts = [_offset(LAT0, LON0, 5.0, 5.0)] * 400
    m = map_from_records([_rec(la, lo, a, b) for (la, lo), a, b in zip(pts, mu, sd)], 50.0)
    (f,) = to_geojson(m)["features"]
    w = 1 / sd ** 2
    assert f["properties"]["mu"] == pytest.approx(np.sum(w * mu) / np.sum(w), rel=1e-12)
    chi2 = np.sum(w * (mu - np.sum(w * mu) / np.sum(w)) ** 2) / 399
    assert f["properties"]["mu_std"] == pytest.approx(max(1, math.sqrt(chi2)) / math.sqrt(np.sum(w)), rel=1e-9)
    assert f["properties"]["mu_std"] < 1.2 / math.sqrt(np.sum(w))
    assert abs(f["properties"]["mu"] - 0.8) < 3 * f["properties"]["mu_std"]
    # two roads in one cell (0.3 and 1.0, each claiming ±0.02): the std grows with the scatter
    recs = [_rec(LAT0, LON0, 0.3, 0.02), _rec(LAT0, LON0, 1.0, 0.02)] * 5
    (f,) = to_geojson(map_from_records(recs))["features"]
    assert f["properties"]["mu"] == pytest.approx(0.65)
    # the mean's std from the scatter (0.35 around 0.65, ten estimates), not the claimed 0.02/√10
    assert f["properties"]["mu_std"] == pytest.approx(0.35 * math.sqrt(10 / 9) / math.sqrt(10))
    assert f["properties"]["mu_spread"] == pytest.approx(0.35 * math.sqrt(10 / 9))


def test_passive_invalid_and_unplaced_records():
    a = _offset(LAT0, LON0, 10, 10)
    b = _offset(LAT0, LON0, 500, 10)
    recs = [_rec(*a, 0.9, 0.05), _rec(*a, 0.5, 0.01, passive=True),     # active wins in cell a
            _rec(*b, 0.4, 0.05, passive=True, t=1.7e9 + 99),              # passive-only cell b
            _rec(*a, 0.2, 0.05, valid=False), _rec(None, None, 0.9, 0.05),
            dict(_rec(*a, 0.9, 0.05), gps_latitude=float("nan")), _rec(*a, float("nan"), 0.05)]
    m = map_from_records(recs, 50.0, vehicle="car1")
    st = m.stats
    assert (st.records, st.used, st.used_passive, st.invalid, st.no_position, st.bad) == (7, 3, 2, 1, 2, 1)
    feats = {f["properties"]["cell"]: f["properties"] for f in to_geojson(m)["features"]}
    pa, pb = feats[cell_key(*a, 50.0)], feats[cell_key(*b, 50.0)]
    assert pa["mu"] == pytest.approx(0.9) and pa["source"] == "active"
    assert (pa["count"], pa["count_active"], pa["count_passive"]) == (2, 1, 1)
    assert pa["mu_passive"] == pytest.approx(0.5)
    assert pb["source"] == "passive" and pb["mu"] == pytest.approx(0.4) and pb["count_active"] == 0
    assert pb["last_seen"] == pytest.approx(1.7e9 + 99) and pb["last_seen_utc"].endswith("Z")
    assert pa["vehicles"] == {"car1": 2}


def _random_records(rng, n, t0=1.7e9):
    out = []
    for k in range(n):
        la, lo = _offset(LAT0, LON0, rng.uniform(0, 400), rng.uniform(0, 400))
        out.append(_rec(la, lo, rng.uniform(0.2, 1.1), rng.uniform(0.02, 0.1),
                        valid=rng.random() > 0.1, passive=rng.random() < 0.2, t=t0 + k))
    return out


def test_geojson_is_valid_and_merge_equals_the_map_of_everything(tmp_path):
    rng = np.random.default_rng(3)
    ra, rb = _random_records(rng, 120), _random_records(rng, 80, t0=1.8e9)
    ma, mb = map_from_records(ra, 50.0, "a"), map_from_records(rb, 50.0, "b")
    write_map(ma, tmp_path / "a.geojson")
    write_map(mb, tmp_path / "b.geojson")
    text = (tmp_path / "a.geojson").read_text()
    gj = geojson.loads(text)
    assert gj.is_valid, gj.errors()
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == len(ma.cells) > 10
    for f in gj["features"]:
        assert f["geometry"]["type"] == "Polygon"
        ring = f["geometry"]["coordinates"][0]
        assert ring[0] == ring[-1] and len(ring) == 5
        area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:]))
        assert area2 > 0     # RFC 7946: exterior rings counter-clockwise
        p = f["properties"]
        for k in ("mu", "mu_std", "count", "count_active", "count_passive", "last_seen", "vehicles",
                  "source"):
            assert k in p
        assert p["count"] == p["count_active"] + p["count_passive"] == sum(p["vehicles"].values())
    merged = read_map(tmp_path / "a.geojson").merge(read_map(tmp_path / "b.geojson"))
    every = map_from_records(ra, 50.0, "a")
    for r in rb:
        every.add(r, "b")
    fa = {f["id"]: f["properties"] for f in to_geojson(merged)["features"]}
    fe = {f["id"]: f["properties"] for f in to_geojson(every)["features"]}
    assert fa.keys() == fe.keys()
    for k in fe:
        for q in ("mu", "mu_std", "mu_passive", "mu_passive_std"):
            assert (fa[k][q] is None) == (fe[k][q] is None)
            if fe[k][q] is not None:
                assert fa[k][q] == pytest.approx(fe[k][q], rel=1e-9, abs=1e-12)
        for q in ("count", "count_active", "count_passive", "last_seen", "vehicles"):
            assert fa[k][q] == fe[k][q]
    assert any(len(p["vehicles"]) == 2 for p in fa.values())
    assert to_geojson(merged)["canest"]["vehicles"] == {"a": sum(r["valid"] for r in ra),
                                                        "b": sum(r["valid"] for r in rb)}
    with pytest.raises(Exception, match="different cell sizes"):
        ma.merge(FrictionMap(25.0))


def test_cli_merges_summaries_and_maps_and_reports(tmp_path, capsys):
    rng = np.random.default_rng(4)
    s1 = _summary(tmp_path / "d1.summary.json", _random_records(rng, 30))
    s2 = _summary(tmp_path / "d2.summary.json", _random_records(rng, 30))
    assert main(["friction-map", str(s1), "--vehicle", "car1", "--out", str(tmp_path / "m1.geojson"),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "30 friction estimates" in err and "invalid" in err and "placed" in err
    assert main(["friction-map", str(s2), str(tmp_path / "m1.geojson"), "--vehicle", "car2",
                 "--out", str(tmp_path / "m.geojson"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "1 summaries, 1 maps" in err
    m = json.loads((tmp_path / "m.geojson").read_text())
    assert set(m["canest"]["vehicles"]) == {"car1", "car2"}
    # the file's stats are the totals of everything in it (this run and the merged map)
    assert sum(f["properties"]["count"] for f in m["features"]) == m["canest"]["stats"]["used"]
    assert m["canest"]["stats"]["records"] == 60 and m["canest"]["stats"]["summaries"] == 2
    # a map of another cell size, a non-JSON file, JSON that is no summary: errors, exit 1,
    # the good input still mapped
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    rc = main(["friction-map", str(s1), str(bad), str(other), str(tmp_path / "m1.geojson"),
               "--cell-m", "25", "--out", str(tmp_path / "x.geojson"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "bad.json: not JSON (line 1" in err and "other.json: not a canest replay summary" in err
    assert "m1.geojson: a map of 50 m cells" in err and "--cell-m 50" in err
    assert json.loads((tmp_path / "x.geojson").read_text())["canest"]["stats"]["summaries"] == 1
    # nothing readable: no map written (an existing one is not replaced by an empty map)
    assert main(["friction-map", str(bad), "--out", str(tmp_path / "m1.geojson"), "--no-progress"]) == 1
    assert "not written" in capsys.readouterr().err
    assert read_map(tmp_path / "m1.geojson").cells
    # a missing file, a bad cell size: exit 2
    assert main(["friction-map", str(tmp_path / "nope.json"), "--out", str(tmp_path / "y.geojson")]) == 2
    assert "nope.json: no such file" in capsys.readouterr().err
    assert main(["friction-map", str(s1), "--cell-m", "-5", "--out", str(tmp_path / "y.geojson")]) == 2
    assert "--cell-m" in capsys.readouterr().err
    # a recording without --config
    log = tmp_path / "drive.log"
    log.write_text("(1.0) can0 123#00\n")
    assert main(["friction-map", str(log), "--out", str(tmp_path / "z.geojson"), "--no-progress"]) == 1
    assert "needs --config" in capsys.readouterr().err


def test_cli_replays_a_simulated_excitation_drive(tmp_path, capsys):
    """A real recording through the replay pipeline: each valid window lands in the cell of its
    GPS position, and the cell's μ is near the simulator's truth."""
    log = ROOT / "recordings" / "excitation_dry.log.gz"
    truth = json.loads((ROOT / "recordings" / "excitation_dry.truth.json").read_text())
    out = tmp_path / "dry.geojson"
    assert main(["friction-map", str(log), "--config", str(ROOT / "config" / "demo-ev.toml"),
                 "--out", str(out), "--no-progress"]) == 0
    assert "1 recordings" in capsys.readouterr().err
    m = json.loads(out.read_text())
    st = m["canest"]["stats"]
    assert st["used"] >= 1 and st["used"] + st["invalid"] + st["no_position"] == st["records"]
    mu_t = np.mean([e["peak_friction_coeff"] for e in truth["excitations"]])
    for f in m["features"]:
        p = f["properties"]
        assert p["vehicles"] == {"demo-ev": p["count"]} and p["source"] == "active"
        assert abs(p["mu"] - mu_t) < max(0.15, 3 * p["mu_std"])
        (w, s), _, (e, n) = f["geometry"]["coordinates"][0][:3]
        # the drive starts at the simulator's GPS origin and goes north a few hundred metres
        assert _haversine(s, w, LAT0, LON0) < 2000


def test_process_pool_gives_the_local_result(tmp_path):
    rng = np.random.default_rng(6)
    paths = [str(_summary(tmp_path / f"p{k}.summary.json", _random_records(rng, 20, 1.7e9 + 50 * k)))
             for k in range(3)]
    assert to_geojson(build_map(paths, jobs=2)) == to_geojson(build_map(paths))


def test_a_bad_config_is_exit_2(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[vehicle]\nid = 3\n")
    s = _summary(tmp_path / "s.summary.json", [])
    assert main(["friction-map", str(s), "--config", str(cfg), "--out", str(tmp_path / "m.geojson")]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_dask_cluster_gives_the_local_result(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    rng = np.random.default_rng(5)
    paths = [str(_summary(tmp_path / f"s{k}.summary.json", _random_records(rng, 25, 1.7e9 + 100 * k)))
             for k in range(5)]
    write_map(map_from_records(_random_records(rng, 40), 50.0, "other"), tmp_path / "o.geojson")
    paths.append(str(tmp_path / "o.geojson"))
    paths.append(str(ROOT / "recordings" / "excitation_snow.log.gz"))
    cfg = str(ROOT / "config" / "demo-ev.toml")
    local = build_map(paths, config_path=cfg)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        seen = []
        dist = build_map(paths, config_path=cfg, client=client,
                         progress=lambda d, t, p: seen.append((d, t)))
        # and through an address, as --scheduler gives it
        by_addr = build_map(paths[:2], config_path=cfg, scheduler=cluster.scheduler_address)
    assert seen[-1] == (len(paths), len(paths))
    assert to_geojson(dist) == to_geojson(local)
    assert to_geojson(by_addr) == to_geojson(build_map(paths[:2], config_path=cfg))
    assert local.stats.recordings == 1 and local.stats.maps == 1 and local.stats.summaries == 5
