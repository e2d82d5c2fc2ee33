"""Learned parameters persist per vehicle.id; nothing non-finite or implausible gets through."""
import json
import logging
import math

import numpy as np
import pytest

from canest.estimators.chain import default_estimators
from canest.estimators.inertial import InertialEstimator
from canest.estimators.persistence import (ParameterStore, SavePolicy, all_finite, learned_snapshot, restore,
                                          restore_checked, save)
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
    assert len(list(tmp_path.glob("p.json.corrupt-*"))) == 2    # both kept, neither overwritten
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


# ---- corrupt files: moved aside once, the next save writes a fresh file ---------------------
GOOD = {"version": 1, "vehicles": {"other-car": {"saved_at": 1.0, "estimators": {"velocity": {"b": 0.2}}}}}
CORRUPT = {
    "random_bytes": bytes(np.random.default_rng(16).integers(0, 256, 4096, dtype=np.uint8)),
    "estimators_list": json.dumps({"version": 1, "vehicles": {"car": {"estimators": [1, 2]}}}).encode(),
    "truncated": json.dumps(GOOD, indent=1).encode()[:-7],
    "not_a_table": b"[1, 2, 3]",
    "no_version": json.dumps({"vehicles": {}}).encode(),
    "estimator_not_a_table": json.dumps({"version": 1, "vehicles": {"car": {"estimators": {"v": 5}}}}).encode(),
    "utf16": json.dumps(GOOD).encode("utf-16")[:-3],
}


@pytest.mark.parametrize("kind", sorted(CORRUPT))
def test_corrupt_file_is_moved_aside_with_one_warning_and_saves_work_again(tmp_path, caplog, kind):
    p = tmp_path / "params.json"
    p.write_bytes(CORRUPT[kind])
    store = ParameterStore(p)
    with caplog.at_level(logging.WARNING, logger="canest.estimators.persistence"):
        assert store.load("car") == {}
        store.save("car", {"velocity": {"b": 0.1}})
        store.save("car", {"velocity": {"b": 0.2}})
        assert ParameterStore(p).load("car") == {"velocity": {"b": 0.2}}
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and "moved aside" in warnings[0] and str(p) in warnings[0], warnings
    (backup,) = tmp_path.glob("params.json.corrupt-*")
    assert backup == store.moved_to and backup.read_bytes() == CORRUPT[kind]   # kept as it was
    json.loads(p.read_text())                                                  # a fresh, strict file


def test_a_file_that_turns_corrupt_while_running_is_moved_aside_at_the_next_save(tmp_path):
    p = tmp_path / "params.json"
    store = ParameterStore(p)
    store.save("car", {"velocity": {"b": 0.1}})
    p.write_bytes(b"\x00garbage")
    store.save("car", {"inertial": {"m": 2000.0}})
    assert store.load("car") == {"inertial": {"m": 2000.0}}
    assert [f.read_bytes() for f in tmp_path.glob("params.json.corrupt-*")] == [b"\x00garbage"]


def test_two_corrupt_files_in_the_same_second_keep_both_backups(tmp_path):
    p = tmp_path / "params.json"
    for junk in (b"one", b"two"):
        p.write_bytes(junk)
        ParameterStore(p).load("car")
    assert sorted(f.read_bytes() for f in tmp_path.glob("params.json.corrupt-*")) == [b"one", b"two"]


def test_check_names_a_directory_or_an_unusable_parent(tmp_path):
    d = tmp_path / "params.json"
    d.mkdir()
    store = ParameterStore(d)
    assert "is a directory" in store.check()
    assert store.load("car") == {} and not list(tmp_path.glob("*.corrupt-*"))   # nothing moved
    with pytest.raises(OSError):
        store.save("car", {"velocity": {"b": 0.1}})
    assert d.is_dir() and not list(d.iterdir())
    f = tmp_path / "file"
    f.write_text("x")
    assert "cannot write" in ParameterStore(f / "params.json").check()
    assert ParameterStore(tmp_path / "new" / "params.json").check() is None
    assert not list((tmp_path / "new").iterdir())                           # the probe is removed


def test_a_file_that_cannot_be_read_is_not_overwritten_by_a_save(tmp_path):
    p = tmp_path / "params.json"
    p.mkdir()                              # reading fails (EISDIR): the save must not go ahead
    with pytest.raises(IsADirectoryError):
        ParameterStore(p)._read(for_save=True)


def test_restore_says_what_was_taken_and_what_was_rejected(tmp_path):
    vc = vehicle_config()
    store = ParameterStore(tmp_path / "p.json")
    store.save(vc.id, {"velocity": {"accel_offset_x_mps2": 0.05, "accel_offset_x_var": 1e-4},
                       "inertial": {"rls": {"theta": [50.0, 0.5, 0.7], "P": np.eye(3).tolist()}},
                       "brake_torque": {"rls": {"theta": [1.0], "P": [[1.0]], "n_updates": "many"}}})
    vel, inert, brake = default_estimators(vc)[:1] + [e for e in default_estimators(vc)
                                                      if e.name in ("inertial", "brake_torque")]
    done, rejected = restore_checked([vel, inert, brake], store, vc.id)
    assert done == ["velocity"] and sorted(rejected) == ["brake_torque", "inertial"]
    assert vel.offset == 0.05


