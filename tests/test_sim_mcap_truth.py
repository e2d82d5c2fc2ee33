"""`canest simulate --out X.mcap`: the MCAP holds the CAN frames and the truth (``/truth`` per row,
``/truth/meta`` the .truth.json), readable with the plain ``mcap`` library; canest's readers
and the replay skip the truth topics; the lower truth rate of the shipped recordings."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from canest.cli import main
from canest.config import load_config
from canest.io.sources import iter_recording
from canest.pipeline import replay
from canest.sim.recording import read_mcap_truth, write_recording
from canest.sim.run import run_scenario
from canest.sim.vehicle import TRUTH

from conftest import ROOT


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "config" / "demo-ev.toml")


@pytest.fixture(scope="module")
def sim(cfg, tmp_path_factory):
    run = run_scenario("lane_change", seed=2, duration_s=6.0, config=cfg)
    d = tmp_path_factory.mktemp("mt")
    res = write_recording(run, d / "lc.mcap", truth_rate_hz=20)
    return run, res


def _csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], float)


def test_truth_topic_read_with_the_mcap_library_equals_the_csv(sim):
    run, res = sim
    head, csv_rows = _csv(res["truth_csv"])
    with open(res["log"], "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        assert {"/can/frame_batches", "/truth", "/truth/meta"} <= topics
        rows, meta = [], None
        for schema, channel, message in reader.iter_messages(topics=["/truth", "/truth/meta"]):
            d = json.loads(message.data)
            if channel.topic == "/truth/meta":
                assert schema.name == "canest.SimTruthMeta"
                meta = d["truth"]
            else:
                assert schema.name == "canest.SimTruth"
                assert message.log_time == round(d["t"] * 1e9)
                rows.append(d)
    assert len(rows) == len(csv_rows) == 6.0 * 20
    got = np.array([[r[c] for c in head] for r in rows])
    np.testing.assert_array_equal(got, csv_rows)          # the same numbers as the CSV prints
    # and they are the kernel's truth at those instants (every 5th 10 ms row)
    np.testing.assert_allclose(got[:, head.index("v_x")], run.out.truth[::5, TRUTH["v_x"]], atol=1e-5)
    assert meta == json.loads(Path(res["truth_json"]).read_text())
    assert meta["truth_rate_hz"] == 20 and meta["files"]["truth_topics"] == ["/truth", "/truth/meta"]
    # canest's own helper gives the same
    series, meta2 = read_mcap_truth(res["log"])
    np.testing.assert_array_equal(series["fx_fl"], csv_rows[:, head.index("fx_fl")])
    assert meta2 == meta


def test_frame_readers_and_replay_skip_the_truth(sim, cfg):
    _run, res = sim
    results = list(iter_recording(res["log"]))
    assert not [i for r in results for i in r.issues]
    assert sum(len(r.batch) for r in results) == res["frames"]
    s = replay(res["log"], cfg, estimators=[]).summary
    assert s["frames"] == res["frames"] == s["decoded_frames"] + s["invalid_frames"] + s["unknown_id_frames"]
    assert s["unknown_id_frames"] == 0 and s["invalid_frames"] == 0 and s["decode_errors"] == 0


def test_plot_takes_the_mcap_as_truth(sim, cfg, tmp_path):
    pytest.importorskip("matplotlib")
    _run, res = sim
    out = tmp_path / "r.mcap"
    replay(res["log"], cfg, out_mcap=out, write_signals=False)
    png = tmp_path / "vx.png"
    assert main(["plot", str(out), "-e", "vx_mps", "-e", "mass_kg", "--truth", str(res["log"]),
                 "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    # the replay's own MCAP holds no truth: a clear error
    assert main(["plot", str(out), "-e", "vx_mps", "--truth", str(out), "--out", str(png)]) == 2


def test_truth_rate_is_a_divisor_of_the_kernel_rate(cfg, tmp_path):
    run = run_scenario("standstill", seed=0, duration_s=2.0, config=cfg)
    with pytest.raises(ValueError, match="divide"):
        write_recording(run, tmp_path / "x.log", truth_rate_hz=30)
    assert not (tmp_path / "x.log").exists()
    assert main(["simulate", "--scenario", "city", "--duration", "1", "--truth-rate", "7",
                 "--out", str(tmp_path / "y.log")]) == 2
    res = write_recording(run, tmp_path / "z.log", truth_rate_hz=10)
    head, rows = _csv(res["truth_csv"])
    assert len(rows) == 20 and np.allclose(np.diff(rows[:, head.index("t_sim")]), 0.1)
    assert json.loads(Path(res["truth_json"]).read_text())["truth_rate_hz"] == 10


def test_make_recordings_regenerates_one_recording_as_shipped(tmp_path):
    """The shipped files are what the one regeneration command writes (here: the shortest)."""
    from canest.sim.make_recordings import main as make

    assert make(["--only", "excitation_snow", "--out-dir", str(tmp_path)]) == 0
    for suffix in (".log.gz", ".truth.json", ".truth.csv.gz"):
        assert (tmp_path / f"excitation_snow{suffix}").read_bytes() == \
            (ROOT / "recordings" / f"excitation_snow{suffix}").read_bytes(), suffix
    assert make(["--only", "nope", "--out-dir", str(tmp_path)]) == 2
