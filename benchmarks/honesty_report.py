"""The honesty contract on the simulator's drives: which estimate is scored against which truth,
the targets, and the per-drive and pooled tables (figures: :mod:`honesty`).

Every published numeric estimate whose truth the simulator records is scored over EVERY tick
flagged valid (stops included). Truth columns come from the truth CSV (10 Hz, interpolated to
the ticks) or the truth JSON (constants, the brake and IMU errors, the excitations' μ).
"""
from __future__ import annotations

import math

import numpy as np

from honesty import Score, checkpoint_indices, pooled, score, score_windows

WHEELS = ("fl", "fr", "rl", "rr")
G = 9.80665
COV2, COV4 = 0.90, 0.99

# (label, estimate, truth, parameter?, target) — truth: a CSV column, or a callable (at, meta, T)
# -> array; target: ("nrmse", x) or ("rmse", x) or None.
SPECS: list[tuple] = [("v_x", "vx_mps", "v_x", False, ("rmse", 0.05))]
SPECS += [(f"slip {w}", f"slip_{w}", f"slip_{w}", False, None) for w in WHEELS]
SPECS += [(f"F_x {w}", f"fx_{w}_n", f"fx_{w}", False, ("nrmse", 0.05)) for w in WHEELS]
SPECS += [(f"F_z {w}", f"fz_{w}_n", f"fz_{w}", False, ("nrmse", 0.05)) for w in WHEELS]
SPECS += [(f"F_y {ax}", f"fy_{ax}_n", f"fy_{ax}", False, ("nrmse", 0.08)) for ax in ("front", "rear")]
SPECS += [(f"F_y {w} (by F_z)", f"fy_{w}_n", f"fy_{w}", False, None) for w in WHEELS]
SPECS += [(f"brake torque {w}", f"brake_torque_{w}_nm", f"brake_torque_{w}", False, None)
          for w in WHEELS]
SPECS += [("road grade", "road_grade_rad", "grade", False, None),
          ("yaw acceleration", "yaw_accel_radps2", "yaw_acc", False, None),
          ("a_x offset+grade β", "accel_bias_x_mps2",
           lambda at, m, T: m["sensors"]["accel_bias_mps2"]["x"]
           + G * np.sin(at("grade") - m["sensors"]["imu_mount_pitch_rad"]), False, None),
          ("mass", "mass_kg", "mass", True, ("nrmse", 0.005)),
          ("f_r", "rolling_resistance_coeff",
           lambda at, m, T: np.full(len(T), m["vehicle"]["rolling_resistance_coeff"]), True, ("nrmse", 0.10)),
          ("C_dA", "drag_area_m2",
           lambda at, m, T: np.full(len(T), m["vehicle"]["drag_area_m2"]), True, ("nrmse", 0.10)),
          ("l_f seatbelt", "cog_to_front_axle_m", "l_f", True, None),
          ("l_f planar", "cog_to_front_axle_m_planar", "l_f", True, None),
          ("I_z seatbelt", "yaw_inertia_kgm2", "yaw_inertia", True, None),
          ("lateral CoG", "cog_lateral_m", "cog_y", True, None),
          ("I_z planar", "yaw_inertia_kgm2_planar", "yaw_inertia", True, None),
          ("a_x offset (standstill)", "accel_offset_x_mps2",
           lambda at, m, T: np.full(len(T), m["sensors"]["accel_bias_mps2"]["x"]
                                    - G * math.sin(m["sensors"]["imu_mount_pitch_rad"])), True, None)]
SPECS += [(f"brake gain {w}", f"brake_gain_{w}", f"brake_gain_{w}", True, None) for w in WHEELS]
VX_LOW = ("v_x < 5 m/s", ("rmse", 0.10))
MU_LABEL = "μ windows"
NOMINAL_LABELS = {"l_f seatbelt": "l_f", "I_z seatbelt": "I_z"}
NOMINAL_TOL = 0.002   # "no farther than nominal" up to 0.2 % of the nominal value (rounding)


def _mu_windows(records, excitations) -> list:
    """Each friction window of the drive with the truth μ of the excitation it measured (same
    axle, nearest ramp end within 3 s); windows with no excitation (passive) are left out."""
    out = []
    for rec in records:
        best = None
        for ex in excitations:
            d = abs(ex["t_end"] - rec["t_end"])
            if ex["axle"] == rec["axle"] and d < 3.0 and (best is None or d < best[0]):
                best = (d, ex)
        if best is not None:
            out.append((rec["mu"], rec["mu_std"], best[1]["peak_friction_coeff"], bool(rec["valid"]),
                        rec.get("max_utilization")))
    return out


