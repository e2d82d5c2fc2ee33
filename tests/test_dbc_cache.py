"""The compiled-DBC cache (canest.decode.dbc_cache): the same compiled messages and decoded values
as a cantools parse, for the repo's real DBCs; a stale or corrupt entry is not used and is
replaced; an unwritable directory still loads and replays; the parse's warnings are logged on a
cached load too. Real DBCs, real cantools, real recordings, the real command."""
import dataclasses
import gzip
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import cantools
import numpy as np
import pytest

from canest.config import load_config, load_dbc
from canest.decode import Decoder
from canest.decode import dbc_cache as C
from canest.decode.compiled import CompiledDbc
from canest.io.sources import iter_recording
from conftest import DATA, RAV4, ROOT, write_config

REAL_DBCS = sorted(ROOT.glob("dbc/*.dbc")) + sorted(RAV4.glob("*.dbc"))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("CANEST_DBC_CACHE", str(d))
    return d


class Parses:
    """``load_dbc`` that counts its calls (a cached load makes none)."""

    def __init__(self):
        self.n = 0

    def __call__(self, path, strict):
        self.n += 1
        return load_dbc(path, strict=strict)


def _strict(path: Path) -> bool:
    return "toyota" not in path.name          # opendbc's generated DBC overlaps: non-strict


def _same_messages(a: CompiledDbc, b: CompiledDbc) -> None:
    assert len(a.messages) == len(b.messages)
    for x, y in zip(a.messages, b.messages):
        assert dataclasses.replace(x, source=None) == dataclasses.replace(y, source=None), x.name
        for s, t in zip(x.signals, y.signals):
            assert (type(s.scale), type(s.offset)) == (type(t.scale), type(t.offset)), (x.name, s.name)
        assert x.fast8 == y.fast8
        assert [s.name for s in x.declared_signals] == [s.name for s in y.declared_signals]
        assert [s.name for s in x.declared_signals] == [s.name for s in x.source.signals]
    assert a.table.keys() == b.table.keys()


def _dbcs_cantools_loads():
    out = []
    for p in REAL_DBCS + sorted(DATA.rglob("*.dbc")):
        try:
            load_dbc(p, strict=_strict(p))
        except Exception:  # noqa: BLE001 - files of the cantools suite it refuses
            continue
        out.append(p)
    return out


@pytest.mark.parametrize("path", _dbcs_cantools_loads(), ids=lambda p: p.name)
def test_cached_compiled_messages_are_cantools_compiled_ones(cache, path):
    parses = Parses()
    first = C.load(path, _strict(path), parses)
    again = C.load(path, _strict(path), parses)
    assert parses.n == 1 and again.database is None and first.database is not None
    _same_messages(first, again)
    for name in {m.name for m in first.messages}:       # looked up by name as cantools does
        m = first.database.get_message_by_name(name)
        assert again.message_by_name(name).key == (m.frame_id, bool(m.is_extended_frame))


def _columns(dec: Decoder, batches) -> list:
    out = []
    for b in batches:
        for c in dec.decode_batch(b):
            out.append((c.channel, c.message.name, c.timestamp, c.valid, c.reason,
                        {k: (v.dtype, v) for k, v in c.values.items()}, c.present))
    return out


