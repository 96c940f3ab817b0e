"""Nonlinear disturbance observer (18), errata applied:
    d̂ = ζ + r(η),   r(η) = Ξ η,   ζ̇ = −Ξ (ζ + Ξ η + g τ),   ζ(0) = −Ξ η(0)  (so d̂(0) = 0)
which gives d̂̇ = Ξ (d − d̂): each channel converges at rate ξ_i to a constant d.  Ξ is
diagonal, ``controller.xi``; Theorem 2 needs λ_min(Ξ) > 0.5.
"""

from __future__ import annotations

from ._jit import njit


@njit
def estimate(z1, z2, v, w, xi1, xi2):
    """d̂ = ζ + Ξ η."""
    return z1 + xi1 * v, z2 + xi2 * w


@njit
def internal_rate(z1, z2, v, w, gt1, gt2, xi1, xi2):
    """ζ̇ for measured η = (v, w) and applied acceleration g τ = (gt1, gt2)."""
    return -xi1 * (z1 + xi1 * v + gt1), -xi2 * (z2 + xi2 * w + gt2)


def initial_state(v0: float, w0: float, xi1: float, xi2: float):
    return -xi1 * v0, -xi2 * w0
