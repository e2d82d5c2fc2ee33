"""The ``/estimates/<estimator>`` JSON of a block of ticks, a column at a time.

:meth:`JsonChannels.write_estimates <canest.io.json_channels.JsonChannels.write_estimates>`
formats one tick's estimates; replay hands its sink a block of ticks
(:func:`canest.estimators.blocks.write_block`), whose block steps hold their estimates as columns
(:class:`~canest.estimators.blocks.EstimateBlock` ``data``: value, std, valid, t_updated). Here
each column is turned into text at once (``float.__repr__`` mapped over it, ``null`` where not
finite) and each tick's estimates joined: the same bytes as the per-tick formatting, which the
tests check.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

_frepr = float.__repr__


def number_texts(col: np.ndarray) -> list[str]:
    """The JSON text of each number of ``col``: ``float.__repr__``, ``null`` where not finite."""
    out = list(map(_frepr, col.tolist()))
    for i in np.flatnonzero(~np.isfinite(col)).tolist():
        out[i] = "null"
    return out


def block_bodies(names, data: np.ndarray, jstr: Callable[[str], str]) -> list[Optional[str]]:
    """Each tick's ``"estimates"`` object body (``"name":{...},...``) of a block step's ``data``
    (``n × K × 4``), None at a tick that published none; an estimate not published at a tick
    (valid -1) is left out of it."""
    n, k = data.shape[0], data.shape[1]
    code = data[:, :, 2]
    cols = []
    for j, name in enumerate(names):
        head = jstr(name) + ':{"value":'
        valid = np.where(code[:, j] == 1.0, '"valid":true', '"valid":false').tolist()
        cols.append([f'{head}{v},"std":{s},{b},"t_updated":{u}}}' for v, s, b, u in zip(
            number_texts(data[:, j, 0]), number_texts(data[:, j, 1]), valid,
            number_texts(data[:, j, 3]))])
    there = code != -1.0
    if k and bool(there.all()):
        return [",".join(row) for row in zip(*cols)]
    out: list[Optional[str]] = []
    for i, row in enumerate(zip(*cols) if k else [()] * n):
        keep = [txt for txt, ok in zip(row, there[i].tolist()) if ok]
        out.append(",".join(keep) if keep else None)
    return out
