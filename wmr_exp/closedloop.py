"""The closed loop in one compiled function: plant, reference generator, kinematic law,
disturbance observer, feedforward, optimal term and learner, with every intermediate signal.

`closed_loop(t, x, p, table, hold, sig, dx)` fills `sig` (all signals, layout SIGNALS) and `dx`
(the state derivative, layout below).  The same function serves the continuous mode (every
state integrated together, as in the paper) and the sampled mode (hold[H_USE] = 1: the plant
sees the torque held since the last tick, and the controller's internal states integrate their
laws driven by the measurements taken at that tick: a zero-order hold of the measurements.  It
is not an exact discretization of the continuous laws: the observer's ζ integrates with the held
η_k while d̂ = ζ + Ξη is read with the fresh η, so for a constant disturbance d̂ − d carries a
term of order (Ξh/2)·η̇ at tick h (measured: 0.025·v̇ for ξ = 10 1/s at h = 5 ms).

Parameter vector `p` = [true plant | nominal plant | trajectory | controller | learner].

The plant model (reduced or Euler-Lagrange) is a field of the true plant block; state slots
3, 4, 5 hold (v, w, –) or (ẋ, ẏ, θ̇) accordingly (plant.body_velocity maps them to η).  With
sensor noise (noise.py) the controller acts on measurements (signals `*_m`); the signals
`x, y, theta, v, w, e_*` stay the true ones, so the indices measure the real tracking.
"""

from __future__ import annotations

import math

from . import disturbance, kinematics, learners, noise, observer, plant, trajectory
from ._jit import njit

# ---- parameter layout -----------------------------------------------------------------------
P_TRUE = 0
P_NOM = P_TRUE + plant.N_PLANT
P_TRAJ = P_NOM + plant.N_PLANT
P_CTRL = P_TRAJ + trajectory.N_TRAJ
# controller block (offsets relative to P_CTRL)
(C_KIND, C_C1, C_C2, C_C3, C_OBS, C_XI1, C_XI2, C_FF, C_EXPL, C_TEXPL) = range(10)
C_K = 10  # LQR gain, 2×2 row-major
C_KP = 14  # PD proportional gains (v, w) [1/s]
C_KD = 16  # PD derivative gains (v, w) [-]
C_TF = 18  # PD derivative filter time constant [s]
C_Q = 19  # 2×2
C_R = 23  # 2×2
N_CTRL = 28
P_LEARN = P_CTRL + N_CTRL
N_P = P_LEARN + learners.N_LEARN

# optimal-term kinds
K_NONE, K_PD, K_AC, K_LQR, K_EXT = 0, 1, 2, 3, 4

# ---- state layout -----------------------------------------------------------------------------
X_X, X_Y, X_TH, X_V, X_W = 0, 1, 2, 3, 4  # pose q and velocity η (reduced model)
X_VEL = 3  # velocity slots 3..5: (v, w, –) reduced, (ẋ, ẏ, θ̇) lagrangian
X_XD, X_YD, X_THD = 6, 7, 8  # reference q_d
X_Z = 9  # observer ζ (2)
X_WC = 11  # critic Ŵc (3)
X_WA = 14  # actor Ŵa (3)
X_GAM = 17  # Γ (3×3 row-major)
X_F = 26  # PD derivative filter (2)
N_X = 28

# ---- hold vector (sampled mode) ---------------------------------------------------------------
H_USE, H_TAU1, H_TAU2, H_EV, H_EW, H_V, H_W, H_TO1, H_TO2 = range(9)
N_HOLD = 10

