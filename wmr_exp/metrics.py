"""Performance indices of a run, from the sampled signals (trapezoidal rule on the output grid).

Per error signal (e_x, e_y, e_θ, e_v, e_w; one row each in metrics.csv):
  ISE = ∫ e² dt, ITSE = ∫ t e² dt, IAE = ∫ |e| dt, ITAE = ∫ t |e| dt over [0, T]   (38)-(41)
      (ERRATA (40): IAE is the absolute-error integral)
  settling_time  first time after which |e| stays within SETTLING_BAND · max|e| (NaN: the run
                 ends outside the band, i.e. not settled)
  rms_ss         steady-state RMS error, √(∫ e² dt / (T/4)) over the last quarter [3T/4, T]
Per run (the same value in every row, and in summary.json under "indices"):
  J              the paper's cost (27) accumulated over the run, ∫ (e_ηᵀ Q e_η + τ_oᵀ R τ_o) dt
                 (the integral of the signal cost_rate; true e_η, the optimal term τ_o)
  J_applied      the same cost with the applied torques, ∫ (e_ηᵀ Q e_η + τᵀ R τ) dt: J prices
                 only τ_o, the learner's input, which for the hierarchical controllers leaves out
                 the observer's, feedforward and probing torques and for PD is its whole torque,
                 so controllers are compared by J_applied (NaN without Q, R)
  effort         control effort ∫ τᵀτ dt of the applied wheel torques
  chattering     total variation of the applied torques, Σ_k Σ_i |τ_i(t_k+1) − τ_i(t_k)|
  peak_tau       peak applied wheel torque max_k,i |τ_i(t_k)|
  saturated_fraction  share of output samples where a command exceeds the torque limit
  constraint_drift    max |ẋ sθ − ẏ cθ| of the integrated state (the non-holonomic constraint
                      (2); rounding-level for the reduced model, integration accuracy for the
                      Euler-Lagrange one)
"""

from __future__ import annotations

import math

import numpy as np

from .columns import column, matrix

ERRORS = ("e_x", "e_y", "e_theta", "e_v", "e_w")
INDICES = ("ISE", "ITSE", "IAE", "ITAE")
ERROR_INDICES = INDICES + ("settling_time", "rms_ss")
RUN_INDICES = ("J", "J_applied", "effort", "chattering", "peak_tau", "saturated_fraction", "constraint_drift")
#: Settling band, relative to the signal's peak |e| (the usual 2 % criterion).
SETTLING_BAND = 0.02


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    # no time span (a run that diverged or was stopped at t = 0): no value, not a cost of 0,
    # which ranked such a run best in a sweep's table
    if len(t) < 2:
        return math.nan
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def settling_time(t: np.ndarray, e: np.ndarray, band: float = SETTLING_BAND) -> float:
    """First time after which |e| ≤ band · max|e| for the rest of the run; NaN if never."""
    a = np.abs(e)
    if len(a) == 0:
        return math.nan
    lim = band * float(a.max())
    outside = np.flatnonzero(a > lim)
    if len(outside) == 0:
        return float(t[0])
    k = int(outside[-1])
    return math.nan if k == len(a) - 1 else float(t[k + 1])


def rms_steady(t: np.ndarray, e: np.ndarray) -> float:
    """RMS of e over the last quarter of the run (trapezoidal)."""
    if len(t) < 2:
        return math.nan
    t0 = t[0] + 0.75 * (t[-1] - t[0])
    m = t >= t0 - 1e-12 * max(1.0, abs(t0))
    span = t[m][-1] - t[m][0]
    if span <= 0.0:
        return float(abs(e[-1]))
    return math.sqrt(_trapz(e[m] ** 2, t[m]) / span)


def indices(t: np.ndarray, e: np.ndarray) -> dict[str, float]:
    """The indices of one error signal e(t)."""
    # a run that blew up has errors whose squares overflow: its indices are inf or NaN, which
    # its status already explains, so numpy's overflow warnings would only be noise on stderr
    with np.errstate(over="ignore", invalid="ignore"):
        e2, ea = e * e, np.abs(e)
        return {
            "ISE": _trapz(e2, t),
            "ITSE": _trapz(t * e2, t),
            "IAE": _trapz(ea, t),
            "ITAE": _trapz(t * ea, t),
            "settling_time": settling_time(t, e),
            "rms_ss": rms_steady(t, e),
        }


def run_indices(frame, *, Q=None, R=None) -> dict[str, float]:
    """Run-level indices: cost (27), the same cost of the applied torques (with the run's 2×2
    cost weights ``Q``, ``R``; NaN without them), control effort, chattering, peak torque,
    saturation share.  ``frame``: the run's signals (a DataFrame, or
    :class:`wmr_exp.columns.Columns`)."""
    t = column(frame, "t")
    tau = matrix(frame, ["tau_applied_1", "tau_applied_2"])
    cmd = matrix(frame, ["tau_1", "tau_2"])
    with np.errstate(over="ignore", invalid="ignore"):  # as in indices(): a blown-up run's effort is inf
        effort = _trapz(np.sum(tau * tau, axis=1), t)
        j_applied = math.nan
        if Q is not None and R is not None:
            Q, R = np.asarray(Q, float).reshape(2, 2), np.asarray(R, float).reshape(2, 2)
            e = matrix(frame, ["e_v", "e_w"])
            j_applied = _trapz(np.einsum("ki,ij,kj->k", e, Q, e) + np.einsum("ki,ij,kj->k", tau, R, tau), t)
    return {
        "J": _trapz(column(frame, "cost_rate"), t),
        "J_applied": j_applied,
        "effort": effort,
        "chattering": float(np.abs(np.diff(tau, axis=0)).sum()) if len(t) > 1 else math.nan,
        "peak_tau": float(np.abs(tau).max()) if len(t) else math.nan,
        "saturated_fraction": float(np.mean(np.any(cmd != tau, axis=1))) if len(t) else math.nan,
        "constraint_drift": (float(np.abs(column(frame, "constraint_drift")).max())
                             if "constraint_drift" in frame and len(t) else math.nan),
    }


def rows(frame, labels: dict[str, object], *, run: dict[str, float] | None = None) -> list[dict]:
    """metrics.csv's rows, one per error signal: its indices, the run-level indices (``run``:
    those of :func:`run_indices`, if the caller has them already), the run's labels."""
    t = column(frame, "t")
    run = run_indices(frame) if run is None else run
    out = []
    for name in ERRORS:
        row = {"error": name, **indices(t, column(frame, name)), **run}
        row.update(labels)
        out.append(row)
    return out


def table(frame, labels: dict[str, object], *, run: dict[str, float] | None = None):
    """:func:`rows` as a pandas DataFrame."""
    import pandas as pd

    return pd.DataFrame(rows(frame, labels, run=run))
