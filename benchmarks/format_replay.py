"""``canest replay`` of the same frames in every recording format, against candump's time.

The shipped RAV4 drive (``recordings/rav4/can.log``) is repeated to N frames (times shifted per
copy, as :mod:`replay_memory` builds it) and written in every format canest reads: candump
``.log`` as built, ``.asc .blf .csv .trc`` through python-can's writers, ``.db`` and ``.mcap``
through canest's (:func:`canest.io.writers.write_log`), and ``.mf4`` in python-can's MF4 layout
(the ``CAN_DataFrame`` channel group) written in one go through asammdf. Then, per format, one
``canest replay FILE -c config/rav4.toml --tick-hz 1 --summary S --no-progress`` in a child
process (wall time, peak RSS), and asammdf's own ``MDF(FILE).extract_bus_logging`` of the MF4
with the same DBC (whole process) for comparison.

Each replay's wall time and CPU time (user + system: less of the other jobs' load on a shared
machine), the fastest of ``--repeat`` runs (the formats in turn), and whether its summary is
candump's (for CSV and SQLite, which have no channel column, all but what depends on the
channels: the frames, times, remote and error frames, issues).

Usage: python benchmarks/format_replay.py [--frames 1000000] [--formats .log .mf4 ...]
                                          [--keep DIR] [--json OUT.json] [--repeat N]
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
from replay_memory import repeated_log  # noqa: E402

CONFIG = ROOT / "config" / "rav4.toml"
DBC = ROOT / "recordings" / "rav4" / "toyota_new_mc_pt_generated.dbc"
FORMATS = (".log", ".mf4", ".blf", ".asc", ".trc", ".csv", ".db", ".mcap")


def read_batch(log: Path):
    """Every frame of a candump log as one FrameBatch (canest's reader)."""
    from canest.frame import FrameBatch
    from canest.io.sources import iter_recording

    return FrameBatch.concat([r.batch for r in iter_recording(log)])


def write_mf4(path: Path, batch) -> None:
    """python-can's MF4 layout (its ``MF4Writer``'s data-frame group), written as whole arrays."""
    import numpy as np
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS
    from can.io.mf4 import STD_DTYPE

    from datetime import datetime, timezone

    t0 = float(batch.timestamp[0])
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)
    rec = np.zeros(len(batch), dtype=STD_DTYPE)
    chan = np.array([int(c[3:]) for c in batch.channels], np.uint8)[batch.channel]
    rec["CAN_DataFrame.BusChannel"] = chan
    rec["CAN_DataFrame.ID"] = batch.arbitration_id
    rec["CAN_DataFrame.IDE"] = batch.is_extended
    rec["CAN_DataFrame.DLC"] = batch.dlc
    rec["CAN_DataFrame.DataLength"] = batch.dlc
    rec["CAN_DataFrame.DataBytes"][:, :batch.data.shape[1]] = batch.data
    rec["CAN_DataFrame.EDL"] = batch.is_fd
    src = SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)
    mdf.append(Signal(name="CAN_DataFrame", samples=rec, timestamps=batch.timestamp - t0, source=src))
    mdf.save(path, overwrite=True, compression=2)
    mdf.close()


def write_format(src: Path, out: Path, batch) -> None:
    if out.suffix == ".log":
        out.write_bytes(src.read_bytes())
    elif out.suffix == ".mf4":
        write_mf4(out, batch)
    else:
        from canest.io.writers import write_log

        write_log(out, batch)


def run(cmd: list[str]) -> tuple[float, float, float]:
    """(wall s, CPU s (user + system), peak RSS MB) of a child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=str(ROOT), stdout=subprocess.DEVNULL)
    _pid, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed ({status}): {' '.join(cmd)}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0


# what a recording's own file and run put in the summary (its name, the lines of its header);
# without a channel column (CSV, SQLite) every frame is can0's, so what depends on the channels
# differs too
_OWN = {"input", "wall_time_s", "channel_warnings", "skipped_lines"}
_BY_CHANNEL = {"decoded_frames", "unknown_id_frames", "unknown_ids", "roles", "estimates", "channels",
               "invalid_frames", "invalid_by_reason", "invalid_by_message", "decode_errors",
               "checksum_unchecked", "ticks"}


def _same(a, b) -> bool:
    """Equal, numbers to 1e-9 relative (an MF4 stores its times as offsets from its start)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or abs(a - b) <= 1e-9 * max(abs(a), abs(b))
    return a == b


