"""The closed loop's Jacobian ∂f/∂x and its ∂f/∂t, by the chain rule through the loop of
:mod:`closedloop`.

Why: the stiff integrator needs ∂f/∂x at every step, and central differences over the 25 active
states cost 50 evaluations of the whole loop, 85% of a step.  Here every intermediate signal of
the loop carries its gradient (a dense row over the state), written next to the formula it
differentiates; the learner's laws (Ŵ̇c, Ŵ̇a, Γ̇ as functions of e_η, Ŵc, Ŵa, Γ) come
differentiated from :func:`learners.rates_jacobian`.  The result equals the central-difference
Jacobian of the whole loop to round-off (tests/test_jacobian.py, over every controller, plant
and mode it covers).  ∂f/∂t (the Rosenbrock method's non-autonomous term) is the same pass with
t as one more column; it replaced two loop evaluations a step.

Covered: the reduced plant, with or without a torque limit, in both modes, every optimal-term
kind, with or without observer and feedforward.  Not covered (:func:`analytic` returns False
and the integrator differences the whole loop): the Euler-Lagrange plant and sensor noise.
"""

from __future__ import annotations

import math

import numpy as np

from . import closedloop as cl
from . import disturbance, kinematics, learners, plant, trajectory
from ._jit import njit

# rows of the gradient work array (one intermediate signal each)
(R_EX, R_EY, R_ETH, R_VD, R_WD, R_EXD, R_EYD, R_ETHD, R_VDD, R_WDD, R_EV, R_EW,
 R_EVM, R_EWM, R_VM, R_WM, R_TAU1, R_TAU2, R_A1, R_A2, R_P0, R_P1, R_TA1, R_TA2) = range(24)
N_ROWS = 24
N_LIN = 17  # learner inputs (e_v, e_w, Ŵc, Ŵa, Γ)
N_LOUT = 15  # learner outputs (Ŵ̇c, Ŵ̇a, Γ̇)


@njit
def make_work(n):
    """Scratch of :func:`analytic` for a state of size n: each gradient row has the n state
    entries and, last, the partial derivative in t."""
    return np.zeros((N_ROWS, n + 1)), np.empty((N_LOUT, N_LIN)), learners.make_tangent_work()


@njit
def _lin(out, a, x, b, y):
    for i in range(out.shape[0]):
        out[i] = a * x[i] + b * y[i]