def _assert_same_columns(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x[:2] == y[:2]
        for i in (2, 3, 4):
            np.testing.assert_array_equal(x[i], y[i])
        assert x[5].keys() == y[5].keys() and x[6].keys() == y[6].keys()
        for k in x[5]:
            assert x[5][k][0] == y[5][k][0], (x[1], k)
            np.testing.assert_array_equal(x[5][k][1], y[5][k][1])     # NaN where NaN
            np.testing.assert_array_equal(x[6][k], y[6][k])


@pytest.mark.parametrize("dbc, log, checksum, lines", [
    (ROOT / "dbc" / "vehicle.dbc", ROOT / "recordings" / "coast_down.log.gz", "auto", 20000),
    (RAV4 / "toyota_new_mc_pt_generated.dbc", RAV4 / "can.log", "toyota", 40000)],
    ids=["vehicle", "rav4"])
def test_decoded_values_identical_with_and_without_the_cache(cache, tmp_path, dbc, log, checksum, lines):
    opener = gzip.open if log.suffix == ".gz" else open
    with opener(log, "rt") as fh:
        head = [next(fh) for _ in range(lines)]
    small = tmp_path / "head.log"
    small.write_text("".join(head))
    batches = [r.batch for r in iter_recording(small)]
    strict = _strict(dbc)
    C.load(dbc, strict, Parses())                    # fills the cache
    parses = Parses()
    cached = C.load(dbc, strict, parses)
    assert parses.n == 0
    db = cantools.database.load_file(str(dbc), strict=strict)
    plain, from_cache = Decoder([(db, None, checksum)]), Decoder([(cached, None, checksum)])
    a, b = _columns(plain, batches), _columns(from_cache, batches)
    assert sum(len(x[2]) for x in a) > lines // 4
    _assert_same_columns(a, b)
    assert plain.stats.as_dict() == from_cache.stats.as_dict()
    # and frame by frame (the live path)
    p1, p2 = Decoder([(db, None, checksum)]), Decoder([(cached, None, checksum)])
    for fr in list(batches[0].frames())[:3000]:
        d1, d2 = p1.decode_frame(fr), p2.decode_frame(fr)
        assert (d1 is None) == (d2 is None)
        if d1 is not None:
            assert (d1.valid, d1.reason, d1.message.name) == (d2.valid, d2.reason, d2.message.name)
            assert json.dumps(d1.values) == json.dumps(d2.values)


def test_an_edited_dbc_is_parsed_and_its_entry_replaced(cache, tmp_path):
    p = tmp_path / "vehicle.dbc"
    text = (ROOT / "dbc" / "vehicle.dbc").read_text(encoding="cp1252")
    p.write_text(text, encoding="cp1252")
    parses = Parses()
    before = C.load(p, True, parses)
    entry = C.entry_path(cache, p, True)
    old_key = json.loads(entry.read_bytes())["key"]
    sig = before.message_by_name("ICE").signal_by_name("ICE_TORQUE")
    line = next(ln for ln in text.splitlines() if "SG_ ICE_TORQUE " in ln)
    edited = text.replace(line, line.replace(f"({sig.scale:g},", f"({sig.scale * 2:g},"))
    assert edited != text
    p.write_text(edited, encoding="cp1252")
    after = C.load(p, True, parses)
    assert parses.n == 2
    assert after.message_by_name("ICE").signal_by_name("ICE_TORQUE").scale == pytest.approx(2 * sig.scale)
    assert json.loads(entry.read_bytes())["key"] not in (old_key, None)
    again = C.load(p, True, parses)
    assert parses.n == 2 and again.message_by_name("ICE").signal_by_name("ICE_TORQUE").scale == \
        after.message_by_name("ICE").signal_by_name("ICE_TORQUE").scale
    # the strict setting is part of what an entry stands for
    C.load(p, False, parses)
    assert parses.n == 3


@pytest.mark.parametrize("garbage", [b"", b"{not json", b'{"format": 1, "key": ', b"[1, 2]",
                                     "corrupt-messages"], ids=["empty", "text", "truncated", "list",
                                                               "messages"])
def test_a_corrupt_entry_is_ignored_with_a_debug_log_and_replaced(cache, caplog, garbage):
    dbc = ROOT / "dbc" / "vehicle.dbc"
    parses = Parses()
    good = C.load(dbc, True, parses)
    entry = C.entry_path(cache, dbc, True)
    if garbage == "corrupt-messages":     # the right key, a message without its fields
        d = json.loads(entry.read_bytes())
        d["messages"][0] = {"name": "X"}
        garbage = json.dumps(d).encode()
    entry.write_bytes(garbage)
    with caplog.at_level(logging.DEBUG, logger="canest.decode.dbc_cache"):
        again = C.load(dbc, True, parses)
    assert parses.n == 2
    _same_messages(good, again)
    assert any("not a valid entry" in r.getMessage() and r.levelno == logging.DEBUG for r in caplog.records)
    C.load(dbc, True, parses)
    assert parses.n == 2                 # replaced by a good entry: a hit


def test_an_unwritable_cache_directory_still_loads(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("CANEST_DBC_CACHE", str(blocker / "dbc"))
    parses = Parses()
    with caplog.at_level(logging.DEBUG, logger="canest.decode.dbc_cache"):
        a = C.load(ROOT / "dbc" / "vehicle.dbc", True, parses)
        b = C.load(ROOT / "dbc" / "vehicle.dbc", True, parses)
    assert parses.n == 2 and len(a.messages) == len(b.messages) > 5
    assert any("not written" in r.getMessage() for r in caplog.records)


def test_off_parses_every_time_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("CANEST_DBC_CACHE", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    parses = Parses()
    C.load(ROOT / "dbc" / "vehicle.dbc", True, parses)
    C.load(ROOT / "dbc" / "vehicle.dbc", True, parses)
    assert parses.n == 2 and not any(tmp_path.iterdir())


def test_a_cached_load_logs_the_parse_warnings_again(cache, tmp_path, caplog):
    from test_dbc_orphans import _splice

    p, starts = _splice(tmp_path)
    parses = Parses()
    got = []
    for _ in range(2):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="canest.config"):
            C.load(p, True, parses)
        got.append([(r.name, r.levelno, r.getMessage()) for r in caplog.records if r.name == "canest.config"])
    assert parses.n == 1
    assert len(got[0]) == 3 and got[0] == got[1]
    assert f"line {starts[0]}: VAL_ 288 ICE_GEAR: ignored" in got[1][0][2]


def test_a_config_from_the_cache_parses_its_databases_on_first_use(cache, tmp_path, caplog):
    from test_dbc_orphans import _splice

    cfg = write_config(tmp_path, (ROOT / "config" / "demo-ev.toml").read_text().replace('"../dbc/', '"dbc/'))
    p, _ = _splice(tmp_path)
    (tmp_path / "dbc" / "vehicle.dbc").write_text(p.read_text(encoding="cp1252"), encoding="cp1252")
    first = load_config(cfg)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="canest.config"):
        second = load_config(cfg)
        assert [c.database for c in second.compiled] == [None]
        n = len(caplog.records)
        dbs = second.databases                       # parsed now, its warnings not repeated
        assert len(caplog.records) == n == 3
    assert isinstance(dbs[0], cantools.database.Database)
    assert [m.name for m in dbs[0].messages] == [m.name for m in first.databases[0].messages]
    assert second.roles == first.roles


def _replay(tmp_path, env_cache: str, name: str, *extra) -> dict:
    out = tmp_path / f"{name}.json"
    env = dict(os.environ, CANEST_DBC_CACHE=env_cache)
    r = subprocess.run([sys.executable, "-m", "canest", "replay", str(RAV4 / "can.log"), "-c",
                        str(ROOT / "config" / "rav4.toml"), "--summary", str(out), "--no-progress",
                        "--tick-hz", "10", *extra], cwd=str(ROOT), env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    s.pop("wall_time_s", None)
    return s


def test_replay_summaries_identical_without_cold_and_warm_cache(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cache_dir = str(tmp_path / "cache")
    off = _replay(tmp_path, "off", "off")
    cold = _replay(tmp_path, cache_dir, "cold")
    warm = _replay(tmp_path, cache_dir, "warm")
    unwritable = _replay(tmp_path, str(blocker / "dbc"), "unwritable")
    assert list(Path(cache_dir).iterdir())
    assert off["decoded_frames"] > 30000 and off["ticks"] > 100
    assert off == cold == warm == unwritable


def test_another_canest_or_entry_format_is_a_miss(cache, monkeypatch):
    import canest

    dbc = ROOT / "dbc" / "vehicle.dbc"
    parses = Parses()
    C.load(dbc, True, parses)
    C.load(dbc, True, parses)
    assert parses.n == 1
    monkeypatch.setattr(canest, "__version__", canest.__version__ + ".post1")
    C.load(dbc, True, parses)
    assert parses.n == 2
    monkeypatch.setattr(C, "FORMAT", C.FORMAT + 1)
    C.load(dbc, True, parses)
    C.load(dbc, True, parses)
    assert parses.n == 3


def test_the_systemd_unit_caches_the_compiled_dbcs_where_it_may_write():
    """ProtectSystem=strict and ProtectHome=yes leave the daemon no writable default cache: the
    shipped unit points CANEST_DBC_CACHE into its own CacheDirectory (/var/cache/<name>)."""
    unit = Path(__file__).resolve().parents[1] / "deploy" / "canest.service"
    lines = [ln.strip() for ln in unit.read_text().splitlines() if not ln.lstrip().startswith("#")]
    dirs = [ln.split("=", 1)[1] for ln in lines if ln.startswith("CacheDirectory=")]
    env = [ln.split("=", 2)[2] for ln in lines if ln.startswith("Environment=CANEST_DBC_CACHE=")]
    assert dirs and env and env[0].startswith(f"/var/cache/{dirs[0]}/"), (dirs, env)
