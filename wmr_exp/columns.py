"""A run's signals by column name, without pandas.

A run reads its signals column by column (metrics, convergence, timeseries.parquet) and writes
one small table (metrics.csv).  Doing that through pandas costs pandas' import, ~0.3 s of a
~1.3 s command-line run and of every sweep worker's start-up, for nothing pandas computes.

:class:`Columns` holds the rows as the engine hands them over and answers the part of a
DataFrame's interface those readers use (``cols[name]``, a 1-D array; ``cols[[a, b]]``, an
(n, 2) array laid out as ``DataFrame[[a, b]].to_numpy()`` is, so that reductions over it sum in
the same order; ``name in cols``; ``len(cols)``; ``cols.columns``); ``to_frame()`` is the
DataFrame of ``SimResult.frame()``.  :func:`csv_text` writes rows of plain values exactly as
``pandas.DataFrame(rows).to_csv(index=False, float_format="%.17g")`` does.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Sequence

import numpy as np


class Columns:
    """Signal rows (n, k) under k names, and further columns (name -> (n,) array) after them;
    a further column under a name of the rows replaces that column in place, as assigning a
    DataFrame column does."""

    def __init__(self, rows: np.ndarray, names: Sequence[str], extra: dict | None = None):
        rows = np.asarray(rows)
        if rows.ndim != 2 or rows.shape[1] != len(names):
            raise ValueError(f"Columns: rows of shape {rows.shape} for {len(names)} names")
        self._rows = rows
        self._index = {str(n): i for i, n in enumerate(names)}
        self._extra = {str(k): np.asarray(v) for k, v in (extra or {}).items()}
        for k, v in self._extra.items():
            if v.shape != (rows.shape[0],):
                raise ValueError(f"Columns: column {k!r} has shape {v.shape}, expected ({rows.shape[0]},)")
        self.columns = [*self._index, *(k for k in self._extra if k not in self._index)]

    def __getitem__(self, key):
        if isinstance(key, str):
            if key in self._extra:
                return self._extra[key]
            return self._rows[:, self._index[key]]
        return matrix(self, key)

    def __contains__(self, name) -> bool:
        return name in self._index or name in self._extra

    def __len__(self) -> int:
        return self._rows.shape[0]

    def to_frame(self):
        """The columns as a pandas DataFrame (imports pandas)."""
        import pandas as pd

        df = pd.DataFrame(self._rows, columns=list(self._index))
        for name, col in self._extra.items():
            df[name] = col
        return df


def column(frame, name: str) -> np.ndarray:
    """One column of a DataFrame or of :class:`Columns` as an array."""
    return np.asarray(frame[name])


def matrix(frame, names: Sequence[str]) -> np.ndarray:
    """Columns of a DataFrame or of :class:`Columns` as an (n, len(names)) array, laid out as
    ``DataFrame[names].to_numpy()`` is (column-major)."""
    return np.array([column(frame, k) for k in names]).T


def _float(v) -> str:
    if v is None:
        return ""
    f = float(v)
    return "" if math.isnan(f) else "%.17g" % f


def _formatter(values: list):
    """How pandas writes a column of these values (None: not a column this module writes)."""
    kinds = set()
    for v in values:
        if v is None:
            kinds.add("none")
        elif isinstance(v, (bool, np.bool_)):
            kinds.add("bool")
        elif isinstance(v, (int, np.integer)):
            kinds.add("int")
        elif isinstance(v, (float, np.floating)):
            kinds.add("float")
        elif isinstance(v, str):
            kinds.add("str")
        else:
            return None
    if kinds <= {"none", "str"}:  # object column: None as the empty field
        return lambda v: "" if v is None else v
    if kinds == {"int"}:  # int64
        return lambda v: str(int(v))
    if kinds == {"bool"}:
        return lambda v: str(bool(v))
    if kinds <= {"none", "int", "float"}:  # float64: None as NaN
        return _float
    return None


def csv_text(rows: list[dict]) -> str:
    """``pandas.DataFrame(rows).to_csv(index=False, float_format="%.17g")``, without pandas for
    rows with the same keys whose columns each hold numbers (and None), strings (and None) or
    bools: floats as %.17g, NaN and None as empty fields, quoted as pandas quotes (through the
    csv module, as pandas does).  Other rows go through pandas itself."""
    keys = list(rows[0]) if rows else []
    fmts = [_formatter([r[k] for r in rows]) for k in keys] if all(list(r) == keys for r in rows) else [None]
    if not rows or any(f is None for f in fmts):
        import pandas as pd

        return pd.DataFrame(rows).to_csv(index=False, float_format="%.17g")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    w.writerows([f(r[k]) for f, k in zip(fmts, keys)] for r in rows)
    return buf.getvalue()
