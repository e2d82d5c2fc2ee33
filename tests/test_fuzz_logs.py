"""Fuzzing the *content* of recordings: garbled, cut and inserted lines in ASC, CSV and
TRC logs (python-can's formats), corrupted and truncated BLF and MCAP files, read through
``canest.io.sources.iter_recording`` and ``canest replay``.

For every input: no traceback and no hang; a damaged line or object is an issue naming the
line (text) or byte offset (binary), never a silently wrong frame; every good frame before the
damage is read — and for the text formats every good frame after it too; and the replay's
frame count is conserved: frames read = decoded + invalid + unknown ID.

Bounded in CI (25 cases per test, ~20 s); ``CANEST_FUZZ=full`` runs 800 per test (4,000 more, see
tests/test_fuzz_foundation.py for the rest of the ≥ 10,000).
"""
from __future__ import annotations

import os
import re
import struct
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from canest.config import load_config
from canest.frame import Frame, FrameBatch
from canest.io.mcap import McapSink
from canest.io.sources import iter_recording
from canest.pipeline import replay

from conftest import ROOT

FULL = os.environ.get("CANEST_FUZZ") == "full"
N = 800 if FULL else 25
_HC = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large]
SETTINGS = settings(max_examples=N, deadline=None, suppress_health_check=_HC)
N_FRAMES = 160


def _messages(n: int = N_FRAMES, seed: int = 7) -> list[can.Message]:
    """Frames of the demo DBC's IDs and some unknown ones, DLC 0-8, standard and extended."""
    rng = np.random.default_rng(seed)
    ids = [0x0B0, 0x130, 0x131, 0x025, 0x110, 0x112, 0x140, 0x1A0, 0x3A0, 0x555, 0x18FF1234]
    out = []
    for k in range(n):
        fid = ids[k % len(ids)]
        dlc = 8 if k % 5 else int(rng.integers(0, 9))
        out.append(can.Message(timestamp=1_700_000_000.0 + 0.004 * k, arbitration_id=fid,
                               is_extended_id=fid > 0x7FF, dlc=dlc,
                               data=bytes(rng.integers(0, 256, dlc, np.uint8)), channel=0))
    return out


MSGS = _messages()
KEYS = [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in MSGS]


def _write(path: Path, msgs=MSGS, **kw) -> bytes:
    with can.Logger(str(path), **kw) as w:
        for m in msgs:
            w.on_message_received(m)
    return path.read_bytes()


class _Good(dict):
    """The good files' bytes (a small repr: hypothesis prints the arguments of a failing case)."""

    def __repr__(self):
        return "<good files>"


class _Cfg:
    def __init__(self, loaded):
        self.loaded = loaded

    def __repr__(self):
        return "<demo-ev config>"


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    out = _Good({s: _write(d / f"g{s}") for s in (".asc", ".csv", ".trc")})
    with can.BLFWriter(str(d / "g.blf"), max_container_size=1024) as w:   # several containers
        for m in MSGS:
            w.on_message_received(m)
    out[".blf"] = (d / "g.blf").read_bytes()
    return out


@pytest.fixture(scope="module")
def demo():
    return _Cfg(load_config(ROOT / "config" / "demo-ev.toml"))


def _frame_lines(suffix: str, text: bytes) -> list[int]:
    """Indices of the lines that carry the frames, in order (python-can writes one per line)."""
    lines = text.split(b"\n")
    if suffix == ".asc":
        pat = re.compile(rb"^\s*\d+\.\d+\s+\d+\s+\w+\s+(Rx|Tx)")
        idx = [i for i, ln in enumerate(lines) if pat.match(ln)]
    elif suffix == ".csv":
        idx = [i for i, ln in enumerate(lines) if i > 0 and ln.strip()]
    else:
        idx = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(b";")]
    assert len(idx) == len(MSGS)
    return idx


def _read(path: Path):
    frames, issues = [], []
    for r in iter_recording(path):
        frames += list(r.batch.frames())
        issues += r.issues
    return frames, issues


def _keys(frames):
    return [(f.arbitration_id, f.is_extended, bytes(f.data)) for f in frames]


def _is_subsequence(small, big) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def _conserved(path: Path, loaded, n_read: int) -> None:
    s = replay(path, loaded.loaded, estimators=[]).summary
    assert s["frames"] == n_read == s["decoded_frames"] + s["invalid_frames"] + s["unknown_id_frames"]


# ---- text formats -----------------------------------------------------------------------------
GARBAGE = st.sampled_from([b"%", b"!", b"#", b"\xff", b"\xc3(", b"\x00"])
_op = st.one_of(
    st.tuples(st.just("garble"), st.integers(0, N_FRAMES - 1), st.integers(0, 200), GARBAGE),
    st.tuples(st.just("cut"), st.integers(0, N_FRAMES - 1), st.integers(1, 200), st.just(b"")),
    st.tuples(st.just("insert"), st.integers(0, N_FRAMES - 1), st.just(0),
              st.one_of(st.binary(max_size=40),
                        st.text("0123456789abcdefxyz ,.;#-=/\t", max_size=40).map(str.encode))),
)


