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
def actor(ev, ew, wa0, wa1, wa2, g, lp, o=0):
    """τ̂_o = −½ R⁻¹ gᵀ ∇Φᵀ Ŵa for g = (g00, g01, g10, g11).

    The learner's parameters are lp[o:o + N_LEARN]: the closed loop passes its whole parameter
    array (a slice would be a view, reference-counted at every call; see plant.gain)."""
    p0 = 2.0 * ev * wa0 + ew * wa1  # ∇Φᵀ Ŵa
    p1 = ev * wa1 + 2.0 * ew * wa2
    q0 = g[0] * p0 + g[2] * p1  # gᵀ ∇Φᵀ Ŵa
    q1 = g[1] * p0 + g[3] * p1
    ri = (lp[o + LP_RINV], lp[o + LP_RINV + 1], lp[o + LP_RINV + 2], lp[o + LP_RINV + 3])
    return -0.5 * (ri[0] * q0 + ri[1] * q1), -0.5 * (ri[2] * q0 + ri[3] * q1)


@njit
def _residual(ev, ew, wc, wa, g, lp, o=0):
    """(τ̂_o, ω, δ) at the error (e_v, e_w)."""
    t0, t1 = actor(ev, ew, wa[0], wa[1], wa[2], g, lp, o)
    u0 = g[0] * t0 + g[1] * t1  # f + g τ̂_o with f = 0
    u1 = g[2] * t0 + g[3] * t1
    om0, om1, om2 = 2.0 * ev * u0, ew * u0 + ev * u1, 2.0 * ew * u1  # ω = ∇Φ (f + g τ̂_o)
    q = (lp[o + LP_Q], lp[o + LP_Q + 1], lp[o + LP_Q + 2], lp[o + LP_Q + 3])
    r = (lp[o + LP_R], lp[o + LP_R + 1], lp[o + LP_R + 2], lp[o + LP_R + 3])
    cost = ev * (q[0] * ev + q[1] * ew) + ew * (q[2] * ev + q[3] * ew)
    cost += t0 * (r[0] * t0 + r[1] * t1) + t1 * (r[2] * t0 + r[3] * t1)
    delta = cost + wc[0] * om0 + wc[1] * om1 + wc[2] * om2
    return t0, t1, om0, om1, om2, delta


@njit
def rates(ev, ew, wc, wa, gam, g, lp, d, o=0, do=0):
    """Write (Ŵ̇c, Ŵ̇a, Γ̇) (Γ row-major 3×3) into d[do:do + 15] and return (τ̂_o1, τ̂_o2, δ, V̂).

    wc, wa and gam are indexed only (arrays or tuples); lp[o:o + N_LEARN] are the learner's
    parameters (see `actor`)."""
    t0, t1, om0, om1, om2, delta = _residual(ev, ew, wc, wa, g, lp, o)
    vhat = wc[0] * ev * ev + wc[1] * ev * ew + wc[2] * ew * ew
    for i in range(15):
        d[do + i] = 0.0
    if lp[o + LP_FREEZE] != 0.0:
        return t0, t1, delta, vhat
    kc, sigma = lp[o + LP_KC], lp[o + LP_SIGMA]
    # Γ is symmetric by construction; the law reads its symmetric part so that integration
    # round-off in the antisymmetric part is never fed back: with forgetting, the
    # antisymmetric part of Γ̇ = βΓ − … would otherwise grow as e^{βt} and, once it is O(1),
    # destroy the positive definiteness of Γ (measured: λ_min(Γ) < 0 after 11 s at β = 2).
    gam = _symmetric(gam)
    _accumulate(om0, om1, om2, delta, gam, kc, sigma, d, do)
    npts = int(lp[o + LP_NPTS])
    if npts > 0:
        k = lp[o + LP_KCE] / npts
        for j in range(npts):
            e0, e1 = lp[o + LP_PTS + 2 * j], lp[o + LP_PTS + 2 * j + 1]
            _, _, a0, a1, a2, dj = _residual(e0, e1, wc, wa, g, lp, o)
            _accumulate(a0, a1, a2, dj, gam, k, sigma, d, do)
    beta = lp[o + LP_BETA]
    if beta > 0.0:
        norm = 0.0
        for i in range(9):
            norm += gam[i] * gam[i]
        fade = 1.0 - math.sqrt(norm) / lp[o + LP_GMAX]
        if fade > 0.0:
            for i in range(9):
                d[do + 6 + i] += beta * fade * gam[i]
    # Actor (33): −k_a1/√(1+ωᵀω) ∇Φ G ∇Φᵀ (Ŵa − Ŵc) δ − k_a2 (Ŵa − Ŵc),  G = g R⁻¹ gᵀ
    G00, G01, G10, G11 = _actor_metric(g, lp, o)
    d0, d1, d2 = wa[0] - wc[0], wa[1] - wc[1], wa[2] - wc[2]
    p0 = 2.0 * ev * d0 + ew * d1  # ∇Φᵀ (Ŵa − Ŵc)
    p1 = ev * d1 + 2.0 * ew * d2
    s0 = G00 * p0 + G01 * p1
    s1 = G10 * p0 + G11 * p1
    k = lp[o + LP_KA1] * delta / math.sqrt(1.0 + om0 * om0 + om1 * om1 + om2 * om2)
    ka2 = lp[o + LP_KA2]
    d[do + 3] = -k * (2.0 * ev * s0) - ka2 * d0
    d[do + 4] = -k * (ew * s0 + ev * s1) - ka2 * d1
    d[do + 5] = -k * (2.0 * ew * s1) - ka2 * d2
    return t0, t1, delta, vhat


