"""MCAP for Foxglove, with no setup: a replayed MCAP read back with the ``mcap`` library has every
message valid against its channel's JSON schema (``jsonschema``), every schema one Foxglove turns
into plottable fields (the estimates' ``estimates.<key>.value`` and the signals as numbers), the
well-known channels (``/gps`` as ``foxglove.LocationFix`` for the Map panel, ``/log`` as
``foxglove.Log``) with Foxglove's published schemas, and ``/roles`` once per file — in replay,
``replay --realtime`` and the daemon's writer process (every rotated file, with and without the
signals)."""
from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from canest.config import load_config
from canest.daemon.writer import LogRotator, ProcessSink
from canest.decode import Decoder
from canest.io.gps import LocationFixes
from canest.io.mcap import McapSink
from canest.io.mcap_schemas import foxglove_schema
from canest.pipeline import replay, replay_realtime

from daemon_helpers import ROOT, recorded_frames, write_demo_config

DATA = Path(__file__).parent / "data" / "foxglove"
WELL_KNOWN = ("foxglove.LocationFix", "foxglove.Log")


def foxglove_fields(schema: dict, prefix: str = "") -> dict:
    """The field paths Foxglove makes of a JSON schema, with their types; raises where Foxglove
    refuses the schema. The rules of Foxglove's reader (``parseJsonSchema`` of
    ``@foxglove/mcap-support``): every object has ``properties``; every field is an enum of
    numbers (``oneOf`` of ``const``) or has one ``type`` of boolean, string, number, integer,
    object or array (of one of those); ``null`` and type lists are refused."""
    where = prefix or "<root>"
    if schema.get("type") != "object":
        raise ValueError(f'{where}: expected "type": "object", got {schema.get("type")!r}')
    props = schema.get("properties")
    if not isinstance(props, dict):
        raise ValueError(f"{where}: an object without properties")
    out = {}
    for name, fs in props.items():
        path = f"{prefix}.{name}" if prefix else name
        if isinstance(fs.get("oneOf"), list):
            if not all(type(a.get("const")) in (int, float) for a in fs["oneOf"]):
                raise ValueError(f"{path}: oneOf alternatives must have number values")
            out[path] = "uint32"
            continue
        t = fs.get("type")
        if t == "boolean":
            out[path] = "bool"
        elif t == "string":
            if fs.get("contentEncoding") not in (None, "base64"):
                raise ValueError(f"{path}: unsupported contentEncoding")
            out[path] = "string" if fs.get("contentEncoding") is None else "uint8[]"
        elif t in ("number", "integer"):
            out[path] = "float64"
        elif t == "object":
            out.update(foxglove_fields(fs, path))
        elif t == "array":
            items = fs["items"]
            it = items.get("type")
            if it == "object":
                out.update(foxglove_fields(items, path + "[]"))
            elif it in ("boolean", "string", "number", "integer"):
                out[path] = {"boolean": "bool", "string": "string"}.get(it, "float64") + "[]"
            else:
                raise ValueError(f"{path}: unsupported array item type {it!r}")
        else:
            raise ValueError(f"{path}: unsupported type {t!r}")
    return out


def read_mcap(path) -> list[tuple]:
    """(schema name, schema JSON, topic, log time ns, message JSON) of every message, read with
    the mcap library (the summary and the chunk indexes: a finished, valid file)."""
    out = []
    with open(path, "rb") as f:
        for schema, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json"
            out.append((schema.name, json.loads(schema.data), ch.topic, msg.log_time, json.loads(msg.data)))
    return out


def _nullable_estimates(schema: dict) -> dict:
    """The schema as a validator reads canest's estimates: their value, std and t_updated are
    declared ``number`` (the one type Foxglove's reader takes) and written null when not finite."""
    est = schema.get("properties", {}).get("estimates")
    if not schema.get("title", "").startswith("canest.Estimates.") or est is None:
        return schema
    out = json.loads(json.dumps(schema))
    for e in list(out["properties"]["estimates"]["properties"].values()) + \
            [out["properties"]["estimates"]["additionalProperties"]]:
        for k in ("value", "std", "t_updated"):
            e["properties"][k] = {"type": ["number", "null"]}
    return out


