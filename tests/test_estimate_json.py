"""The estimates of a block of ticks written a column at a time: the same MCAP messages, in the
same order and bytes, as written tick by tick."""
import math
from pathlib import Path

import numpy as np
import pytest

from canest.config import load_config
from canest.io.estimate_json import block_bodies, number_texts
from canest.io.mcap import McapSink, iter_mcap_records
from canest.pipeline import replay

ROOT = Path(__file__).resolve().parents[1]


class _TickByTick(McapSink):
    """An MCAP sink that takes the estimates tick by tick (write_block's fallback)."""
    write_estimate_blocks = None


def _estimate_records(path):
    return [(topic, t, data) for topic, _schema, t, data in iter_mcap_records(path)
            if topic.startswith("/estimates/")]


@pytest.mark.parametrize("rec, cfg", [("excitation_dry.log.gz", "demo-ev.toml"),
                                      ("rav4/can.log", "rav4.toml")])
def test_a_block_of_estimates_is_the_messages_written_tick_by_tick(tmp_path, rec, cfg):
    loaded = load_config(ROOT / "config" / cfg)
    out = {}
    for name, cls in (("blocks", McapSink), ("ticks", _TickByTick)):
        path = tmp_path / f"{name}.mcap"
        replay(ROOT / "recordings" / rec, loaded, sink=cls(path), write_signals=False)
        out[name] = _estimate_records(path)
    assert len(out["blocks"]) > 1000
    assert out["blocks"] == out["ticks"]


def test_number_texts_are_float_repr_and_null():
    col = np.array([0.1, -0.0, 1e-320, math.nan, math.inf, -math.inf, 123456789.125, 1e22])
    assert number_texts(col) == ["0.1", "-0.0", "1e-320", "null", "null", "null",
                                 "123456789.125", "1e+22"]


def test_a_tick_without_an_estimate_leaves_it_out():
    """valid -1: not published at that tick; a tick with none published has no message."""
    data = np.full((3, 2, 4), math.nan)
    data[0] = [[1.5, 0.5, 1.0, 2.0], [2.5, math.nan, 0.0, 2.0]]
    data[1] = [[1.5, 0.5, -1.0, 2.0], [3.0, 0.25, 1.0, 2.5]]
    data[2, :, 2] = -1.0
    bodies = block_bodies(("a", "b"), data, lambda s: '"%s"' % s)
    assert bodies == [
        '"a":{"value":1.5,"std":0.5,"valid":true,"t_updated":2.0},'
        '"b":{"value":2.5,"std":null,"valid":false,"t_updated":2.0}',
        '"b":{"value":3.0,"std":0.25,"valid":true,"t_updated":2.5}',
        None]
