"""Fault injection through the whole per-frame pipeline on a simulated drive: checksum errors,
counter jumps, duplicated frames, a frozen wheel-speed sensor, a dead bus section, GPS dropout and
the logger clock going backwards. At every tick every estimator keeps a correct valid flag and
never publishes NaN as valid; v_x recovers when the fault clears; every frame is accounted for.

The fault matrix at the end (``test_fault_matrix_every_estimator``) injects each fault
(stale signal, counter jumps, checksum errors, NaN values, out-of-range values, frozen wheel speed,
GPS dropout, time backwards / jumping, duplicated frames, a silent bus) and checks every estimate
of every estimator in the chain against the simulator's truth and the clean run."""
import collections
import gzip
import math

import numpy as np
import pytest

from canest.config import load_config
from canest.decode import checksum as cks
from canest.frame import Frame
from canest.io.sources import iter_recording
from canest.pipeline import LivePipeline

from conftest import ROOT
from fault_helpers import DB, FAULTS, GPSP, GPSV, WS, make_fault, run_frames, with_data as _with_data

REC = ROOT / "recordings" / "mixed_light.log.gz"


@pytest.fixture(scope="module")
def frames():
    out = []
    for r in iter_recording(REC):
        out += list(r.batch.frames())
        if out and out[-1].timestamp - out[0].timestamp > 40.0:
            break
    t0 = out[0].timestamp
    return [f for f in out if f.timestamp - t0 <= 40.0]


def _run(loaded, frames):
    pipe = LivePipeline(loaded)
    ticks = []

    def on_est(t, outs):
        for _name, ests in outs:
            for e in ests:
                # the invariant every fault must keep: a valid estimate is a finite number
                assert not (e.valid and not math.isfinite(e.value)), (t, e)
        vx = pipe.chain.latest.get("vx_mps")
        ticks.append((t, vx.valid if vx else False, vx.value if vx else math.nan,
                      pipe.bus.latest("wheel_speed_fl", t).valid))

    pipe.on_estimates.append(on_est)
    for f in frames:
        pipe.process(f)
    st = pipe.decoder.stats
    assert st.frames == len(frames) == st.decoded + st.invalid + st.unknown
    return pipe, np.array(ticks)


def _vx_ok_after(ticks, t, within=1.0):
    after = ticks[(ticks[:, 0] > t + within) & (ticks[:, 0] < t + within + 5)]
    return len(after) > 0 and after[:, 1].all()


def test_clean_drive_baseline(demo_config_path, frames):
    pipe, ticks = _run(load_config(demo_config_path), frames)
    assert pipe.decoder.stats.invalid == 0
    assert ticks[ticks[:, 0] > ticks[0, 0] + 2, 1].mean() > 0.99


def test_checksum_errors_counter_jumps_and_duplicates(demo_config_path, frames):
    t0 = frames[0].timestamp
    bad = []
    n_cks = n_dup = 0
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id == WS and 10 < rel < 12:
            d = bytearray(f.data)
            d[7] ^= 0xA5           # corrupt checksum
            bad.append(_with_data(f, d))
            n_cks += 1
            continue
        bad.append(f)
        if f.arbitration_id == WS and 20 < rel < 21:
            bad.append(Frame(f.timestamp + 1e-4, f.channel, f.arbitration_id, False, False, f.data))  # duplicate
            n_dup += 1
    pipe, ticks = _run(load_config(demo_config_path), bad)
    st = pipe.decoder.stats
    assert st.by_message["can0:WHEEL_SPEEDS"]["checksum"] == n_cks
    assert st.by_message["can0:WHEEL_SPEEDS"]["counter"] >= n_dup
    # during the checksum burst the wheel speeds are invalid for the estimators; after it v_x is back
    burst = ticks[(ticks[:, 0] > t0 + 10.1) & (ticks[:, 0] < t0 + 11.9)]
    assert len(burst) > 100 and not burst[:, 3].any()
    assert _vx_ok_after(ticks, t0 + 12) and _vx_ok_after(ticks, t0 + 21)


@pytest.fixture(scope="module")
def baseline(frames):
    return _run(load_config(ROOT / "config" / "demo-ev.toml"), frames)[1]