def check_schemas_and_messages(recs) -> dict:
    """Every message valid against its schema, every schema readable by Foxglove, one schema per
    name; returns {topic: Foxglove's fields}."""
    by_name, fields, validators = {}, {}, {}
    for name, sj, topic, log_ns, d in recs:
        assert by_name.setdefault(name, sj) == sj, f"two schemas named {name} (Foxglove keeps one)"
        if topic not in fields:
            jsonschema.Draft202012Validator.check_schema(sj)
            validators[topic] = jsonschema.Draft202012Validator(_nullable_estimates(sj))
            fields[topic] = foxglove_fields(sj)
        errs = list(validators[topic].iter_errors(d))
        assert not errs, f"{topic}: {errs[0].message} in {d}"
        ts = d["timestamp"]
        assert log_ns == ts["sec"] * 1_000_000_000 + ts["nsec"]
        if "t" in d:
            assert log_ns == round(d["t"] * 1e9)
    return fields


def test_foxglove_rules_refuse_what_foxglove_refuses():
    """The checker fails where Foxglove's reader throws (nullable types, key-value objects)."""
    with pytest.raises(ValueError, match="unsupported type"):
        foxglove_fields({"type": "object", "properties": {"v": {"type": ["number", "null"]}}})
    with pytest.raises(ValueError, match="without properties"):
        foxglove_fields({"type": "object", "properties": {
            "estimates": {"type": "object", "additionalProperties": {"type": "number"}}}})
    assert foxglove_fields(foxglove_schema("foxglove.LocationFix"))["latitude"] == "float64"


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """The first 4500 frames (6 s, 6 GNSS fixes) of a shipped drive, replayed into an MCAP."""
    tmp = tmp_path_factory.mktemp("fox")
    rec = tmp / "drive.log"
    with gzip.open(ROOT / "recordings" / "excitation_dry.log.gz", "rt") as f:
        rec.write_text("".join(next(f) for _ in range(4500)))
    loaded = load_config(write_demo_config(tmp))
    out = tmp / "drive.mcap"
    res = replay(rec, loaded, out_mcap=out)
    return dict(loaded=loaded, rec=rec, mcap=out, recs=read_mcap(out), summary=res.summary, tmp=tmp)


def test_replayed_mcap_is_valid_and_plottable(replayed):
    recs = replayed["recs"]
    fields = check_schemas_and_messages(recs)
    est_topics = {topic for _n, _s, topic, _t, _d in recs if topic.startswith("/estimates/")}
    assert len(est_topics) >= 5
    n_values = 0
    for _n, _s, topic, _t, d in recs:
        f = fields[topic]
        if topic.startswith("/estimates/"):
            for key, e in d["estimates"].items():
                # the contract's keys, plottable by their message paths
                assert f[f"estimates.{key}.value"] == f[f"estimates.{key}.std"] == "float64"
                assert f[f"estimates.{key}.valid"] == "bool" and isinstance(e["valid"], bool)
                assert f[f"estimates.{key}.t_updated"] == "float64"
                assert set(e) == {"value", "std", "valid", "t_updated"}, e
                n_values += e["value"] is not None
            assert f["t"] == "float64"
        elif topic.startswith("/signals/"):
            assert d["signals"] and all(f[f"signals.{k}"] == "float64" for k in d["signals"])
    assert n_values > 1000
    mass = [d["estimates"]["mass_kg"] for _n, _s, topic, _t, d in recs if topic == "/estimates/inertial"]
    assert mass and all(math.isfinite(e["value"]) for e in mass if e["value"] is not None)


def test_well_known_schemas_are_foxglove_published_definitions(replayed):
    """The schemas written equal Foxglove's published JSON schemas (tests/data/foxglove/)."""
    path = replayed["tmp"] / "events.mcap"
    with McapSink(path) as sink:
        sink.log(1.5, "warning", "an event", name="test", file="x.log", line=3)
        sink.write_location_fix(1.5, 57.7, 11.9, 30.0)
    recs = read_mcap(path)
    check_schemas_and_messages(recs)
    written = {n: s for n, s, *_ in replayed["recs"] + recs}
    assert recs[0][4]["level"] == 3 and recs[1][4]["altitude"] == 30.0
    for name in WELL_KNOWN:
        published = json.loads((DATA / f"{name.split('.')[1]}.json").read_text())
        assert written[name] == published == foxglove_schema(name)


_PB_SCALAR = {1: "number", 2: "number", 9: "string", 8: "boolean", 13: "integer", 7: "integer",
              3: "integer", 4: "integer", 5: "integer"}


