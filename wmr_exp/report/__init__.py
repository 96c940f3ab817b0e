"""Comparison reports from run and sweep directories: paper-style figures (Figs. 4-12), index
and convergence tables, a run table, and a paper-vs-reproduction verdict per claim.

    python -m wmr_exp.report RUN_OR_SWEEP_DIR... [--out reports/NAME]

matplotlib (Agg) is imported by this package only.
"""

from .build import build_report
from .loading import load_signals

__all__ = ["build_report", "load_signals"]