@njit
def _actor_metric(g, lp, o=0):
    """G = g R⁻¹ gᵀ (row-major) of the actor law (33)."""
    ri = (lp[o + LP_RINV], lp[o + LP_RINV + 1], lp[o + LP_RINV + 2], lp[o + LP_RINV + 3])
    h00 = g[0] * ri[0] + g[1] * ri[2]
    h01 = g[0] * ri[1] + g[1] * ri[3]
    h10 = g[2] * ri[0] + g[3] * ri[2]
    h11 = g[2] * ri[1] + g[3] * ri[3]
    return h00 * g[0] + h01 * g[1], h00 * g[2] + h01 * g[3], h10 * g[0] + h11 * g[1], h10 * g[2] + h11 * g[3]


@njit
def _symmetric(gam):
    """The symmetric part of Γ (row-major), as a tuple: no allocation in the hot loop."""
    a01, a02, a12 = 0.5 * (gam[1] + gam[3]), 0.5 * (gam[2] + gam[6]), 0.5 * (gam[5] + gam[7])
    return (gam[0], a01, a02, a01, gam[4], a12, a02, a12, gam[8])


@njit
def _accumulate(om0, om1, om2, delta, gam, gain, sigma, d, do):
    """The critic's terms of one error point into d[do:do + 3] (Ŵ̇c) and d[do + 6:do + 15] (Γ̇)."""
    go0 = gam[0] * om0 + gam[1] * om1 + gam[2] * om2
    go1 = gam[3] * om0 + gam[4] * om1 + gam[5] * om2
    go2 = gam[6] * om0 + gam[7] * om1 + gam[8] * om2
    rho = 1.0 + sigma * (om0 * go0 + om1 * go1 + om2 * go2)
    k = gain / rho
    d[do] -= k * go0 * delta
    d[do + 1] -= k * go1 * delta
    d[do + 2] -= k * go2 * delta
    go = (go0, go1, go2)
    for i in range(3):
        for j in range(3):
            d[do + 6 + 3 * i + j] -= k * go[i] * go[j]



# ---- the laws' Jacobian ------------------------------------------------------------------------
# L = ∂(Ŵ̇c, Ŵ̇a, Γ̇)/∂u with u = (e_v, e_w, Ŵc, Ŵa, Γ) (17 inputs, 15 outputs), by forward-mode
# differentiation of `rates` line by line: every intermediate carries its gradient over u (a
# row of `tmp`).  Checked against central differences of `rates` in tests/test_jacobian.py.
N_U = 17
U_E, U_WC, U_WA, U_GAM = 0, 2, 5, 8
# rows of the scratch array
(T_P0, T_P1, T_T0, T_T1, T_U0, T_U1, T_OM0, T_OM1, T_OM2, T_DELTA, T_GO0, T_GO1, T_GO2,
 T_RHO, T_A, T_B, T_GS) = range(17)