class _Raises:
    name = "raises"

    def load_state(self, st):
        raise ValueError("cannot take this")


def test_an_estimator_raising_on_its_state_is_rejected_not_raised(tmp_path):
    store = ParameterStore(tmp_path / "p.json")
    store.save("car", {"raises": {"x": 1.0}})
    assert restore_checked([_Raises()], store, "car") == ([], ["raises"])


def test_rls_state_with_a_bad_count_is_rejected_whole():
    from canest.estimators.rls import RecursiveLeastSquares
    r = RecursiveLeastSquares([1.0, 2.0], [1.0, 1.0])
    assert not r.load_state({"theta": [3.0, 4.0], "P": np.eye(2).tolist(), "n_updates": "x"})
    assert r.theta.tolist() == [1.0, 2.0]


# ---- when to save: SavePolicy on a fake clock ------------------------------------------------
def snap(value=1.0, std=0.1, valid=True):
    return {"mass_kg": (value, std, valid)}


def test_save_policy_saves_every_interval_without_changes():
    pol = SavePolicy(30.0, 10.0)
    pol.start(0.0, snap())
    assert pol.due(29.9, snap()) is None
    assert pol.due(30.0, snap()) == "periodic"
    pol.saved(30.0, snap())
    assert pol.due(59.0, snap()) is None and pol.due(60.0, snap()) == "periodic"


def test_save_policy_saves_early_on_a_significant_change_but_not_before_the_minimum():
    pol = SavePolicy(30.0, 10.0)
    pol.start(0.0, snap(1.0, 0.1))
    moved = snap(1.25, 0.1)                                  # more than its std
    assert pol.due(9.9, moved) is None                       # not sooner than 10 s
    assert "mass_kg moved" in pol.due(10.0, moved)
    pol.saved(10.0, moved)
    assert pol.due(25.0, snap(1.3, 0.1)) is None             # less than its std since that save
    assert pol.due(25.0, snap(1.3, 0.1, valid=False)) == "mass_kg invalid"
    assert pol.due(25.0, {**moved, "brake_gain_fl": (1e-4, 1e-5, True)}) == "brake_gain_fl valid"
    assert pol.due(25.0, {**moved, "brake_gain_fl": (1e-4, 1e-5, False)}) is None
    assert pol.due(25.0, snap(float("nan"), float("nan"))) is None   # no number: not a move


def test_save_policy_drift_below_the_std_adds_up_since_the_last_save():
    pol = SavePolicy(30.0, 10.0)
    pol.start(0.0, snap(1.0, 0.1))
    for t in range(1, 30):
        v = 1.0 + 0.006 * t                                  # 0.006 per second, far below the std
        if pol.due(float(t), snap(v)):
            break
    assert t == 17 and pol.due(float(t), snap(v)).startswith("mass_kg moved")


def test_learning_lost_at_a_kill_is_bounded_by_the_interval():
    """A changing parameter, a save whenever the policy says, a kill at any time: the newest
    saved state is never older than the interval (30 s), and saves never come closer than 10 s."""
    rng = np.random.default_rng(5)
    pol = SavePolicy(30.0, 10.0)
    pol.start(0.0, snap(0.0))
    saves, v = [0.0], 0.0
    for k in range(1, 36000):                                # an hour at 0.1 s
        t = k * 0.1
        v += rng.normal(0.0, 0.02)                           # learning moves the value
        s = snap(v, 0.1, rng.random() > 0.001)
        if pol.due(t, s):
            pol.saved(t, s)
            saves.append(t)
        assert t - saves[-1] <= 30.0 + 1e-9
    gaps = np.diff(saves)
    assert gaps.min() >= 10.0 - 1e-9 and gaps.max() <= 30.0 + 1e-9
    assert gaps.mean() < 25.0                                # the early saves happened


def test_learned_snapshot_reads_only_each_estimators_own_learned_estimates():
    from canest.estimators.base import Estimate
    vc = vehicle_config()
    chain = default_estimators(vc)
    latest = {"mass_kg": Estimate("mass_kg", 2000.0, 50.0, True, 1.0, "inertial"),
              "accel_offset_x_mps2": Estimate("accel_offset_x_mps2", 0.1, 0.01, False, 1.0, "other"),
              "v_x": Estimate("v_x", 10.0, 0.1, True, 1.0, "velocity")}
    assert learned_snapshot(chain, latest) == {"mass_kg": (2000.0, 50.0, True)}
    assert all(e.learned for e in chain if e.state_dict())   # every persisted estimator names them
