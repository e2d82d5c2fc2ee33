"""Accuracy of the estimators on the simulator's recordings, against their truth.

For each ``recordings/NAME.truth.json`` (layout ``canest-sim-truth/1``, see
``canest/sim/recording.py``) the log it names is decoded with the config (default
``config/demo-ev.toml``), the ticks are built by sample-and-hold exactly as ``canest replay`` builds
them (:mod:`canest.pipeline`: decoder, :class:`~canest.signals.SeriesStore`, ``tick_grid``), the
default estimator chain is stepped over them, and every estimate is compared with the truth CSV
(interpolated to the tick times; both clocks are UNIX seconds).

Metrics:

- v_x: RMS error outside and inside the excitation windows (and while moving);
- mass, f_r, C_dA, l_f, I_z, brake gains: the final value against the truth (per row for the
  load-dependent ones), the reported std, and the fraction of 1 Hz checkpoints (after the estimate
  first becomes valid) with the truth inside ±2σ;
- F_x per wheel and F_y per axle (the older tables, labelled so): range-NRMSE = RMS error /
  (max - min of the truth) over the ticks where the estimate is valid and the car moves; F_z per
  wheel: RMS error / mean load; per-wheel F_y (distributed by the vertical load) as for the axles;
- the honesty contract (:mod:`honesty`, :mod:`honesty_report`): for every published numeric
  estimate the truth covers, per drive and pooled over the drives, over EVERY tick flagged valid
  (stops included): RMSE, NRMSE = RMSE / RMS of the truth, ±2σ / ±4σ coverage (time series:
  every valid tick; parameters: checkpoints every 30 s from the first valid tick; μ: each valid
  friction window), valid share, time to first valid, RMS std / RMSE, and the verdict against
  the targets. Written to ``docs/accuracy.md`` (``--honesty-out``) between
  ``<!-- honesty:begin/end -->`` (pooled) and ``<!-- honesty-drives:begin/end -->`` (per drive).

Usage::

    python benchmarks/estimator_accuracy.py [recordings/*.truth.json ...] [--config C]
        [--out docs/estimators.md] [--json results.json]
    python benchmarks/estimator_accuracy.py --long      # also the 5-minute drives

Writes the table into ``docs/estimators.md`` between the markers
``<!-- accuracy:begin -->`` and ``<!-- accuracy:end -->`` (creating the file if needed). With
``--long`` it first simulates ``benchmarks/scenarios/*.toml`` (five minutes of mixed driving at
each of three payloads, the issue's accuracy target, plus the driver-only car that the config's
nominal values describe) into a temporary directory with :mod:`canest.sim` and writes their table
between ``<!-- accuracy-long:begin/end -->``. Last, between ``<!-- accuracy-payload:begin/end -->``:
l_f and I_z per load case of every drive (seatbelt / nominal / planar, their ±2σ coverage, and
l_f from the axles' slip stiffness split as a candidate for the unladen reference), and the same
comparison from the load model alone (true mass given), which shows when the seatbelt method can
beat the nominal values at all.
"""
from __future__ import annotations

import argparse
import gzip
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from canest.config import load_config  # noqa: E402
from canest.decode import Decoder  # noqa: E402
from canest.estimators.base import TickInputs  # noqa: E402
from canest.estimators.chain import EstimatorChain, default_estimators  # noqa: E402
from canest.io.sources import iter_recording  # noqa: E402
from canest.pipeline import tick_grid  # noqa: E402
from canest.signals import SeriesStore  # noqa: E402
from honesty import Score  # noqa: E402
from honesty_report import drives_table, pooled_table, score_drive  # noqa: E402

WHEELS = ("fl", "fr", "rl", "rr")
BEGIN, END = "<!-- accuracy:begin -->", "<!-- accuracy:end -->"
BEGIN_LONG, END_LONG = "<!-- accuracy-long:begin -->", "<!-- accuracy-long:end -->"
BEGIN_PAYLOAD, END_PAYLOAD = "<!-- accuracy-payload:begin -->", "<!-- accuracy-payload:end -->"
BEGIN_HONESTY, END_HONESTY = "<!-- honesty:begin -->", "<!-- honesty:end -->"
BEGIN_DRIVES, END_DRIVES = "<!-- honesty-drives:begin -->", "<!-- honesty-drives:end -->"


