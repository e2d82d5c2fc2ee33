"""``canest replay``: run a recording through decode → signal bus → estimators → MCAP + summary."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import InputError
from ..estimators.base import DEFAULT_TICK_HZ
from ._common import add_config_args, check_input, load, stderr_is_tty


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a recording through the estimators; write MCAP and a summary",
                       description="Decode a recording (batched, columnar), run the estimators on "
                       "fixed-rate ticks and write an MCAP file (raw frames, decoded signals, "
                       "estimates, log events) and a JSON summary. Exit status: 0 ok, 1 the input "
                       "had errors (reported on stderr; every good frame was still used) or not one "
                       "of its frames decoded, 2 bad arguments/config. Channels: the first channel "
                       "of a recording is can0 in every format but MF4 (docs/formats.md); a channel no "
                       "[[dbc.files]] channels entry names is warned about on stderr. Several "
                       "inputs (a fleet) need --out-dir: one summary (and with --mcap one MCAP) per "
                       "input there, and fleet.json listing each input's status; exit 1 if any "
                       "input had errors, decoded nothing or failed (the others still run).")
    p.add_argument("input", nargs="+", metavar="INPUT",
                   help="recording: .log (candump) .asc .blf .csv .db .mf4 .trc .mcap; .gz or .zst of the text ones")
    add_config_args(p)
    p.add_argument("--out", "-o", metavar="OUT.mcap", help="write an MCAP file (opens in Foxglove)")
    p.add_argument("--summary", metavar="SUMMARY.json", help="write the replay summary as JSON")
    p.add_argument("--realtime", action="store_true",
                   help="pace the replay at the recording's own speed through the per-frame (live) path")
    p.add_argument("--speed", type=float, default=1.0, help="with --realtime: speed factor (default 1.0)")
    p.add_argument("--tick-hz", type=float, default=DEFAULT_TICK_HZ, help="estimator tick rate, Hz (default 100)")
    p.add_argument("--strict", action="store_true", help="stop at the first garbled line or record (exit 2)")
    p.add_argument("--no-signals", action="store_true", help="leave decoded signals out of the MCAP (smaller)")
    p.add_argument("--progress", dest="progress", action="store_true", default=None, help="show a progress bar")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    g = p.add_argument_group("several inputs (a fleet)")
    g.add_argument("--out-dir", metavar="DIR", help="write DIR/NAME.summary.json per input and DIR/fleet.json "
                   "(NAME: the file name without suffixes; see docs/architecture.md for clashes)")
    g.add_argument("--mcap", action="store_true", help="with --out-dir: also write DIR/NAME.mcap per input")
    where = g.add_mutually_exclusive_group()
    where.add_argument("--jobs", "-j", type=int, default=None,
                       help="with --out-dir: local worker processes (default 1: in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="with --out-dir: run on a Dask cluster (e.g. tcp://host:8786); needs canest[map]")
    p.set_defaults(func=run)


FLEET_ONLY = ("mcap", "jobs", "scheduler")
SINGLE_ONLY = ("out", "summary", "realtime")


def _check_form(args) -> None:
    """One-line errors (exit 2) for options of the other form."""
    if args.out_dir is None:
        if len(args.input) > 1:
            raise InputError(f"{len(args.input)} inputs need --out-dir DIR (one summary per input there)")
        given = [o for o in FLEET_ONLY if getattr(args, o) not in (None, False)]
        if given:
            raise InputError(f"--{given[0]} needs --out-dir DIR")
    else:
        given = [o for o in SINGLE_ONLY if getattr(args, o) not in (None, False)]
        if given:
            raise InputError(f"--{given[0]} is for one input without --out-dir "
                             f"(with --out-dir every input gets DIR/NAME.summary.json"
                             f"{'' if given[0] == 'realtime' else ', and NAME.mcap with --mcap'})")
        if args.jobs is not None and args.jobs < 1:
            raise InputError(f"--jobs must be at least 1, got {args.jobs}")


def run(args) -> int:
    _check_form(args)
    if args.out_dir is not None:
        from ._fleet import run_fleet
        return run_fleet(args)
    return _run_one(args)


def _run_one(args) -> int:
    from ..pipeline import replay, replay_realtime

    path = check_input(args.input[0])
    loaded = load(args)
    if args.tick_hz <= 0 or args.tick_hz > 10000:
        raise InputError(f"--tick-hz must be in (0, 10000], got {args.tick_hz}")
    if args.speed <= 0:
        raise InputError(f"--speed must be positive, got {args.speed}")
    for opt in ("out", "summary"):
        v = getattr(args, opt)
        if v:
            parent = Path(v).resolve().parent
            try:
                parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise InputError(f"--{opt}: cannot create directory {parent}: {e.strerror}") from None
    show = stderr_is_tty() if args.progress is None else args.progress
    if args.realtime:
        res = replay_realtime(path, loaded, out_mcap=args.out, summary_path=args.summary,
                              tick_hz=args.tick_hz, speed=args.speed, write_signals=not args.no_signals)
    else:
        res = _with_progress(show, path, lambda prog: replay(
            path, loaded, out_mcap=args.out, summary_path=args.summary, tick_hz=args.tick_hz,
            progress=prog, strict=args.strict, write_signals=not args.no_signals))
    s = res.summary
    for iss in res.issues[:20]:
        print(f"canest replay: error: {iss}", file=sys.stderr)
    if len(res.issues) > 20:
        print(f"canest replay: ... {s['decode_errors'] - 20} more input errors (all counted in the summary)",
              file=sys.stderr)
    for wrn in s.get("channel_warnings", []):
        print(f"canest replay: WARNING: {wrn}", file=sys.stderr)
    print(f"canest replay: {s['frames']} frames, {s['duration_s']:.1f} s, {s['decoded_frames']} decoded, "
          f"{s['invalid_frames']} invalid, {s['unknown_id_frames']} unknown ID, {s['decode_errors']} input errors"
          + (f"; MCAP {args.out}" if args.out else "") + (f"; summary {args.summary}" if args.summary else ""),
          file=sys.stderr)
    return 1 if s["decode_errors"] or (s["frames"] and not s["decoded_frames"]) else 0


def _with_progress(show: bool, path: Path, fn):
    if not show:
        return fn(None)
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn

    size = path.stat().st_size
    with Progress(TextColumn("replay"), BarColumn(), DownloadColumn(), TextColumn("{task.fields[frames]} frames"),
                  TimeRemainingColumn(), transient=False) as prog:
        task = prog.add_task("replay", total=size, frames=0)

        def cb(nbytes, frames):
            if nbytes is not None and nbytes >= 0:
                prog.update(task, completed=nbytes)
            if frames is not None:
                prog.update(task, frames=frames)

        res = fn(cb)
        prog.update(task, completed=size)
        return res
