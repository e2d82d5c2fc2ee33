"""``canest run`` as a real process for the fault suites, and the buses around it.

- :class:`Group`: a multicast group and port of one test on python-can's ``udp_multicast``; the
  daemon is given the port through python-can's ``CAN_CONFIG`` environment variable
  (:meth:`Group.env`), the test's own buses through :meth:`Group.bus`.
- :func:`play`: send frames (recorded :class:`~canest.frame.Frame` or ``can.Message``) paced at a
  rate or at the recording's own times, once or looped, for a time or until told to stop.
  :class:`Sender` does that in a thread; :class:`Capture` records every message on a bus.
- :class:`DaemonProcess`: the process on a group (or any interface and channel), its stderr in a
  file, a state path, an optional umask; ``status.json`` read and polled (:meth:`~DaemonProcess.wait_for`),
  stopped with SIGTERM (:meth:`~DaemonProcess.sigterm`, :meth:`~DaemonProcess.stop`) or SIGKILL
  (:meth:`~DaemonProcess.kill`, which also waits for its MCAP writer process to exit).
"""
from __future__ import annotations

import itertools
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

import can

from daemon_helpers import log_messages, mcap_records, recorded_frames


class Group:
    """A multicast group and port of one test."""

    def __init__(self):
        self.addr = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
        self.port = random.randint(20000, 60000)

    def env(self, **extra) -> dict:
        """The environment of a process whose ``udp_multicast`` buses use this group's port."""
        return {**os.environ, "CAN_CONFIG": json.dumps({"port": self.port}), **extra}

    def bus(self) -> can.BusABC:
        return can.Bus(interface="udp_multicast", channel=self.addr, port=self.port)


def as_message(f) -> can.Message:
    """A ``can.Message`` as is; a recorded frame as the message that carries it."""
    if isinstance(f, can.Message):
        return f
    return can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=f.is_extended)


def as_messages(frames: Iterable) -> list[can.Message]:
    return [as_message(f) for f in frames]


