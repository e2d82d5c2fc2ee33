"""What the command line imports: parsing alone, and a replay of a small candump file, leave the
packages they do not use unloaded (the start-up cost; ``benchmarks/startup.py`` measures it).

Each check runs in a fresh interpreter. A probe finder on ``sys.meta_path`` records which module
first imports each watched package, so a package that arrives through a dependency (python-can
through cantools, asammdf and pandas through python-can) is told apart from one canest imports.
"""
from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, os, sys

WATCH = set(os.environ["PROBE_WATCH"].split(","))
importers = {}


class _Probe:
    '''Finds nothing; notes the module whose code asked for a watched package first.'''

    def find_spec(self, name, path=None, target=None):
        if name in WATCH and name not in importers:
            f = sys._getframe(1)
            while f is not None and (f.f_code.co_filename.startswith("<frozen")
                                     or f.f_globals.get("__name__", "").startswith("importlib")):
                f = f.f_back
            importers[name] = f.f_globals.get("__name__") if f is not None else None
        return None


sys.meta_path.insert(0, _Probe())
if sys.argv[1] == "--import":
    import importlib
    for m in sys.argv[2:]:
        importlib.import_module(m)
    rc = 0
else:
    from canest.cli import main
    try:
        rc = main(sys.argv[1:])
    except SystemExit as e:
        rc = e.code
with open(os.environ["PROBE_OUT"], "w") as fh:
    json.dump({"rc": rc, "modules": sorted(sys.modules), "importers": importers}, fh)
"""

# never needed to parse a command line
HEAVY = ("numpy", "scipy", "pydantic", "cantools", "can", "mcap", "rich", "numba", "asammdf", "pandas",
         "filterpy", "matplotlib", "dask")
# never needed by a candump replay without windows to fit, MCAP output or a progress bar (numba:
# a short replay runs the kernels as Python, canest.kernels.jit)
NOT_FOR_CANDUMP = ("numba", "scipy", "filterpy", "mcap", "rich", "matplotlib", "dask", "jsonschema")
# may come in through cantools (it imports python-can, which imports asammdf and pandas when
# installed), never from canest itself
FOREIGN = ("can", "asammdf", "pandas")


def probe(tmp_path: Path, *args: str, watch=HEAVY + NOT_FOR_CANDUMP, env=None) -> dict:
    out = tmp_path / "probe.json"
    env = dict(os.environ, **(env or {}), PROBE_OUT=str(out), PROBE_WATCH=",".join(sorted(set(watch))))
    env.pop("PYTHONPROFILEIMPORTTIME", None)
    p = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=str(ROOT), env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def small_candump(tmp_path_factory) -> Path:
    """The first 3 s of the shipped coast-down recording (about 2,300 frames)."""
    with gzip.open(ROOT / "recordings" / "coast_down.log.gz", "rt") as fh:
        lines = [next(fh) for _ in range(2300)]
    p = tmp_path_factory.mktemp("startup") / "coast_down_3s.log"
    p.write_text("".join(lines))
    return p


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["replay", "--help"], ["decode", "--help"],
                                  ["run", "--help"], ["simulate", "--help"]])
def test_parsing_imports_nothing_heavy(tmp_path, argv):
    r = probe(tmp_path, *argv)
    assert r["rc"] == 0
    loaded = [m for m in HEAVY if m in r["modules"]]
    assert loaded == [], f"canest {' '.join(argv)} imported {loaded}: {r['importers']}"


def test_candump_replay_leaves_unused_packages_alone(tmp_path, small_candump):
    summary = tmp_path / "summary.json"
    r = probe(tmp_path, "replay", str(small_candump), "-c", str(ROOT / "config" / "demo-ev.toml"),
              "--summary", str(summary), "--no-progress")
    assert r["rc"] == 0
    s = json.loads(summary.read_text())
    assert s["frames"] == 2300 and s["decoded_frames"] > 2000 and s["ticks"] > 250
    loaded = [m for m in NOT_FOR_CANDUMP if m in r["modules"]]
    assert loaded == [], f"a candump replay imported {loaded}: {r['importers']}"
    by_canest = {m: who for m, who in r["importers"].items()
                 if m in FOREIGN and who and who.split(".")[0] == "canest"}
    assert by_canest == {}, f"canest imported {sorted(by_canest)} itself: {by_canest}"
    assert "canest.io.logfile" not in r["modules"] and "canest.io.candump_jit" not in r["modules"]


def test_candump_replay_with_its_dbc_cached_imports_no_cantools(tmp_path, small_candump):
    """With the compiled DBC in the cache (the first replay writes it), a candump replay parses
    no DBC: cantools is not imported, nor python-can, nor what python-can imports (asammdf,
    pandas), and the summary is the first run's."""
    env = {"CANEST_DBC_CACHE": str(tmp_path / "dbc-cache")}
    summaries, runs = [], []
    for i in range(2):
        summary = tmp_path / f"summary{i}.json"
        runs.append(probe(tmp_path, "replay", str(small_candump), "-c", str(ROOT / "config" / "demo-ev.toml"),
                          "--summary", str(summary), "--no-progress", env=env))
        assert runs[-1]["rc"] == 0
        s = json.loads(summary.read_text())
        s.pop("wall_time_s")
        summaries.append(s)
    assert "cantools" in runs[0]["modules"]              # the first replay parsed the DBC
    loaded = [m for m in ("cantools", "can", "asammdf", "pandas") + NOT_FOR_CANDUMP if m in runs[1]["modules"]]
    assert loaded == [], f"a cached candump replay imported {loaded}: {runs[1]['importers']}"
    assert summaries[0] == summaries[1] and summaries[1]["decoded_frames"] > 2000


def test_replay_modules_import_no_reader_or_fit_library(tmp_path):
    """The modules a replay runs import none of python-can, cantools, mcap, numba, rich: each is
    imported where it is used (a DBC loaded, an MCAP written, a python-can format read)."""
    mods = ["canest.pipeline", "canest.io.sources", "canest.io.candump", "canest.io.mcap", "canest.decode",
            "canest.estimators.chain", "canest.signals", "canest.stream", "canest.config", "canest.cli.replay"]
    watch = ("can", "cantools", "mcap.writer", "numba", "rich", "asammdf", "pandas", "scipy")
    r = probe(tmp_path, "--import", *mods, watch=watch)
    loaded = [m for m in watch if m in r["modules"]]
    assert loaded == [], f"importing {mods} loaded {loaded}: {r['importers']}"


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv", ".blf", ".db"])
def test_array_readers_replay_without_python_can(tmp_path, small_candump, suffix):
    """A recording of plain data frames in a format canest reads as arrays: canest itself imports
    neither python-can nor asammdf for it (cantools may import python-can)."""
    from canest.frame import FrameBatch
    from canest.io.sources import iter_recording
    from canest.io.writers import write_log

    rec = tmp_path / f"coast{suffix}"
    write_log(rec, FrameBatch.concat([r.batch for r in iter_recording(small_candump)]))
    summary = tmp_path / "summary.json"
    r = probe(tmp_path, "replay", str(rec), "-c", str(ROOT / "config" / "demo-ev.toml"),
              "--summary", str(summary), "--no-progress")
    assert r["rc"] in (0, 1)             # CSV and SQLite warn about their missing channel column
    assert json.loads(summary.read_text())["frames"] == 2300
    by_canest = {m: who for m, who in r["importers"].items()
                 if m in FOREIGN and who and who.split(".")[0] == "canest"}
    assert by_canest == {}, f"canest imported {sorted(by_canest)} itself: {by_canest}"
    assert "canest.io.logfile" not in r["modules"]
