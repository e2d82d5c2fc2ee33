"""``[daemon] rt_priority``: the argument wins, then the config, then $CANEST_RT_PRIORITY, else 0."""
from pathlib import Path

import pytest

from canest.config import ConfigError, load_config
from canest.daemon.rt import resolve_rt_priority

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp_path, extra: str):
    src = (ROOT / "config" / "demo-ev.toml").read_text()
    src = src.replace("../dbc/", str(ROOT / "dbc") + "/")
    p = tmp_path / "c.toml"
    p.write_text(src + f"\n[daemon]\n{extra}\n" if "[daemon]" not in src
                 else src.replace("[daemon]", f"[daemon]\n{extra}", 1))
    return load_config(p)


def test_precedence(tmp_path, monkeypatch):
    monkeypatch.delenv("CANEST_RT_PRIORITY", raising=False)
    unset = _config(tmp_path, "").model.daemon
    assert resolve_rt_priority(None, unset) == 0
    monkeypatch.setenv("CANEST_RT_PRIORITY", "7")
    assert resolve_rt_priority(None, unset) == 7
    set10 = _config(tmp_path, "rt_priority = 10").model.daemon
    assert resolve_rt_priority(None, set10) == 10        # the config beats the environment
    assert resolve_rt_priority(3, set10) == 3            # the command line beats both
    zero = _config(tmp_path, "rt_priority = 0").model.daemon
    assert resolve_rt_priority(None, zero) == 0          # an explicit 0 turns it off


@pytest.mark.parametrize("bad", ["rt_priority = 100", "rt_priority = -1", 'rt_priority = "high"'])
def test_bad_values_are_one_line_errors(tmp_path, bad):
    with pytest.raises(ConfigError, match="daemon.rt_priority"):
        _config(tmp_path, bad)
