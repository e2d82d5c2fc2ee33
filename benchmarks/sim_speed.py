"""How long the simulator takes for 10 minutes of driving (kernel, sensors + encoding, writing).

    python benchmarks/sim_speed.py [--duration 600] [--scenario city]

Prints one line per stage and the real-time factor. The figure goes in docs/performance.md.
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from canest.io.writers import write_log
from canest.sim.recording import frame_batch, merge_frames, truth_table, write_truth_csv
from canest.sim.run import run_scenario
from canest.sim.sensors import build_frames


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--scenario", default="city")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    c0 = time.process_time()
    t0 = time.perf_counter()
    run = run_scenario(a.scenario, seed=a.seed, duration_s=a.duration)
    t1 = time.perf_counter()
    c1 = time.process_time()
    frames = build_frames(run, run.seed)
    merged = merge_frames(frames)
    t2 = time.perf_counter()
    c2 = time.process_time()
    with tempfile.TemporaryDirectory() as d:
        write_log(Path(d) / "x.log", frame_batch(*merged))
        cols, table = truth_table(run)
        write_truth_csv(Path(d) / "x.truth.csv", cols, table)
        size = (Path(d) / "x.log").stat().st_size
    t3 = time.perf_counter()
    c3 = time.process_time()
    n = len(merged[0])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}")
    print(f"{a.scenario}, {a.duration:.0f} s simulated at 1 ms steps ({int(a.duration * 1000)} steps)")
    print(f"  vehicle + driver kernel : {t1 - t0:6.2f} s wall, CPU {c1 - c0:6.2f} s "
          f"({(c1 - c0) / a.duration * 1e3:.1f} ms CPU per simulated s)")
    print(f"  sensors + encoding      : {t2 - t1:6.2f} s wall, CPU {c2 - c1:6.2f} s  ({n} frames)")
    print(f"  candump + truth CSV     : {t3 - t2:6.2f} s wall, CPU {c3 - c2:6.2f} s  ({size / 1e6:.1f} MB log)")
    print(f"  total                   : {t3 - t0:6.2f} s wall, CPU {c3 - c0:6.2f} s  "
          f"= {a.duration / (t3 - t0):.0f}x real time ({a.duration / (c3 - c0):.0f}x on an idle core)")


if __name__ == "__main__":
    main()
