"""The soak test in its bounded CI form: ``benchmarks/soak.py`` runs the daemon on a real vcan
for ``CANEST_SOAK_S`` seconds (default 120) at ``CANEST_SOAK_RATE`` frames/s (default 50: the
QEMU VM on the shared 2-core host sustains about 100 with the estimators at 10 Hz, not always; see
docs/reliability.md) and every one of its checks must
hold: the daemon runs throughout and exits 0 on SIGTERM, no frame is lost between the bus and the
MCAP log, memory stays flat, and the daemon keeps up (latency).

Needs vcan (``pytest -m vcan`` inside scripts/vcan-vm.sh in CI). The sender is can-utils'
``canplayer`` when installed (.ci/run installs it), else a python-can thread.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

pytestmark = pytest.mark.vcan
CHANNEL = "vcan3"   # the soak counts the interface's tx_packets: keep it to itself


def test_soak_bounded(tmp_path):
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        pytest.skip(f"{CHANNEL} not present (run via scripts/vcan-vm.sh)")
    duration = float(os.environ.get("CANEST_SOAK_S", "120"))
    rate = os.environ.get("CANEST_SOAK_RATE", "50")
    cmd = [sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--duration", str(duration), "--rate", rate,
           "--tick-hz", "10", "--channel", CHANNEL, "--sample", "5", "--report", str(tmp_path),
           # 2 minutes in the VM cannot resolve a slope of a few MiB/h (the VM's RSS also steps up
           # with every backlog the shared host causes): here the memory checks catch a leak of
           # about 16 MiB/min or more; the documented 1-hour run applies the default 30 MiB/h
           "--max-slope", "1000", "--max-growth", "32", "--max-p99-ms", "5000", "--drain-timeout", "300"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 1800)
    report = tmp_path / "soak.md"
    print(report.read_text() if report.exists() else r.stdout)
    assert (tmp_path / "soak.json").exists(), r.stderr[-3000:]
    res = json.loads((tmp_path / "soak.json").read_text())["result"]
    failed = [f"{c['check']}: {c['measured']}" for c in res["checks"] if not c["ok"]]
    assert not failed, "\n".join(failed) + "\n" + r.stderr[-3000:]
    assert r.returncode == 0
