"""The optimum the learners are measured against.

For the nominal velocity-error system ė = g τ_o (f = 0, g constant) with cost (27), the HJB
solution is exactly quadratic, V* = eᵀPe with P from the continuous algebraic Riccati equation
(A = 0, B = g).  With Φ = [e_v², e_v e_w, e_w²]: W* = [P11, 2 P12, P22]; τ_o* = −K e,
K = R⁻¹ gᵀ P.

With A = 0 the Riccati equation is P S P = Q, S = g R⁻¹ gᵀ, and where g is square and
nonsingular and Q, R are symmetric positive definite its stabilizing solution has a closed form,
P = S^-½ (S^½ Q S^½)^½ S^-½ (then P S P = Q, and S P, similar to (S^½ Q S^½)^½, has positive
eigenvalues): two symmetric eigendecompositions, without importing scipy (~0.15 s of a
command-line run's start).  Other inputs go to scipy's solver; ``tests/test_numerics.py``
checks the closed form against it.
"""

from __future__ import annotations

import numpy as np


# Solutions by exact inputs: a sweep's jobs mostly share plant and weights, and each job needs the
# solution three times (validation, the validated scenario, the run's own scenario).
_SOLVED: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_SOLVED_MAX = 256


def riccati(g, Q, R):
    """(P, K, W*) for ė = g u, cost ∫ eᵀQe + uᵀRu (fresh arrays on every call)."""
    g = np.asarray(g, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    key = tuple((a.shape, a.tobytes()) for a in (g, Q, R))
    solved = _SOLVED.get(key)
    if solved is None:
        P = closed_form(g, Q, R)
        if P is None:
            import scipy.linalg

            n = g.shape[0]
            P = scipy.linalg.solve_continuous_are(np.zeros((n, n)), g, Q, R)
        P = 0.5 * (P + P.T)
        K = np.linalg.solve(R, g.T @ P)
        solved = (P, K, quadratic_weights(P))
        if len(_SOLVED) < _SOLVED_MAX:
            _SOLVED[key] = solved
    return tuple(a.copy() for a in solved)


def quadratic_weights(P) -> np.ndarray:
    """Weights of eᵀPe on the basis [e_v², e_v e_w, e_w²]."""
    return np.array([P[0, 0], 2.0 * P[0, 1], P[1, 1]])


#: The closed form is used up to this condition number of S (random 1..4-dimensional systems:
#: residual of P S P = Q within 1e-12 relative, like scipy's; it grows beyond, scipy's does not).
COND_MAX = 1e4


def _sym_sqrt(M):
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(lam)) @ V.T


def closed_form(g, Q, R):
    """The stabilizing solution of P g R⁻¹ gᵀ P = Q (see the module doc), or None where the
    closed form is not used: g, Q, R not square of one size, Q or R not symmetric positive
    definite, S = g R⁻¹ gᵀ singular or with condition number above COND_MAX."""
    n = g.shape[0]
    if g.shape != (n, n) or Q.shape != (n, n) or R.shape != (n, n) or not np.all(np.isfinite(g)):
        return None
    if not (np.array_equal(Q, Q.T) and np.array_equal(R, R.T)):
        return None
    if min(np.linalg.eigvalsh(Q)[0], np.linalg.eigvalsh(R)[0]) <= 0.0:
        return None
    S = g @ np.linalg.solve(R, g.T)
    lam, V = np.linalg.eigh(0.5 * (S + S.T))
    if not lam[0] > 0.0 or lam[-1] > COND_MAX * lam[0]:
        return None
    half, minus_half = (V * np.sqrt(lam)) @ V.T, (V / np.sqrt(lam)) @ V.T
    P = minus_half @ _sym_sqrt(half @ Q @ half) @ minus_half
    return P if np.all(np.isfinite(P)) else None
