import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
RAV4 = ROOT / "recordings" / "rav4"

# the session's compiled DBCs (canest.decode.dbc_cache) in a directory of its own, not the user's
if "CANEST_DBC_CACHE" not in os.environ:
    os.environ["CANEST_DBC_CACHE"] = tempfile.mkdtemp(prefix="canest-test-dbc-cache-")
    atexit.register(shutil.rmtree, os.environ["CANEST_DBC_CACHE"], True)


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels_cached():
    """numba compiles canest's kernels once per install (about a minute, then cached:
    docs/architecture.md#kernels). Compile them here, in a child process, before any test
    starts a daemon or a long replay that would otherwise pay it within its own time limits.
    Nothing to do with CANEST_JIT=off."""
    if os.environ.get("CANEST_JIT", "auto").strip().lower() == "off":
        return
    code = ("from canest.config import load_config\n"
            "from canest.estimators.chain import compile_kernels\n"
            f"compile_kernels(load_config({str(ROOT / 'config' / 'demo-ev.toml')!r}))\n"
            # the synthetic drive arms the planner: its tick and the plan's finish both ran
            "from canest.kernels import planner\n"
            "assert planner.step.is_compiled and planner.finish.is_compiled\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=1800)


@pytest.fixture
def root():
    return ROOT


@pytest.fixture
def demo_config_path():
    return ROOT / "config" / "demo-ev.toml"


@pytest.fixture
def rav4_config_path():
    return ROOT / "config" / "rav4.toml"


@pytest.fixture
def rav4_log():
    return RAV4 / "can.log"


def write_config(tmp_path: Path, body: str, name: str = "c.toml") -> Path:
    """A config next to copies of the shipped DBCs (so relative paths resolve)."""
    (tmp_path / "dbc").mkdir(exist_ok=True)
    for f in (ROOT / "dbc").glob("*.dbc"):
        shutil.copy(f, tmp_path / "dbc" / f.name)
    p = tmp_path / name
    p.write_text(body)
    return p


VEHICLE = """
[vehicle]
id = "t"
wheelbase_m = 2.77
track_width_m = 1.6
wheel_radius_m = 0.33
cog_height_m = 0.55
mass_kg = 1900.0
cog_to_front_axle_m = 1.35
yaw_inertia_kgm2 = 3000.0
frontal_area_m2 = 2.3
gear_ratio_front = 9.0
gear_ratio_rear = 9.0
steering_ratio = 15.0
[[vehicle.seats]]
name = "driver"
x_m = 1.2
y_m = 0.4
"""


@pytest.fixture(autouse=True, scope="session")
def _learned_state_in_a_temporary_file(tmp_path_factory):
    """Learned parameters of daemons the tests start without --state go to a file of this test
    session, never to the user's ~/.local/state/canest/params.json."""
    old = os.environ.get("CANEST_STATE")
    os.environ["CANEST_STATE"] = str(tmp_path_factory.mktemp("state") / "params.json")
    yield
    if old is None:
        os.environ.pop("CANEST_STATE", None)
    else:
        os.environ["CANEST_STATE"] = old


@pytest.fixture(params=["python", "compiled"])
def kernels(request):
    """The kernels run as Python, then compiled (``CANEST_JIT=auto`` only: otherwise the
    environment chooses for the whole process, and the test is skipped)."""
    from canest.kernels import jit
    if jit.mode() != "auto":
        pytest.skip("CANEST_JIT chooses the kernels for the whole process")
    if request.param == "compiled":
        jit.use_compiled()
    yield request.param
    jit.use_python()
