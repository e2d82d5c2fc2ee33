"""Accuracy of the friction estimator on simulated excitation drives, many seeds.

For each surface (dry, wet, snow) and seed the simulator's ``excitation_<surface>`` scenario is
run with the excitations ending at a front slip drawn per seed, so that the peak friction
utilization spreads over about 0.5–0.97 (the shipped recordings all reach ≥ 0.89). The drive is
written as a candump log with its truth (:mod:`canest.sim.recording`), replayed through
:func:`canest.pipeline.replay` — decode, signal bus, the whole estimator chain, exactly what
``canest replay --summary`` does — and each window of ``estimates.friction`` is compared with the
truth's excitation record (matched by time):

- **baseline**: the thesis method, the brush model eq. 3.36 (``record["baseline"]``);
- **improved**: the Magic-Formula shape model with the generic prior shape (a vehicle that has
  not yet learned its tyre — what one fresh replay publishes);
- **improved, learned**: the same windows refitted (``FrictionEstimator.refit``) with the shape
  the estimator learned from the *other* seeds' drives (leave-one-drive-out: a vehicle that has
  learned from earlier drives, as the persisted shape gives it);
- **truth-fed**: the same three fits to the truth's slip, tyre force and load over the truth's
  window — the model error alone, without sensor and velocity errors.

The truth μ is the tyre's peak force coefficient at the axle's load (``peak_friction_coeff``:
the road μ times the Magic Formula's load sensitivity), the truth C the axle's slip stiffness.

Usage::

    python benchmarks/friction_accuracy.py [--seeds 15] [--first-seed 0] [--jobs 2] [--out docs/friction.md]
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from canest.config import load_config  # noqa: E402
from canest.estimators.chain import default_estimators  # noqa: E402
from canest.estimators.friction import FrictionEstimator  # noqa: E402
from canest.estimators.friction_fit import DEFAULT_SHAPE, fit_shape, fit_window  # noqa: E402
from canest.pipeline import replay  # noqa: E402
from canest.sim.params import TyreParams  # noqa: E402
from canest.sim.recording import write_recording  # noqa: E402
from canest.sim.road import SURFACES  # noqa: E402
from canest.sim.run import run_scenario  # noqa: E402
from canest.sim.scenarios import Excitation, get_scenario  # noqa: E402

SURF = ("dry", "wet", "snow")
BEGIN, END = "<!-- friction:begin -->", "<!-- friction:end -->"


def slip_at_util(surface: str, util: float, fz: float = 4900.0) -> float:
    """The truth tyre's (pure-slip Magic Formula) slip at which F_x = util × peak."""
    P = TyreParams()
    mu, ks = SURFACES[surface]
    dfz = (fz - P.fz0) / P.fz0
    D = mu * (1 + P.pdx2 * dfz) * fz
    K = fz * P.pkx1 * math.exp(P.pkx3 * dfz) * ks
    B = K / (P.cx * D)
    k = np.linspace(0, 0.4, 8001)
    f = D * np.sin(P.cx * np.arctan(B * k - P.ex * (B * k - np.arctan(B * k))))
    i = int(np.argmax(f >= util * f.max()))
    return float(k[i])


def _truth_csv(path: Path) -> dict:
    from estimator_accuracy import read_truth_csv
    return read_truth_csv(path)


