"""The CRLB tables of thesis sec. 3.6.2 for the thesis setting, with a Monte-Carlo check of the
least-squares brush fit against the bound; writes ``docs/crlb.md``.

    python benchmarks/crlb_table.py            # print and write docs/crlb.md
    python benchmarks/crlb_table.py --runs 200 --out -   # print only

The bound is :func:`canest.estimators.crlb.crlb_table` (the same numbers as
``canest crlb --json``); the Monte Carlo draws brush-model data (eq. 3.36) on the same slip ramp
with white Gaussian force noise and fits it with :func:`canest.estimators.tyres.brush_fit.fit_brush`.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy

from canest.estimators.crlb import Z95, crlb, crlb_at_util, crlb_table, slip_ramp, table_grid
from canest.estimators.tyres.brush import brush_fx, sliding_slip
from canest.estimators.tyres.brush_fit import MU_BOUNDS, fit_brush

MU, C, FZ, VAR = 1.0, 110000.0, 7400.0, 8500.0
UTILS = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
MU_LOW, UTILS_LOW = 0.3, [0.1, 0.2]          # the thesis's low-friction table (Table 3.2)
MU_EXAMPLE, UTIL_EXAMPLE = 1.15, 0.8         # the thesis's measured example (sec. 3.6.2)
SAMPLES = [10, 60, 110, 160, 210, 260, 310, 360, 410, 460]
MC_CELLS = [(10, 0.3), (10, 0.8), (60, 0.7), (110, 0.3), (110, 0.5), (360, 0.7), (460, 0.4),
            (460, 0.7)]
COMMAND = ("canest crlb --mu 1.0 --slip-stiffness 110000 --fz 7400 --noise-var 8500 "
           "--util 0.3,0.4,0.5,0.6,0.7,0.8 --samples 10,60,110,160,210,260,310,360,410,460")
COMMAND_LOW = ("canest crlb --mu 0.3 --slip-stiffness 110000 --fz 7400 --noise-var 8500 "
               "--util 0.1,0.2 --samples 10,60,110,160,210,260,310,360,410,460")
MU_MEASURED = 1.0                            # the thesis's fit to the measured ramp (sec. 3.6.2)


def monte_carlo(n: int, util: float, runs: int, rng: np.random.Generator) -> dict:
    s = slip_ramp(MU, C, FZ, util, n)
    f = brush_fx(s, MU, C, FZ)
    fits = [fit_brush(s, f + rng.normal(0.0, math.sqrt(VAR), n), FZ) for _ in range(runs)]
    mu_hat = np.array([r.mu for r in fits])
    c_hat = np.array([r.slip_stiffness for r in fits])
    b = crlb(MU, C, FZ, VAR, util, n)
    return {"samples": n, "util": util, "crlb_std_mu": b.std_mu,
            "mc_std_mu": float(mu_hat.std(ddof=1)), "bias_mu": float(mu_hat.mean() - MU),
            "rmse_mu": float(np.sqrt(np.mean((mu_hat - MU) ** 2))),
            "var_ratio": float(mu_hat.var(ddof=1) / b.std_mu ** 2),
            "crlb_std_c": b.std_slip_stiffness, "mc_std_c": float(c_hat.std(ddof=1)),
            "fit_std_mu": float(np.median([r.std_mu for r in fits])),
            "at_bound": float(np.mean([r.at_bound for r in fits]))}


def md_grid(rows, key: str, fmt: str, mu: float = MU) -> str:
    samples, utils, grid = table_grid(rows, key)
    if mu == 1.0:
        head = "| N \\ util | " + " | ".join(f"{u:g}" for u in utils) + " |"
    else:
        head = ("| N \\ util (util/μ) | "
                + " | ".join(f"{u:g} ({u / mu:.3f})" for u in utils) + " |")
    sep = "|---:|" + "---:|" * len(utils)
    body = [f"| {n} | " + " | ".join(fmt.format(x) for x in line) + " |"
            for n, line in zip(samples, grid)]
    return "\n".join([head, sep, *body])


def reading_lines(rows_low) -> list[str]:
    """The low-μ columns read both ways: as |F_x|/F_z (thesis) and as |F_x|/(μF_z)."""
    out = ["| N | util | std μ, util = \\|F_x\\|/F_z (thesis) | std μ, util read as "
           "\\|F_x\\|/(μF_z) | ratio |", "|---:|---:|---:|---:|---:|"]
    for r in rows_low:
        if r["samples"] not in (10, 110, 460):
            continue
        other = crlb(MU_LOW, C, FZ, VAR, r["util"], r["samples"]).std_mu
        out.append(f"| {r['samples']} | {r['util']:g} | {r['std_mu']:.4f} | {other:.4f} | "
                   f"{other / r['std_mu']:.1f} |")
    return out


MEANINGS = """## Friction utilization: two meanings

