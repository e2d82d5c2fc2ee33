"""The daemon's MCAP log: files that rotate by size and time, written by a forked writer process.

- :class:`LogRotator` names the files (UTC timestamps, so they sort by time), says when a rotation is
  due (size, time) and deletes the oldest finished files at the free-disk floor or total budget.
- :class:`ProcessSink` is the daemon's sink: the frame path only appends records to a queue; a
  shipper thread sends them every 200 ms to a writer process (:func:`_writer_process`, forked at
  start) that encodes, decodes the logged frames in batches and writes the MCAP file.
"""
from __future__ import annotations

import collections
import gc
import logging
import math
import os
import pickle
import shutil
import signal
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..frame import Frame
from ..io.mcap import McapSink

log = logging.getLogger("canest.daemon")

SMALL_BATCH = 200              # the writer decodes smaller shipments frame by frame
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
                               # timestamp), of an estimates record and of each estimate in it
EST_BYTES, EST_ITEM_BYTES = 120, 170
PIECE = 2_000                  # records per pickled piece of a shipment (a writer that is behind
                               # gets pieces of bounded size, and can act on a hurry between them)
WRITER_NICE = 5                # os.nice of the MCAP writer process: on a CPU too busy for both
                               # (the VM: writer 33 %, daemon 47 % of its vCPU at 100 frames/s, both
                               # behind) the frame path and the estimators come first, the log
                               # falls behind into its bounded queue and drops there, counted
                               # (with 0, the kernel dropped 22 % of the frames before the daemon
                               # read them in a 10-minute soak in the vcan VM)

def mcap_name(now: Optional[float] = None) -> str:
    t = datetime.fromtimestamp(now if now is not None else time.time(), tz=timezone.utc)
    return f"canest-{t.strftime('%Y%m%dT%H%M%S')}-{t.microsecond // 1000:03d}Z.mcap"



class ProcessSink:
    """MCAP writing in a child process, so the frame path only appends to a queue.

    JSON encoding, chunk compression and the decoded-signal channels run in a writer process (on
    the other core where there is one, and never under the daemon's GIL):

    - the pipeline's writes are appended, in order, to a deque: a frame as it is (the ``Frame``
      named tuple, nothing copied), estimates and log events as tagged tuples;
    - a shipper thread sends what is queued every ``ship_interval_s`` (:data:`SHIP_INTERVAL_S`,
      200 ms) to the writer as one pickled list (frames and estimates as plain tuples: ≈ 0.5 µs
      per frame);
    - the writer (forked at start, before any reader thread) writes ``/can/frames`` and, with
      ``decoder``, decodes the frames of each shipment with :meth:`~canest.decode.Decoder.decode_batch` —
      the batched path over the same compiled description as the live per-frame path, its own
      per-message state fed the same frames in the same order, so the logged signals and validity
      flags equal the live ones — and writes ``/signals/<MESSAGE>`` and the invalid-frame warnings.
      It flushes the file at least every ``flush_interval_s``, and writes no message indexes
      (a chunk index per flush is kept until the file is finished; see :class:`McapSink`).

    A ``kill -9`` of the daemon closes the pipe: the writer writes what it got, finishes the file
    and exits, so only the records of the last ``ship_interval_s`` are lost. The writer ignores SIGINT/SIGTERM
    (the daemon closes it). Beyond ``max_pending`` queued records or ``max_pending_mb`` MiB of
    them (a writer that cannot keep up: :data:`FRAME_BYTES` per frame, the estimates by their
    count) further frames and estimates are dropped and counted (``dropped``), so memory stays
    bounded; the log says when dropping starts and, with the count, when it stops (events are
    never dropped).
    """

    def __init__(self, rotator: "LogRotator", decoder=None, max_pending: int = 200_000,
                 ship_interval_s: float = SHIP_INTERVAL_S, max_pending_mb: float = MAX_PENDING_MB):
        from multiprocessing import Pipe

        self.rotator = rotator
        self.max_pending = max_pending
        self.max_pending_bytes = int(max_pending_mb * 2**20)
        # estimated memory of the queued records: frames queued (the frame thread), estimate
        # bytes queued (the tick thread), bytes shipped (the shipper): one writer each, so no
        # update is lost between threads
        self._frames_in = 0
        self._est_in = 0
        self._out = 0
        self._dropping = 0          # records dropped in the current episode
        self.ship_interval_s = ship_interval_s
        self.dropped = 0
        self.shipped = 0
        self._q: "collections.deque" = collections.deque()
        self.unwritten = 0          # records the writer skipped to meet the shutdown deadline
        path = rotator.new_path()
        rx, tx = Pipe(duplex=False)
        back_rx, back_tx = Pipe(duplex=False)
        from multiprocessing.sharedctypes import RawValue
        self._written = RawValue("q", 0)   # records the writer has handled (shared memory)
        pid = os.fork()
        if pid == 0:  # the writer process: never returns into the daemon's code
            code = 0
            try:
                tx.close()
                back_rx.close()
                _writer_process(rx, path, rotator.flush_interval_s, decoder, back_tx, self._written)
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
        self._thread = threading.Thread(target=self._run, name="canest-mcap-ship", daemon=True)
        self._thread.start()

    # ---- the pipeline's sink interface (called on the frame and tick threads) ------------------
    def _drop(self) -> None:
        self.dropped += 1
        if not self._dropping:
            self._q.append(("l", time.time(), "error", f"MCAP writer behind: {len(self._q)} records "
                            f"({self.pending_bytes / 2**20:.1f} MiB) queued; dropping frames and "
                            f"estimates until it catches up", "daemon", "", 0))
        self._dropping += 1

    @property
    def pending_bytes(self) -> int:
        """Estimated memory of the queued frames and estimates."""
        return self._frames_in * FRAME_BYTES + self._est_in - self._out

    def _full(self) -> bool:
        return len(self._q) >= self.max_pending or self.pending_bytes >= self.max_pending_bytes

    def write_frame(self, frame: Frame) -> None:
        if self._full():
            self._drop()
            return
        self._q.append(frame)
        self._frames_in += 1

    def write_decoded_frame(self, df) -> None:  # the writer decodes the frames itself (batched)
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
            while n > 0:  # in pieces, so that the writer can act on a hurry request between them
                k = min(n, PIECE)
                ops = [op[:6] if type(op) is F else op for op in [pop() for _ in range(k)]]
                nf = 0
                eb = 0
                for op in ops:
                    if type(op[0]) is not str:
                        nf += 1
                    elif op[0] == "e":
                        eb += EST_BYTES + EST_ITEM_BYTES * len(op[3])
                self._out += nf * FRAME_BYTES + eb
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
                    self.dropped += k + n
                    q.clear()
                    self._out = self._frames_in * FRAME_BYTES + self._est_in
                    log.error("MCAP writer process gone (%s); records are no longer logged", e)
                    return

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


