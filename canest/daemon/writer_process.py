"""The MCAP writer process of the daemon's log (:class:`~canest.logwriter.ProcessSink` forks it).

It gets the daemon's records in pickled shipments over a pipe: frames with what the daemon's frame
path decoded of them, written as ``/can/frame_batches`` and ``/signals/<MESSAGE>`` (frames given
without it are decoded here, in batches), estimates and log events. A write that
fails (a full disk) does not end it: see :class:`WriterLoop`. What the daemon needs to know (records
handled, the writer's state after a failed write, records lost) is in shared memory
(:class:`WriterShared`).
"""
from __future__ import annotations

import gc
import itertools
import logging
import os
import pickle
import shutil
import signal
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import numpy as np

from ..decode.decoder import DecodedFrame
from ..frame import Frame, FrameBatch
from ..io.mcap import McapSink

log = logging.getLogger("canest.daemon")

SMALL_BATCH = 200              # the writer decodes smaller shipments frame by frame
WRITER_NICE = 5                # os.nice of the MCAP writer process: on a CPU too busy for both
                               # (the VM: writer 33 %, daemon 47 % of its vCPU at 100 frames/s, both
                               # behind) the frame path and the estimators come first, the log
                               # falls behind into its bounded queue and drops there, counted
                               # (with 0, the kernel dropped 22 % of the frames before the daemon
                               # read them: 10-min VM soak)
WRITING, FULL, SPACE_BACK = 0, 1, 2   # the writer's state (a failed write: see WriterLoop)
RESUME_FREE_MB = 4.0           # after a failed write, logging resumes with this much free space
                               # (a few chunks of 512 KiB, and room for status.json)
SPACE_CHECK_S = 0.5            # how often the writer checks the free space meanwhile


class WriterShared:
    """What the writer process tells the daemon, in shared memory (forked with it)."""

    def __init__(self):
        from multiprocessing.sharedctypes import RawValue
        self.written = RawValue("q", 0)     # records the writer has handled
        self.state = RawValue("i", WRITING)
        self.errno = RawValue("i", 0)       # of the write that failed
        self.since = RawValue("d", 0.0)     # wall time of that failure
        self.lost = RawValue("q", 0)        # records dropped after a failed write
        self.cut = RawValue("q", 0)         # MCAP messages cut from files after a failed write
        self.switches = RawValue("q", 0)    # file switches the writer has made


@dataclass(frozen=True)
class WriterFiles:
    """What every file the writer opens starts with, and what it decodes: ``roles`` (the config's
    role bindings) give each file its ``/roles`` message and the ``/gps`` fixes; ``signals=False``
    decodes only the frames of the GNSS messages (for those fixes); ``wheel_radius_m`` goes into
    ``/roles`` with them."""
    roles: Optional[dict] = None
    signals: bool = True
    wheel_radius_m: Optional[float] = None