def _timeline(frames: list, rate: Optional[float], loop: bool):
    """(seconds after the start, message) of each send: ``k / rate``, or the frames' own
    timestamps (a loop starts again 10 ms after the last frame of the one before)."""
    msgs = as_messages(frames)
    n = len(msgs)
    if rate is None:
        f0 = frames[0].timestamp
        span = frames[-1].timestamp - f0 + 0.01
    for k in itertools.count() if loop else range(n):
        due = k / rate if rate is not None else (k // n) * span + frames[k % n].timestamp - f0
        yield due, msgs[k % n]


def play(tx: can.BusABC, frames: list, *, rate: Optional[float] = None, loop: bool = False,
         seconds: Optional[float] = None, stop: Optional[Callable[[], bool]] = None,
         on_send: Optional[Callable[[], None]] = None) -> Optional[float]:
    """Send ``frames`` on ``tx`` at ``rate`` frames/s, or at their recorded times when ``rate`` is
    None; looped when ``loop``, until ``seconds`` have passed or ``stop()`` is true. Returns the
    wall time (``time.time()``) of the last send (None: nothing sent)."""
    t0, last = time.monotonic(), None
    for due, msg in _timeline(frames, rate, loop):
        if stop is not None and stop():
            break
        wait = due - (time.monotonic() - t0)
        if wait > 0:
            time.sleep(wait)
        if seconds is not None and time.monotonic() - t0 > seconds:
            break
        tx.send(msg)
        last = time.time()
        if on_send is not None:
            on_send()
    return last


class Sender(threading.Thread):
    """Plays recorded frames onto a bus in a thread, looped (see :func:`play`) until :meth:`close`;
    :attr:`sent` counts what went out. The bus is shut down at the end."""

    def __init__(self, bus: can.BusABC, frames: Optional[list] = None, rate: Optional[float] = None):
        super().__init__(daemon=True)
        self.bus = bus
        self.frames = frames if frames is not None else recorded_frames(20000)
        self.rate = rate
        self.sent = 0
        self.halt = threading.Event()

    def _count(self) -> None:
        self.sent += 1

    def run(self):
        try:
            play(self.bus, self.frames, rate=self.rate, loop=True, stop=self.halt.is_set, on_send=self._count)
        finally:
            self.bus.shutdown()

    def close(self) -> None:
        self.halt.set()
        self.join(timeout=5)


class Capture(threading.Thread):
    """Every message on ``bus`` with the wall time it was read, as (``time.time()``, message)."""

    def __init__(self, bus: can.BusABC):
        super().__init__(daemon=True)
        self.bus = bus
        self.got: list[tuple[float, can.Message]] = []
        self.halt = threading.Event()

    def run(self):
        while not self.halt.is_set():
            m = self.bus.recv(0.05)
            if m is not None:
                self.got.append((time.time(), m))

    def finish(self) -> list[tuple[float, can.Message]]:
        """Stop reading, shut the bus down; what was read."""
        self.halt.set()
        self.join(2)
        self.bus.shutdown()
        return self.got


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (an exited writer is gone for our purpose)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class DaemonProcess:
    """``canest run -i <interface> -C <channel> -c <cfg> -o <out> --state <state>`` as its own process.

    With ``group``, the interface is ``udp_multicast`` on that group and port (unless told
    otherwise). ``out`` defaults to ``tmp_path/logs``, ``state`` to ``tmp_path/params.json``;
    ``env`` adds to the environment, ``umask`` is set in the child before it starts. Its stderr
    goes to ``tmp_path/daemon.err`` (:meth:`stderr`)."""

    def __init__(self, tmp_path: Path, cfg: Path, *, group: Optional[Group] = None,
                 interface: str = "udp_multicast", channel: Optional[str] = None, out: Optional[Path] = None,
                 state: Optional[Path] = None, env: Optional[dict] = None, umask: Optional[int] = None):
        self.group = group
        self.channel = channel if channel is not None else group.addr
        self.out = out if out is not None else tmp_path / "logs"
        self.status_path = self.out / "status.json"
        self.sender: Optional[Sender] = None
        self.err = open(tmp_path / "daemon.err", "w+")
        extra = env or {}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "canest", "run", "-i", interface, "-C", self.channel, "-c", str(cfg),
             "-o", str(self.out), "--state", str(state if state is not None else tmp_path / "params.json")],
            stderr=self.err, env=group.env(**extra) if group is not None else {**os.environ, **extra},
            preexec_fn=None if umask is None else (lambda: os.umask(umask)))

    @classmethod
    def fed(cls, tmp_path: Path, cfg: Path, rate: Optional[float] = None, **kwargs) -> "DaemonProcess":
        """The daemon on a fresh :class:`Group`, once it has written its first status, with a
        :class:`Sender` of the recorded drive on the group (at ``rate``, or at its own pace), once
        it counts frames."""
        d = cls(tmp_path, cfg, group=Group(), **kwargs)
        try:
            d.wait_for(lambda s: True, 60, "the first status.json")
            d.feed(rate)
            d.wait_for(lambda s: s["frames"] > 0, 30, "frames")
        except BaseException:
            d.close()
            raise
        return d

    # ---- what it says ------------------------------------------------------------------------
    def stderr(self) -> str:
        self.err.flush()
        self.err.seek(0)
        return self.err.read()

    def status(self) -> dict:
        """The last ``status.json`` it wrote; ``{}`` before the first."""
        try:
            return json.loads(self.status_path.read_text())
        except (OSError, ValueError):
            return {}

    def bus_status(self, status: Optional[dict] = None) -> dict:
        """Its bus's part of ``status`` (default: the last ``status.json``); ``{}`` before it is there."""
        return (self.status() if status is None else status).get("buses", {}).get(self.channel, {})

    def wait_for(self, cond: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """Poll ``status.json`` until ``cond(status)``; the daemon exiting or ``timeout`` passing
        fails the test naming ``what``, with the last status and the daemon's stderr."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"canest run exited ({self.proc.returncode}): {self.stderr()}"
            s = self.status()
            if s and cond(s):
                return s
            time.sleep(0.1)
        raise AssertionError(f"no {what} within {timeout} s; last status: {self.status()}\n{self.stderr()}")

    def wait_frames(self, n: int, timeout: float = 30.0) -> dict:
        """Wait until the periodic status counts ``n`` frames (or more) on its bus."""
        return self.wait_for(lambda s: self.bus_status(s).get("frames", 0) >= n, timeout,
                             f"{n} frames on {self.channel}")

    def logged_frames(self) -> int:
        """The raw frames in its MCAP files."""
        return sum(1 for f in self.out.glob("*.mcap") for topic, _t, _d in mcap_records(f) if topic == "/can/frames")

    def log(self) -> list:
        """The ``/log`` lines of its MCAP files."""
        return log_messages(sorted(self.out.glob("*.mcap")))

    # ---- what it is fed ----------------------------------------------------------------------
    def feed(self, rate: Optional[float] = None, frames: Optional[list] = None) -> Sender:
        """Start a :class:`Sender` of the recorded drive on the group (see :func:`play`)."""
        self.sender = Sender(self.group.bus(), frames, rate)
        self.sender.start()
        return self.sender

    def stop_feed(self) -> None:
        """Stop the sender, if one runs, and give the daemon 0.3 s to read what it sent."""
        if self.sender is not None and self.sender.is_alive():
            self.sender.close()
            time.sleep(0.3)

    # ---- stopping ----------------------------------------------------------------------------
    def sigterm(self, timeout: float = 15.0) -> int:
        """Stop the sender, SIGTERM the daemon; its exit code."""
        self.stop_feed()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=timeout)

    def stop(self) -> dict:
        """SIGTERM, exit code 0; the final status (STOPPED)."""
        rc = self.sigterm()
        assert rc == 0, self.stderr()
        st = self.status()
        assert st.get("state") == "STOPPED", st
        return st

    def kill(self) -> None:
        """SIGKILL the daemon (SIGCONT first, should it be stopped); its MCAP writer process
        finishes the file and exits by itself, which this waits for (up to 10 s)."""
        self.stop_feed()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(timeout=10)
        writer = self.status().get("writer_pid")
        deadline = time.monotonic() + 10
        while writer and time.monotonic() < deadline and _alive(writer):
            time.sleep(0.1)

    def close(self) -> None:
        self.kill()
        self.err.close()
