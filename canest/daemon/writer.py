"""The daemon's MCAP log: files that rotate by size and time, written by a forked writer process.

- :class:`LogRotator` names the files (UTC timestamps, so they sort by time), says when a rotation is
  due (size, time, disk space back after a failed write) and deletes the oldest finished files at
  the free-disk floor or total budget, never one being written.
- :class:`ProcessSink` is the daemon's sink: the frame path only appends records to a queue; a
  shipper thread sends them every 200 ms, with what the frame path decoded of them, to a writer
  process (:func:`~canest.daemon.writer_process.writer_process`, forked at start) that encodes
  and writes the MCAP file; a full disk pauses it, counted, until space
  returns (:class:`~canest.daemon.writer_process.WriterLoop`).
- :func:`write_status` writes ``status.json`` atomically.

The logs and ``status.json`` are created 0640: they hold GPS positions; an operator group may read
them, other users may not.
"""
from __future__ import annotations

import collections
import errno
import json
import logging
import math
import os
import pickle
import re
import shutil
import signal
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional


from ..frame import Frame
from ..io.mcap import FILE_MODE, McapSink
from .writer_process import (RESUME_FREE_MB, SPACE_BACK, WRITING, WriterFiles, WriterShared, utc_hms,
                             writer_process)

log = logging.getLogger("canest.daemon")

SHIP_INTERVAL_S = 0.2          # records go to the writer process this often: each shipment wakes
                               # the shipper thread and the writer (≈ 0.1 ms of CPU per wakeup on
                               # the host, 10-20× that in the VM): at 100 frames/s, 50 ms cost
                               # 0.6 % of a host core more than 200 ms (benchmarks/daemon_cpu.py).
                               # A kill -9 of the daemon loses at most the last interval's records.
SIZE_CHECK_S = 0.5             # how often the rotator stats the file another process writes
MAX_PENDING_MB = 8.0           # the queue for a writer that is behind, bounded by memory (then
                               # records are dropped and counted): ≈ 80 s at the VM soak's rate,
                               # ≈ 6 s at a full 500 kbit/s bus
FRAME_BYTES = 220              # memory of one queued frame (tracemalloc: Frame tuple, payload,
                               # timestamp), of its decode result (DecodedFrame, values: the demo
DECODED_BYTES = 480            # EV's bus), of an estimates record and of each estimate in it
EST_BYTES, EST_ITEM_BYTES = 120, 170
PIECE = 2_000                  # records per pickled piece of a shipment (a writer that is behind
                               # gets pieces of bounded size, and can act on a hurry between them)


def mcap_name(now: Optional[float] = None) -> str:
    t = datetime.fromtimestamp(now if now is not None else time.time(), tz=timezone.utc)
    return f"canest-{t.strftime('%Y%m%dT%H%M%S')}-{t.microsecond // 1000:03d}Z.mcap"


