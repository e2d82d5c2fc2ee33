"""Real-time scheduling of the frame path: the SCHED_FIFO priority it runs at, raising it and the
threads that hold the GIL it needs, and restoring the frame thread's old policy.

The frame path thread at SCHED_FIFO ``rt_priority`` (when > 0) gets a core as soon as a frame wakes
it, instead of waiting behind other processes' time slices (the per-frame p99 on a loaded machine is
that wait; see docs/performance.md). The threads that hold the GIL the frame path needs — the tick
worker, the gateway timer, the MCAP shipper — run at ``rt_priority - 1``: a holder preempted by
another process would stall the frame path as well. The bus link threads and the writer process stay
at normal priority. Needs CAP_SYS_NICE or ``LimitRTPRIO`` (systemd); without them a warning, and the
daemon runs as before. Not for a single core that the estimator chain alone saturates: a tick worker
that is always behind would then keep the core (up to the kernel's real-time throttling).
"""
from __future__ import annotations

import logging
import os
import time
from typing import Callable, Iterable, Optional

log = logging.getLogger("canest.daemon")


def resolve_rt_priority(explicit: Optional[int], cfg) -> int:
    """The frame path's SCHED_FIFO priority: the argument, else ``daemon.rt_priority`` in the config
    (when the config schema has it), else ``$CANEST_RT_PRIORITY``, else 0 (normal scheduling)."""
    if explicit is not None:
        return int(explicit)
    v = getattr(cfg, "rt_priority", None)
    if v is not None:
        return int(v)
    env = os.environ.get("CANEST_RT_PRIORITY", "").strip()
    if env:
        try:
            return int(env)
        except ValueError:
            log.warning("CANEST_RT_PRIORITY=%r is not an integer; ignored", env)
    return 0


def raise_frame_thread(prio: int) -> Optional[Callable[[], None]]:
    """The calling thread at SCHED_FIFO ``prio`` (when > 0). Returns a function that restores its
    old policy (threads created at shutdown must not inherit it), or None when it stays at normal
    priority (``prio`` 0, no ``sched_setscheduler``, or not permitted: a warning)."""
    if not prio or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: this thread (Linux)
    except (OSError, ValueError) as e:
        log.warning("cannot run the frame path at SCHED_FIFO priority %d (%s); running at normal "
                    "priority (give CAP_SYS_NICE or LimitRTPRIO=%d)", prio, e, prio)
        return None

    def restore():
        try:
            os.sched_setscheduler(0, old_policy, old_param)
        except OSError:
            pass
    return restore


def raise_helpers(prio: int, threads: Iterable, sink) -> None:
    """The running threads among ``threads`` (None skipped) at SCHED_FIFO ``prio - 1`` (at least 1);
    the result goes to ``sink``'s log."""
    helpers = [t for t in threads if t is not None and t.is_alive() and t.native_id]
    for t in helpers:
        try:
            os.sched_setscheduler(t.native_id, os.SCHED_FIFO, os.sched_param(max(1, prio - 1)))
        except OSError as e:
            log.warning("cannot raise thread %s to SCHED_FIFO: %s", t.name, e)
    sink.log(time.time(), "info", f"frame path at SCHED_FIFO priority {prio}; "
             f"{', '.join(t.name for t in helpers) or 'no helper threads'} at {max(1, prio - 1)}",
             name="daemon")
