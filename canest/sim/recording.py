"""Write a simulated drive: the CAN log a logger on the bus would record, and the truth.

Files for ``--out recordings/NAME.log``:

- ``NAME.log`` — the frames on channel ``can0``, in the format of the suffix (``.log`` candump,
  ``.log.gz``, ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.mcap``, …:
  :func:`canest.io.writers.write_log`).
- ``NAME.truth.json`` — scalar truth (parameters, load cases, road segments with their time and
  distance ranges, excitation windows with the truth slip stiffness, sensor errors).
- ``NAME.truth.csv`` (``.truth.csv.gz`` when asked) — the truth time series, by default at the
  kernel's 100 Hz truth rate, or decimated to ``truth_rate_hz`` (the shipped recordings: 10 Hz).
- For ``.mcap`` the MCAP holds the truth too, next to the raw frames (``/can/frame_batches``):
  ``/truth`` one message per truth row (the CSV's columns as numbers, the same values as the CSV
  to its printed resolution, schema ``canest.SimTruth``) and ``/truth/meta`` one message holding
  the ``.truth.json`` document (schema ``canest.SimTruthMeta``). canest's MCAP frame readers skip
  both. :func:`read_mcap_truth` reads them back.

One clock: the log's timestamps and the truth's ``t`` are UNIX seconds, ``t = T0 + t_sim`` with
``T0 = 1_700_000_000.0``; ``t_sim`` is in the truth too.
"""
from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from .. import __version__
from ..frame import FrameBatch
from ..io.writers import TopicMessage, write_log, write_text
from .params import WHEELS
from .sensors import MessageFrames, build_frames
from .tyre import cornering_stiffness
from .vehicle import TRUTH, TRUTH_COLUMNS

T0 = 1_700_000_000.0
CHANNEL = "can0"


def truth_paths(out: Path, gzip_csv: bool = False) -> tuple[Path, Path]:
    name = out.name
    for suf in (".gz", ".zst", ".log", ".asc", ".blf", ".csv", ".trc", ".mf4", ".mcap", ".txt", ".db"):
        if name.endswith(suf):
            name = name[: -len(suf)]
    return out.with_name(name + ".truth.json"), out.with_name(name + ".truth.csv" + (".gz" if gzip_csv else ""))


def merge_frames(frames: list[MessageFrames], t0: float = T0):
    """All messages in time order: (t, id, is_extended, dlc, data (N, 8))."""
    t = np.concatenate([f.t for f in frames]) + t0
    ids = np.concatenate([np.full(len(f.t), f.frame_id, np.uint32) for f in frames])
    ext = np.concatenate([np.full(len(f.t), f.is_extended, bool) for f in frames])
    width = max(f.data.shape[1] for f in frames)
    data = np.zeros((len(t), width), np.uint8)
    dlc = np.zeros(len(t), np.uint8)
    k = 0
    for f in frames:
        m = len(f.t)
        data[k:k + m, :f.data.shape[1]] = f.data
        dlc[k:k + m] = f.data.shape[1]
        k += m
    order = np.argsort(t, kind="stable")
    return t[order], ids[order], ext[order], dlc[order], data[order]


def frame_batch(t, ids, ext, dlc, data) -> FrameBatch:
    """The merged frames (:func:`merge_frames`) as a batch on the simulator's one channel."""
    return FrameBatch(timestamp=t, channel=np.zeros(len(t), np.int16), channels=[CHANNEL],
                      arbitration_id=ids, is_extended=ext, is_fd=np.zeros(len(t), bool),
                      dlc=dlc, data=data)


TRUTH_TOPIC = "/truth"
TRUTH_META_TOPIC = "/truth/meta"


def _truth_schema(cols) -> dict:
    from ..io.mcap_schemas import TIME

    props = {"timestamp": TIME}
    # one type per field, as Foxglove's schema reader takes it: a value that is not finite is
    # written null (the Plot panel leaves a gap)
    props.update({c: {"type": "number"} for c in cols})
    return {"title": "canest.SimTruth", "type": "object", "properties": props,
            "description": "simulator truth, one row of NAME.truth.csv (SI units, see /truth/meta "
                           "'conventions'; null where a value is not finite); t is UNIX seconds on "
                           "the log's clock"}


