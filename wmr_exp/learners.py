"""Polynomial actor-critic for the velocity-error system ė = f + g τ_o (f = 0), Eqs. (32)-(35),
errata applied ((33): Ŵ̇c = −k_c Γ ω δ / (1 + σ ωᵀΓω)), with the remedies of the literature as
options of the same law (all off reproduces the paper exactly):

* forgetting on Γ with a bound:   Γ̇ = β (1 − ‖Γ‖_F/Γ_max)⁺ Γ − k_c Γ ω ωᵀ Γ / ρ
* covariance resetting:           Γ ← Γ(0) when λ_min(Γ) falls below a threshold (at ticks)
* Bellman-error extrapolation:    the HJB residual is also evaluated at fixed sampled error
                                  points e_k (the model g is known) and drives Ŵc and Γ with
                                  gain k_ce, normalized like the critic.

Basis Φ(e) = [e_v², e_v e_w, e_w²], so V̂ = Ŵcᵀ Φ and τ̂_o = −½ R⁻¹ gᵀ ∇Φᵀ Ŵa.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

# Layout of a learner parameter vector.
LP_KC, LP_KA1, LP_KA2, LP_SIGMA = 0, 1, 2, 3
LP_Q = 4  # 2×2 row-major
LP_R = 8
LP_RINV = 12
LP_BETA, LP_GMAX, LP_FREEZE, LP_KCE, LP_NPTS, LP_RESET = 16, 17, 18, 19, 20, 21
LP_PTS = 24  # LP_NPTS points (e_v, e_w)
MAX_PTS = 121
N_LEARN = LP_PTS + 2 * MAX_PTS
N_BASIS = 3


@njit
def basis(ev, ew):
    return ev * ev, ev * ew, ew * ew


@njit
def actor(ev, ew, wa0, wa1, wa2, g, lp):
    """τ̂_o = −½ R⁻¹ gᵀ ∇Φᵀ Ŵa for g = (g00, g01, g10, g11)."""
    p0 = 2.0 * ev * wa0 + ew * wa1  # ∇Φᵀ Ŵa
    p1 = ev * wa1 + 2.0 * ew * wa2
    q0 = g[0] * p0 + g[2] * p1  # gᵀ ∇Φᵀ Ŵa
    q1 = g[1] * p0 + g[3] * p1
    ri = lp[LP_RINV:LP_RINV + 4]
    return -0.5 * (ri[0] * q0 + ri[1] * q1), -0.5 * (ri[2] * q0 + ri[3] * q1)


@njit
def _residual(ev, ew, wc, wa, g, lp):
    """(τ̂_o, ω, δ) at the error (e_v, e_w)."""
    t0, t1 = actor(ev, ew, wa[0], wa[1], wa[2], g, lp)
    u0 = g[0] * t0 + g[1] * t1  # f + g τ̂_o with f = 0
    u1 = g[2] * t0 + g[3] * t1
    om0, om1, om2 = 2.0 * ev * u0, ew * u0 + ev * u1, 2.0 * ew * u1  # ω = ∇Φ (f + g τ̂_o)
    q, r = lp[LP_Q:LP_Q + 4], lp[LP_R:LP_R + 4]
    cost = ev * (q[0] * ev + q[1] * ew) + ew * (q[2] * ev + q[3] * ew)
    cost += t0 * (r[0] * t0 + r[1] * t1) + t1 * (r[2] * t0 + r[3] * t1)
    delta = cost + wc[0] * om0 + wc[1] * om1 + wc[2] * om2
    return t0, t1, om0, om1, om2, delta


@njit
def rates(ev, ew, wc, wa, gam, g, lp, dwc, dwa, dgam):
    """Write Ŵ̇c, Ŵ̇a, Γ̇ (Γ row-major 3×3) and return (τ̂_o1, τ̂_o2, δ, V̂)."""
    t0, t1, om0, om1, om2, delta = _residual(ev, ew, wc, wa, g, lp)
    vhat = wc[0] * ev * ev + wc[1] * ev * ew + wc[2] * ew * ew
    for i in range(3):
        dwc[i] = 0.0
        dwa[i] = 0.0
    for i in range(9):
        dgam[i] = 0.0
    if lp[LP_FREEZE] != 0.0:
        return t0, t1, delta, vhat
    kc, sigma = lp[LP_KC], lp[LP_SIGMA]
    # Γ is symmetric by construction; the law reads its symmetric part so that integration
    # round-off in the antisymmetric part is never fed back: with forgetting, the
    # antisymmetric part of Γ̇ = βΓ − … would otherwise grow as e^{βt} and, once it is O(1),
    # destroy the positive definiteness of Γ (measured: λ_min(Γ) < 0 after 11 s at β = 2).
    gs = np.empty(9)
    for i in range(3):
        for j in range(3):
            gs[3 * i + j] = 0.5 * (gam[3 * i + j] + gam[3 * j + i])
    gam = gs
    _accumulate(om0, om1, om2, delta, gam, kc, sigma, dwc, dgam)
    npts = int(lp[LP_NPTS])
    if npts > 0:
        k = lp[LP_KCE] / npts
        for j in range(npts):
            e0, e1 = lp[LP_PTS + 2 * j], lp[LP_PTS + 2 * j + 1]
            _, _, a0, a1, a2, dj = _residual(e0, e1, wc, wa, g, lp)
            _accumulate(a0, a1, a2, dj, gam, k, sigma, dwc, dgam)
    beta = lp[LP_BETA]
    if beta > 0.0:
        norm = 0.0
        for i in range(9):
            norm += gam[i] * gam[i]
        fade = 1.0 - math.sqrt(norm) / lp[LP_GMAX]
        if fade > 0.0:
            for i in range(9):
                dgam[i] += beta * fade * gam[i]
    # Actor (33): −k_a1/√(1+ωᵀω) ∇Φ G ∇Φᵀ (Ŵa − Ŵc) δ − k_a2 (Ŵa − Ŵc),  G = g R⁻¹ gᵀ
    ri = lp[LP_RINV:LP_RINV + 4]
    h00 = g[0] * ri[0] + g[1] * ri[2]
    h01 = g[0] * ri[1] + g[1] * ri[3]
    h10 = g[2] * ri[0] + g[3] * ri[2]
    h11 = g[2] * ri[1] + g[3] * ri[3]
    G00 = h00 * g[0] + h01 * g[1]
    G01 = h00 * g[2] + h01 * g[3]
    G10 = h10 * g[0] + h11 * g[1]
    G11 = h10 * g[2] + h11 * g[3]
    d0, d1, d2 = wa[0] - wc[0], wa[1] - wc[1], wa[2] - wc[2]
    p0 = 2.0 * ev * d0 + ew * d1  # ∇Φᵀ (Ŵa − Ŵc)
    p1 = ev * d1 + 2.0 * ew * d2
    s0 = G00 * p0 + G01 * p1
    s1 = G10 * p0 + G11 * p1
    k = lp[LP_KA1] * delta / math.sqrt(1.0 + om0 * om0 + om1 * om1 + om2 * om2)
    ka2 = lp[LP_KA2]
    dwa[0] = -k * (2.0 * ev * s0) - ka2 * d0
    dwa[1] = -k * (ew * s0 + ev * s1) - ka2 * d1
    dwa[2] = -k * (2.0 * ew * s1) - ka2 * d2
    return t0, t1, delta, vhat


@njit
def _accumulate(om0, om1, om2, delta, gam, gain, sigma, dwc, dgam):
    go0 = gam[0] * om0 + gam[1] * om1 + gam[2] * om2
    go1 = gam[3] * om0 + gam[4] * om1 + gam[5] * om2
    go2 = gam[6] * om0 + gam[7] * om1 + gam[8] * om2
    rho = 1.0 + sigma * (om0 * go0 + om1 * go1 + om2 * go2)
    k = gain / rho
    dwc[0] -= k * go0 * delta
    dwc[1] -= k * go1 * delta
    dwc[2] -= k * go2 * delta
    go = (go0, go1, go2)
    for i in range(3):
        for j in range(3):
            dgam[3 * i + j] -= k * go[i] * go[j]


def extrapolation_grid(n: int, extent: float) -> np.ndarray:
    """n×n points on [−extent, extent]² (n = 0: none)."""
    if n <= 0:
        return np.zeros((0, 2))
    s = np.linspace(-extent, extent, n)
    ev, ew = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([ev.ravel(), ew.ravel()])


def min_eig_sym3(gam9) -> float:
    return float(np.linalg.eigvalsh(np.asarray(gam9).reshape(3, 3)).min())
