"""The CLI as a user runs it: --help everywhere, the output formats, inspect, replay exit codes."""
import json
import subprocess
import sys

import pytest

from canest.cli import COMMANDS, build_parser, main

from conftest import RAV4, ROOT


def _cmds():
    p = build_parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(sub.choices)


@pytest.mark.parametrize("cmd", ["decode", "inspect", "monitor", "replay", "run"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage: canest " + cmd in capsys.readouterr().out


def _sub(p, cmd):
    return next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction").choices[cmd]


@pytest.mark.parametrize("cmd", COMMANDS)
def test_a_command_line_builds_its_command_alone_and_parses_it_alike(cmd):
    """The parser a command line builds (its command's alone) has that command's help and
    parses it as the parser of every command does."""
    full = build_parser()
    cmd = cmd.replace("_", "-")
    for argv in ([cmd], ["-v", cmd], ["-vv", cmd], ["--verbose", cmd]):
        one = build_parser(argv)
        sub = next(a for a in one._actions if a.__class__.__name__ == "_SubParsersAction")
        assert list(sub.choices) == [cmd]
        assert _sub(one, cmd).format_help() == _sub(full, cmd).format_help()
    assert len(_cmds()) == len(COMMANDS) and build_parser(["--help"]).format_help() == full.format_help()
    argv = {"replay": ["replay", "x.log", "-c", "c.toml", "--tick-hz", "5"], "decode": ["decode", "x.log", "--dbc", "d"],
            "inspect": ["inspect", "x.log"]}.get(cmd)
    if argv:
        a, b = vars(build_parser(argv).parse_args(argv)), vars(full.parse_args(argv))
        assert a.pop("func") is b.pop("func") and a == b


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "canest", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "decode" in r.stdout and "replay" in r.stdout


def test_decode_jsonl_and_table(tmp_path, capsys):
    small = tmp_path / "s.log"
    small.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:400]))
    rc = main(["decode", str(small), "--dbc", str(RAV4 / "toyota_new_mc_pt_generated.dbc"), "-f", "jsonl",
               "-s", "WHEEL_SPEEDS"])
    lines = capsys.readouterr().out.splitlines()
    assert rc == 0 and lines
    d = json.loads(lines[0])
    assert d["message"] == "WHEEL_SPEEDS" and set(d["signals"]) == {"WHEEL_SPEED_FL", "WHEEL_SPEED_FR",
                                                                    "WHEEL_SPEED_RL", "WHEEL_SPEED_RR"}
    assert d["valid"] is True
    rc = main(["decode", str(small), "--config", str(ROOT / "config" / "rav4.toml")])
    out = capsys.readouterr().out
    assert rc == 0 and "WHEEL_SPEED_FL" in out and "km/h" in out


def test_decode_bad_signal_selection(capsys):
    rc = main(["decode", str(RAV4 / "can.log"), "--config", str(ROOT / "config" / "rav4.toml"),
               "-s", "WHEEL_SPEEDS.NOPE"])
    err = capsys.readouterr().err
    assert rc == 2 and "NOPE" in err and "WHEEL_SPEED_FL" in err


def test_decode_needs_config_or_dbc(capsys):
    with pytest.raises(SystemExit) as e:
        main(["decode", str(RAV4 / "can.log")])
    assert e.value.code == 2


def test_missing_input_is_exit_2(capsys, tmp_path):
    rc = main(["replay", str(tmp_path / "nope.log"), "--config", str(ROOT / "config" / "rav4.toml")])
    assert rc == 2 and "no such file" in capsys.readouterr().err


def test_replay_garbled_file_reports_lines_and_keeps_good_frames(tmp_path, capsys):
    lines = open(RAV4 / "can.log", "rb").readlines()[:3000]
    lines[1234] = b"(46409.1) can0 garbage\n"
    p = tmp_path / "g.log"
    p.write_bytes(b"".join(lines))
    summ = tmp_path / "s.json"
    rc = main(["replay", str(p), "--config", str(ROOT / "config" / "rav4.toml"), "--summary", str(summ)])
    err = capsys.readouterr().err
    assert rc == 1 and "line 1235" in err
    s = json.loads(summ.read_text())
    assert s["frames"] == 2999 and s["decode_errors"] == 1
    assert s["frames"] == s["decoded_frames"] + s["invalid_frames"] + s["unknown_id_frames"]
    rc = main(["replay", str(p), "--config", str(ROOT / "config" / "rav4.toml"), "--strict"])
    assert rc == 2 and "line 1235" in capsys.readouterr().err


def test_inspect_json_and_table(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    small = tmp_path / "s.log"
    small.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:2000]))
    assert main(["replay", str(small), "-c", str(ROOT / "config" / "rav4.toml"), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["inspect", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    fb = info["channels"]["/can/frame_batches"]
    assert fb["schema"] == "canest.CanFrameBatch" and fb["frames"] == 2000 and fb["messages"] == 1
    times = [float(line.split()[0].strip(b"()")) for line in small.read_bytes().splitlines()]
    assert (fb["t_start"], fb["t_end"]) == (min(times), max(times))
    ws = info["signals"]["WHEEL_SPEEDS.WHEEL_SPEED_FL"]
    assert 28 < ws["min"] <= ws["max"] < 40 and 70 < ws["rate_hz"] < 110
    assert main(["inspect", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "/can/frame_batches" in txt and "WHEEL_SPEEDS.WHEEL_SPEED_FL" in txt
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["inspect", str(bad)]) == 2


def test_replay_realtime_uses_per_frame_path(tmp_path):
    small = tmp_path / "s.log"
    small.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:1500]))
    sb, sr = tmp_path / "b.json", tmp_path / "r.json"
    assert main(["replay", str(small), "-c", str(ROOT / "config" / "rav4.toml"), "--summary", str(sb)]) == 0
    assert main(["replay", str(small), "-c", str(ROOT / "config" / "rav4.toml"), "--summary", str(sr),
                 "--realtime", "--speed", "50"]) == 0
    b, r = json.loads(sb.read_text()), json.loads(sr.read_text())
    assert r["realtime"] is True
    for k in ("frames", "decoded_frames", "invalid_frames", "unknown_id_frames", "roles"):
        assert b[k] == r[k]
    assert r["wall_time_s"] >= 0.8 * r["duration_s"] / 50