def run_one(args) -> list[dict]:
    surface, seed = args
    rng = np.random.default_rng(1000 + seed + 100 * SURF.index(surface))
    target = float(rng.uniform(0.5, 0.97))
    sc = get_scenario(f"excitation_{surface}")
    sc.drive = [replace(m, max_slip=slip_at_util(surface, target), max_duration_s=12.0)
                if isinstance(m, Excitation) else m for m in sc.drive]
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    run = run_scenario(sc, seed=seed, config=loaded)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        files = write_recording(run, Path(tmp) / f"exc_{surface}_{seed}.log.gz")
        truth = json.loads(Path(files["truth_json"]).read_text())
        tr = _truth_csv(Path(files["truth_csv"]))
        chain = default_estimators(loaded)
        fe = next(e for e in chain if isinstance(e, FrictionEstimator))
        res = replay(files["log"], loaded, estimators=chain)
        recs = [r for r in res.summary["estimates"].get("friction", []) if not r["passive"]]
        data = list(fe.window_data)
    for ex in truth["excitations"]:
        mu_t, c_t = ex["peak_friction_coeff"], ex["slip_stiffness_n"]
        util_t = ex["fx_axle_max_n"] / (mu_t * ex["fz_axle_n"])
        row = dict(surface=surface, seed=seed, mu_true=mu_t, c_true=c_t, util_true=util_t,
                   hold=ex["hold"], end_reason=ex["end_reason"], found=False)
        # the estimator's window whose force peak (t_end) is nearest the truth's ramp end
        best = None
        for i, r in enumerate(recs):
            d = abs(r["t_end"] - ex["t_end"])
            if d < 1.5 and (best is None or d < best[0]):
                best = (d, i, r)
        if best is not None and best[2]["mu"] is not None:
            r = best[2]
            b = r["baseline"]
            row.update(found=True, samples=r["samples"], util_est=r["max_utilization"],
                       imp_mu=r["mu"], imp_std=r["mu_std"], imp_c=r["slip_stiffness"],
                       imp_c_std=r["slip_stiffness_std"], imp_valid=r["valid"],
                       base_mu=b["mu"], base_std=b["mu_std"], base_c=b["slip_stiffness"],
                       base_c_std=b["slip_stiffness_std"], base_valid=b["valid"],
                       crlb_std=r["crlb_mu_std"], fit_std=r["mu_fit_std"],
                       high_util=bool(r.get("high_utilization")))
            # the window's buffered rows, for the learned-shape refit (matched by end time)
            for rows, kind, v0s, scale in data:
                if kind == "excitation" and abs(rows[-1, 0] - r["t_end"]) < 0.02:
                    row["_rows"] = rows.tolist()
                    row["_v0_std"] = v0s
                    row["_scale"] = scale
            fb = r.get("force_balance") or {}
            row.update(fb_used=bool(fb.get("used")), fb_scale=r.get("torque_scale"),
                       fb_mismatch=fb.get("mismatch"))
        # truth-fed: truth slip, force and load over the truth window (model error alone)
        m = (tr["t"] >= ex["t_start"]) & (tr["t"] <= ex["t_end"])
        kap = 0.5 * (tr["slip_fl"][m] + tr["slip_fr"][m])
        v = tr["v_x"][m]
        fx, fz = tr["fx_front"][m], tr["fz_fl"][m] + tr["fz_fr"][m]
        for name, kw in (("tf_base", dict(model="brush")),
                         ("tf_imp", dict(model="mf", shape=DEFAULT_SHAPE))):
            f = fit_window(v * (1 + kap), v, fx, fz, fit_dv=False, **kw)
            row[name + "_mu"], row[name + "_c"] = f.mu, f.slip_stiffness
        sf = fit_shape(v * (1 + kap), v, fx, fz, fit_dv=False)
        row["tf_shape"] = list(sf.shape)
        row["_truth"] = (v, v * (1 + kap), fx, fz)
        out.append(row)
    return out


def learned_refits(rows: list[dict]) -> None:
    """Leave-one-drive-out: the shape factor c the estimator learns from the other drives'
    windows (``FrictionEstimator.shape_from_window``, pooled as ``learn_shape`` pools it), then
    each window refitted with it (``refit``); the truth-fed fit is repeated with that c too."""
    loaded = load_config(ROOT / "config" / "demo-ev.toml")
    probe = FrictionEstimator(loaded)
    fits = []   # (seed, surface, c, σ_c) of each window that teaches the shape
    for r in rows:
        if "_rows" not in r or not r.get("imp_valid") or r["util_est"] < probe.opt["shape_min_utilization"]:
            continue
        rws = np.array(r["_rows"])
        if r.get("_scale"):     # the estimator learns c from the force-balance scaled force
            rws[:, 3] /= r["_scale"]["scale"]
        got = probe.shape_from_window(rws, r["_v0_std"])
        if got is not None:
            fits.append((r["seed"], r["surface"], got[0], got[1]))
    for r in rows:
        if "_rows" not in r:
            continue
        fe = FrictionEstimator(loaded)
        for seed, surf, c, sd in fits:
            if (seed, surf) != (r["seed"], r["surface"]):
                fe.learn_shape(c, sd)
        if fe.shape_count == 0:
            continue
        rec = fe.refit(np.asarray(r["_rows"]), "excitation", r["_v0_std"], scale=r.get("_scale"))
        r.update(lrn_mu=rec["mu"], lrn_std=rec["mu_std"], lrn_c=rec["slip_stiffness"],
                 lrn_valid=rec["valid"], lrn_shape=list(fe.shape), lrn_n=fe.shape_count)
        # the same without the force balance: the nominal torque scale (the previous method)
        nom = fe.refit(np.asarray(r["_rows"]), "excitation", r["_v0_std"], scale=None)
        r.update(nom_mu=nom["mu"], nom_std=nom["mu_std"], nom_c=nom["slip_stiffness"],
                 nom_valid=nom["valid"])
        tf = r["_truth"]
        f = fit_window(tf[1], tf[0], tf[2], tf[3], fit_dv=False, model="mf", shape=fe.shape)
        r["tf_lrn_mu"], r["tf_lrn_c"] = f.mu, f.slip_stiffness