@njit
def analytic(t, x, p, table, hold, active, sig, jac, ft, jw):
    """Write ∂f/∂x of closedloop.closed_loop at (t, x) into jac (inactive columns zero) and ∂f/∂t
    into ft; False if not covered.  `sig` holds the loop's signals at (t, x) (the evaluation the
    step just made).

    ∂f/∂t is the same chain rule with t as one more input (column T of the gradient rows): t
    enters through the reference's rates (and their derivatives, for η̇_d), the disturbance and
    the probing signal."""
    PT, PC, LO = cl.P_TRUE, cl.P_CTRL, cl.P_LEARN  # p is read at offsets (see closedloop.closed_loop)
    if p[PT + plant.PL_MODEL] == plant.LAGRANGIAN:
        return False
    if p[PT + plant.PL_NOISE_POSE] != 0.0 or p[PT + plant.PL_NOISE_VEL] != 0.0:
        return False
    gr, L, tmp = jw
    n = x.shape[0]
    T = n  # the t column of the gradient rows
    for i in range(n):
        ft[i] = 0.0
        for j in range(n):
            jac[i, j] = 0.0
    for r in range(N_ROWS):
        for j in range(n + 1):
            gr[r, j] = 0.0
    sampled = hold[cl.H_USE] != 0.0
    X, Y, TH, V, W = cl.X_X, cl.X_Y, cl.X_TH, cl.X_V, cl.X_W
    XD, YD, THD = cl.X_XD, cl.X_YD, cl.X_THD

    th, v, w = x[TH], x[V], x[W]
    c, s = math.cos(th), math.sin(th)
    vr, wr, vr_dot, wr_dot = trajectory.velocity(p, t, cl.P_TRAJ)
    vr_dd, wr_dd = trajectory.acceleration(p, t, cl.P_TRAJ)
    thd = x[THD]
    ex, ey, eth = kinematics.pose_error(x[X], x[Y], th, x[XD], x[YD], thd)
    ce, se = math.cos(eth), math.sin(eth)
    c1, c2, c3 = p[PC + cl.C_C1], p[PC + cl.C_C2], p[PC + cl.C_C3]

    # (13): e_x = Δx c + Δy s, e_y = −Δx s + Δy c, e_θ = θ_d − θ
    gex, gey, geth = gr[R_EX], gr[R_EY], gr[R_ETH]
    gex[X], gex[Y], gex[XD], gex[YD], gex[TH] = -c, -s, c, s, ey
    gey[X], gey[Y], gey[XD], gey[YD], gey[TH] = s, -c, -s, c, -ex
    geth[THD], geth[TH] = 1.0, -1.0
    # (15): v_d = c1 e_x + v_r cos e_θ,  w_d = w_r + c2 v_r e_y + c3 v_r sin e_θ
    gvd, gwd = gr[R_VD], gr[R_WD]
    _lin(gvd, c1, gex, -vr * se, geth)
    _lin(gwd, c2 * vr, gey, c3 * vr * ce, geth)
    gvd[T] = vr_dot * ce
    gwd[T] = wr_dot + c2 * vr_dot * ey + c3 * vr_dot * se
    # (14): ė_x = e_y w + v_r cos e_θ − v,  ė_y = −e_x w + v_r sin e_θ,  ė_θ = w_r − w
    exd, eyd, ethd = kinematics.error_rate(ex, ey, eth, v, w, vr, wr)
    gexd, geyd, gethd = gr[R_EXD], gr[R_EYD], gr[R_ETHD]
    _lin(gexd, w, gey, -vr * se, geth)
    gexd[W] += ey
    gexd[V] -= 1.0
    _lin(geyd, -w, gex, vr * ce, geth)
    geyd[W] -= ex
    gethd[W] = -1.0
    gexd[T], geyd[T], gethd[T] = vr_dot * ce, vr_dot * se, wr_dot
    # η̇_d: v̇_d = c1 ė_x + v̇_r cos e_θ − v_r sin e_θ ė_θ
    #       ẇ_d = ẇ_r + c2 (v̇_r e_y + v_r ė_y) + c3 (v̇_r sin e_θ + v_r cos e_θ ė_θ)
    gvdd, gwdd = gr[R_VDD], gr[R_WDD]
    for j in range(n + 1):
        gvdd[j] = (c1 * gexd[j] - (vr_dot * se + vr * ce * ethd) * geth[j] - vr * se * gethd[j])
        gwdd[j] = (c2 * (vr_dot * gey[j] + vr * geyd[j])
                   + c3 * ((vr_dot * ce - vr * se * ethd) * geth[j] + vr * ce * gethd[j]))
    # ... and through t itself: v̈_r, ẅ_r and the rates' own factors
    gvdd[T] += vr_dd * ce - vr_dot * se * ethd
    gwdd[T] += wr_dd + c2 * (vr_dd * ey + vr_dot * eyd) + c3 * (vr_dd * se + vr_dot * ce * ethd)
    # e_η = η − η_d
    gev, gew = gr[R_EV], gr[R_EW]
    _lin(gev, -1.0, gvd, 0.0, gvd)
    gev[V] += 1.0
    _lin(gew, -1.0, gwd, 0.0, gwd)
    gew[W] += 1.0
    ev, ew = v - (c1 * ex + vr * ce), w - (wr + c2 * vr * ey + c3 * vr * se)
    # what the controller's internal laws integrate against: held at the tick in sampled mode
    gevm, gewm, gvm, gwm = gr[R_EVM], gr[R_EWM], gr[R_VM], gr[R_WM]
    if sampled:
        evm, ewm = hold[cl.H_EV], hold[cl.H_EW]
    else:
        evm, ewm = ev, ew
        for j in range(n + 1):
            gevm[j], gewm[j] = gev[j], gew[j]
        gvm[V], gwm[W] = 1.0, 1.0

    g = plant.gain(p, cl.P_NOM)
    det = g[0] * g[3] - g[1] * g[2]
    i00, i01, i10, i11 = g[3] / det, -g[1] / det, -g[2] / det, g[0] / det
    gt1, gt2 = gr[R_TAU1], gr[R_TAU2]  # ∇τ
    xi1, xi2 = p[PC + cl.C_XI1], p[PC + cl.C_XI2]
    if p[PC + cl.C_OBS] != 0.0:  # τ_c = −g⁻¹ d̂,  d̂ = ζ + Ξ η (live η)
        gt1[cl.X_Z], gt1[cl.X_Z + 1] = -i00, -i01
        gt2[cl.X_Z], gt2[cl.X_Z + 1] = -i10, -i11
        gt1[V] -= i00 * xi1
        gt1[W] -= i01 * xi2
        gt2[V] -= i10 * xi1
        gt2[W] -= i11 * xi2
    if p[PC + cl.C_FF] != 0.0:  # τ_f = g⁻¹ η̇_d
        for j in range(n + 1):
            gt1[j] += i00 * gvdd[j] + i01 * gwdd[j]
            gt2[j] += i10 * gvdd[j] + i11 * gwdd[j]
    if p[PC + cl.C_EXPL] != 0.0 and t < p[PC + cl.C_TEXPL]:  # the probing signal (37): t only
        dpe1, dpe2 = cl.exploration_rate(t)
        gt1[T] += dpe1
        gt2[T] += dpe2

    kind = p[PC + cl.C_KIND]
    ga1, ga2 = gr[R_A1], gr[R_A2]  # ∇τ_o
    if kind == cl.K_AC:  # τ̂_o = −½ R⁻¹ gᵀ ∇Φᵀ Ŵa (live e_η)
        wa0, wa1, wa2 = x[cl.X_WA], x[cl.X_WA + 1], x[cl.X_WA + 2]
        gp0, gp1 = gr[R_P0], gr[R_P1]
        _lin(gp0, 2.0 * wa0, gev, wa1, gew)
        gp0[cl.X_WA] += 2.0 * ev
        gp0[cl.X_WA + 1] += ew
        _lin(gp1, wa1, gev, 2.0 * wa2, gew)
        gp1[cl.X_WA + 1] += ev
        gp1[cl.X_WA + 2] += 2.0 * ew
        ri = (p[LO + learners.LP_RINV], p[LO + learners.LP_RINV + 1], p[LO + learners.LP_RINV + 2],
              p[LO + learners.LP_RINV + 3])
        for j in range(n + 1):
            q0 = g[0] * gp0[j] + g[2] * gp1[j]
            q1 = g[1] * gp0[j] + g[3] * gp1[j]
            ga1[j] = -0.5 * (ri[0] * q0 + ri[1] * q1)
            ga2[j] = -0.5 * (ri[2] * q0 + ri[3] * q1)
    elif kind == cl.K_LQR:  # τ_o = −K e_η
        k = (p[PC + cl.C_K], p[PC + cl.C_K + 1], p[PC + cl.C_K + 2], p[PC + cl.C_K + 3])
        _lin(ga1, -k[0], gev, -k[1], gew)
        _lin(ga2, -k[2], gev, -k[3], gew)
    elif kind == cl.K_PD:  # τ_o = −g⁻¹ (K_p e_η + K_d (e_η − z)/T_f),  ż = (e_η,m − z)/T_f
        tau_f = p[PC + cl.C_TF]
        kp0, kp1, kd0, kd1 = p[PC + cl.C_KP], p[PC + cl.C_KP + 1], p[PC + cl.C_KD], p[PC + cl.C_KD + 1]
        for j in range(n + 1):
            a1 = (kp0 + kd0 / tau_f) * gev[j]
            a2 = (kp1 + kd1 / tau_f) * gew[j]
            ga1[j] = -(i00 * a1 + i01 * a2)
            ga2[j] = -(i10 * a1 + i11 * a2)
        ga1[cl.X_F] += i00 * kd0 / tau_f
        ga1[cl.X_F + 1] += i01 * kd1 / tau_f
        ga2[cl.X_F] += i10 * kd0 / tau_f
        ga2[cl.X_F + 1] += i11 * kd1 / tau_f
        for j in range(n):
            jac[cl.X_F, j] = gevm[j] / tau_f
            jac[cl.X_F + 1, j] = gewm[j] / tau_f
        ft[cl.X_F], ft[cl.X_F + 1] = gevm[T] / tau_f, gewm[T] / tau_f
        jac[cl.X_F, cl.X_F] -= 1.0 / tau_f
        jac[cl.X_F + 1, cl.X_F + 1] -= 1.0 / tau_f
    # K_EXT: τ_o held (no gradient);  K_NONE: none
    for j in range(n + 1):
        gt1[j] += ga1[j]
        gt2[j] += ga2[j]

    # applied torque: the held one in sampled mode; saturation passes the gradient inside the limit
    gta1, gta2 = gr[R_TA1], gr[R_TA2]
    if not sampled:
        tau1, tau2 = sig[cl.S_TAU], sig[cl.S_TAU + 1]  # commanded: which channels saturate
        lim = p[PT + plant.PL_TAU_MAX]
        if abs(tau1) < lim:
            for j in range(n + 1):
                gta1[j] = gt1[j]
        if abs(tau2) < lim:
            for j in range(n + 1):
                gta2[j] = gt2[j]

    # reduced plant (8) and reference generator (11)
    gtr = plant.gain(p, PT)
    jac[X, V], jac[X, TH] = c, -v * s
    jac[Y, V], jac[Y, TH] = s, v * c
    jac[TH, W] = 1.0
    for j in range(n):
        jac[V, j] = gtr[0] * gta1[j] + gtr[1] * gta2[j]
        jac[W, j] = gtr[2] * gta1[j] + gtr[3] * gta2[j]
    dtd1, dtd2 = disturbance.rate(table, t)  # the plant sees τ_applied − τ_d
    ft[V] = gtr[0] * (gta1[T] - dtd1) + gtr[1] * (gta2[T] - dtd2)
    ft[W] = gtr[2] * (gta1[T] - dtd1) + gtr[3] * (gta2[T] - dtd2)
    jac[XD, THD] = -vr * math.sin(thd)
    jac[YD, THD] = vr * math.cos(thd)
    ft[XD], ft[YD], ft[THD] = vr_dot * math.cos(thd), vr_dot * math.sin(thd), wr_dot
    # observer (18): ζ̇ = −Ξ (ζ + Ξ η_m + g τ_applied)
    if p[PC + cl.C_OBS] != 0.0:
        for j in range(n):
            jac[cl.X_Z, j] = -xi1 * (xi1 * gvm[j] + g[0] * gta1[j] + g[1] * gta2[j])
            jac[cl.X_Z + 1, j] = -xi2 * (xi2 * gwm[j] + g[2] * gta1[j] + g[3] * gta2[j])
        ft[cl.X_Z] = -xi1 * (xi1 * gvm[T] + g[0] * gta1[T] + g[1] * gta2[T])
        ft[cl.X_Z + 1] = -xi2 * (xi2 * gwm[T] + g[2] * gta1[T] + g[3] * gta2[T])
        jac[cl.X_Z, cl.X_Z] -= xi1
        jac[cl.X_Z + 1, cl.X_Z + 1] -= xi2
    # learner (32)-(35): through e_η,m and directly through its own states
    if kind == cl.K_AC:
        wc = (x[cl.X_WC], x[cl.X_WC + 1], x[cl.X_WC + 2])
        wa = (x[cl.X_WA], x[cl.X_WA + 1], x[cl.X_WA + 2])
        gam = (x[cl.X_GAM], x[cl.X_GAM + 1], x[cl.X_GAM + 2], x[cl.X_GAM + 3], x[cl.X_GAM + 4],
               x[cl.X_GAM + 5], x[cl.X_GAM + 6], x[cl.X_GAM + 7], x[cl.X_GAM + 8])
        learners.rates_jacobian(evm, ewm, wc, wa, gam, g, p, L, tmp, LO)
        for r in range(N_LOUT):
            row = cl.X_WC + r
            for j in range(n):
                jac[row, j] = L[r, 0] * gevm[j] + L[r, 1] * gewm[j]
            ft[row] = L[r, 0] * gevm[T] + L[r, 1] * gewm[T]
            for k in range(15):
                jac[row, cl.X_WC + k] += L[r, 2 + k]
    for j in range(n):
        if not active[j]:
            for i in range(n):
                jac[i, j] = 0.0
    return True