def _from_start(x, t0: float, key: str = ""):
    """The summary with its times (``t_start``, ``t_end``, ``t_updated``) from ``t0`` on: ASC and
    BLF as python-can writes them count time from the recording's start."""
    if isinstance(x, dict):
        return {k: _from_start(v, t0, k) for k, v in x.items()}
    if isinstance(x, list):
        return [_from_start(v, t0) for v in x]
    if isinstance(x, float) and (key in ("t_start", "t_end") or key.endswith("t_updated")):
        return x - t0
    return x


def summary_differs(ref: dict, s: dict, no_channel: bool) -> list[str]:
    """The summary keys where ``s`` is not candump's ``ref`` (times from each one's start)."""
    skip = _OWN | (_BY_CHANNEL if no_channel else set())
    ref, s = _from_start(ref, ref.get("t_start") or 0.0), _from_start(s, s.get("t_start") or 0.0)
    return sorted(k for k in set(ref) | set(s) if k not in skip and not _same(ref.get(k), s.get(k)))


def replay(path: Path, summary: Path) -> dict:
    wall, cpu, rss = run([sys.executable, "-m", "canest", "replay", str(path), "-c", str(CONFIG),
                          "--tick-hz", "1", "--summary", str(summary), "--no-progress"])
    s = json.loads(summary.read_text())
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss, "frames": s["frames"],
            "decoded": s["decoded_frames"], "summary": s}


ASAMMDF = ("import sys; from asammdf import MDF; "
           "MDF(sys.argv[1]).extract_bus_logging({'CAN': [(sys.argv[2], 0)]})")


def print_table(rows: list[dict], ref: dict | None, frames: int, repeat: int) -> None:
    """The markdown table: each format against candump's ``ref`` row."""
    print(f"# {frames} frames, --tick-hz 1, best of {repeat}; {_machine.machine()}; "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| format | file MB | replay s | × candump | CPU s | × candump | peak RSS MB | frames | decoded "
          "| summary as candump's |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        ratio = f"{r['wall_s'] / ref['wall_s']:.2f}" if ref else "-"
        cpu_ratio = f"{r['cpu_s'] / ref['cpu_s']:.2f}" if ref else "-"
        same = "-"
        if ref is not None and "summary" in r:
            diff = summary_differs(ref["summary"], r["summary"], r["format"] in (".csv", ".db"))
            same = "yes" if not diff else "no: " + ", ".join(diff)
        print(f"| {r['format']} | {r.get('size_mb', 0):.0f} | {r['wall_s']:.2f} | {ratio} | "
              f"{r['cpu_s']:.2f} | {cpu_ratio} | {r['peak_rss_mb']:.0f} | {r.get('frames', '-')} | "
              f"{r.get('decoded', '-')} | {same} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--formats", nargs="+", default=list(FORMATS))
    ap.add_argument("--keep", type=Path, default=None, help="write (or reuse) the files here")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=1,
                    help="run every replay this many times, the formats in turn; the fastest counts")
    ap.add_argument("--write", nargs=2, type=Path, metavar=("LOG", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.write:
        write_format(a.write[0], a.write[1], read_batch(a.write[0]))
        return 0
    with tempfile.TemporaryDirectory(prefix="canest-format-replay-") as tmp:
        d = a.keep or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        log = d / f"rav4x{a.frames}.log"
        if not log.exists():
            repeated_log(log, a.frames)
        for suffix in a.formats:
            f = log.with_suffix(suffix)
            if not f.exists():
                # written by a child process: a replay started from this one would inherit the
                # frames' memory in its peak RSS (the fork before exec counts)
                t0 = time.perf_counter()
                run([sys.executable, __file__, "--write", str(log), str(f)])
                print(f"wrote {f.name} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        best: dict = {}
        for _ in range(a.repeat):
            for suffix in a.formats:
                f = log.with_suffix(suffix)
                r = replay(f, Path(tmp) / f"s{suffix}.json")
                r.update(format=suffix, size_mb=f.stat().st_size / 1e6)
                print({k: v for k, v in r.items() if k != "summary"}, file=sys.stderr)
                if suffix not in best or r["wall_s"] < best[suffix]["wall_s"]:
                    best[suffix] = r
            if ".mf4" in a.formats:
                wall, cpu, rss = run([sys.executable, "-c", ASAMMDF, str(log.with_suffix(".mf4")), str(DBC)])
                key = "asammdf"
                if key not in best or wall < best[key]["wall_s"]:
                    best[key] = {"format": "asammdf extract_bus_logging (.mf4)", "wall_s": wall,
                                 "cpu_s": cpu, "peak_rss_mb": rss}
        rows = [best[s] for s in a.formats] + ([best["asammdf"]] if "asammdf" in best else [])
    print_table(rows, best.get(".log"), a.frames, a.repeat)
    for r in rows:
        r.pop("summary", None)
    if a.json:
        a.json.write_text(json.dumps({"machine": _machine.machine(), "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