def _stats(rows, key, std_key=None, c_key=None, valid_key=None):
    e = np.array([r[key] - r["mu_true"] for r in rows if r.get(key) is not None])
    if e.size == 0:
        return None
    d = dict(n=int(e.size), bias=float(e.mean()), rmse=float(np.sqrt(np.mean(e ** 2))),
             max=float(np.max(np.abs(e))), within=float(np.mean(np.abs(e) <= 0.05)))
    if valid_key:
        ev = np.array([r[key] - r["mu_true"] for r in rows
                       if r.get(key) is not None and r.get(valid_key)])
        d["valid_n"] = int(ev.size)
        d["valid_within"] = float(np.mean(np.abs(ev) <= 0.05)) if ev.size else math.nan
    if std_key:
        s = np.array([r[std_key] for r in rows if r.get(key) is not None])
        d["cover"] = float(np.mean(np.abs(e) <= 2 * s))
        d["std"] = float(np.median(s))
    if c_key:
        ce = np.array([r[c_key] / r["c_true"] - 1 for r in rows if r.get(c_key) is not None])
        d["c_bias"], d["c_max"] = float(ce.mean()), float(np.max(np.abs(ce)))
        d["c_within"] = float(np.mean(np.abs(ce) <= 0.10))
    return d


def table(rows: list[dict], seeds: int, wall: float, load=None) -> str:
    L = []
    L.append("| surface | util bin | method | windows | μ bias | μ RMSE | max abs μ err | abs μ err ≤ 0.05 | "
             "valid: n, abs μ err ≤ 0.05 | C bias | max abs C err | abs C err ≤ 10 % | median μ std | ±2σ coverage |")
    L.append("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    methods = (("baseline (brush eq. 3.36)", "base_mu", "base_std", "base_c", "base_valid"),
               ("improved, prior shape + force balance", "imp_mu", "imp_std", "imp_c", "imp_valid"),
               ("improved, learned shape, nominal torque scale", "nom_mu", "nom_std", "nom_c", "nom_valid"),
               ("improved, learned shape + force balance", "lrn_mu", "lrn_std", "lrn_c", "lrn_valid"),
               ("truth-fed brush", "tf_base_mu", None, "tf_base_c", None),
               ("truth-fed MF, prior shape", "tf_imp_mu", None, "tf_imp_c", None),
               ("truth-fed MF, learned shape", "tf_lrn_mu", None, "tf_lrn_c", None))
    # truth's peak utilization bins, and the estimator's own flag: valid windows whose fitted
    # utilization reached claim_min_utilization (0.7), the ones the ±0.05 figure is for
    bins = (("all", 0.0, 9.0, "util_true"), ("< 0.7", 0.0, 0.7, "util_true"),
            ("≥ 0.7", 0.7, 9.0, "util_true"), ("flagged high_utilization", 0.5, 9.0, "high_util"))
    for s in SURF:
        for bname, lo, hi, key in bins:
            sel = [r for r in rows if r["surface"] == s and lo <= float(r.get(key) or 0.0) < hi]
            if not sel:
                continue
            for mname, k, sk, ck, vk in methods:
                d = _stats(sel, k, sk, ck, vk)
                if d is None:
                    continue
                cov = f"{d['cover']:.2f}" if "cover" in d else "–"
                sd = f"{d['std']:.3f}" if "std" in d else "–"
                vw = (f"{d['valid_n']}, {d['valid_within']:.2f}" if d.get("valid_n") else
                      ("0" if "valid_n" in d else "–"))
                L.append(f"| {s} | {bname} | {mname} | {d['n']} | {d['bias']:+.3f} | {d['rmse']:.3f} | "
                         f"{d['max']:.3f} | {d['within']:.2f} | {vw} | {100 * d['c_bias']:+.1f} % | "
                         f"{100 * d['c_max']:.1f} % | {d['c_within']:.2f} | {sd} | {cov} |")
    found = sum(r["found"] for r in rows)
    valid = sum(bool(r.get("imp_valid")) for r in rows)
    crlb = np.array([r["crlb_std"] for r in rows if r.get("crlb_std") is not None])
    fit = np.array([r["fit_std"] for r in rows if r.get("fit_std") is not None])
    tot = np.array([r["imp_std"] for r in rows if r.get("imp_std") is not None])
    utils = np.array([r["util_true"] for r in rows])
    shapes = [r["lrn_shape"] for r in rows if "lrn_shape" in r]
    L.append("")
    ks = sorted({r["seed"] for r in rows})
    L.append(f"{len(rows)} excitations ({seeds} seeds{f' ({ks[0]}–{ks[-1]})' if ks and ks[0] else ''} × 3 surfaces × 2 holds, brake and regeneration), "
             f"truth peak utilization {utils.min():.2f}–{utils.max():.2f}; {found} found by the "
             f"estimator, {valid} of them valid. Median std of μ (improved): CRLB "
             f"{np.median(crlb):.4f}, the fit's own σ̂²(JᵀJ)⁻¹ {np.median(fit):.4f}, published "
             f"(with model and sensor-scale error) {np.median(tot):.3f}."
             + (f" Learned shape factor c (E held at {DEFAULT_SHAPE[1]}) "
                f"{min(x[0] for x in shapes):.3f}–{max(x[0] for x in shapes):.3f} from "
                f"{max(r.get('lrn_n', 0) for r in rows)} windows; the prior c is {DEFAULT_SHAPE[0]}, "
                f"the truth tyre's (c, E) = (1.45, 0.30)." if shapes else ""))
    L.append("")
    L.append("By hold (mean relative μ error of the learned-shape estimate without → with the force "
             "balance; the balance's measured front/hold scale mismatch d and the front scale it "
             "applies; the sim's front motor reads +1.8 %, the rear −1.2 %):")
    L.append("")
    L.append("| surface | hold | windows | rel. μ err, nominal scale | rel. μ err, force balance | mismatch d | applied front scale |")
    L.append("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for s in SURF:
        for hold in ("brake", "regen"):
            sel = [r for r in rows if r["surface"] == s and r["hold"] == hold
                   and r.get("lrn_mu") is not None and r.get("nom_mu") is not None]
            if not sel:
                continue
            en = np.mean([r["nom_mu"] / r["mu_true"] - 1 for r in sel])
            el = np.mean([r["lrn_mu"] / r["mu_true"] - 1 for r in sel])
            dm = [r["fb_mismatch"] for r in sel if r.get("fb_mismatch") is not None]
            sc = [r["fb_scale"] for r in sel if r.get("fb_scale") is not None]
            L.append(f"| {s} | {hold} | {len(sel)} | {100 * en:+.1f} % | {100 * el:+.1f} % | "
                     f"{100 * np.mean(dm):+.1f} % | {np.mean(sc):.4f} |" if dm and sc else
                     f"| {s} | {hold} | {len(sel)} | {100 * en:+.1f} % | {100 * el:+.1f} % | – | – |")
    L.append("")
    la = load or (math.nan, math.nan)
    L.append(f"Machine: {_cpu()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
             f"{platform.system()} {platform.release()}; {wall:.0f} s wall (shared cores; 1-min load "
             f"average {la[0]:.2f} at the start, {la[1]:.2f} at the end).")
    return "\n".join(L)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_doc(path: Path, text: str) -> None:
    block = f"{BEGIN}\n{text}\n{END}"
    doc = path.read_text(encoding="utf-8") if path.exists() else "# Friction estimation\n\n"
    if BEGIN in doc and END in doc:
        a, b = doc.index(BEGIN), doc.index(END) + len(END)
        doc = doc[:a] + block + doc[b:]
    else:
        doc = doc.rstrip() + "\n\n" + block + "\n"
    path.write_text(doc, encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=15)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed … first-seed + seeds − 1 (e.g. 15: held-out seeds)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "friction.md")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    load0 = os.getloadavg()[0]
    jobs = [(s, k) for k in range(a.first_seed, a.first_seed + a.seeds) for s in SURF]
    with mp.get_context("spawn").Pool(a.jobs) as pool:
        rows = [r for part in pool.imap(run_one, jobs) for r in part]
    learned_refits(rows)
    wall = time.monotonic() - t0
    text = table(rows, a.seeds, wall, (load0, os.getloadavg()[0]))
    print(text)
    write_doc(a.out, text)
    if a.json:
        a.json.write_text(json.dumps([{k: v for k, v in r.items() if not k.startswith("_")}
                                      for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
