"""The learners on any control-affine system ẋ = f(x) + g(x) u, outside the robot.

    learn_polynomial(f, g, x0, Q=..., R=..., T=..., dt=..., basis=2, ...)  -> LearnResult
    learn_mlp(f, g, x0, Q=..., R=..., T=..., dt=..., critic=(2, 32, 8), ...) -> LearnResult

``f(x) -> (n,)`` and ``g(x) -> (n, m)`` are Python callables on numpy arrays; the cost is
∫ xᵀQx + uᵀRu dt and the learners regulate x to 0.

*Polynomial actor-critic* — the law of the robot's compiled learner (wmr_exp/learners.py,
Eqs. (32)-(35) of the paper with its errata, and the same options), written here in plain numpy
for an arbitrary basis and state-dependent f, g:

    τ̂ = −½ R⁻¹ gᵀ ∇Φᵀ Ŵa,   ω = ∇Φ (f + g τ̂),   δ = xᵀQx + τ̂ᵀRτ̂ + Ŵcᵀ ω
    Ŵ̇c = −k_c Γ ω δ / ρ − (k_ce/N) Σ_k Γ ω_k δ_k / ρ_k,             ρ = 1 + σ ωᵀΓω
    Γ̇  = β (1 − ‖Γ‖_F/Γ_max)⁺ Γ − k_c Γωωᵀ Γ/ρ − (k_ce/N) Σ_k Γ ω_kω_kᵀ Γ/ρ_k
    Ŵ̇a = −k_a1 δ/√(1 + ωᵀω) ∇Φ g R⁻¹ gᵀ ∇Φᵀ (Ŵa − Ŵc) − k_a2 (Ŵa − Ŵc)
    ẋ  = f + g (τ̂ + u_pe(t))

(the sums are Bellman-error extrapolation at fixed states x_k).  The compiled kernel is
specialised to the robot (two states, three basis functions, f = 0, constant g) for speed; a
general basis and general f, g need this numpy version.  ``tests/test_learners.py`` checks that
the two give the same rates on the robot's case.  All states (x, Ŵc, Ŵa, Γ) form one ODE,
integrated by classic RK4 with step ``dt`` (``method="rk4"``) or by a scipy ``solve_ivp``
method (e.g. ``"Radau"`` for stiff gains, such as the paper's) with output every ``dt``.

*MLP actor-critic* — wmr_exp/mlp.py (torch): at each control tick of period ``dt`` the actor
gives u, one learning step is taken (the live state plus ``n_points`` sampled states), and x is
integrated over the tick by RK4 with u held (zero-order hold).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

__all__ = ["Basis", "LearnResult", "learn_polynomial", "learn_mlp", "grid"]


# ---- polynomial bases ---------------------------------------------------------------------------
class Basis:
    """Monomials Φ_i(x) = Π_j x_j^{a_ij} given by an exponent table a (n_basis × n_x)."""

    def __init__(self, exponents):
        a = np.asarray(exponents, dtype=int)
        if a.ndim != 2 or a.shape[0] == 0 or (a < 0).any():
            raise ValueError("basis exponents must be a non-empty (n_basis, n_x) table of integers ≥ 0")
        if (a.sum(1) == 0).any():
            raise ValueError("basis: a constant monomial cannot be a value-function term (V(0) = 0)")
        rows, counts = np.unique(a, axis=0, return_counts=True)
        if (counts > 1).any():  # two equal regressors: the critic's weights are not determined
            raise ValueError(f"basis: monomials {rows[counts > 1].tolist()} appear more than once; allowed: "
                             f"distinct exponent rows")
        self.exponents = a

    @classmethod
    def polynomial(cls, n_x: int, degree: int, *, min_degree: int = 2) -> "Basis":
        """All monomials of total degree min_degree..degree, graded, then lexicographic with the
        first state's power decreasing (for n_x = 2, degree 2: x1², x1 x2, x2²)."""
        if degree < min_degree or min_degree < 1:
            raise ValueError(f"basis degree must be ≥ min_degree ≥ 1; got degree={degree}, min_degree={min_degree}")
        rows = []
        for d in range(min_degree, degree + 1):
            rows += sorted((e for e in itertools.product(range(d + 1), repeat=n_x) if sum(e) == d), reverse=True)
        return cls(rows)

    @property
    def n(self) -> int:
        return self.exponents.shape[0]

    @property
    def n_x(self) -> int:
        return self.exponents.shape[1]

    def __call__(self, x) -> np.ndarray:
        return np.prod(np.asarray(x, dtype=float)[None, :] ** self.exponents, axis=1)

    def jacobian(self, x) -> np.ndarray:
        """∇Φ (n_basis × n_x)."""
        x = np.asarray(x, dtype=float)
        a = self.exponents
        J = np.zeros(a.shape)
        for j in range(a.shape[1]):
            aj = a.copy()
            aj[:, j] = np.maximum(a[:, j] - 1, 0)
            J[:, j] = a[:, j] * np.prod(x[None, :] ** aj, axis=1)
        return J

    def jacobian_batch(self, X) -> np.ndarray:
        """∇Φ at the rows of X: (N, n_basis, n_x)."""
        X = np.asarray(X, dtype=float)
        a = self.exponents
        J = np.zeros((X.shape[0],) + a.shape)
        for j in range(a.shape[1]):
            aj = a.copy()
            aj[:, j] = np.maximum(a[:, j] - 1, 0)
            J[:, :, j] = a[None, :, j] * np.prod(X[:, None, :] ** aj[None], axis=2)
        return J

    def quadratic_weights(self, P) -> np.ndarray:
        """Weights W with WᵀΦ(x) = xᵀPx: the basis must hold every degree-2 monomial whose
        coefficient in xᵀPx is not zero (P's symmetric part: P_ij + P_ji for x_i x_j)."""
        P = np.asarray(P, dtype=float)
        if P.shape != (self.n_x, self.n_x):
            raise ValueError(f"quadratic_weights: P of shape {P.shape}; allowed: ({self.n_x}, {self.n_x})")
        coef = {}
        for i in range(self.n_x):
            for j in range(i, self.n_x):
                e = np.zeros(self.n_x, dtype=int)
                e[i] += 1
                e[j] += 1
                coef[tuple(e.tolist())] = P[i, i] if i == j else P[i, j] + P[j, i]
        W = np.zeros(self.n)
        for k, e in enumerate(map(tuple, self.exponents.tolist())):
            if e in coef:
                W[k] = coef.pop(e)
        missing = [list(e) for e, c in coef.items() if c != 0.0]
        if missing:
            raise ValueError(f"quadratic_weights: xᵀPx has the monomials {missing} (exponents), which the basis "
                             f"lacks; allowed: a basis with every degree-2 monomial of xᵀPx")
        return W


