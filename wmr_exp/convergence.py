"""Convergence of a learner to the optimum of the nominal velocity-error system ė = g τ_o,
V* = eᵀPe, τ_o* = −K e with K = R⁻¹gᵀP (wmr_exp/optimal.py).

``summarize(frame, controller, learner)`` returns (all relative, Frobenius/L2 norms):

  W_err        ‖Ŵc − W*‖/‖W*‖ at the end (polynomial learner)
  Wa_Wc_err    ‖Ŵa − Ŵc‖/‖W*‖ at the end (polynomial learner)
  t_W_5pct     first time after which ‖Ŵc − W*‖/‖W*‖ stays ≤ 5% to the end (None: never); for
               the MLP the same for the value error on the extrapolation box, evaluated in the
               run every `mlp.EVAL_EVERY` ticks (column mlp_V_err)
  V_err        ‖V̂ − V*‖/‖V*‖ over a 21×21 grid of the error region the run visits (the bounding
               box of (e_v, e_w) over the run)
  K_err        ‖K̂ − K‖/‖K‖ for the gain of the applied policy τ̂_o (actor): for the polynomial
               learner exactly K̂ = R⁻¹gᵀP̂a, P̂a the quadratic form of Ŵa; for the MLP the
               least-squares linear fit τ̂_o ≈ −K̂ e over the grid
  K_greedy_err the same for the critic's greedy policy −½R⁻¹gᵀ∇V̂
  hjb_residual RMS of the HJB residual δ over the grid with the final critic and actor, divided
               by the RMS of the running cost eᵀQe there (0 at the optimum)

Controllers without a learner give None for every entry, as do Python-side controllers whose
learner lacks the MLP learner's ``value``, ``policy``, ``greedy`` and ``residual`` (LEARNER_METHODS).
"""

from __future__ import annotations

import math

import numpy as np

from .columns import column, matrix

KEYS = ("W_err", "Wa_Wc_err", "t_W_5pct", "V_err", "K_err", "K_greedy_err", "hjb_residual")
#: What a Python-side controller's learner (``member(j)``) needs for its convergence to be
#: measured, as the MLP learner's is; any other object (or None) gives None for every entry.
LEARNER_METHODS = ("value", "policy", "greedy", "residual")
N_GRID = 21


def _rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def time_within(t: np.ndarray, err: np.ndarray, tol: float = 0.05):
    """First time after which err ≤ tol up to the end (None if err[-1] > tol)."""
    t, err = np.asarray(t), np.asarray(err)
    ok = np.isfinite(err) & (err <= tol)
    if len(err) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0]) if len(bad) == 0 else float(t[bad[-1] + 1])


def _range(x: np.ndarray) -> tuple[float, float]:
    """(min, max) of the finite values; NaNs when there are none (a run that blew up at once)."""
    f = x[np.isfinite(x)]
    return (float(f.min()), float(f.max())) if f.size else (math.nan, math.nan)


def visited_grid(frame, n: int = N_GRID) -> np.ndarray:
    a = np.linspace(*_range(column(frame, "e_v")), n)
    b = np.linspace(*_range(column(frame, "e_w")), n)
    return np.array(np.meshgrid(a, b, indexing="ij")).reshape(2, -1).T


def _quad(E, P):
    return np.einsum("bi,ij,bj->b", E, P, E)


def _P_of(w) -> np.ndarray:
    return np.array([[w[0], 0.5 * w[1]], [0.5 * w[1], w[2]]])


def _hjb(E, dV, tau, g, Q, R) -> np.ndarray:
    """δ = eᵀQe + τᵀRτ + ∇Vᵀ g τ at the rows of E."""
    return _quad(E, Q) + _quad(tau, R) + np.einsum("bi,ij,bj->b", dV, g, tau)


def summarize(frame, controller, learner=None) -> dict:
    # the weights of a run that blew up give inf or NaN here, which its status already
    # explains: numpy's overflow warnings would only be noise on stderr
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _summarize(frame, controller, learner)


def _summarize(frame, controller, learner) -> dict:
    out = dict.fromkeys(KEYS)
    P, K, Ws = controller.P, controller.K, controller.W_star
    g, Q, R = controller.g, controller.Q, controller.R
    Rinv = np.linalg.inv(R)
    if len(frame) == 0:
        return out
    E = visited_grid(frame)
    Vs = _quad(E, P)
    if hasattr(controller, "initial_weights"):  # polynomial actor-critic
        Wc = matrix(frame, ["Wc_0", "Wc_1", "Wc_2"])
        Wa = matrix(frame, ["Wa_0", "Wa_1", "Wa_2"])
        err = np.linalg.norm(Wc - Ws, axis=1) / np.linalg.norm(Ws)
        wc, wa = Wc[-1], Wa[-1]
        Pc, Pa = _P_of(wc), _P_of(wa)
        tau = -(E @ (Rinv @ g.T @ Pa).T)
        out.update(
            W_err=float(err[-1]),
            Wa_Wc_err=float(np.linalg.norm(wa - wc) / np.linalg.norm(Ws)),
            t_W_5pct=time_within(column(frame, "t"), err),
            V_err=_rel(_quad(E, Pc), Vs),
            K_err=_rel(Rinv @ g.T @ Pa, K),
            K_greedy_err=_rel(Rinv @ g.T @ Pc, K),
            hjb_residual=float(np.sqrt(np.mean(_hjb(E, 2 * E @ Pc, tau, g, Q, R) ** 2))
                               / np.sqrt(np.mean(_quad(E, Q) ** 2))),
        )
    elif all(callable(getattr(learner, m, None)) for m in LEARNER_METHODS):  # MLP actor-critic
        G = np.broadcast_to(g, (len(E), 2, 2))
        tau = learner.policy(E)
        greedy = learner.greedy(E, G)
        Ka = -np.linalg.lstsq(E, tau, rcond=None)[0].T
        Kg = -np.linalg.lstsq(E, greedy, rcond=None)[0].T
        delta = learner.residual(E, np.zeros_like(E), G)
        t_5 = None
        if "mlp_V_err" in frame:
            col = column(frame, "mlp_V_err")
            m = np.isfinite(col)
            t_5 = time_within(column(frame, "t")[m], col[m])
        out.update(
            t_W_5pct=t_5,
            V_err=_rel(learner.value(E), Vs),
            K_err=_rel(Ka, K),
            K_greedy_err=_rel(Kg, K),
            hjb_residual=float(np.sqrt(np.mean(delta ** 2)) / np.sqrt(np.mean(_quad(E, Q) ** 2))),
        )
    return out
