"""Accuracy and the honesty contract on the simulator family (drives the estimators were not tuned on).

Draws each seed of a set in ``benchmarks/family_sets.toml`` (``dev``: drives one may tune on;
``heldout``: the frozen test set, for reporting only) with :mod:`canest.sim.family`, writes its
config, scenario, recording and truth under ``--work`` (reused when present: delete it after
changing the family), runs the estimator chain on each exactly as ``estimator_accuracy.py`` does,
with the drive's own config, and prints the pooled honesty table, the per-drive table and the
accuracy table. With ``--doc`` the pooled table goes into that markdown file (``docs/accuracy.md``)
between ``<!-- family-<set>:begin/end -->``.

Usage::

    python benchmarks/family_accuracy.py --set heldout [--work build/family] [--doc docs/accuracy.md]
        [--jobs 2]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from canest.config import load_config  # noqa: E402
from canest.sim.family import draw, write_drive  # noqa: E402
import estimator_accuracy as ea  # noqa: E402
from honesty_report import drives_table, pooled_table  # noqa: E402

BASE_CONFIG = ROOT / "config" / "demo-ev.toml"


def seeds_of(name: str, path: Path = ROOT / "benchmarks" / "family_sets.toml") -> list[int]:
    sets = tomllib.loads(path.read_text(encoding="utf-8"))
    if name not in sets:
        raise SystemExit(f"no set {name!r} in {path} (sets: {', '.join(sets)})")
    return [int(s) for s in sets[name]]


def drive_dir(seed: int, work: Path) -> Path:
    """The drive's directory under ``work``, simulated first if it is not there yet."""
    d = work / f"family_{seed}"
    if not any(d.glob("*.truth.json")):
        write_drive(draw(seed, BASE_CONFIG), work, BASE_CONFIG)
    return d


def evaluate_seed(seed: int, work: Path) -> dict:
    d = drive_dir(seed, work)
    truth = next(d.glob("*.truth.json"))
    r = ea.evaluate(truth, load_config(d / "config.toml"))
    r["kind"] = draw(seed, BASE_CONFIG).kind
    motors = json.loads(truth.read_text()).get("motors", {})
    gains = [m["torque_gain_error"] for m in motors.values() if "torque_gain_error" in m]
    r["torque_gain_error"] = float(np.mean(gains)) if gains else math.nan
    return r


def mass_table(results: list[dict]) -> str:
    """The final mass error of each drive against the motors' torque scale error (the mean of
    the axles': eq. 3.32 sees m / k, not m), the naive batch fit's on the same drive, and pooled:
    the RMS of each, of the mass error less the torque scale's, and their correlation."""
    rows = ["| drive | mass err | torque scale err | mass err less torque scale | naive batch LS |",
            "| --- | --- | --- | --- | --- |"]
    e, k, nb = [], [], []
    for r in results:
        m, g = r["mass"]["err_rel"], r["torque_gain_error"]
        n = r["naive"]["mass_err_rel"]
        rows.append(f"| {r['name']} | {100 * m:+.2f} % | {100 * g:+.2f} % | {100 * (m - g):+.2f} % | "
                    f"{100 * n:+.2f} % |")
        e.append(m), k.append(g), nb.append(n)
    e, k, nb = (np.array(x, float) for x in (e, k, nb))
    ok = np.isfinite(e) & np.isfinite(k)

    def rms(x):
        return 100 * float(np.sqrt(np.nanmean(np.square(x))))
    corr = float(np.corrcoef(e[ok], k[ok])[0, 1]) if ok.sum() > 2 else math.nan
    rows.append(f"| **RMS** | {rms(e):.2f} % | {rms(k):.2f} % | {rms((e - k)[ok]):.2f} % | "
                f"{rms(nb):.2f} % |")
    return "\n".join(rows) + f"\n\nCorrelation of the mass error with the torque scale error: {corr:.2f}."


def run_all(seeds: list[int], work: Path, jobs: int) -> list[dict]:
    """Every seed's result, in the seeds' order, ``jobs`` drives at a time; progress on stderr."""
    if jobs <= 1:
        out = []
        for i, seed in enumerate(seeds):
            print(f"[{i + 1}/{len(seeds)}] family_{seed} ...", file=sys.stderr, flush=True)
            out.append(evaluate_seed(seed, work))
        return out
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(jobs) as pool:
        futures = {pool.submit(evaluate_seed, seed, work): seed for seed in seeds}
        done = {}
        for k, f in enumerate(as_completed(futures)):
            done[futures[f]] = f.result()
            print(f"[{k + 1}/{len(seeds)}] family_{futures[f]} done", file=sys.stderr, flush=True)
    return [done[s] for s in seeds]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="dev", help="dev | dev_excitation | heldout (benchmarks/family_sets.toml)")
    ap.add_argument("--seeds", type=int, nargs="*", help="instead of a set: these seeds")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "family")
    ap.add_argument("--doc", type=Path, default=None, help="write the pooled table into this markdown file")
    ap.add_argument("--jobs", type=int, default=1, help="drives simulated and scored in parallel")
    a = ap.parse_args(argv)
    seeds = a.seeds or seeds_of(a.set)
    t_start, load_start = time.monotonic(), os.getloadavg()
    results = run_all(seeds, a.work, a.jobs)
    kinds = ", ".join(f"family_{r['name'].split('_')[-1]} {r['kind']}" for r in results)
    cmd = f"python benchmarks/family_accuracy.py --set {a.set}"
    pooled = (pooled_table(results) + f"\n\nDrives: {kinds}.\n\n`{cmd}`; "
              + ea.machine_line(t_start, load_start))
    per_drive = drives_table(results)
    print(pooled)
    print(per_drive)
    print(mass_table(results))
    print(ea.table(results))
    if a.doc and not a.seeds:
        ea.write_doc(a.doc, pooled, f"<!-- family-{a.set}:begin -->", f"<!-- family-{a.set}:end -->")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
