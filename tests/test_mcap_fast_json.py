"""The MCAP sink formats its frequent records (raw frames, decoded frames, estimates) directly
instead of through ``json.dumps`` of a dict (the VM soak's writer process fell behind): the bytes
must be exactly what ``json.dumps(..., separators=(",", ":"))`` of the documented dict gives, for
any channel/message/signal/estimate name, non-finite numbers (their keys left out) and numpy floats."""
from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canest.decode.decoder import REASONS
from canest.estimators.base import Estimate
from canest.frame import Frame
from canest.io.json_channels import JsonChannels
from canest.io.mcap import McapSink, iter_mcap_frames, iter_mcap_records


def _fin(d: dict) -> dict:
    """The documented dict's numbers: a key whose number is not finite is left out."""
    return {k: float(v) for k, v in d.items() if math.isfinite(v)}


def _est(v, s, ok, tu) -> dict:
    """An estimate's dict: every key there, null for a number that is not finite."""
    def num(x):
        return float(x) if math.isfinite(x) else None
    return {"value": num(v), "std": num(s), "valid": ok, "t_updated": num(tu)}


def _msg(name, signals):
    return SimpleNamespace(name=name, signals=[SimpleNamespace(name=k) for k in signals])


def _time(t):
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def dumps(d) -> bytes:
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


