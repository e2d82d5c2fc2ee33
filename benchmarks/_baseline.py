"""The per-frame baseline the speed figures are measured against: python-can's ``LogReader``
and cantools' ``decode_message`` for each frame of the DBC's messages on ``can0`` (what a user
writes by hand; it decodes and keeps nothing). Imports only python-can and cantools, so a
process running it pays for nothing else.

Usage (a whole process, as benchmarks/replay_speed.py runs it): python benchmarks/_baseline.py LOG DBC
"""
from __future__ import annotations

import sys
import time

import can
import cantools


def decode_per_frame(path, dbc) -> tuple[int, int, float]:
    """(frames read, frames decoded, seconds) of the baseline over the log ``path``."""
    db = cantools.database.load_file(str(dbc), strict=False)
    known = {m.frame_id for m in db.messages}
    n = decoded = 0
    t = time.perf_counter()
    for msg in can.LogReader(str(path)):
        n += 1
        if msg.channel == "can0" and msg.arbitration_id in known:
            try:
                db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
                decoded += 1
            except Exception:
                pass
    return n, decoded, time.perf_counter() - t


if __name__ == "__main__":
    print(*decode_per_frame(sys.argv[1], sys.argv[2])[:2])
