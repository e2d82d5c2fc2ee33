"""The excited axle's force scale from the force balance of the whole vehicle (thesis eq. 3.23),
for :class:`.friction.FrictionEstimator`'s improved fit."""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .friction_fit import _rho as _lag1   # the residuals' lag-1 autocorrelation, as the fits


def axle_scale(o: Mapping[str, Any], bal: np.ndarray) -> dict[str, Any]:
    """The excited axle's force scale from the force balance of the whole vehicle.

    Newton on the body (thesis eq. 3.23 with δ ≈ 0 and no lateral force; drag and rolling
    resistance lumped in ``F_res``): ``m (a_x − β) = F_e + F_h − F_res``. The forces read from the sensors carry scale errors
    ``F̃ = (1 + δ) F`` (motor torque gain, learned brake gain). Over an excitation the speed
    is held, so ``F_h ≈ const − F_e`` and the resistances are constant, and the balance's
    residual ``r = m (a_x − β) − F̃_e − F̃_h = r₀ − (δ_e − δ_h) F_e`` is linear in the
    excited axle's force: its slope (a least-squares line, std with the residuals' AR(1)
    factor) measures the *relative* scale ``d = δ_e − δ_h``. The absolute scale is not
    observable (the mass estimate absorbs it, eq. 3.32), so ``d`` is split by the Gaussian
    posterior of independent priors ``δ_e ~ N(0, σ_e²)``, ``δ_h ~ N(0, σ_h²)`` with
    ``σ`` each axle's published relative force std (``fx_<w>_n``: torque scale, brake-gain
    std)::

        δ_e = σ_e² d / (σ_e² + σ_h² + σ_d²),  var δ_e = σ_e² (σ_h² + σ_d²) / (σ_e² + σ_h² + σ_d²)

    With equal priors half the mismatch is the excited axle's and its std drops by √2; a
    hold axle known worse (a brake gain) leaves more of it to the hold axle. A friction
    brake's gain is learned against the motor torque (eq. 3.26–3.28), so a brake-held
    window shows (almost) no mismatch: the two scales are then one and stay unobserved. A mismatch
    beyond 4 σ of the priors is read as something else (grade change, a wrong mass) and
    not used. Returns ``scale`` (1 + δ_e, divides the excited axle's force), ``scale_std``
    and the diagnostics.
    """
    out: dict[str, Any] = {"scale": 1.0, "scale_std": o["torque_scale_std"], "used": False}
    if len(bal) == 0:
        out["reason"] = "no samples"
        return out
    fe, sfe, fh, sfh, acc, m = bal.T
    ok = np.isfinite(fe) & np.isfinite(fh) & np.isfinite(acc) & np.isfinite(m)
    if np.count_nonzero(ok) < o["min_samples"]:
        out["reason"] = "the holding axle's force is unknown"
        return out
    fe, sfe, fh, sfh, acc, m = (x[ok] for x in (fe, sfe, fh, sfh, acc, m))

    def rel_std(f, sf):   # the relative std of an axle's force where it is largest
        k = int(np.argmax(np.abs(f)))
        r = sf[k] / abs(f[k]) if abs(f[k]) > 0 and math.isfinite(sf[k]) else math.nan
        return float(np.clip(r, 0.005, 0.5)) if math.isfinite(r) else o["torque_scale_std"]

    s_e, s_h = rel_std(fe, sfe), rel_std(fh, sfh)
    r = m * acc - fe - fh
    from scipy.stats import linregress   # only here: scipy.stats takes ~1 s to import
    lr = linregress(fe, r)
    res = r - (lr.intercept + lr.slope * fe)
    rho = _lag1(res)
    d = -float(lr.slope)
    s_d = float(lr.stderr) * math.sqrt((1.0 + rho) / (1.0 - rho))
    S = s_e ** 2 + s_h ** 2 + s_d ** 2
    out.update(mismatch=d, mismatch_std=s_d, prior_std_excited=s_e, prior_std_hold=s_h,
               samples=int(fe.size))
    if not (math.isfinite(d) and math.isfinite(s_d)):
        out["reason"] = "no fit"
        return out
    if abs(d) > 4.0 * math.sqrt(S):
        out["reason"] = "mismatch implausible"
        return out
    de = s_e ** 2 * d / S
    out.update(scale=1.0 + de, scale_std=math.sqrt(s_e ** 2 * (s_h ** 2 + s_d ** 2) / S),
               used=True, reason="")
    return out
