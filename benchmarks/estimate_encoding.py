"""The per-estimator estimate messages (``/estimates/<estimator>``) encoded as JSON (canest's
encoder, a JSON schema per estimator) and as protobuf (a message type per estimator with the same
fields: ``timestamp`` as google.protobuf.Timestamp, ``t``, ``estimates.<key>.{value, std, valid,
t_updated}``): encode time per message and bytes per message, raw and after zstd.

The estimates are those of ``canest replay recordings/rav4/can.log -c config/rav4.toml`` (100 Hz
ticks), captured first; each encoder then encodes every message, best of ``--runs``.

Usage: python benchmarks/estimate_encoding.py [--runs 3]
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)
from _workload import CaptureSink, Workload, replay_workload  # noqa: E402

from canest.io.json_channels import JsonChannels  # noqa: E402


def json_encoder():
    """canest's own: :meth:`JsonChannels.write_estimates` into a sink that keeps the bytes."""
    sink = CaptureSink(Workload())
    out = sink.work.messages
    write = JsonChannels.write_estimates     # the encoder alone (CaptureSink's keeps the estimates too)

    def enc(t, est, ests):
        write(sink, t, est, ests)
        return out[-1][2]
    return enc


def _field(name: str) -> str:
    return re.sub(r"\W", "_", name)


def protobuf_classes(work: Workload) -> dict:
    """A message type per estimator (``canest.Estimates_<estimator>``) in one file descriptor."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    keys: dict[str, list] = {}
    for _t, est, ests in work.estimates:
        ks = keys.setdefault(est, [])
        ks += [e[0] for e in ests if e[0] not in ks]
    fd = descriptor_pb2.FileDescriptorProto(name="canest_estimates.proto", package="canest", syntax="proto3",
                                            dependency=["google/protobuf/timestamp.proto"])
    m = fd.message_type.add(name="Estimate")
    for i, (n, typ) in enumerate((("value", F.TYPE_DOUBLE), ("std", F.TYPE_DOUBLE), ("valid", F.TYPE_BOOL),
                                  ("t_updated", F.TYPE_DOUBLE)), 1):
        m.field.add(name=n, number=i, type=typ, label=F.LABEL_OPTIONAL)
    for est, ks in keys.items():
        k = fd.message_type.add(name=f"EstimateKeys_{_field(est)}")
        for i, key in enumerate(ks, 1):
            k.field.add(name=_field(key), number=i, type=F.TYPE_MESSAGE, type_name=".canest.Estimate",
                        label=F.LABEL_OPTIONAL)
        top = fd.message_type.add(name=f"Estimates_{_field(est)}")
        top.field.add(name="timestamp", number=1, type=F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp",
                      label=F.LABEL_OPTIONAL)
        top.field.add(name="t", number=2, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
        top.field.add(name="estimates", number=3, type=F.TYPE_MESSAGE, type_name=f".canest.EstimateKeys_{_field(est)}",
                      label=F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.AddSerializedFile(timestamp_pb2.DESCRIPTOR.serialized_pb)
    pool.Add(fd)
    return {est: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"canest.Estimates_{_field(est)}"))
            for est in keys}


def protobuf_encoder(work: Workload):
    classes = protobuf_classes(work)

    def enc(t, est, ests):
        msg = classes[est]()
        ns = max(0, int(round(t * 1e9)))
        msg.timestamp.seconds, msg.timestamp.nanos = divmod(ns, 1_000_000_000)
        msg.t = t
        keys = msg.estimates
        for name, value, std, valid, t_updated in ests:
            e = getattr(keys, _field(name))
            e.value, e.std, e.valid, e.t_updated = value, std, valid, t_updated   # NaN stays NaN
        return msg.SerializeToString()
    return enc


def measure(enc, estimates, runs: int) -> tuple[float, list]:
    best, out = math.inf, []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = [enc(t, est, ests) for t, est, ests in estimates]
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    import zstandard
    from importlib.metadata import version

    work = replay_workload()
    ests = work.estimates
    n = len(ests)
    per = sum(len(e[2]) for e in ests) / n
    print(f"machine: {_machine.machine()}")
    print(f"estimates of canest replay recordings/rav4/can.log -c config/rav4.toml: {n:,} messages on "
          f"{len({e[1] for e in ests})} estimator channels, {per:.1f} estimates per message")
    print()
    print("| encoding | encode µs/message | bytes/message | bytes/message after zstd |")
    print("|---|---:|---:|---:|")
    for name, enc in (("JSON (canest's encoder, JSON schema)", json_encoder()),
                      (f"protobuf {version('protobuf')} (upb), FileDescriptorSet schema", protobuf_encoder(work))):
        s, out = measure(enc, ests, args.runs)
        raw = sum(map(len, out))
        z = len(zstandard.ZstdCompressor().compress(b"".join(out)))
        print(f"| {name} | {s / n * 1e6:.1f} | {raw / n:.0f} | {z / n:.0f} |")


if __name__ == "__main__":
    main()