@pytest.mark.parametrize("name", WELL_KNOWN)
def test_well_known_schemas_agree_with_foxglove_protobuf_definitions(name):
    """Field by field as the foxglove-schemas-protobuf package defines the same schema: names,
    scalar and repeated types, enums with their values, times and nested messages."""
    import importlib
    short = name.split(".")[1]
    desc = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short).DESCRIPTOR
    assert desc.full_name == name
    props = foxglove_schema(name)["properties"]
    for fd in desc.fields:
        p = props[fd.name]
        repeated = fd.label == fd.LABEL_REPEATED if hasattr(fd, "label") else fd.is_repeated
        if repeated:
            assert p["type"] == "array"
            p = p["items"]
        if fd.enum_type is not None:
            assert sorted(a["const"] for a in p["oneOf"]) == sorted(v.number for v in fd.enum_type.values)
        elif fd.message_type is not None and fd.message_type.full_name == "google.protobuf.Timestamp":
            assert p["type"] == "object" and set(p["properties"]) == {"sec", "nsec"}
        elif fd.message_type is not None:
            assert p["type"] == "object" and set(p["properties"]) == {f.name for f in fd.message_type.fields}
        else:
            assert p["type"] == _PB_SCALAR[fd.type], fd.name
    assert set(foxglove_schema(name)["required"]) <= {fd.name for fd in desc.fields}


def _gps_signals(recs):
    return [(t, d["signals"]) for _n, _s, topic, t, d in recs
            if topic == "/signals/GPS_POSITION" and d["valid"]]


def test_gps_fixes_for_the_map(replayed):
    recs = replayed["recs"]
    fixes = [(t, d) for _n, _s, topic, t, d in recs if topic == "/gps"]
    pos = _gps_signals(recs)
    assert len(fixes) == len(pos) >= 5
    for (t, fx), (t2, sig) in zip(fixes, pos):
        assert t == t2 and fx["frame_id"] == "gps"
        assert fx["latitude"] == pytest.approx(sig["GPS_LATITUDE"], abs=1e-9)
        assert fx["longitude"] == pytest.approx(sig["GPS_LONGITUDE"], abs=1e-9)
        assert abs(fx["latitude"] - 57.7089) < 0.05 and abs(fx["longitude"] - 11.9746) < 0.05
        assert fx["altitude"] == 0.0 and fx["position_covariance_type"] == 0
        assert fx["position_covariance"] == [0.0] * 9


def test_roles_once_per_file_at_its_first_frame(replayed):
    recs, loaded = replayed["recs"], replayed["loaded"]
    roles = [(t, d) for _n, _s, topic, t, d in recs if topic == "/roles"]
    assert len(roles) == 1
    t, d = roles[0]
    assert t == min(t2 for _n, _s, topic, t2, _d in recs if topic == "/can/frame_batches")
    assert set(d["roles"]) == set(loaded.roles)
    b = loaded.roles["wheel_speed_fl"]
    assert d["roles"]["wheel_speed_fl"] == {
        "signal": f"{b.message}.{b.signal}", "channel": "", "unit": b.unit, "si_unit": "rad/s",
        "factor": b.factor, "per_wheel_radius": b.per_radius, "scale": 1.0, "offset": 0.0}
    assert d["roles"]["gps_latitude"]["signal"] == "GPS_POSITION.GPS_LATITUDE"


def _altitude_config(tmp: Path) -> Path:
    """The demo config with a gps_altitude role on another message than the position (a stand-in
    signal: the number of satellites, read as metres)."""
    cfg = write_demo_config(tmp)
    body = cfg.read_text().replace(
        'gps_speed = { signal = "GPS_VELOCITY.GPS_SPEED", unit = "m/s" }',
        'gps_speed = { signal = "GPS_VELOCITY.GPS_SPEED", unit = "m/s" }\n'
        'gps_altitude = { signal = "GPS_VELOCITY.GPS_NUM_SATS", unit = "m" }', 1)
    assert "gps_altitude" in body
    p = tmp / "alt.toml"
    p.write_text(body)
    return p