N_TMP = T_GS + 9  # T_GS.. : ∇ of the symmetric part of Γ (9 rows)


@njit
def make_tangent_work():
    return np.zeros((N_TMP, N_U))


@njit
def _residual_tangent(e0, e1, live, wc, wa, g, lp, tmp, o=0):
    """_residual at (e0, e1) with the gradients of τ̂, ω, δ over u in tmp; `live`: the error is
    u's own (e_v, e_w), else a fixed extrapolation point."""
    for r in range(T_P0, T_DELTA + 1):
        for k in range(N_U):
            tmp[r, k] = 0.0
    dp0, dp1 = tmp[T_P0], tmp[T_P1]
    # p = ∇Φᵀ Ŵa
    dp0[U_WA], dp0[U_WA + 1] = 2.0 * e0, e1
    dp1[U_WA + 1], dp1[U_WA + 2] = e0, 2.0 * e1
    if live:
        dp0[U_E], dp0[U_E + 1] = 2.0 * wa[0], wa[1]
        dp1[U_E], dp1[U_E + 1] = wa[1], 2.0 * wa[2]
    t0, t1 = actor(e0, e1, wa[0], wa[1], wa[2], g, lp, o)
    ri = (lp[o + LP_RINV], lp[o + LP_RINV + 1], lp[o + LP_RINV + 2], lp[o + LP_RINV + 3])
    dt0, dt1, du0, du1 = tmp[T_T0], tmp[T_T1], tmp[T_U0], tmp[T_U1]
    for k in range(N_U):
        q0 = g[0] * dp0[k] + g[2] * dp1[k]
        q1 = g[1] * dp0[k] + g[3] * dp1[k]
        dt0[k] = -0.5 * (ri[0] * q0 + ri[1] * q1)
        dt1[k] = -0.5 * (ri[2] * q0 + ri[3] * q1)
        du0[k] = g[0] * dt0[k] + g[1] * dt1[k]
        du1[k] = g[2] * dt0[k] + g[3] * dt1[k]
    u0, u1 = g[0] * t0 + g[1] * t1, g[2] * t0 + g[3] * t1
    om0, om1, om2 = 2.0 * e0 * u0, e1 * u0 + e0 * u1, 2.0 * e1 * u1
    dom0, dom1, dom2 = tmp[T_OM0], tmp[T_OM1], tmp[T_OM2]
    q = (lp[o + LP_Q], lp[o + LP_Q + 1], lp[o + LP_Q + 2], lp[o + LP_Q + 3])
    r = (lp[o + LP_R], lp[o + LP_R + 1], lp[o + LP_R + 2], lp[o + LP_R + 3])
    dd = tmp[T_DELTA]
    ct0 = 2.0 * r[0] * t0 + (r[1] + r[2]) * t1  # ∂(τᵀRτ)/∂τ
    ct1 = (r[1] + r[2]) * t0 + 2.0 * r[3] * t1
    for k in range(N_U):
        dom0[k] = 2.0 * e0 * du0[k]
        dom1[k] = e1 * du0[k] + e0 * du1[k]
        dom2[k] = 2.0 * e1 * du1[k]
        dd[k] = ct0 * dt0[k] + ct1 * dt1[k] + wc[0] * dom0[k] + wc[1] * dom1[k] + wc[2] * dom2[k]
    if live:
        dom0[U_E] += 2.0 * u0
        dom1[U_E] += u1
        dom1[U_E + 1] += u0
        dom2[U_E + 1] += 2.0 * u1
        dd[U_E] += 2.0 * q[0] * e0 + (q[1] + q[2]) * e1 + wc[0] * 2.0 * u0 + wc[1] * u1
        dd[U_E + 1] += (q[1] + q[2]) * e0 + 2.0 * q[3] * e1 + wc[1] * u0 + wc[2] * 2.0 * u1
    dd[U_WC], dd[U_WC + 1], dd[U_WC + 2] = dd[U_WC] + om0, dd[U_WC + 1] + om1, dd[U_WC + 2] + om2
    cost = e0 * (q[0] * e0 + q[1] * e1) + e1 * (q[2] * e0 + q[3] * e1)
    cost += t0 * (r[0] * t0 + r[1] * t1) + t1 * (r[2] * t0 + r[3] * t1)
    return om0, om1, om2, cost + wc[0] * om0 + wc[1] * om1 + wc[2] * om2