def _truth_meta_schema() -> dict:
    from ..io.mcap_schemas import TIME

    return {"title": "canest.SimTruthMeta", "type": "object",
            "properties": {"timestamp": TIME,
                           "truth": {"type": "object", "properties": {},
                                     "description": "the NAME.truth.json document"}},
            "description": "the NAME.truth.json document (format canest-sim-truth/1)"}


def truth_messages(cols, rows, meta) -> tuple[list[TopicMessage], Iterator[TopicMessage]]:
    """The truth as MCAP topics: ``/truth/meta`` (the ``.truth.json`` document, written before the
    frames) and one ``/truth`` message per row (in time order, among the frames)."""
    from ..io.mcap import json_number, json_time

    ti = cols.index("t")
    t_first = float(rows[0, ti]) if len(rows) else T0
    head = [TopicMessage(TRUTH_META_TOPIC, "canest.SimTruthMeta", t_first,
                         {"timestamp": json_time(t_first), "truth": meta}, _truth_meta_schema())]
    schema = _truth_schema(cols)

    def rows_():
        for row in rows:
            msg = {"timestamp": json_time(float(row[ti]))}
            msg.update({c: json_number(v) for c, v in zip(cols, row.tolist())})
            yield TopicMessage(TRUTH_TOPIC, "canest.SimTruth", float(row[ti]), msg, schema)

    return head, rows_()


# --------------------------------------------------------------------------------------------
def truth_stride(run, rate_hz: Optional[float]) -> int:
    """Rows of the kernel's truth series per written row for ``rate_hz`` (None: every row)."""
    tt = run.out.truth[:, TRUTH["t"]]
    native = 1.0 / (tt[1] - tt[0]) if len(tt) > 1 else 100.0
    if rate_hz is None:
        return 1
    k = native / rate_hz
    if rate_hz <= 0 or rate_hz > native + 1e-9 or abs(k - round(k)) > 1e-6:
        raise ValueError(f"truth rate {rate_hz:g} Hz: must divide the kernel's {native:.0f} Hz "
                         f"(e.g. {native:.0f}, {native / 2:.0f}, {native / 5:.0f}, {native / 10:.0f})")
    return int(round(k))


def truth_table(run, t0: float = T0, rate_hz: Optional[float] = None) -> tuple[list[str], np.ndarray]:
    """The truth time series with absolute time, sim time and seat occupancy columns; with
    ``rate_hz`` every k-th row of the kernel's 100 Hz series (samples, not averages: each row is
    the state at its time; the physics itself always runs at 1 ms)."""
    tr = run.out.truth[:: truth_stride(run, rate_hz)]
    seats = [s for s, _x, _y in run.params.seats]
    occ = np.zeros((tr.shape[0], len(seats)))
    t = tr[:, TRUTH["t"]]
    for t_change, load, _ in run.out.load_changes:
        for j, s in enumerate(seats):
            occ[t >= t_change, j] = 1.0 if load.occupied(s) else 0.0
    # the body's roll and pitch on its suspension (what the IMU is tilted by; 0 unless enabled)
    from .sensors import SensorModels

    phi, thb, _, _ = SensorModels(run, run.seed).body_angles()
    rows = np.minimum(np.round(t / run.out.dt).astype(int), len(phi) - 1)
    cols = (["t", "t_sim"] + TRUTH_COLUMNS[1:] + ["body_roll", "body_pitch"]
            + ["occupied_" + s for s in seats])
    table = np.column_stack([t + t0, t, tr[:, 1:], phi[rows], thb[rows], occ])
    return cols, table


_FORMATS = (   # fixed resolutions, far below any sensor's, that compress well
    (("slip_stiffness",), "%.0f"),                  # N per unit slip
    (("slip",), "%.6f"),                            # slip ratio and slip angle (rad)
    (("fx", "fy", "fz", "f_", "brake_torque", "drive_torque"), "%.1f"),   # N, N·m
    (("brake_gain",), "%.5e"),                      # N·m/Pa
    (("brake_pressure",), "%.0f"),                  # Pa
    (("motor_torque",), "%.3f"),                    # N·m
    (("motor_speed", "omega"), "%.4f"),             # rad/s
    (("x_east", "y_north", "distance"), "%.3f"),    # m
    (("heading", "grade", "delta", "yaw_rate", "yaw_acc", "body_"), "%.6f"),
    (("v_x", "v_y", "a_x", "a_y"), "%.5f"),
    (("mu",), "%.3f"),
    (("mass", "yaw_inertia"), "%.2f"),
    (("l_f", "cog_y", "cog_height"), "%.5f"),
    (("occupied",), "%d"),
)


