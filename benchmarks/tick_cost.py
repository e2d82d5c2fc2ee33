"""CPU cost of one estimator tick: µs per tick of the whole chain and of each estimator.

The tick inputs are built first, exactly as ``canest.pipeline.replay`` builds them (batched decode,
``SeriesStore.sample`` on the tick grid, one ``TickInputs`` per tick), so only the estimators are
timed. For every recording (the simulated set with ``config/demo-ev.toml`` and the RAV4 drive with
``config/rav4.toml``) and every repeat, a fresh chain runs over all ticks:

- total: ``EstimatorChain.step`` over the ticks, wall (``perf_counter``) and process CPU
  (``process_time``), nothing else timed;
- per estimator: a second pass with each estimator's ``step`` wrapped in timers (wall and process
  CPU; the timers' own cost, measured on an empty call, is subtracted).

With ``--block`` the same ticks are blocks (:class:`~canest.estimators.blocks.TickBlock`) of
``--block-ticks`` (default replay's ``canest.pipeline.BLOCK_TICKS``) and
``EstimatorChain.step_block`` steps them (what replay runs); per estimator its ``step_block``
is timed, or its ``step`` where the chain steps it tick by tick.

The figure per recording is the minimum over the repeats (the machine is shared: the minimum is
the least disturbed run), and the table sums ticks and time over the recordings. ``--json`` saves
the result; ``--before`` prints a before/after table against a saved one.

Usage: python benchmarks/tick_cost.py [--repeat 3] [--only mixed_light] [--json OUT.json]
                                      [--before BEFORE.json] [--block [--block-ticks N]]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)


def recordings(root: Path = ROOT) -> list[tuple[str, Path, Path]]:
    """(name, recording, config) of every shipped recording."""
    out = [(p.name[:-len(".log.gz")], p, root / "config" / "demo-ev.toml")
           for p in sorted((root / "recordings").glob("*.log.gz"))]
    rav4 = root / "recordings" / "rav4" / "can.log"
    if rav4.exists():
        out.append(("rav4", rav4, root / "config" / "rav4.toml"))
    return out


def build_block(recording: Path, config: Path, tick_hz: float = 100.0):
    """(loaded config, :class:`~canest.estimators.blocks.TickBlock` of every tick) as
    ``canest.pipeline.replay`` samples them."""
    from canest.config import load_config
    from canest.decode import Decoder
    from canest.estimators.blocks import TickBlock
    from canest.estimators.chain import EstimatorChain, default_estimators
    from canest.io.sources import iter_recording
    from canest.pipeline import REPLAY_BATCH, tick_grid
    from canest.signals import SeriesStore

    loaded = load_config(config)
    decoder = Decoder.from_config(loaded)
    store = SeriesStore(loaded, decoder)
    times = []
    for res in iter_recording(recording, min_batch=REPLAY_BATCH):
        b = res.batch
        if len(b):
            times.append(b.timestamp)
            for c in decoder.decode_batch(b):
                store.add(c)
    ft = np.sort(np.concatenate(times)) if times else np.zeros(0)
    T = tick_grid(ft, tick_hz)
    roles = [r for r in EstimatorChain(default_estimators(loaded)).roles if r in loaded.roles]
    n, m = len(T), len(roles)
    vals, valid, ages = np.empty((n, m)), np.empty((n, m), np.int8), np.empty((n, m))
    for j, r in enumerate(roles):
        vals[:, j], valid[:, j], ages[:, j] = store.sample(r, T)
    return loaded, TickBlock(T, roles, vals, valid, ages)


def build_ticks(recording: Path, config: Path, tick_hz: float = 100.0):
    """(loaded config, [(t, TickInputs)]) as ``canest.pipeline.replay`` builds them."""
    loaded, block = build_block(recording, config, tick_hz)
    return loaded, [(t, block.inputs(i)) for i, t in enumerate(block.t.tolist())]


def _timer_overhead(n: int = 20000) -> tuple[float, float]:
    """Wall and CPU seconds one pair of timer reads around an empty call adds."""
    pc, pt = time.perf_counter, time.process_time

    def empty():
        return None
    best = (float("inf"), float("inf"))
    for _ in range(3):
        w0, c0 = pc(), pt()
        for _ in range(n):
            a, b = pc(), pt()
            empty()
            a, b = pc() - a, pt() - b
        w, c = pc() - w0, pt() - c0
        best = (min(best[0], w / n), min(best[1], c / n))
    return best


def _timed(step: Callable, acc: list, less: Optional[list] = None) -> Callable:
    """``step`` timed into ``acc`` (wall, CPU); less what ``less`` accrued meanwhile (the
    calls of another estimator inside it)."""
    pc, pt = time.perf_counter, time.process_time

    def run(*args):
        w, c = pc(), pt()
        inner = (less[0], less[1]) if less is not None else (0.0, 0.0)
        out = step(*args)
        acc[0] += pc() - w - ((less[0] - inner[0]) if less is not None else 0.0)
        acc[1] += pt() - c - ((less[1] - inner[1]) if less is not None else 0.0)
        return out
    return run


def _parts(block, size: int) -> list:
    out, rest = [], block
    while len(rest):
        part, rest = rest.split(size)
        out.append(part)
    return out


def _best_of(loaded, repeat: int, n_ticks: int, run: Callable, instrument: Callable) -> dict:
    """Best-of-``repeat`` seconds of ``run(chain)`` on a fresh chain (process CPU and wall), and
    per estimator of the calls ``instrument(chain)`` wraps on another fresh chain (it returns
    ``{name: (accumulator, calls)}``), the timer's own cost subtracted."""
    from canest.estimators.chain import EstimatorChain, default_estimators

    ow, oc = _timer_overhead()
    total_w = total_c = float("inf")
    per: dict[str, list[float]] = {}
    names: list[str] = []
    for _ in range(repeat):
        chain = EstimatorChain(default_estimators(loaded))
        w0, c0 = time.perf_counter(), time.process_time()
        run(chain)
        total_w = min(total_w, time.perf_counter() - w0)
        total_c = min(total_c, time.process_time() - c0)
        if chain.failures:
            raise RuntimeError(f"estimator failures: {chain.failures}")
        chain = EstimatorChain(default_estimators(loaded))
        timed = instrument(chain)
        names = [e.name for e in chain.estimators]
        run(chain)
        for name, ((w, c), calls) in timed.items():
            best = per.setdefault(name, [float("inf"), float("inf")])
            best[0] = min(best[0], max(w - calls * ow, 0.0))
            best[1] = min(best[1], max(c - calls * oc, 0.0))
    return {"ticks": n_ticks, "total_wall_s": total_w, "total_cpu_s": total_c,
            "estimators": {k: {"wall_s": per[k][0], "cpu_s": per[k][1]} for k in names}}


