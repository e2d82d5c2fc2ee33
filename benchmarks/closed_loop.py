"""Closed-loop friction estimation in the simulator: canest's planner excites the car.

For each seed the ``mixed_long`` scenario (five minutes over dry, wet and snow, no scripted
excitation) runs through :func:`canest.sim.closed_loop.run_closed_loop`: the simulated car's CAN
frames go through canest's live pipeline (per-frame decoder, estimator chain, excitation
planner), the gateway sends CANEST_EXCITATION_REQ, the car's VCU applies it. Reported per seed:
the planner's excitations and aborts (by reason), the friction estimator's excitation windows,
and each window's μ against the simulator's truth (the tyre's peak force coefficient at the
axle's load over the window), with the machine and its load average.

    python benchmarks/closed_loop.py --seeds 0,1,2 [--scenario mixed_long] [--jobs 2] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_seed(args) -> dict:
    scenario, seed = args
    from canest.sim.closed_loop import friction_vs_truth, run_closed_loop

    t0 = time.perf_counter()
    res = run_closed_loop(scenario, seed=seed, keep_frames=False)
    wall = time.perf_counter() - t0
    pl = res.summary["excitation_planner"]
    rows = friction_vs_truth(res)
    return {"seed": seed, "scenario": scenario, "duration_s": res.run.duration_s, "wall_s": wall,
            "excitations": pl["excitations"], "aborts": pl["aborts"],
            "aborts_by_reason": pl["aborts_by_reason"],
            "attempts": [{k: a[k] for k in ("t_ramp", "t_end", "outcome", "reason", "end", "peak_request_nm")}
                         | {"util_planned": (a["plan"] or {}).get("util"),
                            "hold": (a["plan"] or {}).get("hold"),
                            "mu_assumed": (a["plan"] or {}).get("mu_assumed")} for a in pl["attempts"]],
            "windows": rows, "vcu": {"received": res.vcu.received, "rejected": res.vcu.rejected,
                                     "active_frames": res.vcu.active_frames}}


def table(results: list[dict]) -> str:
    lines = ["| seed | excitations (ends; holds) | aborts (reason) | windows | valid | μ true → estimate (±std) per window | max abs μ err (valid) | wall s |",
             "| ---: | ---: | --- | ---: | ---: | --- | ---: | ---: |"]
    for r in results:
        ab = ", ".join(f"{k} {v}" for k, v in sorted(r["aborts_by_reason"].items())) or "–"
        ends, holds = {}, {}
        for a in r["attempts"]:
            if a["outcome"] == "done":
                ends[a["end"]] = ends.get(a["end"], 0) + 1
            if a["t_ramp"] is not None and a.get("hold"):
                holds[a["hold"]] = holds.get(a["hold"], 0) + 1
        exc = (f"{r['excitations']} ({', '.join(f'{k} {v}' for k, v in sorted(ends.items()))}; "
               f"{', '.join(f'{k} {v}' for k, v in sorted(holds.items()))})")
        w = r["windows"]
        val = [x for x in w if x["valid"]]
        cells = "; ".join(f"{x['mu_true']:.2f} → {x['mu']:.3f} ± {x['mu_std']:.3f} @ {x['max_utilization']:.2f}"
                          f"{'' if x['valid'] else ' (invalid)'}" for x in w if x["mu"] is not None)
        err = max((abs(x["mu_error"]) for x in val), default=float("nan"))
        lines.append(f"| {r['seed']} | {exc} | {r['aborts']} ({ab}) | {len(w)} | {len(val)} | "
                     f"{cells} | {err:.3f} | {r['wall_s']:.0f} |")
    allv = [x for r in results for x in r["windows"] if x["valid"]]
    high = [x for x in allv if x.get("high_utilization")]
    for name, sel in (("Valid windows", allv),
                      ("Of them flagged high_utilization (fitted utilization ≥ 0.7, the ±0.05 claim)", high)):
        if not sel:
            continue
        import numpy as np
        e = np.array([x["mu_error"] for x in sel])
        by = {}
        for x in sel:
            by.setdefault(round(x["mu_true"], 1), []).append(x)
        lines.append("")
        lines.append(f"{name}: {len(sel)}; μ error mean {e.mean():+.3f}, RMSE "
                     f"{np.sqrt(np.mean(e ** 2)):.3f}, max abs {np.abs(e).max():.3f}; "
                     f"abs error ≤ 0.05 in {np.mean(np.abs(e) <= 0.05):.0%}; truth within ±2σ in "
                     f"{np.mean([abs(x['mu_error']) <= 2 * x['mu_std'] for x in sel]):.0%}; utilization "
                     f"{min(x['max_utilization'] for x in sel):.2f}–{max(x['max_utilization'] for x in sel):.2f}. "
                     "By surface (true μ): "
                     + ", ".join(f"{k:.1f}: n {len(v)}, RMSE "
                                 f"{np.sqrt(np.mean([x['mu_error'] ** 2 for x in v])):.3f}, max abs "
                                 f"{max(abs(x['mu_error']) for x in v):.3f}, C within 10 % "
                                 f"{np.mean([abs(x['slip_stiffness'] / x['slip_stiffness_true'] - 1) <= 0.1 for x in v]):.0%}, "
                                 f"utilization {min(x['max_utilization'] for x in v):.2f}–{max(x['max_utilization'] for x in v):.2f}"
                                 for k, v in sorted(by.items(), reverse=True)) + ".")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    ap.add_argument("--scenario", default="mixed_long")
    ap.add_argument("--jobs", type=int, default=1, help="processes (the machine has 2 shared cores)")
    ap.add_argument("--json", metavar="PATH", help="write the per-seed results as JSON")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    t0 = time.perf_counter()
    jobs = [(a.scenario, s) for s in seeds]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            results = list(ex.map(run_seed, jobs))
    else:
        results = [run_seed(j) for j in jobs]
    print(table(results))
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"\nMachine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"{len(seeds)} runs in {time.perf_counter() - t0:.0f} s wall with {a.jobs} job(s); "
          f"load average at the end {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
