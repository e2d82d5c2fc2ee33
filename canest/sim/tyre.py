"""The truth tyre: a combined-slip Magic Formula (Pacejka), with road friction μ scaling the peak.

The estimators fit the brush model (thesis eq. 3.36); the simulator's tyre is deliberately a
different model, so an estimator is tested against a tyre it cannot describe exactly — as on a
real car (thesis §3.6.2, Figure 3.5).

Equations (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed. 2012, §4.3.2, MF without shifts, turn
slip or camber; κ slip ratio, α slip angle as tan α, F_z load, df_z = (F_z − F_z0)/F_z0):

    pure longitudinal (4.E9–4.E18):
        D_x = μ (1 + p_Dx2 df_z) F_z
        K_x = F_z p_Kx1 exp(p_Kx3 df_z) λ_K          (longitudinal slip stiffness, N per unit κ)
        B_x = K_x / (C_x D_x)
        F_x0 = D_x sin(C_x atan(B_x κ − E_x (B_x κ − atan(B_x κ))))
    pure lateral (4.E19–4.E30):
        D_y = μ (1 + p_Dy2 df_z) F_z
        K_y = p_Ky1 F_z0 sin(2 atan(F_z / (p_Ky2 F_z0))) λ_K     (cornering stiffness, N/rad)
        B_y = K_y / (C_y D_y)
        F_y0 = D_y sin(C_y atan(B_y α − E_y (B_y α − atan(B_y α))))
    combined slip (4.E50–4.E67, cosine weighting functions):
        B_xα = r_Bx1 cos(atan(r_Bx2 κ)),   G_xα = cos(C_xα atan(B_xα α)),   F_x = G_xα F_x0
        B_yκ = r_By1 cos(atan(r_By2 α)),   G_yκ = cos(C_yκ atan(B_yκ κ)),   F_y = G_yκ F_y0

Sign convention (SAE-like, as canest uses everywhere): κ = (ω r − v_cx)/|v_cx| is positive when
driving, F_x > 0 pushes the vehicle forward; α = −v_cy/|v_cx| (tan of the slip angle) and F_y > 0
points to the left. The thesis' σ_x in eq. 3.36 has the opposite sign (F_x = −C σ_x + …).

``forces`` takes a math-like namespace so the same equations serve numpy arrays (analysis, truth
slip stiffness) and Python floats (the simulation kernel, one wheel at a time).
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from .params import TyreParams

MATH = SimpleNamespace(sin=math.sin, cos=math.cos, atan=math.atan, exp=math.exp)
NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, atan=np.arctan, exp=np.exp)


def forces(P: TyreParams, kappa, alpha, fz, mu, kx_scale=1.0, ky_scale=1.0, xp=NUMPY):
    """(F_x, F_y) of the combined-slip Magic Formula; see the module docstring."""
    dfz = (fz - P.fz0) / P.fz0
    dx = mu * (1.0 + P.pdx2 * dfz) * fz
    kx = fz * P.pkx1 * xp.exp(P.pkx3 * dfz) * kx_scale
    bx = kx / (P.cx * dx + 1e-9)
    bk = bx * kappa
    fx0 = dx * xp.sin(P.cx * xp.atan(bk - P.ex * (bk - xp.atan(bk))))
    dy = mu * (1.0 + P.pdy2 * dfz) * fz
    ky = P.pky1 * P.fz0 * xp.sin(2.0 * xp.atan(fz / (P.pky2 * P.fz0))) * ky_scale
    by = ky / (P.cy * dy + 1e-9)
    ba = by * alpha
    fy0 = dy * xp.sin(P.cy * xp.atan(ba - P.ey * (ba - xp.atan(ba))))
    gxa = xp.cos(P.cxa * xp.atan(P.rbx1 * xp.cos(xp.atan(P.rbx2 * kappa)) * alpha))
    gyk = xp.cos(P.cyk * xp.atan(P.rby1 * xp.cos(xp.atan(P.rby2 * alpha)) * kappa))
    return gxa * fx0, gyk * fy0


def scalar_forces(P: TyreParams):
    """``forces`` for one wheel on Python floats, with the coefficients bound as locals (the
    kernel's hot path; tested equal to :func:`forces`)."""
    fz0, cx, pdx2, ex, pkx1, pkx3 = P.fz0, P.cx, P.pdx2, P.ex, P.pkx1, P.pkx3
    cy, pdy2, ey, pky1, pky2 = P.cy, P.pdy2, P.ey, P.pky1, P.pky2
    rbx1, rbx2, cxa, rby1, rby2, cyk = P.rbx1, P.rbx2, P.cxa, P.rby1, P.rby2, P.cyk
    sin, cos, atan, exp = math.sin, math.cos, math.atan, math.exp
    kyn = pky1 * fz0

    def f(kappa: float, alpha: float, fz: float, mu: float, kx_scale: float, ky_scale: float):
        dfz = (fz - fz0) / fz0
        dx = mu * (1.0 + pdx2 * dfz) * fz
        bk = fz * pkx1 * exp(pkx3 * dfz) * kx_scale / (cx * dx + 1e-9) * kappa
        fx0 = dx * sin(cx * atan(bk - ex * (bk - atan(bk))))
        dy = mu * (1.0 + pdy2 * dfz) * fz
        ba = kyn * sin(2.0 * atan(fz / (pky2 * fz0))) * ky_scale / (cy * dy + 1e-9) * alpha
        fy0 = dy * sin(cy * atan(ba - ey * (ba - atan(ba))))
        gxa = cos(cxa * atan(rbx1 * cos(atan(rbx2 * kappa)) * alpha))
        gyk = cos(cyk * atan(rby1 * cos(atan(rby2 * alpha)) * kappa))
        return gxa * fx0, gyk * fy0

    return f


def slip_stiffness(P: TyreParams, fz, alpha=0.0, kx_scale=1.0, xp=NUMPY):
    """∂F_x/∂κ at κ = 0: G_xα(α, κ=0) · K_x — the C_Fσx the brush model (eq. 3.36) estimates.

    Independent of μ: in the Magic Formula B_x C_x D_x = K_x, so μ only moves the peak.
    """
    dfz = (fz - P.fz0) / P.fz0
    kx = fz * P.pkx1 * xp.exp(P.pkx3 * dfz) * kx_scale
    return xp.cos(P.cxa * xp.atan(P.rbx1 * alpha)) * kx


def cornering_stiffness(P: TyreParams, fz, ky_scale=1.0, xp=NUMPY):
    """∂F_y/∂α at α = κ = 0 (N/rad)."""
    return P.pky1 * P.fz0 * xp.sin(2.0 * xp.atan(fz / (P.pky2 * P.fz0))) * ky_scale


def peak_friction(P: TyreParams, fz, mu):
    """Longitudinal peak force / F_z of the pure-slip curve: μ (1 + p_Dx2 df_z)."""
    return mu * (1.0 + P.pdx2 * (fz - P.fz0) / P.fz0)
