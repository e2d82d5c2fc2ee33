"""The pipeline: source → decode → signal bus → estimators (on ticks) → sinks.

- :func:`replay` runs a recording through the batched path, chunk by chunk: columnar decode of
  large chunks, the role samples and frame times of each chunk to a
  :class:`~canest.stream.StreamTicker` (the tick grid and sample-and-hold built incrementally, the
  estimator state carried across chunks), and the estimators stepped on the ticks each chunk makes
  final; memory does not grow with the recording.
- :class:`LivePipeline` is the per-frame path used by ``canest monitor``, ``canest run`` and
  ``canest replay --realtime``: each frame is decoded and published as it comes, and ticks fire as
  frame time passes.

Ticks are at ``t0 + k/tick_hz`` from the first frame; after a gap in the frames longer than
``gap_s`` (or time going backwards: a logger clock reset) the tick grid restarts at the next frame.
Both paths use the same grid rule and the same estimator code. Replay sorts frames that are out of
order by less than its margin (:data:`canest.stream.DEFAULT_MARGIN_S`, e.g. across buses) into
time order first; the live path takes them as they come.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np

from .config import LoadedConfig
from .decode import Decoder
from .estimators.base import DEFAULT_TICK_HZ, Estimator, TickInputs
from .estimators.blocks import write_block
from .estimators.chain import EstimatorChain, default_estimators
from .frame import Frame
from .io.channels import ChannelCounts
from .kernels.jit import AUTO_TICKS, use_compiled, use_python
from .signals import SignalBus

log = logging.getLogger(__name__)

DEFAULT_GAP_S = 1.0
REPLAY_BATCH = 262_144   # frames per batched decode in replay
BLOCK_TICKS = 512        # ticks per EstimatorChain.step_block (the block's estimates held)


def tick_grid(frame_times: np.ndarray, tick_hz: float, gap_s: float = DEFAULT_GAP_S) -> np.ndarray:
    """Tick times over sorted frame times, restarting after gaps (same rule as the live path)."""
    if len(frame_times) == 0:
        return np.zeros(0)
    dt = 1.0 / tick_hz
    t = np.asarray(frame_times)
    br = np.flatnonzero(np.diff(t) > gap_s) + 1
    starts = np.concatenate(([0], br))
    ends = np.concatenate((br, [len(t)])) - 1
    parts = []
    for a, b in zip(starts, ends):
        t0, t1 = t[a], t[b]
        k = int(math.floor((t1 - t0) / dt + 1e-9))
        parts.append(t0 + dt * np.arange(k + 1))
    return np.concatenate(parts)


@dataclass
class ReplayResult:
    summary: dict
    issues: list = field(default_factory=list)


@dataclass
class _Tally:
    """What the decode pass counted beyond the decoder's own stats."""

    issues: list = field(default_factory=list)
    decode_errors: int = 0
    remote: int = 0
    errors: int = 0
    max_issues: int = 200
    frames: int = 0                          # data frames seen (decoded or not)
    t_raw: tuple = (math.inf, -math.inf)     # time range of every data frame
    counts: ChannelCounts = field(default_factory=ChannelCounts)   # per recording channel


