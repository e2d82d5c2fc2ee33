"""A DBC that cantools refuses only for value tables / value types of signals it does not define
loads without exactly those statements, with a warning naming each line; no frame layout is lost.
Real DBC text (dbc/vehicle.dbc with such lines spliced in), real cantools, the real command."""
import logging
import subprocess
import sys

import cantools
import pytest

from canest.config import ConfigError, load_config, load_dbc
from conftest import ROOT, write_config

BASE = (ROOT / "dbc" / "vehicle.dbc").read_text(encoding="cp1252")
ORPHANS = ['VAL_ 288 ICE_GEAR 0 "OFF" 1 "ON;RUNNING" ;',       # ICE has no signal ICE_GEAR
           'VAL_ 2047 GEAR 0 "P"\n  1 "R" ;',                  # no message 2047; two lines
           'SIG_VALTYPE_ 304 NO_SUCH_FLOAT : 1;']             # IMU has no such signal


def _splice(tmp_path, lines=ORPHANS):
    """vehicle.dbc with ``lines`` before its first VAL_; returns (path, first line of each)."""
    i = BASE.index("\nVAL_ ") + 1
    first = BASE.count("\n", 0, i) + 1
    starts = []
    for ln in lines:
        starts.append(first)
        first += ln.count("\n") + 1
    p = tmp_path / "orphans.dbc"
    p.write_text(BASE[:i] + "\n".join(lines) + "\n" + BASE[i:], encoding="cp1252")
    return p, starts


def _layout(db):
    return {(m.frame_id, m.name, m.length, m.is_extended_frame):
            [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.is_float, s.scale, s.offset,
              s.minimum, s.maximum, dict(s.choices or {})) for s in m.signals] for m in db.messages}


def test_cantools_refuses_it(tmp_path):
    p, _ = _splice(tmp_path)
    with pytest.raises(Exception, match="unused VAL_ entries"):
        cantools.database.load_file(str(p))


def test_loads_without_the_orphans_with_a_warning_per_line(tmp_path, caplog):
    p, starts = _splice(tmp_path)
    with caplog.at_level(logging.WARNING, logger="canest.config"):
        db = load_dbc(p)
    assert _layout(db) == _layout(cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc")))
    warns = [r.getMessage() for r in caplog.records]
    assert len(warns) == 3
    assert f"line {starts[0]}: VAL_ 288 ICE_GEAR: ignored" in warns[0] and "message ICE" in warns[0]
    assert f"line {starts[1]}: VAL_ 2047 GEAR: ignored" in warns[1] and "no message has frame ID 2047" in warns[1]
    assert f"line {starts[2]}: SIG_VALTYPE_ 304 NO_SUCH_FLOAT: ignored" in warns[2]
    # the line numbers are the file's own
    text = p.read_text(encoding="cp1252").splitlines()
    assert [text[n - 1].split()[:3] for n in starts] == [["VAL_", "288", "ICE_GEAR"], ["VAL_", "2047", "GEAR"],
                                                         ["SIG_VALTYPE_", "304", "NO_SUCH_FLOAT"]]


def test_other_errors_stay_errors(tmp_path):
    p, _ = _splice(tmp_path, ORPHANS + ['BO_ 5 BROKEN: 8 X\n SG_ A : 0|8@1+ (1,0) [0|1] "" X\n SG_ oops'])
    with pytest.raises(ConfigError, match="cannot load DBC"):
        load_dbc(p)


def test_config_and_command_decode_with_it(tmp_path):
    cfg = write_config(tmp_path, (ROOT / "config" / "demo-ev.toml").read_text().replace('"../dbc/', '"dbc/'))
    p, starts = _splice(tmp_path)
    (tmp_path / "dbc" / "vehicle.dbc").write_text(p.read_text(encoding="cp1252"), encoding="cp1252")
    assert load_config(cfg).roles["accel_x"].message == "IMU"
    db = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
    frame = db.get_message_by_name("ICE").encode({"ICE_TORQUE": 33.0, "ICE_SPEED": 900.0})
    r = subprocess.run([sys.executable, "-m", "canest", "decode", "-c", str(cfg), "-f", "csv", "-"],
                       input=f"(1.0) can0 120#{frame.hex()}\n".encode(), capture_output=True, timeout=120)
    err = r.stderr.decode()
    assert r.returncode == 0, err
    assert "1.000000,can0,ICE,ICE_TORQUE,33.0" in r.stdout.decode()
    assert f"vehicle.dbc: line {starts[0]}: VAL_ 288 ICE_GEAR: ignored" in err
