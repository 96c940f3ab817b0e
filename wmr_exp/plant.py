"""Wheeled mobile robot plant: the reduced dynamics (8)-(9) of the paper, and the full
Euler-Lagrange model (4)-(5) with its constraint force.

`q = [x, y, θ]`, `η = [v, w]`, and
    q̇ = S(q) η,        η̇ = M̄⁻¹ B̄ (τ − τ_d)
with `M̄ = SᵀMS = diag(m, I)` and `B̄ = SᵀB` (ERRATA (9): the disturbance enters through the
same input matrix, so `d = −M̄⁻¹B̄ τ_d`).  Two input matrices exist (ERRATA, gaps):
  * ``paper``    — Eq. (5) as printed, B = (1/b)[[cθ, cθ], [sθ, sθ], [r, −r]]  → B̄ = (1/b)[[1, 1], [r, −r]]
  * ``textbook`` — a differential drive, B = (1/r)[[cθ, cθ], [sθ, sθ], [b, −b]] → B̄ = (1/r)[[1, 1], [b, −b]]

Two models (``plant.model``), sharing the compiled closed loop's state slots 3, 4, 5:
  * ``reduced``    — slots (v, w, unused); the constraint (2) holds by construction.
  * ``lagrangian`` — slots (ẋ, ẏ, θ̇): M q̈ = B(q)(τ − τ_d) − Aᵀ(q) λ with M = diag(m, m, I),
    Aᵀ = [−sθ, cθ, 0]ᵀ and λ = −m (ẋ cθ + ẏ sθ) θ̇, the multiplier that keeps d/dt(A q̇) = 0
    (so the constraint is an exact invariant and its numerical drift measures the
    integration).  η = (ẋ cθ + ẏ sθ, θ̇) is what the controller measures.  Optionally
    (``plant.baumgarte`` = α > 0) Baumgarte's stabilization λ += m α (A q̇) makes any drift
    decay as d/dt(A q̇) = −α A q̇; α = 0 (default) is the paper's λ exactly.

The plant's parameters are packed in a small float vector (layout below) so that the compiled
closed loop can read them; :class:`PlantParams` builds it from the config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import njit

# Layout of a plant parameter vector.
PL_M = 0  # mass m [kg]
PL_I = 1  # inertia I [kg m²]
PL_B = 2  # half track b [m]
PL_R = 3  # wheel radius r [m]
PL_FORM = 4  # 0: paper input matrix, 1: textbook
PL_TAU_MAX = 5  # wheel torque limit [N m]; +inf for none
PL_MODEL = 6  # REDUCED or LAGRANGIAN
PL_NOISE_POSE = 7  # sensor noise std on (x, y, θ) [m, m, rad] (see noise.py)
PL_NOISE_VEL = 8  # sensor noise std on (v, w) [m/s, rad/s]
PL_NOISE_DT = 9  # sensor sample period [s]
PL_NOISE_KEY = 10  # seed-derived key of the noise stream (an integer < 2**53)
PL_BAUMGARTE = 11  # Baumgarte rate α of the constraint (lagrangian) [1/s]; 0: the paper's λ
N_PLANT = 12

FORMS = {"paper": 0, "textbook": 1}
REDUCED, LAGRANGIAN = 0, 1
MODELS = {"reduced": REDUCED, "lagrangian": LAGRANGIAN}


# The kernels below read a parameter vector at offset `o` (default 0): the closed loop passes its
# whole parameter array and the plant's offset in it, since a slice would be a view whose
# reference counting (two atomic operations) costs more than these functions' arithmetic.

@njit(aot="UniTuple(f8, 4)(f8[::1])")
def input_gain(pp):
    """Entries (g00, g01, g10, g11) of g = M̄⁻¹ B̄."""
    return gain(pp, 0)


@njit
def gain(pp, o):
    """:func:`input_gain` of the parameters at pp[o:o + N_PLANT]."""
    m, inertia, b, r = pp[o + PL_M], pp[o + PL_I], pp[o + PL_B], pp[o + PL_R]
    if pp[o + PL_FORM] == 0.0:
        k, lever = 1.0 / b, r / b
    else:
        k, lever = 1.0 / r, b / r
    return k / m, k / m, lever / inertia, -lever / inertia


@njit
def saturate(pp, tau1, tau2, o=0):
    lim = pp[o + PL_TAU_MAX]
    return min(max(tau1, -lim), lim), min(max(tau2, -lim), lim)


@njit
def _input_rows(pp, o=0):
    """B(q) = [[k cθ, k cθ], [k sθ, k sθ], [l, −l]]: the factor k and the lever l of Eq. (5)."""
    if pp[o + PL_FORM] == 0.0:
        return 1.0 / pp[o + PL_B], pp[o + PL_R] / pp[o + PL_B]
    return 1.0 / pp[o + PL_R], pp[o + PL_B] / pp[o + PL_R]


@njit
def body_velocity(pp, theta, s3, s4, s5, o=0):
    """η = (v, w) from the velocity slots 3, 4, 5 of the state (layout depends on the model)."""
    if pp[o + PL_MODEL] == LAGRANGIAN:
        return s3 * math.cos(theta) + s4 * math.sin(theta), s5
    return s3, s4


@njit
def constraint_force(pp, theta, xdot, ydot, thdot, o=0):
    """λ of Eq. (5): λ = −m (ẏ sθ + ẋ cθ) θ̇ (+ m α A q̇ with Baumgarte's stabilization)."""
    c, s = math.cos(theta), math.sin(theta)
    lam = -pp[o + PL_M] * (ydot * s + xdot * c) * thdot
    if pp[o + PL_BAUMGARTE] != 0.0:
        lam += pp[o + PL_M] * pp[o + PL_BAUMGARTE] * (-xdot * s + ydot * c)
    return lam


@njit
def lagrangian_rhs(pp, theta, xdot, ydot, thdot, tau1, tau2, taud1, taud2, o=0):
    """(ẋ, ẏ, θ̇, ẍ, ÿ, θ̈, λ) of the Euler-Lagrange model (4)-(5), C = 0, G = 0."""
    k, lever = _input_rows(pp, o)
    c, s = math.cos(theta), math.sin(theta)
    u1, u2 = tau1 - taud1, tau2 - taud2
    lam = constraint_force(pp, theta, xdot, ydot, thdot, o)
    m = pp[o + PL_M]
    f = k * (u1 + u2)
    # M q̈ = B u − Aᵀ λ,  Aᵀ = [−sθ, cθ, 0]ᵀ
    return (xdot, ydot, thdot, (c * f + s * lam) / m, (s * f - c * lam) / m,
            lever * (u1 - u2) / pp[o + PL_I], lam)


@njit
def reduced_rhs(pp, theta, v, w, tau1, tau2, taud1, taud2, o=0):
    """(ẋ, ẏ, θ̇, v̇, ẇ) of the reduced model (8) for the applied torque and disturbance."""
    g00, g01, g10, g11 = gain(pp, o)
    u1, u2 = tau1 - taud1, tau2 - taud2
    return (v * math.cos(theta), v * math.sin(theta), w, g00 * u1 + g01 * u2, g10 * u1 + g11 * u2)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of one robot (true or nominal)."""

    m: float
    I: float  # noqa: E741  (the paper's symbol)
    b: float
    r: float
    form: str = "paper"
    tau_max: float = math.inf
    model: str = "reduced"
    noise_pose: float = 0.0
    noise_velocity: float = 0.0
    noise_dt: float = 0.0
    noise_key: int = 0
    baumgarte: float = 0.0

    def pack(self) -> np.ndarray:
        pp = np.zeros(N_PLANT)
        pp[PL_M], pp[PL_I], pp[PL_B], pp[PL_R] = self.m, self.I, self.b, self.r
        pp[PL_FORM] = FORMS[self.form]
        pp[PL_TAU_MAX] = self.tau_max
        pp[PL_MODEL] = MODELS[self.model]
        pp[PL_NOISE_POSE], pp[PL_NOISE_VEL] = self.noise_pose, self.noise_velocity
        pp[PL_NOISE_DT], pp[PL_NOISE_KEY] = self.noise_dt, float(self.noise_key)
        pp[PL_BAUMGARTE] = self.baumgarte
        return pp

    def velocity_state(self, theta: float, v: float, w: float) -> tuple[float, float, float]:
        """State slots 3, 4, 5 for pose heading θ and η = (v, w) (inverse of body_velocity)."""
        if self.model == "lagrangian":
            return v * math.cos(theta), v * math.sin(theta), w
        return v, w, 0.0

    def g(self) -> np.ndarray:
        """The 2×2 input gain g = M̄⁻¹ B̄ as a numpy array."""
        return np.array(input_gain(self.pack()), dtype=float).reshape(2, 2)


def _plain(v):
    return str(getattr(v, "value", v))


def _positive(key: str, value: float) -> float:
    value = float(value)
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{key}: must be a positive finite number (got {value!r}); allowed: > 0")
    return value


def build(pc, *, seed: int, dt: float, sampled: bool) -> tuple[PlantParams, PlantParams]:
    """(true, nominal) plant parameters of a plant config node.

    nominal = Table-1 values (× payload factors when ``payload.known``): what the observer,
    feedforward and learners assume.  true = Table-1 values × payload × mismatch: what is
    integrated.  Torque limit, model and sensor noise belong to the true plant.
    """
    base = {k: _positive(f"plant.{k}", getattr(pc, k)) for k in ("m", "I", "b", "r")}
    pay = {k: _positive(f"plant.payload.{k}", getattr(pc.payload, k)) for k in ("m", "I")}
    mm = {k: _positive(f"plant.mismatch.{k}", getattr(pc.mismatch, k)) for k in ("m", "I", "b", "r")}
    tau_max = math.inf if pc.tau_max is None else _positive("plant.tau_max", pc.tau_max)
    form, model = _plain(pc.input_matrix), _plain(pc.model)
    sp, sv = float(pc.noise.pose), float(pc.noise.velocity)
    for key, s in (("plant.noise.pose", sp), ("plant.noise.velocity", sv)):
        if not (s >= 0.0 and math.isfinite(s)):
            raise ValueError(f"{key}: must be a standard deviation ≥ 0 (got {s!r}); allowed: ≥ 0")
    if (sp > 0.0 or sv > 0.0) and not sampled:
        raise ValueError("plant.noise: sensor noise is drawn per control tick and needs sim=sampled "
                         "(got sim.mode=continuous); allowed: plant.noise.pose=0 and "
                         "plant.noise.velocity=0, or sim=sampled")
    alpha = float(pc.baumgarte)
    if not (alpha >= 0.0 and math.isfinite(alpha)):
        raise ValueError(f"plant.baumgarte: the stabilization rate must be ≥ 0 (got {alpha!r}); allowed: ≥ 0 [1/s]")
    known = bool(pc.payload.known)
    nom_m = base["m"] * (pay["m"] if known else 1.0)
    nom_i = base["I"] * (pay["I"] if known else 1.0)
    nominal = PlantParams(nom_m, nom_i, base["b"], base["r"], form, tau_max)
    from .noise import key_for_seed

    true = PlantParams(base["m"] * pay["m"] * mm["m"], base["I"] * pay["I"] * mm["I"],
                       base["b"] * mm["b"], base["r"] * mm["r"], form, tau_max, model,
                       sp, sv, float(dt), key_for_seed(seed), alpha)
    return true, nominal