def replay(input_path, loaded: LoadedConfig, out_mcap=None, summary_path=None,
           estimators: Optional[list[Estimator]] = None, tick_hz: float = DEFAULT_TICK_HZ,
           progress: Optional[Callable[[int, Optional[int]], None]] = None, strict: bool = False,
           write_signals: bool = True, max_issues: int = 200,
           chunk_frames: Optional[int] = None, sink=None) -> ReplayResult:
    """Replay a recording through decode → bus → estimators → sinks (the batched path), chunk
    by chunk: see :mod:`canest.stream` for what is kept between chunks and the frontier rule.

    ``chunk_frames``: at most this many frames per chunk (default: the source's batches of at
    least ``REPLAY_BATCH`` frames); the outputs do not depend on it. ``sink``: instead of an MCAP
    file, any object with :class:`~canest.io.mcap.McapSink`'s write methods (the tables of
    :func:`canest.api.replay`); closed at the end."""
    path = Path(input_path)
    decoder = Decoder.from_config(loaded)
    chain = EstimatorChain(default_estimators(loaded) if estimators is None else estimators)
    run = _StreamRun(loaded, decoder, chain, tick_hz)
    if out_mcap is not None and sink is not None:
        raise ValueError("give out_mcap or sink, not both")
    if out_mcap is not None:
        from .io.mcap import McapSink
        from .io.mcap_writers import fast_writer
        sink = McapSink(out_mcap, writer=fast_writer())   # a file written start to finish
    run.sink = sink
    tally = _Tally(max_issues=max_issues)
    t_wall = time.monotonic()
    try:
        _decode_recording(path, run, tally, progress=progress, strict=strict,
                          write_signals=write_signals, chunk=chunk_frames)
        run.tick(run.ticker.finish_block() if run.ticker else None)
    finally:
        if run.sink is not None:
            run.sink.close()
    est_summary = _estimates_summary(chain)
    summary = _replay_summary(path, loaded, decoder, run, chain, tally, est_summary,
                              time.monotonic() - t_wall)
    if summary_path is not None:
        write_json(summary_path, summary)
    return ReplayResult(summary, tally.issues)


class _StreamRun:
    """One streaming replay's state: role counts, the ticker (none without estimators), the chain
    and the sink."""

    def __init__(self, loaded: LoadedConfig, decoder: Decoder, chain: EstimatorChain, tick_hz: float):
        from .signals import bindings_by_message, role_timeouts
        from .stream import StreamTicker

        self.loaded, self.decoder, self.chain, self.sink = loaded, decoder, chain, None
        self.by_message = bindings_by_message(loaded)
        self.wheel_radius = loaded.vehicle.wheel_radius_m
        self.counts = {r: {"samples": 0, "valid": 0} for r in loaded.roles}
        self.t_min, self.t_max = math.inf, -math.inf
        self.ticker = None
        use_python()     # every replay the same: Python, compiled from its AUTO_TICKS-th tick
        if chain.estimators:
            roles = [r for r in chain.roles if r in loaded.roles]
            self.ticker = StreamTicker(roles, role_timeouts(loaded, decoder), tick_hz, DEFAULT_GAP_S)

    def add(self, timestamps: np.ndarray, cols) -> None:
        """One chunk's frame times and decoded columns."""
        from .signals import role_columns

        if self.ticker is not None:
            self.ticker.add_frames(timestamps)
        for c in cols:
            if len(c):
                self.t_min = min(self.t_min, float(c.timestamp.min()))
                self.t_max = max(self.t_max, float(c.timestamp.max()))
            for role, t, v, ok in role_columns(self.by_message, c, self.wheel_radius):
                self.counts[role]["samples"] += int(len(t))
                self.counts[role]["valid"] += int(ok.sum())
                if self.ticker is not None:
                    self.ticker.add_samples(role, t, v, ok)

    def tick(self, block) -> None:
        """Step the chain on a block of ticks (None: none) in parts of BLOCK_TICKS, the estimates
        to the sink; kernels compiled from the AUTO_TICKS-th tick (:mod:`canest.kernels.jit`)."""
        chain = self.chain
        while block is not None and len(block):
            if chain.steps == AUTO_TICKS:
                use_compiled()
            k = AUTO_TICKS - chain.steps
            block, rest = block.split(k if 0 < k < BLOCK_TICKS else BLOCK_TICKS)
            write_block(self.sink, block.t, chain.step_block(block))
            block = rest


def _pieces(b, chunk: Optional[int]):
    if chunk is None or len(b) <= chunk:
        yield b
        return
    for i in range(0, len(b), chunk):
        yield b.take(slice(i, i + chunk))


