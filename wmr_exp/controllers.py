"""Controllers: small objects that pack their parameters and initial states for the compiled
closed loop.  Every controller shares the hierarchical structure of the paper (kinematic law,
optional observer and feedforward, probing signal) and differs in its optimal term:

  PD           τ_o = −g⁻¹ (K_p e_η + K_d ė_η)                    (baseline; no observer/ff by default)
  ActorCritic  τ_o = τ̂_o of (32), learning by (33)-(35) (+ remedies as options)
  LQR          τ_o = −K e_η with K = R⁻¹gᵀP                     (the optimum)

Interface: ``pack(p)`` writes the controller block of the parameter vector, ``init_state(x, sig0)``
writes its initial internal states given the signals at t = 0 (``sig0``, layout
``closedloop.SIGNALS``), ``final_weights(x)`` reads (Wc, Wa) back.
"""

from __future__ import annotations

import numpy as np

from . import closedloop as cl
from . import learners
from .optimal import riccati
from .plant import PlantParams


def _mat(m) -> np.ndarray:
    return np.asarray([[float(v) for v in row] for row in m], dtype=float)


class Hierarchical:
    kind = cl.K_NONE

    def __init__(self, cfg, nominal: PlantParams):
        self.cfg = cfg
        self.name = str(cfg.name)
        self.nominal = nominal
        self.g = nominal.g()
        self.Q = _mat(cfg.Q)
        self.R = _mat(cfg.R)
        self.P, self.K, self.W_star = riccati(self.g, self.Q, self.R)

    def pack(self, p: np.ndarray) -> None:
        c, o = self.cfg, cl.P_CTRL
        p[o + cl.C_KIND] = self.kind
        p[o + cl.C_C1], p[o + cl.C_C2], p[o + cl.C_C3] = c.c1, c.c2, c.c3
        p[o + cl.C_OBS] = float(bool(c.observer))
        p[o + cl.C_XI1], p[o + cl.C_XI2] = (float(v) for v in c.xi)
        p[o + cl.C_FF] = float(bool(c.feedforward))
        p[o + cl.C_EXPL] = float(bool(c.exploration))
        p[o + cl.C_TEXPL] = c.t_explore
        p[o + cl.C_Q:o + cl.C_Q + 4] = self.Q.ravel()
        p[o + cl.C_R:o + cl.C_R + 4] = self.R.ravel()

    def init_state(self, x: np.ndarray, sig0: np.ndarray) -> None:
        if self.cfg.observer:
            xi = [float(v) for v in self.cfg.xi]
            # ζ(0) = −Ξ η(0) (so d̂(0) = 0), with η(0) as measured (any plant model)
            x[cl.X_Z] = -xi[0] * sig0[cl.S_VM]
            x[cl.X_Z + 1] = -xi[1] * sig0[cl.S_WM]

    def final_weights(self, x: np.ndarray):
        return None, None

    def active_states(self) -> np.ndarray:
        """Mask of the states this controller's loop evolves (the Jacobian skips the others)."""
        m = np.zeros(cl.N_X, dtype=np.bool_)
        m[[cl.X_X, cl.X_Y, cl.X_TH, cl.X_V, cl.X_W, cl.X_XD, cl.X_YD, cl.X_THD]] = True
        if self.cfg.observer:
            m[cl.X_Z:cl.X_Z + 2] = True
        m[self.extra_states()] = True
        return m

    def extra_states(self) -> slice:
        return slice(0, 0)

    def breakpoints(self) -> list[float]:
        """Times where the control law is discontinuous (the integrator stops there)."""
        return [float(self.cfg.t_explore)] if self.cfg.exploration else []


class PD(Hierarchical):
    kind = cl.K_PD

    def pack(self, p):
        super().pack(p)
        o = cl.P_CTRL
        p[o + cl.C_KP:o + cl.C_KP + 2] = [float(v) for v in self.cfg.kp]
        p[o + cl.C_KD:o + cl.C_KD + 2] = [float(v) for v in self.cfg.kd]
        p[o + cl.C_TF] = self.cfg.t_filter

    def init_state(self, x, sig0):
        super().init_state(x, sig0)
        # start the derivative filter at the initial error, so ė_η(0) = 0 (no derivative kick)
        x[cl.X_F], x[cl.X_F + 1] = sig0[cl.S_EVM], sig0[cl.S_EWM]

    def extra_states(self):
        return slice(cl.X_F, cl.X_F + 2)


class LQR(Hierarchical):
    kind = cl.K_LQR

    def pack(self, p):
        super().pack(p)
        p[cl.P_CTRL + cl.C_K:cl.P_CTRL + cl.C_K + 4] = self.K.ravel()


