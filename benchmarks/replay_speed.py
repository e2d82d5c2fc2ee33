"""Whole-process replay speed against the per-frame baseline, on one real log repeated.

The recording is the shipped RAV4 drive (``recordings/rav4/can.log``) repeated to ``--frames``
frames of candump text (as ``decode_throughput.py`` builds it; 1,000,000 frames ≈ 10 min of
driving). Each variant runs in a fresh process, wall time from spawn to exit (imports included),
its CPU time and peak RSS:

- **baseline**: python-can's ``LogReader`` and cantools' ``decode_message`` per frame of the
  DBC's messages on ``can0`` (what a user writes by hand; decodes, keeps nothing);
- ``canest replay`` with its defaults (100 Hz estimators, the summary), and with
  ``--tick-hz 10`` and ``--tick-hz 1``;
- ``canest replay --out`` (the MCAP of signals and estimates, the default channels).

The variants run interleaved, ``--runs`` rounds; per variant the fastest round counts (the
machine is shared: the median is printed too). Ratios are the baseline's wall time over the
variant's, so 5× means five times as fast. One default replay runs first, not counted: the
first replay of an install long enough to run its kernels compiled (``CANEST_JIT=auto``: a
minute of driving) compiles and caches them, which takes minutes once. ``CANEST_JIT`` is left as the caller's environment
has it (default ``auto``, what a user gets).

Usage: python benchmarks/replay_speed.py [--frames 1000000] [--runs 3] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import _machine  # noqa: E402
from decode_throughput import make_log  # noqa: E402

RAV4 = ROOT / "recordings" / "rav4"
CONFIG = ROOT / "config" / "rav4.toml"


def _run(argv: list[str]) -> tuple[float, float, float]:
    """``(wall s, CPU s, peak RSS MB)`` of one child process (its own rusage, by ``os.wait4``);
    raises on a non-zero exit."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}:\n{err[-2000:]}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0


def variants(log: Path, work: Path) -> dict[str, list[str]]:
    py = sys.executable
    replay = [py, "-m", "canest", "replay", str(log), "-c", str(CONFIG), "--no-progress",
              "--summary", str(work / "summary.json")]
    return {
        "baseline (python-can LogReader + cantools decode_message)":
            [py, str(Path(__file__).resolve().parent / "_baseline.py"), str(log),
             str(RAV4 / "toyota_new_mc_pt_generated.dbc")],
        "canest replay (defaults: 100 Hz estimators, summary)": replay,
        "canest replay --tick-hz 10": replay + ["--tick-hz", "10"],
        "canest replay --tick-hz 1": replay + ["--tick-hz", "1"],
        "canest replay --out MCAP": replay + ["--out", str(work / "out.mcap")],
    }


def measure(cmds: dict[str, list[str]], runs: int) -> dict[str, list[tuple]]:
    first = list(cmds.values())[1]
    w, c, _ = _run(first)     # not counted: fills numba's cache of the kernels if it is empty
    print(f"warm-up (a default replay, compiles the kernels once per install): {w:.2f} s wall, "
          f"{c:.2f} s CPU", file=sys.stderr)
    got: dict[str, list[tuple]] = {name: [] for name in cmds}
    for r in range(runs):
        for name, argv in cmds.items():
            got[name].append(_run(argv))
            w, c, m = got[name][-1]
            print(f"round {r + 1}: {name}: {w:.2f} s wall, {c:.2f} s CPU, {m:.0f} MB",
                  file=sys.stderr)
    return got


def table(got: dict[str, list[tuple]], frames: int) -> tuple[str, dict]:
    base = min(w for w, _, _ in next(iter(got.values())))
    rows, out = [], {}
    for name, runs in got.items():
        w, c, m = min(runs)
        med = statistics.median(x[0] for x in runs)
        rows.append(f"| {name} | {w:.2f} | {med:.2f} | {c:.2f} | {m:.0f} | "
                    f"{frames / w / 1e3:,.0f}k | {base / w:.2f}× |")
        out[name] = {"wall_s": w, "median_wall_s": med, "cpu_s": c, "peak_rss_mb": m,
                     "frames_per_s": frames / w, "x_baseline": base / w}
    head = ["| run | fastest wall s | median wall s | CPU s | peak RSS MB | frames/s | × baseline |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    return "\n".join(head + rows), out


def verdicts(res: dict) -> list[str]:
    by = {k.split(" (")[0] if k.startswith("canest replay (") else k: v for k, v in res.items()}
    d, o = by["canest replay"], by["canest replay --out MCAP"]
    return [
        f"default replay ≥ 5× the baseline (aim 20×): {d['x_baseline']:.2f}× — "
        f"{'met' if d['x_baseline'] >= 5 else 'missed'}",
        f"replay --out ≥ 2× the baseline and ≥ 300k frames/s: {o['x_baseline']:.2f}×, "
        f"{o['frames_per_s'] / 1e3:,.0f}k frames/s — "
        f"{'met' if o['x_baseline'] >= 2 and o['frames_per_s'] >= 3e5 else 'missed'}",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--runs", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        log = work / "rav4.log"
        n = make_log(log, args.frames)
        print(f"log: {n:,} frames, {log.stat().st_size / 1e6:.1f} MB", file=sys.stderr)
        got = measure(variants(log, work), max(1, args.runs))
    text, res = table(got, n)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(text)
    print()
    for v in verdicts(res):
        print(f"- {v}")
    print(f"\nCANEST_JIT={os.environ.get('CANEST_JIT', 'auto')}; load average at the end "
          f"{load:.2f}; machine: {_machine.machine()}.")
    if args.json:
        args.json.write_text(json.dumps({"frames": n, "runs": res}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
