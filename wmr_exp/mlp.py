"""Torch MLP actor-critic for a control-affine system ẋ = f(x) + g(x) u with cost ∫ xᵀQx + uᵀRu.

Critic  V̂(x) = ‖φ(x) − φ(0)‖²        (φ an MLP; V̂(0) = 0 and V̂ ≥ 0 by construction)
Actor   û(x) = ψ(x) − ψ(0)           (ψ an MLP; û(0) = 0 by construction)

One learning step at a batch of states X (the live state, plus optionally states sampled in a
box: Bellman-error extrapolation, possible because f and g are known):

  HJB residual  δ(x) = xᵀQx + ûᵀRû + ∇V̂(x)ᵀ (f(x) + g(x) û(x))        (∇V̂ by autograd)
  critic        minimise mean(δ² / ρ²), û held fixed  (policy evaluation)
  actor         minimise mean(H(x, û(x)) / ρ), ∇V̂ held fixed, H = ûᵀRû + ∇V̂ᵀ g û
                (policy improvement: H is convex in u, its minimiser is the greedy policy
                −½ R⁻¹ gᵀ ∇V̂)

with ρ = 1 + xᵀx normalising the residual like the polynomial critic's 1 + σωᵀΓω, so that far
points do not dominate.  Both by Adam.  Everything is float64 and seeded: the same seed gives
the same weights bit for bit (single-threaded torch inside the learner's calls).

This module imports torch; it is only imported when an MLP learner is selected.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

ACTIVATIONS = {
    "tanh": torch.nn.Tanh,
    "softplus": torch.nn.Softplus,
    "silu": torch.nn.SiLU,
    "elu": torch.nn.ELU,
    "gelu": torch.nn.GELU,
}
DTYPE = torch.float64
EVAL_EVERY = 20  # ticks between evaluations of the mlp_V_err diagnostic


def _net(n_in: int, n_out: int, depth: int, width: int, activation: str) -> torch.nn.Sequential:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation: {activation!r} is not available; allowed: {sorted(ACTIVATIONS)}")
    if depth < 1 or width < 1:
        raise ValueError(f"depth and width must be ≥ 1; got depth={depth}, width={width}")
    layers: list[torch.nn.Module] = []
    n = n_in
    for _ in range(depth):
        layers += [torch.nn.Linear(n, width, dtype=DTYPE), ACTIVATIONS[activation]()]
        n = width
    layers.append(torch.nn.Linear(n, n_out, dtype=DTYPE))
    return torch.nn.Sequential(*layers)


@contextlib.contextmanager
def _single_thread():
    """Small networks are fastest single-threaded, and it makes reductions deterministic."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class MLPActorCritic:
    """The learner; system-agnostic (the caller provides f and g at the batch states)."""

    def __init__(self, *, n_x: int, n_u: int, Q, R, critic_depth: int = 2, critic_width: int = 32,
                 critic_features: int = 8, actor_depth: int = 2, actor_width: int = 32,
                 activation: str = "tanh", lr_critic: float = 1e-2, lr_actor: float = 1e-2,
                 updates: int = 1, n_points: int = 0, extent=1.0, lr_halving: float = 0.0,
                 seed: int = 0):
        self.n_x, self.n_u = int(n_x), int(n_u)
        self.Q = torch.as_tensor(np.asarray(Q, dtype=float), dtype=DTYPE)
        self.R = torch.as_tensor(np.asarray(R, dtype=float), dtype=DTYPE)
        self.Q_np, self.R_np = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
        if self.Q.shape != (self.n_x, self.n_x) or self.R.shape != (self.n_u, self.n_u):
            raise ValueError(f"Q must be {self.n_x}×{self.n_x} and R {self.n_u}×{self.n_u}; "
                             f"got {tuple(self.Q.shape)} and {tuple(self.R.shape)}")
        self.Rinv_np = np.linalg.inv(self.R_np)
        self.updates = int(updates)
        if self.updates < 1:
            raise ValueError(f"updates must be ≥ 1; got {updates}")
        self.n_points = int(n_points)
        ext = np.broadcast_to(np.asarray(extent, dtype=float), (self.n_x,))
        self.lo, self.hi = -ext.copy(), ext.copy()
        self.rng = np.random.default_rng(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.phi = _net(self.n_x, critic_features, critic_depth, critic_width, activation)
            self.psi = _net(self.n_x, self.n_u, actor_depth, actor_width, activation)
        self.opt_c = torch.optim.Adam(self.phi.parameters(), lr=lr_critic)
        self.opt_a = torch.optim.Adam(self.psi.parameters(), lr=lr_actor)
        self.lr0 = (float(lr_critic), float(lr_actor))
        # step sizes lr/(1 + k/k_half) after k learning steps (0: constant): Adam with a
        # constant step leaves a noise floor; the decay lets the weights settle
        self.lr_halving = float(lr_halving)
        self.k = 0
        self._zero = torch.zeros(1, self.n_x, dtype=DTYPE)

    # ---- the two approximators -------------------------------------------------------------
    def _value(self, X: torch.Tensor) -> torch.Tensor:
        d = self.phi(X) - self.phi(self._zero)
        return (d * d).sum(-1)

    def _policy(self, X: torch.Tensor) -> torch.Tensor:
        return self.psi(X) - self.psi(self._zero)

    def _value_grad(self, X: torch.Tensor, create_graph: bool):
        X = X.detach().requires_grad_(True)
        V = self._value(X)
        (dV,) = torch.autograd.grad(V.sum(), X, create_graph=create_graph)
        return V, dV

    # ---- numpy interface -------------------------------------------------------------------
    def value(self, X) -> np.ndarray:
        """V̂ at the rows of X."""
        with _single_thread():
            with torch.no_grad():
                return self._value(torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)).numpy()

    def value_grad(self, X) -> np.ndarray:
        with _single_thread():
            _, dV = self._value_grad(torch.as_tensor(np.atleast_2d(X), dtype=DTYPE), False)
            return dV.numpy()

    def policy(self, X) -> np.ndarray:
        """û at the rows of X."""
        with _single_thread():
            with torch.no_grad():
                return self._policy(torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)).numpy()

    def greedy(self, X, G) -> np.ndarray:
        """The critic's greedy policy −½ R⁻¹ gᵀ ∇V̂ at the rows of X (G: (B, n_x, n_u))."""
        dV = self.value_grad(X)
        return -0.5 * np.einsum("ij,bkj,bk->bi", self.Rinv_np, np.asarray(G), dV)

    def residual(self, X, F, G) -> np.ndarray:
        """HJB residual δ of the current critic and actor at the rows of X."""
        with _single_thread():
            Xt = torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)
            _, dV = self._value_grad(Xt, False)
            with torch.no_grad():
                return self._delta(Xt, torch.as_tensor(np.array(F, dtype=float), dtype=DTYPE),
                                   torch.as_tensor(np.array(G, dtype=float), dtype=DTYPE),
                                   self._policy(Xt), dV).numpy()

    def _delta(self, X, F, G, U, dV):
        cost = torch.einsum("bi,ij,bj->b", X, self.Q, X) + torch.einsum("bi,ij,bj->b", U, self.R, U)
        xdot = F + torch.einsum("bij,bj->bi", G, U)
        return cost + (dV * xdot).sum(-1)

    def sample(self) -> np.ndarray:
        """Extrapolation states for one learning step (uniform in the box; seeded)."""
        return self.rng.uniform(self.lo, self.hi, size=(self.n_points, self.n_x))

    def learn(self, X, F, G) -> tuple[float, float]:
        """`updates` critic and actor steps at the batch (X, f(X), g(X)); returns the last
        (critic loss, actor loss)."""
        with _single_thread():
            X = torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)
            F = torch.as_tensor(np.array(F, dtype=float), dtype=DTYPE)
            G = torch.as_tensor(np.array(G, dtype=float), dtype=DTYPE)
            rho = 1.0 + (X * X).sum(-1)
            lc = la = 0.0
            for _ in range(self.updates):
                if self.lr_halving > 0.0:
                    f = 1.0 / (1.0 + self.k / self.lr_halving)
                    self.opt_c.param_groups[0]["lr"] = self.lr0[0] * f
                    self.opt_a.param_groups[0]["lr"] = self.lr0[1] * f
                self.k += 1
                # policy evaluation: δ → 0 with the actor fixed
                with torch.no_grad():
                    U = self._policy(X)
                _, dV = self._value_grad(X, True)
                delta = self._delta(X, F, G, U, dV)
                loss_c = ((delta / rho) ** 2).mean()
                self.opt_c.zero_grad(set_to_none=True)
                loss_c.backward()
                self.opt_c.step()
                # policy improvement: minimise the Hamiltonian with the critic fixed
                _, dV = self._value_grad(X, False)
                U = self._policy(X)
                ham = torch.einsum("bi,ij,bj->b", U, self.R, U) + (dV * torch.einsum("bij,bj->bi", G, U)).sum(-1)
                loss_a = (ham / rho).mean()
                self.opt_a.zero_grad(set_to_none=True)
                loss_a.backward()
                self.opt_a.step()
                lc, la = float(loss_c.detach()), float(loss_a.detach())
            return lc, la

    def fit_prior(self, P0, G_fn, steps: int = 500, lr: float = 1e-2) -> tuple[float, float]:
        """Warm start (before learning): fit the critic to the quadratic prior xᵀP0x and the
        actor to its greedy policy −R⁻¹g(x)ᵀP0x on states sampled in the box, by Adam from the
        seeded initial weights.  This is the MLP counterpart of the polynomial learner's
        Ŵc(0), Ŵa(0): policy iteration needs an admissible (stabilizing) initial policy, and a
        random actor is not one.  Returns the final (critic, actor) fit errors (relative RMS)."""
        P0 = torch.as_tensor(np.asarray(P0, dtype=float), dtype=DTYPE)
        Rinv = torch.as_tensor(self.Rinv_np, dtype=DTYPE)
        opt_c = torch.optim.Adam(self.phi.parameters(), lr=lr)
        opt_a = torch.optim.Adam(self.psi.parameters(), lr=lr)
        ec = ea = float("nan")
        n = max(self.n_points, 64)
        with _single_thread():
            for _ in range(int(steps)):
                Xn = self.rng.uniform(self.lo, self.hi, size=(n, self.n_x))
                X = torch.as_tensor(Xn, dtype=DTYPE)
                G = torch.as_tensor(np.array(G_fn(Xn), dtype=float), dtype=DTYPE)
                V0 = torch.einsum("bi,ij,bj->b", X, P0, X)
                U0 = -torch.einsum("ij,bkj,bk->bi", Rinv, G, X @ P0)
                lc = ((self._value(X) - V0) ** 2).mean()
                la = ((self._policy(X) - U0) ** 2).sum(-1).mean()
                opt_c.zero_grad(set_to_none=True)
                lc.backward()
                opt_c.step()
                opt_a.zero_grad(set_to_none=True)
                la.backward()
                opt_a.step()
                ec = float(torch.sqrt(lc.detach() / (V0 ** 2).mean()))
                ea = float(torch.sqrt(la.detach() / (U0 ** 2).sum(-1).mean()))
        return ec, ea

    def weight_norms(self) -> tuple[float, float]:
        with torch.no_grad():
            nc = float(torch.sqrt(sum((q * q).sum() for q in self.phi.parameters())))
            na = float(torch.sqrt(sum((q * q).sum() for q in self.psi.parameters())))
        return nc, na

    def state_dict(self) -> dict:
        return {"critic": {k: v.clone() for k, v in self.phi.state_dict().items()},
                "actor": {k: v.clone() for k, v in self.psi.state_dict().items()}}


