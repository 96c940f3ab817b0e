"""A run's signals by column name, without pandas.

A run reads its signals column by column (metrics, convergence, timeseries.parquet) and writes
one small table (metrics.csv).  Doing that through pandas costs pandas' import, ~0.3 s of a
~1.3 s command-line run and of every sweep worker's start-up, for nothing pandas computes.

:class:`Columns` holds the rows as the engine hands them over and answers the part of a
DataFrame's interface those readers use (``cols[name]``, a 1-D array; ``cols[[a, b]]``, an
(n, 2) array laid out as ``DataFrame[[a, b]].to_numpy()`` is, so that reductions over it sum in
the same order; ``name in cols``; ``len(cols)``; ``cols.columns``); ``to_frame()`` is the
DataFrame of ``SimResult.frame()``.  :func:`csv_text` writes rows of plain values exactly as
``pandas.DataFrame(rows).to_csv(index=False, float_format="%.17g")`` does, and
:func:`arrow_table` the Arrow table its ``to_parquet`` writes: the sweep table
(:mod:`wmr_exp.aggregate`) is written with both, so a sweep ends without importing pandas.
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


def _kinds(values: list) -> set | None:
    """The kinds of plain value in a column (none, bool, int, float, str); None if another."""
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
    return kinds


def _dtype(values: list) -> str | None:
    """The dtype pandas gives a column of these values: int64, bool, float64 (numbers with None
    or NaN), text (strings with None), none (only None); None for a column this module leaves
    to pandas."""
    kinds = _kinds(values)
    if not kinds:
        return None
    if kinds == {"none"}:
        return "none"
    if kinds <= {"none", "str"}:
        return "text"
    if kinds in ({"int"}, {"bool"}):
        return "int64" if kinds == {"int"} else "bool"
    if kinds <= {"none", "int", "float"}:
        return "float64"
    return None


def _formatter(values: list):
    """How pandas writes a column of these values (None: not a column this module writes)."""
    dtype = _dtype(values)
    if dtype in ("text", "none"):  # object column: None as the empty field
        return lambda v: "" if v is None else v
    if dtype == "int64":
        return lambda v: str(int(v))
    if dtype == "bool":
        return lambda v: str(bool(v))
    if dtype == "float64":  # None as NaN
        return _float
    return None


def _same_keys(rows: list[dict]) -> bool:
    keys = list(rows[0]) if rows else []
    return all(list(r) == keys for r in rows)


def arrow_table(rows: list[dict]):
    """The Arrow table that ``pandas.DataFrame(rows).to_parquet`` writes (its schema and values,
    without the pandas metadata), without pandas, for rows as :func:`csv_text` takes them; None
    for other rows.  Text is ``large_string`` from pandas 3 on (its string dtype), ``string``
    before; NaN and None are nulls, as pandas hands them to Arrow.  The arrays are built from
    their buffers: ``pyarrow.array`` imports pandas to rule out its types."""
    import pyarrow as pa

    if not rows or not _same_keys(rows):
        return None
    arrays = []
    for k in rows[0]:
        vals = [r[k] for r in rows]
        dtype = _dtype(vals)
        if dtype not in _ARROW:  # (an all-None column is Arrow's null type in pandas' hands)
            return None
        arrays.append(_ARROW[dtype](pa, vals))
    return pa.Table.from_arrays(arrays, names=[str(k) for k in rows[0]])


def _bits(pa, flags: np.ndarray):
    return pa.py_buffer(np.packbits(flags, bitorder="little"))


def _validity(pa, valid: np.ndarray):
    """A validity bitmap and the null count (no bitmap without nulls)."""
    nulls = int(valid.size - valid.sum())
    return (_bits(pa, valid) if nulls else None), nulls


def _float64_array(pa, vals: list):
    a = np.array([math.nan if v is None else v for v in vals], dtype=np.float64)
    bitmap, nulls = _validity(pa, ~np.isnan(a))
    return pa.Array.from_buffers(pa.float64(), a.size, [bitmap, pa.py_buffer(a)], null_count=nulls)


def _int64_array(pa, vals: list):
    a = np.array(vals, dtype=np.int64)
    return pa.Array.from_buffers(pa.int64(), a.size, [None, pa.py_buffer(a)], null_count=0)


def _bool_array(pa, vals: list):
    return pa.Array.from_buffers(pa.bool_(), len(vals), [None, _bits(pa, np.array(vals, dtype=bool))], null_count=0)


def _text_array(pa, vals: list):
    from importlib.metadata import version

    large = int(version("pandas").split(".")[0]) >= 3
    data = [b"" if v is None else v.encode() for v in vals]
    offsets = np.zeros(len(vals) + 1, dtype=np.int64 if large else np.int32)
    np.cumsum([len(b) for b in data], out=offsets[1:])
    bitmap, nulls = _validity(pa, np.array([v is not None for v in vals], dtype=bool))
    return pa.Array.from_buffers(pa.large_string() if large else pa.string(), len(vals),
                                 [bitmap, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))], null_count=nulls)


_ARROW = {"float64": _float64_array, "int64": _int64_array, "bool": _bool_array, "text": _text_array}


def csv_text(rows: list[dict]) -> str:
    """``pandas.DataFrame(rows).to_csv(index=False, float_format="%.17g")``, without pandas for
    rows with the same keys whose columns each hold numbers (and None), strings (and None) or
    bools: floats as %.17g, NaN and None as empty fields, quoted as pandas quotes (through the
    csv module, as pandas does).  Other rows go through pandas itself."""
    keys = list(rows[0]) if rows else []
    fmts = [_formatter([r[k] for r in rows]) for k in keys] if _same_keys(rows) else [None]
    if not rows or any(f is None for f in fmts):
        import pandas as pd

        return pd.DataFrame(rows).to_csv(index=False, float_format="%.17g")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    w.writerows([f(r[k]) for f, k in zip(fmts, keys)] for r in rows)
    return buf.getvalue()