def read_truth_csv(path: Path) -> dict[str, np.ndarray]:
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", encoding="ascii") as fh:
        cols = fh.readline().strip().split(",")
        data = np.loadtxt(fh, delimiter=",", ndmin=2)
    return {c: data[:, i] for i, c in enumerate(cols)}


def run_chain(log: Path, loaded, tick_hz: float = 100.0):
    """Decode ``log``, build ticks like ``canest replay``, run the chain; arrays per estimate."""
    decoder = Decoder.from_config(loaded)
    store = SeriesStore(loaded, decoder)
    times = []
    for res in iter_recording(log):
        b = res.batch
        if len(b):
            for c in decoder.decode_batch(b):
                store.add(c)
            times.append(b.timestamp)
    T = tick_grid(np.sort(np.concatenate(times)), tick_hz)
    chain = EstimatorChain(default_estimators(loaded))
    roles = [r for r in chain.roles if r in loaded.roles]
    cols = {r: store.sample(r, T) for r in roles}
    val: dict[str, np.ndarray] = {}
    std: dict[str, np.ndarray] = {}
    ok: dict[str, np.ndarray] = {}
    n = len(T)
    for i, t in enumerate(T):
        u = TickInputs(float(t), {r: float(c[0][i]) for r, c in cols.items()},
                       {r: bool(c[1][i]) for r, c in cols.items()},
                       {r: float(c[2][i]) for r, c in cols.items()})
        for _name, ests in chain.step(float(t), u):
            for e in ests:
                if e.name not in val:
                    val[e.name] = np.full(n, np.nan)
                    std[e.name] = np.full(n, np.nan)
                    ok[e.name] = np.zeros(n, bool)
                val[e.name][i], std[e.name][i], ok[e.name][i] = e.value, e.std, e.valid
    signals = {r: c[0] for r, c in cols.items()}
    return T, val, std, ok, chain, signals


def naive_batch(signals, vx_true, loaded, with_wheel_inertia: bool):
    """Batch least squares on eq. 3.32 with the raw accelerometer (no offset, no gating beyond
    'moving, not braking, straight'), optionally without the wheel-inertia term."""
    v = loaded.vehicle
    R = v.wheel_radius_m
    y = (signals["em_torque_front"] * v.gear_ratio_front + signals["em_torque_rear"] * v.gear_ratio_rear) / R
    if with_wheel_inertia:
        w = np.mean([signals[f"wheel_speed_{x}"] for x in WHEELS], axis=0)
        y = y - 4 * v.wheel_inertia_kgm2 * np.gradient(w, 0.01) / R
    p = np.max([signals.get(f"brake_pressure_{x}", np.zeros_like(y)) for x in WHEELS], axis=0)
    sel = (vx_true > 3) & (p < 0.3e5) & (np.abs(signals["steering_wheel_angle"] / v.steering_ratio) < 0.03)
    sel &= np.isfinite(y) & np.isfinite(signals["accel_x"])
    H = np.column_stack([signals["accel_x"], np.full_like(y, 9.80665), 0.6 * vx_true ** 2])
    if sel.sum() < 10:
        return math.nan, math.nan, math.nan
    m, mfr, cda = np.linalg.lstsq(H[sel], y[sel], rcond=None)[0]
    return float(m), float(mfr / m), float(cda)


def _rms(x) -> float:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def _nrmse(est, truth, sel) -> float:
    if sel.sum() < 10:
        return math.nan
    rng = truth[sel].max() - truth[sel].min()
    return _rms(est[sel] - truth[sel]) / rng if rng > 0 else math.nan


