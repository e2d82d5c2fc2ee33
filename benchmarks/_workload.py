"""The messages ``canest replay --out`` writes for a recording, captured in memory: what the MCAP
writer benchmarks write again (imported by the scripts in this folder)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from canest.io.json_channels import JsonChannels

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "recordings" / "rav4" / "can.log"
RAV4_CONFIG = ROOT / "config" / "rav4.toml"


@dataclass
class Workload:
    channels: list = field(default_factory=list)   # (topic, schema name, schema bytes)
    messages: list = field(default_factory=list)   # (channel index, log time ns, bytes)
    estimates: list = field(default_factory=list)  # (t, estimator, [(name, value, std, valid, t_updated)])

    @property
    def payload_bytes(self) -> int:
        return sum(len(m[2]) for m in self.messages)


class CaptureSink(JsonChannels):
    """A sink that keeps every channel and message replay writes (the MCAP sink's bytes) and the
    estimates it was given."""

    def __init__(self, work: Workload):
        super().__init__()
        self.work = work

    def _register(self, topic, schema, data):
        self.work.channels.append((topic, schema, data))
        return len(self.work.channels) - 1

    def _add_bytes(self, cid, ns, data):
        self.work.messages.append((cid, ns, data))

    def write_estimates(self, t, estimator, estimates):
        ests = [e if type(e) is tuple else (e.name, e.value, e.std, e.valid, e.t_updated) for e in estimates]
        self.work.estimates.append((float(t), estimator, ests))
        super().write_estimates(t, estimator, ests)

    def close(self):
        pass


def replay_workload(recording: Path = RAV4, config: Path = RAV4_CONFIG) -> Workload:
    """The channels and messages of ``canest replay RECORDING -c CONFIG --out X.mcap``."""
    from canest.config import load_config
    from canest.pipeline import replay

    work = Workload()
    replay(recording, load_config(config), sink=CaptureSink(work))
    return work
