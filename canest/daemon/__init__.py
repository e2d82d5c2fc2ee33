"""The ``canest run`` daemon.

- :mod:`.loop`: :class:`~canest.daemon.loop.Daemon` (the main loop) and :func:`~canest.daemon.loop.run_daemon`.
- :mod:`.writer`: the MCAP log, its rotation and the forked writer process.
"""