def _decode_recording(path: Path, run: _StreamRun, tally: _Tally, *, progress, strict: bool,
                      write_signals: bool, chunk: Optional[int]) -> None:
    """Decode the recording in large batches, each ticked as far as its frames make final (and
    written to the sink), counting remote/error frames and the source's issues."""
    from .errors import InputError
    from .io.sources import iter_recording

    for res in iter_recording(path, progress=(lambda b: progress(b, None)) if progress else None,
                              min_batch=chunk or REPLAY_BATCH):
        b = res.batch
        tally.remote += res.remote_frames
        tally.errors += res.error_frames
        tally.counts.add_result(res)
        for piece in _pieces(b, chunk):
            _chunk(path, piece, run, tally, write_signals)
        for iss in res.issues:
            tally.decode_errors += 1
            if len(tally.issues) < tally.max_issues:
                tally.issues.append(f"{path}: {iss}")
            if run.sink is not None:
                t_iss = iss.t if iss.t is not None else (float(b.timestamp[-1]) if len(b) else 0.0)
                run.sink.log(float(t_iss), "error", f"{path}: {iss}",
                             name="source", file=str(path), line=iss.line)
            if strict:
                raise InputError(f"{path}: {iss}")
        if progress:
            progress(-1, run.decoder.stats.frames)


def _chunk(path: Path, b, run: _StreamRun, tally: _Tally, write_signals: bool) -> None:
    """One chunk, decoded and ticked; cut where time goes backwards by more than the margin
    (there the ticker restarts: a new time line, reported)."""
    while run.ticker is not None and len(b):
        cut = run.ticker.late_index(b.timestamp)
        if cut is None:
            break
        if cut:
            _decode_chunk(b.take(slice(0, cut)), run, tally, write_signals)
        t_new = float(b.timestamp[cut])
        msg = f"time backwards: {run.ticker.newest:.6f} -> {t_new:.6f}; tick grid restarted"
        if len(tally.issues) < tally.max_issues:
            tally.issues.append(f"{path}: {msg}")
        if run.sink is not None:
            run.sink.log(t_new, "warning", msg, name="pipeline")
        run.tick(run.ticker.restart_block())
        b = b.take(slice(cut, None))
    if len(b):
        _decode_chunk(b, run, tally, write_signals)


def _decode_chunk(b, run: _StreamRun, tally: _Tally, write_signals: bool) -> None:
    cols = run.decoder.decode_batch(b)
    if run.sink is not None and tally.frames == 0:   # the file's role mapping, at its first frame
        run.sink.write_roles(float(b.timestamp[0]), run.loaded.roles,
                             wheel_radius_m=run.wheel_radius)
    tally.frames += len(b)
    tally.t_raw = (min(tally.t_raw[0], float(b.timestamp.min())),
                   max(tally.t_raw[1], float(b.timestamp.max())))
    run.add(b.timestamp, cols)
    for c in cols:
        tally.counts.add_decoded(c.channel, int(c.valid.sum()))
    if run.sink is not None:
        _write_batch(run.sink, b, cols, write_signals)
    if run.ticker is not None:
        run.tick(run.ticker.advance_block())


def _write_batch(sink, b, cols, write_signals: bool) -> None:
    """Raw frames, decoded signals (or only the GNSS fixes) and a warning per invalid frame (20
    per message and batch)."""
    from .decode.decoder import REASONS

    sink.write_frames(b)
    sink.write_location_fixes(cols)
    if write_signals:
        for c in cols:
            sink.write_decoded(c)
    for c in cols:
        bad = np.flatnonzero(~c.valid)
        for i in bad[:20]:
            sink.log(float(c.timestamp[i]), "warning",
                     f"invalid frame {c.channel}:{c.message.name} ({REASONS[int(c.reason[i])]})",
                     name="decode")


def _estimates_summary(chain: EstimatorChain) -> dict:
    """The summary's ``estimates``."""
    if not chain.estimators:
        return {}
    est_summary = chain.summary()
    if chain.failures:
        est_summary["_failures"] = dict(chain.failures)
    return est_summary