# ---- signals ------------------------------------------------------------------------------------
SIGNALS = (
    "t", "x", "y", "theta", "x_d", "y_d", "theta_d", "e_x", "e_y", "e_theta",
    "v", "w", "v_d", "w_d", "v_d_dot", "w_d_dot", "e_v", "e_w", "v_r", "w_r",
    "tau_1", "tau_2", "tau_c_1", "tau_c_2", "tau_f_1", "tau_f_2", "tau_o_1", "tau_o_2",
    "tau_pe_1", "tau_pe_2", "tau_applied_1", "tau_applied_2", "tau_d_1", "tau_d_2",
    "d_1", "d_2", "d_hat_1", "d_hat_2",
    "Wc_0", "Wc_1", "Wc_2", "Wa_0", "Wa_1", "Wa_2",
    "Gamma_00", "Gamma_01", "Gamma_02", "Gamma_10", "Gamma_11", "Gamma_12",
    "Gamma_20", "Gamma_21", "Gamma_22",
    "delta", "V_hat", "cost_rate", "V1",
    # appended (indices above never move): plant constraint and measurements
    "constraint_drift", "lambda", "x_m", "y_m", "theta_m", "v_m", "w_m", "e_v_m", "e_w_m",
    "d_lumped_1", "d_lumped_2",
)
(S_T, S_X, S_Y, S_TH, S_XD, S_YD, S_THD, S_EX, S_EY, S_ETH,
 S_V, S_W, S_VD, S_WD, S_VDD, S_WDD, S_EV, S_EW, S_VR, S_WR,
 S_TAU, _S_TAU2, S_TAUC, _S_TAUC2, S_TAUF, _S_TAUF2, S_TAUO, _S_TAUO2,
 S_TAUPE, _S_TAUPE2, S_TAUA, _S_TAUA2, S_TAUD, _S_TAUD2,
 S_D, _S_D2, S_DHAT, _S_DHAT2) = range(38)
S_WC, S_WA, S_GAM = 38, 41, 44
S_DELTA, S_VHAT, S_COST, S_V1 = 53, 54, 55, 56
S_DRIFT, S_LAMBDA, S_XM, S_YM, S_THM, S_VM, S_WM, S_EVM, S_EWM = range(57, 66)
S_DLUMP = 66
N_SIG = len(SIGNALS)


@njit
def exploration(t):
    """Probing signal (37)."""
    k = 0.1 * math.exp(-0.5 * t)
    s1, s12 = math.sin(t), math.sin(-1.2 * t)
    s2 = math.sin(2.0 * t)
    return (k * (math.cos(t) * s1 * s1 + math.cos(0.1 * t) * s2 * s2),
            k * (math.cos(0.5 * t) * s12 * s12 + s1 ** 5))


@njit
def exploration_rate(t):
    """d/dt of the probing signal (37)."""
    k = 0.1 * math.exp(-0.5 * t)
    s1, c1 = math.sin(t), math.cos(t)
    s12, c12 = math.sin(-1.2 * t), math.cos(-1.2 * t)
    s2, c2 = math.sin(2.0 * t), math.cos(2.0 * t)
    a1 = c1 * s1 * s1 + math.cos(0.1 * t) * s2 * s2
    a2 = math.cos(0.5 * t) * s12 * s12 + s1 ** 5
    da1 = -s1 * s1 * s1 + 2.0 * c1 * c1 * s1 - 0.1 * math.sin(0.1 * t) * s2 * s2 + 4.0 * math.cos(0.1 * t) * s2 * c2
    da2 = -0.5 * math.sin(0.5 * t) * s12 * s12 - 2.4 * math.cos(0.5 * t) * s12 * c12 + 5.0 * s1 ** 4 * c1
    return k * (da1 - 0.5 * a1), k * (da2 - 0.5 * a2)


