"""Read the raw CAN frames of a canest MCAP (``/can/frame_batches``, schema ``canest.CanFrameBatch``
version 1) with only the ``mcap`` reader and numpy; the layout is in docs/formats.md.

    python examples/read_frame_batches.py drive.mcap            # a summary
    python examples/read_frame_batches.py drive.mcap --candump  # every frame as candump -L text
"""
import argparse
import base64
import json

import numpy as np
from mcap.reader import make_reader

ARRAYS = {"time": "<f8", "channel": "<u2", "id": "<u4", "flags": "u1", "dlc": "u1", "data": "u1"}


def read_batches(path):
    """Yield one dict of numpy columns per message: time, channel (names), id, extended, fd,
    brs, esi, dlc, and data (frame i's payload is data[offset[i]:offset[i] + dlc[i]])."""
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=["/can/frame_batches"]):
            if schema.name != "canest.CanFrameBatch":
                continue
            d = json.loads(message.data)
            if d["version"] != 1:
                raise ValueError(f"canest.CanFrameBatch version {d['version']} is not 1")
            a = {k: np.frombuffer(base64.b64decode(d[k]), dt) for k, dt in ARRAYS.items()}
            flags = a["flags"]
            yield {"time": a["time"], "channel": np.array(d["channels"])[a["channel"]], "id": a["id"],
                   "extended": flags & 1 != 0, "fd": flags & 2 != 0, "brs": flags & 4 != 0,
                   "esi": flags & 8 != 0, "dlc": a["dlc"], "data": a["data"],
                   "offset": np.concatenate(([0], np.cumsum(a["dlc"], dtype=np.int64)[:-1]))}


def candump_lines(b):
    """The frames of one batch as ``candump -L`` lines."""
    for i in range(len(b["time"])):
        cid = f"{b['id'][i]:08X}" if b["extended"][i] else f"{b['id'][i]:03X}"
        payload = bytes(b["data"][b["offset"][i]:b["offset"][i] + b["dlc"][i]]).hex().upper()
        sep = f"##{int(b['brs'][i]) | int(b['esi'][i]) << 1:X}" if b["fd"][i] else "#"
        yield f"({b['time'][i]:.6f}) {b['channel'][i]} {cid}{sep}{payload}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap")
    ap.add_argument("--candump", action="store_true", help="print every frame as a candump -L line")
    args = ap.parse_args()
    n, ids, t0, t1 = 0, set(), np.inf, -np.inf
    for b in read_batches(args.mcap):
        if args.candump:
            for line in candump_lines(b):
                print(line)
        n += len(b["time"])
        ids.update(zip(b["channel"].tolist(), b["id"].tolist()))
        if len(b["time"]):
            t0, t1 = min(t0, b["time"].min()), max(t1, b["time"].max())
    if not args.candump:
        print(json.dumps({"frames": n, "ids": len(ids), "t_start": t0 if n else None,
                          "t_end": t1 if n else None}))


if __name__ == "__main__":
    main()
