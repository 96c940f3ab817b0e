"""wmr_exp.columns: a run's signals and metrics table without pandas, equal to pandas' own."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from conftest import make_cfg
from wmr_exp import closedloop as cl
from wmr_exp import metrics
from wmr_exp.columns import Columns, csv_text, matrix
from wmr_exp.engine import Scenario, simulate


CSV_VALUES = [
    [1.5, math.nan, math.inf, -math.inf, -0.0, 1e-300, 0.1 + 0.2, 2.0 ** 60],  # float64
    [1.5, None, 3],  # float64 with a missing value and an int
    [None, None, None],  # object, all missing
    [3, 0, -7],  # int64
    [True, False, True],  # bool
    ["a", "b,c", 'd"e'],  # strings that need quoting
    ["line\nbreak", None, " lead"],
    ["é θ ω", "", "x"],
    [np.float64(2.5), np.int64(4), np.float32(0.5)],
]


def _pandas_csv(rows):
    return pd.DataFrame(rows).to_csv(index=False, float_format="%.17g")


@pytest.fixture(scope="module")
def run_result():
    return simulate(Scenario.from_config(make_cfg("sim.T=1", "disturbance=random", "seed=2")))


def test_columns_answer_as_the_dataframe_does(run_result):
    cols, df = run_result.columns(), run_result.frame()
    assert cols.columns == list(df.columns) and len(cols) == len(df)
    for name in ("t", "e_x", "Wc_2", "tau_applied_1"):
        np.testing.assert_array_equal(cols[name], df[name].to_numpy())
        assert name in cols
    assert "nope" not in cols
    with pytest.raises(KeyError):
        cols["nope"]
    names = ["tau_applied_1", "tau_applied_2"]
    a, b = cols[names], df[names].to_numpy()
    # the same values and the same memory layout, so that a sum over all of it adds in the same order
    np.testing.assert_array_equal(a, b)
    assert a.flags.f_contiguous == b.flags.f_contiguous and a.strides == b.strides
    assert np.abs(np.diff(a, axis=0)).sum() == np.abs(np.diff(b, axis=0)).sum()
    np.testing.assert_array_equal(matrix(df, names), b)
    pd.testing.assert_frame_equal(cols.to_frame(), df)


def test_further_columns_come_after_and_replace_in_place():
    rows = np.arange(6.0).reshape(3, 2)
    c = Columns(rows, ["a", "b"], {"c": np.ones(3), "a": np.zeros(3)})
    assert c.columns == ["a", "b", "c"]
    np.testing.assert_array_equal(c["a"], 0.0)
    df = pd.DataFrame(rows, columns=["a", "b"])
    df["c"], df["a"] = np.ones(3), np.zeros(3)
    pd.testing.assert_frame_equal(c.to_frame(), df)
    with pytest.raises(ValueError, match="shape"):
        Columns(rows, ["a"])
    with pytest.raises(ValueError, match="'c'"):
        Columns(rows, ["a", "b"], {"c": np.ones(4)})


def test_metrics_rows_are_the_table_of_the_dataframe(run_result):
    labels = {"plant": "paper", "controller": "actor_critic", "seed": 2, "status": "ok"}
    rows = metrics.rows(run_result.columns(), labels)
    pd.testing.assert_frame_equal(pd.DataFrame(rows), metrics.table(run_result.frame(), labels))
    assert csv_text(rows) == _pandas_csv(rows)


@pytest.mark.parametrize("values", CSV_VALUES)
def test_csv_text_writes_what_pandas_writes(values):
    rows = [{"k": f"r{i}", "v": v, "n": float(i)} for i, v in enumerate(values)]
    assert csv_text(rows) == _pandas_csv(rows)


@pytest.mark.parametrize("values", [
    [True, 1, 2.0],  # a mixed column
    ["a", 1.5, None],
    [[1, 2], [3], None],  # not a plain value
])
def test_csv_text_hands_other_tables_to_pandas(values):
    rows = [{"v": v} for v in values]
    assert csv_text(rows) == _pandas_csv(rows)
    assert csv_text([{"a": 1}, {"b": 2}]) == _pandas_csv([{"a": 1}, {"b": 2}])  # different keys


def _pandas_arrow(rows):
    import pyarrow as pa

    return pa.Table.from_pandas(pd.DataFrame(rows), preserve_index=False).replace_schema_metadata(None)


@pytest.mark.parametrize("values", [v for v in CSV_VALUES if v != [None, None, None]]
                         + [[math.nan, math.nan], [None, 2.0], ["x" * 40] * 9 + [None]])
def test_arrow_table_is_what_pandas_hands_to_parquet(values, tmp_path):
    """Schema (text as pandas' own string type), values and nulls (NaN and None) as
    pa.Table.from_pandas of the rows' DataFrame; the parquet file reads back as that frame."""
    from wmr_exp import rundir
    from wmr_exp.columns import arrow_table

    rows = [{"k": f"r{i}", "v": v, "n": float(i), "i": i} for i, v in enumerate(values)]
    got, want = arrow_table(rows), _pandas_arrow(rows)
    assert got.schema == want.schema, (got.schema, want.schema)
    assert got.equals(want)
    assert [c.null_count for c in got.columns] == [c.null_count for c in want.columns]
    rundir.write_parquet(tmp_path / "t.parquet", rows)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "t.parquet"), pd.DataFrame(rows))


