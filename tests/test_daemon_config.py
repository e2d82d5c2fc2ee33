"""The [gateway] and [daemon] tables: validated, with defaults that send nothing; existing configs load;
unknown keys are errors naming the key."""
import pytest

from canest.config import ConfigError, load_config

from daemon_helpers import ROOT, write_demo_config


def test_shipped_configs_load_with_safe_defaults():
    for name in ("demo-ev.toml", "rav4.toml"):
        m = load_config(ROOT / "config" / name).model
        assert m.gateway.enabled is False and m.gateway.listen_only is True
        assert m.daemon.rotate_size_mb > 0 and m.daemon.flush_interval_s <= 0.5


@pytest.mark.parametrize("gateway,daemon,expect", [
    ("bogus = 1", "", "gateway.bogus: unknown key"),
    ("", "rotate_every = 5", "daemon.rotate_every: unknown key"),
    ("min_interval_fraction = 2.0", "", "gateway.min_interval_fraction"),
    ("", "rotate_size_mb = -1", "daemon.rotate_size_mb"),
    ("enabled = \"yes\"", "", "gateway.enabled"),
    ("listen_only = \"no\"", "", "gateway.listen_only"),  # never a string that turns TX on
])
def test_bad_gateway_and_daemon_keys_are_named(tmp_path, gateway, daemon, expect):
    with pytest.raises(ConfigError, match=expect.replace(".", r"\.")):
        load_config(write_demo_config(tmp_path, gateway=gateway, daemon=daemon))
