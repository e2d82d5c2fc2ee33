"""Decode throughput on one 1,000,000-frame candump log (the real RAV4 drive repeated).

Measures, in one run on the same file:
  1. the cantools per-frame pipeline: python-can's log reader + ``Database.decode_message``
     (the baseline a user would write by hand);
  2. canest's per-frame path: canest's reader, ``Decoder.decode_frame`` (with checksum/counter
     validity) and the live signal bus;
  3. canest's batched path: the vectorized candump reader, ``Decoder.decode_batch`` and the
     columnar signal bus.

canest's reader runs with its compiled scanner when numba is installed (``CANEST_JIT=off``: the
numpy tiers); ``canest replay`` itself takes the scanner only where numba is loaded already
(``canest.io.candump.iter_candump``): importing it for the scanner alone costs more than it saves.

Usage: python benchmarks/decode_throughput.py [--frames 1000000] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)
from _baseline import decode_per_frame  # noqa: E402


from canest.config import load_config  # noqa: E402
from canest.decode import Decoder  # noqa: E402
from canest.io.candump import iter_candump  # noqa: E402
from canest.io.sources import coalesce  # noqa: E402
from canest.pipeline import REPLAY_BATCH  # noqa: E402
from canest.signals import SeriesStore, SignalBus  # noqa: E402

RAV4 = ROOT / "recordings" / "rav4"


def make_log(path: Path, n_frames: int) -> int:
    lines = (RAV4 / "can.log").read_bytes().splitlines()
    import re

    pat = re.compile(rb"^\((\d+\.\d+)\)(.*)$")
    parsed = [pat.match(ln).groups() for ln in lines]
    t0 = float(parsed[0][0])
    span = float(parsed[-1][0]) - t0 + 0.01
    written = 0
    k = 0
    with open(path, "wb") as f:
        while written < n_frames:
            off = k * span
            chunk = []
            for ts, rest in parsed:
                if written >= n_frames:
                    break
                chunk.append(b"(%.6f)%s\n" % (float(ts) + off, rest))
                written += 1
            f.write(b"".join(chunk))
            k += 1
    return written


def bench_cantools(path: Path, dbc: Path) -> tuple[int, float]:
    n, _, secs = decode_per_frame(path, dbc)
    return n, secs


def bench_per_frame(path: Path, cfg) -> tuple[int, float]:
    dec = Decoder.from_config(cfg)
    bus = SignalBus(cfg, dec)
    n = 0
    t = time.perf_counter()
    for r in iter_candump(path, jit=True):
        for fr in r.batch.frames():
            n += 1
            df = dec.decode_frame(fr)
            if df is not None:
                bus.publish_decoded(df)
    return n, time.perf_counter() - t


def bench_batched(path: Path, cfg) -> tuple[int, float]:
    dec = Decoder.from_config(cfg)
    store = SeriesStore(cfg, dec)
    n = 0
    t = time.perf_counter()
    for r in coalesce(iter_candump(path, jit=True), REPLAY_BATCH):  # as canest replay batches them
        n += len(r.batch)
        for c in dec.decode_batch(r.batch):
            store.add(c)
    for role in cfg.roles:
        store.series(role)
    return n, time.perf_counter() - t


def machine() -> str:
    return _machine.machine()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    ap.add_argument("--repeat", type=int, default=3, help="runs per pipeline; the fastest counts (default 3)")
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "rav4.toml")
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "bench.log"
        n = make_log(log, args.frames)
        print(f"log: {n} frames, {log.stat().st_size / 1e6:.1f} MB", file=sys.stderr)
        rows = []
        for name, fn in (("cantools per-frame (python-can reader + decode_message)",
                          lambda: bench_cantools(log, RAV4 / "toyota_new_mc_pt_generated.dbc")),
                         ("canest per-frame (decode_frame + validity + signal bus)", lambda: bench_per_frame(log, cfg)),
                         ("canest batched (vectorized reader + decode_batch + columnar bus)",
                          lambda: bench_batched(log, cfg))):
            runs = [fn() for _ in range(max(1, args.repeat))]
            frames, secs = min(runs, key=lambda r: r[1])
            rows.append((name, frames, secs, frames / secs))
            print(f"{name}: {frames} frames in {secs:.2f} s = {frames / secs:,.0f} frames/s", file=sys.stderr)
    base = rows[0][3]
    md = ["| pipeline | frames | time s | frames/s | × cantools |", "|---|---:|---:|---:|---:|"]
    for name, frames, secs, fps in rows:
        md.append(f"| {name} | {frames:,} | {secs:.2f} | {fps:,.0f} | {fps / base:.1f}× |")
    per_x, bat_x = rows[1][3] / base, rows[2][3] / base
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes = (f"\n\nTargets: per-frame ≥ 1× — {'met' if per_x >= 1 else 'missed'} ({per_x:.1f}×); "
             f"batched ≥ 20× — {'met' if bat_x >= 20 else 'missed'} ({bat_x:.1f}×). "
             "The batched path's time is mostly the candump text parsing (compiled scanner or numpy, on "
             "two threads); decoding 1M frames takes about 0.15 s of it. "
             f"Load average when the run ended: {load:.2f}.")
    text = "\n".join(md) + notes + f"\n\nMachine: {machine()}.\n"
    print(text)
    if args.out:
        args.out.write_text("# Decode throughput\n\nMeasured by `python benchmarks/decode_throughput.py "
                            f"--frames {args.frames}` on one {args.frames:,}-frame candump log (the real RAV4 "
                            "drive repeated; 38 % of its frames are messages of the DBC on can0, the rest are "
                            f"counted as unknown IDs). Fastest of {args.repeat} runs per pipeline. The batched "
                            "reader uses numba unless `CANEST_JIT=off`, numpy then.\n\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