class RobotMLP:
    """The MLP learner in the robot's dynamic loop: the velocity-error system ė = g τ_o (f = 0,
    g = M̄⁻¹B̄ of the nominal plant), driven tick by tick by the engine's external path."""

    #: extra signal columns (one value per tick), documented in the README
    COLUMNS = ("mlp_loss_critic", "mlp_loss_actor", "mlp_delta", "mlp_V_hat",
               "mlp_norm_critic", "mlp_norm_actor", "mlp_V_err")

    def __init__(self, cfg, g, Q, R, seed: int, P=None):
        ext = cfg.extrapolation
        self.g = np.asarray(g, dtype=float)
        self.learner = MLPActorCritic(
            n_x=2, n_u=2, Q=Q, R=R, critic_depth=cfg.critic.depth, critic_width=cfg.critic.width,
            critic_features=cfg.critic.features, actor_depth=cfg.actor.depth, actor_width=cfg.actor.width,
            activation=str(getattr(cfg.activation, "value", cfg.activation)), lr_critic=cfg.lr_critic,
            lr_actor=cfg.lr_actor, lr_halving=cfg.lr_halving, updates=cfg.updates, n_points=ext.n,
            extent=[float(v) for v in ext.extent], seed=seed)
        self.prior_fit = (float("nan"), float("nan"))
        if cfg.prior is not None:
            w = [float(v) for v in cfg.prior]
            P0 = np.array([[w[0], 0.5 * w[1]], [0.5 * w[1], w[2]]])
            self.prior_fit = self.learner.fit_prior(
                P0, lambda X: np.broadcast_to(self.g, (len(X), 2, 2)), steps=cfg.prior_steps)
        self.freeze = bool(cfg.freeze)
        # progress diagnostic: relative L2 error of V̂ against eᵀPe on a grid of the box
        self.k = 0
        self.P = None if P is None else np.asarray(P, dtype=float)
        if self.P is not None:
            ext = np.asarray([float(v) for v in cfg.extrapolation.extent])
            a, b = (np.linspace(-x, x, 11) for x in ext)
            self.E = np.array(np.meshgrid(a, b, indexing="ij")).reshape(2, -1).T
            self.Vs = np.einsum("bi,ij,bj->b", self.E, self.P, self.E)

    def tick(self, t: float, e: np.ndarray) -> tuple[np.ndarray, tuple]:
        """τ_o at the measured error e = (e_v, e_w) with the current actor, then one learning
        step; returns (τ_o, extra columns)."""
        L = self.learner
        tau = L.policy(e)[0]
        X = np.vstack([e[None, :], L.sample()]) if L.n_points else e[None, :]
        F = np.zeros_like(X)
        G = np.broadcast_to(self.g, (X.shape[0], 2, 2))
        live_delta = float(L.residual(X[:1], F[:1], G[:1])[0])
        vhat = float(L.value(e)[0])
        lc = la = float("nan")
        if not self.freeze:
            lc, la = L.learn(X, F, G)
        nc, na = L.weight_norms()
        verr = float("nan")
        if self.P is not None and self.k % EVAL_EVERY == 0:
            verr = float(np.linalg.norm(L.value(self.E) - self.Vs) / np.linalg.norm(self.Vs))
        self.k += 1
        return tau, (lc, la, live_delta, vhat, nc, na, verr)