@pytest.mark.parametrize("suffix", [".asc", ".csv", ".trc"])
@SETTINGS
@given(ops=st.lists(_op, max_size=6), cut_at=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_damaged_text_logs_lose_only_the_damaged_lines(suffix, good, demo, tmp_path_factory, ops, cut_at):
    raw = good[suffix]
    lines = raw.split(b"\n")
    where = _frame_lines(suffix, raw)
    damaged: dict[int, str] = {}          # frame index -> what was done to its line
    inserted: dict[int, list[bytes]] = {}
    for kind, k, pos, junk in ops:
        i = where[k]
        if kind == "insert":
            inserted.setdefault(i, []).append(junk.replace(b"\n", b" ").replace(b"\r", b" "))
            continue
        if k in damaged:
            continue
        ln = lines[i]
        if kind == "garble":
            p = pos % len(ln)
            lines[i] = ln[:p] + junk + ln[p + 1:]
        else:
            # keep a non-blank start: a line cut to nothing is a deleted line, which no
            # reader can tell from a line that was never there
            lines[i] = ln[: max(len(ln) - len(ln.lstrip()) + 1, pos % len(ln))]
        damaged[k] = kind
    out, lineno_of = [], {}
    for i, ln in enumerate(lines):
        out += inserted.get(i, [])
        lineno_of[i] = len(out) + 1
        out.append(ln)
    body = b"\n".join(out)
    n_keep = len(MSGS)
    if cut_at is not None:
        body = body[: int(len(body) * cut_at)]
        # frames whose line is complete before the cut (a last line without its newline that
        # holds every field is a frame, as python-can reads it)
        ends = np.cumsum([len(x) + 1 for x in out]) - 1
        n_lines = int(np.searchsorted(ends, len(body), side="right"))
        n_keep = sum(1 for k, i in enumerate(where) if lineno_of[i] <= n_lines)
    p = tmp_path_factory.mktemp("t") / f"bad{suffix}"
    p.write_bytes(body)
    frames, issues = _read(p)
    got = _keys(frames)
    want = [KEYS[k] for k in range(n_keep) if k not in damaged]
    n_ins = sum(len(v) for v in inserted.values())
    # every undamaged frame, before and after the damage, in order; nothing else but what an
    # inserted line may itself say
    assert _is_subsequence(want, got)
    assert len(got) <= len(want) + sum(1 for k in damaged if k < n_keep) + n_ins
    assert all(np.isfinite(f.timestamp) for f in frames)
    extra = [g for g in got if g not in KEYS]
    assert len(extra) <= n_ins                 # a damaged line never turns into a wrong frame
    # each damaged frame line that is gone is reported at its own line
    got_set = set(got)
    reported = {i.line for i in issues}
    for k, kind in damaged.items():
        if k < n_keep and KEYS[k] not in got_set:
            assert lineno_of[where[k]] in reported, (kind, k, [str(i) for i in issues][:5])
    assert all(i.line >= 1 and i.unit == "line" for i in issues), [str(i) for i in issues]
    _conserved(p, demo, len(frames))


def test_text_log_position_is_the_line_number(good, tmp_path):
    lines = good[".asc"].split(b"\n")
    i = _frame_lines(".asc", good[".asc"])[10]
    lines[i] = lines[i].replace(b"Rx", b"Rx\xff")
    p = tmp_path / "x.asc"
    p.write_bytes(b"\n".join(lines))
    frames, issues = _read(p)
    assert len(frames) == len(MSGS) - 1
    assert [i.line for i in issues] == [i + 1] and "UTF-8" in str(issues[0])
    s = replay(p, load_config(ROOT / "config" / "demo-ev.toml"), estimators=[]).summary
    assert s["issues"] == [f"{p}: {issues[0]}"] and str(p) in s["issues"][0] and f"line {i + 1}" in s["issues"][0]


# ---- BLF ------------------------------------------------------------------------------------
def _blf_containers(raw: bytes) -> list[tuple[int, int]]:
    hs = struct.unpack_from("<L", raw, 4)[0]
    pos, out = hs, []
    while pos + 16 <= len(raw):
        _sig, _h, _v, size, _t = struct.unpack_from("<4sHHLL", raw, pos)
        out.append((pos, pos + size))
        pos += size + size % 4
    return out


def _blf_frames_per_container(raw: bytes, tmp: Path) -> list[int]:
    """How many frames each container holds (read the good file container by container)."""
    conts = _blf_containers(raw)
    counts, seen = [], 0
    for _a, z in conts:
        q = tmp / "prefix.blf"
        q.write_bytes(raw[:z])
        n = len(list(can.BLFReader(str(q))))
        counts.append(n - seen)
        seen = n
    return counts


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), nflip=st.integers(1, 8), mode=st.integers(0, 2))
def test_damaged_blf_reads_every_intact_container(good, demo, tmp_path_factory, seed, nflip, mode):
    raw = good[".blf"]
    d = tmp_path_factory.mktemp("b")
    conts = _blf_containers(raw)
    assert len(conts) >= 4
    rng = np.random.default_rng(seed)
    b = bytearray(raw)
    hs = conts[0][0]
    if mode == 0:                               # cut off
        cut = int(rng.integers(hs, len(raw)))
        b = b[:cut]
        first_bad = cut
    else:                                       # flipped bytes (past the file header) / a zeroed run
        offs = sorted(int(x) for x in rng.integers(hs, len(raw), nflip))
        for o in offs:
            if mode == 1:
                b[o] ^= int(rng.integers(1, 256))
            else:
                b[o:o + 16] = bytes(len(b[o:o + 16]))
        first_bad = offs[0]
    p = d / "bad.blf"
    p.write_bytes(bytes(b))
    frames, issues = _read(p)
    got = _keys(frames)
    assert _is_subsequence(got, KEYS)          # never a frame that was not written, order kept
    counts = _blf_frames_per_container(raw, d)
    intact = sum(c for (a, z), c in zip(conts, counts) if z + 4 <= first_bad)
    assert got[:intact] == KEYS[:intact]       # every frame before the damage
    if len(got) < len(KEYS):
        assert issues, "frames went missing without an issue"
    assert all(i.unit in ("byte", "line") for i in issues)
    for i in issues:
        if i.unit == "byte":
            assert 0 <= i.line <= len(b)
    _conserved(p, demo, len(frames))


