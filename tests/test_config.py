"""Config contract: the TOML shape of the issue, units to SI, and errors that name key, file and expectation."""
import math

import pytest

from canest.cli import main
from canest.config import ConfigError, load_config

from conftest import VEHICLE, write_config


def test_shipped_configs_load(demo_config_path, rav4_config_path):
    demo = load_config(demo_config_path)
    assert demo.vehicle.id == "demo-ev"
    assert {"wheel_speed_fl", "accel_x", "yaw_rate", "em_torque_front", "seatbelt_driver"} <= set(demo.roles)
    assert [s.name for s in demo.vehicle.seats][:2] == ["driver", "passenger"]
    rav4 = load_config(rav4_config_path)
    assert rav4.roles["wheel_speed_fl"].message == "WHEEL_SPEEDS"
    assert rav4.dbc_files[0].channels == ["can0"]


def test_issue_example_shape_and_si_conversion(tmp_path):
    p = write_config(tmp_path, VEHICLE + """
[dbc]
files = ["dbc/vehicle.dbc"]
[signals]
wheel_speed_fl = { signal = "WHEEL_SPEEDS.WHEEL_SPEED_FL", unit = "km/h" }
accel_x = { signal = "IMU.ACCEL_X", unit = "m/s^2" }
yaw_rate = { signal = "IMU.YAW_RATE", unit = "deg/s", scale = -1.0 }
accel_y = { signal = "IMU.ACCEL_Y", unit = "g" }
em_speed_front = { signal = "EM_FRONT.EM_SPEED_FRONT", unit = "rpm" }
brake_pressure_fl = { signal = "BRAKE_PRESSURE.BRAKE_PRESSURE_FL", unit = "bar" }
steering_wheel_angle = "STEERING.STEERING_WHEEL_ANGLE"
seatbelt_driver = "SEATBELTS.SEATBELT_DRIVER"
""")
    c = load_config(p)
    r = c.roles
    # 36 km/h = 10 m/s at the wheel circumference -> 10/0.33 rad/s
    assert r["wheel_speed_fl"].to_si(36.0, 0.33) == pytest.approx(10.0 / 0.33)
    assert r["yaw_rate"].to_si(90.0, 0.33) == pytest.approx(-math.pi / 2)
    assert r["accel_y"].to_si(1.0, 0.33) == pytest.approx(9.80665)
    assert r["em_speed_front"].to_si(60.0, 0.33) == pytest.approx(2 * math.pi)
    assert r["brake_pressure_fl"].to_si(2.0, 0.33) == pytest.approx(2e5)
    # no unit given: the DBC's unit ("deg") is used
    assert r["steering_wheel_angle"].to_si(180.0, 0.33) == pytest.approx(math.pi)
    assert r["seatbelt_driver"].to_si(1, 0.33) == 1


def _err(tmp_path, signals: str, extra: str = "") -> str:
    p = write_config(tmp_path, VEHICLE + extra + '\n[dbc]\nfiles = ["dbc/vehicle.dbc"]\n[signals]\n' + signals)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value)
    return str(e.value)


def test_unknown_role(tmp_path):
    msg = _err(tmp_path, 'wheel_sped_fl = "WHEEL_SPEEDS.WHEEL_SPEED_FL"\n')
    assert "signals.wheel_sped_fl" in msg and "unknown role" in msg and "wheel_speed_fl" in msg


def test_signal_missing_from_dbc(tmp_path):
    msg = _err(tmp_path, 'accel_x = "IMU.ACCEL_Q"\n')
    assert "signals.accel_x" in msg and "ACCEL_Q" in msg and "ACCEL_X" in msg
    msg = _err(tmp_path, 'accel_x = "NOPE.ACCEL_X"\n')
    assert "NOPE" in msg and "vehicle.dbc" in msg


def test_unknown_and_mismatched_units(tmp_path):
    msg = _err(tmp_path, 'accel_x = { signal = "IMU.ACCEL_X", unit = "furlong" }\n')
    assert "signals.accel_x.unit" in msg and "m/s^2" in msg
    msg = _err(tmp_path, 'wheel_speed_fl = { signal = "WHEEL_SPEEDS.WHEEL_SPEED_FL", unit = "bar" }\n')
    assert "wheel_speed_fl" in msg and "km/h" in msg