- **The thesis's utilization, `util = |F_x|/F_z`**: the share of the normal load the tyre carries
  at the end of the ramp, in (0, μ). Its μ = 0.3 table has the columns 0.1 and 0.2, and sec. 3.6.2
  says that at μ ≈ 1.15 "a friction utilization of 0.8 corresponds to around 70 % of the maximum
  friction coefficient". `canest crlb --util`, the `util` of its `--json` rows and
  `canest.estimators.crlb.crlb_at_util` / `crlb_table` use this one.
- **The share of the friction limit, `util_of_mu = |F_x|/(μF_z) = util/μ`**, in (0, 1). The
  excitation planner (`min_utilization`, `max_utilization`) and the friction estimator
  (`max_utilization` of a window, [friction.md](friction.md)) use this one;
  `canest.estimators.crlb.crlb(mu, C, F_z, σ², util_of_mu, N)` and `slip_ramp` take it.

At μ = 1 the two are the same number, so the μ = 1 tables below hold for both. Every result
(`CrlbResult`, the `crlb_table` rows) carries both `util` and `util_of_mu`. A `util` at or above
μ cannot be reached — the brush tyre carries at most μF_z — and is an error
(`canest crlb` exits with 2 and a one-line message naming `--util` and `--mu`).

Eq. 3.36 is F_x = μF_z·h(Cσ_x/(3μF_z)): with F_z and the noise fixed, the std of μ depends on
util/μ and N only, not on μ or C. A table for μ = 0.3 at util 0.2 is therefore the μ = 1 table at
util 0.667, and the same number read the other way round — 0.1 as a share of μF_z instead of F_z —
ends the ramp 1/μ ≈ 3.3 times lower on the force curve (the table for μ = 0.3 below).

## The command

    canest crlb [--mu MU] [--slip-stiffness C] [--fz FZ] [--noise-var VAR]
                [--util U1,U2,...] [--samples N1,N2,...] [--json | --show Q1,Q2,...]

`--util` takes util = |F_x|/F_z, each in (0, MU); its default is 0.3, 0.4, … 0.8 times MU (the
μ = 1 columns below). `--samples` takes whole numbers N ≥ 2. `--json` prints
`{"rows": [{"samples", "util", "std_mu", "std_slip_stiffness"}, ...]}`, samples-major, `util`
as given to `--util`, the std as √[I⁻¹]_ii (null where the bound is infinite, N = 2). Without
`--json` it prints the tables named by `--show` (`std_mu`, `ci95_mu`, `std_slip_stiffness`,
`ci95_slip_stiffness`), each column headed by util and, in brackets, util/μ.

"""


def render_head() -> str:
    """Title, signal model, the thesis setting, both meanings of utilization, the command."""
    return f"""# Cramér–Rao lower bound of the friction estimate

*Generated by `benchmarks/crlb_table.py`; do not edit by hand.*

Albinsson (2015), sec. 3.6.2 and Appendix A: how well can μ (and the slip stiffness C) be
estimated, at best, from N longitudinal-force samples taken while the tyre is driven up to a
maximum friction utilization? The signal model is the brush model, eq. 3.36,

    F_x = -C σ_x + C² σ_x|σ_x| / (3 μ F_z) - C³ σ_x³ / (27 μ² F_z²)