def test_frozen_wheel_sensor_and_dead_section(demo_config_path, frames, baseline):
    t0 = frames[0].timestamp
    ws = DB.get_message_by_name("WHEEL_SPEEDS")
    out = []
    frozen = None
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id == WS and 8 < rel < 14:
            # FL frozen at its value at 8 s; the frame stays well-formed (counter, CRC)
            sig = ws.decode(f.data, decode_choices=False)
            if frozen is None:
                frozen = sig["WHEEL_SPEED_FL"]
            sig["WHEEL_SPEED_FL"] = frozen
            d = bytearray(ws.encode(sig))
            cks.fill(WS, d, 7, "crc8_sae_j1850")
            f = _with_data(f, d)
        if 25 < rel < 27:
            continue  # the whole bus silent for 2 s
        out.append(f)
    pipe, ticks = _run(load_config(demo_config_path), out)
    assert pipe.decoder.stats.invalid == 0  # a frozen sensor is not a CAN fault
    # ticks follow frame time: a silent bus longer than the gap limit (1 s) has no ticks, and the
    # grid restarts with the first frame after it
    assert len(ticks[(ticks[:, 0] > t0 + 25.2) & (ticks[:, 0] < t0 + 26.8)]) == 0
    assert _vx_ok_after(ticks, t0 + 14) and _vx_ok_after(ticks, t0 + 27)
    # while FL is frozen, v_x stays with the clean run's (the frozen wheel is not believed)
    sel = (ticks[:, 0] > t0 + 9) & (ticks[:, 0] < t0 + 14)
    ref = np.interp(ticks[sel, 0], baseline[:, 0], baseline[:, 2])
    assert np.max(np.abs(ticks[sel, 2] - ref)) < 0.3


def test_gps_dropout_and_clock_reset(demo_config_path, frames):
    t0 = frames[0].timestamp
    out = []
    for f in frames:
        rel = f.timestamp - t0
        if f.arbitration_id in (GPSV, GPSP) and 5 < rel < 25:
            continue  # 20 s without GNSS
        if rel > 30:
            # logger clock reset: time jumps back by an hour and goes on from there
            f = Frame(f.timestamp - 3600.0, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data)
        out.append(f)
    pipe, ticks = _run(load_config(demo_config_path), out)
    # counters across the reset are checked against a message timeout: the first frame after
    # the jump back may be flagged, nothing else
    assert pipe.decoder.stats.invalid <= 12
    assert _vx_ok_after(ticks, t0 + 6)
    after = ticks[(ticks[:, 0] > t0 - 3600 + 32) & (ticks[:, 0] < t0 - 3600 + 38)]
    assert len(after) > 100 and after[:, 1].all()


# ---- the fault matrix: every fault × every estimator of the chain ---------------------------------
# The faults are tests/fault_helpers.py's (shared with tests/test_fault_recovery.py). Each is injected into the 40 s drive between FAULT[0] and FAULT[1] s (relative); every
# estimate of every estimator is recorded at every tick and checked against the simulator's truth
# (recordings/mixed_light.truth.csv.gz) and against the clean run:
#   - a valid estimate is a finite number with a finite (or undefined) std, at every tick;
#   - a valid estimate is right: for every estimate with a truth column (v_x, slip, F_x, F_z, brake
#     gains, mass, l_f, I_z) its error never exceeds twice the clean run's worst error plus a floor;
#   - recovery: every estimate valid throughout the clean run's window RECOVER after the fault is
#     valid there in the faulted run too, and close to the clean run's value;
#   - an estimator that is invalid throughout the clean run (friction: no excitation in this
#     drive; planar l_f/I_z: not enough cornering) stays invalid: a fault never makes it valid.
FAULT = (10.0, 13.0)
RECOVER = (17.0, 24.0)
MATRIX_S = 24.5
CHAIN = ("velocity", "tyre_forces", "brake_torque", "inertial", "seatbelt", "planar_inertia", "friction")
TRUTH_COLUMNS = {"vx_mps": "v_x", **{f"slip_{w}": f"slip_{w}" for w in ("fl", "fr", "rl", "rr")},
                 **{f"fx_{w}_n": f"fx_{w}" for w in ("fl", "fr", "rl", "rr")},
                 **{f"fz_{w}_n": f"fz_{w}" for w in ("fl", "fr", "rl", "rr")},
                 **{f"brake_gain_{w}": f"brake_gain_{w}" for w in ("fl", "fr", "rl", "rr")},
                 "mass_kg": "mass", "cog_to_front_axle_m": "l_f", "yaw_inertia_kgm2": "yaw_inertia"}