def _param(name, val, std, ok, truth_series, T):
    """Final value, error, std and ±2σ coverage at 1 Hz checkpoints once valid."""
    v, s, g = val[name], std[name], ok[name]
    if not g.any():
        return dict(value=float(v[-1]), truth=float(truth_series[-1]), valid=False,
                    err_rel=float(v[-1] / truth_series[-1] - 1), std=float(s[-1]), coverage=math.nan)
    first = int(np.argmax(g))
    ks = np.arange(first, len(T), 100)
    ks = ks[g[ks]]
    z = np.abs(v[ks] - truth_series[ks]) / s[ks]
    return dict(value=float(v[-1]), truth=float(truth_series[-1]), valid=bool(g[-1]),
                err_rel=float(v[-1] / truth_series[-1] - 1), std=float(s[-1]),
                coverage=float(np.mean(z <= 2.0)) if len(ks) else math.nan,
                t_valid_s=float(T[first] - T[0]))


def evaluate(truth_json: Path, loaded) -> dict:
    meta = json.loads(truth_json.read_text())
    base = truth_json.parent
    log = base / meta["files"]["log"]
    tr = read_truth_csv(base / meta["files"]["truth_csv"])
    t_wall = time.monotonic()
    T, val, std, ok, chain, signals = run_chain(log, loaded)
    wall = time.monotonic() - t_wall

    def at(col):
        return np.interp(T, tr["t"], tr[col])

    vx = at("v_x")
    moving = vx > 0.5
    exc = np.zeros(len(T), bool)
    for ex in meta.get("excitations", []):
        exc |= (T >= ex["t_start"]) & (T <= ex["t_end"])
    r: dict = dict(name=meta["scenario"], duration_s=float(T[-1] - T[0]), wall_s=wall)
    e = val["vx_mps"] - vx
    r["vx_rms_outside"] = _rms(e[~exc & ok["vx_mps"]])
    r["vx_rms_excitation"] = _rms(e[exc & ok["vx_mps"]]) if exc.any() else math.nan
    r["vx_coverage"] = float(np.mean((np.abs(e) <= 2 * std["vx_mps"])[ok["vx_mps"]][::100]))
    r["slip_rms"] = {w: _rms((val[f"slip_{w}"] - at(f"slip_{w}"))[ok[f"slip_{w}"] & (vx > 3)])
                     for w in WHEELS}
    v = meta["vehicle"]
    r["mass"] = _param("mass_kg", val, std, ok, at("mass"), T)
    r["f_r"] = _param("rolling_resistance_coeff", val, std, ok,
                      np.full(len(T), v["rolling_resistance_coeff"]), T)
    r["C_dA"] = _param("drag_area_m2", val, std, ok, np.full(len(T), v["drag_area_m2"]), T)
    for tag, wi in (("naive", True), ("naive_no_wheel_inertia", False)):
        m_n, fr_n, cda_n = naive_batch(signals, vx, loaded, wi)
        r[tag] = dict(mass_err_rel=m_n / at("mass")[-1] - 1,
                      f_r_err_rel=fr_n / v["rolling_resistance_coeff"] - 1,
                      C_dA_err_rel=cda_n / v["drag_area_m2"] - 1)
    r["l_f"] = _param("cog_to_front_axle_m", val, std, ok, at("l_f"), T)
    r["I_z"] = _param("yaw_inertia_kgm2", val, std, ok, at("yaw_inertia"), T)
    r["l_f_planar"] = _param("cog_to_front_axle_m_planar", val, std, ok, at("l_f"), T)
    r["I_z_planar"] = _param("yaw_inertia_kgm2_planar", val, std, ok, at("yaw_inertia"), T)
    nom = loaded.vehicle
    r["nominal"] = dict(l_f_err=float(nom.cog_to_front_axle_m - at("l_f")[-1]),
                        I_z_err=float(nom.yaw_inertia_kgm2 - at("yaw_inertia")[-1]),
                        mass_err=float(nom.mass_kg - at("mass")[-1]))
    r["brake_gain"] = {w: _param(f"brake_gain_{w}", val, std, ok, at(f"brake_gain_{w}"), T)
                       for w in WHEELS}
    r["fx_nrmse"] = {w: _nrmse(val[f"fx_{w}_n"], at(f"fx_{w}"), ok[f"fx_{w}_n"] & moving)
                     for w in WHEELS}
    r["fz_rel_rmse"] = {}
    for w in WHEELS:
        sel = ok[f"fz_{w}_n"] & moving
        tz = at(f"fz_{w}")
        r["fz_rel_rmse"][w] = _rms((val[f"fz_{w}_n"] - tz)[sel]) / tz[sel].mean() if sel.any() else math.nan
    r["fy_nrmse"] = {ax: _nrmse(val[f"fy_{ax}_n"], at(f"fy_{ax}"), ok[f"fy_{ax}_n"] & (vx > 3))
                     for ax in ("front", "rear")}
    r["fy_wheel_nrmse"] = {w: _nrmse(val[f"fy_{w}_n"], at(f"fy_{w}"), ok[f"fy_{w}_n"] & (vx > 3))
                           for w in WHEELS}
    r["load_cases"] = load_case_rows(meta, tr, T, val, std, ok, loaded)
    records = next((e.records for e in chain.estimators if hasattr(e, "records")), [])
    r["honesty"] = score_drive(meta, at, T, val, std, ok, records,
                               dict(l_f=nom.cog_to_front_axle_m, I_z=nom.yaw_inertia_kgm2))
    r["nan_valid"] = sorted(n for n in val if np.any(ok[n] & ~np.isfinite(val[n])))
    r["failures"] = dict(chain.failures)
    return r