def grid(n: int, extent, n_x: int) -> np.ndarray:
    """n^n_x points on the box |x_j| ≤ extent_j (extrapolation states)."""
    ext = np.broadcast_to(np.asarray(extent, dtype=float), (n_x,))
    axes = [np.linspace(-e, e, n) for e in ext]
    return np.array(list(itertools.product(*axes)), dtype=float)


@dataclass
class LearnResult:
    t: np.ndarray  # (N,) times
    x: np.ndarray  # (N, n_x) state
    u: np.ndarray  # (N, m) applied input
    delta: np.ndarray  # (N,) HJB residual at the live state
    Wc: np.ndarray | None = None  # (N, n_basis) critic history (polynomial)
    Wa: np.ndarray | None = None  # (N, n_basis) actor history (polynomial)
    Wc_final: np.ndarray | None = None
    Wa_final: np.ndarray | None = None
    basis: Basis | None = None
    learner: object = None  # the trained MLP learner (learn_mlp)
    losses: np.ndarray | None = None  # (N, 2) critic and actor losses (learn_mlp)
    weight_norms: np.ndarray | None = None  # (N, 2) critic and actor weight norms (learn_mlp)
    weights_final: dict = field(default_factory=dict)  # MLP: the final torch state dicts


def _as_basis(basis, n_x: int) -> Basis:
    if isinstance(basis, Basis):
        b = basis
    elif isinstance(basis, (int, np.integer)):
        b = Basis.polynomial(n_x, int(basis))
    else:
        b = Basis(basis)
    if b.n_x != n_x:
        raise ValueError(f"basis: its monomials have {b.n_x} variables but x0 has {n_x}")
    return b