@njit
def _accumulate_tangent(om, delta, gs, gain, sigma, tmp, L):
    """The gradient of _accumulate's increments (normalized critic step) added into L."""
    dom = (tmp[T_OM0], tmp[T_OM1], tmp[T_OM2])
    dd = tmp[T_DELTA]
    # go = Γs ω as a tuple: no allocation at every step
    go = (gs[0] * om[0] + gs[1] * om[1] + gs[2] * om[2], gs[3] * om[0] + gs[4] * om[1] + gs[5] * om[2],
          gs[6] * om[0] + gs[7] * om[1] + gs[8] * om[2])
    dgo = (tmp[T_GO0], tmp[T_GO1], tmp[T_GO2])
    for i in range(3):
        for k in range(N_U):
            acc = 0.0
            for j in range(3):
                acc += tmp[T_GS + 3 * i + j, k] * om[j] + gs[3 * i + j] * dom[j][k]
            dgo[i][k] = acc
    rho = 1.0 + sigma * (om[0] * go[0] + om[1] * go[1] + om[2] * go[2])
    kk = gain / rho
    drho = tmp[T_RHO]
    for k in range(N_U):
        acc = 0.0
        for i in range(3):
            acc += dom[i][k] * go[i] + om[i] * dgo[i][k]
        drho[k] = sigma * acc
    for k in range(N_U):
        dk = -kk / rho * drho[k]
        for i in range(3):
            L[i, k] -= dk * go[i] * delta + kk * (dgo[i][k] * delta + go[i] * dd[k])
            for j in range(3):
                L[6 + 3 * i + j, k] -= dk * go[i] * go[j] + kk * (dgo[i][k] * go[j] + go[i] * dgo[j][k])


