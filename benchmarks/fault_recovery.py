"""The outcome of every injected fault for friction, planar l_f and the excitation planner: the
drives and faults of tests/test_fault_recovery.py, one markdown table row per fault (what the
test asserts, shown as numbers). ``python benchmarks/fault_recovery.py [FAULT ...]``."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import machine  # noqa: E402
from fault_helpers import FAULTS, make_fault, run_frames  # noqa: E402
import test_fault_recovery as tfr  # noqa: E402

from canest.config import load_config  # noqa: E402


def _mu(rec):
    if rec["valid"]:
        return f"{rec['mu']:.3f} ± {rec['mu_std']:.3f}"
    return "invalid (" + (rec["reason"] or "").replace("not excited enough or uncertain", "uncertain") + ")"


def friction_row(cfg, drive, fault):
    frames, truth = drive
    t0 = frames[0].timestamp
    fl = make_fault(fault, t0, tfr.FRICTION_FAULT_AT) if fault else None
    _, r = run_frames(cfg, frames, fl)
    ex1, ex2 = truth["excitations"]
    first = [rec for tc, _o, rec in r.friction_records if not rec["passive"] and tc < ex2["t_start"]]
    second = [rec for tc, _o, rec in r.friction_records
              if not rec["passive"] and ex2["t_start"] < tc < ex2["t_end"] + 3.0]
    return "; ".join(_mu(x) for x in first) or "—", "; ".join(_mu(x) for x in second) or "—"


def planar_row(cfg, drive, fault):
    frames, t_truth, lf_truth = drive
    t0 = frames[0].timestamp
    fl = make_fault(fault, t0, tfr.PLANAR_FAULT_AT) if fault else None
    a = run_frames(cfg, frames, fl)[1].arrays()
    lf = a[("planar_inertia", "cog_to_front_axle_m_planar")]
    v = lf[:, 3] > 0
    z = np.abs(lf[v, 1] - np.interp(lf[v, 0], t_truth, lf_truth)) / lf[v, 2]
    end = (fl.end if fl else tfr.PLANAR_FAULT_AT) + 0.5
    s_after = lf[np.searchsorted(lf[:, 0], t0 + end), 2]
    return (f"{lf[-1, 1]:.3f} ± {lf[-1, 2]:.3f}", f"{z.max():.2f}", f"{s_after:.3f} → {lf[-1, 2]:.3f}",
            "yes" if a[("planar_inertia", "yaw_inertia_kgm2_planar")][:, 3].any() else "no")


def planner_row(cfg, fault):
    fl = make_fault(fault, tfr.T0_SIM, tfr.PLANNER_FAULT_AT) if fault else None
    with pytest.MonkeyPatch.context() as mp:
        res, r, active = tfr.closed_loop(mp, cfg, fl)
    start = tfr.PLANNER_FAULT_AT
    ramp = [x for x in res.planner.attempts if x["t_ramp"] is not None][0]
    if fl is None:
        return ramp["outcome"], "—", "—", "—"
    quiet_to = start + 1.0 if fl.shift else fl.end
    during = active[(active > start) & (active < quiet_to)]
    last = f"{during.max() - start:.2f} s" if len(during) else "0 s"
    again = active[active > quiet_to + 0.2]
    return (f"{ramp['outcome']} ({ramp['reason']})" if ramp["reason"] else ramp["outcome"],
            last, str(len(during)), f"{again.min():.1f} s" if len(again) else "no")


def main(names):
    cfg = load_config(tfr.CFG)
    exd, circ = tfr.excitation_drive(), tfr.circle_drive(cfg)
    print(f"machine: {machine(where=True)}")
    print("| fault | friction: window(s) of the first ramp (fault at 8 s) | the next excitation | "
          "planar l_f at the end | max \\|z\\| | std after the fault → end | I_z valid | "
          "planner: first ramp | last request after the fault began | requests during it | "
          "next ramp |")
    print("|---|---|---|---|---:|---|---|---|---:|---:|---|")
    w0 = time.monotonic()
    for name in names:
        f1, f2 = friction_row(cfg, exd, name)
        p = planar_row(cfg, circ, name)
        q = planner_row(cfg, name)
        print(f"| {name or 'clean'} | {f1} | {f2} | {' | '.join(p)} | {' | '.join(q)} |", flush=True)
    print(f"\n{time.monotonic() - w0:.0f} s wall")


if __name__ == "__main__":
    main(sys.argv[1:] or [None, *FAULTS])