def _check_common(f, g, x0, Q, R, T, dt):
    if not callable(f) or not callable(g):
        raise TypeError("f and g must be callables: f(x) -> (n,), g(x) -> (n, m)")
    x0 = np.asarray(x0, dtype=float).ravel()
    n = x0.size
    raw = np.asarray(g(x0), dtype=float)
    g0 = np.atleast_2d(raw)  # one state: g(x) may be the row of its m inputs
    if g0.ndim != 2 or g0.shape[0] != n or (raw.ndim < 2 and n != 1):
        raise ValueError(f"g(x0) must have shape ({n}, m), one row per state; got shape {raw.shape}")
    m = g0.shape[1]
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    if Q.shape != (n, n):
        raise ValueError(f"Q must be {n}×{n}; got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must be {m}×{m}; got {R.shape}")
    _cost_matrix("Q", Q, definite=False)
    _cost_matrix("R", R, definite=True)  # the greedy input −½R⁻¹gᵀ∇V needs R⁻¹
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be finite; got {x0.tolist()}")
    if np.asarray(f(x0), dtype=float).shape != (n,):
        raise ValueError(f"f(x0) must have shape ({n},)")
    if not (T > 0 and dt > 0 and math.isfinite(T) and math.isfinite(dt)):
        raise ValueError(f"T and dt must be positive finite numbers; got T={T}, dt={dt}")
    steps = T / dt
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):  # as the command line's sim.T
        raise ValueError(f"T must be a whole number of steps dt; got T={T}, dt={dt} ({steps!r} steps)")
    for name, v in (("f(x0)", f(x0)), ("g(x0)", raw)):
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise ValueError(f"{name} is not finite at x0 = {x0.tolist()}")
    return x0, n, m, Q, R