def _replay_summary(path: Path, loaded: LoadedConfig, decoder: Decoder, run: _StreamRun,
                    chain: EstimatorChain, tally: _Tally, est_summary: dict, wall_s: float) -> dict:
    """The replay summary (the contract other tools read)."""
    st = decoder.stats
    t0, t1 = run.t_min, run.t_max
    if tally.frames and not math.isfinite(t0):  # frames but none decoded: time range from raw frames
        t0, t1 = tally.t_raw
    duration = (t1 - t0) if math.isfinite(t0) else 0.0
    summary = {
        "input": str(path),
        "config": str(loaded.path) if loaded.path else None,
        "frames": st.frames,
        "decoded_frames": st.decoded,
        "invalid_frames": st.invalid,
        "unknown_id_frames": st.unknown,
        "remote_frames": tally.remote,
        "error_frames": tally.errors,
        "decode_errors": tally.decode_errors,
        "duration_s": duration,
        "t_start": t0 if math.isfinite(t0) else None,
        "t_end": t1 if math.isfinite(t1) else None,
        "invalid_by_reason": st.by_reason,
        "invalid_by_message": st.by_message,
        "unknown_ids": dict(sorted(st.unknown_ids.items())),
        "checksum_unchecked": sorted(st.checksum_unchecked),
        "roles": run.counts,
        "issues": tally.issues,
        "estimates": est_summary,
        "ticks": chain.steps,
        "wall_time_s": wall_s,
    }
    summary.update(tally.counts.summary_fields(st, loaded, path))
    return summary


