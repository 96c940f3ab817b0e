"""Torch MLP actor-critic for a control-affine system ẋ = f(x) + g(x) u with cost ∫ xᵀQx + uᵀRu.

Critic  V̂(x) = ‖φ(x) − φ(0)‖²        (φ an MLP; V̂(0) = 0 and V̂ ≥ 0 by construction)
Actor   û(x) = ψ(x) − ψ(0)           (ψ an MLP; û(0) = 0 by construction)

One learning step at a batch of states X (the live state, plus optionally states sampled in a
box: Bellman-error extrapolation, possible because f and g are known):

  HJB residual  δ(x) = xᵀQx + ûᵀRû + ∇V̂(x)ᵀ (f(x) + g(x) û(x))
                (∇V̂ᵀẋ by forward mode through φ, so the critic step is one first-order
                backward pass; ∇V̂ itself, for the actor, by reverse mode)
  critic        minimise mean(δ² / ρ²), û held fixed  (policy evaluation)
  actor         minimise mean(H(x, û(x)) / ρ), ∇V̂ held fixed, H = ûᵀRû + ∇V̂ᵀ g û
                (policy improvement: H is convex in u, its minimiser is the greedy policy
                −½ R⁻¹ gᵀ ∇V̂)

with ρ = 1 + xᵀx normalising the residual like the polynomial critic's 1 + σωᵀΓω, so that far
points do not dominate.  Both by Adam.  Everything is float64 and seeded: the same seed gives
the same weights bit for bit (single-threaded torch inside the learner's calls).

Batched members.  :class:`MLPBatch` holds B independent learners of one architecture (depth,
width, activation, number of points) as stacked weight tensors (B, out, in): every operation of
a tick runs once for all members (batched matrix products, one autograd pass; the losses of
the members are summed, so each member's gradient is its own loss's gradient exactly), and
Adam is elementwise with a per-member step size.  Members keep their own seed (initial weights,
sampled states), Q, R, step sizes and box.  A member's arithmetic does not depend on the other
members nor on B (checked by tests/test_mlp_batch.py), so a member of a batch gives the results
of the same learner alone; :class:`MLPActorCritic` (one learner, numpy in and out) is the
batch of one.

This module imports torch; it is only imported when an MLP learner is selected.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes

import numpy as np
import torch
import torch.nn.functional as tF

ACTIVATIONS = {
    "tanh": torch.nn.Tanh,
    "softplus": torch.nn.Softplus,
    "silu": torch.nn.SiLU,
    "elu": torch.nn.ELU,
    "gelu": torch.nn.GELU,
}
#: the same functions as ACTIVATIONS' modules with their default arguments
_ACT_FN = {"tanh": torch.tanh, "softplus": tF.softplus, "silu": tF.silu, "elu": tF.elu, "gelu": tF.gelu}


def _tanh_d(z):
    h = torch.tanh(z)
    return h, 1.0 - h * h


def _softplus_d(z):
    return tF.softplus(z), torch.sigmoid(z)


def _silu_d(z):
    s = torch.sigmoid(z)
    return tF.silu(z), s * (1.0 + z * (1.0 - s))


def _elu_d(z):
    h = tF.elu(z)
    return h, torch.where(z > 0, torch.ones_like(z), h + 1.0)


def _gelu_d(z):
    return tF.gelu(z), 0.5 * (1.0 + torch.erf(z * 0.7071067811865476)) + z * torch.exp(-0.5 * z * z) * 0.3989422804014327


#: each activation with its derivative, (σ(z), σ'(z)), in differentiable torch operations
_ACT_D = {"tanh": _tanh_d, "softplus": _softplus_d, "silu": _silu_d, "elu": _elu_d, "gelu": _gelu_d}
DTYPE = torch.float64
EVAL_EVERY = 20  # ticks between evaluations of the mlp_V_err diagnostic
BETAS, EPS = (0.9, 0.999), 1e-8  # Adam's defaults
#: Elementwise kernels of the activations (tanh, softplus, ... and their derivatives) take a
#: vectorized path over whole SIMD blocks and a scalar one for the tail, and the two may round
#: differently (IEEE +, −, ×, ÷, √ do not).  Every member's block of hidden activations
#: (rows × width) and of weights is a multiple of ALIGN elements, so each element of each member
#: is computed on the same path whether the member is alone or in a batch.
ALIGN = 16


def _rows(N: int, widths) -> int:
    """Rows of a member's point block: the origin, N points, and padding until rows × width is
    a multiple of ALIGN for every hidden width (none for the default widths, 32)."""
    r = N + 1
    while any(r * w % ALIGN for w in widths):
        r += 1
    return r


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


def _keep_freed_memory() -> None:
    """glibc returns freed blocks above 128 KiB to the system at once (mmap), so every tensor
    of a batched tick (members × points × width doubles: ~0.5 MB at 32 members) comes back as
    fresh pages, a page fault each 4 KiB: about a fifth of a 32-member tick.  Keep them in the
    heap instead (the process's memory stays at its peak, a few MB here).  No-op elsewhere."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
        libc.mallopt(M_MMAP_THRESHOLD, 256 << 20)
        libc.mallopt(M_TRIM_THRESHOLD, 512 << 20)
    except (OSError, AttributeError):
        pass


_keep_freed_memory()


@contextlib.contextmanager
def _single_thread():
    """Small networks are fastest single-threaded, and it makes reductions deterministic.
    (Torch's intra-op thread count is per calling thread, so RobotMLP's worker threads each
    set their own.)"""
    n = torch.get_num_threads()
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class _Stack:
    """B MLPs of one architecture: the layers of `_net` (torch's default initialisation, drawn
    per member from its own seed), every member's weights in one row of a (B, P) tensor
    ``theta`` (one Adam update and one norm per network, not one per layer).  The passes use
    ``layers``, a copy of theta as contiguous weights (B, out, in) and biases (B, 1, out) that
    autograd differentiates directly, made again after each update (:meth:`descend`): views of
    theta would be copied in every pass, and each view's gradient would come back as a full
    (B, P) tensor of zeros but its block, summed over the layers."""

    def __init__(self, theta: torch.Tensor, shapes: list[tuple], activation: str):
        self.theta = theta  # (B, P), updated in place by Adam
        self.shapes = shapes  # per layer: weight (out, in), bias (1, out)
        self.params = [theta]
        self.activation = activation
        self.act = _ACT_FN[activation]
        self.refresh()

    @classmethod
    def of(cls, nets: list[torch.nn.Sequential], activation: str) -> "_Stack":
        shapes = []
        for j, p in enumerate(nets[0].parameters()):
            shapes.append(tuple(p.shape) if j % 2 == 0 else (1, p.shape[0]))
        rows = [torch.cat([p.detach().reshape(-1) for p in net.parameters()]) for net in nets]
        theta = torch.stack(rows)
        # padded to a multiple of ALIGN (see there); the padding gets zero gradients, so Adam
        # leaves it at 0
        theta = torch.cat([theta, theta.new_zeros(len(nets), -theta.shape[1] % ALIGN)], 1)
        return cls(theta.contiguous(), shapes, activation)

    def _views(self, theta) -> list[torch.Tensor]:
        """The layers of theta, each copied to fresh contiguous memory (a strided batch would
        let the matrix-product kernel vary with B)."""
        B, out, a = theta.shape[0], [], 0
        for shp in self.shapes:
            n = shp[0] * shp[1]
            w = theta.new_empty((B, *shp))
            w.view(B, n).copy_(theta[:, a:a + n])
            out.append(w)
            a += n
        return out

    def refresh(self) -> None:
        """``layers`` from theta (after theta changed)."""
        self.layers = [w.requires_grad_(True) for w in self._views(self.theta)]

    def descend(self, opt: "_Adam", loss: torch.Tensor, lr: torch.Tensor) -> None:
        """One step of `opt` on theta along the gradient of `loss` in the layers (the
        padding's gradient is 0)."""
        grads = torch.autograd.grad(loss, self.layers)
        B = self.theta.shape[0]
        parts = [g.reshape(B, -1) for g in grads]
        pad = self.theta.shape[1] - sum(g.shape[1] for g in parts)
        if pad:
            parts.append(self.theta.new_zeros(B, pad))
        opt.step([torch.cat(parts, 1)], lr)
        self.refresh()

    def __call__(self, X: torch.Tensor) -> torch.Tensor:
        """X (B, N, in) -> (B, N, out)."""
        ps = self.layers
        h = X
        last = len(ps) // 2 - 1
        for i in range(0, len(ps), 2):
            h = torch.baddbmm(ps[i + 1], h, ps[i].transpose(1, 2))
            if i // 2 < last:
                h = self.act(h)
        return h

    def jvp(self, X: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The outputs at X and their directional derivatives along T (forward mode: one
        tangent per point), both differentiable in the weights."""
        ps = self.layers
        act_d = _ACT_D[self.activation]
        h, t = X, T
        last = len(ps) // 2 - 1
        for i in range(0, len(ps), 2):
            Wt = ps[i].transpose(1, 2)
            h, t = torch.baddbmm(ps[i + 1], h, Wt), torch.bmm(t, Wt)
            if i // 2 < last:
                h, dh = act_d(h)
                t = t * dh
        return h, t

    def take(self, idx) -> "_Stack":
        return _Stack(self.theta[idx].clone(), self.shapes, self.activation)

    def state_dict(self, b: int) -> dict:
        """Member b's weights with the keys of the equivalent torch.nn.Sequential."""
        ps = self._views(self.theta[b:b + 1])
        out = {}
        for j in range(0, len(ps), 2):
            out[f"{j}.weight"] = ps[j][0]
            out[f"{j}.bias"] = ps[j + 1][0, 0]
        return out

    def sq_norm(self) -> torch.Tensor:
        """Σ of the squared weights per member, (B,)."""
        t = self.theta
        return (t * t).sum(1)


class _Adam:
    """Adam (torch.optim.Adam's default single-tensor update) over stacked members, with a
    step size per member; every member takes a step at each call."""

    def __init__(self, params: list[torch.Tensor]):
        self.params = params
        self.m = [torch.zeros_like(p, requires_grad=False) for p in params]
        self.v = [torch.zeros_like(p, requires_grad=False) for p in params]
        self.t = 0

    def step(self, grads, lr: torch.Tensor) -> None:
        self.t += 1
        b1, b2 = BETAS
        bc1 = 1.0 - b1 ** self.t
        bc2 = (1.0 - b2 ** self.t) ** 0.5
        with torch.no_grad():
            for p, g, m, v in zip(self.params, grads, self.m, self.v):
                m.lerp_(g, 1.0 - b1)
                v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
                denom = (v.sqrt() / bc2).add_(EPS)
                step = (lr / bc1).view(-1, *([1] * (p.dim() - 1)))
                p.sub_(step * (m / denom))

    def take(self, params, idx) -> "_Adam":
        new = _Adam.__new__(_Adam)
        new.params = params
        new.m = [m[idx].clone() for m in self.m]
        new.v = [v[idx].clone() for v in self.v]
        new.t = self.t
        return new


def _per_member(v, B: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        a = np.full(B, float(a))
    if a.shape != (B,):
        raise ValueError(f"{name}: expected one value or {B} (one per member); got shape {a.shape}")
    return a


def _tensor(a) -> torch.Tensor:
    # a copy: inputs may be read-only views (np.broadcast_to), which torch must not share
    return torch.from_numpy(np.array(a, dtype=float))


def _quad(X, M):
    """xᵀ M x per point: X (B, N, n), M (B, n, n) -> (B, N)."""
    return (torch.bmm(X, M) * X).sum(-1)


def _apply(G, U):
    """g(x) u per point: G (B, N, n_x, n_u), U (B, N, n_u) -> (B, N, n_x)."""
    return (G * U.unsqueeze(-2)).sum(-1)


class MLPBatch:
    """B learners of one architecture, evaluated and trained together.

    Arrays are per member along the first axis: states X (B, N, n_x), drifts F (B, N, n_x),
    input matrices G (B, N, n_x, n_u).  Per-member (one value or B values): ``seeds``, ``Q``
    (n_x×n_x or B of them), ``R``, ``lr_critic``, ``lr_actor``, ``lr_halving``, ``lr_warmup``, ``extent``
    (n_x values or B rows of them)."""

    def __init__(self, *, n_x: int, n_u: int, Q, R, seeds, critic_depth: int = 2, critic_width: int = 32,
                 critic_features: int = 8, actor_depth: int = 2, actor_width: int = 32,
                 activation: str = "tanh", lr_critic=1e-2, lr_actor=1e-2, updates: int = 1,
                 n_points: int = 0, extent=1.0, lr_halving=0.0, follow=0.0, lr_warmup=0.0):
        self.n_x, self.n_u = int(n_x), int(n_u)
        seeds = [int(s) for s in np.atleast_1d(seeds)]
        B = self.B = len(seeds)
        if B < 1:
            raise ValueError("seeds: at least one member is needed")
        Qn = np.broadcast_to(np.asarray(Q, dtype=float), (B, *np.shape(Q)[-2:])) if np.ndim(Q) >= 2 else None
        Rn = np.broadcast_to(np.asarray(R, dtype=float), (B, *np.shape(R)[-2:])) if np.ndim(R) >= 2 else None
        if Qn is None or Rn is None or Qn.shape[1:] != (self.n_x, self.n_x) or Rn.shape[1:] != (self.n_u, self.n_u):
            raise ValueError(f"Q must be {self.n_x}×{self.n_x} and R {self.n_u}×{self.n_u}; "
                             f"got {np.shape(Q)} and {np.shape(R)}")
        self.Q_np, self.R_np = Qn.copy(), Rn.copy()
        self.Q, self.R = _tensor(self.Q_np), _tensor(self.R_np)
        self.Rinv_np = np.linalg.inv(self.R_np)
        self.updates = int(updates)
        if self.updates < 1:
            raise ValueError(f"updates must be ≥ 1; got {updates}")
        self.n_points = int(n_points)
        ext = np.asarray(extent, dtype=float)
        ext = np.broadcast_to(ext if ext.ndim == 2 else np.broadcast_to(ext, (self.n_x,)), (B, self.n_x))
        self.lo, self.hi = -ext.copy(), ext.copy()
        self.follow = _per_member(follow, B, "follow")
        self.rngs = [np.random.default_rng(s) for s in seeds]
        nets_c, nets_a = [], []
        for s in seeds:  # the draws of a learner alone: critic then actor from the member's seed
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(s)
                nets_c.append(_net(self.n_x, critic_features, critic_depth, critic_width, activation))
                nets_a.append(_net(self.n_x, self.n_u, actor_depth, actor_width, activation))
        self.phi, self.psi = _Stack.of(nets_c, activation), _Stack.of(nets_a, activation)
        self.widths = (int(critic_width), int(actor_width))
        self.opt_c, self.opt_a = _Adam(self.phi.params), _Adam(self.psi.params)
        # step sizes lr/(1 + k/k_half) after k learning steps (0: constant): Adam with a
        # constant step leaves a noise floor; the decay lets the weights settle
        self.lr0 = (_per_member(lr_critic, B, "lr_critic"), _per_member(lr_actor, B, "lr_actor"))
        self.lr_halving = _per_member(lr_halving, B, "lr_halving")
        # and × min(1, k/lr_warmup) (0: none): Adam's first steps, from a few samples of a
        # large early residual, are its noisiest, and at full size they can leave the critic
        # flat in e_ω and the actor's e_ω feedback at zero for good (README)
        self.lr_warmup = _per_member(lr_warmup, B, "lr_warmup")
        self.k = 0

    # ---- membership ------------------------------------------------------------------------
    def take(self, idx) -> "MLPBatch":
        """A new batch of the members `idx` (a list of indices), with their full state."""
        idx = list(idx)
        new = copy.copy(self)
        new.B = len(idx)
        new.Q_np, new.R_np, new.Rinv_np = self.Q_np[idx], self.R_np[idx], self.Rinv_np[idx]
        new.Q, new.R = self.Q[idx], self.R[idx]
        new.lo, new.hi = self.lo[idx], self.hi[idx]
        new.follow = self.follow[idx]
        new.rngs = [copy.deepcopy(self.rngs[i]) for i in idx]
        new.phi, new.psi = self.phi.take(idx), self.psi.take(idx)
        new.opt_c, new.opt_a = self.opt_c.take(new.phi.params, idx), self.opt_a.take(new.psi.params, idx)
        new.lr0 = (self.lr0[0][idx], self.lr0[1][idx])
        new.lr_halving = self.lr_halving[idx]
        new.lr_warmup = self.lr_warmup[idx]
        return new

    # ---- the two approximators (torch, batched) --------------------------------------------
    # Point layout: the N points of a member sit in rows 1..N of a block of _rows(N) rows; row 0
    # is the origin (φ(0), ψ(0) in the same pass as the points) and the rest are padding at the
    # origin, weighted 0.  The block keeps every activation kernel on its vectorized path for
    # every element of every member (see ALIGN), whatever the number of members.
    def _layout(self, X) -> tuple[torch.Tensor, int]:
        X = np.asarray(X, dtype=float)
        B, N = X.shape[:2]
        Z = np.zeros((B, _rows(N, self.widths), *X.shape[2:]))
        Z[:, 1:N + 1] = X
        return torch.from_numpy(Z), N

    @staticmethod
    def _weights(Z: torch.Tensor, N: int) -> torch.Tensor:
        w = torch.zeros(Z.shape[1], dtype=DTYPE)
        w[1:N + 1] = 1.0
        return w

    def _value(self, Z: torch.Tensor) -> torch.Tensor:
        out = self.phi(Z)
        d = out - out[:, :1]
        return (d * d).sum(-1)

    def _policy(self, Z: torch.Tensor) -> torch.Tensor:
        out = self.psi(Z)
        return out - out[:, :1]

    def _value_grad(self, Z: torch.Tensor, create_graph: bool):
        Z = Z.detach().requires_grad_(True)
        V = self._value(Z)
        # rows ≥ 1 depend on their own point only (row 0's entry is not ∇V̂(0), and is unused)
        (dV,) = torch.autograd.grad(V.sum(), Z, create_graph=create_graph)
        return V, dV

    def _value_delta(self, Z, F, G, U):
        """V̂ and the HJB residual δ at Z for the inputs U, with ∇V̂ᵀẋ as the directional
        derivative of V̂ along ẋ = f + g u (forward mode: V̂ = ‖d‖², d = φ(x) − φ(0), so
        ∇V̂ᵀẋ = 2 dᵀ(Jφ ẋ)).  Differentiable in the critic's weights by one first-order backward
        pass, where ∇V̂ by autograd would need a double backward."""
        xdot = F + _apply(G, U)
        out, t = self.phi.jvp(Z, xdot)
        d = out - out[:, :1]
        return (d * d).sum(-1), _quad(Z, self.Q) + _quad(U, self.R) + 2.0 * (d * t).sum(-1)

    # ---- numpy interface (batched) ---------------------------------------------------------
    def value(self, X) -> np.ndarray:
        """V̂ at X (B, N, n_x) -> (B, N)."""
        Z, N = self._layout(X)
        with _single_thread(), torch.no_grad():
            return self._value(Z)[:, 1:N + 1].numpy().copy()

    def value_grad(self, X) -> np.ndarray:
        Z, N = self._layout(X)
        with _single_thread():
            return self._value_grad(Z, False)[1][:, 1:N + 1].numpy().copy()

    def policy(self, X) -> np.ndarray:
        """û at X (B, N, n_x) -> (B, N, n_u)."""
        Z, N = self._layout(X)
        with _single_thread(), torch.no_grad():
            return self._policy(Z)[:, 1:N + 1].numpy().copy()

    def greedy(self, X, G) -> np.ndarray:
        """The critic's greedy policy −½ R⁻¹ gᵀ ∇V̂ at X (G: (B, N, n_x, n_u))."""
        dV = self.value_grad(X)
        return -0.5 * np.einsum("bij,bnkj,bnk->bni", self.Rinv_np, np.asarray(G), dV)

    def residual(self, X, F, G) -> np.ndarray:
        """HJB residual δ of the current critic and actor at X -> (B, N)."""
        (Z, N), (Fz, _), (Gz, _) = self._layout(X), self._layout(F), self._layout(G)
        with _single_thread(), torch.no_grad():
            return self._value_delta(Z, Fz, Gz, self._policy(Z))[1][:, 1:N + 1].numpy().copy()

    def track(self, e: np.ndarray) -> None:
        """Grow each member's box to hold follow·|e| of its live error e (B, n_x); members with
        follow = 0 keep theirs.  Boxes never shrink."""
        on = self.follow > 0.0
        if on.any():
            self.hi[on] = np.maximum(self.hi[on], self.follow[on, None] * np.abs(e[on]))
            self.lo[on] = -self.hi[on]

    def sample(self) -> np.ndarray:
        """Extrapolation states for one learning step (uniform in each member's box; seeded)
        -> (B, n_points, n_x)."""
        return self._uniform(self.n_points)

    def _uniform(self, n: int) -> np.ndarray:
        """n states per member, uniform in its box: lo + (hi − lo)·u as Generator.uniform
        computes it (the same numbers), one draw call per member and one vectorized scaling."""
        u = np.stack([r.random((n, self.n_x)) for r in self.rngs])
        return self.lo[:, None] + (self.hi - self.lo)[:, None] * u

    def learn(self, X, F, G, *, train: bool = True):
        """`updates` critic and actor steps at (X, f(X), g(X)) (train=False: none).

        Returns (V, U, δ) at X with the weights before the step — the value, policy and HJB
        residual of the current learner, by-products of the critic step — and the last
        (critic loss, actor loss) per member (NaN without training)."""
        with _single_thread():
            (Z, N), (F, _), (G, _) = self._layout(X), self._layout(F), self._layout(G)
            w = self._weights(Z, N) / N  # the mean over the N points
            rho = 1.0 + (Z * Z).sum(-1)
            lc = la = np.full(self.B, np.nan)
            first = None
            for _ in range(self.updates if train else 1):
                # policy evaluation: δ → 0 with the actor fixed (its graph is kept for the
                # improvement step below, which sees the same actor)
                with torch.set_grad_enabled(train):
                    U_a = self._policy(Z)
                U = U_a.detach()
                with torch.set_grad_enabled(train):
                    V, delta = self._value_delta(Z, F, G, U)
                if first is None:
                    first = tuple(a.detach()[:, 1:N + 1].numpy().copy() for a in (V, U, delta))
                if not train:
                    break
                f = np.ones(self.B)
                on = self.lr_halving > 0.0
                f[on] = 1.0 / (1.0 + self.k / self.lr_halving[on])
                self.k += 1
                on = self.lr_warmup > 0.0
                f[on] *= np.minimum(1.0, self.k / self.lr_warmup[on])
                loss_c = (w * (delta / rho) ** 2).sum(-1)
                self.phi.descend(self.opt_c, loss_c.sum(), _tensor(self.lr0[0] * f))
                # policy improvement: minimise the Hamiltonian with the critic fixed
                _, dV = self._value_grad(Z, False)
                ham = _quad(U_a, self.R) + (dV * _apply(G, U_a)).sum(-1)
                loss_a = (w * ham / rho).sum(-1)
                self.psi.descend(self.opt_a, loss_a.sum(), _tensor(self.lr0[1] * f))
                lc, la = loss_c.detach().numpy().copy(), loss_a.detach().numpy().copy()
            return first, (lc, la)

    def fit_prior(self, P0, G_fn, steps: int = 500, lr: float = 1e-2):
        """Warm start (before learning): fit the critic to the quadratic prior xᵀP0x and the
        actor to its greedy policy −R⁻¹g(x)ᵀP0x on states sampled in the box, by Adam from the
        seeded initial weights.  This is the MLP counterpart of the polynomial learner's
        Ŵc(0), Ŵa(0): policy iteration needs an admissible (stabilizing) initial policy, and a
        random actor is not one.  ``P0``: n_x×n_x or one per member; ``G_fn(X)``: g at X
        (B, N, n_x) -> (B, N, n_x, n_u).  Returns the final (critic, actor) fit errors
        (relative RMS) per member."""
        P0 = _tensor(np.broadcast_to(np.asarray(P0, dtype=float), (self.B, self.n_x, self.n_x)))
        Rinv = _tensor(self.Rinv_np)
        opt_c, opt_a = _Adam(self.phi.params), _Adam(self.psi.params)
        lr_t = _tensor(np.full(self.B, float(lr)))
        ec = ea = np.full(self.B, np.nan)
        n = max(self.n_points, 64)
        with _single_thread():
            for _ in range(int(steps)):
                Xn = self._uniform(n)
                (X, _), (G, _) = self._layout(Xn), self._layout(G_fn(Xn))
                w = self._weights(X, n) / n
                XP = torch.bmm(X, P0)
                V0 = (XP * X).sum(-1)
                # U0 = −R⁻¹ gᵀ P0 x (0 at the origin rows)
                U0 = -torch.bmm((G * XP.unsqueeze(-1)).sum(-2), Rinv.transpose(1, 2))
                lc = (w * (self._value(X) - V0) ** 2).sum(-1)
                la = (w * ((self._policy(X) - U0) ** 2).sum(-1)).sum(-1)
                self.phi.descend(opt_c, lc.sum(), lr_t)
                self.psi.descend(opt_a, la.sum(), lr_t)
                ec = torch.sqrt(lc.detach() / (w * V0 ** 2).sum(-1)).numpy().copy()
                ea = torch.sqrt(la.detach() / (w * (U0 ** 2).sum(-1)).sum(-1)).numpy().copy()
        return ec, ea

    def weight_norms(self) -> tuple[np.ndarray, np.ndarray]:
        """‖critic weights‖, ‖actor weights‖ per member."""
        with _single_thread(), torch.no_grad():
            return torch.sqrt(self.phi.sq_norm()).numpy(), torch.sqrt(self.psi.sq_norm()).numpy()

    def state_dict(self, b: int = 0) -> dict:
        """Member b's weights (keys of torch.nn.Sequential: loadable into `_net`)."""
        return {"critic": self.phi.state_dict(b), "actor": self.psi.state_dict(b)}


class MLPActorCritic:
    """One learner (the batch of one), numpy in and out: states X (N, n_x), F (N, n_x),
    G (N, n_x, n_u)."""

    def __init__(self, *, n_x: int, n_u: int, Q, R, critic_depth: int = 2, critic_width: int = 32,
                 critic_features: int = 8, actor_depth: int = 2, actor_width: int = 32,
                 activation: str = "tanh", lr_critic: float = 1e-2, lr_actor: float = 1e-2,
                 updates: int = 1, n_points: int = 0, extent=1.0, lr_halving: float = 0.0,
                 lr_warmup: float = 0.0, seed: int = 0, batch: MLPBatch | None = None):
        self.batch = batch if batch is not None else MLPBatch(
            n_x=n_x, n_u=n_u, Q=Q, R=R, seeds=[seed], critic_depth=critic_depth,
            critic_width=critic_width, critic_features=critic_features, actor_depth=actor_depth,
            actor_width=actor_width, activation=activation, lr_critic=lr_critic, lr_actor=lr_actor,
            updates=updates, n_points=n_points, extent=extent, lr_halving=lr_halving, lr_warmup=lr_warmup)
        if self.batch.B != 1:
            raise ValueError(f"MLPActorCritic is one learner; got a batch of {self.batch.B}")

    @classmethod
    def member(cls, batch: MLPBatch, b: int) -> "MLPActorCritic":
        """Member b of a batch as a learner of its own (a copy of its full state)."""
        return cls(n_x=batch.n_x, n_u=batch.n_u, Q=None, R=None, batch=batch.take([b]))

    @property
    def n_points(self) -> int:
        return self.batch.n_points

    @property
    def n_x(self) -> int:
        return self.batch.n_x

    @property
    def Q_np(self) -> np.ndarray:
        return self.batch.Q_np[0]

    @property
    def R_np(self) -> np.ndarray:
        return self.batch.R_np[0]

    @property
    def Rinv_np(self) -> np.ndarray:
        return self.batch.Rinv_np[0]

    def value(self, X) -> np.ndarray:
        """V̂ at the rows of X."""
        return self.batch.value(np.atleast_2d(X)[None])[0]

    def value_grad(self, X) -> np.ndarray:
        return self.batch.value_grad(np.atleast_2d(X)[None])[0]

    def policy(self, X) -> np.ndarray:
        """û at the rows of X."""
        return self.batch.policy(np.atleast_2d(X)[None])[0]

    def greedy(self, X, G) -> np.ndarray:
        """The critic's greedy policy −½ R⁻¹ gᵀ ∇V̂ at the rows of X (G: (N, n_x, n_u))."""
        return self.batch.greedy(np.atleast_2d(X)[None], np.asarray(G)[None])[0]

    def residual(self, X, F, G) -> np.ndarray:
        """HJB residual δ of the current critic and actor at the rows of X."""
        return self.batch.residual(np.atleast_2d(X)[None], np.asarray(F)[None], np.asarray(G)[None])[0]

    def sample(self) -> np.ndarray:
        return self.batch.sample()[0]

    def learn(self, X, F, G) -> tuple[float, float]:
        """`updates` critic and actor steps; returns the last (critic loss, actor loss)."""
        _, (lc, la) = self.batch.learn(np.atleast_2d(X)[None], np.asarray(F)[None], np.asarray(G)[None])
        return float(lc[0]), float(la[0])

    def fit_prior(self, P0, G_fn, steps: int = 500, lr: float = 1e-2) -> tuple[float, float]:
        """:meth:`MLPBatch.fit_prior` with ``G_fn`` of the rows X (N, n_x) -> (N, n_x, n_u)."""
        ec, ea = self.batch.fit_prior(P0, lambda X: np.asarray(G_fn(X[0]), dtype=float)[None],
                                      steps=steps, lr=lr)
        return float(ec[0]), float(ea[0])

    def weight_norms(self) -> tuple[float, float]:
        nc, na = self.batch.weight_norms()
        return float(nc[0]), float(na[0])

    def state_dict(self) -> dict:
        return self.batch.state_dict(0)


class _RobotGroup:
    """Members of a RobotMLP that share one MLPBatch (one call per tick)."""

    def __init__(self, members: list[tuple]):
        cfgs = [m[0] for m in members]
        c0 = cfgs[0]
        self.g = np.stack([np.asarray(m[1], dtype=float) for m in members])
        self.B = len(members)
        self.learner = MLPBatch(
            n_x=2, n_u=2, Q=np.stack([np.asarray(m[2], dtype=float) for m in members]),
            R=np.stack([np.asarray(m[3], dtype=float) for m in members]), seeds=[m[4] for m in members],
            critic_depth=c0.critic.depth, critic_width=c0.critic.width, critic_features=c0.critic.features,
            actor_depth=c0.actor.depth, actor_width=c0.actor.width,
            activation=str(getattr(c0.activation, "value", c0.activation)),
            lr_critic=[c.lr_critic for c in cfgs], lr_actor=[c.lr_actor for c in cfgs],
            lr_halving=[c.lr_halving for c in cfgs], lr_warmup=[c.lr_warmup for c in cfgs],
            updates=c0.updates, n_points=c0.extrapolation.n,
            extent=[[float(v) for v in c.extrapolation.extent] for c in cfgs],
            follow=[float(c.extrapolation.follow) for c in cfgs])
        self.prior_fit = (np.full(self.B, np.nan), np.full(self.B, np.nan))
        self.P0 = None
        if c0.prior is not None:
            P0 = []
            for c in cfgs:
                w = [float(v) for v in c.prior]
                P0.append([[w[0], 0.5 * w[1]], [0.5 * w[1], w[2]]])
            self.P0, self.prior_steps = np.array(P0), int(c0.prior_steps)
        self.freeze = bool(c0.freeze)
        # progress diagnostic: relative L2 error of V̂ against eᵀPe on a grid of each member's box
        self.k = 0
        E, Vs = [], []
        for c, m in zip(cfgs, members):
            P = np.asarray(m[5], dtype=float)
            ext = np.asarray([float(v) for v in c.extrapolation.extent])
            a, b = (np.linspace(-x, x, 11) for x in ext)
            e = np.array(np.meshgrid(a, b, indexing="ij")).reshape(2, -1).T
            E.append(e)
            Vs.append(np.einsum("bi,ij,bj->b", e, P, e))
        self.E, self.Vs = np.stack(E), np.stack(Vs)

    def warm_start(self) -> None:
        """The prior fit (MLPBatch.fit_prior), if configured."""
        if self.P0 is not None:
            self.prior_fit = self.learner.fit_prior(
                self.P0, lambda X: np.broadcast_to(self.g[:, None], (*X.shape[:2], 2, 2)),
                steps=self.prior_steps)

    def keep(self, idx) -> None:
        """Go on with the members `idx` only (the others stopped: diverged)."""
        idx = list(idx)
        self.learner = self.learner.take(idx)
        self.g, self.E, self.Vs = self.g[idx], self.E[idx], self.Vs[idx]
        self.B = len(idx)

    def member(self, b: int) -> MLPActorCritic:
        """Member b's learner as it is now (a copy)."""
        return MLPActorCritic.member(self.learner, b)

    def tick(self, t: float, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """τ_o at the measured errors e (B, 2) = (e_v, e_w) per member with the current actor,
        then one learning step; returns (τ_o (B, 2), extra columns (B, len(COLUMNS)))."""
        L = self.learner
        if not self.freeze:
            L.track(e)
        X = np.concatenate([e[:, None, :], L.sample()], 1) if L.n_points else e[:, None, :]
        F = np.zeros_like(X)
        G = np.broadcast_to(self.g[:, None], (*X.shape[:2], 2, 2))
        (V, U, delta), (lc, la) = L.learn(X, F, G, train=not self.freeze)
        nc, na = L.weight_norms()
        verr = np.full(self.B, np.nan)
        if self.k % EVAL_EVERY == 0:
            verr = np.linalg.norm(L.value(self.E) - self.Vs, axis=1) / np.linalg.norm(self.Vs, axis=1)
        self.k += 1
        return U[:, 0], np.stack([lc, la, delta[:, 0], V[:, 0], nc, na, verr], 1)


class RobotMLP:
    """The MLP learner in the robot's dynamic loop: the velocity-error system ė = g τ_o (f = 0,
    g = M̄⁻¹B̄ of the nominal plant), driven tick by tick by the engine's external path, for B
    runs at once (members: one (cfg, g, Q, R, seed, P) each, of one :func:`controllers.mlp_key`).

    ``workers`` > 1 splits the members into that many batches ticked on threads (torch releases
    the GIL inside its kernels, so the batches run on separate cores); each is single-threaded,
    and a member's arithmetic does not depend on its batch, so the split never changes results."""

    #: extra signal columns (one value per tick), documented in the README
    COLUMNS = ("mlp_loss_critic", "mlp_loss_actor", "mlp_delta", "mlp_V_hat",
               "mlp_norm_critic", "mlp_norm_actor", "mlp_V_err")

    def __init__(self, members: list[tuple], *, workers: int = 1):
        from .controllers import mlp_key

        if not members:
            raise ValueError("RobotMLP: no members")
        if len({mlp_key(m[0]) for m in members}) != 1:
            raise ValueError("RobotMLP: members differ in the learner's architecture or schedule; "
                             "group them with controllers.mlp_key first")
        parts = [list(p) for p in np.array_split(np.arange(len(members)), max(1, min(int(workers), len(members))))]
        self._pool = None
        if len(parts) > 1:
            from concurrent.futures import ThreadPoolExecutor

            # single-threaded torch in each worker, set once (never restored while others compute)
            self._pool = ThreadPoolExecutor(max_workers=len(parts), initializer=torch.set_num_threads,
                                            initargs=(1,))
        # the initial weights are drawn from torch's global generator: serially
        self.groups = [_RobotGroup([members[i] for i in p]) for p in parts]
        self._map(lambda gr: gr.warm_start(), self.groups)

    def _map(self, fn, items) -> list:
        if self._pool is None:
            return [fn(x) for x in items]
        return list(self._pool.map(fn, items))

    @property
    def B(self) -> int:
        return sum(gr.B for gr in self.groups)

    def _locate(self, b: int) -> tuple[int, int]:
        for i, gr in enumerate(self.groups):
            if b < gr.B:
                return i, b
            b -= gr.B
        raise IndexError(b)

    def member(self, b: int) -> MLPActorCritic:
        """Member b's learner as it is now (a copy)."""
        i, j = self._locate(b)
        return self.groups[i].member(j)

    def keep(self, idx) -> None:
        """Go on with the members `idx` only (the others stopped: diverged)."""
        per: dict[int, list[int]] = {}
        for b in idx:
            i, j = self._locate(int(b))
            per.setdefault(i, []).append(j)
        groups = []
        for i, gr in enumerate(self.groups):
            if i in per:
                if len(per[i]) < gr.B:
                    gr.keep(per[i])
                groups.append(gr)
        self.groups = groups

    def tick(self, t: float, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """τ_o at the measured errors e (B, 2) = (e_v, e_w) per member with the current actor,
        then one learning step; returns (τ_o (B, 2), extra columns (B, len(COLUMNS)))."""
        cuts = np.cumsum([gr.B for gr in self.groups])[:-1]
        outs = self._map(lambda a: a[0].tick(t, a[1]), list(zip(self.groups, np.split(e, cuts))))
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