def test_truncated_blf_says_so_with_the_offset(good, tmp_path):
    raw = good[".blf"]
    p = tmp_path / "cut.blf"
    p.write_bytes(raw[: len(raw) // 2])
    frames, issues = _read(p)
    assert 0 < len(frames) < len(MSGS) and _keys(frames) == KEYS[: len(frames)]
    assert any("truncated" in str(i) and f"byte {len(raw) // 2}" in str(i) for i in issues)


# ---- MCAP with other topics (the simulator's truth) ----------------------------------------
def _mcap_with_truth(path: Path) -> None:
    frames = [Frame(m.timestamp, "can0", m.arbitration_id, m.is_extended_id, False, bytes(m.data)) for m in MSGS]
    with McapSink(path, chunk_size=1024) as s:
        for a in range(0, len(frames), 20):
            s.write_frames(FrameBatch.from_frames(frames[a:a + 20]))
            s.write_message("/truth", "canest.SimTruth", frames[a].timestamp,
                            {"t": frames[a].timestamp, "v_x": 1.0 * a},
                            schema_json={"type": "object"})


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), nflip=st.integers(1, 20), mode=st.integers(0, 2))
def test_damaged_mcap_with_truth_topic(demo, tmp_path_factory, seed, nflip, mode):
    d = tmp_path_factory.mktemp("m")
    _mcap_with_truth(d / "g.mcap")
    raw = bytearray((d / "g.mcap").read_bytes())
    rng = np.random.default_rng(seed)
    if mode == 0:
        raw = raw[: int(len(raw) * rng.uniform(0.02, 0.99))]
    else:
        for _ in range(nflip):
            raw[int(rng.integers(8, len(raw)))] ^= int(rng.integers(1, 256))
    p = d / "bad.mcap"
    p.write_bytes(bytes(raw))
    frames, issues = _read(p)
    got = _keys(frames)
    assert got == KEYS[: len(got)]             # a prefix of what was written, never garbage
    if len(got) < len(KEYS):
        assert issues
    for i in issues:
        assert re.search(r"byte \d+|message \d+|frames\)", str(i)), str(i)
    _conserved(p, demo, len(frames))


# ---- nothing lost, on every input format ----------------------------------------------------
FORMATS = [".log", ".log.gz", ".asc", ".asc.gz", ".csv", ".trc", ".blf", ".db", ".mcap"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_replay_conserves_frames_on_every_format(suffix, demo, tmp_path):
    """frames read = decoded + invalid + unknown ID, with known, unknown and invalid frames
    (a wrong DLC for a known message) — written through canest's log writer."""
    from canest.frame import Frame, FrameBatch
    from canest.io.writers import write_log

    p = tmp_path / f"x{suffix}"
    write_log(p, FrameBatch.from_frames([Frame.from_can_message(m, "can0") for m in MSGS]))
    frames, issues = _read(p)
    assert not issues and len(frames) == len(MSGS) and _keys(frames) == KEYS
    s = replay(p, demo.loaded, estimators=[]).summary
    assert s["frames"] == len(MSGS) == s["decoded_frames"] + s["invalid_frames"] + s["unknown_id_frames"]
    assert s["unknown_id_frames"] == sum(1 for m in MSGS if m.arbitration_id in (0x555, 0x18FF1234))
    assert s["invalid_frames"] > 0             # random payloads fail counters/checksums/DLC