@njit
def rates_jacobian(ev, ew, wc, wa, gam, g, lp, L, tmp, o=0):
    """L[r, k] = ∂(Ŵ̇c, Ŵ̇a, Γ̇)_r / ∂u_k of :func:`rates`, u = (e_v, e_w, Ŵc, Ŵa, Γ); the
    learner's parameters at lp[o:o + N_LEARN], as for `rates`."""
    for r in range(15):
        for k in range(N_U):
            L[r, k] = 0.0
    if lp[o + LP_FREEZE] != 0.0:
        return
    kc, sigma = lp[o + LP_KC], lp[o + LP_SIGMA]
    # Γs = (Γ + Γᵀ)/2 row-major, as a tuple (no allocation at every step)
    gs = (0.5 * (gam[0] + gam[0]), 0.5 * (gam[1] + gam[3]), 0.5 * (gam[2] + gam[6]),
          0.5 * (gam[3] + gam[1]), 0.5 * (gam[4] + gam[4]), 0.5 * (gam[5] + gam[7]),
          0.5 * (gam[6] + gam[2]), 0.5 * (gam[7] + gam[5]), 0.5 * (gam[8] + gam[8]))
    for r in range(9):  # ∇Γs: Γs_ij = (γ_ij + γ_ji)/2
        for k in range(N_U):
            tmp[T_GS + r, k] = 0.0
    for i in range(3):
        for j in range(3):
            tmp[T_GS + 3 * i + j, U_GAM + 3 * i + j] += 0.5
            tmp[T_GS + 3 * i + j, U_GAM + 3 * j + i] += 0.5
    om = np.empty(3)
    npts = int(lp[o + LP_NPTS])
    if npts > 0:  # extrapolation points first: the main point's tangents must be the last in tmp
        kce = lp[o + LP_KCE] / npts
        for j in range(npts):
            a0, a1, a2, dj = _residual_tangent(lp[o + LP_PTS + 2 * j], lp[o + LP_PTS + 2 * j + 1], False, wc, wa, g, lp, tmp, o)
            om[0], om[1], om[2] = a0, a1, a2
            _accumulate_tangent(om, dj, gs, kce, sigma, tmp, L)
    om0, om1, om2, delta = _residual_tangent(ev, ew, True, wc, wa, g, lp, tmp, o)
    om[0], om[1], om[2] = om0, om1, om2
    _accumulate_tangent(om, delta, gs, kc, sigma, tmp, L)
    beta = lp[o + LP_BETA]
    if beta > 0.0:  # Γ̇ += β fade Γs,  fade = 1 − ‖Γs‖_F/Γ_max
        norm = 0.0
        for i in range(9):
            norm += gs[i] * gs[i]
        norm = math.sqrt(norm)
        fade = 1.0 - norm / lp[o + LP_GMAX]
        if fade > 0.0:
            for k in range(N_U):
                dnorm = 0.0
                if norm > 0.0:
                    for i in range(9):
                        dnorm += gs[i] * tmp[T_GS + i, k]
                    dnorm /= norm
                dfade = -dnorm / lp[o + LP_GMAX]
                for i in range(9):
                    L[6 + i, k] += beta * (dfade * gs[i] + fade * tmp[T_GS + i, k])
    # actor (33): Ŵ̇a = −k_a1 δ/√(1+ωᵀω) ∇Φ G ∇Φᵀ (Ŵa − Ŵc) − k_a2 (Ŵa − Ŵc)
    G00, G01, G10, G11 = _actor_metric(g, lp, o)
    d0, d1, d2 = wa[0] - wc[0], wa[1] - wc[1], wa[2] - wc[2]
    p0 = 2.0 * ev * d0 + ew * d1
    p1 = ev * d1 + 2.0 * ew * d2
    s0 = G00 * p0 + G01 * p1
    s1 = G10 * p0 + G11 * p1
    nrm = math.sqrt(1.0 + om0 * om0 + om1 * om1 + om2 * om2)
    ka1, ka2 = lp[o + LP_KA1], lp[o + LP_KA2]
    kk = ka1 * delta / nrm
    dom = (tmp[T_OM0], tmp[T_OM1], tmp[T_OM2])
    dd = tmp[T_DELTA]
    dp0, dp1 = tmp[T_A], tmp[T_B]
    for k in range(N_U):
        dp0[k] = 0.0
        dp1[k] = 0.0
    for c in range(3):  # ∇(Ŵa − Ŵc)_c = e_{WA+c} − e_{WC+c}
        w0 = (2.0 * ev, ew, 0.0)[c]
        w1 = (0.0, ev, 2.0 * ew)[c]
        dp0[U_WA + c] += w0
        dp0[U_WC + c] -= w0
        dp1[U_WA + c] += w1
        dp1[U_WC + c] -= w1
    dp0[U_E] += 2.0 * d0
    dp0[U_E + 1] += d1
    dp1[U_E] += d1
    dp1[U_E + 1] += 2.0 * d2
    for k in range(N_U):
        dnrm = (om0 * dom[0][k] + om1 * dom[1][k] + om2 * dom[2][k]) / nrm
        dk = ka1 * (dd[k] / nrm - delta * dnrm / (nrm * nrm))
        ds0 = G00 * dp0[k] + G01 * dp1[k]
        ds1 = G10 * dp0[k] + G11 * dp1[k]
        dev = 1.0 if k == U_E else 0.0
        dew = 1.0 if k == U_E + 1 else 0.0
        L[3, k] = -(dk * 2.0 * ev * s0 + kk * 2.0 * (dev * s0 + ev * ds0))
        L[4, k] = -(dk * (ew * s0 + ev * s1) + kk * (dew * s0 + ew * ds0 + dev * s1 + ev * ds1))
        L[5, k] = -(dk * 2.0 * ew * s1 + kk * 2.0 * (dew * s1 + ew * ds1))
    for c in range(3):
        L[3 + c, U_WA + c] -= ka2
        L[3 + c, U_WC + c] += ka2

def extrapolation_grid(n: int, extent: float) -> np.ndarray:
    """n×n points on [−extent, extent]² (n = 0: none)."""
    if n <= 0:
        return np.zeros((0, 2))
    s = np.linspace(-extent, extent, n)
    ev, ew = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([ev.ravel(), ew.ravel()])


def min_eig_sym3(gam9) -> float:
    return float(np.linalg.eigvalsh(np.asarray(gam9).reshape(3, 3)).min())