def _column_format(col: str) -> str:
    if col in ("t", "t_sim"):
        return "%.2f"                                # rows are on the 10 ms grid
    for prefixes, fmt in _FORMATS:
        if col.startswith(prefixes):
            return fmt
    return "%.7g"


def truth_csv_text(cols, table) -> str:
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    fmt = [_column_format(c) for c in cols]
    np.savetxt(buf, table, fmt=fmt, delimiter=",")
    return buf.getvalue()


def write_truth_csv(path: Path, cols, table) -> str:
    text = truth_csv_text(cols, table)
    write_text(path, text)           # compressed by its suffix
    return text


def _excitation_truth(run, ex: dict, t0: float) -> dict:
    tr = run.out.truth
    t = tr[:, TRUTH["t"]]
    m = (t >= ex["t_start"]) & (t <= ex["t_end"])
    c = lambda name: tr[m, TRUTH[name]]
    mu = 0.5 * (c("mu_fl") + c("mu_fr"))
    fz = c("fz_fl") + c("fz_fr")
    fx = c("fx_front")
    util = np.abs(fx) / np.maximum(mu * fz, 1e-9)
    P = run.params.tyre
    peak = sum(c("mu_" + w) * c("fz_" + w) * (1 + P.pdx2 * (c("fz_" + w) - P.fz0) / P.fz0)
               for w in ("fl", "fr")) / np.maximum(fz, 1e-9)
    d = dict(ex)
    d.update(t_start=ex["t_start"] + t0, t_end=ex["t_end"] + t0, t_start_sim=ex["t_start"],
             t_end_sim=ex["t_end"],
             mu=float(np.round(mu.mean(), 6)),
             slip_stiffness_n=float(c("slip_stiffness_front").mean()),
             slip_stiffness_n_per_wheel={"fl": float(c("slip_stiffness_fl").mean()),
                                         "fr": float(c("slip_stiffness_fr").mean())},
             fz_axle_n=float(fz.mean()),
             peak_friction_coeff=float(peak.mean()),
             fx_axle_max_n=float(np.abs(fx).max()),
             max_friction_utilization=float(util.max()),
             max_slip=float(max(c("slip_fl").max(), c("slip_fr").max())),
             rear_slip_min=float(min(c("slip_rl").min(), c("slip_rr").min())),
             samples_100hz=int(m.sum()))
    return d


def truth_json(run, t0: float = T0, files: Optional[dict] = None,
               rate_hz: Optional[float] = None) -> dict:
    """The ``.truth.json`` document: the run, the conventions, the vehicle and its load cases,
    brakes, motors, sensors, tyre, road, excitation windows and manoeuvres."""
    p, tr, sc = run.params, run.out.truth, run.scenario
    t = tr[:, TRUTH["t"]]
    first = run.out.load_changes[0][2]
    fz_static = first.static_wheel_loads(p)
    return {
        "format": "canest-sim-truth/1",
        "generator": f"canest {__version__} canest.sim",
        "scenario": sc.name,
        "description": sc.description,
        "seed": run.seed,
        "duration_s": run.duration_s,
        "t0": t0,
        "clock": "log timestamps and truth 't' are UNIX seconds: t = t0 + t_sim",
        "dt_s": run.out.dt,
        "truth_rate_hz": (round(1.0 / (t[1] - t[0]) / truth_stride(run, rate_hz))
                          if len(t) > 1 else None),
        "files": files or {},
        "conventions": dict(CONVENTIONS),
        "vehicle": _vehicle_truth(p, first, fz_static),
        "load_cases": _load_cases_truth(run, t0),
        "brakes": _brakes_truth(p, tr),
        "motors": _motors_truth(p),
        "sensors": _sensors_truth(p.sensors),
        "tyre": _tyre_truth(p, fz_static),
        "road": {"segments": _road_segments_truth(run, t0),
                 "grade_points": [list(g) for g in sc.road.grade_points],
                 "wind_east_north_mps": list(sc.wind_east_north_mps)},
        "excitations": [_excitation_truth(run, ex, t0) for ex in run.excitations],
        "manoeuvres": [dict(kind=m["kind"], t_start=m["t_start"] + t0,
                            t_end=(m["t_end"] if m["t_end"] is not None else run.duration_s) + t0,
                            params=_jsonable(m["params"])) for m in run.manoeuvres],
    }


