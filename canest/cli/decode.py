"""``canest decode``: print the decoded signals of a recording (table, long-form CSV or JSON lines)."""
from __future__ import annotations

import json
import math
import sys

from ..errors import InputError
from ._common import add_config_args, check_input, load, split_list


STDIN = "<stdin>"


def register(sub) -> None:
    p = sub.add_parser("decode", help="decode a recording with a DBC and print its signals",
                       description="Decode every frame of a recording (any format canest reads) with "
                       "the DBCs of a config or given directly, and print one row per decoded signal. "
                       "The first channel of a recording is can0 in every format but MF4 (docs/formats.md). "
                       "Exit status: 0 ok, 1 input errors or not one frame decoded, 2 bad arguments.")
    p.add_argument("input", metavar="INPUT", help="recording: .log (candump) .asc .blf .csv .db .mf4 .trc .mcap, "
                   "or .gz / .zst of the text ones; - reads candump output from standard input (candump -L can0 | canest decode -c C -)")
    add_config_args(p, dbc=True)
    p.add_argument("--signals", "-s", action="append", metavar="MSG.SIG,...",
                   help="only these signals (MESSAGE.SIGNAL, or MESSAGE for all of its signals); repeatable")
    p.add_argument("--format", "-f", choices=("table", "csv", "jsonl"), default="table",
                   help="table (aligned text), csv (long form: timestamp,channel,message,signal,value) "
                   "or jsonl (one object per frame); default table")
    p.add_argument("--include-invalid", action="store_true",
                   help="also print signals of invalid frames (bad checksum/counter, short); "
                   "by default they are left out and counted on stderr")
    p.add_argument("--time-deltas", action="store_true",
                   help="with -: the timestamps of candump's screen lines are candump -td times (since "
                   "the previous frame); they are summed")
    p.set_defaults(func=run)


def _selection(loaded, items: list[str]):
    if not items:
        return None
    names = {}
    for db in loaded.compiled:
        for m in db.messages:
            names.setdefault(m.name, {s.name for s in m.signals})
    sel: dict[str, set | None] = {}
    for it in items:
        if "." in it:
            msg, sig = it.split(".", 1)
            if msg not in names:
                raise InputError(f"--signals: no message {msg!r} in the DBC(s)")
            if sig not in names[msg]:
                raise InputError(f"--signals: message {msg} has no signal {sig!r} "
                                 f"(signals: {', '.join(sorted(names[msg]))})")
            cur = sel.setdefault(msg, set())
            if cur is not None:
                cur.add(sig)
        else:
            if it not in names:
                raise InputError(f"--signals: no message {it!r} in the DBC(s)")
            sel[it] = None
    return sel


def _fmt(v: float) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return repr(v)
    return repr(v)


def _source(args):
    """(name used in messages, iterator of parse results, streaming?) of the input."""
    from ..io.candump_stream import iter_stream
    from ..io.sources import iter_recording

    if args.input == "-":
        return STDIN, iter_stream(sys.stdin.buffer, deltas=args.time_deltas), True
    if args.time_deltas:
        raise InputError("--time-deltas applies to standard input (INPUT -) only")
    path = check_input(args.input)
    return path, iter_recording(path), False


def run(args) -> int:
    from ..decode import REASONS, Decoder
    from ..io.channels import ChannelCounts

    path, source, streaming = _source(args)
    loaded = load(args)
    sel = _selection(loaded, split_list(args.signals))
    dec = Decoder.from_config(loaded)
    out = sys.stdout
    w = out.write
    if args.format == "csv":
        w("timestamp,channel,message,signal,value\n")
    elif args.format == "table":
        w(f"{'timestamp':>18}  {'channel':<8} {'message':<24} {'signal':<28} {'value':>16}  unit\n")
    if streaming:
        out.flush()
    left_out = 0
    issues = 0
    counts = ChannelCounts()
    for res in source:
        counts.add_result(res)
        for iss in res.issues:
            issues += 1
            print(f"canest decode: {path}: {iss}", file=sys.stderr)
        for fr in res.batch.frames():
            df = dec.decode_frame(fr)
            if df is None:
                continue
            if df.valid:
                counts.add_decoded(df.channel)
            if not df.valid and not args.include_invalid:
                left_out += 1
                continue
            name = df.message.name
            if sel is not None:
                if name not in sel:
                    continue
                keep = sel[name]
            else:
                keep = None
            vals = df.values if keep is None else {k: v for k, v in df.values.items() if k in keep}
            if not vals:
                continue
            ts = f"{df.timestamp:.6f}"
            if args.format == "csv":
                for k, v in vals.items():
                    w(f"{ts},{df.channel},{name},{k},{_fmt(v)}\n")
            elif args.format == "jsonl":
                w(json.dumps({"timestamp": df.timestamp, "channel": df.channel, "message": name,
                              "valid": df.valid, "reason": REASONS[df.reason],
                              "signals": {k: (v if math.isfinite(v) else None) for k, v in vals.items()}}) + "\n")
            else:
                units = {s.name: s.unit for s in df.message.signals}
                for k, v in vals.items():
                    flag = "" if df.valid else f"  [invalid: {REASONS[df.reason]}]"
                    w(f"{ts:>18}  {df.channel:<8} {name:<24} {k:<28} {_fmt(v):>16}  {units.get(k, '')}{flag}\n")
            if streaming:
                out.flush()
    st = dec.stats
    out.flush()
    fields = counts.summary_fields(st, loaded, path)
    for wrn in fields["channel_warnings"]:
        print(f"canest decode: WARNING: {wrn}", file=sys.stderr)
    if left_out:
        print(f"canest decode: {left_out} invalid frame(s) left out "
              f"({', '.join(f'{k}: {v}' for k, v in st.by_reason.items())}); --include-invalid prints them",
              file=sys.stderr)
    return 1 if issues or (st.frames and not st.decoded) else 0