def measure_block(loaded, block, repeat: int, size: int) -> dict:
    """Best-of-``repeat`` seconds of ``EstimatorChain.step_block`` over ``block`` in parts of
    ``size`` ticks and per estimator (its ``step_block``, or ``step`` where the chain steps it
    tick by tick)."""
    parts = _parts(block, size)

    def run(chain):
        for part in parts:
            chain.step_block(part)

    def instrument(chain):
        timed = {}
        for group, own in chain._groups():
            if own and len(group) > 1:      # friction's block step with the planner's rows
                _instrument_pair(group, timed, len(parts))
                continue
            for e in group:
                acc = [0.0, 0.0]
                timed[e.name] = (acc, len(parts) if own else len(block))
                if own:
                    e.step_block = _timed(e.step_block, acc)
                else:
                    e.step = _timed(e.step, acc)
        return timed
    return _best_of(loaded, repeat, len(block), run, instrument)


def _instrument_pair(group: list, timed: dict, parts: int) -> None:
    """A coupled group's block step (friction's ``step_coupled_block``): the planner's part
    (its ``block_rows``, ``step_rows``, ``end_rows``) timed as its own, the rest as friction's."""
    first, planner = group
    acc, sub = [0.0, 0.0], [0.0, 0.0]
    timed[first.name] = (acc, parts)
    timed[planner.name] = (sub, parts)
    for m in ("block_rows", "step_rows", "end_rows"):
        setattr(planner, m, _timed(getattr(planner, m), sub))
    first.step_coupled_block = _timed(first.step_coupled_block, acc, sub)


def measure(loaded, ticks, repeat: int) -> dict:
    """Best-of-``repeat`` seconds for the chain and per estimator over ``ticks``."""
    def run(chain):
        step = chain.step
        for t, u in ticks:
            step(t, u)

    def instrument(chain):
        timed = {}
        for e in chain.estimators:
            acc = [0.0, 0.0]
            timed[e.name] = (acc, len(ticks))
            e.step = _timed(e.step, acc)
        return timed
    return _best_of(loaded, repeat, len(ticks), run, instrument)


