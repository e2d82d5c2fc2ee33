"""One decoder description, two paths: per-frame and batched agree with each other and with cantools,
on random payloads for every message of every DBC that loads (shipped DBCs + the cantools corpus),
and on the real RAV4 recording."""
import math
from pathlib import Path

import cantools
import numpy as np
import pytest

from canest.decode import Decoder
from canest.decode.compiled import compile_message
from canest.frame import Frame, FrameBatch
from canest.io.candump import iter_candump

from conftest import DATA, ROOT, RAV4

CORPUS = sorted((DATA / "cantools_dbc").glob("*.dbc")) + sorted((DATA / "cantools_dbc").glob("*.DBC"))
SHIPPED = sorted((ROOT / "dbc").glob("*.dbc")) + [RAV4 / "toyota_new_mc_pt_generated.dbc",
                                                  DATA / "css-canmod-gps" / "gnss.dbc"]


def _load(path):
    for strict in (True, False):
        try:
            return cantools.database.load_file(str(path), strict=strict)
        except Exception:
            continue
    return None


def _set_raw(data: bytearray, s, value: int) -> None:
    """Write a raw value into a payload (test helper: puts valid multiplexer IDs into random data)."""
    order = "little" if s.little_endian else "big"
    w = int.from_bytes(data[s.byte_lo:s.byte_hi + 1], order)
    w &= ~(s.mask << s.shift)
    w |= (value & s.mask) << s.shift
    data[s.byte_lo:s.byte_hi + 1] = w.to_bytes(s.byte_hi - s.byte_lo + 1, order)


def test_corpus_present():
    assert len(CORPUS) >= 80, "vendored cantools DBC corpus missing"


@pytest.mark.parametrize("path", SHIPPED + CORPUS, ids=lambda p: p.name)
def test_paths_agree_with_each_other_and_cantools(path):
    db = _load(path)
    if db is None or not db.messages:
        pytest.skip("cantools cannot load this file")
    rng = np.random.default_rng(sum(path.name.encode()))
    frames = []
    for m in db.messages:
        n = max(m.length, 1)
        cm = compile_message(m)
        muxes = {}
        for s in cm.signals:
            if s.mux_signal is not None and s.mux_ids:
                muxes.setdefault(s.mux_signal, set()).update(s.mux_ids)
        by_name = {s.name: s for s in cm.signals}
        for k in range(40):
            data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
            if k % 2 == 0:  # half the frames carry valid multiplexer values, the rest are random
                for mux, ids in muxes.items():
                    if mux in by_name and by_name[mux].byte_hi < n:
                        _set_raw(data, by_name[mux], int(rng.choice(sorted(ids))))
            frames.append(Frame(len(frames) * 1e-3, "can0", m.frame_id, bool(m.is_extended_frame),
                                bool(m.is_fd), bytes(data)))
    # counters/checksums would flag random payloads; values must be decoded either way
    per = Decoder([(db, None, "none")], check_counters=False)
    bat = Decoder([(db, None, "none")], check_counters=False)
    per_vals = {}
    for i, f in enumerate(frames):
        df = per.decode_frame(f)
        per_vals[i] = df.values if df is not None else None
    batch = FrameBatch.from_frames(frames)
    cols = bat.decode_batch(batch)
    # map back: within a message group rows keep their order
    by_key = {}
    for i, f in enumerate(frames):
        by_key.setdefault((f.arbitration_id, f.is_extended), []).append(i)
    checked = 0
    refs = 0
    for c in cols:
        rows = by_key[(c.message.frame_id, c.message.is_extended)]
        assert len(rows) == len(c)
        msg = c.message.source
        for j, i in enumerate(rows):
            pv = per_vals[i]
            try:
                ref = msg.decode(frames[i].data, decode_choices=False, scaling=True)
            except Exception:
                ref = None  # cantools rejects it (e.g. a signal beyond the DLC); compare our paths only
            for name, col in c.values.items():
                if c.present[name][j]:
                    assert name in pv
                    a, b = col[j], pv[name]
                    assert (a == b) or (math.isnan(float(a)) and math.isnan(float(b))), (msg.name, name, a, b)
                    if ref is not None and name in ref:
                        r = ref[name]
                        assert (r == b) or (math.isnan(float(r)) and math.isnan(b)), (msg.name, name, r, b)
                        checked += 1
                else:
                    assert name not in pv
            if ref is not None:
                refs += 1
                # every signal cantools decodes, we decode too (multiplexing agrees)
                assert set(ref) == set(pv), (msg.name, set(ref) ^ set(pv))
    assert per.stats.as_dict() == bat.stats.as_dict()
    if refs and any(len(m.signals) for m in db.messages):
        assert checked > 0


def test_real_recording_both_paths_identical(rav4_config_path):
    from canest.config import load_config

    loaded = load_config(rav4_config_path)
    per = Decoder.from_config(loaded)
    bat = Decoder.from_config(loaded)
    batches = [r.batch for r in iter_candump(RAV4 / "can.log", chunk_bytes=1 << 20)]  # several chunks
    per_rows = {}
    for b in batches:
        for f in b.frames():
            df = per.decode_frame(f)
            if df is not None:
                per_rows.setdefault((df.channel, df.message.name), []).append((df.timestamp, df.valid, df.values))
    bat_rows = {}
    for b in batches:
        for c in bat.decode_batch(b):
            lst = bat_rows.setdefault((c.channel, c.message.name), [])
            for j in range(len(c)):
                lst.append((float(c.timestamp[j]), bool(c.valid[j]),
                            {k: v[j] for k, v in c.values.items() if c.present[k][j]}))
    assert per_rows.keys() == bat_rows.keys()
    n = 0
    for k in per_rows:
        assert len(per_rows[k]) == len(bat_rows[k])
        for (t1, v1, d1), (t2, v2, d2) in zip(per_rows[k], bat_rows[k]):
            assert t1 == t2 and v1 == v2 and d1.keys() == d2.keys()
            assert all(d1[s] == d2[s] for s in d1)
            n += 1
    assert n == per.stats.decoded + per.stats.invalid == 37740
    assert per.stats.as_dict() == bat.stats.as_dict()
