"""Peak memory and wall time of ``canest replay`` against the recording's length.

The shipped RAV4 drive (``recordings/rav4/can.log``, candump) is repeated until it holds N frames,
each copy shifted in time to follow the one before (one frame period later), into a temporary
directory; then, for each N, ``canest replay FILE -c config/rav4.toml --summary S --no-progress``
(plus ``--tick-hz`` if given) runs in a child process and its peak RSS (``wait4``'s ``ru_maxrss``)
and wall time are reported. ``--tree`` runs another checkout's code on the same files (its
directory first on ``PYTHONPATH``), so a before/after pair is measured in one run.

Usage: python benchmarks/replay_memory.py [--frames 1000000 5000000] [--tree DIR]
                                          [--tick-hz 1] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)

RAV4 = ROOT / "recordings" / "rav4" / "can.log"


def repeated_log(out: Path, frames: int) -> int:
    """Write the RAV4 drive repeated to ``frames`` frames (times shifted per copy); returns the
    frame count written."""
    lines = RAV4.read_text().splitlines()
    times = [float(ln[1:ln.index(")")]) for ln in lines]
    rests = [ln[ln.index(")"):] for ln in lines]
    period = (times[-1] - times[0]) / (len(times) - 1)
    span = times[-1] - times[0] + period
    n = 0
    with out.open("w") as f:
        rep = 0
        while n < frames:
            off = rep * span
            k = min(len(lines), frames - n)
            f.write("".join(f"({t + off:.6f}{r}\n" for t, r in zip(times[:k], rests[:k])))
            n += k
            rep += 1
    return n


def run_replay(tree: Path, log: Path, summary: Path, tick_hz) -> dict:
    """One ``canest replay`` in a child process: peak RSS (MB), wall time, frames and ticks."""
    cmd = [sys.executable, "-m", "canest", "replay", str(log), "-c", str(ROOT / "config" / "rav4.toml"),
           "--summary", str(summary), "--no-progress"]
    if tick_hz is not None:
        cmd += ["--tick-hz", str(tick_hz)]
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=str(tree), stdout=subprocess.DEVNULL)
    _pid, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"replay failed ({status}): {' '.join(cmd)}")
    s = json.loads(summary.read_text())
    return {"peak_rss_mb": ru.ru_maxrss / 1024.0, "wall_s": wall, "frames": s["frames"],
            "ticks": s["ticks"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[1_000_000, 5_000_000])
    ap.add_argument("--tree", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--tick-hz", type=float, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="canest-replay-memory-") as d:
        for n in a.frames:
            log = Path(d) / f"rav4x{n}.log"
            repeated_log(log, n)
            r = run_replay(a.tree.resolve(), log, Path(d) / "summary.json", a.tick_hz)
            log.unlink()
            rows.append(r)
            print(f"{r['frames']:>10,} frames: peak RSS {r['peak_rss_mb']:6.0f} MB, "
                  f"wall {r['wall_s']:6.1f} s, {r['ticks']:,} ticks", flush=True)
    print(f"tree {a.tree}; tick rate {a.tick_hz or 'default'}; {_machine.machine()}")
    if a.json is not None:
        a.json.write_text(json.dumps({"tree": str(a.tree), "tick_hz": a.tick_hz,
                                      "machine": _machine.machine(), "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