class ProcessSink:
    """MCAP writing in a child process, so the frame path only appends to a queue.

    JSON encoding, chunk compression and the decoded-signal channels run in a writer process (on
    the other core where there is one, and never under the daemon's GIL):

    - the pipeline's writes are appended, in order, to a deque: a frame with what the frame path
      decoded of it (:meth:`write_frame_decoded`: the ``Frame`` and the ``DecodedFrame``, nothing
      copied), estimates and log events as tagged tuples;
    - a shipper thread sends what is queued every ``ship_interval_s`` (:data:`SHIP_INTERVAL_S`,
      200 ms) to the writer as one pickled list of plain tuples (a frame with its message name,
      validity, reason and values; with ``signals=False`` the values of the GNSS messages only);
    - the writer (forked at start, before any reader thread) writes the frames of a shipment as
      ``/can/frame_batches`` and their decoded values as ``/signals/<MESSAGE>`` and the
      invalid-frame warnings — the signals and validity flags of the frame path, not decoded
      again. A frame given alone (:meth:`write_frame`) is decoded there with ``decoder``'s batched
      path. With ``roles`` (the config's role bindings) every file it opens starts with
      ``/roles``, and the decoded GNSS frames give ``/gps`` fixes (:meth:`McapSink.write_roles`).
      It flushes the file at least every ``flush_interval_s``, and writes no message indexes.

    A ``kill -9`` of the daemon closes the pipe: the writer writes what it got, finishes the file
    and exits, so only the records of the last ``ship_interval_s`` are lost. The writer ignores SIGINT/SIGTERM
    (the daemon closes it). Beyond ``max_pending`` queued records or ``max_pending_mb`` MiB of
    them (a writer that cannot keep up: :data:`FRAME_BYTES` per frame, the estimates by their
    count) further frames and estimates are dropped and counted (``dropped``), so memory stays
    bounded; the log says when dropping starts and, with the count, when it stops (events are
    never dropped).

    A write that fails in the writer (a full disk) leaves the file cut back to its last complete
    record; the writer drops records (counted in ``dropped``) until space returns, then the rotator
    names a new file and logging goes on there; :meth:`degraded_reasons` says so meanwhile.
    """

    def __init__(self, rotator: "LogRotator", decoder=None, max_pending: int = 200_000,
                 ship_interval_s: float = SHIP_INTERVAL_S, max_pending_mb: float = MAX_PENDING_MB,
                 roles: Optional[dict] = None, signals: bool = True,
                 wheel_radius_m: Optional[float] = None):
        from multiprocessing import Pipe

        self.rotator = rotator
        self.max_pending = max_pending
        self.max_pending_bytes = int(max_pending_mb * 2**20)
        # estimated memory of the queued records: frames queued (the frame thread), estimate
        # bytes queued (the tick thread), bytes shipped (the shipper): one writer each, so no
        # update is lost between threads
        self._frames_in = 0
        self._dec_in = 0            # of them with a decode result (the frame thread)
        self._est_in = 0
        self._out = 0
        self._dropping = 0          # records dropped in the current episode
        self.ship_interval_s = ship_interval_s
        self._dropped = 0           # records dropped here (queue bound, writer gone)
        self.shipped = 0
        self._q: "collections.deque" = collections.deque()
        self.unwritten = 0          # records the writer skipped to meet the shutdown deadline
        # without the signals, only the GNSS messages' decode results are shipped (their /gps fixes)
        self._gps_only = None if signals else frozenset(
            b.message for r, b in (roles or {}).items() if r.startswith("gps_"))
        path = rotator.new_path()
        rx, tx = Pipe(duplex=False)
        back_rx, back_tx = Pipe(duplex=False)
        self._shared = WriterShared()
        self._written = self._shared.written   # records the writer has handled (shared memory)
        self._switches = 0                     # file switches queued for the writer
        self._old: list = []                   # (file, switch number) the writer may still write
        pid = os.fork()
        if pid == 0:  # the writer process: never returns into the daemon's code
            code = 0
            try:
                tx.close()
                back_rx.close()
                writer_process(rx, path, rotator.flush_interval_s, decoder, back_tx, self._shared,
                               WriterFiles(roles, signals, wheel_radius_m))
            except BaseException:
                code = 1
                try:
                    log.exception("MCAP writer process failed")
                except BaseException:
                    pass
            finally:
                os._exit(code)
        rx.close()
        back_tx.close()
        self.pid = pid
        self._tx = tx
        self._back = back_rx
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._writer_gone = False
        rotator.writer = self
        for w in rotator.warnings:
            self.log(time.time(), "warning", w, name="daemon")
        self._thread = threading.Thread(target=self._run, name="canest-mcap-ship", daemon=True)
        self._thread.start()

    # ---- the pipeline's sink interface (called on the frame and tick threads) ------------------
    def _drop(self) -> None:
        self._dropped += 1
        if not self._dropping:
            self._q.append(("l", time.time(), "error", f"MCAP writer behind: {len(self._q)} records "
                            f"({self.pending_bytes / 2**20:.1f} MiB) queued; dropping frames and "
                            f"estimates until it catches up", "daemon", "", 0))
        self._dropping += 1

    @property
    def pending_bytes(self) -> int:
        """Estimated memory of the queued frames and estimates."""
        return self._frames_in * FRAME_BYTES + self._dec_in * DECODED_BYTES + self._est_in - self._out

    def _full(self) -> bool:
        return len(self._q) >= self.max_pending or self.pending_bytes >= self.max_pending_bytes

    takes_decoded = True   # LivePipeline hands every frame to write_frame_decoded

    def write_frame(self, frame: Frame) -> None:
        """A raw frame alone: the writer decodes it (batched) for ``/signals``."""
        if self._full():
            self._drop()
            return
        self._q.append(frame)
        self._frames_in += 1

    def write_frame_decoded(self, frame: Frame, df) -> None:
        """A frame and what the frame path decoded of it (a DecodedFrame, None for an unknown
        id): the writer logs both and decodes nothing (:attr:`takes_decoded`)."""
        if self._full():
            self._drop()
            return
        self._q.append((frame, df))
        self._frames_in += 1
        self._dec_in += 1

    def write_decoded_frame(self, df, signals: bool = True) -> None:  # see write_frame_decoded
        pass

    def write_estimates(self, t: float, estimator: str, estimates) -> None:
        if self._full():
            self._drop()
            return
        # plain tuples: pickled and unpickled 10× cheaper than the Estimate objects
        ests = [(e.name, e.value, e.std, e.valid, e.t_updated) for e in estimates]
        self._est_in += EST_BYTES + EST_ITEM_BYTES * len(ests)
        self._q.append(("e", t, estimator, ests))

    def log(self, t: float, level: str, message: str, name: str = "canest", file: str = "", line: int = 0) -> None:
        self._q.append(("l", t, level, message, name, file, line))  # events are never dropped

    def maybe_flush(self) -> None:  # the writer process flushes
        pass

    @property
    def path(self) -> Optional[Path]:
        return self.rotator.path

    @property
    def dropped(self) -> int:
        """Records not logged: dropped here (queue bound, writer gone) and by the writer (a
        failed write: the disk was full)."""
        return self._dropped + self._shared.lost.value

    def live_paths(self) -> set:
        """The files the writer may still be writing: the current one and, until the writer has
        made the switch, the ones before a rotation."""
        done = self._shared.switches.value
        self._old = [(p, k) for p, k in self._old if k > done]
        return {p for p, _k in self._old}

    def wants_file(self) -> bool:
        """True when the writer, dropping since a failed write, sees free space again and no
        switch to a new file is on its way to it."""
        return (self._shared.state.value == SPACE_BACK and not self._writer_gone
                and self._shared.switches.value >= self._switches)

    def degraded_reasons(self) -> list[str]:
        """Why the log is not complete right now (one line each), with the rotator's."""
        out = list(self.rotator.degraded_reasons)
        sh = self._shared
        if self._writer_gone or not self.writer_alive():
            out.append("writer: the MCAP writer process is gone; records are not logged")
        elif sh.state.value != WRITING:
            out.append(f"disk_full: a write to the log failed ({os.strerror(sh.errno.value)}) at "
                       f"{utc_hms(sh.since.value)}; {sh.lost.value} records dropped since, {sh.cut.value} "
                       f"messages cut from the end of the file; "
                       + ("space is back, continuing in a new file" if sh.state.value == SPACE_BACK else
                          f"logging resumes in a new file when {RESUME_FREE_MB:g} MB are free"))
        return out

    @property
    def pending(self) -> int:
        """Records queued here, not yet shipped to the writer."""
        return len(self._q)

    @property
    def behind(self) -> int:
        """Records shipped to the writer that it has not handled yet (its lag)."""
        return max(0, self.shipped - self._written.value)

    # ---- rotation and shutdown (the main thread) ------------------------------------------------
    def rotate(self, reason: str) -> Path:
        """Continue in a new file: everything queued so far goes to the current one. The switch
        is queued like any record and shipped by the shipper thread: shipping here would block the
        frame path on the pipe for as long as a writer that is behind needs to catch up."""
        old = self.rotator.path
        new = self.rotator.new_path()
        self._switches += 1
        if old is not None:
            self._old.append((old, self._switches))
        self._q.append(("s", str(new), reason, old.name if old else ""))
        return new

    def ship(self) -> None:
        with self._send_lock:
            q = self._q
            n = len(q)
            if not n or self._writer_gone:
                return
            pop = q.popleft
            F = Frame
            dec = self._decoded
            while n > 0:  # in pieces, so that the writer can act on a hurry request between them
                k = min(n, PIECE)
                ops = [op[:6] if type(op) is F else dec(*op) if type(op[0]) is F else op
                       for op in [pop() for _ in range(k)]]
                nf = nd = eb = 0
                for op in ops:
                    if type(op[0]) is not str:
                        nf += 1
                        nd += len(op) == 7
                    elif op[0] == "e":
                        eb += EST_BYTES + EST_ITEM_BYTES * len(op[3])
                self._out += nf * FRAME_BYTES + nd * DECODED_BYTES + eb
                n -= k
                if self._dropping and self.pending_bytes < self.max_pending_bytes // 2 \
                        and len(q) < self.max_pending // 2:
                    ops.append(("l", time.time(), "warning", f"MCAP writer queue below half its bound "
                                f"again: {self._dropping} frames/estimates were dropped", "daemon", "", 0))
                    self._dropping = 0
                try:
                    self._tx.send_bytes(pickle.dumps(ops, protocol=pickle.HIGHEST_PROTOCOL))
                    self.shipped += len(ops)
                except (OSError, ValueError) as e:
                    self._writer_gone = True
                    self._dropped += k + n
                    q.clear()
                    self._out = self._frames_in * FRAME_BYTES + self._dec_in * DECODED_BYTES + self._est_in
                    log.error("MCAP writer process gone (%s); records are no longer logged", e)
                    return

    def _decoded(self, frame: Frame, df) -> tuple:
        """A frame of :meth:`write_frame_decoded` as shipped: its first six fields and
        ``(message, valid, reason, values)`` (None: nothing decoded, or not logged)."""
        if df is None or (self._gps_only is not None and df.message.name not in self._gps_only):
            return (*frame[:6], None)
        return (*frame[:6], (df.message.name, df.valid, df.reason, df.values))

    def _run(self) -> None:
        while not self._stop.wait(self.ship_interval_s):
            try:
                self.ship()
            except Exception:
                log.exception("shipping MCAP records failed")

    def writer_alive(self) -> bool:
        try:
            pid, _ = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:
            return False
        return pid == 0

    def close(self, timeout: float = 1.0, hurry_before_s: float = 0.5) -> int:
        """Send what is queued and wait for the writer to finish the file, within ``timeout`` s
        (SIGTERM must end promptly): ``hurry_before_s`` before the deadline a writer still behind
        is told (SIGUSR1) to skip the frames and estimates it has not written yet, log how many,
        and finish the file. Returns (and sets :attr:`unwritten`) that number."""
        deadline = time.monotonic() + timeout
        self._stop.set()
        self._q.append(("c",))

        def final():
            self._thread.join()  # its send may wait for a writer that is behind
            self.ship()
            with self._send_lock:
                try:
                    self._tx.close()
                except OSError:
                    pass
        sender = threading.Thread(target=final, name="canest-mcap-close", daemon=True)
        sender.start()  # may block on a full pipe while the writer is behind
        hurried = False
        while self.writer_alive():
            now = time.monotonic()
            if not hurried and now >= deadline - hurry_before_s:
                hurried = True
                try:
                    os.kill(self.pid, signal.SIGUSR1)
                except OSError:
                    pass
            if now >= deadline:
                log.warning("the MCAP writer is still finishing %s at the shutdown deadline", self.path)
                threading.Thread(target=self._reap, daemon=True).start()
                break
            time.sleep(0.005)
        try:
            if self._back.poll(0.05):
                self.unwritten = int(self._back.recv())
        except (EOFError, OSError, ValueError):
            pass
        return self.unwritten

    def _reap(self) -> None:
        try:
            os.waitpid(self.pid, 0)
        except ChildProcessError:
            pass