def _commit() -> str:
    try:
        c = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                           capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--",
                                "canest/estimators"], capture_output=True, text=True).stdout.strip()
        return c + (" + uncommitted canest/estimators changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "?"


def run(only: Optional[list[str]], repeat: int, block: Optional[int] = None) -> dict:
    import canest
    res = {"machine": _machine.machine(where=True), "load_before": os.getloadavg(),
           "canest": str(Path(canest.__file__).parent), "commit": _commit(), "repeat": repeat,
           "step": f"step_block, {block} ticks a block" if block else "step", "recordings": {}}
    for name, rec, cfg in recordings():
        if only and name not in only:
            continue
        if block:
            loaded, blk = build_block(rec, cfg)
            r = measure_block(loaded, blk, repeat, block)
        else:
            loaded, ticks = build_ticks(rec, cfg)
            r = measure(loaded, ticks, repeat)
        res["recordings"][name] = r
        print(f"{name:22s} {r['ticks']:6d} ticks  {1e6 * r['total_cpu_s'] / r['ticks']:7.1f} µs/tick CPU"
              f"  {1e6 * r['total_wall_s'] / r['ticks']:7.1f} µs/tick wall", file=sys.stderr)
    res["load_after"] = os.getloadavg()
    return res


def totals(res: dict) -> dict:
    """µs per tick over all recordings: total and per estimator (wall, cpu)."""
    n = sum(r["ticks"] for r in res["recordings"].values())
    out = {"ticks": n,
           "total": (1e6 * sum(r["total_wall_s"] for r in res["recordings"].values()) / n,
                     1e6 * sum(r["total_cpu_s"] for r in res["recordings"].values()) / n)}
    names: list[str] = []
    for r in res["recordings"].values():
        names += [k for k in r["estimators"] if k not in names]
    for k in names:
        out[k] = (1e6 * sum(r["estimators"].get(k, {}).get("wall_s", 0.0)
                            for r in res["recordings"].values()) / n,
                  1e6 * sum(r["estimators"].get(k, {}).get("cpu_s", 0.0)
                            for r in res["recordings"].values()) / n)
    return out


def table(res: dict, before: Optional[dict] = None) -> str:
    now = totals(res)
    rows = [f"machine: {res['machine']}; load average {res['load_before'][0]:.2f} before, "
            f"{res['load_after'][0]:.2f} after; {now['ticks']} ticks over "
            f"{len(res['recordings'])} recordings, best of {res['repeat']}; "
            f"EstimatorChain.{res.get('step', 'step')}; canest {res['commit']}"]
    if before is not None:
        old = totals(before)
        rows.append(f"before: EstimatorChain.{before.get('step', 'step')}; canest "
                    f"{before['commit']}; load average {before['load_before'][0]:.2f} "
                    f"before, {before['load_after'][0]:.2f} after")
        rows += ["", "| µs per tick | before CPU | after CPU | speed-up | before wall | after wall |",
                 "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for k in now:
            if k == "ticks" or k not in old:
                continue
            b, a = old[k], now[k]
            rows.append(f"| {k} | {b[1]:.1f} | {a[1]:.1f} | {b[1] / a[1] if a[1] else float('nan'):.2f}× "
                        f"| {b[0]:.1f} | {a[0]:.1f} |")
    else:
        rows += ["", "| µs per tick | CPU | wall |", "| --- | ---: | ---: |"]
        for k in now:
            if k != "ticks":
                rows.append(f"| {k} | {now[k][1]:.1f} | {now[k][0]:.1f} |")
    rows += ["", "per recording, chain total (CPU µs/tick): " + ", ".join(
        f"{k} {1e6 * r['total_cpu_s'] / r['ticks']:.0f}" for k, r in res["recordings"].items())]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", action="append", help="recording name (repeatable), e.g. mixed_light")
    ap.add_argument("--json", help="save the result")
    ap.add_argument("--before", help="a saved result to compare with")
    ap.add_argument("--block", action="store_true",
                    help="time EstimatorChain.step_block over the ticks in blocks, as replay")
    ap.add_argument("--block-ticks", type=int, default=None,
                    help="ticks a block (default: replay's, canest.pipeline.BLOCK_TICKS)")
    a = ap.parse_args(argv)
    size = None
    if a.block:
        from canest.pipeline import BLOCK_TICKS
        size = a.block_ticks or BLOCK_TICKS
    res = run(a.only, a.repeat, size)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    before = json.loads(Path(a.before).read_text()) if a.before else None
    print(table(res, before))
    return 0


if __name__ == "__main__":
    sys.exit(main())
