"""MCAP writer speed on canest replay's messages: the mcap Python writer against foxglove-sdk's.

The workload is what ``canest replay recordings/rav4/can.log -c config/rav4.toml --out X.mcap``
writes (captured in memory first: ``/can/frame_batches``, ``/signals/*``, ``/estimates/*``,
``/roles``, ``/log``); each writer then writes the same channels and message bytes with canest's
settings (zstd chunks of 512 KiB), timed from opening the file to closing it, best of ``--runs``.
Each output is read back with the mcap Python reader (every message, byte for byte, in each
topic's order), with ``canest inspect`` (the same channels and counts) and with canest's frame
reader (every frame; it checks each channel's sequence numbers).

Usage: python benchmarks/mcap_writer.py [--runs 3]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)
from _workload import Workload, replay_workload  # noqa: E402

CHUNK = 512 * 1024


def write_mcap_py(work: Workload, path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        w.start(profile="canest", library="canest")
        schemas, cids, seqs = {}, [], defaultdict(int)
        for topic, name, data in work.channels:
            if name not in schemas:
                schemas[name] = w.register_schema(name=name, encoding="jsonschema", data=data)
            cids.append(w.register_channel(topic=topic, message_encoding="json", schema_id=schemas[name]))
        add = w.add_message
        for c, ns, data in work.messages:
            cid = cids[c]
            add(channel_id=cid, log_time=ns, publish_time=ns, sequence=seqs[cid], data=data)
            seqs[cid] += 1
        w.finish()


def write_foxglove(work: Workload, path: Path, threads=None) -> None:
    """foxglove-sdk's writer; ``threads`` None: zstd on as many threads as physical CPUs (its
    default), 0: on the writing thread."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=CHUNK, profile="canest",
                            compression_threads=threads)
    w = foxglove.open_mcap(path, allow_overwrite=True, context=ctx, writer_options=opts)
    chans = [foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                              message_encoding="json", context=ctx) for topic, name, data in work.channels]
    logs = [c.log for c in chans]
    for c, ns, data in work.messages:
        logs[c](data, log_time=ns)
    w.close()


def check(work: Workload, path: Path) -> dict:
    """The file read back three ways; returns its size and what ``canest inspect`` counted."""
    from mcap.reader import make_reader

    from canest.io.mcap import iter_mcap_frames

    want = defaultdict(list)
    for c, ns, data in work.messages:
        want[work.channels[c][0]].append((ns, data))
    got = defaultdict(list)
    with open(path, "rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=False):
            got[ch.topic].append((m.log_time, m.data))
    assert got == want, f"{path.name}: the mcap reader reads other messages than were written"
    r = subprocess.run([sys.executable, "-m", "canest", "inspect", str(path), "--json"],
                       capture_output=True, text=True, check=True)
    info = json.loads(r.stdout)
    assert info["error"] is None
    assert {t: c["messages"] for t, c in info["channels"].items()} == {t: len(v) for t, v in want.items()}
    frames = 0
    for res in iter_mcap_frames(path):
        assert not res.issues, res.issues
        frames += len(res.batch)
    assert frames == info["channels"]["/can/frame_batches"]["frames"]
    return {"bytes": path.stat().st_size, "frames": frames}


def write_foxglove_1thread(work: Workload, path: Path) -> None:
    write_foxglove(work, path, threads=0)


def bench(fn, work: Workload, path: Path, runs: int) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        fn(work, path)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    from importlib.metadata import version

    work = replay_workload()
    n, mb = len(work.messages), work.payload_bytes / 1e6
    print(f"machine: {_machine.machine()}")
    print(f"workload: canest replay recordings/rav4/can.log -c config/rav4.toml: {n:,} messages, "
          f"{len(work.channels)} channels, {mb:.1f} MB of JSON")
    print()
    print("| writer | time s | messages/s | MB/s (JSON in) | file MB | read back (mcap reader, canest inspect, frames) |")
    print("|---|---:|---:|---:|---:|---|")
    with tempfile.TemporaryDirectory() as tmp:
        fox = f"foxglove-sdk {version('foxglove-sdk')} (Rust core)"
        for name, fn in ((f"mcap {version('mcap')} (Python)", write_mcap_py),
                         (fox + ", zstd on its default threads", write_foxglove),
                         (fox + ", zstd on the writing thread", write_foxglove_1thread)):
            path = Path(tmp) / f"{fn.__name__}.mcap"
            s = bench(fn, work, path, args.runs)
            c = check(work, path)
            print(f"| {name} | {s:.2f} | {n / s:,.0f} | {mb / s:.0f} | {c['bytes'] / 1e6:.1f} | "
                  f"ok: {n:,} messages, {c['frames']:,} frames |")


if __name__ == "__main__":
    main()
