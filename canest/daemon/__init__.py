"""The ``canest run`` daemon.

- :mod:`.loop`: :class:`~canest.daemon.loop.Daemon` (the main loop) and :func:`~canest.daemon.loop.run_daemon`.
- :mod:`.link`: the per-bus link (open, hand frames to the frame path, reconnect) and the frame path's input (:class:`~canest.daemon.link.Hub`).
- :mod:`.status`: the status dict, the status line, the status file and the ``CANEST_STATUS`` values.
- :mod:`.rt`: the frame path's SCHED_FIFO priority.
- :mod:`.writer`: the MCAP log, its rotation and the forked writer process.
"""
