"""Learned parameters persist per vehicle.id; nothing non-finite or implausible gets through."""
import json
import math

import numpy as np
import pytest

from canest.estimators.chain import default_estimators
from canest.estimators.inertial import InertialEstimator
from canest.estimators.persistence import ParameterStore, all_finite, restore, save
from canest.estimators.velocity import VelocityEstimator
from est_physics import vehicle_config


def test_round_trip_per_vehicle(tmp_path):
    store = ParameterStore(tmp_path / "sub" / "params.json")
    store.save("car-a", {"inertial": {"x": 1.0, "P": [[1.0, 0.0], [0.0, 2.0]]}})
    store.save("car-b", {"inertial": {"x": 2.0}})
    store.save("car-a", {"velocity": {"b": 0.1}})
    assert store.load("car-a") == {"inertial": {"x": 1.0, "P": [[1.0, 0.0], [0.0, 2.0]]},
                                   "velocity": {"b": 0.1}}
    assert store.load("car-b") == {"inertial": {"x": 2.0}}
    assert store.load("car-c") == {}
    assert not list((tmp_path / "sub").glob("*.tmp"))     # atomic write leaves no temp file


def test_nan_is_never_written_and_keeps_the_old_value(tmp_path):
    store = ParameterStore(tmp_path / "p.json")
    store.save("car", {"inertial": {"m": 1900.0}})
    store.save("car", {"inertial": {"m": math.nan}, "velocity": {"b": math.inf}})
    assert store.load("car") == {"inertial": {"m": 1900.0}}
    json.loads((tmp_path / "p.json").read_text())          # still strict JSON


def test_corrupt_or_foreign_files_load_as_empty(tmp_path):
    p = tmp_path / "p.json"
    p.write_text("{ not json")
    assert ParameterStore(p).load("car") == {}
    p.write_text(json.dumps({"version": 99, "vehicles": {}}))
    assert ParameterStore(p).load("car") == {}
    p.write_text('{"version": 1, "vehicles": {"car": {"estimators": {"inertial": {"m": NaN}}}}}')
    assert ParameterStore(p).load("car") == {}
    assert not all_finite({"a": [1.0, float("nan")]}) and all_finite({"a": [1, "x", None]})


def test_estimators_restore_with_their_std(tmp_path):
    vc = vehicle_config()
    est = InertialEstimator(vc)
    est.rls.theta = np.array([2100.0, 2100.0 * 0.01, 0.7])
    est.rls.P = np.diag([10.0 ** 2, 5.0 ** 2, 0.01 ** 2])
    store = ParameterStore(tmp_path / "p.json")
    save([est], store, vc.id)
    fresh = InertialEstimator(vc)
    assert restore([fresh], store, vc.id) == ["inertial"]
    m, fr, cda, sm, sfr, sc = fresh.parameters()
    assert m == pytest.approx(2100.0)
    assert cda == pytest.approx(0.7)
    # restored, but widened: the car may have been loaded while parked
    assert 100.0 < sm < 200.0


@pytest.mark.parametrize("bad", [
    {"rls": {"theta": [50.0, 0.5, 0.7], "P": np.eye(3).tolist()}},          # 50 kg car
    {"rls": {"theta": [2000.0, 20.0, -1.0], "P": np.eye(3).tolist()}},      # negative drag
    {"rls": {"theta": [2000.0, 20.0, 0.7], "P": (-np.eye(3)).tolist()}},    # bad covariance
    {"rls": "garbage"}, {},
])
def test_implausible_state_is_ignored(bad):
    est = InertialEstimator(vehicle_config())
    before = est.rls.theta.copy()
    est.load_state(bad)
    assert np.array_equal(est.rls.theta, before)


def test_velocity_offset_state_is_checked():
    est = VelocityEstimator(vehicle_config())
    est.load_state({"accel_offset_x_mps2": 0.05, "accel_offset_x_var": 1e-4})
    assert est.offset == 0.05
    for bad in ({"accel_offset_x_mps2": math.nan, "accel_offset_x_var": 1e-4},
                {"accel_offset_x_mps2": 5.0, "accel_offset_x_var": 1e-4},
                {"accel_offset_x_mps2": 0.01, "accel_offset_x_var": -1.0}):
        est.load_state(bad)
        assert est.offset == 0.05


def test_the_whole_chain_saves_and_restores(tmp_path):
    vc = vehicle_config()
    chain = default_estimators(vc)
    store = ParameterStore(tmp_path / "p.json")
    save(chain, store, vc.id)
    names = restore(default_estimators(vc), store, vc.id)
    assert {"velocity", "inertial", "brake_torque"} <= set(names)


def test_chain_helpers_use_the_config_state_path(tmp_path):
    from canest.config import parse_config
    from canest.estimators.chain import load_learned, save_learned
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    import sys
    if sys.version_info >= (3, 11):
        import tomllib
    else:
        import tomli as tomllib
    data = tomllib.loads((root / "config" / "demo-ev.toml").read_text())
    data["state"] = {"path": "learned/params.json"}
    loaded = parse_config(data, source="test", base_dir=root / "config", path=tmp_path / "c.toml")
    chain = default_estimators(loaded)
    chain[0].offset, chain[0].offset_var = 0.03, 1e-4
    save_learned(chain, loaded)
    assert (tmp_path / "learned" / "params.json").is_file()
    fresh = default_estimators(loaded)
    assert "velocity" in load_learned(fresh, loaded)
    assert fresh[0].offset == pytest.approx(0.03)