class LogRotator:
    """The current MCAP file; rotates by size and time, deletes the oldest at the disk floor.

    The disk floor (``min_free_mb``) and budget (``max_total_mb``) delete finished logs only,
    oldest first: never the current file nor one the writer process may still be finishing
    (:meth:`live_paths`). When deleting finished logs cannot meet them, the current file is kept
    and :attr:`degraded_reasons` says why (the daemon's status: DEGRADED); a floor larger than
    the whole disk is a warning at start (:attr:`warnings`)."""

    def __init__(self, out_dir, rotate_size_mb: float = 256.0, rotate_interval_s: float = 3600.0,
                 min_free_mb: float = 512.0, max_total_mb: Optional[float] = None,
                 flush_interval_s: float = 0.5, clock: Callable[[], float] = time.monotonic):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.rotate_bytes = rotate_size_mb * 1e6
        self.rotate_interval_s = rotate_interval_s
        self.min_free = min_free_mb * 1e6
        self.max_total = max_total_mb * 1e6 if max_total_mb else None
        self.flush_interval_s = flush_interval_s
        self.clock = clock
        self.sink: Optional[McapSink] = None
        self._path: Optional[Path] = None   # the current file when another process writes it
        self.opened_at = 0.0
        self.deleted: list[str] = []
        self.files_opened = 0
        self._size_checked = -math.inf
        self.writer = None                  # the ProcessSink that writes the files, if any
        self.disk_reason = ""               # why the floor or budget cannot be met, or ""
        self.warnings: list[str] = []
        try:
            size = shutil.disk_usage(self.out_dir).total
        except OSError:
            size = None
        if size is not None and self.min_free > size:
            self.warnings.append(f"min_free_mb {min_free_mb:g} is more than the whole disk of "
                                 f"{self.out_dir} ({size / 1e6:.0f} MB): the floor cannot be met; "
                                 f"finished logs are deleted at once, the current one is kept")
            log.warning("%s", self.warnings[-1])

    @property
    def path(self) -> Optional[Path]:
        return self.sink.path if self.sink else self._path

    def new_path(self) -> Path:
        """Name the next file (sortable UTC time) and make it the current one, without opening it
        (the :class:`ProcessSink` writer opens it)."""
        p = self.out_dir / mcap_name()
        k = 1
        while p.exists() or p == self._path:  # two rotations within one millisecond
            p = self.out_dir / (mcap_name()[:-5] + f"-{k:02d}.mcap")
            k += 1
        self._path = p
        self.opened_at = self.clock()
        self.files_opened += 1
        return p

    def open(self) -> McapSink:
        self.sink = McapSink(self.new_path(), flush_interval_s=self.flush_interval_s)
        return self.sink

    @property
    def degraded_reasons(self) -> list[str]:
        return [self.disk_reason] if self.disk_reason else []

    def live_paths(self) -> set:
        """The files being written: the current one, and any the writer process may still be
        finishing (a rotation it has not made yet)."""
        live = {self.path} if self.path is not None else set()
        if self.writer is not None:
            live |= self.writer.live_paths()
        return live

    def due(self) -> Optional[str]:
        if self.path is None:
            return "no file"
        if self.writer is not None and self.writer.wants_file():
            return "disk space back"
        if self.clock() - self.opened_at >= self.rotate_interval_s:
            return "time"
        if self.sink is not None:
            try:
                size = self.sink._fh.tell()
            except (OSError, ValueError):
                return "file error"
        else:  # another process writes it: a stat, at most every SIZE_CHECK_S
            now = time.monotonic()
            if now - self._size_checked < SIZE_CHECK_S:
                return None
            self._size_checked = now
            try:
                size = self.path.stat().st_size
            except FileNotFoundError:   # the writer process has not created it yet
                return None
            except OSError:
                return "file error"
        return "size" if size >= self.rotate_bytes else None

    def rotate(self, reason: str) -> McapSink:
        old = self.sink
        if old is not None:
            old.log(time.time(), "info", f"log rotated ({reason})", name="daemon")
            old.close()
        new = self.open()
        if old is not None:
            new.log(time.time(), "info", f"continues {old.path.name} (rotated: {reason})", name="daemon")
        return new

    def files(self) -> list[Path]:
        return sorted(self.out_dir.glob("canest-*.mcap"))

    def enforce_disk(self) -> list[str]:
        """Delete the oldest finished logs while below the free-space floor or over the budget,
        never a file being written (:meth:`live_paths`); sets :attr:`disk_reason` when that is
        not enough. Returns the names deleted."""
        removed = []
        live = self.live_paths()
        reason = ""
        for p in self.files() + [None]:
            try:
                free = shutil.disk_usage(self.out_dir).free
            except OSError as e:
                reason = f"disk_floor: cannot read the free space of {self.out_dir}: {e.strerror or e}"
                break
            total = self._total() if self.max_total else 0
            if free < self.min_free:
                short = (f"disk_floor: {free / 1e6:.0f} MB free < min_free_mb {self.min_free / 1e6:g}")
            elif self.max_total is not None and total > self.max_total:
                short = (f"disk_budget: logs {total / 1e6:.0f} MB > max_total_mb {self.max_total / 1e6:g}")
            else:
                break
            if p is None:
                reason = short + ", no finished log left to delete"
                break
            if p in live:
                continue
            try:
                p.unlink()
            except FileNotFoundError:
                continue
            except OSError as e:
                log.warning("cannot delete old log %s: %s", p, e)
                reason = f"{short}, cannot delete old log {p.name}: {e.strerror or e}"
                break
            removed.append(p.name)
        self.deleted.extend(removed)
        if _shape(reason) != _shape(self.disk_reason):  # said once, not at every change of a number
            if reason:
                log.warning("%s; the current log is kept", reason)
                self._event("warning", reason + "; the current log is kept")
            else:
                log.info("disk floor and budget met again")
                self._event("info", "disk floor and budget met again")
            self.disk_reason = reason
        return removed

    def _total(self) -> int:
        n = 0
        for f in self.files():
            try:
                n += f.stat().st_size
            except OSError:
                pass
        return n

    def _event(self, level: str, msg: str) -> None:
        out = self.writer if self.writer is not None else self.sink
        if out is not None:
            out.log(time.time(), level, msg, name="daemon")

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()


def _shape(reason: str) -> str:
    return re.sub(r"\d+(\.\d+)? MB", "N MB", reason)


def write_status(path: Path, status: dict) -> None:
    """Write ``status.json`` (mode 0640) atomically: a temporary file, renamed over the old one,
    so a reader sees the old or the new status, never a part of one. When the temporary file
    cannot be written it is removed (no empty ``.tmp`` stays behind); on a full disk (ENOSPC,
    EDQUOT) the old file is then overwritten in place when the new text fits in the blocks it
    already has (no allocation needed, so a full disk still shows the daemon's state and why;
    a reader may then, rarely, catch it half-written). Otherwise the old file is kept and the
    ``OSError`` raised."""
    data = (json.dumps(status, indent=1, default=str) + "\n").encode()
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
        try:
            _write_all(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        return
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        if e.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        full = e
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError:
        raise full from None
    try:
        if os.fstat(fd).st_blocks * 512 < len(data):
            raise full
        _write_all(fd, data)
        os.ftruncate(fd, len(data))
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