# how to read the truth (the document's "conventions")
CONVENTIONS = {
    "axes": "ISO 8855 vehicle axes at the CoG: x forward, y left, z up; yaw rate CCW positive",
    "slip": "kinematic slip ratio (omega r − v_cx)/|v_cx| (v floor 0.1 m/s), positive when "
            "driving; the thesis' sigma_x in eq. 3.36 has the opposite sign",
    "slip_angle": "−atan(v_cy/|v_cx|) in the wheel frame, rad; F_y positive to the left",
    "fx": "tyre slip force in the wheel frame; rolling resistance f_r F_z is a separate "
          "contact force (so eq. 3.30/3.31's F_x = fx − f_r F_z)",
    "a_x": "acceleration of the CoG along body x (v_x' − r v_y), without gravity",
    "grade": "road pitch angle theta = atan(rise/run), uphill positive",
    "road_segments": "distance ranges along the path; t_start/t_end are when the CoG is on "
                     "the segment (each wheel meets it at its own position: mu_<wheel>)",
    "slip_stiffness": "dF_x/dslip at slip = 0 of the truth tyre at its load and slip angle "
                      "(N per unit slip): the C_Fsigma_x of the brush model (eq. 3.36)",
    "brake_torque": "friction brake torque on the wheel, positive against forward rotation",
    "drive_torque": "motor torque at the wheel (gear ratio, open differential: half each)",
    "heading": "rad counter-clockwise from east; gps_heading on CAN is the compass course",
    "pitch_rate_can": "ISO 8855: positive nose-down (climbing onto a steeper grade is negative)",
    "body_roll_pitch": "body_roll (right side down > 0) and body_pitch (nose down > 0) of the "
                       "body on its suspension, rad; they tilt only the IMU (see sensors)",
}


def _load_cases_truth(run, t0: float) -> list[dict]:
    """Each load case (the start's and each change at a stop): occupants, seatbelts, inertia."""
    seats = [s for s, _x, _y in run.params.seats]
    load_cases = []
    for t_change, load, inr in run.out.load_changes:
        load_cases.append(dict(
            t=t_change + t0, t_sim=t_change, occupants={k: v for k, v in load.occupants.items() if v > 0},
            cargo_kg=load.cargo_kg, seatbelts={s: bool(load.occupied(s)) for s in seats},
            mass_kg=inr.mass_kg, cog_to_front_axle_m=inr.cog_x_m, cog_lateral_m=inr.cog_y_m,
            cog_height_m=inr.cog_height_m, yaw_inertia_kgm2=inr.yaw_inertia_kgm2))
    return load_cases


def _road_segments_truth(run, t0: float) -> list[dict]:
    """Each road segment: its distance range and surface, and when the CoG was on it."""
    tr, sc = run.out.truth, run.scenario
    t = tr[:, TRUTH["t"]]
    dist = tr[:, TRUTH["distance"]]
    segs = []
    starts = [s.start_m for s in sc.road.segments]
    for i, s in enumerate(sc.road.segments):
        end = starts[i + 1] if i + 1 < len(starts) else None
        inside = (dist >= s.start_m) & ((dist < end) if end is not None else True)
        if i == 0:
            inside |= dist < s.start_m
        tt = t[inside]
        segs.append(dict(start_m=s.start_m, end_m=end, surface=s.surface, mu=s.mu_left_value,
                         mu_right=s.mu_right_value, slip_stiffness_scale=s.kscale,
                         t_start=float(tt[0] + t0) if len(tt) else None,
                         t_end=float(tt[-1] + t0) if len(tt) else None))
    return segs


