"""Start-up cost of the ``canest`` command: what a user waits for before the work begins.

Each command runs in a fresh child process (``python -m canest ...``) and its wall time from
spawn to exit is taken; the median (and the fastest) of ``--runs`` runs is reported, with the
median CPU time (user + system) of the child:

- ``python -c pass`` and ``python -c "import numpy"``: the interpreter, and the one import no
  replay can do without: the floor;
- ``canest --version`` and ``canest replay --help``: parsing only;
- ``canest replay SMALL.log -c config/demo-ev.toml --no-progress``: a candump replay of
  ``--seconds`` of the coast-down scenario (written with ``canest simulate`` into a temporary
  directory), import + start + the few ticks;
- the same replay with ``--tick-hz 1``: import + start with next to no estimator work;
- the 100 Hz replay with ``CANEST_DBC_CACHE=off``: the DBC parsed with cantools (which imports
  python-can, and with it asammdf and pandas where they are installed) rather than its compiled
  messages read from the cache (:mod:`canest.decode.dbc_cache`; the other replays' cache is a
  directory of the run, filled by the warm-up run).

Then the replay runs once more under ``python -X importtime`` and the largest imports are listed:
the self time summed per top-level package, and the top-level imports by cumulative time.
Bytecode is cached in the temporary directory (``PYTHONPYCACHEPREFIX``), as an installed canest
runs from cached bytecode; every command runs once before the timed runs. ``--tree DIR`` runs
another checkout's code (its directory first on ``PYTHONPATH``), so a before/after pair is
measured on the same machine.

Usage: python benchmarks/startup.py [--runs 9] [--seconds 1] [--tree DIR] [--top 12] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import _machine  # noqa: E402  (benchmarks/_machine.py, beside this script)

CONFIG = ROOT / "config" / "demo-ev.toml"


def child_env(tree: Path, pycache: Path, dbc_cache: Path) -> dict:
    """The children's environment: ``tree`` first on the path, and bytecode cached (in
    ``pycache``, so the trees stay clean) even where ``PYTHONDONTWRITEBYTECODE`` is set: an
    installed canest runs from cached bytecode, and compiling its modules every time costs more
    than some of the imports measured. Compiled DBCs are cached in ``dbc_cache``."""
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONPYCACHEPREFIX=str(pycache), CANEST_DBC_CACHE=str(dbc_cache))
    for var in ("PYTHONPROFILEIMPORTTIME", "PYTHONDONTWRITEBYTECODE"):
        env.pop(var, None)
    return env


def wall(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float]:
    """Seconds from spawning ``cmd`` to its exit (it must exit 0), and the CPU seconds (user +
    system) it used: on a loaded machine the wall time waits for the cores, the CPU time less so."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=str(cwd), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr.decode(errors='replace')}")
    return dt, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def small_log(d: Path, seconds: float, env: dict, cwd: Path) -> Path:
    log = d / "coast_down.log"
    subprocess.run([sys.executable, "-m", "canest", "simulate", "--scenario", "coast_down", "--duration",
                    str(seconds), "--out", str(log), "--no-progress"], env=env, cwd=str(cwd), check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return log


def parse_importtime(text: str) -> list[tuple[int, int, int, str]]:
    """``-X importtime`` lines -> (depth, self µs, cumulative µs, module), in the printed order."""
    rows = []
    for ln in text.splitlines():
        if not ln.startswith("import time:") or "self [us]" in ln:
            continue
        self_us, cum_us, name = ln[len("import time:"):].split("|", 2)
        depth = (len(name) - len(name.lstrip(" ")) - 1) // 2
        rows.append((depth, int(self_us), int(cum_us), name.strip()))
    return rows


def import_report(rows, top: int) -> list[str]:
    per_pkg: dict[str, int] = defaultdict(int)
    for _d, self_us, _c, name in rows:
        per_pkg[name.split(".")[0]] += self_us
    total = sum(per_pkg.values())
    out = [f"Imports of the replay (`-X importtime`): {total / 1e3:.0f} ms in all.", "",
           "| package (self time of its modules) | ms |", "|---|---:|"]
    for pkg, us in sorted(per_pkg.items(), key=lambda kv: -kv[1])[:top]:
        out.append(f"| {pkg} | {us / 1e3:.0f} |")
    out += ["", "| top-level import (cumulative) | ms |", "|---|---:|"]
    for _d, _s, cum, name in sorted((r for r in rows if r[0] == 0), key=lambda r: -r[2])[:top]:
        out.append(f"| {name} | {cum / 1e3:.0f} |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9, help="runs per command; the median counts (default 9)")
    ap.add_argument("--seconds", type=float, default=1.0, help="length of the small recording, s (default 1)")
    ap.add_argument("--tree", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--top", type=int, default=12, help="rows of the import tables (default 12)")
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    a = ap.parse_args(argv)
    tree = a.tree.resolve()
    py = [sys.executable]
    with tempfile.TemporaryDirectory(prefix="canest-startup-") as d:
        env = child_env(tree, Path(d) / "pycache", Path(d) / "dbc-cache")
        no_cache = dict(env, CANEST_DBC_CACHE="off")
        log = small_log(Path(d), a.seconds, env, tree)
        replay = py + ["-m", "canest", "replay", str(log), "-c", str(CONFIG), "--no-progress"]
        cmds = [("`python -c pass`", py + ["-c", "pass"], env),
                ("`python -c \"import numpy\"`", py + ["-c", "import numpy"], env),
                ("`canest --version`", py + ["-m", "canest", "--version"], env),
                ("`canest replay --help`", py + ["-m", "canest", "replay", "--help"], env),
                (f"`canest replay` {a.seconds:g} s candump, 100 Hz ticks", replay, env),
                (f"`canest replay` {a.seconds:g} s candump, `--tick-hz 1`", replay + ["--tick-hz", "1"], env),
                (f"`canest replay` {a.seconds:g} s candump, 100 Hz ticks, `CANEST_DBC_CACHE=off`", replay,
                 no_cache)]
        for _name, cmd, cenv in cmds:  # warm the file cache, the bytecode cache, the DBC cache
            wall(cmd, cenv, tree)
        times: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in cmds}
        for _ in range(max(1, a.runs)):  # interleaved, so a burst of load hits every command alike
            for name, cmd, cenv in cmds:
                times[name].append(wall(cmd, cenv, tree))
        p = subprocess.run(py + ["-X", "importtime"] + replay[1:], env=env, cwd=str(tree),
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=True)
    md = ["| command | median s | fastest s | median CPU s |", "|---|---:|---:|---:|"]
    for name, _, _ in cmds:
        w, c = [t for t, _ in times[name]], [t for _, t in times[name]]
        md.append(f"| {name} | {statistics.median(w):.3f} | {min(w):.3f} | {statistics.median(c):.3f} |")
    md += [""] + import_report(parse_importtime(p.stderr), a.top)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    md += ["", f"{a.runs} runs per command, interleaved; tree {tree}; load average {load:.2f} at the "
           f"end; {_machine.machine()}"]
    text = "\n".join(md)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