def write_json(path, obj) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")
    tmp.replace(p)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, set):
        return sorted(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


class LivePipeline:
    """The per-frame path: decode, publish, tick the estimators as frame time passes, write sinks."""

    def __init__(self, loaded: LoadedConfig, sink=None, estimators: Optional[list[Estimator]] = None,
                 tick_hz: float = DEFAULT_TICK_HZ, gap_s: float = DEFAULT_GAP_S, write_signals: bool = True,
                 live=None):
        """``sink`` gets the decoded signals as ``write_signals`` says, or, when it
        ``takes_decoded`` (the daemon's :class:`~canest.daemon.writer.ProcessSink`), every frame
        with its decode result (``write_frame_decoded``: it chooses what to log); ``live`` (the
        live Foxglove view, :class:`~canest.io.foxglove_live.FoxgloveSink`), when given, gets
        everything the sink would with the signals."""
        self.loaded = loaded
        self.decoder = Decoder.from_config(loaded)
        self.bus = SignalBus(loaded, self.decoder)
        self.chain = EstimatorChain(default_estimators(loaded) if estimators is None else estimators)
        self.roles = [r for r in self.chain.roles if r in loaded.roles]
        self.sink = sink
        self.live = live
        self._outs = [(o, None if getattr(o, "takes_decoded", False) else sig)
                      for o, sig in ((sink, write_signals), (live, True)) if o is not None]
        self.dt = 1.0 / tick_hz
        self.gap_s = gap_s
        self._t0: Optional[float] = None
        self._k = 0
        self._last_t: Optional[float] = None
        self.write_signals = write_signals
        # without the signals, the GNSS messages still reach the sink (its /gps fixes)
        self._gps_messages = frozenset(b.message for r, b in loaded.roles.items() if r.startswith("gps_"))
        self.on_estimates: list[Callable[[float, list], None]] = []
        # called as (T, inputs, estimates) after each tick: what the estimators saw and made
        self.on_tick: list[Callable[[float, TickInputs, list], None]] = []
        # None: ticks run inline; else called as (T, inputs, t_frame) and the tick runs elsewhere
        # (:class:`TickWorker`): the inputs are still sampled here, at the tick time
        self.tick_sink: Optional[Callable[[float, TickInputs, float], None]] = None
        # with a tick_sink: False means the tick would only be skipped (do not sample its inputs)
        self.tick_ready: Optional[Callable[[], bool]] = None

    def _next_tick(self) -> float:
        return self._t0 + self._k * self.dt

    def _run_ticks(self, now: float, inclusive: bool) -> None:
        if self._t0 is None or not self.chain.estimators:
            return
        while True:
            T = self._next_tick()
            if T > now or (T == now and not inclusive):
                break
            if self.tick_sink is not None:
                if self.tick_ready is None or self.tick_ready():
                    self.tick_sink(T, self.bus.tick_inputs(T, self.roles), now)
            else:
                self.step(T, self.bus.tick_inputs(T, self.roles))
            self._k += 1

    def step(self, T: float, u: TickInputs) -> list:
        """One estimator tick on sampled inputs: the chain, the sink, the ``on_estimates`` and
        ``on_tick`` callbacks."""
        outs = self.chain.step(T, u)
        for sink, _sig in self._outs:
            for name, ests in outs:
                if ests:
                    sink.write_estimates(T, name, ests)
        for cb in self.on_estimates:
            cb(T, outs)
        for cb in self.on_tick:
            cb(T, u, outs)
        return outs

    def process(self, frame: Frame):
        t = frame.timestamp
        if self._t0 is None or (self._last_t is not None and (t - self._last_t > self.gap_s or t < self._last_t)):
            if self._t0 is not None:
                kind = "backwards" if t < self._last_t else "gap"
                for sink, _sig in self._outs:
                    sink.log(t, "warning", f"time {kind}: {self._last_t:.6f} -> {t:.6f}; tick grid restarted",
                             name="pipeline")
            if self._t0 is not None and t > self._last_t:
                self._run_ticks(self._last_t, inclusive=True)
            self._t0, self._k = t, 0
        else:
            self._run_ticks(t, inclusive=False)
        self._last_t = t
        df = self.decoder.decode_frame(frame)
        if df is not None:
            self.bus.publish_decoded(df)
        self._run_ticks(t, inclusive=True)
        for sink, signals in self._outs:
            if signals is None:
                sink.write_frame_decoded(frame, df)
                continue
            sink.write_frame(frame)
            if df is not None and not signals and df.message.name in self._gps_messages:
                sink.write_decoded_frame(df, signals=False)
            elif df is not None and signals:
                sink.write_decoded_frame(df)
                if not df.valid:
                    from .decode.decoder import REASONS
                    sink.log(t, "warning", f"invalid frame {df.channel}:{df.message.name} "
                             f"({REASONS[df.reason]})", name="decode")
        return df


class TickWorker:
    """Runs a :class:`LivePipeline`'s estimator ticks on their own thread, so that a slow tick
    (the chain's p99 is several ms) never holds up the frames behind it.

    The frame thread still samples each tick's inputs at the tick time (``bus.tick_inputs``), so
    the estimators see exactly the inputs of the inline path; the worker steps the chain on them
    in tick order and calls the sink and the ``on_estimates`` callbacks (the gateway).

    When the chain falls behind (more than ``max_backlog`` ticks waiting: a CPU too slow for the
    tick rate), the worker steps the newest waiting tick and skips the older ones, counted in
    :attr:`skipped`; the estimators then see a longer step (they use the tick times), and the
    estimates stay at most about a tick behind instead of falling ever further back.

    Other threads must not touch the estimators while the worker runs: :meth:`call` runs a
    function on the worker between two ticks (e.g. saving learned parameters). ``t_frame`` of the
    tick being stepped is the receive time of the frame that made it due (frame → CAN latency).
    """

    def __init__(self, pipe: LivePipeline, max_backlog: int = 2):
        import queue
        import threading
        self.pipe = pipe
        self.max_backlog = max_backlog
        self._skipped_late = 0      # written by the worker only
        self._skipped_early = 0     # written by the frame thread only
        self.t_frame: Optional[float] = None
        self._q: "queue.SimpleQueue" = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="canest-ticks", daemon=True)
        pipe.tick_sink = self.submit
        pipe.tick_ready = self.ready

    @property
    def skipped(self) -> int:
        """Ticks not stepped because the chain was behind."""
        return self._skipped_late + self._skipped_early

    def ready(self) -> bool:
        """Whether a new tick will be stepped: with more than twice ``max_backlog`` waiting it
        would only be skipped, so the frame thread skips it (counted) without sampling its inputs."""
        if self._q.qsize() > 2 * self.max_backlog:
            self._skipped_early += 1   # only the frame thread writes this one
            return False
        return True

    def start(self) -> "TickWorker":
        self._thread.start()
        return self

    def submit(self, T: float, u: TickInputs, t_frame: float) -> None:
        self._q.put((T, u, t_frame))

    def call(self, fn: Callable[[], object]) -> None:
        """Run ``fn()`` on the worker thread, after the ticks already queued."""
        self._q.put(fn)

    @property
    def backlog(self) -> int:
        return self._q.qsize()

    def _run(self) -> None:
        import queue
        q = self._q
        step = self.pipe.step
        stopping = False
        while not stopping:
            item = q.get()
            if item is None:
                return
            if callable(item):
                try:
                    item()
                except Exception:
                    log.exception("call on the tick thread failed")
                continue
            while q.qsize() > self.max_backlog:  # behind: the newest tick, the older ones skipped
                try:
                    nxt = q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    stopping = True
                    break
                if callable(nxt):
                    try:
                        nxt()
                    except Exception:
                        log.exception("call on the tick thread failed")
                    continue
                item = nxt
                self._skipped_late += 1
            T, u, t_frame = item
            self.t_frame = t_frame
            try:
                step(T, u)
            except Exception:  # the chain counts estimator failures; this is a sink/callback bug
                log.exception("estimator tick at t=%.3f failed", T)

    def stop(self, timeout: float = 0.5) -> None:
        """Step the ticks already queued (within ``timeout``), then stop; later ticks run inline."""
        if self.pipe.tick_sink == self.submit:
            self.pipe.tick_sink = None
            self.pipe.tick_ready = None
        self._q.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout)


