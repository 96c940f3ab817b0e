"""Performance indices (38)-(41) of the five tracking errors, from the sampled signals.

ISE = ∫ e² dt, ITSE = ∫ t e² dt, IAE = ∫ |e| dt, ITAE = ∫ t |e| dt over [0, T], by the
trapezoidal rule on the output grid (ERRATA (40): IAE is the absolute-error integral).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

ERRORS = ("e_x", "e_y", "e_theta", "e_v", "e_w")
INDICES = ("ISE", "ITSE", "IAE", "ITAE")


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def indices(t: np.ndarray, e: np.ndarray) -> dict[str, float]:
    """The four indices of one error signal e(t)."""
    e2, ea = e * e, np.abs(e)
    return {
        "ISE": _trapz(e2, t),
        "ITSE": _trapz(t * e2, t),
        "IAE": _trapz(ea, t),
        "ITAE": _trapz(t * ea, t),
    }


def cost(frame: pd.DataFrame) -> float:
    """∫ cost_rate dt over the run: the cost (27) the paper's learner minimises, accumulated
    along the actual trajectory (trapezoidal rule on the output grid)."""
    return _trapz(frame["cost_rate"].to_numpy(), frame["t"].to_numpy())


def table(frame: pd.DataFrame, labels: dict[str, object]) -> pd.DataFrame:
    """One row per error signal, columns ISE..ITAE plus the run's labels (plant, controller, …)."""
    t = frame["t"].to_numpy()
    rows = []
    for name in ERRORS:
        row = {"error": name, **indices(t, frame[name].to_numpy())}
        row.update(labels)
        rows.append(row)
    return pd.DataFrame(rows)
