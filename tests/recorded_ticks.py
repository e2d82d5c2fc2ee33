"""A shipped recording on the 100 Hz tick grid, as ``canest replay`` builds it (batched decode,
the columnar store), for the tests that step kernels over real ticks."""
from __future__ import annotations

import contextlib

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def decoded_recording(loaded, name: str, seconds: float | None = None):
    """``(T, store)``: the tick times (the first ``seconds`` of them, all when None) and the
    :class:`~canest.signals.SeriesStore` of ``recordings/<name>.log.gz`` decoded with ``loaded``."""
    from canest.decode import Decoder
    from canest.io.sources import iter_recording
    from canest.pipeline import REPLAY_BATCH, tick_grid
    from canest.signals import SeriesStore

    decoder = Decoder.from_config(loaded)
    store = SeriesStore(loaded, decoder)
    times = []
    for res in iter_recording(ROOT / "recordings" / f"{name}.log.gz", min_batch=REPLAY_BATCH):
        if len(res.batch):
            times.append(res.batch.timestamp)
            for c in decoder.decode_batch(res.batch):
                store.add(c)
    T = tick_grid(np.sort(np.concatenate(times)), 100.0)
    if seconds is not None:
        T = T[T <= T[0] + seconds]
    return T, store


def compiled(kernel):
    """``kernel``'s compiled function (the test fails where numba cannot compile it)."""
    fn = kernel.compiled()
    assert fn is not None, f"numba cannot compile {kernel.__name__}"
    return fn


@contextlib.contextmanager
def kernel_path(kernel, kind: str):
    """``kernel`` runs as Python (``"python"``) or compiled, whatever CANEST_JIT says, inside."""
    saved = kernel._fn
    kernel._fn = kernel.python() if kind == "python" else compiled(kernel)
    try:
        yield
    finally:
        kernel._fn = saved


def recording_block(loaded, name: str, seconds: float | None = None):
    """The first ``seconds`` of a shipped recording as one :class:`TickBlock` over the default
    chain's roles (what replay's block steps get)."""
    from canest.estimators.blocks import TickBlock
    from canest.estimators.chain import EstimatorChain, default_estimators

    T, store = decoded_recording(loaded, name, seconds)
    roles = [r for r in EstimatorChain(default_estimators(loaded)).roles if r in loaded.roles]
    n, m = len(T), len(roles)
    vals, valid, ages = np.empty((n, m)), np.empty((n, m), np.int8), np.empty((n, m))
    for j, r in enumerate(roles):
        vals[:, j], valid[:, j], ages[:, j] = store.sample(r, T)
    return TickBlock(T, roles, vals, valid, ages)