def _cost_matrix(name: str, M: np.ndarray, *, definite: bool) -> None:
    """Q (positive semi-definite) or R (positive definite): symmetric, finite."""
    kind = "positive definite" if definite else "positive semi-definite"
    if not np.all(np.isfinite(M)) or not np.allclose(M, M.T, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{name} must be a finite symmetric {kind} matrix; got {M.tolist()}")
    low = float(np.linalg.eigvalsh(M)[0])
    # a semi-definite matrix computed in floating point may have an eigenvalue of -1e-17
    if (definite and low <= 0.0) or low < -1e-12 * max(1.0, float(np.max(np.abs(M)))):
        raise ValueError(f"{name} must be symmetric {kind}; its smallest eigenvalue is {low:.6g}")


def _blame(f, g, states) -> str:
    """Which model callable gave a non-finite value at one of the finite states (a step's stage
    points), if one did."""
    scale = 1e3 * (1.0 + float(np.max(np.abs(states[0]))))  # states[0]: the last accepted state
    for x in states:
        if not np.all(np.isfinite(x)) or float(np.max(np.abs(x))) > scale:
            continue  # a stage point the step itself threw far off says nothing about f and g
        for name, fn in (("f", f), ("g", g)):
            if not np.all(np.isfinite(np.asarray(fn(x), dtype=float))):
                return f"{name}(x) returned a non-finite value at x = {np.asarray(x).tolist()}"
    return ""


def _exploration(exploration, m):
    if exploration is None:
        return lambda t: np.zeros(m)
    if not callable(exploration):
        raise TypeError("exploration must be None or a callable t -> (m,) probing input")
    return lambda t: np.asarray(exploration(t), dtype=float).reshape(m)


# ---- polynomial actor-critic ----------------------------------------------------------------------
class _PolyLaw:
    """Right-hand side of the joint ODE z = [x, Ŵc, Ŵa, Γ]."""

    def __init__(self, f, g, basis, Q, R, kc, ka1, ka2, sigma, forgetting, gamma_max, points,
                 kce, probe, n, m):
        self.f, self.g, self.basis = f, g, basis
        self.Q, self.R, self.Rinv = Q, R, np.linalg.inv(R)
        self.kc, self.ka1, self.ka2, self.sigma = kc, ka1, ka2, sigma
        self.beta, self.gmax = forgetting, gamma_max
        self.points, self.kce = points, kce
        self.probe, self.n, self.m, self.nb = probe, n, m, basis.n
        # the extrapolation states are fixed: precompute ∇Φ, f and g there
        self.Jk = basis.jacobian_batch(points)
        self.Fk = np.array([np.asarray(f(x), dtype=float) for x in points]).reshape(len(points), n)
        self.Gk = np.array([np.atleast_2d(np.asarray(g(x), dtype=float)) for x in points]).reshape(len(points), n, m)

    def split(self, z):
        n, nb = self.n, self.nb
        return z[:n], z[n:n + nb], z[n + nb:n + 2 * nb], z[n + 2 * nb:].reshape(nb, nb)

    def residual(self, x, wc, wa):
        """(τ̂, ω, δ, ∇Φ, g) at x."""
        J = self.basis.jacobian(x)
        gx = np.atleast_2d(np.asarray(self.g(x), dtype=float))
        tau = -0.5 * self.Rinv @ gx.T @ J.T @ wa
        om = J @ (np.asarray(self.f(x), dtype=float) + gx @ tau)
        delta = x @ self.Q @ x + tau @ self.R @ tau + wc @ om
        return tau, om, delta, J, gx

    def __call__(self, t, z):
        x, wc, wa, gam = self.split(z)
        gam = 0.5 * (gam + gam.T)  # see learners.rates: never feed back the antisymmetric part
        tau, om, delta, J, gx = self.residual(x, wc, wa)
        go = gam @ om
        rho = 1.0 + self.sigma * om @ go
        dwc = -self.kc * go * delta / rho
        dgam = -self.kc * np.outer(go, go) / rho
        if len(self.points):  # all extrapolation states at once (same law as `residual`)
            Xk = self.points
            tk = -0.5 * np.einsum("ij,bkj,blk,l->bi", self.Rinv, self.Gk, self.Jk, wa)
            ok = np.einsum("bij,bj->bi", self.Jk, self.Fk + np.einsum("bij,bj->bi", self.Gk, tk))
            dk = (np.einsum("bi,ij,bj->b", Xk, self.Q, Xk) + np.einsum("bi,ij,bj->b", tk, self.R, tk)
                  + ok @ wc)
            gk = ok @ gam  # rows Γω_k (Γ symmetric)
            rk = 1.0 + self.sigma * np.einsum("bi,bi->b", ok, gk)
            k = self.kce / len(Xk)
            dwc -= k * (gk * (dk / rk)[:, None]).sum(0)
            dgam -= k * np.einsum("bi,bj,b->ij", gk, gk, 1.0 / rk)
        if self.beta > 0.0:
            fade = 1.0 - np.linalg.norm(gam) / self.gmax
            if fade > 0.0:
                dgam += self.beta * fade * gam
        d = wa - wc
        Gm = gx @ self.Rinv @ gx.T
        dwa = -self.ka1 * delta / np.sqrt(1.0 + om @ om) * (J @ Gm @ J.T @ d) - self.ka2 * d
        u = tau + self.probe(t)
        dx = np.asarray(self.f(x), dtype=float) + gx @ u
        return np.concatenate([dx, dwc, dwa, dgam.ravel()])


def learn_polynomial(f: Callable, g: Callable, x0: Sequence[float], *, Q, R, T: float, dt: float,
                     basis=2, kc: float = 10.0, ka1: float = 50.0, ka2: float = 20.0,
                     sigma: float = 0.005, kappa: float = 2000.0, Wc0=None, Wa0=None,
                     forgetting: float = 0.0, gamma_max: float = 1.0e4, reset_below: float = 0.0,
                     extrapolation=None, extrapolation_gain: float = 1.0,
                     exploration: Callable | None = None, method: str = "rk4",
                     rtol: float = 1e-8, atol: float = 1e-10) -> LearnResult:
    """Run the polynomial actor-critic on ẋ = f(x) + g(x)u from x0 over [0, T].

    ``basis``: an int (all monomials of degree 2..basis), an exponent table, or a :class:`Basis`.
    ``Wc0`` defaults to zeros, ``Wa0`` to ``Wc0``; Γ(0) = ``kappa`` I.  ``extrapolation``: None or
    an (N, n_x) array of states (e.g. :func:`grid`) with total gain ``extrapolation_gain``.
    ``forgetting`` β with bound ``gamma_max`` on ‖Γ‖_F; ``reset_below``: Γ ← Γ(0) after any step
    with λ_min(Γ) below it (0: off).  ``exploration(t) -> (m,)`` is added to the input.
    ``method``: ``"rk4"`` (fixed step dt) or a ``scipy.integrate.solve_ivp`` method name.
    Returns the weight history on the grid t_k = k dt and the final weights.
    """
    x0, n, m, Q, R = _check_common(f, g, x0, Q, R, T, dt)
    b = _as_basis(basis, n)
    nb = b.n
    wc0 = np.zeros(nb) if Wc0 is None else np.asarray(Wc0, dtype=float).ravel()
    wa0 = wc0.copy() if Wa0 is None else np.asarray(Wa0, dtype=float).ravel()
    if wc0.size != nb or wa0.size != nb:
        raise ValueError(f"Wc0 and Wa0 must have {nb} entries (one per basis function)")
    if not (np.all(np.isfinite(wc0)) and np.all(np.isfinite(wa0))):
        raise ValueError(f"Wc0 and Wa0 must be finite; got Wc0={wc0.tolist()}, Wa0={wa0.tolist()}")
    pts = np.zeros((0, n)) if extrapolation is None else np.atleast_2d(np.asarray(extrapolation, dtype=float))
    if pts.size == 0:  # no states (e.g. []): no extrapolation
        pts = np.zeros((0, n))
    if pts.ndim != 2 or pts.shape[1] != n or not np.all(np.isfinite(pts)):
        raise ValueError(f"extrapolation states must be finite, with {n} columns; got shape {pts.shape}")
    law = _PolyLaw(f, g, b, Q, R, kc, ka1, ka2, sigma, forgetting, gamma_max, pts,
                   extrapolation_gain, _exploration(exploration, m), n, m)
    gamma0 = kappa * np.eye(nb)
    z = np.concatenate([x0, wc0, wa0, gamma0.ravel()])
    N = int(round(T / dt)) + 1
    ts = dt * np.arange(N)
    Z = np.empty((N, z.size))
    Z[0] = z
    if method == "rk4":
        for k in range(N - 1):
            t = ts[k]
            k1 = law(t, z)
            k2 = law(t + dt / 2, z + dt / 2 * k1)
            k3 = law(t + dt / 2, z + dt / 2 * k2)
            k4 = law(t + dt, z + dt * k3)
            last, z = z, z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            if not np.all(np.isfinite(z)):
                stages = (last, last + dt / 2 * k1, last + dt / 2 * k2, last + dt * k3)
                why = _blame(f, g, [zs[:n] for zs in stages]) or (f"RK4 step dt = {dt} too large for these gains; use a "
                                                 f"smaller dt or method='Radau'")
                raise FloatingPointError(f"learn_polynomial: non-finite state at t = {ts[k + 1]:.6g} ({why})")
            if reset_below > 0.0:
                gm = z[n + 2 * nb:].reshape(nb, nb)
                if np.linalg.eigvalsh(0.5 * (gm + gm.T))[0] < reset_below:
                    z[n + 2 * nb:] = gamma0.ravel()
            Z[k + 1] = z
    else:
        from scipy.integrate import solve_ivp

        if reset_below > 0.0:
            raise ValueError("reset_below: covariance resetting needs method='rk4' (it acts at steps)")
        sol = solve_ivp(law, (0.0, ts[-1]), z, method=method, t_eval=ts, rtol=rtol, atol=atol, max_step=dt)
        if not sol.success:
            raise RuntimeError(f"learn_polynomial: solve_ivp ({method}) failed: {sol.message}")
        Z = sol.y.T
    X = Z[:, :n]
    Wc = Z[:, n:n + nb]
    Wa = Z[:, n + nb:n + 2 * nb]
    U = np.empty((N, m))
    D = np.empty(N)
    for k in range(N):
        tau, _, D[k], _, _ = law.residual(X[k], Wc[k], Wa[k])
        U[k] = tau + law.probe(ts[k])
    return LearnResult(t=ts, x=X, u=U, delta=D, Wc=Wc, Wa=Wa, Wc_final=Wc[-1].copy(),
                       Wa_final=Wa[-1].copy(), basis=b)


# ---- MLP actor-critic -----------------------------------------------------------------------------
def learn_mlp(f: Callable, g: Callable, x0: Sequence[float], *, Q, R, T: float, dt: float,
              critic=(2, 32, 8), actor=(2, 32), activation: str = "tanh",
              lr_critic: float = 1e-2, lr_actor: float = 1e-2, lr_halving: float = 0.0,
              lr_warmup: float = 0.0, updates: int = 1, n_points: int = 32, extent=1.0, prior=None,
              prior_steps: int = 300, exploration: Callable | None = None,
              seed: int = 0) -> LearnResult:
    """Run the MLP actor-critic (wmr_exp/mlp.py) on ẋ = f(x) + g(x)u from x0 over [0, T].

    ``critic = (depth, width, features)``, ``actor = (depth, width)``; ``n_points`` states are
    drawn (seeded) from the box |x_j| ≤ extent_j at every learning step (Bellman-error
    extrapolation; 0: the live state only).  ``prior``: None (random seeded initial weights) or
    a matrix P0; the critic is then fitted to xᵀP0x and the actor to its greedy policy before
    the run (``prior_steps`` Adam steps) — policy iteration needs a stabilizing initial policy.
    Same seed, same result.  Returns the state, input, losses and weight-norm histories and the
    trained learner (``LearnResult.learner``: ``value``, ``policy``, ``greedy``).
    """
    from .mlp import MLPActorCritic

    x0, n, m, Q, R = _check_common(f, g, x0, Q, R, T, dt)
    if len(critic) != 3 or len(actor) != 2:
        raise ValueError("critic must be (depth, width, features) and actor (depth, width)")
    if isinstance(n_points, bool) or int(n_points) != n_points or n_points < 0:
        raise ValueError(f"n_points must be a whole number >= 0 (0: the live state only); got {n_points!r}")
    box = np.asarray(extent, dtype=float)
    if box.shape not in ((), (1,), (n,)) or not (np.all(np.isfinite(box)) and np.all(box > 0)):
        raise ValueError(f"extent must be a positive number or {n} positive numbers (one per state); got {extent!r}")
    if prior is not None:
        P0 = np.asarray(prior, dtype=float)
        if P0.shape != (n, n):
            raise ValueError(f"prior must be None or a matrix P0 (V ≈ xᵀP0x) of shape ({n}, {n}); got shape {P0.shape}")
        _cost_matrix("prior", P0, definite=False)
    L = MLPActorCritic(n_x=n, n_u=m, Q=Q, R=R, critic_depth=int(critic[0]), critic_width=int(critic[1]),
                       critic_features=int(critic[2]), actor_depth=int(actor[0]), actor_width=int(actor[1]),
                       activation=activation, lr_critic=lr_critic, lr_actor=lr_actor,
                       lr_halving=lr_halving, lr_warmup=lr_warmup, updates=updates, n_points=n_points,
                       extent=extent, seed=seed)

    def G_of(X):
        return np.array([np.atleast_2d(np.asarray(g(xi), dtype=float)) for xi in X])

    def F_of(X):
        return np.array([np.asarray(f(xi), dtype=float) for xi in X])

    if prior is not None:
        L.fit_prior(np.asarray(prior, dtype=float), G_of, steps=prior_steps)
    probe = _exploration(exploration, m)
    N = int(round(T / dt)) + 1
    ts = dt * np.arange(N)
    X = np.empty((N, n))
    U = np.empty((N, m))
    D = np.empty(N)
    losses = np.full((N, 2), np.nan)
    norms = np.empty((N, 2))
    x = x0.copy()
    for k in range(N):
        X[k] = x
        u = L.policy(x)[0] + probe(ts[k])
        U[k] = u
        B = np.vstack([x[None, :], L.sample()]) if n_points else x[None, :]
        Fb, Gb = F_of(B), G_of(B)
        D[k] = L.residual(B[:1], Fb[:1], Gb[:1])[0]
        if k == N - 1:
            norms[k] = L.weight_norms()
            break
        losses[k] = L.learn(B, Fb, Gb)
        norms[k] = L.weight_norms()

        def rhs(xx):
            return np.asarray(f(xx), dtype=float) + np.atleast_2d(np.asarray(g(xx), dtype=float)) @ u

        k1 = rhs(x)
        k2 = rhs(x + dt / 2 * k1)
        k3 = rhs(x + dt / 2 * k2)
        k4 = rhs(x + dt * k3)
        last, x = x, x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(x)):
            why = _blame(f, g, (last, last + dt / 2 * k1, last + dt / 2 * k2, last + dt * k3)) or ("the learner's input u is not finite" if not np.all(np.isfinite(u)) else "")
            raise FloatingPointError(f"learn_mlp: non-finite state at t = {ts[k + 1]:.6g}" + (f" ({why})" if why else ""))
    return LearnResult(t=ts, x=X, u=U, delta=D, learner=L, losses=losses, weight_norms=norms,
                       weights_final=L.state_dict())
