"""The benchmarks' CAN traffic: the frames of a shipped simulated drive, on a relative clock."""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORDING = ROOT / "recordings" / "mixed_light.log.gz"


def load_frames(max_s: float = 120.0, recording: Path = RECORDING) -> list[tuple[float, int, bytes]]:
    """(relative time s, id, data) of the first ``max_s`` seconds of the drive."""
    from canest.io.sources import iter_recording

    out: list[tuple[float, int, bytes]] = []
    t0 = None
    for r in iter_recording(recording):
        for f in r.batch.frames():
            if t0 is None:
                t0 = f.timestamp
            if f.timestamp - t0 > max_s:
                return out
            out.append((f.timestamp - t0, f.arbitration_id, bytes(f.data)))
    return out
