"""Wheeled mobile robot plant: the reduced dynamics (8)-(9) of the paper.

`q = [x, y, θ]`, `η = [v, w]`, and
    q̇ = S(q) η,        η̇ = M̄⁻¹ B̄ (τ − τ_d)
with `M̄ = SᵀMS = diag(m, I)` and `B̄ = SᵀB` (ERRATA (9): the disturbance enters through the
same input matrix, so `d = −M̄⁻¹B̄ τ_d`).  Two input matrices exist (ERRATA, gaps):
  * ``paper``    — Eq. (5) as printed, B = (1/b)[[cθ, cθ], [sθ, sθ], [r, −r]]  → B̄ = (1/b)[[1, 1], [r, −r]]
  * ``textbook`` — a differential drive, B = (1/r)[[cθ, cθ], [sθ, sθ], [b, −b]] → B̄ = (1/r)[[1, 1], [b, −b]]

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
N_PLANT = 8

FORMS = {"paper": 0, "textbook": 1}


@njit
def input_gain(pp):
    """Entries (g00, g01, g10, g11) of g = M̄⁻¹ B̄."""
    m, inertia, b, r = pp[PL_M], pp[PL_I], pp[PL_B], pp[PL_R]
    if pp[PL_FORM] == 0.0:
        k, lever = 1.0 / b, r / b
    else:
        k, lever = 1.0 / r, b / r
    return k / m, k / m, lever / inertia, -lever / inertia


@njit
def saturate(pp, tau1, tau2):
    lim = pp[PL_TAU_MAX]
    return min(max(tau1, -lim), lim), min(max(tau2, -lim), lim)


@njit
def reduced_rhs(pp, theta, v, w, tau1, tau2, taud1, taud2):
    """(ẋ, ẏ, θ̇, v̇, ẇ) of the reduced model (8) for the applied torque and disturbance."""
    g00, g01, g10, g11 = input_gain(pp)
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

    def pack(self) -> np.ndarray:
        pp = np.zeros(N_PLANT)
        pp[PL_M], pp[PL_I], pp[PL_B], pp[PL_R] = self.m, self.I, self.b, self.r
        pp[PL_FORM] = FORMS[self.form]
        pp[PL_TAU_MAX] = self.tau_max
        return pp

    def g(self) -> np.ndarray:
        """The 2×2 input gain g = M̄⁻¹ B̄ as a numpy array."""
        return np.array(input_gain(self.pack()), dtype=float).reshape(2, 2)