def slip_stiffness_split_lf(tr, L: float, t0: float, t1: float) -> float:
    """l_f from the axles' slip stiffness ratio, computed from the *truth* slips and forces.

    A candidate for learning the unladen car's l_f: in the linear range ``s = F_x / K`` with
    ``K ≈ c F_z`` for the same tyres front and rear, so ``K_f / K_r = F_zf / F_zr`` and
    ``l_f = L K_r / (K_f + K_r)``. Fed with the simulator's exact slips and slip forces this is
    the method's best case (a real estimator has measured slips); its error is the bias of the
    model (load sensitivity of K / F_z, axle compliance), not of the measurement.
    """
    sel = (tr["t"] >= t0) & (tr["t"] < t1) & (tr["v_x"] > 5.0) & (np.abs(tr["delta"]) < 0.01)
    sel &= np.max([tr[f"brake_pressure_{w}"] for w in WHEELS], axis=0) < 1e4
    if sel.sum() < 200:
        return math.nan
    inv_k = []
    for ax in (("fl", "fr"), ("rl", "rr")):
        s = 0.5 * (tr[f"slip_{ax[0]}"] + tr[f"slip_{ax[1]}"])[sel]
        f = (tr[f"fx_{ax[0]}"] + tr[f"fx_{ax[1]}"])[sel]
        if np.ptp(f) < 500.0:
            return math.nan
        inv_k.append(np.polyfit(f, s, 1)[0])
    k_f, k_r = 1.0 / inv_k[0], 1.0 / inv_k[1]
    return float(L * k_r / (k_f + k_r))