def score_drive(meta, at, T, val, std, ok, friction_records, nominal) -> dict:
    """Scores (:class:`honesty.Score`) of one drive per label, and the extra checks: seatbelt
    l_f / I_z against the nominal value at the checkpoints, μ at high utilization."""
    out: dict = {}
    extra: dict = {}
    for label, name, truth, param, _target in SPECS:
        if name not in val:
            continue
        tr = at(truth) if isinstance(truth, str) else truth(at, meta, T)
        out[label] = score(T, val[name], std[name], ok[name], tr, parameter=param)
        if label in NOMINAL_LABELS:
            ks = checkpoint_indices(T, ok[name])
            nom = nominal[NOMINAL_LABELS[label]]
            tol = NOMINAL_TOL * abs(nom)
            extra[label] = (int(np.sum(np.abs(val[name][ks] - tr[ks]) <= np.abs(nom - tr[ks]) + tol)),
                            int(len(ks)))
    vx = at("v_x")
    out[VX_LOW[0]] = score(T, val["vx_mps"], std["vx_mps"], ok["vx_mps"], vx, select=vx < 5.0)
    if meta.get("excitations"):       # μ has a truth only where the simulator excited the tyres
        wins = _mu_windows(friction_records, meta["excitations"])
        out[MU_LABEL] = score_windows([w[:4] for w in wins])
        hi = [w for w in wins if w[3] and w[4] is not None and w[4] >= 0.7]
        extra[MU_LABEL] = (sum(abs(w[0] - w[2]) <= 0.05 for w in hi), len(hi))
    return dict(scores=out, extra=extra)


def _targets() -> dict:
    t = {label: target for label, _n, _t, _p, target in SPECS}
    t[VX_LOW[0]] = VX_LOW[1]
    t[MU_LABEL] = None
    return t


def _f(x, fmt="{:.3f}") -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _err_cell(s: Score, target) -> str:
    if target is not None and target[0] == "rmse":
        return _f(s.rmse, "{:.3f}")
    return _f(s.rmse, "{:.3g}") + " (" + _f(100 * s.nrmse, "{:.1f}") + " %)"


def verdict(s: Score, target, extra=None, label: str = "") -> tuple[str, list[str]]:
    """PASS / FAIL and the reasons: coverage, accuracy target, std tracking, and the extra check
    ``(passed, of)`` (seatbelt l_f / I_z against nominal at the checkpoints, μ at utilization
    >= 0.7)."""
    why = []
    if s.n_valid == 0:
        return "FAIL", ["never valid"]
    if not (s.cov2 >= COV2):
        why.append(f"2σ {100 * s.cov2:.0f} %")
    if not (s.cov4 >= COV4):
        why.append(f"4σ {100 * s.cov4:.1f} %")
    if target is not None:
        kind, lim = target
        err = s.rmse if kind == "rmse" else s.nrmse
        if not (err <= lim):
            why.append(f"{kind.upper()} > {lim:g}" if kind == "rmse" else f"NRMSE > {100 * lim:g} %")
        if err > lim / 2 and not (0.5 <= s.std_ratio <= 2.0):
            why.append(f"std/RMSE {s.std_ratio:.2f}")
    if extra is not None and extra[1] and extra[0] < extra[1]:
        why.append(f"{extra[1] - extra[0]} of {extra[1]} " + (
            "windows off by > 0.05" if label == MU_LABEL else "checkpoints farther than nominal"))
    return ("PASS" if not why else "FAIL"), why


def _extra_text(label, extra) -> str:
    k, n = extra
    if label == MU_LABEL:
        return f"{k}/{n} windows at utilization ≥ 0.7 within 0.05"
    return f"{k}/{n} checkpoints no farther than nominal"


HEAD = ("| valid share | first valid (worst) s | scored | RMSE (NRMSE) "
        "| within 2σ | within 4σ | RMS std / RMSE |")


def _row(s: Score, target) -> str:
    return (f"| {_f(100 * s.valid_share, '{:.0f}')} % "
            f"| {_f(s.t_first_valid_max_s, '{:.1f}')} | {s.n_cov}{' (+' + str(s.n_bad) + ' bad)' if s.n_bad else ''} "
            f"| {_err_cell(s, target)} | {_f(100 * s.cov2, '{:.1f}')} % | {_f(100 * s.cov4, '{:.1f}')} % "
            f"| {_f(s.std_ratio, '{:.2f}')} |")


def pooled_table(results: list[dict]) -> str:
    """One row per estimate, pooled over the drives, with the verdict against the targets."""
    targets = _targets()
    labels = list(dict.fromkeys(k for r in results for k in r["honesty"]["scores"]))
    L = ["| estimate | drives (never valid) " + HEAD + " target | verdict |", "| --- " * 11 + "|"]
    for label in labels:
        s = pooled(r["honesty"]["scores"][label] for r in results if label in r["honesty"]["scores"])
        ex = [r["honesty"]["extra"][label] for r in results if label in r["honesty"]["extra"]]
        extra = (sum(e[0] for e in ex), sum(e[1] for e in ex)) if ex else None
        tg = targets.get(label)
        v, why = verdict(s, tg, extra, label)
        tgt = ("–" if tg is None else f"RMSE ≤ {tg[1]:g}" if tg[0] == "rmse" else f"NRMSE ≤ {100 * tg[1]:g} %")
        note = "; ".join(why + ([_extra_text(label, extra)] if extra and v == "PASS" else []))
        L.append(f"| {label} | {s.drives} ({s.drives_never_valid}) " + _row(s, tg)
                 + f" {tgt} | **{v}**{': ' + note if note else ''} |")
    return "\n".join(L)


def drives_table(results: list[dict]) -> str:
    """One row per estimate and drive."""
    targets = _targets()
    L = ["| drive | estimate " + HEAD.replace(" (worst)", ""), "| --- " * 9 + "|"]
    for r in results:
        for label, s in r["honesty"]["scores"].items():
            L.append(f"| {r['name']} | {label} " + _row(s, targets.get(label)))
    return "\n".join(L)