def test_realtime_replay_gives_the_same_fixes_and_altitude_from_another_message(replayed):
    """The per-frame path (replay --realtime) and the batched replay make the same fixes; an
    altitude mapped to another message is its latest value at or before the fix."""
    tmp = replayed["tmp"]
    loaded = load_config(_altitude_config(tmp))
    a, b = tmp / "batched.mcap", tmp / "realtime.mcap"
    replay(replayed["rec"], loaded, out_mcap=a, estimators=[])
    replay_realtime(replayed["rec"], loaded, out_mcap=b, estimators=[], speed=1e6)
    ra, rb = read_mcap(a), read_mcap(b)
    check_schemas_and_messages(ra)
    check_schemas_and_messages(rb)
    fa = [(t, d) for _n, _s, topic, t, d in ra if topic == "/gps"]
    fb = [(t, d) for _n, _s, topic, t, d in rb if topic == "/gps"]
    assert fa == fb and len(fa) >= 5
    speeds = [(t, d["signals"]["GPS_NUM_SATS"]) for _n, _s, topic, t, d in ra
              if topic == "/signals/GPS_VELOCITY" and d["valid"]]
    for t, fx in fa:
        before = [v for t2, v in speeds if t2 <= t and t - t2 <= 2e9]
        assert fx["altitude"] == (pytest.approx(before[-1]) if before else 0.0)
    assert any(fx["altitude"] > 0 for _t, fx in fa)
    assert sum(1 for _n, _s, topic, *_x in rb if topic == "/roles") == 1


@pytest.mark.parametrize("signals", [True, False], ids=["signals", "no-signals"])
@pytest.mark.parametrize("shipment", [None, 20], ids=["batched", "small-shipments-per-frame"])
def test_daemon_writer_every_rotated_file_has_roles_and_gps(tmp_path, signals, shipment):
    """The daemon's writer process: each file it opens starts with /roles; the GNSS frames give
    the fixes the live per-frame decode gives, with or without the signals, over the rotation."""
    loaded = load_config(write_demo_config(tmp_path))
    frames = recorded_frames(5000)
    rot = LogRotator(tmp_path / "logs", min_free_mb=0)
    sink = ProcessSink(rot, Decoder.from_config(loaded), roles=loaded.roles, signals=signals)
    live, fixes, expect = Decoder.from_config(loaded), LocationFixes.from_roles(loaded.roles), []
    for k, fr in enumerate(frames):
        sink.write_frame(fr)
        df = live.decode_frame(fr)
        fix = fixes.from_frame(df) if df is not None else None
        if fix is not None:
            expect.append(fix)
        if shipment and k % shipment == shipment - 1:
            sink.ship()
        if k == 2500:
            sink.rotate("test")
    sink.close(timeout=10.0)
    files = rot.files()
    assert len(files) == 2
    got = []
    for f in files:
        recs = read_mcap(f)
        check_schemas_and_messages(recs)
        assert recs[0][2] == "/roles" and sum(1 for r in recs if r[2] == "/roles") == 1
        assert set(recs[0][4]["roles"]) == set(loaded.roles)
        got += [(d["latitude"], d["longitude"], t) for _n, _s, topic, t, d in recs if topic == "/gps"]
        assert any(r[2].startswith("/signals/") for r in recs) == signals
    assert len(expect) >= 5
    assert got == [(lat, lon, round(t * 1e9)) for t, lat, lon, _alt in expect]


def test_simulator_mcap_is_readable_by_foxglove(tmp_path):
    """`canest simulate --out x.mcap`: the frames, the /truth rows and /truth/meta all have
    schemas Foxglove's reader takes, and every message is valid against its schema (a truth value
    that is not finite is null)."""
    from canest.cli import main

    out = tmp_path / "sim.mcap"
    assert main(["simulate", "-s", "braking", "--duration", "2", "--out", str(out), "--no-progress"]) == 0
    recs = read_mcap(out)
    topics = {topic for _n, _s, topic, _t, _d in recs}
    assert {"/truth", "/truth/meta"} <= topics
    checked = set()
    for name, sj, topic, _t, d in recs:
        if topic not in checked:
            foxglove_fields(sj)
            checked.add(topic)
        nullable = json.loads(json.dumps(sj))
        if name == "canest.SimTruth":
            for k, f in nullable["properties"].items():
                if f.get("type") == "number":
                    f["type"] = ["number", "null"]
        errs = list(jsonschema.Draft202012Validator(nullable).iter_errors(d))
        assert not errs, f"{topic}: {errs[0].message}"
    truth = [d for _n, _s, topic, _t, d in recs if topic == "/truth"]
    assert len(truth) > 100 and all(isinstance(d["v_x"], float) for d in truth)
