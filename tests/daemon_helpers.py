"""Shared helpers for the daemon tests: configs with [gateway]/[daemon] tables, recorded frames."""
import json
from pathlib import Path

from canest.io.frame_batches import FRAME_BATCHES_TOPIC, decode
from canest.io.mcap import McapReadIssue, iter_mcap_records

ROOT = Path(__file__).resolve().parents[1]


def write_demo_config(tmp_path: Path, gateway: str = "", daemon: str = "") -> Path:
    """config/demo-ev.toml with absolute DBC paths plus extra [gateway]/[daemon] lines."""
    body = (ROOT / "config" / "demo-ev.toml").read_text().replace(
        'files = ["../dbc/vehicle.dbc"]', f'files = ["{ROOT / "dbc" / "vehicle.dbc"}"]')
    body += f'\n[gateway]\ndbc = "{ROOT / "dbc" / "canest.dbc"}"\n{gateway}\n[daemon]\n{daemon}\n'
    p = tmp_path / "daemon.toml"
    p.write_text(body)
    return p


_FRAMES = {}


def recorded_frames(n: int, name: str = "mixed_light"):
    """The first ``n`` frames of a shipped simulator recording (the demo EV's bus)."""
    if name not in _FRAMES:
        from canest.io.sources import iter_recording
        frames = []
        for res in iter_recording(ROOT / "recordings" / f"{name}.log.gz"):
            frames += list(res.batch.frames())
            if len(frames) >= 20000:
                break
        _FRAMES[name] = frames
    return _FRAMES[name][:n]


def mcap_records(path):
    """(topic, log_time s, decoded JSON) of every readable message, tolerating a cut-off tail;
    the raw frames of a ``/can/frame_batches`` message as one ``/can/frames`` entry each (the
    ``canest.CanFrame`` fields: t, channel, id, extended, fd, dlc, data hex), so that a test
    counts and reads frames the same way in either layout."""
    out = []
    try:
        for topic, _schema, t, data in iter_mcap_records(path):
            if topic == FRAME_BATCHES_TOPIC:
                out += [("/can/frames", f.timestamp, {"t": f.timestamp, "channel": f.channel,
                                                      "id": f.arbitration_id, "extended": f.is_extended,
                                                      "fd": f.is_fd, "dlc": len(f.data), "data": f.data.hex()})
                        for f in decode(data).frames()]
            else:
                out.append((topic, t * 1e-9, json.loads(data)))
    except McapReadIssue:
        pass
    return out


def log_messages(paths):
    return [d["message"] for p in paths for topic, _t, d in mcap_records(p) if topic == "/log"]