def _vehicle_truth(p, first, fz_static) -> dict:
    """The vehicle's parameters (mass, CoG and yaw inertia of the first load case)."""
    return {
        "mass_kg": first.mass_kg,
        "curb_mass_kg": p.curb_mass_kg,
        "rolling_resistance_coeff": p.rolling_resistance,
        "drag_area_m2": p.drag_area_m2,
        "air_density_kg_m3": p.air_density,
        "cog_to_front_axle_m": first.cog_x_m,
        "cog_lateral_m": first.cog_y_m,
        "cog_height_m": first.cog_height_m,
        "yaw_inertia_kgm2": first.yaw_inertia_kgm2,
        "wheel_inertia_kgm2": p.wheel_inertia_kgm2,
        "wheelbase_m": p.wheelbase_m,
        "track_width_m": p.track_width_m,
        "wheel_radius_m": p.wheel_radius_m,
        "rolling_radii_m": dict(zip(WHEELS, p.radii)),
        "steering_ratio": p.steering_ratio,
        "roll_stiffness_share_front": p.roll_stiffness_front,
        "static_wheel_loads_n": dict(zip(WHEELS, fz_static)),
        "note": "mass, cog and yaw inertia change with the load cases below; the time series "
                "has mass, l_f, cog_y, cog_height, yaw_inertia per row",
    }


def _brakes_truth(p, tr) -> dict:
    """The brakes: gains, their fade and the range they spanned, lags, pressure sensors."""
    bg = {w: tr[:, TRUTH["brake_gain_" + w]] for w in WHEELS}
    S = p.sensors
    return {
        "gain_nm_per_pa": dict(zip(WHEELS, p.brakes.gain_nm_per_pa)),
        "gain_reference_temp_c": p.brakes.reference_temp_c,
        "fade_per_kelvin": p.brakes.fade_per_kelvin,
        "gain_range_nm_per_pa": {w: [float(bg[w].min()), float(bg[w].max())] for w in WHEELS},
        "pressure_time_constant_s": p.brakes.pressure_time_constant_s,
        "torque_time_constant_s": p.brakes.torque_time_constant_s,
        "pressure_sensor_offset_pa": dict(zip(WHEELS, S.pressure_offset_pa)),
        "pressure_sensor_noise_pa": S.pressure_noise_pa,
        "note": "brake_torque = gain(T_disc) * pressure (lagged); the gain drifts with disc "
                "temperature, its value at every row is brake_gain_<wheel>",
    }


def _motors_truth(p) -> dict:
    """Each axle's motor: gear, torque reporting errors, lag and limits."""
    m_f, m_r = p.front, p.rear
    return {ax: {"gear_ratio": m.gear_ratio, "torque_gain_error": m.torque_gain_error,
                 "torque_offset_nm": m.torque_offset_nm, "torque_noise_nm": m.torque_noise_nm,
                 "time_constant_s": m.time_constant_s, "torque_max_nm": m.torque_max_nm,
                 "power_max_w": m.power_max_w,
                 "reported": "(1 + torque_gain_error) * true + torque_offset_nm + noise"}
            for ax, m in (("front", m_f), ("rear", m_r))}


def _sensors_truth(S) -> dict:
    """The sensors' errors: IMU mounting, body motion, biases and noise, GPS, frame timing."""
    return {
        "imu_position_m": {"x_behind_front_axle": S.imu_x_m, "y_left": S.imu_y_m},
        "imu_mount_pitch_rad": S.imu_mount_pitch_rad,
        "imu_mount_roll_rad": S.imu_mount_roll_rad,
        "imu_mount_yaw_rad": S.imu_mount_yaw_rad,
        "body_roll_gradient_rad_per_g": S.body_roll_gradient_rad_per_g,
        "body_pitch_gradient_rad_per_g": S.body_pitch_gradient_rad_per_g,
        "body_frequency_hz": S.body_frequency_hz,
        "body_damping_ratio": S.body_damping_ratio,
        "accel_bias_mps2": dict(zip("xyz", S.accel_bias)),
        "accel_noise_mps2": S.accel_noise,
        "gyro_bias_rad_s": dict(zip(("roll", "pitch", "yaw"), S.gyro_bias_rad_s)),
        "gyro_noise_rad_s": S.gyro_noise_rad_s,
        "wheel_speed_noise_mps": S.wheel_speed_noise_mps,
        "wheel_speed_zero_below_mps": S.wheel_speed_cutoff_mps,
        "wheel_speed_teeth": S.wheel_teeth,
        "wheel_speed_timeout_s": S.wheel_speed_timeout_s,
        "gps_dropouts_s": [list(d) for d in S.gps_dropouts_s],
        "steering_noise_rad": S.steering_noise_rad,
        "gps_latency_s": S.gps_latency_s,
        "gps_position_noise_m": S.gps_pos_noise_m,
        "gps_speed_noise_mps": S.gps_speed_noise_mps,
        "gps_origin_deg": list(S.gps_origin_deg),
        "frame_tx_latency_s": S.tx_latency_s,
        "frame_jitter_s": S.jitter_s,
    }