names = st.text(min_size=1, max_size=12)
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.sampled_from([0.0, -0.0, 1e-300, 1e300, 0.1, 3.0]))
stamps = st.floats(min_value=0.0, max_value=4e9, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(t=stamps, channel=names, cid=st.integers(0, 0x1FFFFFFF), ext=st.booleans(), fd=st.booleans(),
       brs=st.booleans(), esi=st.booleans(), data=st.binary(max_size=64), msg=names, sigs=st.dictionaries(names, floats, max_size=6),
       valid=st.booleans(), reason=st.integers(0, len(REASONS) - 1),
       ests=st.lists(st.tuples(names, floats, floats, st.booleans(), floats), max_size=5, unique_by=lambda e: e[0]),
       numpy_t=st.booleans())
def test_records_are_json_dumps_of_the_documented_dicts(tmp_path_factory, t, channel, cid, ext, fd, brs, esi,
                                                         data, msg, sigs, valid, reason, ests, numpy_t):
    path = tmp_path_factory.mktemp("m") / "a.mcap"
    tt = np.float64(t) if numpy_t else t
    brs, esi = fd and brs, fd and esi             # BRS and ESI exist on CAN FD frames only
    fr = Frame(tt, channel, cid, ext, fd, data, False, False, brs, esi)
    df = SimpleNamespace(timestamp=tt, channel=channel, message=_msg(msg, sigs), valid=valid,
                         reason=reason, values={k: (np.float64(v) if numpy_t else v) for k, v in sigs.items()})
    objs = [Estimate(n, v, s, ok, tu, "src") for n, v, s, ok, tu in ests]
    with McapSink(path) as sink:
        JsonChannels.write_frame(sink, fr)    # one message per frame: the live view, older files
        sink.write_decoded_frame(df)
        sink.write_estimates(tt, "est", objs)
        sink.write_estimates(tt, "est", ests)        # the writer process's tuples
    recs = list(iter_mcap_records(path))
    assert [r[0] for r in recs] == ["/can/frames", f"/signals/{msg}", "/estimates/est", "/estimates/est"]
    t = float(t)
    flags = {"brs": brs, "esi": esi} if fd else {}   # written on CAN FD frames only
    assert recs[0][3] == dumps({"timestamp": _time(t), "t": t, "channel": channel, "id": cid, "extended": ext,
                                "fd": fd, **flags, "dlc": len(data), "data": data.hex()})
    assert recs[1][3] == dumps({"timestamp": _time(t), "t": t, "channel": channel, "valid": valid,
                                "reason": REASONS[reason], "signals": _fin(sigs)})
    want = dumps({"timestamp": _time(t), "t": t, "estimates": {
        n: _est(v, s, ok, tu) for n, v, s, ok, tu in ests}})
    assert recs[2][3] == want and recs[3][3] == want
    assert all(r[2] == int(round(t * 1e9)) for r in recs)
    back = [f for res in iter_mcap_frames(path) for f in res.batch.frames()]
    assert len(back) == 1 and back[0].timestamp == t and bytes(back[0].data) == data
    assert (back[0].arbitration_id, back[0].channel, back[0].is_extended, back[0].is_fd) == (cid, channel, ext, fd)
    assert (back[0].bitrate_switch, back[0].error_state_indicator) == (brs, esi)


def test_nan_timestamp_is_refused(tmp_path):
    """json.dumps(allow_nan=False) refuses a NaN timestamp; neither frame layout writes one."""
    from canest.frame import FrameBatch
    from canest.io.json_channels import JsonChannels

    nan = Frame(math.nan, "c", 1, False, False, b"")
    with McapSink(tmp_path / "a.mcap") as sink:
        with pytest.raises(ValueError):
            JsonChannels.write_frame(sink, nan)
        with pytest.raises(ValueError):
            sink.write_frames(FrameBatch.from_frames([Frame(1.0, "c", 1, False, False, b""), nan]))
        with pytest.raises(ValueError):   # held until a batch is made of it
            sink.write_frame(nan)
            sink.flush()


def test_batch_paths_write_the_same_records(tmp_path):
    """The batched path (write_frames, write_decoded of a decode_batch) writes what the per-frame
    path does (frames held by write_frame make the same frame batch; a decoded frame formats like
    json.dumps of the documented dict), on the demo drive's frames."""
    from canest.config import load_config
    from canest.decode import Decoder
    from canest.frame import FrameBatch
    from canest.io.sources import iter_recording

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    frames = []
    for res in iter_recording(root / "recordings" / "mixed_light.log.gz"):
        frames += list(res.batch.frames())
        if len(frames) >= 3000:
            break
    frames = frames[:3000]
    t_end = frames[-1].timestamp
    # CAN FD frames with every BRS/ESI combination, and a classic one among them
    frames += [Frame(t_end + 1e-3 * (k + 1), "can1", 0x7E0 + k, k == 2, k < 4, bytes(range(12 if k < 4 else 8)),
                     False, False, k in (1, 3), k in (2, 3)) for k in range(5)]
    batch = FrameBatch.from_frames(frames)
    assert batch.bitrate_switch is not None and list(batch.frames()) == frames
    with McapSink(tmp_path / "a.mcap") as a, McapSink(tmp_path / "b.mcap") as b:
        a.write_frames(batch)
        for fr in frames:
            b.write_frame(fr)
        cols_all = list(Decoder.from_config(load_config(root / "config" / "demo-ev.toml")).decode_batch(batch))
        for cols in cols_all:
            a.write_decoded(cols)
    ra = [r for r in iter_mcap_records(tmp_path / "a.mcap")]
    rb = [r for r in iter_mcap_records(tmp_path / "b.mcap")]
    assert [r[0] for r in rb] == ["/can/frame_batches"]
    assert [r[3] for r in ra if r[0] == "/can/frame_batches"] == [r[3] for r in rb]
    assert [f for res in iter_mcap_frames(tmp_path / "b.mcap") for f in res.batch.frames()] == frames
    want = []
    for cols in cols_all:
        names = list(cols.values)
        for i in range(len(cols)):
            t = float(cols.timestamp[i])
            want.append(dumps({"timestamp": _time(t), "t": t, "channel": cols.channel, "valid": bool(cols.valid[i]),
                               "reason": REASONS[int(cols.reason[i])],
                               "signals": _fin({n: cols.values[n][i] for n in names})}))
    got = [r[3] for r in ra if r[0].startswith("/signals/")]
    assert len(got) > 1000 and got == want


@settings(max_examples=40, deadline=None)
@given(rows=st.lists(st.tuples(st.sampled_from([0.0, -0.0, 1.5, math.nan, math.inf, 2.0]),
                               st.sampled_from([0.0, -0.0, 0.25, math.nan]),
                               st.sampled_from(["tick", 0.0, -0.0, 7.5, math.nan])), min_size=1, max_size=8),
       t0=st.sampled_from([0.0, 5.0]))
def test_repeated_numbers_reuse_their_text_exactly(tmp_path_factory, rows, t0):
    """The writer reuses the text of a number equal to the last one of the same field (and of
    t_updated equal to the tick time): repeated values, +0.0/-0.0 and NaN still give the bytes
    json.dumps gives."""
    path = tmp_path_factory.mktemp("m") / "a.mcap"
    want_e, want_s = [], []
    with McapSink(path) as sink:
        for i, (v, s, tu) in enumerate(rows):
            t = t0 + 0.1 * (i // 2)          # tick times repeat too
            tu = t if tu == "tick" else tu
            sink.write_estimates(t, "e", [("a", v, s, True, tu), ("b", s, v, False, tu)])
            want_e.append(dumps({"timestamp": _time(t), "t": t, "estimates": {
                "a": _est(v, s, True, tu), "b": _est(s, v, False, tu)}}))
            df = SimpleNamespace(timestamp=t, channel="c", message=_msg("M", "xy"), valid=True,
                                 reason=0, values={"x": v, "y": s})
            sink.write_decoded_frame(df)
            want_s.append(dumps({"timestamp": _time(t), "t": t, "channel": "c", "valid": True,
                                 "reason": REASONS[0], "signals": _fin({"x": v, "y": s})}))
    recs = list(iter_mcap_records(path))
    assert [r[3] for r in recs if r[0] == "/estimates/e"] == want_e
    assert [r[3] for r in recs if r[0] == "/signals/M"] == want_s