def load_case_rows(meta, tr, T, val, std, ok, loaded, settle_s: float = 0.5) -> list[dict]:
    """l_f and I_z per load case of the drive: seatbelt, nominal and planar against the truth.

    Each case is judged at its end (the last tick ``settle_s`` before the next load change, or
    the end of the drive); its ±2σ coverage over 1 Hz checkpoints inside the case where the
    estimate is valid.
    """
    nom = loaded.vehicle
    cases = meta.get("load_cases") or []
    rows = []
    for k, lc in enumerate(cases):
        t0 = lc["t"]
        t1 = cases[k + 1]["t"] if k + 1 < len(cases) else T[-1] + 1.0
        inside = (T >= t0) & (T < t1 - settle_s)
        if not inside.any():
            continue
        i = int(np.flatnonzero(inside)[-1])
        occ = {s: m for s, m in lc["occupants"].items() if m > 0}
        nominal_load = set(occ) <= {nom.seats[0].name} if nom.seats else not occ
        row = dict(case=", ".join(f"{s} {m:.0f}" for s, m in occ.items())
                   + (f", cargo {lc['cargo_kg']:.0f}" if lc["cargo_kg"] > 0 else ""),
                   t_s=float(T[i] - T[0]), mass=lc["mass_kg"], nominal_load=bool(nominal_load and
                                                                              lc["cargo_kg"] == 0))
        for q, truth, nomv, names in (
                ("l_f", lc["cog_to_front_axle_m"], nom.cog_to_front_axle_m,
                 ("cog_to_front_axle_m", "cog_to_front_axle_m_planar")),
                ("I_z", lc["yaw_inertia_kgm2"], nom.yaw_inertia_kgm2,
                 ("yaw_inertia_kgm2", "yaw_inertia_kgm2_planar"))):
            row[q] = dict(truth=truth, nominal_err=nomv - truth)
            for tag, n in zip(("seatbelt", "planar"), names):
                ks = np.flatnonzero(inside)[::100]
                ks = ks[ok[n][ks]]
                z = np.abs(val[n][ks] - truth) / std[n][ks]
                row[q][tag] = dict(err=float(val[n][i] - truth), std=float(std[n][i]),
                                   valid=bool(ok[n][i]),
                                   coverage=float(np.mean(z <= 2.0)) if len(ks) else math.nan)
        row["l_f"]["slip_stiffness_split_err"] = slip_stiffness_split_lf(
            tr, nom.wheelbase_m, t0, t1) - lc["cog_to_front_axle_m"]
        rows.append(row)
    return rows


def _verdict(sb: float, nom: float, nominal_load: bool) -> str:
    if nominal_load:
        return "= nominal (nominal load)"
    return "closer" if abs(sb) < abs(nom) else "**farther**"


