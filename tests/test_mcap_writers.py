"""``canest replay --out`` writes with foxglove-sdk's MCAP writer where it is installed, with the
mcap package's writer where not: the same messages, byte for byte per topic, read by the mcap
reader and by canest; the daemon's log stays on the mcap writer."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import defaultdict

import pytest
from mcap.reader import make_reader

from canest.config import load_config
from canest.io.mcap import McapSink
from canest.io.mcap_writers import fast_writer
from canest.pipeline import replay

from conftest import RAV4, ROOT
from import_hooks import hide_package

CFG = ROOT / "config" / "rav4.toml"


def _small_log(tmp_path, n=3000):
    p = tmp_path / "s.log"
    p.write_bytes(b"".join(open(RAV4 / "can.log", "rb").readlines()[:n]))
    return p


def _by_topic(path):
    out = defaultdict(list)
    with open(path, "rb") as f:
        r = make_reader(f)
        schemas = {s.name: (s.encoding, s.data) for s in r.get_summary().schemas.values()}
        for _s, ch, m in r.iter_messages(log_time_order=False):
            out[ch.topic].append((m.log_time, m.publish_time, m.data))
    return dict(out), schemas


def test_replay_out_writes_the_mcap_writers_messages_with_foxglove_sdk(tmp_path):
    pytest.importorskip("foxglove")
    assert fast_writer() == "foxglove"
    log, loaded = _small_log(tmp_path), load_config(CFG)
    fast, ref = tmp_path / "fast.mcap", tmp_path / "ref.mcap"
    s1 = replay(log, loaded, out_mcap=fast).summary
    s2 = replay(log, loaded, sink=McapSink(ref, writer="mcap")).summary
    assert s1["estimates"] == s2["estimates"]
    got, want = _by_topic(fast), _by_topic(ref)
    assert got == want and len(got[0]) > 10 and sum(map(len, got[0].values())) > 1000
    assert os.stat(fast).st_mode & 0o777 == 0o640
    with open(fast, "rb") as f:
        assert make_reader(f).get_header().library.startswith("foxglove")


def test_without_foxglove_sdk_replay_out_uses_the_mcap_writer(tmp_path):
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(hide_package("foxglove"))
    log, out = _small_log(tmp_path, 500), tmp_path / "x.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(hook), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-m", "canest", "replay", str(log), "-c", str(CFG), "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    with open(out, "rb") as f:
        assert make_reader(f).get_header().library == "canest"
    r = subprocess.run([sys.executable, "-m", "canest", "inspect", str(out), "--json"],
                       capture_output=True, text=True, check=True)
    assert json.loads(r.stdout)["channels"]["/can/frame_batches"]["frames"] == 500