class WriterLoop:
    """The writer process's loop (see :class:`ProcessSink`).

    A write that fails (ENOSPC: the disk is full; any ``OSError``) does not end it: the file is
    cut back to its last complete record and closed unfinished (:meth:`McapSink.abandon`;
    ``canest recover`` makes it a valid MCAP), and records are dropped, counted in
    ``shared.lost``, while ``shared.state`` says ``FULL``. Every :data:`SPACE_CHECK_S` the writer
    checks the free space; at :data:`RESUME_FREE_MB` it says ``SPACE_BACK``, the daemon's rotator
    names a new file (:meth:`LogRotator.due` → ``"disk space back"``), and logging resumes there."""

    def __init__(self, rx, path: Path, flush_interval_s: float, decoder, back, shared: WriterShared,
                 files: WriterFiles = WriterFiles()):
        from ..decode.decoder import REASONS
        from ..io.gps import LocationFixes

        self.rx, self.back, self.shared = rx, back, shared
        self.flush_interval_s = flush_interval_s
        self.decoder = decoder
        self.files = files
        fixes = LocationFixes.from_roles(files.roles)
        # without the signals: only the GNSS messages' frames are decoded, by (id, extended)
        self.gps_keys = None if files.signals or decoder is None else frozenset(
            m.key for m in decoder.all_messages() if fixes is not None and m.name in fixes.messages)
        self.reasons = REASONS
        self.messages = {m.name: m for m in decoder.all_messages()} if decoder is not None else {}
        self.hurry: list = []   # SIGUSR1 (the daemon's shutdown deadline): skip frames and estimates
        self.unwritten = 0
        self.frames: list = []
        self.sink: Optional[McapSink] = None
        self.failed_path: Optional[Path] = None
        self._space_checked = 0.0
        self._open(path)

    # ---- files ---------------------------------------------------------------------------------
    def _open(self, path: Path) -> bool:
        try:
            self.sink = McapSink(path, flush_interval_s=self.flush_interval_s, message_index=False)
            if self.files.roles is not None:
                self.sink.write_roles(time.time(), self.files.roles, self.files.wheel_radius_m)
            return True
        except OSError as e:
            self.sink = None
            self._failed(e, path)
            return False

    def _failed(self, e: OSError, path: Path) -> None:
        """A write failed: cut the file back to complete records, drop until there is space."""
        sh = self.shared
        if self.sink is not None:
            sh.cut.value += self.sink.abandon()
            self.sink = None
        sh.lost.value += len(self.frames)
        self.frames.clear()
        if sh.state.value == WRITING:
            sh.errno.value = e.errno or 0
            sh.since.value = time.time()
            log.error("MCAP writer: writing %s failed (%s); dropping records until %.0f MB are free",
                      path.name, e.strerror or e, RESUME_FREE_MB)
        sh.state.value = FULL
        self.failed_path = path
        self._space_checked = time.monotonic()

    def check_space(self) -> None:
        if self.shared.state.value != FULL or time.monotonic() - self._space_checked < SPACE_CHECK_S:
            return
        self._space_checked = time.monotonic()
        try:
            free = shutil.disk_usage(self.failed_path.parent).free
        except OSError:
            return
        if free >= RESUME_FREE_MB * 1e6:
            self.shared.state.value = SPACE_BACK  # the daemon names the next file

    def _guard(self, fn, *a) -> None:
        """Run one write on the current file; a failed write switches to dropping."""
        if self.sink is None:
            self.shared.lost.value += 1
            return
        try:
            fn(*a)
        except OSError as e:
            self._failed(e, self.sink.path)

    def switch(self, path: str, reason: str, old: str) -> None:
        sh = self.shared
        was = sh.state.value
        if self.sink is not None:
            self._log("info", f"log rotated ({reason})")
            self.close()
        sh.switches.value += 1
        if not self._open(Path(path)):
            return
        if was != WRITING:
            sh.state.value = WRITING
            msg = (f"logging resumed after a failed write ({os.strerror(sh.errno.value)}) at "
                   f"{utc_hms(sh.since.value)}: {sh.lost.value} records dropped, {sh.cut.value} "
                   f"messages cut from the end of the file in all; "
                   f"{self.failed_path.name if self.failed_path else '-'} ends at its last complete "
                   f"record (canest recover makes it a valid MCAP)")
            log.warning("MCAP writer: %s", msg)
            self._log("warning", msg)
        self._log("info", f"continues {old} (rotated: {reason})")

    def _log(self, level: str, msg: str) -> None:
        if self.sink is not None:
            self._guard(self.sink.log, time.time(), level, msg, "daemon")

    def close(self) -> None:
        if self.sink is None:
            return
        try:
            self.sink.close()
        except OSError as e:
            self._failed(e, self.sink.path)
        self.sink = None

    # ---- records -------------------------------------------------------------------------------
    def _write_frames(self) -> None:
        if self.sink is None:
            self.shared.lost.value += len(self.frames)
            self.frames.clear()
        elif self.frames:
            self._guard(self.write_frames)

    def write_frames(self) -> None:
        """The frames of a shipment: runs of frames the daemon decoded (7-tuples: the frame's
        fields and its decode result) are written as they are; frames alone are decoded here."""
        frames = self.frames
        if all(len(f) == 7 for f in frames):
            self.write_decoded_frames(frames)
        else:
            for given, run in itertools.groupby(frames, key=lambda f: len(f) == 7):
                self.frames = list(run)
                self.write_decoded_frames(self.frames) if given else self.decode_and_write()
            self.frames = frames
        frames.clear()

    def write_decoded_frames(self, recs: list) -> None:
        """Frames with the daemon's decode results: ``/can/frame_batches``, ``/signals``, the
        invalid-frame warnings and ``/gps`` from those results (nothing is decoded again)."""
        sink, messages, signals = self.sink, self.messages, self.files.signals
        for a in range(0, len(recs), 1024):
            if self.hurry:
                self.unwritten += len(recs) - a
                break
            part = recs[a:a + 1024]
            sink.write_frames(FrameBatch.from_frames([Frame(*r[:6]) for r in part]))
            for r in part:
                d = r[6]
                m = messages.get(d[0]) if d is not None else None
                if m is None:
                    continue
                df = DecodedFrame(r[0], r[1], m, d[1], d[2], d[3])
                sink.write_decoded_frame(df, signals=signals)
                if signals and not df.valid:
                    sink.log(df.timestamp, "warning", f"invalid frame {df.channel}:{m.name} "
                             f"({self.reasons[df.reason]})", name="decode")

    def decode_and_write(self) -> None:
        """Frames given alone: decoded here (frame by frame for a small shipment, else batched)."""
        frames, sink, decoder = self.frames, self.sink, self.decoder
        if self.gps_keys is not None:
            self.write_frames_gps_only()
        elif len(frames) < SMALL_BATCH and not self.hurry:
            # a small shipment (a quiet bus): the per-frame decoder path is cheaper than numpy's
            # per-message overhead; same description, same state, same values and validity
            for f in frames:
                fr = Frame(*f)
                sink.write_frame(fr)
                if decoder is not None:
                    df = decoder.decode_frame(fr)
                    if df is not None:
                        sink.write_decoded_frame(df)
                        if not df.valid:
                            sink.log(df.timestamp, "warning", f"invalid frame {df.channel}:"
                                     f"{df.message.name} ({self.reasons[df.reason]})", name="decode")
        else:
            for a in range(0, len(frames), 1024):
                if self.hurry:
                    self.unwritten += len(frames) - a
                    break
                batch = FrameBatch.from_frames([Frame(*f) for f in frames[a:a + 1024]])
                sink.write_frames(batch)
                if decoder is not None:
                    cols_list = decoder.decode_batch(batch)
                    sink.write_location_fixes(cols_list)
                    for cols in cols_list:
                        sink.write_decoded(cols)
                        for i in np.flatnonzero(~cols.valid):
                            sink.log(float(cols.timestamp[i]), "warning", f"invalid frame {cols.channel}:"
                                     f"{cols.message.name} ({self.reasons[int(cols.reason[i])]})",
                                     name="decode")

    def write_frames_gps_only(self) -> None:
        """The raw frames, and the ``/gps`` fixes of the GNSS messages' frames (no signals)."""
        sink, keys, decoder = self.sink, self.gps_keys, self.decoder
        frames = [Frame(*f) for f in self.frames]
        if len(frames) < SMALL_BATCH:
            for fr in frames:
                sink.write_frame(fr)
        else:
            sink.write_frames(FrameBatch.from_frames(frames))
        for fr in frames:
            if (fr.arbitration_id, bool(fr.is_extended)) in keys:
                df = decoder.decode_frame(fr)
                if df is not None:
                    sink.write_decoded_frame(df, signals=False)

    def handle(self, ops) -> bool:
        """One shipment; returns True at its end record (the daemon closes the log)."""
        done = False
        for op in ops:
            try:
                if type(op[0]) is not str:
                    self.frames.append(op)
                    continue
                tag = op[0]
                # the frames of a shipment are decoded as one batch (estimates and events between
                # them carry their own log times); a file switch or the end writes them first
                if self.frames and tag in ("s", "c"):
                    self._write_frames()
                if tag == "e":
                    if self.hurry:
                        self.unwritten += 1
                    else:
                        self._guard(self.sink.write_estimates if self.sink else None, op[1], op[2], op[3])
                elif tag == "l":
                    self._guard(self.sink.log if self.sink else None, *op[1:])
                elif tag == "s":
                    self.switch(op[1], op[2], op[3])
                elif tag == "c":
                    done = True
            except Exception:  # a bad record must not stop the log
                self.frames.clear()
                log.exception("MCAP write failed")
        try:
            self._write_frames()
        except Exception:
            self.frames.clear()
            log.exception("MCAP write failed")
        self.shared.written.value += len(ops)
        return done

    def run(self) -> None:
        done = False
        while not done:
            # wakes for a shipment or, on a quiet bus, once a flush interval (each wakeup costs CPU)
            if self.rx.poll(self.flush_interval_s):
                try:
                    ops = pickle.loads(self.rx.recv_bytes())
                except (EOFError, OSError):
                    break  # the daemon is gone (kill -9): finish the file
                done = self.handle(ops)
            if self.sink is not None:
                self._guard(self.sink.maybe_flush)
            self.check_space()
        if self.unwritten:
            self._log("warning", f"{self.unwritten} frames/estimates not written: the shutdown "
                      f"deadline came first")
        self.close()
        if self.back is not None:
            try:
                self.back.send(self.unwritten)
            except OSError:
                pass


def writer_process(rx, path: Path, flush_interval_s: float, decoder, back, shared: WriterShared,
                   files: WriterFiles = WriterFiles()) -> None:
    """The writer process (see :class:`ProcessSink` and :class:`WriterLoop`)."""
    # the daemon's heap came with the fork: keep it out of this process's cyclic collector too
    # (a full pass over it costs seconds in the emulated VM and copies every page it touches)
    gc.freeze()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if WRITER_NICE:
        try:
            os.nice(WRITER_NICE)
        except OSError:
            pass
    logging.getLogger("canest.decode").setLevel(logging.ERROR)  # the daemon's decoder says it once
    w = WriterLoop(rx, path, flush_interval_s, decoder, back, shared, files)
    signal.signal(signal.SIGUSR1, lambda *_: w.hurry.append(1))
    w.run()


def utc_hms(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%H:%M:%SZ")
