"""The ``canest run`` daemon.

- :mod:`.loop`: :class:`~canest.daemon.loop.Daemon` (the main loop) and :func:`~canest.daemon.loop.run_daemon`.
- :mod:`.status`: the status dict, the status line, the status file and the ``CANEST_STATUS`` values.
- :mod:`.rt`: the frame path's SCHED_FIFO priority.
- :mod:`.writer`, :mod:`.writer_process`: the MCAP log, its rotation and disk floor; the forked writer process.

The buses come from the live frame source :mod:`canest.io.live` (shared with ``canest monitor``).
"""