(`canest.estimators.tyres.brush`; it reaches |F_x| = μF_z at the sliding limit σ_sl = 3μF_z/C and stays
there beyond), the measurement is F_x plus white Gaussian noise of variance σ², F_z is constant and
known. The Fisher information is I = (1/σ²) Σ_k ∇F_x(σ_x[k]) ∇F_x(σ_x[k])ᵀ with θ = (μ, C)
(eqs. A.6–A.8) and the bound is var(θ̂_i) ≥ [I⁻¹]_ii (eq. 3.33).

Thesis setting: μ = {MU:g}, C = {C:.0f} N/-, F_z = {FZ:.0f} N (one axle), σ² = {VAR:.0f} N²
(noise std {math.sqrt(VAR):.1f} N). Same numbers as

    {COMMAND} --json

""" + MEANINGS


def render_slip(rows) -> str:
    s_sl = float(sliding_slip(MU, C, FZ))
    slip_max = {u: next(r["slip_max"] for r in rows if r["util"] == u) for u in UTILS}
    nz = crlb(MU, C, FZ, VAR, 0.7, 10, include_zero=False).std_mu / crlb(MU, C, FZ, VAR, 0.7, 10).std_mu
    return f"""## From utilization to the slip range

On the brush curve |F_x|/(μF_z) = 1 - (1 - s)³ with s = Cσ_x/(3μF_z), so the slip at which the
ramp ends is

    σ_max = (3 μ F_z / C) · (1 - (1 - util/μ)^(1/3))

