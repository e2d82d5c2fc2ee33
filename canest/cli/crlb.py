"""``canest crlb``: the Cramér–Rao lower bound of the friction estimate (thesis sec. 3.6.2).

A thin layer over :func:`canest.estimators.crlb.crlb_table`. ``--util`` is the thesis's friction
utilization ``|F_x|/F_z`` (the share of the normal load, in (0, mu)), not the share
``|F_x|/(mu F_z)`` of the friction limit that the planner and the friction estimator use.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from ..errors import InputError

#: default ``--util``: these shares of mu (at mu = 1 the thesis's Table 3.1 columns)
DEFAULT_UTIL_SHARES = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
DEFAULT_SAMPLES = "10,60,110,160,210,260,310,360,410,460"

QUANTITIES = {
    "std_mu": ("std of μ (-)", "{:.4f}"),
    "ci95_mu": ("95 % half-width of μ, 1.96·std (-)", "{:.4f}"),
    "std_slip_stiffness": ("std of C (N/-)", "{:.0f}"),
    "ci95_slip_stiffness": ("95 % half-width of C, 1.96·std (N/-)", "{:.0f}"),
}

EPILOG = """\
UTIL is the thesis's friction utilization |F_x|/F_z, the share of the normal load the tyre carries
at the end of the ramp, in (0, mu): at mu = 0.3 the thesis tabulates 0.1 and 0.2, and at mu = 1.15
a utilization of 0.8 is about 70 % of the friction limit. A UTIL >= mu is unreachable (the tyre
carries at most mu F_z) and an error. The share of the friction limit is UTIL / mu.

The slip ratio rises linearly from 0 to the slip at which |F_x|/F_z reaches UTIL:
  sigma[k] = k * sigma_max / (N - 1), k = 0..N-1,
  sigma_max = (3 mu F_z / C) (1 - (1 - UTIL / mu)^(1/3)).
The force is the brush model (eq. 3.36) plus white Gaussian noise of variance NOISE_VAR; F_z is
constant. The sample at zero slip carries no information, so N = 2 leaves mu and C unidentifiable
(infinite bound; null in --json). Reported: sqrt([I^-1]_ii), the lower bound on the standard deviation of any unbiased
estimator of mu and C; the thesis tables quote the 95 % interval, i.e. 1.96 times this
(see --show ci95_mu).

examples (the thesis setting, Tables 3.1 and 3.2):
  canest crlb --mu 1.0 --slip-stiffness 110000 --fz 7400 --noise-var 8500 \\
      --util 0.3,0.4,0.5,0.6,0.7,0.8 --samples 10,60,110,160,210,260,310,360,410,460 --json
  canest crlb --mu 0.3 --util 0.1,0.2
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "crlb", help="Cramér–Rao lower bound of the friction (mu) and slip-stiffness estimates",
        description="Cramér–Rao lower bound of the brush-model parameters (mu, C) estimated from\n"
                    "N force samples on a linear slip ramp up to a maximum friction utilization\n"
                    "(Albinsson 2015, sec. 3.6.2 and Appendix A). One result per (samples, util) "
                    "pair.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mu", default="1.0", metavar="MU",
                   help="true maximum tyre-road friction coefficient mu, dimensionless, > 0 "
                        "(default: 1.0, thesis)")
    p.add_argument("--slip-stiffness", default="110000", metavar="C",
                   help="true longitudinal slip stiffness C_Fsigma_x in N per unit slip ratio (N/-), "
                        "> 0 (default: 110000, thesis, one axle)")
    p.add_argument("--fz", default="7400", metavar="FZ",
                   help="constant vertical load F_z in N, > 0 (default: 7400, thesis, one axle)")
    p.add_argument("--noise-var", default="8500", metavar="VAR",
                   help="variance sigma^2 of the white Gaussian noise on the force in N^2, > 0 "
                        "(default: 8500, thesis)")
    p.add_argument("--util", default=None, metavar="U1,U2,...",
                   help="comma-separated maximum friction utilizations |F_x|/F_z (the thesis's: "
                        "share of the normal load) reached at the end of the ramp, each in the "
                        "open interval (0, mu), dimensionless (default: "
                        + ",".join(f"{u:g}" for u in DEFAULT_UTIL_SHARES)
                        + " times mu, i.e. those values at mu = 1)")
    p.add_argument("--samples", default=DEFAULT_SAMPLES, metavar="N1,N2,...",
                   help="comma-separated numbers of force samples N on the ramp, whole numbers "
                        f">= 2 (default: {DEFAULT_SAMPLES})")
    p.add_argument("--json", action="store_true",
                   help='print one JSON object {"rows": [{"samples", "util", "std_mu", '
                        '"std_slip_stiffness"}, ...]} (util = |F_x|/F_z as given to --util, '
                        "std_mu dimensionless, std_slip_stiffness in N/-) instead of tables")
    p.add_argument("--show", default="std_mu,ci95_mu", metavar="Q1,Q2,...",
                   help="tables to print without --json, comma-separated from: "
                        + ", ".join(f"{k} ({v[0]})" for k, v in QUANTITIES.items()).replace("%", "%%")
                        + " (default: std_mu,ci95_mu)")
    p.set_defaults(func=run)


