"""An independent, straightforward implementation of the closed loop in plain numpy, written
in matrix form straight from the paper's equations (not from the compiled code).  It is the
"second integrator" the engine is checked against (scipy's Radau/LSODA on this right-hand side)
and the baseline of the engine benchmark.  Supports the actor-critic, PD and LQR controllers of
:mod:`controllers` on the reduced plant; it is deliberately unoptimized.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from . import closedloop as cl
from .engine import Scenario


class ReferenceLoop:
    """y = [q(3), η(2), q_d(3), ζ(2), Ŵc(3), Ŵa(3), Γ(9), z(2)]."""

    def __init__(self, sc: Scenario):
        tp = sc.true_plant
        if tp.model != "reduced" or math.isfinite(tp.tau_max) or tp.noise_pose or tp.noise_velocity:
            raise ValueError("ReferenceLoop: covers the reduced plant without torque limit or sensor "
                             "noise only; allowed: plant.model=reduced, plant.tau_max=null, plant.noise=0")
        c = sc.controller.cfg
        self.sc = sc
        self.kind = sc.controller.kind
        self.g_nom = sc.nominal_plant.g()
        tp = sc.true_plant
        Mbar = np.diag([tp.m, tp.I])
        Bbar = (np.array([[1, 1], [tp.r, -tp.r]]) / tp.b if tp.form == "paper"
                else np.array([[1, 1], [tp.b, -tp.b]]) / tp.r)
        self.g_true = np.linalg.solve(Mbar, Bbar)
        self.c = np.array([c.c1, c.c2, c.c3], dtype=float)
        self.Xi = np.diag([float(v) for v in c.xi])
        self.obs, self.ff = bool(c.observer), bool(c.feedforward)
        self.expl, self.t_expl = bool(c.exploration), float(c.t_explore)
        self.Q, self.R = sc.controller.Q, sc.controller.R
        self.Rinv = np.linalg.inv(self.R)
        self.K = sc.controller.K
        if self.kind == cl.K_AC:
            self.kc, self.ka1, self.ka2, self.sigma = c.kc, c.ka1, c.ka2, c.sigma
        if self.kind == cl.K_PD:
            self.kp = np.array([float(v) for v in c.kp])
            self.kd = np.array([float(v) for v in c.kd])
            self.tf = float(c.t_filter)
        self._traj = sc.trajectory
        self._table = sc.table

    def y0(self) -> np.ndarray:
        x = self.sc.x0
        return np.concatenate([x[0:5], x[6:9], x[cl.X_Z:cl.X_Z + 2], x[cl.X_WC:cl.X_WC + 3],
                               x[cl.X_WA:cl.X_WA + 3], x[cl.X_GAM:cl.X_GAM + 9], x[cl.X_F:cl.X_F + 2]])

    @staticmethod
    def grad_phi(e):
        ev, ew = e
        return np.array([[2 * ev, 0.0], [ew, ev], [0.0, 2 * ew]])

    def __call__(self, t, y):
        from .disturbance import evaluate
        from .trajectory import velocity

        q, eta, qd = y[0:3], y[3:5], y[5:8]
        zeta, Wc, Wa, Gam, z = y[8:10], y[10:13], y[13:16], y[16:25].reshape(3, 3), y[25:27]
        vr, wr, vr_dot, wr_dot = velocity.py_func(self._traj.params, t)
        th = q[2]
        Rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        exy = Rot @ (qd[:2] - q[:2])
        e = np.array([exy[0], exy[1], qd[2] - th])
        c1, c2, c3 = self.c
        eta_d = np.array([c1 * e[0] + vr * np.cos(e[2]), wr + c2 * vr * e[1] + c3 * vr * np.sin(e[2])])
        v, w = eta
        e_dot = np.array([e[1] * w + vr * np.cos(e[2]) - v, -e[0] * w + vr * np.sin(e[2]), wr - w])
        J = np.array([[c1, 0.0, -vr * np.sin(e[2])], [0.0, c2 * vr, c3 * vr * np.cos(e[2])]])
        eta_d_dot = J @ e_dot + np.array([vr_dot * np.cos(e[2]), wr_dot + vr_dot * (c2 * e[1] + c3 * np.sin(e[2]))])
        e_eta = eta - eta_d
        g, ginv = self.g_nom, np.linalg.inv(self.g_nom)
        dy = np.zeros_like(y)

        d_hat = zeta + self.Xi @ eta if self.obs else np.zeros(2)
        tau_c = -ginv @ d_hat if self.obs else np.zeros(2)
        tau_f = ginv @ eta_d_dot if self.ff else np.zeros(2)
        if self.kind == cl.K_AC:
            dPhi = self.grad_phi(e_eta)
            tau_o = -0.5 * self.Rinv @ g.T @ dPhi.T @ Wa
            om = dPhi @ (g @ tau_o)
            delta = e_eta @ self.Q @ e_eta + tau_o @ self.R @ tau_o + Wc @ om
            rho = 1.0 + self.sigma * om @ Gam @ om
            dy[10:13] = -self.kc * Gam @ om * delta / rho
            dy[16:25] = (-self.kc * Gam @ np.outer(om, om) @ Gam / rho).ravel()
            D = dPhi @ g @ self.Rinv @ g.T @ dPhi.T
            dy[13:16] = (-self.ka1 / np.sqrt(1 + om @ om) * D @ (Wa - Wc) * delta
                         - self.ka2 * (Wa - Wc))
        elif self.kind == cl.K_LQR:
            tau_o = -self.K @ e_eta
        elif self.kind == cl.K_PD:
            e_dot_f = (e_eta - z) / self.tf
            tau_o = -ginv @ (self.kp * e_eta + self.kd * e_dot_f)
            dy[25:27] = e_dot_f
        else:
            tau_o = np.zeros(2)
        tau_pe = np.zeros(2)
        if self.expl and t < self.t_expl:
            k = 0.1 * np.exp(-0.5 * t)
            tau_pe = k * np.array([np.cos(t) * np.sin(t) ** 2 + np.cos(0.1 * t) * np.sin(2 * t) ** 2,
                                   np.cos(0.5 * t) * np.sin(-1.2 * t) ** 2 + np.sin(t) ** 5])
        tau = tau_c + tau_f + tau_o + tau_pe
        tau_d = np.array(evaluate.py_func(self._table, t))
        S = np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])
        dy[0:3] = S @ eta
        dy[3:5] = self.g_true @ (tau - tau_d)
        dy[5:8] = [vr * np.cos(qd[2]), vr * np.sin(qd[2]), wr]
        if self.obs:
            dy[8:10] = -self.Xi @ (zeta + self.Xi @ eta + g @ tau)
        return dy

    def solve(self, t_end: float, method: str = "LSODA", rtol: float = 1e-8, atol: float = 1e-10, t_eval=None):
        # the probing signal switches off at t_explore: integrate the two pieces separately
        cuts = [0.0] + ([self.t_expl] if self.expl and 0 < self.t_expl < t_end else []) + [t_end]
        y = self.y0()
        ts, ys = [], []
        for a, b in zip(cuts[:-1], cuts[1:]):
            te = None if t_eval is None else [t for t in t_eval if a <= t <= b]
            sol = solve_ivp(self, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=te)
            if not sol.success:
                raise RuntimeError(sol.message)
            y = sol.y[:, -1]
            ts.append(sol.t)
            ys.append(sol.y)
        return np.concatenate(ts), np.concatenate(ys, axis=1), y

    @staticmethod
    def weights(y):
        return y[10:13], y[13:16]

    @staticmethod
    def pose(y):
        return y[0:3]
