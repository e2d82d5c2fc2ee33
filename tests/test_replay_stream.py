"""Streaming replay: chunk by chunk, the same ticks and estimates as over the whole recording."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from canest.config import load_config
from canest.decode import Decoder
from canest.estimators.chain import EstimatorChain, default_estimators
from canest.io.mcap import iter_mcap_records
from canest.io.sources import iter_recording
from canest.pipeline import DEFAULT_GAP_S, replay, tick_grid
from canest.signals import SeriesStore, role_columns, bindings_by_message, role_timeouts
from canest.stream import StreamTicker

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "recordings" / "rav4" / "can.log"
RAV4_CFG = ROOT / "config" / "rav4.toml"


def _whole(loaded, batches, tick_hz=100.0):
    """Ticks and inputs over the whole recording at once: the tick grid over all frame times
    and ``SeriesStore.sample`` (the rule the streaming ticker must reproduce)."""
    decoder = Decoder.from_config(loaded)
    store = SeriesStore(loaded, decoder)
    for b in batches:
        for c in decoder.decode_batch(b):
            store.add(c)
    T = tick_grid(np.sort(np.concatenate([b.timestamp for b in batches])), tick_hz)
    roles = [r for r in EstimatorChain(default_estimators(loaded)).roles if r in loaded.roles]
    cols = {r: store.sample(r, T) for r in roles}
    return T, roles, cols


def _streamed(loaded, batches, roles, margin_s=5.0, tick_hz=100.0):
    decoder = Decoder.from_config(loaded)
    ticker = StreamTicker(roles, role_timeouts(loaded, decoder), tick_hz, DEFAULT_GAP_S, margin_s)
    by_msg = bindings_by_message(loaded)
    out = []
    for b in batches:
        assert ticker.late_index(b.timestamp) is None
        ticker.add_frames(b.timestamp)
        for c in decoder.decode_batch(b):
            for role, t, v, ok in role_columns(by_msg, c, loaded.vehicle.wheel_radius_m):
                ticker.add_samples(role, t, v, ok)
        out += list(ticker.advance())
    return out + list(ticker.finish())


def _same_inputs(T, roles, cols, ticks):
    assert [t for t, _ in ticks] == T.tolist()
    for i, (t, u) in enumerate(ticks):
        for r in roles:
            v, ok, age = cols[r][0][i], cols[r][1][i], cols[r][2][i]
            assert u._valid[r] == bool(ok), (t, r)
            assert u._age[r] == age or (math.isnan(u._age[r]) and math.isnan(age)), (t, r)
            assert u._values[r] == v or (math.isnan(u._values[r]) and math.isnan(v)), (t, r)


def _rav4_batches(n):
    b = next(iter_recording(RAV4, min_batch=10**9)).batch
    return b, [b.take(slice(i, i + n)) for i in range(0, len(b), n)]


def test_ticker_small_chunks_equal_whole_recording_on_rav4_drive():
    loaded = load_config(RAV4_CFG)
    whole, parts = _rav4_batches(1733)
    T, roles, cols = _whole(loaded, [whole])
    _same_inputs(T, roles, cols, _streamed(loaded, parts, roles))


def test_ticker_sorts_in_frames_out_of_order_by_less_than_the_margin():
    """The RAV4 drive with its frames shuffled in time by up to 0.4 s, then a 3 s hole (a new grid
    segment), chunked small: the same ticks and inputs as sorting the whole recording."""
    loaded = load_config(RAV4_CFG)
    whole, _ = _rav4_batches(1)
    rng = np.random.default_rng(7)
    t = whole.timestamp.copy()
    t[t > t[0] + 30] += 3.0                           # a gap: the grid restarts after it
    order = np.argsort(t + rng.uniform(0, 0.4, len(t)), kind="stable")  # arrival order
    shuffled = whole.take(order)
    shuffled.timestamp = t[order]
    parts = [shuffled.take(slice(i, i + 977)) for i in range(0, len(shuffled), 977)]
    T, roles, cols = _whole(loaded, [shuffled])
    assert np.any(np.diff(T) > 2.0)
    _same_inputs(T, roles, cols, _streamed(loaded, parts, roles, margin_s=1.0))


def _estimates(mcap):
    return [(topic, log_time, data) for topic, _s, log_time, data in iter_mcap_records(mcap)
            if topic.startswith("/estimates/")]


def test_replay_chunked_small_equals_unchunked_on_rav4_drive(tmp_path):
    loaded = load_config(RAV4_CFG)
    a = replay(RAV4, loaded, out_mcap=tmp_path / "a.mcap", write_signals=False)
    b = replay(RAV4, loaded, out_mcap=tmp_path / "b.mcap", write_signals=False, chunk_frames=2000)
    sa, sb = dict(a.summary), dict(b.summary)
    sa.pop("wall_time_s"), sb.pop("wall_time_s")
    assert sa == sb
    assert sa["ticks"] == 6000
    ea, eb = _estimates(tmp_path / "a.mcap"), _estimates(tmp_path / "b.mcap")
    assert len(ea) > 6000 and ea == eb


def _clock_reset_log(tmp_path):
    """The first 20 s of the RAV4 drive, then the same 20 s again with the clock 1000 s back."""
    lines = RAV4.read_text().splitlines()
    t0 = float(lines[0][1:lines[0].index(")")])
    first = [ln for ln in lines if float(ln[1:ln.index(")")]) < t0 + 20]
    again = [f"({float(ln[1:ln.index(')')]) - 1000:.6f}){ln[ln.index(')') + 1:]}" for ln in first]
    p = tmp_path / "reset.log"
    p.write_text("\n".join(first + again) + "\n")
    return p, len(first)


def test_replay_restarts_on_time_backwards_beyond_the_margin(tmp_path):
    """A clock reset: each time line ticks as a recording of its own (nothing held across), the
    reset is reported, and the chunking does not change the result."""
    loaded = load_config(RAV4_CFG)
    p, n = _clock_reset_log(tmp_path)
    whole = replay(p, loaded).summary
    for chunk in (3000, n):
        s = replay(p, loaded, chunk_frames=chunk).summary
        assert s["ticks"] == whole["ticks"] and s["estimates"] == whole["estimates"]
        assert s["issues"] == whole["issues"]
    (tmp_path / "one.log").write_text("\n".join(p.read_text().splitlines()[:n]) + "\n")
    one = replay(tmp_path / "one.log", loaded).summary
    assert whole["ticks"] == 2 * one["ticks"]
    assert len(whole["issues"]) == 1 and "time backwards" in whole["issues"][0]
    assert whole["frames"] == 2 * n and whole["t_start"] == pytest.approx(one["t_start"] - 1000)


def test_ticker_holds_nothing_across_a_restart():
    tk = StreamTicker(["speed"], {"speed": 10.0}, 10.0, 1.0, margin_s=0.5)
    tk.add_frames(np.array([100.0, 100.3]))
    tk.add_samples("speed", np.array([100.0]), np.array([5.0]), np.array([True]))
    list(tk.advance())
    assert tk.late_index(np.array([100.4, 50.0])) == 1
    before = list(tk.restart())
    assert [round(t, 6) for t, _ in before] == [100.0, 100.1, 100.2, 100.3]
    assert all(u._valid["speed"] and u._values["speed"] == 5.0 for _, u in before)
    tk.add_frames(np.array([50.0, 50.25]))
    after = list(tk.finish())
    assert [t for t, _ in after] == [50.0, 50.1, 50.2]
    assert all(not u._valid["speed"] and math.isinf(u._age["speed"]) for _, u in after)
