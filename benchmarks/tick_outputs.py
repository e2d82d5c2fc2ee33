"""Record and compare every estimator output of every shipped recording (a refactoring check).

``record DIR`` runs, for each recording of ``benchmarks/tick_cost.py``'s list (relative to the
current directory, so a snapshot of the tree can be checked), ``canest replay REC -c CFG --summary
--out --no-signals`` and keeps:

- ``NAME.summary.json``: the replay summary;
- ``NAME.estimates.jsonl.gz``: every ``/estimates/*`` record of the MCAP (topic, log time, JSON);
- ``NAME.trace.gz``: every ``Estimate`` of every tick at full precision (``repr`` of the floats, so
  NaN and ±inf are told apart), from the same tick inputs the replay builds, stepped by
  ``EstimatorChain.step_block`` over all ticks as one block (``--via block``, the default) or by
  ``EstimatorChain.step`` tick by tick (``--via step``).

``compare REF DIR`` says whether two recorded sets are identical: the summaries as JSON objects
(``wall_time_s`` excepted), the MCAP records and traces line by line. With ``--rel-tol`` numbers
may differ by that much relative (and ``--abs-tol`` that much absolute, for values near zero) (for a change that only moves the last bits; say why when using
it). Exit status 0: identical (or within the tolerance), 1: they differ (the first differences
are printed).

Usage: cd TREE && PYTHONPATH=TREE python benchmarks/tick_outputs.py record OUT
       python benchmarks/tick_outputs.py compare REF OUT [--rel-tol 1e-12]
"""
from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tick_cost import build_block, recordings  # noqa: E402


def _trace_lines(loaded, block, via: str):
    """(t, estimator, estimates) of every tick and estimator, in the order a sink gets them."""
    from canest.estimators.chain import EstimatorChain, default_estimators

    chain = EstimatorChain(default_estimators(loaded))
    if via == "step":
        for i, t in enumerate(block.t.tolist()):
            for est_name, ests in chain.step(t, block.inputs(i)):
                yield t, est_name, ests
        return
    blocks = chain.step_block(block)
    for i, t in enumerate(block.t.tolist()):
        for b in blocks:
            ests = b.estimates(i)
            if ests is not None:
                yield t, b.source, ests


def record(out: Path, only=None, via: str = "block") -> None:
    from canest.cli import main as canest_main
    from canest.io.mcap import iter_mcap_records

    out.mkdir(parents=True, exist_ok=True)
    for name, rec, cfg in recordings(Path.cwd()):
        if only and name not in only:
            continue
        rec, cfg = rec.relative_to(Path.cwd()), cfg.relative_to(Path.cwd())
        mcap = out / f"{name}.mcap"
        rc = canest_main(["replay", str(rec), "-c", str(cfg), "--summary",
                          str(out / f"{name}.summary.json"), "--out", str(mcap), "--no-signals",
                          "--no-progress"])
        with gzip.open(out / f"{name}.estimates.jsonl.gz", "wt") as f:
            for topic, _schema, log_time, data in iter_mcap_records(mcap):
                if topic.startswith("/estimates/"):
                    f.write(f"{topic} {log_time} {data.decode()}\n")
        mcap.unlink()
        loaded, block = build_block(rec, cfg)
        h = hashlib.sha256()
        with gzip.open(out / f"{name}.trace.gz", "wt") as f:
            for t, est_name, ests in _trace_lines(loaded, block, via):
                for e in ests:
                    ln = (f"{t!r} {est_name} {e.name} {e.value!r} {e.std!r} {e.valid} "
                          f"{e.t_updated!r} {e.source}\n")
                    f.write(ln)
                    h.update(ln.encode())
        (out / f"{name}.trace.sha256").write_text(h.hexdigest() + "\n")
        print(f"{name}: replay rc {rc}, {len(block)} ticks, trace {h.hexdigest()[:12]}",
              file=sys.stderr)


ABS_TOL = 0.0    # --abs-tol


def _close(a, b, rel: float) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and not isinstance(a, bool):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b or abs(a - b) <= rel * max(abs(a), abs(b)) + ABS_TOL
    return a == b


def _trace_line_close(x: str, y: str, rel: float) -> bool:
    px, py = x.split(), y.split()
    if len(px) != len(py):
        return False
    for a, b in zip(px, py):
        if a == b:
            continue
        try:
            if not _close(float(a), float(b), rel):
                return False
        except ValueError:
            return False
    return True


def compare(ref: Path, new: Path, rel: float = 0.0, show: int = 5) -> int:
    bad = 0
    names = sorted(p.name[:-len(".summary.json")] for p in ref.glob("*.summary.json"))
    for name in names:
        problems = []
        a = json.loads((ref / f"{name}.summary.json").read_text())
        try:
            b = json.loads((new / f"{name}.summary.json").read_text())
        except FileNotFoundError:
            print(f"{name}: missing in {new}")
            bad += 1
            continue
        a.pop("wall_time_s", None)
        b.pop("wall_time_s", None)
        if not (a == b if rel == 0.0 else _close(a, b, rel)):
            keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            problems.append(f"summary differs in {keys}")
        for suffix, close in ((".estimates.jsonl.gz", lambda x, y: _close(
                json.loads(x.split(" ", 2)[2]), json.loads(y.split(" ", 2)[2]), rel)
                and x.split(" ", 2)[:2] == y.split(" ", 2)[:2]),
                (".trace.gz", lambda x, y: _trace_line_close(x, y, rel))):
            with gzip.open(ref / f"{name}{suffix}", "rt") as fa, \
                    gzip.open(new / f"{name}{suffix}", "rt") as fb:
                n = diffs = 0
                for la, lb in zip(fa, fb):
                    n += 1
                    if la != lb and (rel == 0.0 or not close(la, lb)):
                        diffs += 1
                        if diffs <= show:
                            problems.append(f"{suffix} line {n}:\n  ref {la.rstrip()[:300]}\n"
                                            f"  new {lb.rstrip()[:300]}")
                rest_a, rest_b = sum(1 for _ in fa), sum(1 for _ in fb)
                if rest_a or rest_b:
                    problems.append(f"{suffix}: line counts differ (+{rest_a} ref, +{rest_b} new)")
                if diffs:
                    problems.append(f"{suffix}: {diffs} of {n} lines differ")
        if problems:
            bad += 1
            print(f"{name}: DIFFERS")
            for p in problems:
                print("  " + p)
        else:
            print(f"{name}: identical" + (f" (rel tol {rel:g})" if rel else ""))
    print(f"{len(names) - bad} of {len(names)} recordings identical")
    return 1 if bad or not names else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("out")
    r.add_argument("--only", action="append")
    r.add_argument("--via", choices=("block", "step"), default="block",
                   help="EstimatorChain.step_block over all ticks (default) or step per tick")
    c = sub.add_parser("compare")
    c.add_argument("ref")
    c.add_argument("new")
    c.add_argument("--rel-tol", type=float, default=0.0)
    c.add_argument("--abs-tol", type=float, default=0.0,
                   help="and numbers may differ by this much absolute (values near zero)")
    a = ap.parse_args(argv)
    if a.cmd == "record":
        record(Path(a.out), a.only, a.via)
        return 0
    global ABS_TOL
    ABS_TOL = a.abs_tol
    return compare(Path(a.ref), Path(a.new), a.rel_tol)


if __name__ == "__main__":
    sys.exit(main())
