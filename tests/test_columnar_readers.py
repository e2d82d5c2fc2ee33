"""The array readers (MF4 through asammdf's arrays, BLF parsed with numpy): frame by frame the same
as python-can's readers of the same file -- time, ID, extended/FD flags, BRS/ESI, data, channel,
remote and error frames --, chunk by chunk, with the frames canest cannot use reported by record."""
from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from canest.io.sources import iter_recording
from test_formats_conformance import _synthetic, canest_read, python_can_frames

DATA = Path(__file__).parent / "data"


def _same_as_python_can(path: Path) -> dict:
    want_data, want_other = python_can_frames(path)
    got = canest_read(path)
    assert not got["issues"], [str(i) for i in got["issues"]]
    assert got["data"] == want_data and want_data
    assert got["other"] == want_other
    assert got["remote"] == sum(k[0] == "remote" for k in want_other)
    assert got["errors"] == sum(k[0] == "error" for k in want_other)
    return got


# ---- MF4 ---------------------------------------------------------------------------------------
def _mf4_bulk(path: Path, rows: list[dict], t0: float = 1_700_000_000.0) -> None:
    """One CAN_DataFrame group of python-can's layout, written as arrays (``rows``: fields)."""
    from datetime import datetime, timezone

    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS
    from can.io.mf4 import STD_DTYPE

    rec = np.zeros(len(rows), dtype=STD_DTYPE)
    for i, r in enumerate(rows):
        for k, v in r.items():
            if k == "DataBytes":
                rec[f"CAN_DataFrame.{k}"][i, :len(v)] = list(v)
            elif k != "t":
                rec[f"CAN_DataFrame.{k}"][i] = v
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(t0, timezone.utc)
    mdf.append(Signal(name="CAN_DataFrame", samples=rec, timestamps=np.array([r["t"] for r in rows]),
                      source=SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)))
    mdf.save(path, overwrite=True)
    mdf.close()


def test_mf4_flags_channels_remote_and_error_frames_as_python_can_reads_them(tmp_path):
    pytest.importorskip("asammdf")
    p = tmp_path / "x.mf4"
    w = can.MF4Writer(str(p))
    for m in _synthetic():
        w.on_message_received(m)
    w.stop()
    got = _same_as_python_can(p)
    assert {k[2] for k in got["data"]} == {"can0", "can1", "can2"}
    assert {k[7:] for k in got["data"] if k[5]} == {(True, False), (False, True), (True, True), (False, False)}
    assert got["remote"] == 3 and got["errors"] == 3


def test_mf4_of_a_logger_with_several_frame_groups_merges_them_in_time_order():
    """CSS Electronics' CANedge file: three CAN_DataFrame groups with frames (and empty ones)."""
    pytest.importorskip("asammdf")
    got = _same_as_python_can(DATA / "css-canmod-gps" / "00000001-63BEF5CD.MF4")
    t = [k[1] for k in got["data"]]
    assert t == sorted(t) and len(got["data"]) > 4000


def test_mf4_streams_in_chunks_and_reports_frames_it_cannot_use(tmp_path):
    pytest.importorskip("asammdf")
    from canest.io.mf4 import iter_mf4

    rows = [{"t": i * 0.001, "BusChannel": i % 2, "ID": 0x100 + i % 50, "DLC": 8, "DataLength": 8,
             "DataBytes": bytes([i % 256] * 8)} for i in range(5000)]
    rows[1234].update(DataLength=12, DLC=9, DataBytes=bytes(range(12)))     # 12 bytes, not CAN FD
    rows[2345].update(ID=0x800)                                            # 11-bit ID out of range
    rows[3456].update(ID=0x18DA00F1, IDE=1, EDL=1, BRS=1, DLC=9, DataLength=12, DataBytes=bytes(range(12)))
    p = tmp_path / "big.mf4"
    _mf4_bulk(p, rows)
    chunks = list(iter_mf4(p, batch_size=1000))
    assert len(chunks) >= 5
    issues = [i for c in chunks for i in c.issues]
    assert [(i.line, i.unit) for i in issues] == [(1235, "frame"), (2346, "frame")]
    assert "12 data bytes in a classic CAN frame" in issues[0].message
    assert "arbitration ID 0x800 out of range" in issues[1].message
    assert issues[0].t == pytest.approx(1_700_000_000.0 + 1.234)
    frames = [f for c in chunks for f in c.batch.frames()]
    assert len(frames) == 4998
    keep = [r for i, r in enumerate(rows) if i not in (1234, 2345)]
    assert [f.arbitration_id for f in frames] == [r["ID"] for r in keep]
    assert [f.data for f in frames] == [bytes(r["DataBytes"][:r["DataLength"]]) for r in keep]
    assert [f.channel for f in frames[:3]] == ["can0", "can1", "can0"]
    fd = [f for f in frames if f.is_fd]
    assert len(fd) == 1 and fd[0].is_extended and fd[0].bitrate_switch and not fd[0].error_state_indicator
    # the whole file as the replay reads it: the same frames
    assert sum(len(r.batch) for r in iter_recording(p)) == 4998
