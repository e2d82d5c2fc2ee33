"""v_x on the shipped RAV4 drive against the logger's own u-blox GNSS speed (not on CAN, so canest
never sees it): RMSE, bias, and the share of valid samples within 2·sqrt(std² + σ_gnss²) of the
GNSS speed (σ_gnss = 0.1 m/s, the receiver's own error): the estimate's std must cover what the
wheel speeds cannot know (their scale). Prints one markdown row: options, valid share, RMSE, bias,
RMS std, share within the bound.

    python benchmarks/rav4_gnss.py [--skip-s 5] [--set velocity.wheel_radius_rel_std=0.01]
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from estimator_accuracy import run_chain  # noqa: E402
from _machine import machine  # noqa: E402

SIGMA_GNSS = 0.1


def gnss(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return (np.array([float(r["t"]) for r in rows]), np.array([float(r["speed_mps"]) for r in rows]))


def evaluate(loaded, skip_s: float) -> dict:
    T, val, std, ok, _chain, _sig = run_chain(ROOT / "recordings" / "rav4" / "can.log", loaded)
    tg, vg = gnss(ROOT / "recordings" / "rav4" / "gnss_ublox.csv")
    inside = (T >= tg[0]) & (T <= tg[-1]) & (T - T[0] >= skip_s)
    ref = np.interp(T, tg, vg)
    sel = ok["vx_mps"] & inside
    e = val["vx_mps"][sel] - ref[sel]
    s = std["vx_mps"][sel]
    bound = 2.0 * np.sqrt(s ** 2 + SIGMA_GNSS ** 2)
    return {"valid_share": float(sel.sum() / max(inside.sum(), 1)), "samples": int(sel.sum()),
            "rmse": float(np.sqrt(np.mean(e ** 2))), "bias": float(np.mean(e)),
            "rms_std": float(np.sqrt(np.mean(s ** 2))), "within": float(np.mean(np.abs(e) <= bound))}


def main(argv=None) -> int:
    from canest.config import load_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-s", type=float, default=5.0, help="leave out the first seconds (start-up)")
    ap.add_argument("--set", action="append", default=[], metavar="EST.KEY=VALUE",
                    help="an [estimators.EST] option for this run (e.g. velocity.wheel_radius_rel_std=0.01)")
    a = ap.parse_args(argv)
    loaded = load_config(ROOT / "config" / "rav4.toml")
    est = dict(loaded.model.estimators or {})
    for item in a.set:
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        est.setdefault(section, {})[name] = float(value)
    loaded.model = loaded.model.model_copy(update={"estimators": est})
    r = evaluate(loaded, a.skip_s)
    print(f"| {' '.join(a.set) or 'defaults'} | {r['valid_share']:.0%} | {r['rmse']:.3f} | {r['bias']:+.3f} "
          f"| {r['rms_std']:.3f} | {r['within']:.0%} |")
    print(f"`python benchmarks/rav4_gnss.py {' '.join('--set ' + x for x in a.set)}`; {machine()}")
    return 0 if math.isfinite(r["rmse"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