class ActorCritic(Hierarchical):
    kind = cl.K_AC

    def pack(self, p):
        super().pack(p)
        c, o = self.cfg, cl.P_LEARN
        p[o + learners.LP_KC], p[o + learners.LP_KA1] = c.kc, c.ka1
        p[o + learners.LP_KA2], p[o + learners.LP_SIGMA] = c.ka2, c.sigma
        p[o + learners.LP_Q:o + learners.LP_Q + 4] = self.Q.ravel()
        p[o + learners.LP_R:o + learners.LP_R + 4] = self.R.ravel()
        p[o + learners.LP_RINV:o + learners.LP_RINV + 4] = np.linalg.inv(self.R).ravel()
        p[o + learners.LP_BETA] = c.forgetting
        p[o + learners.LP_GMAX] = c.gamma_max
        p[o + learners.LP_FREEZE] = float(bool(c.freeze))
        p[o + learners.LP_RESET] = c.reset_below
        if int(c.extrapolation.n) ** 2 > learners.MAX_PTS:  # before the grid is made: n may be huge
            raise ValueError(
                f"controller.extrapolation.n: {c.extrapolation.n}² points exceed the "
                f"maximum of {learners.MAX_PTS}; allowed: n ≤ {int(learners.MAX_PTS ** 0.5)}"
            )
        pts = learners.extrapolation_grid(c.extrapolation.n, c.extrapolation.extent)
        p[o + learners.LP_KCE] = c.extrapolation.gain
        p[o + learners.LP_NPTS] = len(pts)
        p[o + learners.LP_PTS:o + learners.LP_PTS + 2 * len(pts)] = pts.ravel()

    def initial_weights(self):
        wc0 = np.array([float(v) for v in self.cfg.Wc0])
        wa0 = wc0.copy() if self.cfg.Wa0 is None else np.array([float(v) for v in self.cfg.Wa0])
        return wc0, wa0

    def init_state(self, x, sig0):
        super().init_state(x, sig0)
        wc0, wa0 = self.initial_weights()
        x[cl.X_WC:cl.X_WC + 3] = wc0
        x[cl.X_WA:cl.X_WA + 3] = wa0
        x[cl.X_GAM:cl.X_GAM + 9] = (self.cfg.kappa * np.eye(3)).ravel()

    def extra_states(self):
        return slice(cl.X_WC, cl.X_GAM + 9)

    def gamma0(self) -> np.ndarray:
        return (self.cfg.kappa * np.eye(3)).ravel()

    def final_weights(self, x):
        return x[cl.X_WC:cl.X_WC + 3].copy(), x[cl.X_WA:cl.X_WA + 3].copy()


class MLPActorCritic(Hierarchical):
    """Torch MLP critic and actor (wmr_exp/mlp.py) learning online.  An *external* controller:
    the engine runs it tick by tick in Python (sampled mode) and the compiled loop applies the
    τ_o it returns through the hold vector (optimal kind K_EXT)."""

    kind = cl.K_EXT
    external = True

    def __init__(self, cfg, nominal: PlantParams):
        if "critic" not in cfg or "actor" not in cfg:
            raise ValueError("controller.kind: 'mlp' needs the MLP learner's keys (critic, actor, lr_*); "
                             "allowed: select it with controller=mlp_actor_critic")
        super().__init__(cfg, nominal)

    def start(self, seed: int):
        """A fresh learner for one run (the batch of one)."""
        return self.start_batch([self], [seed])

    @staticmethod
    def start_batch(ctrls: list, seeds: list[int], workers: int = 1):
        """Fresh learners for runs of these controllers, batched (one network call per tick for
        all of them, on `workers` threads; torch is imported here, only when this runs)."""
        from .mlp import RobotMLP

        return RobotMLP([(c.cfg, c.g, c.Q, c.R, int(s), c.P) for c, s in zip(ctrls, seeds)], workers=workers)

    def batch_key(self) -> tuple:
        """Runs whose controllers have equal keys can share one learner batch."""
        return mlp_key(self.cfg)


def mlp_key(cfg) -> tuple:
    """What the runs of one MLP learner batch must share (the architecture and the schedule);
    everything else (seed, Q, R, step sizes, box, prior weights, plant) may differ."""
    return ("mlp", int(cfg.critic.depth), int(cfg.critic.width), int(cfg.critic.features),
            int(cfg.actor.depth), int(cfg.actor.width), str(getattr(cfg.activation, "value", cfg.activation)),
            int(cfg.updates), int(cfg.extrapolation.n), cfg.prior is None, int(cfg.prior_steps),
            bool(cfg.freeze))


REGISTRY = {"pd": PD, "actor_critic": ActorCritic, "lqr": LQR, "none": Hierarchical,
            "mlp": MLPActorCritic}


def is_external(cfg) -> bool:
    """Whether the configured controller runs in the engine's Python tick loop."""
    kind = str(getattr(cfg.kind, "value", cfg.kind))
    return bool(getattr(REGISTRY.get(kind), "external", False))


def build(cfg, nominal: PlantParams) -> Hierarchical:
    kind = getattr(cfg.kind, "value", cfg.kind)
    try:
        cls = REGISTRY[str(kind)]
    except KeyError:
        raise ValueError(f"controller.kind: {kind!r} is not available; allowed: {sorted(REGISTRY)}") from None
    return cls(cfg, nominal)