def _writer_process(rx, path: Path, flush_interval_s: float, decoder, back=None, written=None) -> None:
    """The writer process's loop (see :class:`ProcessSink`)."""
    from ..decode.decoder import REASONS
    from ..frame import FrameBatch

    # the daemon's heap came with the fork: keep it out of this process's cyclic collector too
    # (a full pass over it costs seconds in the emulated VM and copies every page it touches)
    gc.freeze()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    hurry = []  # SIGUSR1 (the daemon's shutdown deadline): skip frames and estimates, finish the file
    signal.signal(signal.SIGUSR1, lambda *_: hurry.append(1))
    unwritten = 0
    if WRITER_NICE:
        try:
            os.nice(WRITER_NICE)
        except OSError:
            pass
    logging.getLogger("canest.decode").setLevel(logging.ERROR)  # the daemon's decoder says it once
    sink = McapSink(path, flush_interval_s=flush_interval_s, message_index=False)
    frames: list = []

    def write_frames() -> None:
        nonlocal unwritten
        if len(frames) < SMALL_BATCH and not hurry:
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
                                     f"{df.message.name} ({REASONS[df.reason]})", name="decode")
            frames.clear()
            return
        for a in range(0, len(frames), 1024):
            if hurry:
                unwritten += len(frames) - a
                break
            batch = FrameBatch.from_frames([Frame(*f) for f in frames[a:a + 1024]])
            sink.write_frames(batch)
            if decoder is not None:
                for cols in decoder.decode_batch(batch):
                    sink.write_decoded(cols)
                    for i in np.flatnonzero(~cols.valid):
                        sink.log(float(cols.timestamp[i]), "warning", f"invalid frame {cols.channel}:"
                                 f"{cols.message.name} ({REASONS[int(cols.reason[i])]})", name="decode")
        frames.clear()

    done = False
    while not done:
        # wakes for a shipment or, on a quiet bus, once a flush interval (each wakeup costs CPU)
        if not rx.poll(flush_interval_s):
            sink.maybe_flush()
            continue
        try:
            ops = pickle.loads(rx.recv_bytes())
        except (EOFError, OSError):
            break  # the daemon is gone (kill -9): finish the file
        for op in ops:
            try:
                if type(op[0]) is not str:
                    frames.append(op)
                    continue
                tag = op[0]
                # the frames of a shipment are decoded as one batch (estimates and events between
                # them carry their own log times); a file switch or the end writes them first
                if frames and tag in ("s", "c"):
                    write_frames()
                if tag == "e":
                    if hurry:
                        unwritten += 1
                    else:
                        sink.write_estimates(op[1], op[2], op[3])
                elif tag == "l":
                    sink.log(*op[1:])
                elif tag == "s":
                    sink.log(time.time(), "info", f"log rotated ({op[2]})", name="daemon")
                    sink.close()
                    sink = McapSink(Path(op[1]), flush_interval_s=flush_interval_s,
                                   message_index=False)
                    sink.log(time.time(), "info", f"continues {op[3]} (rotated: {op[2]})", name="daemon")
                elif tag == "c":
                    done = True
            except Exception:  # a bad record must not stop the log
                frames.clear()
                log.exception("MCAP write failed")
        try:
            if frames:
                write_frames()
        except Exception:
            frames.clear()
            log.exception("MCAP write failed")
        if written is not None:
            written.value += len(ops)
        sink.maybe_flush()
    if unwritten:
        sink.log(time.time(), "warning", f"{unwritten} frames/estimates not written: the shutdown "
                 f"deadline came first", name="daemon")
    sink.close()
    if back is not None:
        try:
            back.send(unwritten)
        except OSError:
            pass


class LogRotator:
    """The current MCAP file; rotates by size and time, deletes the oldest at the disk floor."""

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

    def due(self) -> Optional[str]:
        if self.path is None:
            return "no file"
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
        """Delete the oldest finished logs while below the free-space floor or over the budget."""
        removed = []
        for p in self.files():
            if self.sink is not None and p == self.sink.path:
                break
            try:
                free = shutil.disk_usage(self.out_dir).free
            except OSError:
                break
            total = sum(f.stat().st_size for f in self.files()) if self.max_total else 0
            if free >= self.min_free and (self.max_total is None or total <= self.max_total):
                break
            try:
                p.unlink()
            except OSError as e:
                log.warning("cannot delete old log %s: %s", p, e)
                break
            removed.append(p.name)
        self.deleted.extend(removed)
        return removed

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()