def payload_table(results: list[dict]) -> str:
    """One row per load case of every drive: l_f and I_z, seatbelt / nominal / planar."""
    L = ["| drive | load case (kg) | m | l_f err seatbelt (±σ) / nominal / planar (±σ) m | seatbelt vs nominal "
         "| I_z err seatbelt (±σ) / nominal / planar (±σ) kg·m² | seatbelt vs nominal "
         "| ±2σ coverage seatbelt l_f / I_z, planar l_f / I_z | l_f from axle slip stiffness (truth slips) |",
         "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        for c in r.get("load_cases", []):
            cells = []
            for q, unit_fmt in (("l_f", "{:+.3f}"), ("I_z", "{:+.0f}")):
                d = c[q]
                sb, pl = d["seatbelt"], d["planar"]
                sfmt = "{:.3f}" if q == "l_f" else "{:.0f}"
                cells.append(f"{_f(sb['err'], unit_fmt)} (±{_f(sb['std'], sfmt)})"
                             f"{'' if sb['valid'] else ' invalid'} / {_f(d['nominal_err'], unit_fmt)} / "
                             f"{_f(pl['err'], unit_fmt)} (±{_f(pl['std'], sfmt)}){'' if pl['valid'] else ' invalid'}")
                cells.append(_verdict(sb["err"], d["nominal_err"], c["nominal_load"]))
            cov = " / ".join(_f(x, "{:.2f}") for x in (
                c["l_f"]["seatbelt"]["coverage"], c["I_z"]["seatbelt"]["coverage"],
                c["l_f"]["planar"]["coverage"], c["I_z"]["planar"]["coverage"]))
            L.append(f"| {r['name']} | {c['case']} | {c['mass']:.0f} | " + " | ".join(cells)
                     + f" | {cov} | {_f(c['l_f']['slip_stiffness_split_err'], '{:+.3f}')} m |")
    return "\n".join(L)


def load_model_table(loaded) -> str:
    """Seatbelt vs nominal over load cases, from the load model alone (no driving).

    The simulator's truth load model (:func:`canest.sim.params.inertia_of`) gives l_f and I_z of
    each load case; the seatbelt estimator is given the true total mass with a 1.5 % std and
    the seat belts. This isolates what the method can do when the mass is right: its error is
    the unladen reference's plus the load model's (cargo position, occupant/cargo split).
    """
    from canest.estimators.seatbelt import SeatbeltInertiaEstimator
    from canest.sim.params import LoadCase, inertia_of, params_from_config
    p = params_from_config(loaded)
    sb = SeatbeltInertiaEstimator(loaded)
    # the same method on the simulator's true curb car: what remains is the load model's error
    sb_true_ref = SeatbeltInertiaEstimator(loaded, unladen_mass_kg=p.curb_mass_kg,
                                           unladen_cog_to_front_axle_m=p.curb_cog_x_m,
                                           unladen_yaw_inertia_kgm2=p.curb_yaw_inertia_kgm2)
    seats = [s[0] for s in sb.seats]
    nom = loaded.vehicle
    cases = [({"driver": 78.0}, 0.0), ({"driver": 78.0, "passenger": 64.0}, 0.0),
             ({"driver": 78.0, "rear_left": 70.0}, 0.0), ({"driver": 78.0}, 40.0),
             ({"driver": 78.0, "passenger": 64.0}, 30.0),
             ({"driver": 78.0, "passenger": 64.0, "rear_left": 30.0}, 60.0),
             ({"driver": 78.0, "rear_left": 80.0, "rear_center": 72.0, "rear_right": 69.0}, 0.0),
             ({"driver": 78.0}, 150.0),
             ({"driver": 92.0, "passenger": 81.0, "rear_left": 74.0, "rear_center": 68.0,
               "rear_right": 77.0}, 120.0)]
    L = [f"unladen reference (from the config's nominal car with a {nom.seats[0].occupant_mass_kg:.0f} kg "
         f"driver): m₀ {sb.m0:.0f} kg, l_f0 {sb.lf0:.3f} m, I_z0 {sb.Iz0:.0f} kg·m²; simulator truth "
         f"(curb): {p.curb_mass_kg:.0f} kg, {p.curb_cog_x_m:.3f} m, {p.curb_yaw_inertia_kgm2:.0f} kg·m²",
         "",
         "| load case (kg) | m | l_f truth | l_f err seatbelt (±σ) / nominal | l_f err, true unladen ref. "
         "| I_z truth | I_z err seatbelt (±σ) / nominal | I_z err, true unladen ref. |",
         "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for occ, cargo in cases:
        inn = inertia_of(p, LoadCase(occ, cargo))
        buckled = [s in occ for s in seats]
        lf, slf, iz, siz = sb._compute(inn.mass_kg, 0.015 * inn.mass_kg, buckled)
        lf_t, _, iz_t, _ = sb_true_ref._compute(inn.mass_kg, 0.015 * inn.mass_kg, buckled)
        e_lf, n_lf = lf - inn.cog_x_m, nom.cog_to_front_axle_m - inn.cog_x_m
        e_iz, n_iz = iz - inn.yaw_inertia_kgm2, nom.yaw_inertia_kgm2 - inn.yaw_inertia_kgm2
        nominal_load = set(occ) <= {seats[0]} and not cargo
        mark = lambda e, n: " (nominal load)" if nominal_load else "" if abs(e) < abs(n) else " ✗"
        name = ", ".join(f"{s} {m:.0f}" for s, m in occ.items()) + (f", cargo {cargo:.0f}" if cargo else "")
        L.append(f"| {name} | {inn.mass_kg:.0f} | {inn.cog_x_m:.3f} | {e_lf:+.3f} (±{slf:.3f}) / "
                 f"{n_lf:+.3f}{mark(e_lf, n_lf)} | {lf_t - inn.cog_x_m:+.3f} | {inn.yaw_inertia_kgm2:.0f} "
                 f"| {e_iz:+.0f} (±{siz:.0f}) / {n_iz:+.0f}{mark(e_iz, n_iz)} | {iz_t - inn.yaw_inertia_kgm2:+.0f} |")
    L.append("")
    L.append("✗: the seatbelt value is farther from the truth than the nominal value.")
    return "\n".join(L)


def _f(x, fmt="{:.3f}"):
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def table(results: list[dict]) -> str:
    L = []
    L.append("| recording | v_x RMS (outside / excitation) m/s | mass err (±σ) | f_r err | C_dA err "
             "| l_f err seatbelt / nominal / planar | I_z err seatbelt / nominal / planar |")
    L.append("| --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        m, fr, cd = r["mass"], r["f_r"], r["C_dA"]
        lf, iz, lfp, izp, nom = r["l_f"], r["I_z"], r["l_f_planar"], r["I_z_planar"], r["nominal"]
        L.append(
            f"| {r['name']} | {_f(r['vx_rms_outside'])} / {_f(r['vx_rms_excitation'])} "
            f"| {_f(100 * m['err_rel'], '{:+.2f}')} % (±{_f(100 * m['std'] / m['value'], '{:.1f}')} %)"
            f"{'' if m['valid'] else ' invalid'} "
            f"| {_f(100 * fr['err_rel'], '{:+.1f}')} %{'' if fr['valid'] else ' invalid'} "
            f"| {_f(100 * cd['err_rel'], '{:+.1f}')} %{'' if cd['valid'] else ' invalid'} "
            f"| {_f(lf['value'] - lf['truth'], '{:+.3f}')} / {_f(nom['l_f_err'], '{:+.3f}')} / "
            f"{_f(lfp['value'] - lfp['truth'], '{:+.3f}')}{'' if lfp['valid'] else ' (invalid)'} m "
            f"| {_f(iz['value'] - iz['truth'], '{:+.0f}')} / {_f(nom['I_z_err'], '{:+.0f}')} / "
            f"{_f(izp['value'] - izp['truth'], '{:+.0f}')}{'' if izp['valid'] else ' (invalid)'} |")
    L.append("")
    L.append("| recording | F_x range-NRMSE, valid & moving, fl/fr/rl/rr | F_y range-NRMSE, valid & "
             "v > 3 m/s, front/rear | F_y per wheel (by F_z) fl/fr/rl/rr | F_z rel. RMSE, moving, fl/fr/rl/rr | ±2σ coverage v_x / m / f_r / C_dA / l_f / I_z "
             "| brake gain err fl/rl | slip RMS (max over wheels) |")
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        pc = lambda d: " / ".join(_f(100 * d[w], "{:.1f}") for w in WHEELS) + " %"
        cov = " / ".join(_f(x, "{:.2f}") for x in (r["vx_coverage"], r["mass"]["coverage"],
                                                     r["f_r"]["coverage"], r["C_dA"]["coverage"],
                                                     r["l_f"]["coverage"], r["I_z"]["coverage"]))
        bg = r["brake_gain"]
        L.append(f"| {r['name']} | {pc(r['fx_nrmse'])} | "
                 f"{_f(100 * r['fy_nrmse']['front'], '{:.1f}')} / {_f(100 * r['fy_nrmse']['rear'], '{:.1f}')} % "
                 f"| {pc(r['fy_wheel_nrmse'])} | {pc(r['fz_rel_rmse'])} | {cov} "
                 f"| {_f(100 * bg['fl']['err_rel'], '{:+.1f}')} / {_f(100 * bg['rl']['err_rel'], '{:+.1f}')} %"
                 f"{'' if bg['fl']['valid'] else ' (invalid)'} "
                 f"| {_f(max(r['slip_rms'].values()), '{:.4f}')} |")
    L.append("")
    L.append("| recording | canest m / f_r / C_dA err | naive batch LS, raw a_x (with I_w) | "
             "naive, raw a_x, no I_w |")
    L.append("| --- | --- | --- | --- |")
    for r in results:
        pct = lambda x: _f(100 * x, "{:+.1f}") + " %"
        ours = " / ".join(pct(r[k]["err_rel"]) for k in ("mass", "f_r", "C_dA"))
        nv = lambda d: " / ".join(pct(d[k]) for k in ("mass_err_rel", "f_r_err_rel", "C_dA_err_rel"))
        L.append(f"| {r['name']} | {ours} | {nv(r['naive'])} | {nv(r['naive_no_wheel_inertia'])} |")
    return "\n".join(L)


def machine_line(t_start: float, load_start: tuple) -> str:
    """Where and under what load the figures were measured (the machine is shared)."""
    import os
    import platform
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    la = os.getloadavg()
    return (f"Measured on {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; load average "
            f"(1 min) {load_start[0]:.1f} at the start, {la[0]:.1f} at the end; "
            f"{time.monotonic() - t_start:.0f} s wall time ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).")


def write_doc(path: Path, text: str, begin: str = BEGIN, end: str = END) -> None:
    block = f"{begin}\n{text}\n{end}"
    if path.exists():
        doc = path.read_text(encoding="utf-8")
        if begin in doc and end in doc:
            a, b = doc.index(begin), doc.index(end) + len(end)
            path.write_text(doc[:a] + block + doc[b:], encoding="utf-8")
            return
        path.write_text(doc.rstrip() + "\n\n" + block + "\n", encoding="utf-8")
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("# Estimator accuracy\n\n" + block + "\n", encoding="utf-8")


def _jsonable(x):
    if isinstance(x, Score):
        return dict(vars(x), rmse=x.rmse, nrmse=x.nrmse, cov2=x.cov2, cov4=x.cov4,
                    valid_share=x.valid_share, std_ratio=x.std_ratio)
    return float(x)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth", nargs="*", type=Path)
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "demo-ev.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "estimators.md")
    ap.add_argument("--honesty-out", type=Path, default=ROOT / "docs" / "accuracy.md",
                    help="where the honesty-contract tables go (between their markers)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--long", action="store_true",
                    help="also simulate and evaluate benchmarks/scenarios/*.toml (5-minute drives)")
    a = ap.parse_args(argv)
    files = a.truth or sorted((ROOT / "recordings").glob("*.truth.json"))
    if not files:
        print("no recordings/*.truth.json (run `canest simulate` first)", file=sys.stderr)
        return 2
    import os
    t_start, load_start = time.monotonic(), os.getloadavg()
    loaded = load_config(a.config)
    results = []
    for f in files:
        print(f"{f.name} ...", file=sys.stderr, flush=True)
        results.append(evaluate(f, loaded))
    text = table(results)
    print(text)
    write_doc(a.out, text)
    if a.long:
        import tempfile
        from canest.sim.recording import write_recording
        from canest.sim.run import run_scenario
        long_results = []
        with tempfile.TemporaryDirectory() as tmp:
            for sc in sorted((ROOT / "benchmarks" / "scenarios").glob("*.toml")):
                print(f"{sc.name}: simulating ...", file=sys.stderr, flush=True)
                run = run_scenario(str(sc), seed=0, config=loaded)
                paths = write_recording(run, Path(tmp) / (sc.stem + ".log.gz"))
                long_results.append(evaluate(Path(paths["truth_json"]), loaded))
        text_long = table(long_results)
        print(text_long)
        write_doc(a.out, text_long, BEGIN_LONG, END_LONG)
        results += long_results
    text_payload = (payload_table(results) + "\n\n" + load_model_table(loaded) + "\n\n"
                    + machine_line(t_start, load_start))
    print(text_payload)
    write_doc(a.out, text_payload, BEGIN_PAYLOAD, END_PAYLOAD)
    cmd = "python benchmarks/estimator_accuracy.py" + (" --long" if a.long else "")
    text_h = (pooled_table(results) + "\n\n`" + cmd + "`; " + machine_line(t_start, load_start))
    print(text_h)
    write_doc(a.honesty_out, text_h, BEGIN_HONESTY, END_HONESTY)
    write_doc(a.honesty_out, drives_table(results), BEGIN_DRIVES, END_DRIVES)
    if a.json:
        a.json.write_text(json.dumps(results, indent=1, default=_jsonable))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