@njit
def closed_loop(t, x, p, table, hold, sig, dx):
    # p is read in place at each part's offset (P_TRUE, P_NOM, ...), never sliced: this runs ~7
    # times a step, and each view of an array costs two atomic reference-count operations
    sampled = hold[H_USE] != 0.0

    # true plant outputs and what the sensors report (v, w below are the measured η)
    th = x[X_TH]
    v_true, w_true = plant.body_velocity(p, th, x[X_VEL], x[X_VEL + 1], x[X_VEL + 2], P_TRUE)
    xm, ym, thm, v, w = x[X_X], x[X_Y], th, v_true, w_true
    noisy = p[P_TRUE + plant.PL_NOISE_POSE] != 0.0 or p[P_TRUE + plant.PL_NOISE_VEL] != 0.0
    if noisy:
        tick = int(math.floor(t / p[P_TRUE + plant.PL_NOISE_DT] + 0.5))
        n = noise.sample(p[P_TRUE + plant.PL_NOISE_KEY], tick, p[P_TRUE + plant.PL_NOISE_POSE], p[P_TRUE + plant.PL_NOISE_VEL])
        xm, ym, thm, v, w = xm + n[0], ym + n[1], thm + n[2], v + n[3], w + n[4]

    # reference and kinematic loop (on the measurements)
    vr, wr, vr_dot, wr_dot = trajectory.velocity(p, t, P_TRAJ)
    thd = x[X_THD]
    ex, ey, eth = kinematics.pose_error(xm, ym, thm, x[X_XD], x[X_YD], thd)
    c1, c2, c3 = p[P_CTRL + C_C1], p[P_CTRL + C_C2], p[P_CTRL + C_C3]
    vd, wd = kinematics.law(ex, ey, eth, vr, wr, c1, c2, c3)
    exd, eyd, ethd = kinematics.error_rate(ex, ey, eth, v, w, vr, wr)
    vdd, wdd = kinematics.law_rate(ex, ey, eth, exd, eyd, ethd, vr, wr_dot, vr_dot, c1, c2, c3)
    ev, ew = v - vd, w - wd
    # true errors (signals, indices and the cost (27))
    if noisy:
        ex_t, ey_t, eth_t = kinematics.pose_error(x[X_X], x[X_Y], th, x[X_XD], x[X_YD], thd)
        ev_t, ew_t = v_true - vd, w_true - wd
    else:
        ex_t, ey_t, eth_t, ev_t, ew_t = ex, ey, eth, ev, ew

    # nominal model, as the controller knows it
    g = plant.gain(p, P_NOM)
    det = g[0] * g[3] - g[1] * g[2]
    i00, i01, i10, i11 = g[3] / det, -g[1] / det, -g[2] / det, g[0] / det  # g⁻¹

    # disturbance observer and compensation τ_c = −g⁻¹ d̂
    dh1 = dh2 = 0.0
    tc1 = tc2 = 0.0
    if p[P_CTRL + C_OBS] != 0.0:
        dh1, dh2 = observer.estimate(x[X_Z], x[X_Z + 1], v, w, p[P_CTRL + C_XI1], p[P_CTRL + C_XI2])
        tc1, tc2 = -(i00 * dh1 + i01 * dh2), -(i10 * dh1 + i11 * dh2)
    # feedforward τ_f = g⁻¹ η̇_d
    tf1 = tf2 = 0.0
    if p[P_CTRL + C_FF] != 0.0:
        tf1, tf2 = i00 * vdd + i01 * wdd, i10 * vdd + i11 * wdd

    # measurements the controller's internal dynamics integrate against
    if sampled:
        evm, ewm, vm, wm = hold[H_EV], hold[H_EW], hold[H_V], hold[H_W]
    else:
        evm, ewm, vm, wm = ev, ew, v, w

    # optimal term
    kind = p[P_CTRL + C_KIND]
    to1 = to2 = 0.0
    delta = vhat = 0.0
    for i in range(X_WC, N_X):
        dx[i] = 0.0
    if kind == K_AC:
        # the learner's state as tuples (no views); its rates go to dx[X_WC:X_GAM + 9]
        wc = (x[X_WC], x[X_WC + 1], x[X_WC + 2])
        wa = (x[X_WA], x[X_WA + 1], x[X_WA + 2])
        gam = (x[X_GAM], x[X_GAM + 1], x[X_GAM + 2], x[X_GAM + 3], x[X_GAM + 4], x[X_GAM + 5],
               x[X_GAM + 6], x[X_GAM + 7], x[X_GAM + 8])
        # the applied τ̂_o uses the live error; the learner's laws use the measured one
        to1, to2 = learners.actor(ev, ew, wa[0], wa[1], wa[2], g, p, P_LEARN)
        _, _, delta, vhat = learners.rates(evm, ewm, wc, wa, gam, g, p, dx, P_LEARN, X_WC)
    elif kind == K_LQR:
        k = P_CTRL + C_K
        to1, to2 = -(p[k] * ev + p[k + 1] * ew), -(p[k + 2] * ev + p[k + 3] * ew)
    elif kind == K_PD:
        tau_f = p[P_CTRL + C_TF]
        ed1 = (ev - x[X_F]) / tau_f  # filtered derivative of e_η
        ed2 = (ew - x[X_F + 1]) / tau_f
        a1 = p[P_CTRL + C_KP] * ev + p[P_CTRL + C_KD] * ed1
        a2 = p[P_CTRL + C_KP + 1] * ew + p[P_CTRL + C_KD + 1] * ed2
        to1, to2 = -(i00 * a1 + i01 * a2), -(i10 * a1 + i11 * a2)
        dx[X_F] = (evm - x[X_F]) / tau_f
        dx[X_F + 1] = (ewm - x[X_F + 1]) / tau_f
    elif kind == K_EXT:
        to1, to2 = hold[H_TO1], hold[H_TO2]

    # probing signal (37)
    pe1 = pe2 = 0.0
    if p[P_CTRL + C_EXPL] != 0.0 and t < p[P_CTRL + C_TEXPL]:
        pe1, pe2 = exploration(t)

    tau1 = tc1 + tf1 + to1 + pe1
    tau2 = tc2 + tf2 + to2 + pe2
    if sampled:  # the plant and the observer see the torque held since the tick
        tm1, tm2 = hold[H_TAU1], hold[H_TAU2]
    else:
        tm1, tm2 = tau1, tau2
    ta1, ta2 = plant.saturate(p, tm1, tm2, P_TRUE)
    td1, td2 = disturbance.evaluate(table, t)

    # plant: reduced model (8) or Euler-Lagrange model (4)-(5); reference generator (11)
    sth, cth = math.sin(th), math.cos(th)
    if p[P_TRUE + plant.PL_MODEL] == plant.LAGRANGIAN:
        dl = plant.lagrangian_rhs(p, th, x[X_VEL], x[X_VEL + 1], x[X_VEL + 2], ta1, ta2, td1, td2, P_TRUE)
        for i in range(6):
            dx[i] = dl[i]
        lam = dl[6]
        drift = x[X_VEL] * sth - x[X_VEL + 1] * cth  # constraint (2) on the integrated state
        # η̇ of v = ẋ cθ + ẏ sθ, ω = θ̇
        eta1 = dl[3] * cth + dl[4] * sth + x[X_VEL + 2] * (x[X_VEL + 1] * cth - x[X_VEL] * sth)
        eta2 = dl[5]
    else:
        dq = plant.reduced_rhs(p, th, v_true, w_true, ta1, ta2, td1, td2, P_TRUE)
        dx[X_X], dx[X_Y], dx[X_TH], dx[X_V], dx[X_W] = dq[0], dq[1], dq[2], dq[3], dq[4]
        dx[5] = 0.0
        lam = plant.constraint_force(p, th, dq[0], dq[1], dq[2], P_TRUE)
        drift = dq[0] * sth - dq[1] * cth  # zero by construction (rounding only)
        eta1, eta2 = dq[3], dq[4]
    dx[X_XD], dx[X_YD], dx[X_THD] = vr * math.cos(thd), vr * math.sin(thd), wr

    # observer internal state (18): driven by the applied torque through the nominal g (with a
    # torque limit this is the anti-windup form; without one applied = commanded)
    if p[P_CTRL + C_OBS] != 0.0:
        gt1, gt2 = g[0] * ta1 + g[1] * ta2, g[2] * ta1 + g[3] * ta2
        dz = observer.internal_rate(x[X_Z], x[X_Z + 1], vm, wm, gt1, gt2, p[P_CTRL + C_XI1], p[P_CTRL + C_XI2])
        dx[X_Z], dx[X_Z + 1] = dz[0], dz[1]
    else:
        dx[X_Z] = dx[X_Z + 1] = 0.0

    # true matched disturbance d = −g_true τ_d.  d̂ estimates the lumped disturbance
    # η̇ − g_nom τ_applied, which is d only when the controller's model is exact: under
    # plant mismatch it also holds (g_true − g_nom) τ_applied (README, signals.mcap)
    gt = plant.gain(p, P_TRUE)
    d1, d2 = -(gt[0] * td1 + gt[1] * td2), -(gt[2] * td1 + gt[3] * td2)
    # ... and that lumped disturbance itself, for the observer's own error d̂ − d_lumped
    dl1, dl2 = eta1 - (g[0] * ta1 + g[1] * ta2), eta2 - (g[2] * ta1 + g[3] * ta2)

    q, r = P_CTRL + C_Q, P_CTRL + C_R
    cost = ev_t * (p[q] * ev_t + p[q + 1] * ew_t) + ew_t * (p[q + 2] * ev_t + p[q + 3] * ew_t)
    cost += to1 * (p[r] * to1 + p[r + 1] * to2) + to2 * (p[r + 2] * to1 + p[r + 3] * to2)

    sig[S_T] = t
    sig[S_X], sig[S_Y], sig[S_TH] = x[X_X], x[X_Y], th
    sig[S_XD], sig[S_YD], sig[S_THD] = x[X_XD], x[X_YD], thd
    sig[S_EX], sig[S_EY], sig[S_ETH] = ex_t, ey_t, kinematics.wrap(eth_t)  # e_θ in [−π, π)
    sig[S_V], sig[S_W], sig[S_VD], sig[S_WD] = v_true, w_true, vd, wd
    sig[S_VDD], sig[S_WDD], sig[S_EV], sig[S_EW] = vdd, wdd, ev_t, ew_t
    sig[S_VR], sig[S_WR] = vr, wr
    sig[S_TAU], sig[S_TAU + 1] = tau1, tau2
    sig[S_TAUC], sig[S_TAUC + 1] = tc1, tc2
    sig[S_TAUF], sig[S_TAUF + 1] = tf1, tf2
    sig[S_TAUO], sig[S_TAUO + 1] = to1, to2
    sig[S_TAUPE], sig[S_TAUPE + 1] = pe1, pe2
    sig[S_TAUA], sig[S_TAUA + 1] = ta1, ta2
    sig[S_TAUD], sig[S_TAUD + 1] = td1, td2
    sig[S_D], sig[S_D + 1] = d1, d2
    sig[S_DHAT], sig[S_DHAT + 1] = dh1, dh2
    for i in range(3):
        sig[S_WC + i] = x[X_WC + i]
        sig[S_WA + i] = x[X_WA + i]
    for i in range(9):
        sig[S_GAM + i] = x[X_GAM + i]
    sig[S_DELTA], sig[S_VHAT], sig[S_COST] = delta, vhat, cost
    sig[S_V1] = kinematics.lyapunov(ex_t, ey_t, eth_t, c2)
    sig[S_DRIFT], sig[S_LAMBDA] = drift, lam
    sig[S_XM], sig[S_YM], sig[S_THM], sig[S_VM], sig[S_WM] = xm, ym, thm, v, w
    sig[S_EVM], sig[S_EWM] = ev, ew
    sig[S_DLUMP], sig[S_DLUMP + 1] = dl1, dl2
