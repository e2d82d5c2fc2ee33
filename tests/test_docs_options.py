"""docs/estimators.md lists every estimator option with its default, as the code has it."""
import importlib
import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parent.parent / "docs" / "estimators.md"
TABLES = {"velocity": ("velocity", "DEFAULTS"), "inertial": ("inertial", "DEFAULTS"),
          "brake_torque": ("brake_torque", "DEFAULTS"), "seatbelt": ("seatbelt", "SEATBELT_DEFAULTS"),
          "tyre_forces": ("tyre_forces", "DEFAULTS"), "planar_inertia": ("seatbelt", "PLANAR_DEFAULTS")}


@pytest.mark.parametrize("section", list(TABLES))
def test_options_list_matches_the_defaults(section):
    module, name = TABLES[section]
    defaults = getattr(importlib.import_module(f"canest.estimators.{module}"), name)
    line = next((ln for ln in DOC.read_text(encoding="utf-8").splitlines()
                 if ln.startswith(f"- `[estimators.{section}]`: ")), None)
    assert line is not None, f"docs/estimators.md has no options line for [estimators.{section}]"
    documented = dict(re.findall(r"`(\w+)` \(((?:[^()]|\([^()]*\))*)\)", line.split(": ", 1)[1]))
    assert documented == {k: repr(v) for k, v in defaults.items()}