def replay_realtime(input_path, loaded: LoadedConfig, out_mcap=None, summary_path=None,
                    estimators: Optional[list[Estimator]] = None, tick_hz: float = DEFAULT_TICK_HZ,
                    speed: float = 1.0, write_signals: bool = True) -> ReplayResult:
    """Replay through the per-frame (live) path, paced at the recording's speed (``speed`` × real time)."""
    from .io.sources import iter_recording

    chan_counts = ChannelCounts()
    path = Path(input_path)
    sink = None
    if out_mcap is not None:
        from .io.mcap import McapSink
        from .io.mcap_writers import fast_writer
        sink = McapSink(out_mcap, writer=fast_writer())
    pipe = LivePipeline(loaded, sink=sink, estimators=estimators, tick_hz=tick_hz, write_signals=write_signals)
    issues: list[str] = []
    remote = errors = 0
    t_first = None
    wall0 = time.monotonic()
    t_min, t_max = math.inf, -math.inf
    try:
        for res in iter_recording(path):
            remote += res.remote_frames
            errors += res.error_frames
            chan_counts.add_result(res)
            for fr in res.batch.frames():
                if t_first is None:
                    t_first = fr.timestamp
                    if sink is not None:   # the file's role mapping, at its first frame
                        sink.write_roles(fr.timestamp, loaded.roles,
                                         wheel_radius_m=loaded.vehicle.wheel_radius_m)
                delay = (fr.timestamp - t_first) / speed - (time.monotonic() - wall0)
                if delay > 0:
                    time.sleep(min(delay, 1.0))
                df = pipe.process(fr)
                if df is not None and df.valid:
                    chan_counts.add_decoded(df.channel)
                t_min, t_max = min(t_min, fr.timestamp), max(t_max, fr.timestamp)
            for iss in res.issues:
                issues.append(f"{path}: {iss}")
                if sink is not None:
                    t_iss = iss.t if iss.t is not None else (t_max if math.isfinite(t_max) else 0.0)
                    sink.log(t_iss, "error", f"{path}: {iss}", name="source")
    finally:
        if sink is not None:
            sink.close()
    st = pipe.decoder.stats
    counts = {r: {"samples": pipe.bus.samples[r], "valid": pipe.bus.valid_samples[r]} for r in loaded.roles}
    summary = {
        "input": str(path), "config": str(loaded.path) if loaded.path else None,
        "frames": st.frames, "decoded_frames": st.decoded, "invalid_frames": st.invalid,
        "unknown_id_frames": st.unknown, "remote_frames": remote, "error_frames": errors,
        "decode_errors": len(issues), "duration_s": (t_max - t_min) if math.isfinite(t_min) else 0.0,
        "t_start": t_min if math.isfinite(t_min) else None, "t_end": t_max if math.isfinite(t_max) else None,
        "invalid_by_reason": st.by_reason, "invalid_by_message": st.by_message,
        "unknown_ids": dict(sorted(st.unknown_ids.items())), "checksum_unchecked": sorted(st.checksum_unchecked),
        "roles": counts, "issues": issues, "estimates": pipe.chain.summary(), "ticks": pipe.chain.steps,
        "wall_time_s": time.monotonic() - wall0, "realtime": True,
    }
    summary.update(chan_counts.summary_fields(st, loaded, path))
    if summary_path is not None:
        write_json(summary_path, summary)
    return ReplayResult(summary, issues)