@pytest.mark.parametrize("values", [[None, None], [True, 1, 2.0], ["a", 1.5, None], [[1, 2], [3], None]])
def test_other_tables_go_to_parquet_through_pandas(values, tmp_path):
    """Other columns are left to pandas: the file it writes (where it can write one)."""
    from wmr_exp import rundir
    from wmr_exp.columns import arrow_table

    rows = [{"v": v} for v in values]
    assert arrow_table(rows) is None and arrow_table([{"a": 1}, {"b": 2}]) is None
    try:
        pd.DataFrame(rows).to_parquet(tmp_path / "w.parquet", index=False)
    except Exception as exc:  # noqa: BLE001  (mixed columns: pandas refuses them, and so do we)
        with pytest.raises(type(exc)):
            rundir.write_parquet(tmp_path / "t.parquet", rows)
        assert not list(tmp_path.glob("t.parquet*"))  # nothing half-written
        return
    rundir.write_parquet(tmp_path / "t.parquet", rows)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "t.parquet"), pd.read_parquet(tmp_path / "w.parquet"))


def test_arrow_table_leaves_pandas_unimported():
    code = ("import sys, math\nfrom wmr_exp.columns import arrow_table\n"
            "t = arrow_table([{'a': 1, 'b': 1.5, 'c': 'x', 'd': True}, {'a': 2, 'b': math.nan, 'c': None, 'd': False}])\n"
            "print(t.num_rows, 'pandas' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["2", "False"]


def test_run_tables_and_timeseries_equal_pandas_writes(tmp_path, run_result):
    """timeseries.parquet from Columns is the file of the DataFrame's columns handed to Arrow
    by pa.array (which imports pandas), byte for byte."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from wmr_exp import rundir

    df = run_result.frame()
    rundir.write_parquet(tmp_path / "a.parquet", run_result.columns())
    rundir.write_parquet(tmp_path / "b.parquet", df)
    pq.write_table(pa.Table.from_arrays([pa.array(df[c].to_numpy()) for c in df.columns], names=list(df.columns)),
                   tmp_path / "c.parquet", use_dictionary=False)
    c = (tmp_path / "c.parquet").read_bytes()
    assert (tmp_path / "a.parquet").read_bytes() == c and (tmp_path / "b.parquet").read_bytes() == c
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a.parquet"), run_result.frame())
    assert len(cl.SIGNALS) == len(run_result.columns().columns)