def _split(option: str, text: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",")]
    if not items or any(s == "" for s in items):
        raise InputError(f"{option}: expected a comma-separated list like 1,2,3 without empty "
                         f"items, got {text!r}")
    return items


def default_utils(mu: float) -> list[float]:
    """The default ``--util`` list: ``DEFAULT_UTIL_SHARES`` of ``mu``, rounded to 6 decimals."""
    return [round(share * mu, 6) for share in DEFAULT_UTIL_SHARES]


def parse_utils(text: str, mu: float) -> list[float]:
    """``--util``: the thesis's utilizations ``|F_x|/F_z``, each in (0, mu)."""
    from ..estimators.crlb import check_util

    return [check_util(s, mu, "--util", "--mu ") for s in _split("--util", text)]


def parse_samples(text: str) -> list[int]:
    out = []
    for s in _split("--samples", text):
        try:
            n = int(s)
        except ValueError:
            raise InputError(f"--samples: {s!r} is not a whole number (list: {text!r})") from None
        if n < 2:
            raise InputError(f"--samples: need at least 2 samples on the ramp, got {s}")
        out.append(n)
    return out


def _num(x: float):
    """JSON has no infinity: an unbounded std (N = 2: one informative sample) becomes null."""
    return float(x) if math.isfinite(x) else None


def run(args) -> int:
    from ..estimators.crlb import check_positive, crlb_table, table_grid

    mu = check_positive("--mu", args.mu)
    c = check_positive("--slip-stiffness", args.slip_stiffness)
    fz = check_positive("--fz", args.fz)
    noise_var = check_positive("--noise-var", args.noise_var)
    utils = default_utils(mu) if args.util is None else parse_utils(args.util, mu)
    samples = parse_samples(args.samples)
    show = _split("--show", args.show)
    unknown = [q for q in show if q not in QUANTITIES]
    if unknown:
        raise InputError(f"--show: unknown table(s) {', '.join(unknown)} "
                         f"(choose from {', '.join(QUANTITIES)})")
    rows = crlb_table(mu, c, fz, noise_var, utils, samples)
    if args.json:
        out = {"rows": [{"samples": r["samples"], "util": r["util"], "std_mu": _num(r["std_mu"]),
                         "std_slip_stiffness": _num(r["std_slip_stiffness"])} for r in rows]}
        json.dump(out, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0

    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"CRLB, brush model eq. 3.36: mu = {mu:g}, C = {c:g} N/-, F_z = {fz:g} N, "
                  f"noise variance = {noise_var:g} N² (std {math.sqrt(noise_var):.1f} N); "
                  "N samples on a slip ramp from 0 to the slip of the max. friction utilization. "
                  "Rows: N, columns: max. utilization |F_x|/F_z (in brackets: its share "
                  "|F_x|/(mu F_z) of the friction limit).", highlight=False)
    for q in show:
        title, fmt = QUANTITIES[q]
        s_list, u_list, grid = table_grid(rows, q)
        console.print(f"\n[bold]{q}[/bold]: {title}")
        t = Table()
        t.add_column("N \\ util", justify="right")
        for u in u_list:
            t.add_column(f"{u:g} ({u / mu:.3g})", justify="right")
        for n, line in zip(s_list, grid):
            t.add_row(str(n), *(fmt.format(x) for x in line))
        console.print(t)
    return 0