def test_wrong_types_and_unknown_keys(tmp_path):
    p = write_config(tmp_path, VEHICLE.replace("mass_kg = 1900.0", 'mass_kg = "heavy"')
                     + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "vehicle.mass_kg" in str(e.value) and "heavy" in str(e.value)
    p = write_config(tmp_path, VEHICLE + 'colour = "red"\n[dbc]\nfiles = ["dbc/vehicle.dbc"]\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "vehicle.seats[0].colour" in str(e.value) and "unknown key" in str(e.value)
    p = write_config(tmp_path, VEHICLE.replace("wheel_radius_m = 0.33\n", "") + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "vehicle.wheel_radius_m" in str(e.value) and "missing" in str(e.value)


def test_missing_dbc_and_bad_toml(tmp_path):
    p = write_config(tmp_path, VEHICLE + '[dbc]\nfiles = ["dbc/nothere.dbc"]\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "dbc.files[0]" in str(e.value) and "nothere.dbc" in str(e.value)
    p = write_config(tmp_path, "[vehicle\nid=")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "TOML" in str(e.value)
    with pytest.raises(ConfigError):
        load_config(tmp_path / "absent.toml")


def test_seatbelt_role_must_name_a_seat(tmp_path):
    msg = _err(tmp_path, 'seatbelt_trunk = "SEATBELTS.SEATBELT_DRIVER"\n')
    assert "seatbelt_trunk" in msg and "driver" in msg


def test_optional_wheel_inertia_defaults(demo_config_path, tmp_path):
    p = write_config(tmp_path, VEHICLE + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n')
    assert load_config(p).vehicle.wheel_inertia_kgm2 > 0


def test_cli_exit_2_on_bad_config(tmp_path, capsys, rav4_log):
    p = write_config(tmp_path, VEHICLE + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n[signals]\nfoo = "IMU.ACCEL_X"\n')
    rc = main(["replay", str(rav4_log), "--config", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown role 'foo'" in err and "Traceback" not in err


def test_unknown_dbc_unit_is_taken_as_si_with_a_warning(tmp_path, caplog):
    """A DBC unit canest does not know (and no ``unit =`` in the config): the value is used as SI,
    and the config loader says so, naming the key, the signal and the units it would convert."""
    p = write_config(tmp_path, VEHICLE + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n[signals]\n'
                     'accel_x = "IMU.ACCEL_X"\n')
    dbc = tmp_path / "dbc" / "vehicle.dbc"
    text = dbc.read_text()
    i = text.index(" SG_ ACCEL_X ")
    j = text.index("\n", i)
    line = text[i:j]
    unit = line.split('"')[1]
    dbc.write_text(text[:i] + line.replace(f'"{unit}"', '"furlong/fortnight"', 1) + text[j:])
    with caplog.at_level("WARNING", logger="canest.config"):
        loaded = load_config(p)
    assert loaded.roles["accel_x"].factor == 1.0
    msgs = [r.getMessage() for r in caplog.records if r.name == "canest.config"]
    assert len(msgs) == 1
    assert "furlong/fortnight" in msgs[0] and "IMU.ACCEL_X" in msgs[0] and "m/s^2" in msgs[0]
    caplog.clear()
    with caplog.at_level("WARNING", logger="canest.config"):
        load_config(write_config(tmp_path, VEHICLE + '[dbc]\nfiles = ["dbc/vehicle.dbc"]\n[signals]\n'
                                 'accel_x = { signal = "IMU.ACCEL_X", unit = "g" }\n', name="d.toml"))
    assert not [r for r in caplog.records if r.name == "canest.config"]


@pytest.mark.parametrize("table, needle", [
    ("[estimators.velocity]\nspeed_floor_typo = 1.0", "estimators.velocity.speed_floor_typo: unknown key"),
    ("[estimators.brake_torque]\nforgetting = \"0.99\"", "estimators.brake_torque.forgetting: Input should be a valid number"),
    ("[estimators.friction]\nunusable_aborts = [1, 2]", "estimators.friction.unusable_aborts"),
    ("[planner]\nmax_ramp_s = \"long\"", "planner.max_ramp_s"),
])
def test_every_options_table_is_validated_naming_the_key(demo_config_path, tmp_path, table, needle):
    """[planner] and [estimators.<name>] go through one mechanism: a typo or a wrong type is one
    config error line naming section.key, when the estimator chain is built."""
    from canest.estimators.chain import default_estimators

    text = demo_config_path.read_text()
    header = table.splitlines()[0]
    # the key goes into the config's own table of that name, if it has one
    text = text.replace(header, table, 1) if header in text else text + "\n" + table + "\n"
    p = tmp_path / "c.toml"
    p.write_text(text.replace('"../dbc/', f'"{demo_config_path.parent.parent}/dbc/'))
    with pytest.raises(ConfigError) as e:
        default_estimators(load_config(p))
    msg = str(e.value)
    assert needle in msg and "\n" not in msg, msg


def test_options_tables_keep_their_defaults_and_take_integers_for_floats(demo_config_path):
    from canest.config import option_model, section_options
    from canest.estimators import velocity

    loaded = load_config(demo_config_path)
    opt = section_options(loaded, ("estimators", "velocity"), option_model("velocity", velocity.DEFAULTS))
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    given = tomllib.loads(demo_config_path.read_text()).get("estimators", {}).get("velocity", {})
    assert opt.model_dump() == {**velocity.DEFAULTS, **given}   # the config's values over the defaults
    m = option_model("velocity", velocity.DEFAULTS)
    some_float = next(k for k, v in velocity.DEFAULTS.items() if isinstance(v, float))
    assert m(**{some_float: 2}).model_dump()[some_float] == 2.0


DBC = '\n[dbc]\nfiles = ["dbc/vehicle.dbc"]\n'
ESTIMATOR_DEFAULTS = [("velocity", "canest.estimators.velocity", "DEFAULTS"),
                      ("friction", "canest.estimators.friction", "DEFAULTS"),
                      ("inertial", "canest.estimators.inertial", "DEFAULTS"),
                      ("tyre_forces", "canest.estimators.tyre_forces", "DEFAULTS"),
                      ("brake_torque", "canest.estimators.brake_torque", "DEFAULTS"),
                      ("seatbelt", "canest.estimators.seatbelt", "SEATBELT_DEFAULTS"),
                      ("planar_inertia", "canest.estimators.seatbelt", "PLANAR_DEFAULTS")]


@pytest.mark.parametrize("section, module, attr", ESTIMATOR_DEFAULTS, ids=[s for s, _, _ in ESTIMATOR_DEFAULTS])
def test_an_absent_options_table_gives_what_its_model_gives(tmp_path, section, module, attr):
    """Without ``[estimators.<name>]`` the options are the defaults without their model being
    made: the same values, of the same types, as the model validates for an empty table, and a
    copy (a caller's change does not reach the defaults)."""
    import importlib

    import tomli_w

    from canest.config import option_model
    from canest.estimators._common import options

    defaults = getattr(importlib.import_module(module), attr)
    loaded = load_config(write_config(tmp_path, VEHICLE + DBC))
    got = options(loaded, section, defaults)
    want = option_model(section, defaults)().model_dump()
    assert got == want and [type(v) for v in got.values()] == [type(v) for v in want.values()]
    for k, v in got.items():
        if isinstance(v, (list, dict)):
            assert v is not defaults[k]
    key, value = next((k, v) for k, v in defaults.items() if isinstance(v, (bool, int, float, str)))
    table = tomli_w.dumps({"estimators": {section: {key: value}}})
    with_table = options(load_config(write_config(tmp_path, VEHICLE + DBC + table)), section, defaults)
    assert with_table == want


def test_the_planner_options_of_a_config_are_its_validated_table(demo_config_path):
    from canest.control.planner import planner_options

    loaded = load_config(demo_config_path)
    assert planner_options(loaded) is loaded.model.planner
    assert planner_options(loaded, cooldown_s=1.0).cooldown_s == 1.0
    assert planner_options(loaded, cooldown_s=1.0).model_dump() == {**loaded.model.planner.model_dump(),
                                                                    "cooldown_s": 1.0}