def _tyre_truth(p, fz_static) -> dict:
    """The tyre model, its coefficients and static cornering stiffnesses."""
    T = p.tyre
    return {
        "model": "Magic Formula, combined slip (Pacejka 2012 §4.3.2, no shifts), mu scales the "
                 "peak, the surface scales the stiffness; first-order relaxation",
        "coefficients": {k: getattr(T, k) for k in T.__dataclass_fields__},
        "ky_scale_front": p.ky_scale_front, "ky_scale_rear": p.ky_scale_rear,
        "cornering_stiffness_static_n_per_rad": {
            w: float(cornering_stiffness(T, fz_static[i], p.ky_scale_front if i < 2 else p.ky_scale_rear))
            for i, w in enumerate(WHEELS)},
    }


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def write_recording(run, out: Path, gzip_csv: Optional[bool] = None, t0: float = T0,
                    truth_rate_hz: Optional[float] = None) -> dict:
    """Write the log and the truth next to it (and, for ``.mcap``, inside it); returns {kind: path}.

    ``truth_rate_hz``: rate of the written truth series (default: every 10 ms kernel row)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    truth_stride(run, truth_rate_hz)                      # a bad rate fails before any file is written
    frames = build_frames(run, run.seed)
    t, ids, ext, dlc, data = merge_frames(frames, t0)
    gz = out.name.endswith(".gz") if gzip_csv is None else gzip_csv
    jpath, cpath = truth_paths(out, gz)
    cols, table = truth_table(run, t0, truth_rate_hz)
    text = write_truth_csv(cpath, cols, table)
    files = {"log": out.name, "truth_csv": cpath.name, "frames": int(len(t))}
    is_mcap = out.name.lower().endswith(".mcap")
    if is_mcap:
        files["truth_topics"] = [TRUTH_TOPIC, TRUTH_META_TOPIC]
    meta = _jsonable(truth_json(run, t0, files, truth_rate_hz))
    head, messages = [], []
    if is_mcap:
        # the values exactly as the CSV prints them, so both truth files agree
        rows = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
        head, messages = truth_messages(cols, rows, meta)
    write_log(out, frame_batch(t, ids, ext, dlc, data), head, messages)
    jpath.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    return {"log": out, "truth_json": jpath, "truth_csv": cpath, "frames": len(t)}


def read_mcap_truth(path) -> tuple[dict[str, np.ndarray], Optional[dict]]:
    """The ``/truth`` series ({column: array}, time-ordered) and the ``/truth/meta`` document of
    an MCAP written by ``canest simulate``; ({}, None) when it holds no truth."""
    from ..io.mcap import iter_mcap_records

    rows: list[dict] = []
    meta = None
    for topic, _schema, _t, data in iter_mcap_records(path):
        if topic == TRUTH_TOPIC:
            rows.append(json.loads(data))
        elif topic == TRUTH_META_TOPIC:
            meta = json.loads(data).get("truth")
    if not rows:
        return {}, meta
    cols = [c for c in rows[0] if c != "timestamp"]
    series = {c: np.array([np.nan if r.get(c) is None else r[c] for r in rows], float) for c in cols}
    order = np.argsort(series["t"], kind="stable")
    return {c: v[order] for c, v in series.items()}, meta