# error floor per estimate (truth quantisation, and a filter's transient when its inputs return)
FLOOR = {"vx_mps": 0.15, "mass_kg": 40.0, "cog_to_front_axle_m": 0.05, "yaw_inertia_kgm2": 150.0}


@pytest.fixture(scope="module")
def truth():
    import csv
    with gzip.open(REC.with_name("mixed_light.truth.csv.gz"), "rt") as f:
        rows = list(csv.DictReader(f))
    cols = {k: np.array([float(r[k]) for r in rows]) for k in ["t", *set(TRUTH_COLUMNS.values())]}
    return cols


@pytest.fixture(scope="module")
def short(frames):
    """The first MATRIX_S seconds of the drive."""
    t0 = frames[0].timestamp
    return [f for f in frames if f.timestamp - t0 <= MATRIX_S]


@pytest.fixture(scope="module")
def clean(short):
    return run_frames(load_config(ROOT / "config" / "demo-ev.toml"), short)[1].arrays()


def _window(a, t0, win):
    return (a[:, 0] - t0 > win[0]) & (a[:, 0] - t0 < win[1])


# The out-of-range torque, wheel and accelerometer cases: inputs no physics explains must be
# dropped at once, else v_x follows an accelerometer stuck at +20 m/s² 20 m/s off while valid,
# a wheel-speed jump to 256 km/h gives a valid slip of 5.4 and F_x 13 kN off, and a full-scale
# motor torque a valid F_x 22 kN off.
# accel_x_slope (the accelerometer plausibility regression) refills only with acceleration
# variance; its recovery is a matter of driving, not of time
RECOVERY_EXEMPT = {"accel_x_slope"}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_matrix_every_estimator(fault, short, clean, truth):
    frames = short
    t0 = frames[0].timestamp
    # ticks are recorded on the drive's own clock (after a clock step too: fault_helpers.Recorder)
    rec = run_frames(load_config(ROOT / "config" / "demo-ev.toml"), frames,
                     make_fault(fault, t0, FAULT[0]))[1].arrays()
    checked = collections.Counter()
    problems = []
    for key, base in clean.items():
        src, name = key
        got = rec.get(key)
        assert got is not None and len(got), f"{fault}: {src}.{name} never published"
        # 1. a valid estimate is right (truth), at every tick of the faulted run
        col = TRUTH_COLUMNS.get(name)
        if col is not None:
            tv = np.interp(got[:, 0], truth["t"], truth[col])
            bv = np.interp(base[:, 0], truth["t"], truth[col])
            base_err = np.abs(base[:, 1] - bv)[base[:, 3] > 0]
            if len(base_err):
                err = np.abs(got[:, 1] - tv)[got[:, 3] > 0]
                lim = 2.0 * base_err.max() + FLOOR.get(name, 0.0)
                worst = err.max() if len(err) else 0.0
                if worst > lim:
                    problems.append(f"{src}.{name} valid but off by {worst:.4g} (clean run worst {base_err.max():.4g})")
                checked[src] += 1
        # 2. recovery: valid again after the fault, and at the clean run's value (not for the
        # excitation planner's state machine, which rightly aborts or re-arms on a fault)
        bw, gw = _window(base, t0, RECOVER), _window(got, t0, RECOVER)
        if src != "excitation" and name not in RECOVERY_EXEMPT and bw.sum() > 10 and base[bw, 3].all():
            if not (gw.sum() > 10 and got[gw, 3].mean() > 0.98):
                problems.append(f"{src}.{name} valid {got[gw, 3].mean():.0%} after the fault (clean: 100 %)")
                continue
            ref = np.interp(got[gw, 0], base[bw, 0], base[bw, 1])
            sd = np.nanmax(base[bw, 2]) if np.isfinite(base[bw, 2]).any() else 0.0
            dev = np.abs(got[gw, 1] - ref)[got[gw, 3] > 0]
            tol = max(3.0 * sd, 0.02 * np.nanmax(np.abs(base[bw, 1])), 1e-6)
            if not np.median(dev) <= tol:
                problems.append(f"{src}.{name} {np.median(dev):.4g} from the clean run after the fault (tol {tol:.3g})")
            checked[src] += 1
        # 3. never valid in the clean run → never made valid by a fault
        if not base[:, 3].any():
            if got[:, 3].any():
                problems.append(f"{src}.{name} became valid only under the fault")
            checked[src] += 1
    for est in CHAIN:
        assert checked[est] > 0, f"{fault}: nothing of {est} was checked"
    assert not problems, f"{fault}:\n  " + "\n  ".join(problems)
