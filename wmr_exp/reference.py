"""An independent, straightforward implementation of the closed loop in plain numpy, written
in matrix form straight from the paper's equations (not from the compiled code).  It is the
"second integrator" the engine is checked against (scipy's Radau/LSODA on this right-hand side)
and the baseline of the engine benchmark.  It reads the composed config itself: the plant's
input gains, the reference velocities, the disturbance, the initial state and the LQR gain
(from ``scipy.linalg.solve_continuous_are``) are derived here from their documented
definitions, sharing no code with the engine's scenario, trajectory, disturbance or Riccati
modules.  Supports the actor-critic, PD and LQR controllers on the reduced plant, the harmonic
references (circle, line, sinusoid, varying) and the deterministic disturbance profiles; it is
deliberately unoptimized.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from . import closedloop as cl

#: What the reference covers (anything else is refused in one line naming the key).
TRAJECTORIES = ("circle", "line", "sinusoid", "varying")
PROFILES = ("paper", "none", "bias", "step", "impulse", "fast")
CONTROLLERS = {"actor_critic": cl.K_AC, "pd": cl.K_PD, "lqr": cl.K_LQR}


def _name(v) -> str:
    return str(getattr(v, "name", v))


def _refuse(key, got, allowed) -> None:
    raise ValueError(f"ReferenceLoop: {key}={got!r} is not covered; allowed: {allowed}")


class ReferenceLoop:
    """y = [q(3), η(2), q_d(3), ζ(2), Ŵc(3), Ŵa(3), Γ(9), z(2)], from a composed config."""

    def __init__(self, cfg):
        pc, c, tc, sim = cfg.plant, cfg.controller, cfg.trajectory, cfg.sim
        if _name(pc.model) != "reduced":
            _refuse("plant.model", _name(pc.model), "reduced")
        if pc.tau_max is not None:
            _refuse("plant.tau_max", pc.tau_max, "null")
        if float(pc.noise.pose) or float(pc.noise.velocity):
            _refuse("plant.noise", [float(pc.noise.pose), float(pc.noise.velocity)], "0")
        if _name(sim.mode) != "continuous":
            _refuse("sim.mode", _name(sim.mode), "continuous")
        if any(float(v) for v in sim.q0_spread):
            _refuse("sim.q0_spread", list(sim.q0_spread), "[0, 0, 0]")
        kind = _name(c.kind)
        if kind not in CONTROLLERS:
            _refuse("controller.kind", kind, ", ".join(CONTROLLERS))
        self.kind = CONTROLLERS[kind]
        if self.kind == cl.K_AC:
            for key, off in (("forgetting", 0.0), ("reset_below", 0.0), ("extrapolation.n", 0)):
                got = c.extrapolation.n if key == "extrapolation.n" else getattr(c, key)
                if got != off:
                    _refuse(f"controller.{key}", got, off)

        # plant (8): η̇ = g (τ − τ_d), g = M̄⁻¹ B̄; true = Table 1 × payload × mismatch, the
        # controller's model = Table 1 (× payload when it is known)
        known = bool(pc.payload.known)
        m, inertia, b, r = float(pc.m), float(pc.I), float(pc.b), float(pc.r)
        pm, pi = float(pc.payload.m), float(pc.payload.I)
        mm = {k: float(getattr(pc.mismatch, k)) for k in ("m", "I", "b", "r")}
        form = _name(pc.input_matrix)

        def gain(m_, i_, b_, r_):
            Bbar = (np.array([[1, 1], [r_, -r_]]) / b_ if form == "paper"
                    else np.array([[1, 1], [b_, -b_]]) / r_)
            return np.linalg.solve(np.diag([m_, i_]), Bbar)

        self.g_nom = gain(m * (pm if known else 1.0), inertia * (pi if known else 1.0), b, r)
        self.g_true = gain(m * pm * mm["m"], inertia * pi * mm["I"], b * mm["b"], r * mm["r"])

        self.c = np.array([c.c1, c.c2, c.c3], dtype=float)
        self.Xi = np.diag([float(v) for v in c.xi])
        self.obs, self.ff = bool(c.observer), bool(c.feedforward)
        self.expl, self.t_expl = bool(c.exploration), float(c.t_explore)
        self.Q = np.array([[float(v) for v in row] for row in c.Q])
        self.R = np.array([[float(v) for v in row] for row in c.R])
        self.Rinv = np.linalg.inv(self.R)
        # the velocity-error system ė = g τ_o: A = 0, B = g_nom
        P = solve_continuous_are(np.zeros((2, 2)), self.g_nom, self.Q, self.R)
        self.K = self.Rinv @ self.g_nom.T @ P
        self.frozen = False
        if self.kind == cl.K_AC:
            self.kc, self.ka1, self.ka2, self.sigma = c.kc, c.ka1, c.ka2, c.sigma
            self.frozen = bool(c.freeze)
        if self.kind == cl.K_PD:
            self.kp = np.array([float(v) for v in c.kp])
            self.kd = np.array([float(v) for v in c.kd])
            self.tf = float(c.t_filter)

        # reference velocities (v_r, w_r) and their rates, as the trajectory configs define them
        shape = _name(tc.name)
        if shape not in TRAJECTORIES:
            _refuse("trajectory.name", shape, ", ".join(TRAJECTORIES))
        v0, w0 = float(tc.v_r), 0.0 if shape == "line" else float(tc.w_r)
        av = omv = aw = omw = 0.0
        if shape == "varying":  # v_r + a_v sin(Ω_v t), w_r + a_w sin(Ω_w t)
            av, omv, aw, omw = float(tc.a_v), float(tc.omega_v), float(tc.a_w), float(tc.omega_w)

        def velocity(t):
            if shape == "sinusoid":  # θ_d = θ_d(0) + w_r t + A sin(Ω t)
                A, om = float(tc.amplitude), float(tc.omega)
                return v0, w0 + A * om * math.cos(om * t), 0.0, -A * om * om * math.sin(om * t)
            return (v0 + av * math.sin(omv * t), w0 + aw * math.sin(omw * t),
                    av * omv * math.cos(omv * t), aw * omw * math.cos(omw * t))

        self.velocity = velocity

        # disturbance: the sum of the listed profiles, each active for t_on ≤ t < t_off
        terms, self.switches = [], []
        dc = cfg.disturbance
        for prof in (_name(p) for p in dc.profiles):
            if prof not in PROFILES:
                _refuse("disturbance.profiles", prof, ", ".join(PROFILES))
            if prof == "paper":  # Eq. (36)
                pp = dc.paper
                k, wc, we = float(pp.scale), float(pp.carrier), float(pp.envelope)
                on, off = float(pp.t_on), math.inf if pp.t_off is None else float(pp.t_off)
                terms.append((on, off, lambda t, k=k, wc=wc, we=we: k * np.array(
                    [0.3 * math.sin(wc * t + 0.5), 0.2 * math.cos(wc * t + 0.4)]) * math.sin(we * t)))
            elif prof == "bias":
                a = np.array([float(v) for v in dc.bias.amplitude])
                on, off = 0.0, math.inf
                terms.append((on, off, lambda t, a=a: a))
            elif prof == "step":
                a = np.array([float(v) for v in dc.step.amplitude])
                on, off = float(dc.step.t_on), math.inf if dc.step.t_off is None else float(dc.step.t_off)
                terms.append((on, off, lambda t, a=a: a))
            elif prof == "impulse":
                a = np.array([float(v) for v in dc.impulse.amplitude])
                on = float(dc.impulse.t_on)
                off = on + float(dc.impulse.width)
                terms.append((on, off, lambda t, a=a: a))
            elif prof == "fast":  # (a1 sin ωt, a2 cos ωt), ω = 2π f
                a, om = np.array([float(v) for v in dc.fast.amplitude]), 2 * math.pi * float(dc.fast.frequency)
                on, off = float(dc.fast.t_on), math.inf if dc.fast.t_off is None else float(dc.fast.t_off)
                terms.append((on, off, lambda t, a=a, om=om: a * np.array([math.sin(om * t), math.cos(om * t)])))
            else:
                continue
            self.switches += [on, off]
        self._terms = terms

        # initial state: pose q0, velocity η0, the reference's start q_d0; ζ(0) = −Ξ η(0) (so
        # d̂(0) = 0), the learner's initial weights (Ŵa(0) = Ŵc(0) when Wa0 is null), Γ(0) = κ I,
        # the PD filter at the initial velocity error (no derivative kick)
        y = np.zeros(27)
        y[0:3] = [float(v) for v in sim.q0]
        y[3:5] = [float(v) for v in sim.eta0]
        y[5:8] = [float(v) for v in tc.q_d0]
        if self.obs:
            y[8:10] = -self.Xi @ y[3:5]
        if self.kind == cl.K_AC:
            y[10:13] = [float(v) for v in c.Wc0]
            y[13:16] = y[10:13] if c.Wa0 is None else [float(v) for v in c.Wa0]
            y[16:25] = (float(c.kappa) * np.eye(3)).ravel()
        if self.kind == cl.K_PD:
            y[25:27] = self._errors(0.0, y)[1]
        self._y0 = y

    def y0(self) -> np.ndarray:
        return self._y0.copy()

    def disturbance(self, t) -> np.ndarray:
        d = np.zeros(2)
        for on, off, f in self._terms:
            if on <= t < off:
                d = d + f(t)
        return d

    def _errors(self, t, y):
        """Pose error (12), the velocity error e_η = η − η_d of the law (15), and η_d, η̇_d."""
        q, eta, qd = y[0:3], y[3:5], y[5:8]
        vr, wr, vr_dot, wr_dot = self.velocity(t)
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
        return e, eta - eta_d, eta_d_dot

    @staticmethod
    def grad_phi(e):
        ev, ew = e
        return np.array([[2 * ev, 0.0], [ew, ev], [0.0, 2 * ew]])

    def __call__(self, t, y):
        q, eta, qd = y[0:3], y[3:5], y[5:8]
        zeta, Wc, Wa, Gam, z = y[8:10], y[10:13], y[13:16], y[16:25].reshape(3, 3), y[25:27]
        vr, wr, _, _ = self.velocity(t)
        th = q[2]
        _, e_eta, eta_d_dot = self._errors(t, y)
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
            if self.frozen:  # the learner keeps its initial weights
                dy[10:25] = 0.0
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
        tau_d = self.disturbance(t)
        S = np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])
        dy[0:3] = S @ eta
        dy[3:5] = self.g_true @ (tau - tau_d)
        dy[5:8] = [vr * np.cos(qd[2]), vr * np.sin(qd[2]), wr]
        if self.obs:
            dy[8:10] = -self.Xi @ (zeta + self.Xi @ eta + g @ tau)
        return dy

    def solve(self, t_end: float, method: str = "LSODA", rtol: float = 1e-8, atol: float = 1e-10, t_eval=None):
        # the right-hand side jumps where the probing signal ends (t_explore) and where a
        # disturbance switches: integrate the pieces between those times separately
        jumps = ([self.t_expl] if self.expl else []) + self.switches
        cuts = [0.0] + sorted({t for t in jumps if 0 < t < t_end}) + [t_end]
        y = self.y0()
        ts, ys = [], []
        for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
            # a time at a cut belongs to the piece that ends there (each time once)
            te = None if t_eval is None else [t for t in t_eval if (a < t or i == 0 and t == a) and t <= b]
            # the next piece starts from the state at b, which t_eval need not hold: solve at
            # te and b, and keep te's
            extra = int(te is not None and (not te or te[-1] != b))
            sol = solve_ivp(self, (a, b), y, method=method, rtol=rtol, atol=atol,
                            t_eval=None if te is None else te + [b] * extra)
            if not sol.success:
                raise RuntimeError(sol.message)
            y = sol.y[:, -1]
            ts.append(sol.t[:len(sol.t) - extra])
            ys.append(sol.y[:, :sol.y.shape[1] - extra])
        return np.concatenate(ts), np.concatenate(ys, axis=1), y

    @staticmethod
    def weights(y):
        return y[10:13], y[13:16]

    @staticmethod
    def pose(y):
        return y[0:3]