and the N samples are σ_x[k] = k·σ_max/(N - 1), k = 0 … N-1: a linear ramp from zero slip whose
last sample is at the maximum utilization (the thesis: "the number of samples (data points) up to
the maximum friction utilization", Appendix A sums over k = 0 … N-1). The sample at σ_x = 0 carries
no information. The other reading, σ_x[n] = n·σ_max/N for n = 1 … N, gives a bound smaller by a
factor {nz:.3f} at N = 10 and util 0.7, and by less than 1 % from N = 60 on.

Here (μ = 1) σ_sl = {s_sl:.4f}; σ_max = """ + ", ".join(f"{slip_max[u]:.4f} (util {u:g})" for u in UTILS) + f""".

"""


def render_tables(rows) -> str:
    r360 = crlb(MU, C, FZ, VAR, 0.7, 360)
    rows_low = crlb_table(MU_LOW, C, FZ, VAR, UTILS_LOW, SAMPLES)
    ex = crlb_at_util(MU_EXAMPLE, C, FZ, VAR, UTIL_EXAMPLE, 360)
    ratios = [crlb(MU_LOW, C, FZ, VAR, r["util"], r["samples"]).std_mu / r["std_mu"]
              for r in rows_low]
    lo, hi = min(ratios), max(ratios)
    return f"""## What the numbers mean

`std` is √[I⁻¹]_ii, the smallest standard deviation any *unbiased* estimator can have under these
assumptions (a perfect brush-model tyre, exact slip, Gaussian force noise). The thesis describes its
tables as "the 95 % interval that an optimal estimator could reach", while their captions speak of
the CRLB standard deviation of the μ estimate; both are given here: the std (first table, what
`canest crlb --json` reports) and the 95 % half-width ±1.96·std of a Gaussian estimate (second
table). The thesis text says that at util 0.7 and 360 samples μ "could be estimated to within a
few hundredths with 95 % certainty": here 1.96·std = {r360.ci95_mu:.3f} (std {r360.std_mu:.4f}).

### Standard deviation of μ (-)

{md_grid(rows, "std_mu", "{:.4f}")}

### 95 % half-width of μ, 1.96·std (-)

{md_grid(rows, "ci95_mu", "{:.4f}")}

### Standard deviation of C (N/-)

{md_grid(rows, "std_slip_stiffness", "{:.0f}")}

The std falls like 1/√N (the information is a sum over samples) and steeply with utilization: in
the linear region F_x ≈ -Cσ_x carries no information on μ, only the bending of the curve
(terms in 1/μ of eq. 3.36) does. The estimates of μ and C are strongly negatively correlated
(ρ ≈ {r360.corr:.2f} at util 0.7): a higher μ with a lower C fits nearly as well.

### Low friction: μ = 0.3, standard deviation of μ (-)

The columns of the thesis's μ = 0.3 table, util = |F_x|/F_z = 0.1 and 0.2, in brackets the
share util/μ of the friction limit. Same numbers as

    {COMMAND_LOW} --json

{md_grid(rows_low, "std_mu", "{:.4f}", mu=MU_LOW)}

Read as shares of μF_z instead, the same column numbers end the ramp 1/μ ≈ 3.3 times lower
on the force curve, where the curve bends little, and the bound is {lo:.0f}–{hi:.0f} times wider:

{chr(10).join(reading_lines(rows_low))}

The thesis's measured example, μ = {MU_EXAMPLE:g} and util {UTIL_EXAMPLE:g} with 360 samples, is
util/μ = {ex.util_of_mu:.3f} ("around 70 %"): std {ex.std_mu:.4f}, 1.96·std = {ex.ci95_mu:.3f}, against
{r360.std_mu:.4f} in the μ = 1 table at util 0.7, the cell the thesis compares it with.

"""


def _falls_everywhere(rows) -> bool:
    """The std falls down every column (more samples) and along every row (more utilization)."""
    _, _, grid = table_grid(rows, "std_mu")
    g = np.array(grid)
    return bool(np.all(np.diff(g, axis=0) < 0) and np.all(np.diff(g, axis=1) < 0))


def thesis_checks(rows, rows_low) -> list[tuple[str, str, bool]]:
    """Each statement of sec. 3.6.2 with the number computed here and whether it holds."""
    ex = crlb_at_util(MU_EXAMPLE, C, FZ, VAR, UTIL_EXAMPLE, 360)
    r360 = crlb_at_util(MU, C, FZ, VAR, 0.7, 360)
    miss = abs(MU_EXAMPLE - MU_MEASURED)
    return [
        ("μ ≈ 1.15: \"a friction utilization of 0.8 corresponds to around 70 % of the maximum "
         "friction coefficient\"", f"util/μ = {ex.util_of_mu:.3f}", abs(ex.util_of_mu - 0.7) < 0.01),
        ("Table 3.1, util 0.7, 360 samples: μ \"within a few hundredths with 95 % certainty\"",
         f"1.96·std = {r360.ci95_mu:.3f}", 0.01 <= r360.ci95_mu < 0.05),
        ("the measured example itself (μ 1.15, util 0.8, 360 samples) compares with that cell",
         f"1.96·std = {ex.ci95_mu:.3f}, std {100 * (ex.std_mu / r360.std_mu - 1):+.1f} % against it",
         abs(ex.std_mu / r360.std_mu - 1) < 0.05),
        ("μ = 0.3 table: columns 0.1 and 0.2, below μ (util = \\|F_x\\|/F_z)",
         f"util/μ = {0.1 / MU_LOW:.3f}, {0.2 / MU_LOW:.3f}", all(u < MU_LOW for u in UTILS_LOW)),
        ("\"high tyre utilization and a large number of samples should be used\"",
         "std falls along every row and column of both tables",
         _falls_everywhere(rows) and _falls_everywhere(rows_low)),
        ("fitted μ = 1 against 1.15 from ABS braking: \"the actual error is much larger\"",
         f"{miss:.2f} = {miss / ex.ci95_mu:.1f} × the 95 % half-width", miss > 4 * ex.ci95_mu),
    ]


def render_thesis(rows) -> str:
    rows_low = crlb_table(MU_LOW, C, FZ, VAR, UTILS_LOW, SAMPLES)
    lines = ["| thesis, sec. 3.6.2 | here | agrees |", "|---|---|---|"]
    lines += [f"| {s} | {v} | {'yes' if ok else '**no**'} |" for s, v, ok in thesis_checks(rows, rows_low)]
    return """## Against the thesis

What sec. 3.6.2 says about its tables and its measured example, and the numbers computed here
(tests/test_crlb_utilization.py checks the same against eq. 3.36 and eqs. A.6–A.8 written out
in the test):

""" + "\n".join(lines) + "\n\n"


def render_machine(runs: int, seed: int, seconds: float) -> str:
    return f"""## Reproducing

    python benchmarks/crlb_table.py --runs {runs} --seed {seed}

The bounds are deterministic; the Monte Carlo depends on the seed and the NumPy/SciPy versions.
This file: Python {platform.python_version()}, NumPy {np.__version__}, SciPy {scipy.__version__},
{platform.system()} {platform.machine()}, {os.cpu_count()} cores, {seconds:.0f} s.
"""


def render_mc(mc, runs: int, seed: int) -> str:
    mc_lines = ["| N | util | CRLB std μ | fit std μ (MC) | var ratio MC/CRLB | bias μ | "
                "RMSE μ | fit's own std μ (median) | CRLB std C (N/-) | fit std C (MC) | at μ bound |",
                "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for m in mc:
        mc_lines.append(
            f"| {m['samples']} | {m['util']:g} | {m['crlb_std_mu']:.4f} | {m['mc_std_mu']:.4f} | "
            f"{m['var_ratio']:.2f} | {m['bias_mu']:+.4f} | {m['rmse_mu']:.4f} | {m['fit_std_mu']:.4f} | "
            f"{m['crlb_std_c']:.0f} | {m['mc_std_c']:.0f} | {100 * m['at_bound']:.0f} % |")
    se = math.sqrt(2.0 / (runs - 1))
    return f"""## Monte Carlo: the least-squares fit against the bound

For each cell, {runs} noisy copies of the brush-model ramp (seed {seed}) were fitted with
`canest.estimators.tyres.brush_fit.fit_brush`: nonlinear least squares with
μ ∈ ({MU_BOUNDS[0]:g}, {MU_BOUNDS[1]:g}], C > 0 and the noise variance estimated from the residuals —
the (bounded) maximum-likelihood estimator for this noise. "var ratio" is the empirical variance of μ̂ over the
CRLB; its Monte-Carlo standard error is about {se:.2f}·ratio for Gaussian estimates, larger at low
utilization where the estimates have heavy tails. "fit's own std" is the median of the std the fit
reports from σ̂²(JᵀJ)⁻¹.

{chr(10).join(mc_lines)}

Reading it:

- With enough excitation (util ≥ 0.5 or many samples) the fit reaches the bound: variance ratio
  within about 10 % of 1, negligible bias, and the std the fit reports from its Jacobian matches
  the CRLB, so the per-window std a friction estimator publishes is trustworthy there.
- At low utilization with few samples (util 0.3, N = 110) the fit stays clearly above the bound
  (ratio > 1) and overestimates μ: the problem is nonlinear there and the CRLB is reached only
  asymptotically; with more samples (util 0.4, N = 460) the gap closes.
- Where the bound is as wide as the allowed μ range (util 0.3, N = 10: CRLB std ≈ 0.8), estimates
  pile up on the μ bounds. That bounded estimator is biased — the bounds are prior information
  the CRLB does not include, and the CRLB constrains unbiased estimators only — so its variance,
  even its RMSE, can fall *below* the bound. Such a window carries no usable friction
  information either way: the estimate is mostly the bounds talking (`BrushFit.at_bound`).
- The real world is worse than all of this (thesis sec. 3.6.2: the tyre is not a brush model,
  the slip is noisy); the CRLB says which excitations are hopeless, not which are sufficient.
"""


def render(rows, mc, runs: int, seed: int, seconds: float) -> str:
    return (render_head() + render_slip(rows) + render_tables(rows) + render_thesis(rows)
            + render_mc(mc, runs, seed) + "\n" + render_machine(runs, seed, seconds))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000,
                   help="Monte-Carlo runs per cell (default 1000)")
    p.add_argument("--seed", type=int, default=2015, help="random seed (default 2015)")
    p.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "crlb.md"),
                   help="markdown output file, '-' to only print (default: docs/crlb.md)")
    a = p.parse_args(argv)
    if a.runs < 10:
        p.error("--runs must be >= 10")
    t0 = time.perf_counter()
    rows = crlb_table(MU, C, FZ, VAR, UTILS, SAMPLES)
    rng = np.random.default_rng(a.seed)
    mc = [monte_carlo(n, u, a.runs, rng) for n, u in MC_CELLS]
    text = render(rows, mc, a.runs, a.seed, time.perf_counter() - t0)
    print(text, end="")
    if a.out != "-":
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
        print(f"wrote {out} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
