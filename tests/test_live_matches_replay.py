"""The live path (per frame, ``canest replay --realtime``) and the batched replay of the same file
publish the same estimate series: every /estimates/* record, tick by tick, equal to 1e-9
relative (1e-12 absolute for values near zero: the kernels may run compiled in one and as Python
in the other, canest.kernels.jit)."""
import gzip
import json
import math
from pathlib import Path

from canest.cli import main
from canest.io.mcap import iter_mcap_records

ROOT = Path(__file__).resolve().parents[1]


def _close(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b)) or \
            abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + 1e-12
    return a == b


def _estimates(path: Path) -> list:
    return [(topic, json.loads(data)) for topic, _s, _lt, data in iter_mcap_records(path)
            if topic.startswith("/estimates/")]


def test_realtime_replay_publishes_the_batched_replays_estimates(tmp_path):
    with gzip.open(ROOT / "recordings" / "mixed_light.log.gz", "rt") as f:
        lines = [next(f) for _ in range(16000)]          # 21 s of driving
    rec = tmp_path / "drive.log"
    rec.write_text("".join(lines))
    cfg = str(ROOT / "config" / "demo-ev.toml")
    for name, extra in (("batched", []), ("live", ["--realtime", "--speed", "400"])):
        assert main(["replay", str(rec), "-c", cfg, "--out", str(tmp_path / f"{name}.mcap"),
                     "--no-signals", "--no-progress", *extra]) == 0
    batched, live = _estimates(tmp_path / "batched.mcap"), _estimates(tmp_path / "live.mcap")
    assert len(batched) > 8 * 2000 and len(live) == len(batched)
    topics = {t for t, _ in batched}
    assert {"/estimates/velocity", "/estimates/inertial", "/estimates/tyre_forces"} <= topics
    for (ta, a), (tb, b) in zip(batched, live):
        assert ta == tb and a["t"] == b["t"]
        assert _close(a["estimates"], b["estimates"]), (ta, a["t"])
