"""Regenerate the shipped simulated recordings (``recordings/*.log.gz`` + truth), one command.

    python -m canest.sim.make_recordings                 # all of them
    python -m canest.sim.make_recordings --only mixed_light [--only coast_down ...]
    python -m canest.sim.make_recordings --list

Each is ``canest simulate --scenario NAME --seed 0 --truth-rate 10 --out recordings/NAME.log.gz``:
the physics runs at 1 ms, the truth series is written at 10 Hz (``NAME.truth.csv.gz``; the
benchmarks interpolate it onto their estimate times). The same seed, config and canest version
give the same bytes, so a regenerated file that differs from git says the simulator changed.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# scenario -> what it is shipped for (recordings/README.md has the full table)
SHIPPED = {
    "mixed_light": "mixed driving, driver alone",
    "mixed_medium": "mixed driving, three occupants + cargo",
    "mixed_heavy": "mixed driving, five occupants + cargo",
    "coast_down": "coast-down 120 -> 40 km/h",
    "cornering_occupancy": "cornering, seat occupancy changing at stops",
    "excitation_dry": "Paper C excitation, dry",
    "excitation_wet": "Paper C excitation, wet",
    "excitation_snow": "Paper C excitation, snow",
}
SEED = 0
TRUTH_RATE_HZ = 10.0
DEFAULT_DIR = Path(__file__).resolve().parents[2] / "recordings"


def make(names, out_dir: Path, seed: int = SEED, truth_rate_hz: float = TRUTH_RATE_HZ,
         config=None, echo=print) -> list[dict]:
    from .recording import write_recording
    from .run import default_config, run_scenario

    from ..config import load_config

    loaded = load_config(config or default_config())
    done = []
    for name in names:
        t0 = time.perf_counter()
        run = run_scenario(name, seed=seed, config=loaded)
        res = write_recording(run, out_dir / f"{name}.log.gz", truth_rate_hz=truth_rate_hz)
        size = sum(Path(res[k]).stat().st_size for k in ("log", "truth_json", "truth_csv"))
        echo(f"{name:22s} {run.duration_s:5.0f} s  {res['frames']:7d} frames  {size / 1e6:5.2f} MB  "
             f"({time.perf_counter() - t0:.1f} s)")
        done.append(res)
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m canest.sim.make_recordings",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", metavar="NAME",
                    help="regenerate just this recording (repeatable)")
    ap.add_argument("--out-dir", type=Path, default=DEFAULT_DIR, help="default: the repo's recordings/")
    ap.add_argument("--config", type=Path, help="vehicle config (default config/demo-ev.toml)")
    ap.add_argument("--list", action="store_true", help="list the shipped recordings")
    a = ap.parse_args(argv)
    if a.list:
        for k, v in SHIPPED.items():
            print(f"{k:22s} {v}")
        return 0
    names = a.only or list(SHIPPED)
    unknown = [n for n in names if n not in SHIPPED]
    if unknown:
        print(f"make_recordings: not a shipped recording: {', '.join(unknown)} "
              f"(shipped: {', '.join(SHIPPED)})", file=sys.stderr)
        return 2
    if not a.out_dir.is_dir():
        print(f"make_recordings: {a.out_dir}: no such directory", file=sys.stderr)
        return 2
    make(names, a.out_dir, config=a.config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
